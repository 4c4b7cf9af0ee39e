//! Current allocation: the forward model checks every answer. Limits never exceeded, feasible
//! requests reproduced, infeasible ones scaled down along their direction, continuity in time,
//! least current, and the largest force against a brute-force search.

use microsteer::config::Config;
use microsteer::control::{Allocation, AllocatorKind, ForceMap};
use microsteer::physics::{Currents, ForceModel};
use nalgebra::Vector2;

fn model() -> ForceModel {
    microsteer::config::force_model(&Config::default()).unwrap()
}

fn map_at(model: &ForceModel, x_um: f64, y_um: f64) -> ForceMap {
    ForceMap::at(model, Vector2::new(x_um, y_um), 0.8)
}

fn unit(deg: f64) -> Vector2<f64> {
    let (s, c) = deg.to_radians().sin_cos();
    Vector2::new(c, s)
}

fn angle_between_deg(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    (a.perp(&b)).atan2(a.dot(&b)).to_degrees().abs()
}

/// Points across the camera's field of view [um].
const POINTS: [(f64, f64); 6] = [
    (0.0, 0.0),
    (600.0, 0.0),
    (-900.0, 500.0),
    (1100.0, -800.0),
    (-300.0, -850.0),
    (250.0, 700.0),
];

fn within_limits(a: &Allocation) -> bool {
    a.currents
        .0
        .iter()
        .all(|i| i.is_finite() && i.abs() <= 0.8 + 1e-12)
}

#[test]
fn largest_force_at_the_centre_is_about_two_and_a_quarter_one_coil_forces() {
    let m = model();
    let map = map_at(&m, 0.0, 0.0);
    let one = map.one_coil_force_n();
    let mut alloc = AllocatorKind::Optimal.build();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for deg in (0..360).step_by(5) {
        let a = alloc.max_force(&map, unit(deg as f64));
        assert!(within_limits(&a));
        assert!(
            angle_between_deg(a.force_n, unit(deg as f64)) < 0.01,
            "{deg} deg"
        );
        let ratio = a.force_n.norm() / one;
        lo = lo.min(ratio);
        hi = hi.max(ratio);
    }
    // PHYSICS.md: about 2.1-2.25 times the one-coil force in every direction.
    assert!(lo > 2.05 && hi < 2.3, "{lo} .. {hi}");
    let along_x = alloc.max_force(&map, unit(0.0));
    assert!((along_x.force_n.norm() / one - 2.25).abs() < 0.01);
}

#[test]
fn largest_force_beats_a_brute_force_search() {
    let m = model();
    let levels: Vec<f64> = (0..=16).map(|k| -0.8 + 0.1 * k as f64).collect();
    for &(x, y) in &POINTS[..4] {
        let map = map_at(&m, x, y);
        for deg in [10.0, 75.0, 160.0, 250.0] {
            let u = unit(deg);
            let mut brute = 0.0f64;
            for &a in &levels {
                for &b in &levels {
                    for &c in &levels {
                        for &d in &levels {
                            let f = map.force(&Currents([a, b, c, d]));
                            if angle_between_deg(f, u) < 1.0 {
                                brute = brute.max(f.norm());
                            }
                        }
                    }
                }
            }
            let best = AllocatorKind::Optimal.build().max_force(&map, u);
            assert!(
                best.force_n.norm() >= 0.99 * brute,
                "({x}, {y}) at {deg} deg: solver {:e} N, brute force {brute:e} N",
                best.force_n.norm()
            );
        }
    }
}

#[test]
fn feasible_requests_are_reproduced_within_one_percent_and_one_degree() {
    let m = model();
    for &(x, y) in &POINTS {
        let map = map_at(&m, x, y);
        let mut alloc = AllocatorKind::Optimal.build();
        for k in 0..40 {
            let deg = k as f64 * 37.0;
            // Up to 97 % of the largest force in that direction there (checked against brute
            // force above).
            let top = AllocatorKind::Optimal
                .build()
                .max_force(&map, unit(deg))
                .force_n
                .norm();
            let magnitude = top * (0.02 + 0.95 * ((k * 7) % 40) as f64 / 39.0);
            let request = unit(deg) * magnitude;
            let a = alloc.allocate(&map, request);
            assert!(within_limits(&a));
            assert!(
                !a.saturated,
                "({x}, {y}) {deg} deg {magnitude:e}: saturated"
            );
            let rel = (a.force_n.norm() - magnitude).abs() / magnitude;
            assert!(rel < 0.01, "magnitude off by {rel}");
            assert!(angle_between_deg(a.force_n, request) < 1.0);
            // The forward model agrees with what the allocator reports.
            assert_eq!(a.force_n, map.force(&a.currents));
        }
    }
}

#[test]
fn infeasible_requests_are_scaled_down_along_their_direction() {
    let m = model();
    for &(x, y) in &POINTS {
        let map = map_at(&m, x, y);
        for kind in [
            AllocatorKind::Optimal,
            AllocatorKind::Axis,
            AllocatorKind::ThesisLm,
        ] {
            let mut alloc = kind.build();
            for deg in [0.0, 33.0, 90.0, 200.0, 301.0] {
                let request = unit(deg) * map.one_coil_force_n() * 10.0;
                let a = alloc.allocate(&map, request);
                assert!(within_limits(&a), "{kind:?}");
                assert!(a.saturated, "{kind:?} must report saturation");
                // Never more than asked.
                assert!(a.force_n.norm() <= request.norm());
                if kind == AllocatorKind::Optimal {
                    assert!(
                        angle_between_deg(a.force_n, request) < 0.01,
                        "direction kept"
                    );
                    let best = alloc.max_force(&map, request);
                    assert!(
                        (a.force_n.norm() - best.force_n.norm()).abs() < 1e-3 * best.force_n.norm(),
                        "({x}, {y}) {deg} deg: scaled to {:e}, largest {:e}",
                        a.force_n.norm(),
                        best.force_n.norm()
                    );
                }
            }
        }
    }
}

#[test]
fn limits_hold_for_any_request_and_any_allocator() {
    let m = model();
    let map = map_at(&m, 400.0, -300.0);
    let one = map.one_coil_force_n();
    for kind in [
        AllocatorKind::Optimal,
        AllocatorKind::Axis,
        AllocatorKind::ThesisLm,
    ] {
        let mut alloc = kind.build();
        for k in 0..200 {
            let scale = one * 10f64.powf(-3.0 + 5.0 * (k as f64 / 200.0));
            let a = alloc.allocate(&map, unit(k as f64 * 13.7) * scale);
            assert!(within_limits(&a), "{kind:?}: {:?}", a.currents);
        }
        for bad in [
            Vector2::new(f64::NAN, 0.0),
            Vector2::new(f64::INFINITY, 1.0),
            Vector2::zeros(),
        ] {
            let a = alloc.allocate(&map, bad);
            assert_eq!(a.currents, Currents::ZERO, "{kind:?} on {bad:?}");
        }
    }
}

#[test]
fn sweeping_the_direction_changes_the_currents_continuously() {
    let m = model();
    for &(x, y) in &POINTS[..3] {
        let map = map_at(&m, x, y);
        let magnitude = 1.2 * map.one_coil_force_n();
        let mut alloc = AllocatorKind::Optimal.build();
        let mut previous = alloc.allocate(&map, unit(0.0) * magnitude).currents;
        let mut worst = 0.0f64;
        for deg in 1..=720 {
            let request = unit(deg as f64) * magnitude;
            let a = alloc.allocate(&map, request);
            assert!(
                !a.saturated && a.residual_n < 1e-3 * magnitude,
                "({x}, {y}) at {deg} deg: {a:?}"
            );
            let step = (0..4)
                .map(|i| (a.currents.0[i] - previous.0[i]).abs())
                .fold(0.0, f64::max);
            worst = worst.max(step);
            previous = a.currents;
        }
        // One degree of direction moves no coil by more than 0.03 A: no jumps between branches.
        assert!(worst < 0.03, "({x}, {y}): largest step {worst} A");
    }
}

#[test]
fn ramping_the_magnitude_changes_the_currents_continuously() {
    let m = model();
    let map = map_at(&m, -500.0, 300.0);
    let mut alloc = AllocatorKind::Optimal.build();
    let u = unit(123.0);
    let top = alloc.max_force(&map, u).force_n.norm();
    let mut previous = Currents::ZERO;
    for k in 1..=200 {
        let a = alloc.allocate(&map, u * top * k as f64 / 200.0);
        let step = (0..4)
            .map(|i| (a.currents.0[i] - previous.0[i]).abs())
            .fold(0.0, f64::max);
        // Currents grow as sqrt(F): the first step is the largest.
        assert!(k == 1 || step < 0.05, "step {k}: {step} A");
        previous = a.currents;
    }
}

#[test]
fn optimal_uses_no_more_current_than_the_thesis_allocators() {
    let m = model();
    for &(x, y) in &POINTS {
        let map = map_at(&m, x, y);
        for deg in [20.0, 110.0, 225.0] {
            let request = unit(deg) * 0.6 * map.one_coil_force_n();
            let best = AllocatorKind::Optimal.build().allocate(&map, request);
            for kind in [AllocatorKind::Axis, AllocatorKind::ThesisLm] {
                let other = kind.build().allocate(&map, request);
                if other.residual_n < 0.01 * request.norm() {
                    let norm = |c: &Currents| c.0.iter().map(|i| i * i).sum::<f64>();
                    assert!(
                        norm(&best.currents) <= norm(&other.currents) * (1.0 + 1e-6),
                        "{kind:?} at ({x}, {y}) {deg} deg uses less current"
                    );
                }
            }
        }
    }
}

#[test]
fn mirrored_currents_give_the_same_force() {
    let m = model();
    let map = map_at(&m, 700.0, 200.0);
    let a = AllocatorKind::Optimal
        .build()
        .allocate(&map, unit(60.0) * 2e-10);
    let mirrored = Currents(a.currents.0.map(|i| -i));
    assert!((map.force(&mirrored) - a.force_n).norm() < 1e-12 * a.force_n.norm());
}
