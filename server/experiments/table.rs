//! The table of the thesis's experiments: what each run asks of the bead, the ideal shape it
//! is measured against, its setups and durations, the thesis's own figures and the goal a run
//! passes. Everything run from it is simulated; the thesis's figures are measurements on the
//! real rig and are quoted beside them.
//!
//! Geometry (rig frame, um; all inside the 2.4 x 1.8 mm view with at least 250 um margin):
//! step from (-400, -300) to (400, 300); circle of radius 600 about the centre (36 waypoints);
//! figure-eight 1600 x 1000 (48 waypoints); square of side 1000, clockwise from the top-left
//! corner (thesis Fig. 9); the planning scenes are listed in [`experiments`].

use nalgebra::Vector2;

use super::metrics::RunMetrics;
use super::setups::Setup;
use crate::control::path::presets;
use crate::control::{Path, SwitchRule};
use crate::planning::Obstacle;

/// What the bead is asked to do.
#[derive(Clone, Debug)]
pub enum Task {
    Step {
        target: Vector2<f64>,
        /// The steady state is measured from this time [s]; `None`: the later of half the run
        /// and its last 20 s.
        steady_from_s: Option<f64>,
    },
    Follow {
        path: Path,
    },
    /// The potential field alone (thesis III-A) towards the target.
    Potential {
        target: Vector2<f64>,
        obstacles: Vec<Obstacle>,
    },
    /// A* around the obstacles, then follow the planned path (thesis III-B).
    Astar {
        target: Vector2<f64>,
        obstacles: Vec<Obstacle>,
    },
    /// A* waypoints as sub-targets of the field (thesis III-C); `moving` replaces the obstacles
    /// `after_s` seconds in (the thesis's obstacle that has moved after planning).
    Combined {
        target: Vector2<f64>,
        obstacles: Vec<Obstacle>,
        moving: Vec<Obstacle>,
        after_s: f64,
    },
}

impl Task {
    /// The obstacles the run starts with.
    pub fn obstacles(&self) -> Vec<Obstacle> {
        match self {
            Task::Potential { obstacles, .. }
            | Task::Astar { obstacles, .. }
            | Task::Combined { obstacles, .. } => obstacles.clone(),
            _ => Vec::new(),
        }
    }
}

/// The ideal shape an experiment's waypoints stand for, which the shape error is measured
/// against (the waypoints' polygon is the commanded path, the cross-track error's reference).
#[derive(Clone, Debug)]
pub enum IdealShape {
    /// A point: the step's target, a planner's goal [um].
    Point(Vector2<f64>),
    /// A circle [um].
    Circle {
        centre: Vector2<f64>,
        radius_um: f64,
    },
    /// A curve, as a dense polyline (the figure-eight).
    Curve(Path),
    /// The commanded path itself (the square's edges).
    Polygon(Path),
}

impl IdealShape {
    /// Distance of `p` from the shape [um].
    pub fn distance_um(&self, p: Vector2<f64>) -> f64 {
        match self {
            IdealShape::Point(q) => (p - q).norm(),
            IdealShape::Circle { centre, radius_um } => ((p - centre).norm() - radius_um).abs(),
            IdealShape::Curve(path) | IdealShape::Polygon(path) => path.distance_um(p),
        }
    }

    /// Signed error for the error plots: distance from the point, radius error of a circle
    /// (positive outside), distance from a curve or polygon [um].
    pub fn signed_error_um(&self, p: Vector2<f64>) -> f64 {
        match self {
            IdealShape::Circle { centre, radius_um } => (p - centre).norm() - radius_um,
            other => other.distance_um(p),
        }
    }
}

/// What a run must do to pass (the goals of issues 4, 15 and 26; a run that faulted fails).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Goal {
    /// The step settles and its steady-state 2-D maximum error stays within this [um].
    Step { max_error_2d_um: f64 },
    /// A path at `speed_to_limit` (the honest one) of at least this, within this RMS
    /// cross-track error of the commanded path [um].
    Track {
        min_speed_to_limit: f64,
        max_rms_cross_track_um: f64,
    },
    /// A path at this mean speed at least [um/s], within this RMS cross-track error [um].
    Speed {
        min_mean_speed_um_s: f64,
        max_rms_cross_track_um: f64,
    },
    /// A square whose corners are neither overshot nor cut by more than this [um].
    Corners { max_um: f64 },
    /// The target reached, no obstacle touched.
    Reach,
}

impl Goal {
    /// Whether a run with these metrics passes.
    pub fn passes(&self, m: &RunMetrics) -> bool {
        if m.faulted {
            return false;
        }
        let le = |v: f64, max: f64| v.is_finite() && v <= max;
        let ge = |v: f64, min: f64| v.is_finite() && v >= min;
        match (*self, &m.task) {
            (Goal::Step { max_error_2d_um }, super::metrics::TaskMetrics::Step(s)) => {
                s.truth.settling_time_s.is_finite() && le(s.truth.max_error_2d_um, max_error_2d_um)
            }
            (
                Goal::Track {
                    min_speed_to_limit,
                    max_rms_cross_track_um,
                },
                super::metrics::TaskMetrics::Follow(f),
            ) => {
                ge(f.speed_to_limit, min_speed_to_limit)
                    && le(f.rms_cross_track_um, max_rms_cross_track_um)
            }
            (
                Goal::Speed {
                    min_mean_speed_um_s,
                    max_rms_cross_track_um,
                },
                super::metrics::TaskMetrics::Follow(f),
            ) => {
                ge(f.mean_speed_um_s, min_mean_speed_um_s)
                    && le(f.rms_cross_track_um, max_rms_cross_track_um)
            }
            (Goal::Corners { max_um }, super::metrics::TaskMetrics::Follow(f)) => {
                le(f.max_overshoot_um.unwrap_or(f64::NAN), max_um)
                    && le(f.max_corner_cut_um.unwrap_or(f64::NAN), max_um)
            }
            (Goal::Reach, super::metrics::TaskMetrics::Plan(p)) => p.reached && !p.collisions,
            _ => false,
        }
    }

    /// The goal in words, for the report.
    pub fn describe(&self) -> String {
        match *self {
            Goal::Step { max_error_2d_um } => {
                format!("settles, and `max_error_2d_um` <= {max_error_2d_um}")
            }
            Goal::Track {
                min_speed_to_limit,
                max_rms_cross_track_um,
            } => format!(
                "`speed_to_limit` >= {min_speed_to_limit} and `rms_cross_track_um` <= {max_rms_cross_track_um}"
            ),
            Goal::Speed {
                min_mean_speed_um_s,
                max_rms_cross_track_um,
            } => format!(
                "`mean_speed_um_s` >= {min_mean_speed_um_s} and `rms_cross_track_um` <= {max_rms_cross_track_um}"
            ),
            Goal::Corners { max_um } => {
                format!("`max_overshoot_um` and `max_corner_cut_um` <= {max_um}")
            }
            Goal::Reach => "reaches the target without touching an obstacle".into(),
        }
    }
}

/// The step's goal at 30 and 100 Hz (issue 26: p90 within 3 um).
pub const STEP_GOAL: Goal = Goal::Step {
    max_error_2d_um: 3.0,
};
/// The circle's (issue 15): the honest speed_to_limit at least 0.95, RMS cross-track 3 um.
pub const CIRCLE_GOAL: Goal = Goal::Track {
    min_speed_to_limit: 0.95,
    max_rms_cross_track_um: 3.0,
};
/// The figure-eight's (issue 15: 350 um/s), with the circle's accuracy.
pub const FIGURE_EIGHT_GOAL: Goal = Goal::Speed {
    min_mean_speed_um_s: 350.0,
    max_rms_cross_track_um: 3.0,
};
/// The square's (issue 15: overshoot 10 um), inwards as well as outwards.
pub const SQUARE_GOAL: Goal = Goal::Corners { max_um: 10.0 };

/// One setup of an experiment and how long it runs [s].
#[derive(Clone, Debug)]
pub struct Run {
    pub setup: Setup,
    pub duration_s: f64,
}

fn run(setup: Setup, duration_s: f64) -> Run {
    Run { setup, duration_s }
}

#[derive(Clone, Debug)]
pub struct Experiment {
    pub key: &'static str,
    pub title: &'static str,
    /// Where in the thesis.
    pub source: &'static str,
    pub start_um: Vector2<f64>,
    pub task: Task,
    /// The shape the run is measured against.
    pub ideal: IdealShape,
    pub runs: Vec<Run>,
    /// The thesis's measurement on the real rig, per metric and setup label.
    pub thesis: Vec<(&'static str, &'static str, f64)>,
    /// The loop gets the force-authority map, as `serve` hands it over: the speed schedule and
    /// the time objective use it. Off where the thesis comparison predates the map.
    pub authority_map: bool,
    /// What a run must do to pass.
    pub goal: Option<Goal>,
    /// Settings of the world this experiment is run in, on top of the twin's (dotted key,
    /// value, why): Table I's drift.
    pub world: Vec<(&'static str, serde_json::Value, &'static str)>,
}

fn obstacle(x: f64, y: f64, r: f64) -> Obstacle {
    // The thesis's boundary: 50 px = 117 um.
    Obstacle::fixed(x, y, r, 117.0)
}

/// The thesis's fluid drift, as its figures are consistent with (PHYSICS.md: sigma about
/// 3 um/s; the twin's default is 15): the drift Table I is reproduced at [um/s].
pub const TABLE_I_DRIFT_UM_S: f64 = 3.0;

/// Its correlation time [s]: PHYSICS.md gives none; the twin's default is 3 s. At 3 s the same
/// sigma gives a steady state somewhat rougher than Table I's (see the report's notes).
pub const TABLE_I_DRIFT_CORRELATION_S: f64 = 10.0;

fn step_task() -> Task {
    Task::Step {
        target: Vector2::new(400.0, 300.0),
        steady_from_s: None,
    }
}

/// The circle of the thesis (radius 600 um, 36 waypoints), its start and its ideal shape.
pub fn circle_path() -> Path {
    presets::circle(Vector2::zeros(), 600.0, 36)
}

fn circle_shape() -> IdealShape {
    IdealShape::Circle {
        centre: Vector2::zeros(),
        radius_um: 600.0,
    }
}

/// The figure-eight (1600 x 1000 um, 48 waypoints) and its curve, sampled densely.
pub fn figure_eight_path() -> Path {
    presets::figure_eight(Vector2::zeros(), 1600.0, 1000.0, 48)
}

fn figure_eight_shape() -> IdealShape {
    IdealShape::Curve(presets::figure_eight(
        Vector2::zeros(),
        1600.0,
        1000.0,
        4800,
    ))
}

/// The square of side 1000 um.
pub fn square_path() -> Path {
    presets::square(Vector2::zeros(), 1000.0)
}

/// The step, circle, figure-eight and smooth square of the thesis with their tasks and ideal
/// shapes, but no runs: the robustness sweep fills in its own.
pub fn step_experiment() -> Experiment {
    Experiment {
        key: "step",
        title: "Step response to a setpoint",
        source: "Part I Fig. 9, Table I",
        start_um: Vector2::new(-400.0, -300.0),
        task: step_task(),
        ideal: IdealShape::Point(Vector2::new(400.0, 300.0)),
        runs: Vec::new(),
        thesis: vec![
            ("mean_speed_um_s", "thesis", 235.0),
            ("speed_x_um_s", "thesis", 182.0),
            ("speed_y_um_s", "thesis", 148.0),
            ("settling_time_s", "thesis", 15.0),
            ("std_error_x_um", "thesis", 1.8),
            ("std_error_y_um", "thesis", 2.0),
            ("max_error_x_um", "thesis", 4.7),
            ("max_error_y_um", "thesis", 7.0),
            ("max_error_um", "thesis", 7.0),
            ("max_error_2d_um", "thesis", 8.4),
        ],
        authority_map: false,
        goal: Some(STEP_GOAL),
        world: Vec::new(),
    }
}

pub fn circle_experiment() -> Experiment {
    Experiment {
        key: "circle",
        title: "Circle, radius 600 um",
        source: "Part I Fig. 10; Part II Fig. 11",
        start_um: Vector2::new(600.0, 0.0),
        task: Task::Follow {
            path: circle_path(),
        },
        ideal: circle_shape(),
        runs: Vec::new(),
        thesis: vec![
            ("mean_speed_um_s", "thesis_pi_current", 83.0),
            ("mean_speed_um_s", "thesis", 286.0),
        ],
        authority_map: false,
        goal: Some(CIRCLE_GOAL),
        world: Vec::new(),
    }
}

pub fn figure_eight_experiment() -> Experiment {
    Experiment {
        key: "figure_eight",
        title: "Figure-eight, 1600 x 1000 um",
        source: "Part I Fig. 11; Part II Fig. 12",
        start_um: Vector2::new(0.0, 0.0),
        task: Task::Follow {
            path: figure_eight_path(),
        },
        ideal: figure_eight_shape(),
        runs: Vec::new(),
        thesis: vec![
            ("mean_speed_um_s", "thesis_pi_current", 122.0),
            ("mean_speed_um_s", "thesis", 197.0),
        ],
        authority_map: false,
        goal: Some(FIGURE_EIGHT_GOAL),
        world: Vec::new(),
    }
}

pub fn square_smooth_experiment() -> Experiment {
    Experiment {
        key: "square_smooth",
        title: "Square, side 1000 um, smooth waypoint switching",
        source: "Part II Fig. 10",
        start_um: Vector2::new(-500.0, 500.0),
        task: Task::Follow {
            path: square_path(),
        },
        ideal: IdealShape::Polygon(square_path()),
        runs: Vec::new(),
        thesis: vec![("max_overshoot_um", "thesis", 50.0)],
        authority_map: false,
        goal: Some(SQUARE_GOAL),
        world: Vec::new(),
    }
}

/// The suite, in the order of the report.
pub fn experiments() -> Vec<Experiment> {
    let fig13 = vec![
        obstacle(-350.0, -250.0, 130.0),
        obstacle(250.0, 250.0, 130.0),
        obstacle(350.0, -400.0, 110.0),
    ];
    // A cup open towards the start: the field's local minimum (thesis Fig. 14).
    // Five overlapping obstacles, no gap a bead fits through.
    let cup = vec![
        obstacle(330.0, 0.0, 120.0),
        obstacle(280.0, 220.0, 120.0),
        obstacle(280.0, -220.0, 120.0),
        obstacle(120.0, 330.0, 120.0),
        obstacle(120.0, -330.0, 120.0),
    ];
    let fig15 = vec![
        obstacle(0.0, -550.0, 200.0),
        obstacle(-450.0, -250.0, 130.0),
        obstacle(450.0, -250.0, 130.0),
    ];
    let fig16_before = vec![
        obstacle(0.0, 450.0, 180.0),
        obstacle(-500.0, -350.0, 130.0),
        obstacle(500.0, -350.0, 130.0),
    ];
    let mut moved = fig16_before.clone();
    // After planning, the top middle obstacle moves down into the planned path.
    moved[0].y_um = 60.0;
    let target = |x: f64, y: f64| IdealShape::Point(Vector2::new(x, y));
    let planning =
        |key, title, source, start: Vector2<f64>, task: Task, ideal, runs, thesis| Experiment {
            key,
            title,
            source,
            start_um: start,
            task,
            ideal,
            runs,
            thesis,
            authority_map: false,
            goal: Some(Goal::Reach),
            world: Vec::new(),
        };
    let thesis_smooth = || Setup::thesis_line(SwitchRule::Smooth);
    vec![
        Experiment {
            runs: vec![
                // Thesis Fig. 9: Kp = 13, Ki = 0.5.
                run(Setup::thesis_pi_current(), 40.0),
                run(
                    Setup {
                        // This experiment called it `thesis`.
                        aliases: &["thesis"],
                        ..Setup::thesis_pi()
                    },
                    40.0,
                ),
                run(Setup::best(), 10.0),
            ],
            ..step_experiment()
        },
        Experiment {
            key: "table1",
            title: "Table I: the step of Fig. 9 at the thesis's drift",
            source: "Part I Fig. 9, Table I (steady state after 15 s, 174 points)",
            task: Task::Step {
                target: Vector2::new(400.0, 300.0),
                steady_from_s: Some(15.0),
            },
            // 15 s to steady state and 174 frames at 10 Hz after it.
            runs: vec![run(Setup::thesis_pi_current(), 32.4)],
            goal: None,
            world: vec![
                (
                    "sim.disturbances.drift_sigma_um_s",
                    serde_json::json!(TABLE_I_DRIFT_UM_S),
                    "the drift the thesis's figures are consistent with (PHYSICS.md: sigma about 3 um/s)",
                ),
                (
                    "sim.disturbances.drift_correlation_s",
                    serde_json::json!(TABLE_I_DRIFT_CORRELATION_S),
                    "a slow drift, as the heat- and air-driven flow the thesis describes (PHYSICS.md gives no time)",
                ),
                (
                    "sim.extra_particles",
                    serde_json::json!(0),
                    "one bead in view, as the thesis prepared its experiments (II-D: a second bead in the ROI corrupts its tracker's centroid)",
                ),
            ],
            ..step_experiment()
        },
        Experiment {
            runs: vec![
                // Thesis Fig. 10: Kp = 3, Ki = 1.8.
                run(Setup::thesis_pi_current_with(3.0, 1.8), 40.0),
                run(Setup::thesis_pi_velocity_with(3.0, 1.8), 40.0),
                run(thesis_smooth(), 20.0),
                run(Setup::best(), 12.0),
            ],
            ..circle_experiment()
        },
        Experiment {
            runs: vec![
                // Thesis Fig. 11: Kp = 15.5, Ki = 1.2.
                run(Setup::thesis_pi_current_with(15.5, 1.2), 40.0),
                run(Setup::thesis_pi_velocity_with(15.5, 1.2), 40.0),
                run(thesis_smooth(), 25.0),
                run(Setup::best(), 15.0),
            ],
            ..figure_eight_experiment()
        },
        Experiment {
            key: "square_simple",
            title: "Square, side 1000 um, switching where the segments meet",
            source: "Part II Fig. 9",
            runs: vec![
                run(Setup::thesis_line(SwitchRule::Progress), 20.0),
                run(Setup::best(), 12.0),
            ],
            thesis: vec![("max_overshoot_um", "thesis", 200.0)],
            ..square_smooth_experiment()
        },
        Experiment {
            runs: vec![run(thesis_smooth(), 20.0), run(Setup::best(), 12.0)],
            ..square_smooth_experiment()
        },
        Experiment {
            key: "ablation",
            title: "Ablation of `best` on the circle, radius 600 um",
            source: "ours (issue 15); the thesis's circle, Part II Fig. 11",
            runs: std::iter::once(run(Setup::best(), 12.0))
                .chain(Setup::ablation().into_iter().map(|s| run(s, 12.0)))
                .collect(),
            thesis: vec![],
            ..circle_experiment()
        },
        Experiment {
            key: "allocation",
            title: "Circle with the thesis's LM allocation against ours",
            source: "Part II appendix \"Solver issues\"",
            runs: vec![run(Setup::thesis_lm(), 20.0), run(thesis_smooth(), 20.0)],
            thesis: vec![],
            ..circle_experiment()
        },
        planning(
            "potential",
            "Potential field to a target among obstacles",
            "Part II Fig. 13",
            Vector2::new(-900.0, -650.0),
            Task::Potential {
                target: Vector2::new(900.0, 650.0),
                obstacles: fig13,
            },
            target(900.0, 650.0),
            vec![run(thesis_smooth(), 30.0), run(Setup::best(), 15.0)],
            vec![("reached", "thesis", 1.0)],
        ),
        planning(
            "local_minimum",
            "Potential field into a local minimum",
            "Part II Fig. 14",
            Vector2::new(-800.0, 0.0),
            Task::Potential {
                target: Vector2::new(800.0, 0.0),
                obstacles: cup,
            },
            target(800.0, 0.0),
            vec![run(thesis_smooth(), 30.0), run(Setup::best(), 20.0)],
            vec![("reached", "thesis", 0.0), ("stuck", "thesis", 1.0)],
        ),
        planning(
            "astar",
            "A* path around static obstacles",
            "Part II Fig. 15",
            Vector2::new(-900.0, -600.0),
            Task::Astar {
                target: Vector2::new(900.0, -600.0),
                obstacles: fig15,
            },
            target(900.0, -600.0),
            vec![run(thesis_smooth(), 30.0), run(Setup::best(), 15.0)],
            vec![("reached", "thesis", 1.0), ("collisions", "thesis", 0.0)],
        ),
        Experiment {
            authority_map: true,
            ..planning(
                "time_objective",
                "A* across the view: shortest path against quickest path",
                "issue 14 (beyond the thesis, whose A* minimises distance)",
                Vector2::new(-900.0, -600.0),
                Task::Astar {
                    target: Vector2::new(900.0, 600.0),
                    obstacles: Vec::new(),
                },
                target(900.0, 600.0),
                vec![run(Setup::best(), 15.0), run(Setup::best_time(), 15.0)],
                vec![],
            )
        },
        planning(
            "combined",
            "Combined planner; an obstacle moves after planning",
            "Part II Fig. 16",
            Vector2::new(-900.0, 0.0),
            Task::Combined {
                target: Vector2::new(900.0, 0.0),
                obstacles: fig16_before,
                moving: moved,
                after_s: 0.5,
            },
            target(900.0, 0.0),
            vec![run(thesis_smooth(), 30.0), run(Setup::best(), 15.0)],
            vec![("reached", "thesis", 1.0), ("collisions", "thesis", 0.0)],
        ),
    ]
}
