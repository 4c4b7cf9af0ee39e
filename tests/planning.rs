//! Motion planning: property tests on random obstacle maps (paths avoid every obstacle, octile
//! A* costs what Dijkstra costs on the same graph, smoothing and any-angle never cost more and
//! never cross an obstacle), closed-loop runs of the combined planner on a point bead (the thesis
//! Fig. 14 trap, moving obstacles), and the `microsteer plan` command.

use std::process::Command;

use microsteer::config::{Config, PlanningConfig, RigConfig};
use microsteer::geometry::RigPointUm;
use microsteer::planning::{
    Cell, CombinedPlanner, GridBounds, GridSpec, Heuristic, MoveSpeeds, Objective, Obstacle,
    ObstacleLimits, ObstacleMotion, PathPlanner, PlanError, PlanOptions, PlannerMode, Smoothing,
    StepStatus, TimeModel, WeightMap,
};
use proptest::prelude::*;

fn view() -> GridBounds {
    GridBounds::camera_view(&Config::default().camera)
}

const LIMITS: ObstacleLimits = ObstacleLimits {
    half_width_um: 5000.0,
    max_count: 32,
};

/// Distance from `c` to the segment a-b, written here again so the check does not lean on the
/// planner's own geometry.
fn distance_to_segment(c: [f64; 2], a: RigPointUm, b: RigPointUm) -> f64 {
    let (dx, dy) = (b.x - a.x, b.y - a.y);
    let len2 = dx * dx + dy * dy;
    let t = if len2 == 0.0 {
        0.0
    } else {
        (((c[0] - a.x) * dx + (c[1] - a.y) * dy) / len2).clamp(0.0, 1.0)
    };
    ((a.x + t * dx - c[0]).powi(2) + (a.y + t * dy - c[1]).powi(2)).sqrt()
}

fn assert_avoids(path: &[RigPointUm], obstacles: &[Obstacle]) {
    for w in path.windows(2) {
        for (k, o) in obstacles.iter().enumerate() {
            let d = distance_to_segment([o.x_um, o.y_um], w[0], w[1]);
            assert!(
                d >= o.radius_um - 1e-6,
                "segment {:?}-{:?} enters obstacle {k} ({o:?}): distance {d}",
                w[0],
                w[1]
            );
        }
    }
}

/// Dijkstra of the `pathfinding` crate on the same move graph.
fn dijkstra_cost(map: &WeightMap, start: Cell, goal: Cell) -> Option<u64> {
    let t = map.index(goal);
    pathfinding::directed::dijkstra::dijkstra(
        &map.index(start),
        |&n| map.neighbours(n),
        |&n| n == t,
    )
    .map(|(_, c)| c as u64)
}

/// The time objective's model from the force-authority map of the default rig (CPU path, once).
fn time_model() -> TimeModel {
    use microsteer::authority::{AuthorityMap, CpuAuthority};
    static MAP: std::sync::OnceLock<std::sync::Arc<AuthorityMap>> = std::sync::OnceLock::new();
    let config = Config::default();
    let map = MAP.get_or_init(|| {
        let model = microsteer::config::force_model(&config).unwrap();
        let limit = config.coils.max_current_a;
        std::sync::Arc::new(
            AuthorityMap::over_camera_view(&model, &config.camera, limit, &CpuAuthority).unwrap(),
        )
    });
    TimeModel {
        field: map.clone(),
        cruise_um_s: config.control.follower.cruise_um_s,
        margin: config.control.follower.speed_margin,
    }
}

/// The least time-objective cost [s] from `start` to `goal` by Dijkstra (the `pathfinding`
/// crate, on picoseconds) over the same moves and costs as `TimeAStar`: an independent oracle.
fn time_dijkstra(map: &WeightMap, speeds: &MoveSpeeds, start: Cell, goal: Cell) -> Option<f64> {
    let t = map.index(goal);
    pathfinding::directed::dijkstra::dijkstra(
        &map.index(start),
        |&n| {
            let bits = map.legal_moves(n);
            (0..8).filter(move |d| bits & (1 << d) != 0).map(move |d| {
                let m = map.neighbour(n, d);
                let free = if d < 4 { 100.0 } else { 140.0 };
                let s = speeds.move_time_s(map.cell(n), d) * map.move_cost(m, d) as f64 / free;
                (m, (s * 1e12).round() as u64)
            })
        },
        |&n| n == t,
    )
    .map(|(_, ps)| ps as f64 * 1e-12)
}

fn obstacle_strategy() -> impl Strategy<Value = Obstacle> {
    (
        -1200.0..1200.0f64,
        -900.0..900.0f64,
        5.0..300.0f64,
        0.0..200.0f64,
    )
        .prop_map(|(x, y, r, b)| Obstacle::fixed(x, y, r, b))
}

fn point_strategy() -> impl Strategy<Value = RigPointUm> {
    (-1190.0..1190.0f64, -890.0..890.0f64).prop_map(|(x, y)| RigPointUm::new(x, y))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn random_maps_paths_are_safe_optimal_and_smoothing_never_costs_more(
        obstacles in prop::collection::vec(obstacle_strategy(), 0..10),
        from in point_strategy(),
        to in point_strategy(),
        w in 8u32..64,
        h in 6u32..48,
    ) {
        let grid = GridSpec::new(view(), w, h).unwrap();
        let mut planner = PathPlanner::new(grid, 100, LIMITS);
        planner.set_obstacles(&obstacles, 0.0).unwrap();
        let octile = planner.plan(from, to, PlanOptions { heuristic: Heuristic::Octile, smoothing: Smoothing::None, ..Default::default() });
        let raw = match octile {
            Ok(plan) => plan,
            Err(PlanError::Unreachable { .. }) => {
                // Dijkstra agrees there is no path (the start may have been moved out of a wall).
                let goal = grid.nearest_cell(to).unwrap();
                let map = planner.map();
                let start = grid.nearest_cell(from).unwrap();
                let start = if map.is_walkable(start) { start } else { map.nearest_walkable(start, from).unwrap() };
                prop_assert_eq!(dijkstra_cost(map, start, goal), None);
                return Ok(());
            }
            Err(PlanError::GoalInsideObstacle { .. } | PlanError::NoFreeCell) => return Ok(()),
            Err(e) => panic!("unexpected {e}"),
        };
        let map = planner.map().clone();
        let cells = &raw.cells;
        // A path of legal moves through walkable cells, costing what A* says.
        prop_assert!(cells.iter().all(|&c| map.is_walkable(c)));
        let tenths = map.path_cost_tenths(cells).expect("legal moves");
        prop_assert!((tenths as f64 / 10.0 - raw.cost).abs() < 1e-9);
        assert_avoids(&raw.waypoints_um, &obstacles);
        // Octile A* is optimal: Dijkstra on the same graph finds the same cost.
        let (start, goal) = (cells[0], *cells.last().unwrap());
        prop_assert_eq!(dijkstra_cost(&map, start, goal), Some(tenths));
        // So does Chebyshev; the inadmissible ones are never cheaper.
        for heuristic in Heuristic::ALL {
            let plan = planner.plan(from, to, PlanOptions { heuristic, smoothing: Smoothing::None, ..Default::default() }).unwrap();
            assert_avoids(&plan.waypoints_um, &obstacles);
            if matches!(heuristic, Heuristic::Octile | Heuristic::Chebyshev) {
                prop_assert!((plan.cost - raw.cost).abs() < 1e-9, "{} {} vs {}", heuristic, plan.cost, raw.cost);
            } else {
                prop_assert!(plan.cost >= raw.cost - 1e-9);
            }
        }
        // Smoothing and the any-angle search: clear of every obstacle, never costlier.
        for smoothing in [Smoothing::LineOfSight, Smoothing::AnyAngle] {
            let plan = planner.plan(from, to, PlanOptions { heuristic: Heuristic::Octile, smoothing, ..Default::default() }).unwrap();
            assert_avoids(&plan.waypoints_um, &obstacles);
            prop_assert!(map.polyline_clear(&plan.cells));
            prop_assert!(plan.cost <= raw.cost + 1e-6, "{} {} > {}", smoothing, plan.cost, raw.cost);
            prop_assert_eq!(plan.cells.first(), Some(&start));
            prop_assert_eq!(plan.cells.last(), Some(&goal));
        }
        // The time objective (issue 14): legal moves clear of every obstacle, optimal on the
        // time graph (Dijkstra agrees), never slower than the shortest path under its own cost,
        // and smoothing that keeps the objective never costs more.
        let model = time_model();
        planner.set_time_model(Some(model.clone()));
        let time = |smoothing| PlanOptions { objective: Objective::Time, smoothing, ..Default::default() };
        let quick_raw = planner.plan(from, to, time(Smoothing::None)).unwrap();
        prop_assert!(map.path_cost_tenths(&quick_raw.cells).is_some());
        assert_avoids(&quick_raw.waypoints_um, &obstacles);
        let cost_s = quick_raw.time_cost_s.unwrap();
        let oracle = time_dijkstra(&map, &MoveSpeeds::new(&model, &grid), start, goal).unwrap();
        prop_assert!((cost_s - oracle).abs() <= 1e-9 * (1.0 + oracle), "{} vs {}", cost_s, oracle);
        let shortest_s: f64 = raw.cells.windows(2)
            .map(|w| microsteer::planning::time_objective::segment_time_cost(&map, &model, w[0], w[1]))
            .sum();
        prop_assert!(cost_s <= shortest_s * (1.0 + 1e-12), "{} > {}", cost_s, shortest_s);
        let quick = planner.plan(from, to, time(Smoothing::LineOfSight)).unwrap();
        assert_avoids(&quick.waypoints_um, &obstacles);
        prop_assert!(map.polyline_clear(&quick.cells));
        prop_assert!(quick.time_cost_s.unwrap() <= cost_s * (1.0 + 1e-12) + 1e-9);
        prop_assert_eq!(quick.cells.first(), Some(&start));
        prop_assert_eq!(quick.cells.last(), Some(&goal));
        let predicted = model.polyline_time_s(&quick.waypoints_um);
        prop_assert_eq!(quick.predicted_time_s, Some(predicted));
        prop_assert_eq!(planner.plan(from, to, time(Smoothing::AnyAngle)).unwrap_err(), PlanError::AnyAngleTime);
    }
}

#[test]
fn default_grid_is_64_by_48_over_the_camera_view() {
    let planner =
        PathPlanner::from_settings(&PlanningConfig::default(), &RigConfig::default(), view())
            .unwrap();
    let g = planner.grid();
    assert_eq!((g.width_cells(), g.height_cells()), (64, 48));
    assert!((g.dx_um() - 1024.0 * 2.34 / 64.0).abs() < 1e-9);
    assert_eq!(
        g.centre_um(Cell::new(0, 0)),
        RigPointUm::new(-1198.08 + 0.5 * g.dx_um(), -898.56 + 0.5 * g.dy_um())
    );
}

#[test]
fn start_inside_an_obstacle_moves_out_and_a_walled_goal_is_an_error() {
    let mut planner =
        PathPlanner::from_settings(&PlanningConfig::default(), &RigConfig::default(), view())
            .unwrap();
    planner
        .set_obstacles(&[Obstacle::fixed(-500.0, 0.0, 150.0, 50.0)], 0.0)
        .unwrap();
    let plan = planner
        .plan(
            RigPointUm::new(-500.0, 0.0),
            RigPointUm::new(500.0, 0.0),
            PlanOptions::default(),
        )
        .unwrap();
    assert!(plan.start_moved);
    assert!((plan.waypoints_um[0] - RigPointUm::new(-500.0, 0.0)).norm() > 150.0);
    // A ring of obstacles around the goal: no path, a clear error, no hang.
    let ring: Vec<Obstacle> = (0..16)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            Obstacle::fixed(500.0 + 300.0 * a.cos(), 300.0 * a.sin(), 80.0, 20.0)
        })
        .collect();
    planner.set_obstacles(&ring, 0.0).unwrap();
    let err = planner
        .plan(
            RigPointUm::new(-900.0, 0.0),
            RigPointUm::new(500.0, 0.0),
            PlanOptions::default(),
        )
        .unwrap_err();
    assert!(matches!(err, PlanError::Unreachable { .. }), "{err}");
    assert!(err.to_string().contains("unreachable"), "{err}");
    let err = planner
        .plan(
            RigPointUm::new(-900.0, 0.0),
            RigPointUm::new(500.0, 300.0),
            PlanOptions::default(),
        )
        .unwrap_err();
    assert!(matches!(err, PlanError::GoalInsideObstacle { .. }), "{err}");
}

/// A point bead that moves at `speed_um_s` times the planner's request, ticked at 30 Hz.
struct Run {
    positions: Vec<RigPointUm>,
    statuses: Vec<StepStatus>,
    stuck: bool,
    escaped: bool,
    replans: usize,
    min_clearance_um: f64,
}

fn run(
    config: &Config,
    from: RigPointUm,
    to: RigPointUm,
    obstacles: &[Obstacle],
    seconds: f64,
) -> Run {
    let mut planner = CombinedPlanner::new(&config.planning, &config.rig, view()).unwrap();
    planner.set_goal(to).unwrap();
    let (dt, speed) = (1.0 / 30.0, 150.0);
    let mut p = from;
    let mut out = Run {
        positions: vec![p],
        statuses: Vec::new(),
        stuck: false,
        escaped: false,
        replans: 0,
        min_clearance_um: f64::INFINITY,
    };
    let ticks = (seconds / dt) as usize;
    for k in 0..ticks {
        let t = k as f64 * dt;
        let step = planner.update(p, obstacles, t).unwrap();
        out.statuses.push(step.status);
        out.stuck |= step.stuck;
        out.escaped |= step.escaping;
        out.replans += step.replanned as usize;
        assert!(step.request.norm() <= 1.0 + 1e-12);
        for o in obstacles {
            let c = o.at(t);
            out.min_clearance_um = out
                .min_clearance_um
                .min((p - c.centre_um()).norm() - c.radius_um);
        }
        if step.status == StepStatus::Arrived {
            break;
        }
        p += step.request * speed * dt;
        out.positions.push(p);
    }
    out
}

/// Thesis Fig. 14: a cup of obstacles between the bead and its target.
fn cup() -> Vec<Obstacle> {
    [
        (0.0, -220.0),
        (0.0, 0.0),
        (0.0, 220.0),
        (-200.0, -380.0),
        (-200.0, 380.0),
    ]
    .iter()
    .map(|&(x, y)| Obstacle::fixed(x, y, 120.0, 117.0))
    .collect()
}

#[test]
fn potential_field_gets_stuck_in_the_cup_says_so_and_escapes_with_astar() {
    let mut config = Config::default();
    config.planning.mode = PlannerMode::Potential;
    let r = run(
        &config,
        RigPointUm::new(-700.0, 0.0),
        RigPointUm::new(700.0, 0.0),
        &cup(),
        90.0,
    );
    assert!(r.stuck, "the bead should be caught in the local minimum");
    assert!(r.escaped);
    assert_eq!(
        r.statuses.last(),
        Some(&StepStatus::Arrived),
        "ended at {:?}",
        r.positions.last()
    );
}

#[test]
fn combined_planner_goes_round_the_cup_without_touching_it() {
    let r = run(
        &Config::default(),
        RigPointUm::new(-700.0, 0.0),
        RigPointUm::new(700.0, 0.0),
        &cup(),
        60.0,
    );
    assert_eq!(
        r.statuses.last(),
        Some(&StepStatus::Arrived),
        "ended at {:?}",
        r.positions.last()
    );
    assert!(!r.stuck);
    assert!(r.min_clearance_um > 0.0, "clearance {}", r.min_clearance_um);
    assert_eq!(r.replans, 1, "static obstacles: one plan");
}

#[test]
fn moving_obstacles_trigger_replanning_and_are_avoided() {
    let mut crossing = Obstacle::fixed(0.0, 0.0, 150.0, 117.0);
    crossing.motion = ObstacleMotion::Sinusoidal {
        amplitude_x_um: 0.0,
        amplitude_y_um: 400.0,
        period_s: 20.0,
        phase_rad: 0.0,
    };
    let mut drifting = Obstacle::fixed(500.0, 400.0, 100.0, 117.0);
    drifting.motion = ObstacleMotion::Linear {
        vx_um_s: -10.0,
        vy_um_s: -15.0,
    };
    let obstacles = [
        crossing,
        drifting,
        Obstacle::fixed(-500.0, -300.0, 120.0, 117.0),
    ];
    let r = run(
        &Config::default(),
        RigPointUm::new(-900.0, 0.0),
        RigPointUm::new(900.0, 100.0),
        &obstacles,
        60.0,
    );
    assert_eq!(
        r.statuses.last(),
        Some(&StepStatus::Arrived),
        "ended at {:?}",
        r.positions.last()
    );
    assert!(r.replans > 3, "replans {}", r.replans);
    assert!(r.min_clearance_um > 0.0, "clearance {}", r.min_clearance_um);
}

#[test]
fn planner_refuses_bad_input_with_named_errors() {
    let config = Config::default();
    let mut planner = CombinedPlanner::new(&config.planning, &config.rig, view()).unwrap();
    assert!(planner
        .set_goal(RigPointUm::new(5000.0, 0.0))
        .unwrap_err()
        .to_string()
        .contains("goal"));
    planner.set_goal(RigPointUm::new(100.0, 0.0)).unwrap();
    let bad = [Obstacle::fixed(0.0, 0.0, f64::NAN, 1.0)];
    let e = planner
        .update(RigPointUm::new(0.0, 0.0), &bad, 0.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("radius_um"), "{e}");
    let too_many = vec![Obstacle::fixed(0.0, 0.0, 1.0, 1.0); config.planning.max_obstacles + 1];
    let e = planner
        .update(RigPointUm::new(0.0, 0.0), &too_many, 0.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("max_obstacles"), "{e}");
    let e = planner
        .update(RigPointUm::new(f64::NAN, 0.0), &[], 0.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("position"), "{e}");
    let step = planner
        .update(RigPointUm::new(90.0, 0.0), &[], 0.0)
        .unwrap();
    assert_eq!(step.status, StepStatus::Arrived);
    assert_eq!(step.request.norm(), 0.0);
}

fn microsteer(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

#[test]
fn plan_command_prints_the_path_and_exits_2_on_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("obstacles.json");
    std::fs::write(
        &file,
        r#"[{"x_um": 0, "y_um": 0, "radius_um": 200, "boundary_um": 117},
            {"x_um": -500, "y_um": 300, "radius_um": 150, "boundary_um": 117}]"#,
    )
    .unwrap();
    let f = file.to_str().unwrap();
    let out = microsteer(&[
        "plan",
        "--obstacles",
        f,
        "--from",
        "-1000,-700",
        "--to",
        "1000,700",
        "--json",
        "--repeat",
        "3",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["path_um"].as_array().unwrap().len() >= 2);
    assert!(v["cost"].as_f64().unwrap() > 0.0);
    assert!(v["expanded"].as_u64().unwrap() > 0);
    assert!(v["median_ms"].as_f64().unwrap() >= 0.0);
    assert_eq!(v["objective"], "distance");
    // --objective time: the quickest path at the map's speeds, and its predicted time beside the
    // shortest path's (both objectives report it).
    let out = microsteer(&[
        "plan",
        "--obstacles",
        f,
        "--from",
        "-1000,-700",
        "--to",
        "1000,700",
        "--json",
        "--objective",
        "time",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let q: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(q["objective"], "time");
    let (t_short, t_quick) = (
        v["predicted_time_s"].as_f64().unwrap(),
        q["predicted_time_s"].as_f64().unwrap(),
    );
    assert!(t_quick < t_short, "{t_quick} vs {t_short}");
    assert!(v["length_um"].as_f64().unwrap() <= q["length_um"].as_f64().unwrap() + 1e-6);
    let out = microsteer(&[
        "plan",
        "--obstacles",
        f,
        "--from",
        "-1000,-700",
        "--to",
        "0,0",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no path"));
    for bad in [
        vec!["--grid", "2000x10"],
        vec!["--heuristic", "astar"],
        vec!["--smooth", "spline"],
        vec!["--objective", "fastest"],
        vec!["--objective", "time", "--smooth", "any-angle"],
        vec!["--to", "9000,0"],
    ] {
        let mut args = vec![
            "plan",
            "--obstacles",
            f,
            "--from",
            "-1000,-700",
            "--to",
            "1000,700",
        ];
        args.extend(bad.iter());
        let out = microsteer(&args);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{bad:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    std::fs::write(
        &file,
        r#"[{"x_um": 0, "y_um": 0, "radius_um": -1, "boundary_um": 1}]"#,
    )
    .unwrap();
    let out = microsteer(&[
        "plan",
        "--obstacles",
        f,
        "--from",
        "-1000,-700",
        "--to",
        "1000,700",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("radius_um"));
}
