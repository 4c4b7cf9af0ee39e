//! The force-authority map, 256 x 192 cells x 72 directions over the camera view, on the wgpu
//! backend present (here Mesa's lavapipe: a CPU adapter, so these are not GPU timings) and on
//! the CPU path (every core), side by side; and the recomputation when the rig changes (the
//! cells' force maps rebuilt from the field model). Run with `cargo bench --bench authority`.
//!
//! The whole map takes about 100 s per run on a 2-core machine on either path, so criterion's
//! 10 samples take half an hour: `cargo bench --bench authority slice` runs the same map's
//! every 16th row (256 x 12 cells x 72 directions, the same mix of regions, 1/16 of the work)
//! and every 64th (256 x 3 x 72, 1/64: lavapipe takes ~100 s a run on the 1/16 slice here).

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use microsteer::authority::{directions, grid_cells, AuthorityBackend, CellProblem, CpuAuthority};
use microsteer::config::Config;
use microsteer::gpu::GpuAuthority;
use microsteer::planning::{GridBounds, GridSpec};

fn authority(c: &mut Criterion) {
    let config = Config::default();
    let model = microsteer::config::force_model(&config).unwrap();
    let grid = GridSpec::new(GridBounds::camera_view(&config.camera), 256, 192).unwrap();
    let limit = config.coils.max_current_a;
    let build = || -> Vec<CellProblem> {
        grid_cells(&grid)
            .map(|cell| CellProblem::at(&model, grid.centre_um(cell), limit))
            .collect()
    };
    let cells = build();
    let dirs = directions(72).unwrap();
    let mut backends: Vec<Box<dyn AuthorityBackend>> = vec![Box::new(CpuAuthority)];
    match GpuAuthority::new() {
        Ok(g) => {
            eprintln!("wgpu backend: {}", g.describe());
            backends.push(Box::new(g));
        }
        Err(e) => eprintln!("no wgpu backend, CPU only: {e}"),
    }
    let mut group = c.benchmark_group("authority_256x192x72");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(60));
    for backend in &backends {
        group.bench_function(backend.name(), |b| {
            b.iter(|| black_box(backend.max_speeds_um_s(black_box(&cells), &dirs).unwrap()))
        });
    }
    group.bench_function("cell_maps_from_the_field_model", |b| {
        b.iter(|| black_box(build()))
    });
    group.finish();
    for (name, rows) in [
        ("authority_slice_256x12x72", 16),
        ("authority_slice_256x3x72", 64),
    ] {
        let slice: Vec<CellProblem> = cells.chunks(256).step_by(rows).flatten().cloned().collect();
        let mut group = c.benchmark_group(name);
        group.sample_size(10);
        group.measurement_time(Duration::from_secs(30));
        for backend in &backends {
            group.bench_function(backend.name(), |b| {
                b.iter(|| black_box(backend.max_speeds_um_s(black_box(&slice), &dirs).unwrap()))
            });
        }
        group.finish();
    }
}

criterion_group!(benches, authority);
criterion_main!(benches);
