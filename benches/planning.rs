//! Motion planning speed: our A* against the `pathfinding` crate's `astar` on identical maps,
//! costs (the weight map's integer 10/14 + weight moves, in tenths) and heuristic (octile), at
//! 64 x 48, 256 x 192 and 1024 x 768 cells over the camera view, with obstacles. Also the weight
//! map rebuild, smoothing, the any-angle search and one combined-planner tick; and A* with the
//! time objective (issue 14) against the distance objective on the same maps (`objective/`), both
//! through `PathPlanner::plan` (search and smoothing).
//!
//! Run: `cargo bench --bench planning`. Expanded nodes and costs are printed before timing.

use std::cell::Cell as StdCell;
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use microsteer::config::Config;
use microsteer::geometry::RigPointUm;
use microsteer::planning::heuristic::octile;
use microsteer::planning::{
    smooth_line_of_sight, AStar, Cell, Circle, CombinedPlanner, GridBounds, GridSpec, Heuristic,
    Obstacle, ThetaStar, WeightMap,
};

const SIZES: [(u32, u32); 3] = [(64, 48), (256, 192), (1024, 768)];

/// The same physical scene at every grid size: a barrier of overlapping obstacles across the
/// middle of the view with a gap near the top, and 14 scattered obstacles (radius 50-150 um,
/// the thesis's 117 um boundary), start and goal in opposite corners.
fn scene() -> Vec<Obstacle> {
    let mut out = Vec::new();
    let mut y = -900.0;
    while y < 450.0 {
        out.push(Obstacle::fixed(-100.0, y, 90.0, 117.0));
        y += 120.0;
    }
    let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    while out.len() < 12 + 14 {
        let x = -1000.0 + 2000.0 * next();
        let y = -750.0 + 1500.0 * next();
        let r = 50.0 + 100.0 * next();
        if (x + 1150.0).hypot(y + 850.0) < 400.0 || (x - 1150.0).hypot(y - 850.0) < 400.0 {
            continue;
        }
        out.push(Obstacle::fixed(x, y, r, 117.0));
    }
    out
}

fn bounds() -> GridBounds {
    GridBounds::camera_view(&Config::default().camera)
}

fn setup(w: u32, h: u32) -> (WeightMap, Cell, Cell) {
    let grid = GridSpec::new(bounds(), w, h).expect("grid");
    let circles: Vec<Circle> = scene().iter().map(|o| o.at(0.0)).collect();
    let mut map = WeightMap::new(grid, 100);
    map.rebuild(&circles);
    let start = grid
        .nearest_cell(RigPointUm::new(-1150.0, -850.0))
        .expect("start");
    let goal = grid
        .nearest_cell(RigPointUm::new(1150.0, 850.0))
        .expect("goal");
    (map, start, goal)
}

/// pathfinding's astar on the same graph (the map's neighbour walk) and heuristic.
fn baseline(map: &WeightMap, start: Cell, goal: Cell, expanded: &StdCell<u32>) -> Option<u32> {
    let (s, t) = (map.index(start), map.index(goal));
    let stride = map.stride();
    let (gi, gj) = (t % stride, t / stride);
    pathfinding::directed::astar::astar(
        &s,
        |&n| {
            expanded.set(expanded.get() + 1);
            map.neighbours(n)
        },
        |&n| {
            octile(
                ((n % stride).abs_diff(gi)) as u32,
                ((n / stride).abs_diff(gj)) as u32,
            )
        },
        |&n| n == t,
    )
    .map(|(_, cost)| cost)
}

fn astar_vs_pathfinding(c: &mut Criterion) {
    let mut group = c.benchmark_group("astar_octile");
    for (w, h) in SIZES {
        let (map, start, goal) = setup(w, h);
        let mut ours = AStar::new();
        let mut path = Vec::new();
        let stats = ours
            .search(&map, start, goal, Heuristic::Octile, &mut path)
            .expect("a path exists");
        let theirs_expanded = StdCell::new(0);
        let theirs = baseline(&map, start, goal, &theirs_expanded).expect("a path exists");
        assert_eq!(
            stats.cost_tenths, theirs as u64,
            "same graph, same optimal cost"
        );
        eprintln!(
            "{w}x{h}: cost {} (thesis units), path {} cells; expanded: microsteer {}, pathfinding {}",
            stats.cost_tenths as f64 / 10.0,
            path.len(),
            stats.expanded,
            theirs_expanded.get()
        );
        if w >= 1024 {
            group.sample_size(10);
        } else if w >= 256 {
            group.sample_size(30);
        }
        group.bench_function(BenchmarkId::new("microsteer", format!("{w}x{h}")), |b| {
            b.iter(|| {
                ours.search(
                    &map,
                    black_box(start),
                    black_box(goal),
                    Heuristic::Octile,
                    &mut path,
                )
                .map(|s| s.cost_tenths)
            })
        });
        group.bench_function(BenchmarkId::new("pathfinding", format!("{w}x{h}")), |b| {
            let e = StdCell::new(0);
            b.iter(|| baseline(&map, black_box(start), black_box(goal), &e))
        });
    }
    group.finish();
}

fn around_the_search(c: &mut Criterion) {
    let mut group = c.benchmark_group("planning");
    let circles: Vec<Circle> = scene().iter().map(|o| o.at(0.0)).collect();
    for (w, h) in SIZES {
        let (mut map, _, _) = setup(w, h);
        group.bench_function(
            BenchmarkId::new("weight_map_rebuild", format!("{w}x{h}")),
            |b| b.iter(|| map.rebuild(black_box(&circles))),
        );
    }
    let (map, start, goal) = setup(64, 48);
    let mut astar = AStar::new();
    let (mut path, mut smooth) = (Vec::new(), Vec::new());
    astar
        .search(&map, start, goal, Heuristic::Octile, &mut path)
        .expect("path");
    group.bench_function("los_smoothing/64x48", |b| {
        b.iter(|| smooth_line_of_sight(&map, black_box(&path), &mut smooth))
    });
    let mut theta = ThetaStar::new();
    group.bench_function("any_angle/64x48", |b| {
        b.iter(|| {
            theta
                .search(&map, black_box(start), goal, &mut smooth)
                .map(|s| s.cost_tenths)
        })
    });
    // One tick of the combined planner with the obstacles moving enough to force a replan.
    let config = Config::default();
    let mut planner =
        CombinedPlanner::new(&config.planning, &config.rig, bounds()).expect("planner");
    planner
        .set_goal(RigPointUm::new(1150.0, 850.0))
        .expect("goal");
    let obstacles = scene();
    let mut moved = obstacles.clone();
    let mut t = 0.0;
    group.bench_function("combined_tick_replan/64x48", |b| {
        b.iter(|| {
            t += 1.0;
            let shift = if (t as u64) % 2 == 0 { 0.0 } else { 20.0 };
            for (m, o) in moved.iter_mut().zip(&obstacles) {
                m.x_um = o.x_um + shift;
            }
            planner.update(RigPointUm::new(-1150.0, -850.0), &moved, t)
        })
    });
    // A tick that does not replan: obstacles still, the bead moving (so it is never stuck).
    group.bench_function("combined_tick_steady/64x48", |b| {
        b.iter(|| {
            t += 1.0 / 30.0;
            let x = if (t * 30.0) as u64 % 2 == 0 {
                -1150.0
            } else {
                -1100.0
            };
            planner.update(RigPointUm::new(x, -850.0), &moved, t)
        })
    });
    group.finish();
}

/// The time objective against the distance objective: the same scene, start and goal, the
/// planner's own search and smoothing, the time model from the force-authority map of the
/// default rig (CPU path, computed once before timing).
fn objective(c: &mut Criterion) {
    use microsteer::authority::{AuthorityMap, CpuAuthority};
    use microsteer::planning::{Objective, PathPlanner, PlanOptions, TimeModel};
    use std::sync::Arc;
    let config = Config::default();
    let model = microsteer::config::force_model(&config).expect("force model");
    let speeds = Arc::new(
        AuthorityMap::over_camera_view(
            &model,
            &config.camera,
            config.coils.max_current_a,
            &CpuAuthority,
        )
        .expect("authority map"),
    );
    let mut group = c.benchmark_group("objective");
    for (w, h) in SIZES {
        let grid = GridSpec::new(bounds(), w, h).expect("grid");
        let limits = microsteer::planning::obstacle_limits(&config.planning, &config.rig);
        let mut planner = PathPlanner::new(grid, 100, limits);
        planner.set_obstacles(&scene(), 0.0).expect("scene");
        planner.set_time_model(Some(TimeModel {
            field: speeds.clone(),
            cruise_um_s: config.control.follower.cruise_um_s,
            margin: config.control.follower.speed_margin,
        }));
        let (from, to) = (
            RigPointUm::new(-1150.0, -850.0),
            RigPointUm::new(1150.0, 850.0),
        );
        for objective in [Objective::Distance, Objective::Time] {
            let options = PlanOptions {
                objective,
                ..PlanOptions::default()
            };
            let p = planner.plan(from, to, options).expect("plan");
            println!(
                "objective {objective} {w}x{h}: expanded {}, length {:.0} um, predicted {:.3} s",
                p.expanded,
                p.length_um,
                p.predicted_time_s.unwrap_or(f64::NAN)
            );
            group.bench_function(
                BenchmarkId::new(objective.name(), format!("{w}x{h}")),
                |b| {
                    b.iter(|| {
                        planner
                            .plan(black_box(from), to, options)
                            .map(|p| p.expanded)
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(benches, astar_vs_pathfinding, around_the_search, objective);
criterion_main!(benches);
