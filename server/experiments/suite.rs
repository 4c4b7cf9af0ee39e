//! The thesis's experiments, run on the twin through the whole loop (rendered frames, the real
//! tracker, the estimator, the controller, the allocator) in virtual time, with the thesis's
//! controllers and with the best one. Everything here is simulated; the thesis's figures are
//! measurements on the real rig and are quoted beside them.
//!
//! Geometry (rig frame, um; all inside the 2.4 x 1.8 mm view with at least 250 um margin):
//! step from (-400, -300) to (400, 300); circle of radius 600 about the centre (36 waypoints);
//! figure-eight 1600 x 1000 (48 waypoints); square of side 1000, clockwise from the top-left
//! corner (thesis Fig. 9); the planning scenes are listed in [`experiments`].
//!
//! Every run calibrates the camera from the marker plate first (clicks 2 px off the dots, as an
//! operator would), then lets the tracker and the estimator settle for half a second.
//!
//! About 800 lines: most of it is the table of the thesis's experiments and setups (what each
//! run does, with its source), kept in one place so the report and the tests read one list.

use std::collections::BTreeMap;

use nalgebra::Vector2;
use serde::Serialize;

use super::metrics::{
    arcs_along, max_outside_um, mean_speed_um_s, rms_distance_um, step_metrics, Sample,
};
use crate::config::{Config, TrackerMode};
use crate::control::path::presets;
use crate::control::{AllocatorKind, ControllerKind, Path, SwitchRule};
use crate::planning::{Objective, Obstacle};
use crate::rig::sim::SimHandle;
use crate::rig::VirtualClock;
use crate::runtime::{LoopCore, Mode, NoTickClock, PlannerChoice, Telemetry};

/// Where each run's ticks go besides its samples: `reproduce --record` keeps every run in the
/// run catalog (one run at a time, so runs are not recorded side by side).
pub trait RunRecorder: Sync {
    /// A run named `name` begins, with its configuration.
    fn begin(&self, name: &str, config: &Config) -> Result<(), String>;
    /// One tick of it, with its camera frame.
    fn tick(&self, telemetry: Telemetry, frame: Option<std::sync::Arc<crate::frame::Frame>>);
    /// It ended (`fault` when a fault cut it short).
    fn end(&self, fault: Option<&str>) -> Result<(), String>;
}

/// How a run is controlled.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Setup {
    /// `thesis`, `thesis_pi`, `thesis_lm`, `best`, or an ablation of `best` (`best_10hz`, ...).
    pub label: &'static str,
    pub description: &'static str,
    pub rate_hz: f64,
    pub tracker: TrackerMode,
    pub controller: ControllerKind,
    pub allocator: AllocatorKind,
    pub switching: SwitchRule,
    /// The combined planner replans when obstacles move (ours) or keeps its first plan (thesis).
    pub replan_online: bool,
    /// Further config settings of this setup (dotted key, value): the thesis's PI gains per
    /// experiment, drift compensation off, ... Applied after the suite's own overrides.
    pub changes: Vec<(&'static str, serde_json::Value)>,
    /// What A* minimises: distance (the thesis, and `best`) or travel time (`best_time`).
    pub objective: Objective,
}

/// The thesis's PI gains are in its own units, which it does not state: its output set the
/// coil current, its input was the tracker's position error. Both gains share that unknown
/// unit, so Kp / Ki (the integral time, in seconds) carries over exactly, and one factor
/// converts both: PI_UNIT = 20/13 (um/s per um) per thesis unit, chosen once so that the
/// step's Kp = 13 gives kp = 20 /s, the gain at which the twin's step saturates its approach
/// as the thesis's Fig. 9 does. Ki is taken per second (its integral over time in seconds).
pub const PI_UNIT: f64 = 20.0 / 13.0;

impl Setup {
    /// Thesis Part I: PI per axis, one coil per axis, 10 Hz, the thesis tracker, with the
    /// thesis's gains `kp`, `ki` for this experiment (thesis units, see [`PI_UNIT`]):
    /// kp_per_s = PI_UNIT Kp, ki_per_s2 = PI_UNIT Ki.
    pub fn thesis_pi_with(kp: f64, ki: f64) -> Setup {
        Setup {
            label: "thesis_pi",
            description: "thesis Part I: PI per axis + one coil per axis (axis allocator), thesis tracker, 10 Hz, the thesis's gains for this experiment",
            rate_hz: 10.0,
            tracker: TrackerMode::Thesis,
            controller: ControllerKind::Pi,
            allocator: AllocatorKind::Axis,
            switching: SwitchRule::Progress,
            replan_online: false,
            changes: vec![
                ("control.pi.kp_per_s", serde_json::json!(PI_UNIT * kp)),
                ("control.pi.ki_per_s2", serde_json::json!(PI_UNIT * ki)),
            ],
            objective: Objective::Distance,
        }
    }

    /// [`Setup::thesis_pi_with`] the step's gains (thesis Fig. 9: Kp = 13, Ki = 0.5).
    pub fn thesis_pi() -> Setup {
        Setup::thesis_pi_with(13.0, 0.5)
    }

    /// Thesis Part II: line tracking with smooth switching, all force in the wanted direction,
    /// 10 Hz, the thesis tracker. The force direction comes from our allocator: the thesis's own
    /// LM solver was unstable (see the `thesis_lm` runs).
    pub fn thesis_line(switching: SwitchRule) -> Setup {
        Setup {
            label: "thesis",
            description: "thesis Part II: line tracking (eq. 1-5) at the largest force, thesis tracker, 10 Hz",
            rate_hz: 10.0,
            tracker: TrackerMode::Thesis,
            controller: ControllerKind::Line,
            allocator: AllocatorKind::Optimal,
            switching,
            replan_online: false,
            changes: Vec::new(),
            objective: Objective::Distance,
        }
    }

    /// Line tracking with the thesis's Levenberg–Marquardt allocation.
    pub fn thesis_lm() -> Setup {
        Setup {
            label: "thesis_lm",
            description:
                "thesis Part II line tracking with the thesis's Levenberg-Marquardt allocation",
            allocator: AllocatorKind::ThesisLm,
            ..Setup::thesis_line(SwitchRule::Smooth)
        }
    }

    /// Ours: the path follower, optimal allocation, refined tracker and Kalman, 100 Hz.
    pub fn best() -> Setup {
        Setup {
            label: "best",
            description: "ours: path follower (speed feed-forward, cross-track feedback, drift cancelling) + optimal allocation, refined tracker + Kalman, 100 Hz",
            rate_hz: 100.0,
            tracker: TrackerMode::Refined,
            controller: ControllerKind::Follower,
            allocator: AllocatorKind::Optimal,
            switching: SwitchRule::Smooth,
            replan_online: true,
            changes: Vec::new(),
            objective: Objective::Distance,
        }
    }

    /// Ours, with A* minimising the travel time (issue 14) instead of the length.
    pub fn best_time() -> Setup {
        Setup {
            label: "best_time",
            description: "ours (as best), with A* minimising the travel time at the force-authority map's speeds instead of the path length",
            objective: Objective::Time,
            ..Setup::best()
        }
    }

    /// The ablation of `best` (issue 15): each of its changes alone on top of the thesis's
    /// line tracker, then `best` at 10 Hz and 30 Hz, with the thesis's tracker, and without
    /// drift compensation.
    pub fn ablation() -> Vec<Setup> {
        let thesis = Setup::thesis_line(SwitchRule::Smooth);
        vec![
            Setup {
                label: "thesis+100hz",
                description: "the thesis's line tracker at 100 Hz (only the rate changed)",
                rate_hz: 100.0,
                ..thesis.clone()
            },
            Setup {
                label: "thesis+refined",
                description: "the thesis's line tracker with the refined tracker + Kalman (only the tracker changed)",
                tracker: TrackerMode::Refined,
                ..thesis.clone()
            },
            Setup {
                label: "thesis+follower",
                description: "the path follower at 10 Hz with the thesis tracker (only the controller changed)",
                controller: ControllerKind::Follower,
                ..thesis.clone()
            },
            Setup {
                label: "best_10hz",
                description: "best at 10 Hz",
                rate_hz: 10.0,
                ..Setup::best()
            },
            Setup {
                label: "best_30hz",
                description: "best at 30 Hz",
                rate_hz: 30.0,
                ..Setup::best()
            },
            Setup {
                label: "best_thesis_tracker",
                description: "best with the thesis's tracker (thresholded centroid, no Kalman)",
                tracker: TrackerMode::Thesis,
                ..Setup::best()
            },
            Setup {
                label: "best_no_drift",
                description: "best without drift compensation",
                changes: vec![(
                    "control.follower.drift_compensation",
                    serde_json::json!(false),
                )],
                ..Setup::best()
            },
        ]
    }

    /// Exactly what this setup runs, item by item (rate, tracker, controller, allocator,
    /// switching, planner, drift compensation, other settings), for `task`.
    pub fn what_it_runs(&self, task: &Task) -> String {
        let controller = match self.controller {
            ControllerKind::Pi => "PI per axis",
            ControllerKind::PiCurrent => "PI per axis, output the coil current in DAC counts",
            ControllerKind::Line => "line tracker (thesis Part II eq. 1-5)",
            ControllerKind::Follower => "path follower",
        };
        let allocator = match self.allocator {
            AllocatorKind::Axis => "axis (one coil per axis)",
            AllocatorKind::ThesisLm => "thesis LM",
            AllocatorKind::Optimal => "optimal",
        };
        let tracker = match self.tracker {
            TrackerMode::Thesis => "thesis (thresholded centroid)",
            _ => "refined + Kalman",
        };
        let mut items = vec![
            format!("rate {} Hz", self.rate_hz),
            format!("tracker {tracker}"),
            format!("controller {controller}"),
            format!("allocator {allocator}"),
        ];
        if !matches!(self.controller, ControllerKind::Pi) {
            items.push(format!("switching {:?}", self.switching).to_lowercase());
        }
        let drift = self.controller == ControllerKind::Follower
            && !self
                .changes
                .iter()
                .any(|(k, v)| *k == "control.follower.drift_compensation" && *v == false);
        items.push(format!(
            "drift compensation {}",
            if drift { "on" } else { "off" }
        ));
        match task {
            Task::Potential { .. } if self.label.starts_with("best") => items.push(
                "planner: combined (A* sub-targets for the field, replanning, stuck detection) instead of the field alone".into(),
            ),
            Task::Potential { .. } => items.push("planner: the potential field alone".into()),
            Task::Astar { .. } | Task::Combined { .. } => items.push(if self.replan_online {
                "planner: replans when obstacles move, stuck detection".into()
            } else {
                "planner: plans once (thesis)".into()
            }),
            _ => {}
        }
        for (k, v) in &self.changes {
            items.push(format!("{k} = {v}"));
        }
        items.join("; ")
    }
}

/// What the bead is asked to do.
#[derive(Clone, Debug)]
pub enum Task {
    Step {
        target: Vector2<f64>,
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

#[derive(Clone, Debug)]
pub struct Experiment {
    pub key: &'static str,
    pub title: &'static str,
    /// Where in the thesis.
    pub source: &'static str,
    pub start_um: Vector2<f64>,
    pub task: Task,
    /// (setup, duration [s])
    pub runs: Vec<(Setup, f64)>,
    /// The thesis's measurement on the real rig, per metric and setup label.
    pub thesis: Vec<(&'static str, &'static str, f64)>,
    /// The loop gets the force-authority map, as `serve` hands it over: the speed schedule and
    /// the time objective use it. Off where the thesis comparison predates the map.
    pub authority_map: bool,
}

fn obstacle(x: f64, y: f64, r: f64) -> Obstacle {
    // The thesis's boundary: 50 px = 117 um.
    Obstacle::fixed(x, y, r, 117.0)
}

/// The suite, in the order of the report.
pub fn experiments() -> Vec<Experiment> {
    let centre = Vector2::zeros();
    let square = presets::square(centre, 1000.0);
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
    vec![
        Experiment {
            key: "step",
            title: "Step response to a setpoint",
            source: "Part I Fig. 9, Table I",
            start_um: Vector2::new(-400.0, -300.0),
            task: Task::Step {
                target: Vector2::new(400.0, 300.0),
            },
            runs: vec![
                (
                    Setup {
                        label: "thesis",
                        ..Setup::thesis_pi()
                    },
                    40.0,
                ),
                (Setup::best(), 10.0),
            ],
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
            ],
            authority_map: false,
        },
        Experiment {
            key: "circle",
            title: "Circle, radius 600 um",
            source: "Part I Fig. 10; Part II Fig. 11",
            start_um: Vector2::new(600.0, 0.0),
            task: Task::Follow {
                path: presets::circle(centre, 600.0, 36),
            },
            runs: vec![
                // Thesis Fig. 10: Kp = 3, Ki = 1.8.
                (Setup::thesis_pi_with(3.0, 1.8), 40.0),
                (Setup::thesis_line(SwitchRule::Smooth), 20.0),
                (Setup::best(), 12.0),
            ],
            thesis: vec![
                ("mean_speed_um_s", "thesis_pi", 83.0),
                ("mean_speed_um_s", "thesis", 286.0),
            ],
            authority_map: false,
        },
        Experiment {
            key: "figure_eight",
            title: "Figure-eight, 1600 x 1000 um",
            source: "Part I Fig. 11; Part II Fig. 12",
            start_um: Vector2::new(0.0, 0.0),
            task: Task::Follow {
                path: presets::figure_eight(centre, 1600.0, 1000.0, 48),
            },
            runs: vec![
                // Thesis Fig. 11: Kp = 15.5, Ki = 1.2.
                (Setup::thesis_pi_with(15.5, 1.2), 40.0),
                (Setup::thesis_line(SwitchRule::Smooth), 25.0),
                (Setup::best(), 15.0),
            ],
            thesis: vec![
                ("mean_speed_um_s", "thesis_pi", 122.0),
                ("mean_speed_um_s", "thesis", 197.0),
            ],
            authority_map: false,
        },
        Experiment {
            key: "square_simple",
            title: "Square, side 1000 um, switching where the segments meet",
            source: "Part II Fig. 9",
            start_um: Vector2::new(-500.0, 500.0),
            task: Task::Follow {
                path: square.clone(),
            },
            runs: vec![
                (Setup::thesis_line(SwitchRule::Progress), 20.0),
                (Setup::best(), 12.0),
            ],
            thesis: vec![("max_overshoot_um", "thesis", 200.0)],
            authority_map: false,
        },
        Experiment {
            key: "square_smooth",
            title: "Square, side 1000 um, smooth waypoint switching",
            source: "Part II Fig. 10",
            start_um: Vector2::new(-500.0, 500.0),
            task: Task::Follow { path: square },
            runs: vec![
                (Setup::thesis_line(SwitchRule::Smooth), 20.0),
                (Setup::best(), 12.0),
            ],
            thesis: vec![("max_overshoot_um", "thesis", 50.0)],
            authority_map: false,
        },
        Experiment {
            key: "ablation",
            title: "Ablation of `best` on the circle, radius 600 um",
            source: "ours (issue 15); the thesis's circle, Part II Fig. 11",
            start_um: Vector2::new(600.0, 0.0),
            task: Task::Follow {
                path: presets::circle(centre, 600.0, 36),
            },
            runs: std::iter::once((Setup::best(), 12.0))
                .chain(Setup::ablation().into_iter().map(|s| (s, 12.0)))
                .collect(),
            thesis: vec![],
            authority_map: false,
        },
        Experiment {
            key: "allocation",
            title: "Circle with the thesis's LM allocation against ours",
            source: "Part II appendix \"Solver issues\"",
            start_um: Vector2::new(600.0, 0.0),
            task: Task::Follow {
                path: presets::circle(centre, 600.0, 36),
            },
            runs: vec![
                (Setup::thesis_lm(), 20.0),
                (Setup::thesis_line(SwitchRule::Smooth), 20.0),
            ],
            thesis: vec![],
            authority_map: false,
        },
        Experiment {
            key: "potential",
            title: "Potential field to a target among obstacles",
            source: "Part II Fig. 13",
            start_um: Vector2::new(-900.0, -650.0),
            task: Task::Potential {
                target: Vector2::new(900.0, 650.0),
                obstacles: fig13,
            },
            runs: vec![
                (Setup::thesis_line(SwitchRule::Smooth), 30.0),
                (Setup::best(), 15.0),
            ],
            thesis: vec![("reached", "thesis", 1.0)],
            authority_map: false,
        },
        Experiment {
            key: "local_minimum",
            title: "Potential field into a local minimum",
            source: "Part II Fig. 14",
            start_um: Vector2::new(-800.0, 0.0),
            task: Task::Potential {
                target: Vector2::new(800.0, 0.0),
                obstacles: cup,
            },
            runs: vec![
                (Setup::thesis_line(SwitchRule::Smooth), 30.0),
                (Setup::best(), 20.0),
            ],
            thesis: vec![("reached", "thesis", 0.0), ("stuck", "thesis", 1.0)],
            authority_map: false,
        },
        Experiment {
            key: "astar",
            title: "A* path around static obstacles",
            source: "Part II Fig. 15",
            start_um: Vector2::new(-900.0, -600.0),
            task: Task::Astar {
                target: Vector2::new(900.0, -600.0),
                obstacles: fig15,
            },
            runs: vec![
                (Setup::thesis_line(SwitchRule::Smooth), 30.0),
                (Setup::best(), 15.0),
            ],
            thesis: vec![("reached", "thesis", 1.0), ("collisions", "thesis", 0.0)],
            authority_map: false,
        },
        Experiment {
            key: "time_objective",
            title: "A* across the view: shortest path against quickest path",
            source: "issue 14 (beyond the thesis, whose A* minimises distance)",
            start_um: Vector2::new(-900.0, -600.0),
            task: Task::Astar {
                target: Vector2::new(900.0, 600.0),
                obstacles: Vec::new(),
            },
            runs: vec![(Setup::best(), 15.0), (Setup::best_time(), 15.0)],
            thesis: vec![],
            authority_map: true,
        },
        Experiment {
            key: "combined",
            title: "Combined planner; an obstacle moves after planning",
            source: "Part II Fig. 16",
            start_um: Vector2::new(-900.0, 0.0),
            task: Task::Combined {
                target: Vector2::new(900.0, 0.0),
                obstacles: fig16_before,
                moving: moved,
                after_s: 0.5,
            },
            runs: vec![
                (Setup::thesis_line(SwitchRule::Smooth), 30.0),
                (Setup::best(), 15.0),
            ],
            thesis: vec![("reached", "thesis", 1.0), ("collisions", "thesis", 0.0)],
            authority_map: false,
        },
    ]
}

/// One run's samples and metrics.
#[derive(Clone, Debug, Serialize)]
pub struct RunResult {
    pub experiment: &'static str,
    pub seed: u64,
    pub setup: Setup,
    pub duration_s: f64,
    #[serde(skip)]
    pub samples: Vec<Sample>,
    /// Named with units.
    pub metrics: BTreeMap<String, f64>,
    /// The planned path, when a planner made one [um].
    #[serde(skip)]
    pub planned_um: Vec<[f64; 2]>,
    /// A fault that ended the run early (the loop latched it and zeroed the coils).
    pub fault: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("config: {0}")]
    Config(String),
    #[error("twin: {0}")]
    Twin(#[from] crate::physics::FieldModelError),
    #[error("twin: {0}")]
    Rig(#[from] crate::rig::BuildError),
    #[error("loop: {0}")]
    Loop(#[from] crate::runtime::LoopError),
    #[error("{experiment}/{setup}: {message}")]
    Run {
        experiment: &'static str,
        setup: &'static str,
        message: String,
    },
}

/// How hard the twin is: how the plant differs from the controller's model, the delays, the
/// blur and the other beads (issue 15). `reproduce` uses [`Twin::harder`] unless told
/// otherwise; the tests use [`Twin::easy`] (the plant is the model, no delay, one bead).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Twin {
    /// `sim.plant.alpha_error`: plant alpha relative to the model's, minus 1.
    pub alpha_error: f64,
    /// `sim.plant.diameter_error`.
    pub diameter_error: f64,
    /// `sim.plant.coil_offset_um` [um].
    pub coil_offset_um: f64,
    /// `sim.plant.field_scale_error`.
    pub field_scale_error: f64,
    /// `sim.timing.actuation_delay_frames` [loop periods].
    pub delay_frames: f64,
    /// `sim.timing.processing_delay_s` [s].
    pub processing_delay_s: f64,
    /// `sim.timing.exposure_s` [s].
    pub exposure_s: f64,
    /// `sim.extra_particles`: other beads in view.
    pub extra_beads: usize,
}

impl Twin {
    /// The harder twin's defaults: alpha -15 %, bead diameter +5 %, coils 300 um off, field
    /// -5 %, actuation one frame plus 5 ms after exposure, 10 ms exposure, 4 other beads.
    pub fn harder() -> Twin {
        Twin {
            alpha_error: -0.15,
            diameter_error: 0.05,
            coil_offset_um: 300.0,
            field_scale_error: -0.05,
            delay_frames: 1.0,
            processing_delay_s: 0.005,
            exposure_s: 0.01,
            extra_beads: 4,
        }
    }

    /// The plant is the controller's model, no delay, no blur, the steered bead alone.
    pub fn easy() -> Twin {
        Twin {
            alpha_error: 0.0,
            diameter_error: 0.0,
            coil_offset_um: 0.0,
            field_scale_error: 0.0,
            delay_frames: 0.0,
            processing_delay_s: 0.0,
            exposure_s: 0.0,
            extra_beads: 0,
        }
    }
}

/// One setting the suite changes in the configuration it is given, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Override {
    /// Dotted key as in the TOML file (`control.pi.kp_per_s`).
    pub key: String,
    pub value: serde_json::Value,
    pub why: &'static str,
}

/// Every setting the suite changes for `setup` and `seed` on top of `base` (the `--config`
/// file): the same list is applied ([`config_for`]) and printed by `reproduce`.
pub fn overrides(setup: &Setup, seed: u64, base: &Config, twin: &Twin) -> Vec<Override> {
    let mut o = vec![
        ("sim.seed", serde_json::json!(seed), "the run's seed"),
        (
            "sim.extra_particles",
            serde_json::json!(twin.extra_beads),
            "twin: other beads in view",
        ),
        (
            "sim.plant.alpha_error",
            serde_json::json!(twin.alpha_error),
            "twin: the plant's alpha against the controller's",
        ),
        (
            "sim.plant.diameter_error",
            serde_json::json!(twin.diameter_error),
            "twin: the plant's bead diameter against the controller's",
        ),
        (
            "sim.plant.coil_offset_um",
            serde_json::json!(twin.coil_offset_um),
            "twin: each coil this far from where the model has it (seeded direction)",
        ),
        (
            "sim.plant.field_scale_error",
            serde_json::json!(twin.field_scale_error),
            "twin: the plant's field against the model's",
        ),
        (
            "sim.timing.actuation_delay_frames",
            serde_json::json!(twin.delay_frames),
            "twin: exposure to actuation, in frames",
        ),
        (
            "sim.timing.processing_delay_s",
            serde_json::json!(twin.processing_delay_s),
            "twin: plus processing",
        ),
        (
            "sim.timing.exposure_s",
            serde_json::json!(twin.exposure_s),
            "twin: exposure (motion blur)",
        ),
        (
            "estimator.actuation_delay_s",
            serde_json::json!(twin.delay_frames / setup.rate_hz + twin.processing_delay_s),
            "the loop knows its exposure-to-actuation delay (measured on a rig by a step of current)",
        ),
        (
            "estimator.exposure_s",
            serde_json::json!(twin.exposure_s),
            "the loop knows its camera's exposure",
        ),
        ("loop.rate_hz", serde_json::json!(setup.rate_hz), "the setup's rate"),
        (
            "loop.detect_all_every",
            serde_json::json!(setup.rate_hz.round().max(1.0) as u32),
            "full-frame detection once a second (one bead in view)",
        ),
        ("tracker.mode", json_of(&setup.tracker), "the setup's tracker"),
        ("control.controller", json_of(&setup.controller), "the setup's controller"),
        ("control.allocator", json_of(&setup.allocator), "the setup's allocator"),
        ("control.line.switching", json_of(&setup.switching), "the setup's switching"),
        (
            "control.follower.reaction_s",
            serde_json::json!(2.0 / setup.rate_hz + twin.delay_frames / setup.rate_hz + twin.processing_delay_s),
            "reaction time: two loop periods plus the twin's actuation delay",
        ),
        (
            "planning.repulsion",
            serde_json::json!(2.0 * base.planning.attraction),
            "twice the attraction: the field's equilibrium lies inside an obstacle's boundary, not on its surface (the thesis gives no gains for Figs. 13-15)",
        ),
    ];
    if !setup.replan_online {
        o.push((
            "planning.replan_distance_um",
            serde_json::json!(1e9),
            "the thesis planned once",
        ));
        o.push((
            "planning.stuck_time_s",
            serde_json::json!(1e9),
            "the thesis's field had no escape from a local minimum",
        ));
    }
    let mut out: Vec<Override> = o
        .into_iter()
        .map(|(key, value, why)| Override {
            key: key.into(),
            value,
            why,
        })
        .collect();
    for (key, value) in &setup.changes {
        out.push(Override {
            key: (*key).into(),
            value: value.clone(),
            why: "the setup's own setting",
        });
    }
    out
}

/// A config value (an enum) in its TOML spelling.
fn json_of<T: Serialize>(v: &T) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

/// `base` with every [`Override`] of `setup` and `seed` applied; an override the config does
/// not know, or a value it refuses, is an error naming the key.
pub fn config_for(
    setup: &Setup,
    seed: u64,
    base: &Config,
    twin: &Twin,
) -> Result<Config, SuiteError> {
    let mut v = serde_json::to_value(base).map_err(|e| SuiteError::Config(e.to_string()))?;
    for o in overrides(setup, seed, base, twin) {
        let mut at = &mut v;
        for part in o.key.split('.') {
            at = at
                .get_mut(part)
                .ok_or_else(|| SuiteError::Config(format!("no setting `{}`", o.key)))?;
        }
        *at = o.value;
    }
    let c: Config = serde_json::from_value(v).map_err(|e| SuiteError::Config(e.to_string()))?;
    c.validate()
        .map_err(|e| SuiteError::Config(e.to_string()))?;
    Ok(c)
}

/// Calibrate from the marker plate as an operator would: click near the centre dot and the
/// dot to its right (2 px off), accept.
fn calibrate(core: &mut LoopCore, sim: &SimHandle) -> Result<(), String> {
    core.start_calibration().map_err(|e| e.to_string())?;
    core.tick();
    let t = sim.renderer().transform();
    let spacing = core.config().calibration.dot_spacing_um;
    let centre = t.rig_to_px(Vector2::zeros()) + Vector2::new(2.0, -1.5);
    let right = t.rig_to_px(Vector2::new(spacing, 0.0)) + Vector2::new(-1.0, 2.0);
    core.submit_calibration(centre, right)
        .map_err(|e| e.to_string())?;
    let accepted = core.pending_calibration().map_err(|e| e.to_string())?;
    core.apply_calibration(accepted, None)
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// Choose the bead at `at_um` to steer, as the operator clicks it on the page.
fn select_bead_at(core: &mut LoopCore, at_um: Vector2<f64>) -> Result<(), String> {
    core.tick();
    core.select_bead_near(at_um).map_err(|e| e.to_string())?;
    Ok(())
}

/// Run one experiment with one setup on the default configuration.
pub fn run(
    experiment: &Experiment,
    setup: &Setup,
    duration_s: f64,
    seed: u64,
) -> Result<RunResult, SuiteError> {
    run_with(
        experiment,
        setup,
        duration_s,
        seed,
        &Config::default(),
        &Twin::easy(),
        None,
    )
}

/// Run one experiment with one setup on `base` and `twin` (with the suite's [`overrides`]),
/// handing every measured tick to `recorder` too.
pub fn run_with(
    experiment: &Experiment,
    setup: &Setup,
    duration_s: f64,
    seed: u64,
    base: &Config,
    twin: &Twin,
    recorder: Option<&dyn RunRecorder>,
) -> Result<RunResult, SuiteError> {
    let fail = |message: String| SuiteError::Run {
        experiment: experiment.key,
        setup: setup.label,
        message,
    };
    let mut config = config_for(setup, seed, base, twin)?;
    // The steered bead starts where the experiment does; the other beads are placed apart
    // from it.
    config.sim.start_x_um = experiment.start_um.x;
    config.sim.start_y_um = experiment.start_um.y;
    let (rig, sim) = crate::rig::build_twin(&config, Box::new(VirtualClock::new()))?;
    let mut core = LoopCore::new(config, rig)?;
    calibrate(&mut core, &sim).map_err(fail)?;
    select_bead_at(&mut core, experiment.start_um).map_err(fail)?;
    if experiment.authority_map {
        core.set_speed_map(speed_map(core.config()).map_err(fail)?);
    }
    let settle = (0.5 * setup.rate_hz).ceil() as usize;
    for _ in 0..settle {
        core.tick();
    }
    let mut planned_um = Vec::new();
    // The plan's own figures (A*): its length and the follower time it predicts.
    let mut plan_figures: Vec<(&str, f64)> = Vec::new();
    let obstacles_for = |t: &Task| match t {
        Task::Potential { obstacles, .. }
        | Task::Astar { obstacles, .. }
        | Task::Combined { obstacles, .. } => obstacles.clone(),
        _ => Vec::new(),
    };
    let all_obstacles = obstacles_for(&experiment.task);
    match &experiment.task {
        Task::Step { target } => {
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            core.set_mode(Mode::Hold).map_err(|e| fail(e.to_string()))?;
        }
        Task::Follow { path } => {
            core.set_waypoints(path.waypoints_um.clone(), path.closed)
                .map_err(|e| fail(e.to_string()))?;
            core.set_mode(Mode::Follow)
                .map_err(|e| fail(e.to_string()))?;
        }
        Task::Potential { target, obstacles } => {
            core.set_obstacles(obstacles.clone())
                .map_err(|e| fail(e.to_string()))?;
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            // The thesis's field alone; ours escapes a local minimum by A* sub-targets.
            let mode = if setup.label == "best" {
                Mode::Combined
            } else {
                Mode::Potential
            };
            core.set_mode(mode).map_err(|e| fail(e.to_string()))?;
        }
        Task::Astar { target, obstacles } => {
            core.set_obstacles(obstacles.clone())
                .map_err(|e| fail(e.to_string()))?;
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            let plan = core
                .plan(PlannerChoice::Astar, setup.objective, &NoTickClock)
                .map_err(|e| fail(e.to_string()))?;
            planned_um = plan.path_um;
            plan_figures.push(("planned_length_um", plan.length_um));
            if let Some(t) = plan.predicted_time_s {
                plan_figures.push(("predicted_time_s", t));
            }
            core.set_mode(Mode::Follow)
                .map_err(|e| fail(e.to_string()))?;
        }
        Task::Combined {
            target, obstacles, ..
        } => {
            core.set_obstacles(obstacles.clone())
                .map_err(|e| fail(e.to_string()))?;
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            let plan = core
                .plan(PlannerChoice::Combined, Objective::Distance, &NoTickClock)
                .map_err(|e| fail(e.to_string()))?;
            planned_um = plan.path_um;
            core.set_mode(Mode::Combined)
                .map_err(|e| fail(e.to_string()))?;
        }
    }
    let t0 = core.telemetry().time_s;
    let ticks = (duration_s * setup.rate_hz).round() as usize;
    let mut samples = Vec::with_capacity(ticks);
    let mut moved = false;
    let mut fault = None;
    let mut min_clearance = f64::INFINITY;
    let radius_um = core.config().particle.diameter_um * 0.5;
    if let Some(r) = recorder {
        let name = format!(
            "reproduce {} / {} (seed {seed})",
            experiment.key, setup.label
        );
        r.begin(&name, core.config()).map_err(fail)?;
    }
    for _ in 0..ticks {
        let out = core.tick();
        if let Some(r) = recorder {
            r.tick(out.telemetry.clone(), out.frame.clone());
        }
        let t = out.telemetry;
        let time = t.time_s - t0;
        if let Task::Combined {
            moving, after_s, ..
        } = &experiment.task
        {
            if !moved && time >= *after_s {
                core.set_obstacles(moving.clone())
                    .map_err(|e| fail(e.to_string()))?;
                moved = true;
            }
        }
        let Some(truth) = t.truth.as_ref().and_then(|b| b.first()).copied() else {
            return Err(fail("no ground truth from the twin".into()));
        };
        for o in &t.obstacles {
            let d = ((truth.x_um - o.x_um).powi(2) + (truth.y_um - o.y_um).powi(2)).sqrt()
                - o.radius_um
                - radius_um;
            min_clearance = min_clearance.min(d);
        }
        let measured = t.estimate.map_or([f64::NAN; 2], |e| [e.x_um, e.y_um]);
        let sp = t.setpoint_um.unwrap_or([f64::NAN; 2]);
        samples.push(Sample {
            t_s: time,
            x_um: measured[0],
            y_um: measured[1],
            true_x_um: truth.x_um,
            true_y_um: truth.y_um,
            setpoint_x_um: sp[0],
            setpoint_y_um: sp[1],
            cross_track_um: t.cross_track_um.unwrap_or(f64::NAN),
            segment: t.segment.map_or(-1, |s| s as i64),
            request_fx_n: t.force_request_n[0],
            request_fy_n: t.force_request_n[1],
            force_x_n: t.force_n[0],
            force_y_n: t.force_n[1],
            i_px_a: t.currents_a[0],
            i_mx_a: t.currents_a[1],
            i_py_a: t.currents_a[2],
            i_my_a: t.currents_a[3],
            lost: t.tracking.state == crate::runtime::telemetry::TrackState::Lost,
        });
        if let Some(f) = t.faults.first() {
            fault = Some(format!("{:?} at {:.1} s: {}", f.kind, time, f.message));
            break;
        }
    }
    if let Some(r) = recorder {
        r.end(fault.as_deref()).map_err(fail)?;
    }
    if planned_um.is_empty() {
        planned_um = core.telemetry().planned_path_um;
    }
    // Force per ampere squared of one coil alone at the centre, the reference for how well the
    // currents are used.
    let model = crate::config::force_model(core.config())?;
    let map =
        crate::control::ForceMap::at(&model, Vector2::zeros(), core.config().coils.max_current_a);
    let one_coil_n_per_a2 = map.one_coil_force_n() / map.limit_a.powi(2);
    // The physical limit is the plant's (the twin's true bead and field), which the harder twin
    // makes differ from the controller's model.
    let (plant, plant_field) = crate::config::plant(core.config())?;
    let plant_model = crate::physics::ForceModel::new(plant_field, &plant.particle, &plant.water);
    let mut metrics = metrics_for(
        experiment,
        &samples,
        duration_s,
        &all_obstacles,
        min_clearance,
        one_coil_n_per_a2,
        &limit_speeds(&experiment.task, &samples, &plant_model, map.limit_a),
    );
    metrics.insert("faulted".into(), if fault.is_some() { 1.0 } else { 0.0 });
    metrics.extend(plan_figures.into_iter().map(|(k, v)| (k.to_string(), v)));
    Ok(RunResult {
        seed,
        experiment: experiment.key,
        setup: setup.clone(),
        duration_s,
        samples,
        metrics,
        planned_um,
        fault,
    })
}

/// The largest speed along the path at each sample of a path-following run [um/s] (NaN for
/// other tasks): at the bead's true position, along the tangent of the nearest segment, from
/// the optimal allocator's largest-force query on `model` (the plant's: what physics allows,
/// whatever the controller believes).
fn limit_speeds(
    task: &Task,
    samples: &[Sample],
    model: &crate::physics::ForceModel,
    limit_a: f64,
) -> Vec<f64> {
    use crate::control::{Allocator, ForceMap, OptimalAllocator};
    let Task::Follow { path } = task else {
        return vec![f64::NAN; samples.len()];
    };
    let mut query = OptimalAllocator::default();
    let points: Vec<Vector2<f64>> = samples.iter().map(|s| s.truth()).collect();
    let along = arcs_along(path, &points);
    samples
        .iter()
        .zip(along)
        .map(|(x, found)| {
            let Some((_, tangent)) = found else {
                return f64::NAN;
            };
            let map = ForceMap::at(model, x.truth(), limit_a);
            let best = query.max_force(&map, tangent);
            map.velocity_um_s(best.force_n).dot(&tangent)
        })
        .collect()
}

/// Distance from `p` to the ideal shape the waypoints stand for: the circle of radius 600 um
/// itself, the figure-eight's curve (densely sampled), the square's edges.
fn ideal_shape<'a>(
    experiment: &Experiment,
    path: &'a Path,
) -> Box<dyn Fn(Vector2<f64>) -> f64 + 'a> {
    match experiment.key {
        "circle" | "allocation" | "ablation" => {
            Box::new(|p: Vector2<f64>| (p.norm() - 600.0).abs())
        }
        "figure_eight" => {
            let dense = presets::figure_eight(Vector2::zeros(), 1600.0, 1000.0, 4800);
            Box::new(move |p| dense.distance_um(p))
        }
        _ => Box::new(path_distance(path)),
    }
}

/// The force-authority map of the suite's rig, as `serve` computes it (the camera view at
/// [`crate::authority::SPEED_MAP_CELLS`], 72 directions, the CPU path): once per process, as it
/// depends on the rig alone and every run's rig is the default one.
fn speed_map(config: &Config) -> Result<std::sync::Arc<crate::authority::AuthorityMap>, String> {
    use crate::authority::{AuthorityMap, CpuAuthority};
    static MAP: std::sync::OnceLock<std::sync::Arc<AuthorityMap>> = std::sync::OnceLock::new();
    if let Some(m) = MAP.get() {
        return Ok(m.clone());
    }
    let model = crate::config::force_model(config).map_err(|e| e.to_string())?;
    let map = AuthorityMap::over_camera_view(
        &model,
        &config.camera,
        config.coils.max_current_a,
        &CpuAuthority,
    )
    .map_err(|e| e.to_string())?;
    Ok(MAP.get_or_init(|| std::sync::Arc::new(map)).clone())
}

/// Distance from `p` to a dense polyline of `path` (the shape, not its waypoints only).
fn path_distance(path: &Path) -> impl Fn(Vector2<f64>) -> f64 + '_ {
    move |p| path.distance_um(p)
}

fn metrics_for(
    experiment: &Experiment,
    s: &[Sample],
    duration_s: f64,
    obstacles: &[Obstacle],
    min_clearance_um: f64,
    one_coil_n_per_a2: f64,
    limit_um_s: &[f64],
) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    let lost = s.iter().filter(|x| x.lost).count() as f64;
    m.insert("lost_ticks".into(), lost);
    match &experiment.task {
        Task::Step { target } => {
            let steady_from = (duration_s * 0.5).max(duration_s - 20.0);
            let r = step_metrics(s, experiment.start_um, *target, 10.0, steady_from);
            m.insert("mean_speed_um_s".into(), r.speed_um_s);
            m.insert("speed_x_um_s".into(), r.speed_x_um_s);
            m.insert("speed_y_um_s".into(), r.speed_y_um_s);
            m.insert("settling_time_s".into(), r.settling_time_s);
            m.insert("std_error_x_um".into(), r.std_error_x_um);
            m.insert("std_error_y_um".into(), r.std_error_y_um);
            m.insert(
                "std_error_um".into(),
                r.std_error_x_um.hypot(r.std_error_y_um),
            );
            m.insert("max_error_x_um".into(), r.max_error_x_um);
            m.insert("max_error_y_um".into(), r.max_error_y_um);
            m.insert(
                "max_error_um".into(),
                r.max_error_x_um.max(r.max_error_y_um),
            );
            m.insert("max_overshoot_um".into(), r.max_overshoot_um);
        }
        Task::Follow { path } => {
            let from = 2.0;
            let commanded = path_distance(path);
            let shape = ideal_shape(experiment, path);
            let speed = mean_speed_um_s(s, path, from, duration_s);
            m.insert("mean_speed_um_s".into(), speed);
            m.insert(
                "rms_cross_track_um".into(),
                rms_distance_um(s, &commanded, from, duration_s),
            );
            m.insert(
                "rms_shape_error_um".into(),
                rms_distance_um(s, shape.as_ref(), from, duration_s),
            );
            let worst = |d: &dyn Fn(Vector2<f64>) -> f64| {
                s.iter()
                    .filter(|x| x.t_s >= from)
                    .map(|x| d(x.truth()))
                    .fold(0.0, f64::max)
            };
            m.insert("max_cross_track_um".into(), worst(&commanded));
            m.insert("max_shape_error_um".into(), worst(shape.as_ref()));
            let limits: Vec<f64> = s
                .iter()
                .zip(limit_um_s)
                .filter(|(x, l)| x.t_s >= from && l.is_finite())
                .map(|(_, l)| *l)
                .collect();
            let mean_limit = limits.iter().sum::<f64>() / limits.len().max(1) as f64;
            m.insert(
                "mean_limit_speed_um_s".into(),
                if limits.is_empty() {
                    f64::NAN
                } else {
                    mean_limit
                },
            );
            m.insert("speed_to_limit".into(), speed / mean_limit);
            if experiment.key.starts_with("square") {
                m.insert(
                    "max_overshoot_um".into(),
                    max_outside_um(s, path, from, duration_s),
                );
            }
            // Allocation stability: how much the currents jump from tick to tick, and how often
            // large currents give little force (opposing coils cancelling, thesis appendix).
            // Efficiency = |F| / (k1 sum I^2), k1 the force per A^2 of one coil alone: 1 for
            // one coil, about 0.7 for the largest-force patterns, near 0 when coils cancel.
            let jumps: Vec<f64> = s
                .windows(2)
                .map(|w| {
                    let a = [w[0].i_px_a, w[0].i_mx_a, w[0].i_py_a, w[0].i_my_a];
                    let b = [w[1].i_px_a, w[1].i_mx_a, w[1].i_py_a, w[1].i_my_a];
                    (0..4).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
                })
                .collect();
            let rms_jump =
                (jumps.iter().map(|j| j * j).sum::<f64>() / jumps.len().max(1) as f64).sqrt();
            m.insert("current_jump_rms_a".into(), rms_jump);
            let driven: Vec<f64> = s
                .iter()
                .filter_map(|x| {
                    let i2 =
                        x.i_px_a.powi(2) + x.i_mx_a.powi(2) + x.i_py_a.powi(2) + x.i_my_a.powi(2);
                    (i2 > 0.1).then(|| x.force_x_n.hypot(x.force_y_n) / (one_coil_n_per_a2 * i2))
                })
                .collect();
            let n = driven.len().max(1) as f64;
            m.insert(
                "mean_force_efficiency".into(),
                driven.iter().sum::<f64>() / n,
            );
            m.insert(
                "wasted_current_fraction".into(),
                driven.iter().filter(|e| **e < 0.2).count() as f64 / n,
            );
        }
        Task::Potential { target, .. }
        | Task::Astar { target, .. }
        | Task::Combined { target, .. } => {
            let reached_at = s
                .iter()
                .find(|x| (x.truth() - target).norm() <= 30.0)
                .map(|x| x.t_s);
            m.insert(
                "reached".into(),
                if reached_at.is_some() { 1.0 } else { 0.0 },
            );
            m.insert("time_to_target_s".into(), reached_at.unwrap_or(f64::NAN));
            let last = s.last().map_or(f64::NAN, |x| (x.truth() - target).norm());
            m.insert("final_distance_um".into(), last);
            m.insert(
                "min_clearance_um".into(),
                if obstacles.is_empty() {
                    f64::NAN
                } else {
                    min_clearance_um
                },
            );
            m.insert(
                "collisions".into(),
                if min_clearance_um < 0.0 { 1.0 } else { 0.0 },
            );
            let until = reached_at.unwrap_or(duration_s);
            let length: f64 = s
                .windows(2)
                .filter(|w| w[1].t_s <= until)
                .map(|w| (w[1].truth() - w[0].truth()).norm())
                .sum();
            m.insert("path_length_um".into(), length);
            // Stuck: the last third of the run moved less than 50 um while not at the target.
            let tail: Vec<&Sample> = s
                .iter()
                .filter(|x| x.t_s >= duration_s * 2.0 / 3.0)
                .collect();
            let span = tail
                .iter()
                .map(|x| (x.truth() - tail[0].truth()).norm())
                .fold(0.0, f64::max);
            m.insert(
                "stuck".into(),
                if reached_at.is_none() && span < 50.0 {
                    1.0
                } else {
                    0.0
                },
            );
        }
    }
    m
}

/// Run every experiment (or those in `only`) with every seed of `seeds` on `base`, `threads`
/// runs at a time, reporting progress.
pub fn run_all(
    base: &Config,
    twin: &Twin,
    seeds: &[u64],
    threads: usize,
    only: Option<&[String]>,
    progress: &(dyn Fn(&str) + Sync),
    recorder: Option<&dyn RunRecorder>,
) -> Result<Vec<RunResult>, SuiteError> {
    // The recorder keeps one run at a time.
    let threads = if recorder.is_some() { 1 } else { threads };
    let experiments: Vec<Experiment> = experiments()
        .into_iter()
        .filter(|e| only.is_none_or(|keys| keys.iter().any(|k| k == e.key)))
        .collect();
    let jobs: Vec<(&Experiment, &Setup, f64, u64)> = experiments
        .iter()
        .flat_map(|e| e.runs.iter().map(move |(s, d)| (e, s, *d)))
        .flat_map(|(e, s, d)| seeds.iter().map(move |&seed| (e, s, d, seed)))
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    let first_error = std::sync::Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((e, s, d, seed)) = jobs.get(k) else {
                    break;
                };
                let started = std::time::Instant::now();
                match run_with(e, s, *d, *seed, base, twin, recorder) {
                    Ok(r) => {
                        progress(&format!(
                            "[{}/{}] {} with {}, seed {}: {:.0} s simulated in {:.1} s",
                            k + 1,
                            jobs.len(),
                            e.key,
                            s.label,
                            seed,
                            d,
                            started.elapsed().as_secs_f64()
                        ));
                        results
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((k, r));
                    }
                    Err(err) => {
                        progress(&format!(
                            "[{}/{}] {} with {}, seed {}: FAILED: {err}",
                            k + 1,
                            jobs.len(),
                            e.key,
                            s.label,
                            seed
                        ));
                        first_error
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .get_or_insert(err);
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|(k, _)| *k);
    Ok(results.into_iter().map(|(_, r)| r).collect())
}
