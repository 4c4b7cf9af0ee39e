//! The force-authority map: the wgpu shaders against the CPU path on every cell and direction
//! (within 0.1 %), the CPU path against the allocator's own largest-force query, the field
//! map against the field model, the speed lookup between directions, and the follower's
//! cruise speed scheduled from the map.

use microsteer::authority::{
    directions, field_map, speed_schedule, AuthorityBackend, AuthorityMap, CellProblem,
    CpuAuthority,
};
use microsteer::config::Config;
use microsteer::control::path_follower::UniformReach;
use microsteer::control::{
    ControlInput, Controller, Demand, FollowerParams, ForceReach, Goal, MapReach, OptimalAllocator,
    PathFollower,
};
use microsteer::gpu::GpuAuthority;
use microsteer::physics::{superpose, Currents, ForceModel};
use microsteer::planning::{GridBounds, GridSpec};
use nalgebra::Vector2;

fn model() -> ForceModel {
    microsteer::config::force_model(&Config::default()).unwrap()
}

fn view_grid(w: u32, h: u32) -> GridSpec {
    GridSpec::new(GridBounds::camera_view(&Config::default().camera), w, h).unwrap()
}

/// The wgpu backend, or `None` (with the reason printed) when this machine has no adapter.
fn gpu() -> Option<GpuAuthority> {
    match GpuAuthority::new() {
        Ok(g) => {
            println!("wgpu backend: {}", g.describe());
            Some(g)
        }
        Err(e) => {
            println!("skipping the wgpu comparison: {e}");
            None
        }
    }
}

#[test]
fn cpu_map_is_the_allocators_largest_force_query() {
    let model = model();
    let dirs = directions(72).unwrap();
    for (x, y) in [(0.0, 0.0), (-900.0, -600.0), (700.0, 300.0)] {
        let cell = CellProblem::at(&model, Vector2::new(x, y), 0.8);
        let speeds = CpuAuthority
            .max_speeds_um_s(std::slice::from_ref(&cell), &dirs)
            .unwrap();
        let mut solver = OptimalAllocator::default();
        for (k, u) in dirs.iter().enumerate() {
            let want = MapReach {
                map: &cell.map,
                solver: &mut solver,
                speed_scale: None,
            }
            .max_speed_um_s(*u);
            assert!(
                (speeds[k] - want).abs() <= 1e-9 * want,
                "({x}, {y}) at {} deg: {} vs {want}",
                k * 5,
                speeds[k]
            );
        }
        // The figures: 402-431 um/s at the centre, about 330 to 510 at (-900, -600).
        let (lo, hi) = speeds
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &v| (l.min(v), h.max(v)));
        if (x, y) == (0.0, 0.0) {
            assert!(lo > 395.0 && hi < 440.0, "centre {lo}..{hi}");
        }
        if (x, y) == (-900.0, -600.0) {
            assert!(lo < 360.0 && hi > 480.0, "corner {lo}..{hi}");
        }
    }
}

#[test]
fn wgpu_map_agrees_with_the_cpu_path_on_every_cell() {
    let Some(gpu) = gpu() else { return };
    let model = model();
    let grid = view_grid(24, 18);
    let cpu = AuthorityMap::compute(&model, grid, 0.8, 72, &CpuAuthority).unwrap();
    let wgpu = AuthorityMap::compute(&model, grid, 0.8, 72, &gpu).unwrap();
    assert_eq!(wgpu.backend, gpu.name());
    assert_eq!(cpu.speeds_um_s.len(), 24 * 18 * 72);
    let mut worst = (0.0f64, 0);
    for (k, (c, g)) in cpu.speeds_um_s.iter().zip(&wgpu.speeds_um_s).enumerate() {
        assert!(*c > 100.0, "cell direction {k}: cpu {c}");
        let rel = (g - c).abs() / c;
        if rel > worst.0 {
            worst = (rel, k);
        }
    }
    println!(
        "max relative difference wgpu vs cpu: {:.3e} (cell direction {})",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-3, "{worst:?}");
}

/// Regression (issue 14 item 6): the whole 256 x 192 x 72 map, compared cell by cell between the
/// backends, found 129 cell directions where they differed by more than 0.1 % (up to 24 %): the
/// CPU path threw away a Lagrange point whose multiplier missed the constraint by 1.6e-9 (the
/// shader polishes its roots onto the constraint, so it had the maximum). At those cells, the
/// two agree now.
#[test]
fn both_backends_agree_where_the_whole_map_differed() {
    let model = model();
    let grid = view_grid(256, 192);
    let cells: Vec<CellProblem> = [
        (14, 96),
        (24, 179),
        (216, 36),
        (40, 28),
        (250, 177),
        (144, 2),
        (18, 2),
        (237, 3),
        (119, 1),
    ]
    .iter()
    .map(|&(i, j)| {
        CellProblem::at(
            &model,
            grid.centre_um(microsteer::planning::Cell::new(i, j)),
            0.8,
        )
    })
    .collect();
    let dirs = directions(72).unwrap();
    let cpu = CpuAuthority.max_speeds_um_s(&cells, &dirs).unwrap();
    // Cell (14, 96) at 0 deg was 282 um/s, against 342 at 5 deg and 355 deg.
    assert!(cpu[0] > 340.0, "{}", cpu[0]);
    let Some(gpu) = gpu() else { return };
    let wgpu = gpu.max_speeds_um_s(&cells, &dirs).unwrap();
    for (k, (c, g)) in cpu.iter().zip(&wgpu).enumerate() {
        assert!(
            (g - c).abs() <= 1e-3 * c,
            "cell {} at {} deg: cpu {c}, wgpu {g}",
            k / 72,
            (k % 72) * 5
        );
    }
}

#[test]
fn field_map_matches_the_field_model_on_both_backends() {
    let model = model();
    let grid = view_grid(16, 12);
    let currents = Currents([0.8, -0.3, 0.5, 0.1]);
    let cpu = field_map(&model, &grid, &currents, &CpuAuthority).unwrap();
    let centre = grid.centre_um(microsteer::planning::Cell::new(3, 9));
    let want = superpose(&model.field.coil_fields(centre * 1e-6), &currents);
    let c = cpu[9 * 16 + 3];
    assert!((c.b_mt - want.b_t.norm() * 1e3).abs() < 1e-9);
    let g = want.grad_b_squared() * 1e3;
    assert!((Vector2::from(c.grad_b2_mt2_per_mm) - g).norm() < 1e-9 * g.norm());
    let Some(gpu) = gpu() else { return };
    let wgpu = field_map(&model, &grid, &currents, &gpu).unwrap();
    for (k, (c, w)) in cpu.iter().zip(&wgpu).enumerate() {
        assert!(
            (c.b_mt - w.b_mt).abs() <= 1e-4 * c.b_mt,
            "{k}: {c:?} vs {w:?}"
        );
        let (gc, gw) = (
            Vector2::from(c.grad_b2_mt2_per_mm),
            Vector2::from(w.grad_b2_mt2_per_mm),
        );
        assert!((gc - gw).norm() <= 1e-4 * gc.norm(), "{k}: {c:?} vs {w:?}");
    }
}

#[test]
fn speed_along_interpolates_between_directions() {
    let model = model();
    let map = AuthorityMap::compute(&model, view_grid(4, 3), 0.8, 72, &CpuAuthority).unwrap();
    let p = map.grid.centre_um(microsteer::planning::Cell::new(1, 1));
    let s = map.cell_speeds(microsteer::planning::Cell::new(1, 1));
    let along = |deg: f64| {
        let (sn, cs) = deg.to_radians().sin_cos();
        map.speed_along(p, Vector2::new(cs, sn)).unwrap()
    };
    assert!((along(10.0) - s[2]).abs() < 1e-9);
    assert!((along(12.5) - 0.5 * (s[2] + s[3])).abs() < 1e-9);
    assert!((along(357.5) - 0.5 * (s[71] + s[0])).abs() < 1e-9);
    // Regression (issue 14): off the grid there was no speed, which the time objective took as
    // "no cap" and so as fast: a calibrated view a little larger than the map's sent the quickest
    // path along the image edge, out of the tracker's sight. Now the nearest edge cell answers.
    let edge = map.grid.centre_um(microsteer::planning::Cell::new(3, 1));
    assert_eq!(
        map.speed_along(Vector2::new(1e6, 0.0), Vector2::x()),
        map.speed_along(edge, Vector2::x())
    );
    assert_eq!(
        map.speed_along(Vector2::new(f64::NAN, 0.0), Vector2::x()),
        None
    );
    assert_eq!(map.speed_along(p, Vector2::zeros()), None);
}

/// Through-water speed the follower asks for at `p` on the path, with a reach far beyond
/// physics (so only the schedule can hold it back).
fn follower_speed(follower: &mut PathFollower, p: Vector2<f64>) -> f64 {
    let mut reach = UniformReach(1e6);
    let mut input = ControlInput {
        time_s: 0.0,
        dt_s: 0.01,
        position_um: p,
        velocity_um_s: Vector2::zeros(),
        drift_um_s: Vector2::zeros(),
        reach: &mut reach,
    };
    match follower.update(&mut input).demand {
        Demand::Velocity { through_water_um_s } => through_water_um_s.norm(),
        other => panic!("{other:?}"),
    }
}

#[test]
fn speed_schedule_caps_the_followers_cruise_at_what_the_map_gives() {
    let model = model();
    let map = AuthorityMap::compute(&model, view_grid(32, 24), 0.8, 72, &CpuAuthority).unwrap();
    let path = microsteer::control::path::presets::square(Vector2::new(-300.0, -200.0), 1200.0);
    let caps = speed_schedule(&map, &path, 0.9, 20.0);
    assert_eq!(caps.len(), path.segment_count());
    for (k, &cap) in caps.iter().enumerate() {
        let (a, b) = path.segment(k).unwrap();
        // Never more than the margin of what the map gives anywhere along the segment.
        for s in 0..=20 {
            let p = a + (b - a) * (s as f64 / 20.0);
            let here = map.speed_along(p, b - a).unwrap();
            assert!(
                cap <= 0.9 * here * (1.0 + 1e-12),
                "segment {k}: {cap} vs {here}"
            );
        }
        assert!(cap > 200.0 && cap < 500.0, "segment {k}: {cap}");
    }
    // Mid-way along the first segment, on the path: the follower cruises at the cap with the
    // schedule, and well above it without.
    let (a, b) = path.segment(0).unwrap();
    let mid = (a + b) * 0.5;
    let mut follower = PathFollower::new(FollowerParams::default());
    follower.set_goal(Goal::Follow { path: path.clone() });
    let free = follower_speed(&mut follower, mid);
    assert!(free > 2.0 * caps[0], "{free} vs {}", caps[0]);
    follower.set_speed_caps(caps.clone());
    let capped = follower_speed(&mut follower, mid);
    assert!(
        (capped - caps[0]).abs() <= 1e-9 * caps[0],
        "{capped} vs {}",
        caps[0]
    );
    // A new goal clears the schedule of the old path.
    follower.set_goal(Goal::Follow { path });
    assert!(follower_speed(&mut follower, mid) > 2.0 * caps[0]);
}
