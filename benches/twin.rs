//! Speed of the digital twin (simulated rig): the field model, one physics step, one frame.
//!
//! Goals (issue 2): field and gradient of four coils at one point < 1 us; one twin step < 5 us;
//! one rendered 1024 x 768 frame with five beads < 2 ms. Run with `cargo bench --bench twin`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use microsteer::config::Config;
use microsteer::frame::Frame;
use microsteer::physics::{CoilGeometry, Currents, FieldModel, SolenoidField};
use microsteer::rig::sim::{SimRig, SimWorld, SyntheticCamera};
use nalgebra::Vector2;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

fn field(c: &mut Criterion) {
    let config = Config::default();
    let grid = microsteer::config::field_model(&config).unwrap();
    let exact = SolenoidField::new(CoilGeometry::default(), 8, 8);
    let mut k = 0u32;
    let mut next_point = move || {
        k = k.wrapping_add(1);
        let t = k as f64 * 0.618;
        Vector2::new((t.sin()) * 1.2e-3, (t * 1.3).cos() * 0.9e-3)
    };
    let mut group = c.benchmark_group("field");
    group.bench_function("grid_four_coils_field_and_gradient", |b| {
        b.iter(|| black_box(grid.coil_fields(black_box(next_point()))))
    });
    group.bench_function("exact_solenoid_four_coils_field_and_gradient", |b| {
        b.iter(|| black_box(exact.coil_fields(black_box(Vector2::new(3e-4, -2e-4)))))
    });
    group.finish();
}

fn world(config: &Config) -> SimWorld {
    let fov = (Vector2::new(-1.2e-3, -0.9e-3), Vector2::new(1.2e-3, 0.9e-3));
    SimWorld::new(
        config,
        microsteer::config::field_model(config).unwrap(),
        fov,
    )
}

fn twin_step(c: &mut Criterion) {
    // Five beads, every disturbance on, dipole interactions on (the default configuration).
    let config = Config::default();
    let mut group = c.benchmark_group("twin");
    let mut w = world(&config);
    w.command(Currents([0.4, 0.0, -0.3, 0.1]));
    group.bench_function("step_1ms_five_beads", |b| {
        b.iter(|| w.step(black_box(1e-3)))
    });
    let mut w = world(&config);
    w.command(Currents([0.4, 0.0, -0.3, 0.1]));
    group.bench_function("tick_30hz_five_beads", |b| {
        b.iter(|| w.step(black_box(1.0 / 30.0)))
    });
    group.finish();
}

fn render(c: &mut Criterion) {
    let config = Config::default();
    let camera = SyntheticCamera::new(&config.camera, &config.sim.camera);
    let rig = SimRig::new(&config).unwrap();
    let discs: Vec<_> = rig
        .handle()
        .beads()
        .iter()
        .map(|b| camera.bead_disc(Vector2::new(b.x_um, b.y_um), b.diameter_um * 0.5))
        .collect();
    assert_eq!(discs.len(), 5);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
    let mut frame = Frame::filled(1024, 768, 0);
    c.bench_function("camera/render_1024x768_five_beads", |b| {
        b.iter(|| camera.render(black_box(&discs), Some(&mut rng), &mut frame))
    });
}

criterion_group!(benches, field, twin_step, render);
criterion_main!(benches);
