//! Speed of current allocation (issue 4 goal: under 20 us per solve).
//! Run with `cargo bench --bench control`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use microsteer::config::Config;
use microsteer::control::{AllocatorKind, ForceMap};
use nalgebra::Vector2;

fn allocation(c: &mut Criterion) {
    let model = microsteer::config::force_model(&Config::default()).unwrap();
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

/// One control tick as the loop runs it: the force map at the bead, the path follower (with its
/// largest-speed queries), and the allocation of its demand (issue 4 goal: under 50 us).
fn control_tick(c: &mut Criterion) {
    use microsteer::control::path::presets;
    use microsteer::control::{
        actuate, ControlInput, Controller, Goal, MapReach, OptimalAllocator, PathFollower,
    };
    let model = microsteer::config::force_model(&Config::default()).unwrap();
    let mut follower = PathFollower::default();
    follower.set_goal(Goal::Follow {
        path: presets::circle(Vector2::zeros(), 600.0, 36),
    });
    let mut allocator = AllocatorKind::Optimal.build();
    let mut reach_solver = OptimalAllocator::default();
    let mut k = 0u32;
    c.bench_function("tick/follower_and_allocation", |b| {
        b.iter(|| {
            k += 1;
            // The bead goes round the circle, a little off it.
            let a = k as f64 * 0.004;
            let p = Vector2::new(a.cos(), a.sin()) * 603.0;
            let map = ForceMap::at(&model, p, 0.8);
            let mut reach = MapReach {
                map: &map,
                solver: &mut reach_solver,
                speed_scale: None,
            };
            let mut input = ControlInput {
                time_s: k as f64 * 0.01,
                dt_s: 0.01,
                position_um: p,
                velocity_um_s: Vector2::new(-a.sin(), a.cos()) * 380.0,
                drift_um_s: Vector2::new(3.0, -2.0),
                reach: &mut reach,
            };
            let out = follower.update(&mut input);
            black_box(actuate(&out.demand, &map, allocator.as_mut()))
        })
    });
}

criterion_group!(benches, allocation, control_tick);
criterion_main!(benches);
