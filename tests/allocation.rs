//! Current allocation: the forward model checks every answer. Limits never exceeded, feasible
//! requests reproduced, infeasible ones scaled down along their direction, continuity in time,
//! least current, and the largest force against a brute-force search and, every degree at
//! several points, against an independent multi-start search.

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

/// Points of the camera's field of view for the every-degree checks [um].
const SWEEP_POINTS: [(f64, f64); 5] = [
    (0.0, 0.0),
    (-900.0, -600.0),
    (1100.0, -800.0),
    (600.0, 0.0),
    (250.0, 700.0),
];

type M4 = [[f64; 4]; 4];

fn quad(m: &M4, x: &[f64; 4]) -> f64 {
    (0..4)
        .map(|i| (0..4).map(|j| m[i][j] * x[i] * x[j]).sum::<f64>())
        .sum()
}

/// The largest force along `u` [N] by an independent search (no Lagrange multipliers, no
/// polynomials): some coil is at the limit (F(sI) = s^2 F(I)), say coil `c` at +I_max (mirror
/// images give the same force); two more coils run over a 41 x 41 grid of [-I_max, I_max]; the
/// last one is solved from "no force across u" (a quadratic in it). The best grid point of each
/// of the 12 choices is then refined by a compass search that halves its step down to 1e-9.
/// Every value it returns is a force some currents within the limits give, so it can only be
/// lower than the true maximum, never higher.
fn oracle_max_force_n(map: &ForceMap, u: Vector2<f64>) -> f64 {
    let l2 = map.limit_a * map.limit_a;
    let v = Vector2::new(-u.y, u.x);
    let a: M4 = std::array::from_fn(|i| {
        std::array::from_fn(|j| (u.x * map.q[0][(i, j)] + u.y * map.q[1][(i, j)]) * l2)
    });
    let b: M4 = std::array::from_fn(|i| {
        std::array::from_fn(|j| (v.x * map.q[0][(i, j)] + v.y * map.q[1][(i, j)]) * l2)
    });
    // Along u at the best root for the solved coil, or -inf where none is within the limit.
    let value = |c: usize, s: usize, g: [usize; 2], t: [f64; 2]| -> f64 {
        let mut x = [0.0; 4];
        x[c] = 1.0;
        x[g[0]] = t[0];
        x[g[1]] = t[1];
        let qa = b[s][s];
        let qb = 2.0 * (0..4).map(|j| b[s][j] * x[j]).sum::<f64>();
        let qc = quad(&b, &x);
        let disc = qb * qb - 4.0 * qa * qc;
        let roots: Vec<f64> = if qa.abs() < 1e-30 {
            if qb != 0.0 {
                vec![-qc / qb]
            } else {
                vec![]
            }
        } else if disc < 0.0 {
            vec![]
        } else {
            vec![
                (-qb + disc.sqrt()) / (2.0 * qa),
                (-qb - disc.sqrt()) / (2.0 * qa),
            ]
        };
        roots
            .into_iter()
            .filter(|tau| tau.abs() <= 1.0)
            .map(|tau| {
                x[s] = tau;
                quad(&a, &x)
            })
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let n = 41;
    let mut best = 0.0f64;
    for c in 0..4 {
        for s in (0..4).filter(|&s| s != c) {
            let rest: Vec<usize> = (0..4).filter(|&k| k != c && k != s).collect();
            let g = [rest[0], rest[1]];
            let mut seed = (f64::NEG_INFINITY, [0.0, 0.0]);
            for i in 0..n {
                for j in 0..n {
                    let t = [
                        -1.0 + 2.0 * i as f64 / (n - 1) as f64,
                        -1.0 + 2.0 * j as f64 / (n - 1) as f64,
                    ];
                    let f = value(c, s, g, t);
                    if f > seed.0 {
                        seed = (f, t);
                    }
                }
            }
            if seed.0 == f64::NEG_INFINITY {
                continue;
            }
            let (mut f, mut t) = seed;
            let mut h = 2.0 / (n - 1) as f64;
            let moves = [
                [1.0, 0.0],
                [-1.0, 0.0],
                [0.0, 1.0],
                [0.0, -1.0],
                [1.0, 1.0],
                [-1.0, -1.0],
                [1.0, -1.0],
                [-1.0, 1.0],
            ];
            while h > 1e-9 {
                let mut moved = false;
                for d in moves {
                    let trial = [
                        (t[0] + h * d[0]).clamp(-1.0, 1.0),
                        (t[1] + h * d[1]).clamp(-1.0, 1.0),
                    ];
                    let ft = value(c, s, g, trial);
                    if ft > f {
                        (f, t, moved) = (ft, trial, true);
                        break;
                    }
                }
                if !moved {
                    h *= 0.5;
                }
            }
            best = best.max(f);
        }
    }
    best
}

/// The allocator's largest force along `u` is along `u`, within the limits, and agrees with the
/// oracle within 0.5 %. Returns the relative shortfall against the oracle.
fn check_largest(a: &Allocation, u: Vector2<f64>, oracle: f64, what: &str) -> f64 {
    assert!(within_limits(a), "{what}: {:?}", a.currents);
    assert!(a.saturated, "{what}: the largest force is at a limit");
    let got = a.force_n.norm();
    assert!(
        angle_between_deg(a.force_n, u) < 0.01 && a.residual_n < 1e-6 * got,
        "{what}: not along the direction: {a:?}"
    );
    let rel = (got - oracle) / oracle;
    assert!(
        rel.abs() <= 0.005,
        "{what}: largest force {got:e} N, oracle {oracle:e} N ({:+.2} %), currents {:?}",
        rel * 100.0,
        a.currents
    );
    rel
}

#[test]
fn largest_force_agrees_with_a_multi_start_search_every_degree_cold_and_warm() {
    let m = model();
    for &(x, y) in &SWEEP_POINTS {
        let map = map_at(&m, x, y);
        let mut warm = AllocatorKind::Optimal.build();
        let mut cold = AllocatorKind::Optimal.build();
        let mut after_allocate = AllocatorKind::Optimal.build();
        for deg in 0..360 {
            let u = unit(deg as f64);
            let oracle = oracle_max_force_n(&map, u);
            let what = format!("({x}, {y}) um at {deg} deg");
            cold.reset();
            check_largest(
                &cold.max_force(&map, u),
                u,
                oracle,
                &format!("{what}, cold"),
            );
            check_largest(
                &warm.max_force(&map, u),
                u,
                oracle,
                &format!("{what}, warm"),
            );
            // Warm from an allocation (as the loop runs it): a request, then the query.
            after_allocate.allocate(&map, u * 0.5 * oracle);
            check_largest(
                &after_allocate.max_force(&map, u),
                u,
                oracle,
                &format!("{what}, after an allocation"),
            );
        }
    }
}

/// Regression (issue 14 item 6): the whole 256 x 192 x 72 map on both backends disagreed on 129
/// of its 3.5 million cell directions by more than 0.1 %, up to 24 % (cell (14, 96), 0 deg: the
/// CPU path, which is the allocator's query, gave 282 um/s where its neighbours at 5 deg gave
/// 342 and wgpu 350). At those cells the query must agree with the independent search.
#[test]
fn largest_force_agrees_with_the_search_where_the_whole_map_found_it_short() {
    let m = model();
    let grid = microsteer::planning::GridSpec::new(
        microsteer::planning::GridBounds::camera_view(&Config::default().camera),
        256,
        192,
    )
    .unwrap();
    let cases = [
        (14, 96, 0.0),
        (24, 179, 5.0),
        (216, 36, 85.0),
        (40, 28, 95.0),
        (250, 177, 175.0),
        (144, 2, 185.0),
        (18, 2, 265.0),
        (237, 3, 275.0),
        (119, 1, 355.0),
    ];
    for (i, j, deg) in cases {
        let p = grid.centre_um(microsteer::planning::Cell::new(i, j));
        let map = map_at(&m, p.x, p.y);
        let u = unit(deg);
        let oracle = oracle_max_force_n(&map, u);
        let mut cold = AllocatorKind::Optimal.build();
        check_largest(
            &cold.max_force(&map, u),
            u,
            oracle,
            &format!(
                "cell ({i}, {j}) at ({:.2}, {:.2}) um, {deg} deg, cold",
                p.x, p.y
            ),
        );
    }
}

#[test]
fn a_feasible_request_is_never_reported_saturated() {
    let m = model();
    // The regression: 1.6 one-coil forces at 45 deg at the centre (the largest there is about
    // 2.1) was answered with 1.41 and `saturated`.
    let map = map_at(&m, 0.0, 0.0);
    let request = unit(45.0) * 1.6 * map.one_coil_force_n();
    let a = AllocatorKind::Optimal.build().allocate(&map, request);
    assert!(
        !a.saturated && (a.force_n - request).norm() < 1e-3 * request.norm(),
        "1.6 one-coil forces at 45 deg: {:.3} delivered, saturated {}",
        a.force_n.norm() / map.one_coil_force_n(),
        a.saturated
    );
    // Every 5 degrees at several points, cold and warm, at 99 % of what some currents give
    // (the oracle's value, a lower bound of the largest force).
    for &(x, y) in &SWEEP_POINTS {
        let map = map_at(&m, x, y);
        let mut warm = AllocatorKind::Optimal.build();
        for deg in (0..360).step_by(5) {
            let u = unit(deg as f64);
            let request = u * 0.99 * oracle_max_force_n(&map, u);
            for (how, a) in [
                (
                    "cold",
                    AllocatorKind::Optimal.build().allocate(&map, request),
                ),
                ("warm", warm.allocate(&map, request)),
            ] {
                assert!(within_limits(&a));
                assert!(
                    !a.saturated && (a.force_n - request).norm() < 1e-2 * request.norm(),
                    "({x}, {y}) um at {deg} deg, {how}: asked {:e} N, got {:e} N, saturated {}",
                    request.norm(),
                    a.force_n.norm(),
                    a.saturated
                );
            }
        }
    }
}

#[test]
fn cli_largest_speed_at_the_centre_along_the_diagonal() {
    // The reported case: 270.8 um/s with currents [0.8, -0.8, -0.8, 0]; the coils give about
    // 406 um/s there.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args([
            "allocate",
            "--x-um",
            "0",
            "--y-um",
            "0",
            "--direction-deg",
            "45",
            "--max",
            "--json",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run microsteer");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let vel: Vec<f64> = v["velocity_um_s"]
        .as_array()
        .expect("velocity_um_s")
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    let speed = vel[0].hypot(vel[1]);
    let angle = vel[1].atan2(vel[0]).to_degrees();
    assert!(
        (400.0..415.0).contains(&speed) && (angle - 45.0).abs() < 0.01,
        "{speed} um/s at {angle} deg: {v}"
    );
    let currents = v["currents_a"].as_array().expect("currents_a");
    assert!(currents
        .iter()
        .all(|c| c.as_f64().unwrap().abs() <= 0.8 + 1e-12));
}
