//! Speed of current allocation (issue 4 goal: under 20 us per solve).
//! Run with `cargo bench --bench control`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use microsteer::config::Config;
use microsteer::control::{AllocatorKind, ForceMap};
use microsteer::physics::ForceModel;
use nalgebra::Vector2;

fn allocation(c: &mut Criterion) {
    let model = ForceModel::from_config(&Config::default()).unwrap();
    let map = ForceMap::at(&model, Vector2::new(-420.0, 310.0), 0.8);
    let one = map.one_coil_force_n();
    let request = |k: u32| {
        // A request that turns and swells slowly, as a controller's does from tick to tick.
        let t = k as f64 * 0.01;
        Vector2::new(t.cos(), t.sin()) * one * (1.0 + 0.5 * (3.0 * t).sin())
    };
    let mut group = c.benchmark_group("allocate");
    for kind in [
        AllocatorKind::Optimal,
        AllocatorKind::Axis,
        AllocatorKind::ThesisLm,
    ] {
        let mut alloc = kind.build();
        let mut k = 0;
        group.bench_function(format!("{kind:?}_warm").to_lowercase(), |b| {
            b.iter(|| {
                k += 1;
                black_box(alloc.allocate(&map, black_box(request(k))))
            })
        });
    }
    let mut alloc = AllocatorKind::Optimal.build();
    let mut k = 0;
    group.bench_function("optimal_cold", |b| {
        b.iter(|| {
            k += 1;
            alloc.reset();
            black_box(alloc.allocate(&map, black_box(request(k))))
        })
    });
    let mut k = 0;
    group.bench_function("optimal_max_force", |b| {
        b.iter(|| {
            k += 1;
            black_box(alloc.max_force(&map, black_box(request(k))))
        })
    });
    group.bench_function("force_map_at_point", |b| {
        b.iter(|| {
            black_box(ForceMap::at(
                &model,
                black_box(Vector2::new(10.0, 20.0)),
                0.8,
            ))
        })
    });
    group.finish();
}

criterion_group!(benches, allocation);
criterion_main!(benches);
