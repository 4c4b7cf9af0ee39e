//! How a run is controlled: the thesis's controllers (as built, and the older reading of its
//! PI gains kept as an ablation), `best`, and the ablation of `best`. Each setup says exactly
//! what it runs ([`Setup::what_it_runs`]).

use serde::Serialize;

use super::table::Task;
use crate::config::TrackerMode;
use crate::control::{AllocatorKind, ControllerKind, SwitchRule};
use crate::planning::Objective;

/// How a run is controlled.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Setup {
    /// `thesis`, `thesis_pi_current`, `thesis_pi_velocity`, `thesis_lm`, `best`, or an
    /// ablation of `best` (`best_10hz`, ...).
    pub label: &'static str,
    /// Earlier names of this setup in `reproduce --json`, still written beside its label so
    /// scripts that read them keep working (`thesis_pi_velocity` was `thesis_pi`, and
    /// `thesis` in the step).
    pub aliases: &'static [&'static str],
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

/// The factor by which the `thesis_pi_velocity` ablation reads the thesis's PI gains as
/// velocity gains: PI_UNIT = 20/13 (um/s per um) per thesis unit, chosen once so that the
/// step's Kp = 13 gives kp = 20 /s, the gain at which the twin's step saturates its approach as
/// the thesis's Fig. 9 does; Ki per second. Both gains share the thesis's unknown unit, so
/// Kp / Ki (the integral time) carries over exactly. The thesis's own controller set coil
/// currents ([`Setup::thesis_pi_current_with`]); this reading is not it.
pub const PI_UNIT: f64 = 20.0 / 13.0;

impl Setup {
    /// Thesis Part I as built (II-E, II-F): a PI per axis on the tracker's pixel error, its
    /// output the current of the one coil on that axis's side in 8-bit DAC counts, 10 Hz, the
    /// thesis tracker, with the thesis's gains `kp`, `ki` for this experiment read as counts per
    /// pixel and counts per pixel-frame (the error summed once per frame). The loop neither
    /// predicts across the actuation delay nor models the exposure, and the estimator trusts
    /// the tracker (force model uncertain by 100 %, no outlier gate), so the PI acts on the
    /// tracker's output, as the thesis's did.
    pub fn thesis_pi_current_with(kp: f64, ki: f64) -> Setup {
        Setup {
            label: "thesis_pi_current",
            aliases: &[],
            description: "thesis Part I as built: PI per axis on the pixel error, its output the coil current of the one coil on that axis in 8-bit DAC counts, thesis tracker, 10 Hz, the thesis's gains for this experiment",
            rate_hz: 10.0,
            tracker: TrackerMode::Thesis,
            controller: ControllerKind::PiCurrent,
            allocator: AllocatorKind::Axis,
            switching: SwitchRule::Progress,
            replan_online: false,
            changes: vec![
                ("control.pi_current.kp_counts_per_px", serde_json::json!(kp)),
                ("control.pi_current.ki_counts_per_px", serde_json::json!(ki)),
                ("estimator.actuation_delay_s", serde_json::json!(0.0)),
                ("estimator.exposure_s", serde_json::json!(0.0)),
                ("estimator.force_uncertainty", serde_json::json!(1.0)),
                ("estimator.outlier_gate_sigma", serde_json::json!(1e6)),
                // The thesis identified nothing online and scheduled nothing by its rate
                // (issue 26 is ours).
                ("identification.enabled", serde_json::json!(false)),
                ("estimator.drift_bandwidth_factor", serde_json::json!(0.0)),
            ],
            objective: Objective::Distance,
        }
    }

    /// [`Setup::thesis_pi_current_with`] the step's gains (thesis Fig. 9: Kp = 13, Ki = 0.5).
    pub fn thesis_pi_current() -> Setup {
        Setup::thesis_pi_current_with(13.0, 0.5)
    }

    /// An ablation, not the thesis's controller: the thesis's PI gains read as velocity gains
    /// (see [`PI_UNIT`]: kp_per_s = PI_UNIT Kp, ki_per_s2 = PI_UNIT Ki) through the axis
    /// allocator's linearisation, one coil per axis, 10 Hz, the thesis tracker. It was
    /// `reproduce`'s `thesis_pi` (and `thesis` in the step), names still written beside it.
    pub fn thesis_pi_velocity_with(kp: f64, ki: f64) -> Setup {
        Setup {
            label: "thesis_pi_velocity",
            aliases: &["thesis_pi"],
            description: "ablation (not the thesis's controller): the thesis's PI gains read as a velocity gain, linearised by the axis allocator (one coil per axis), thesis tracker, 10 Hz",
            rate_hz: 10.0,
            tracker: TrackerMode::Thesis,
            controller: ControllerKind::Pi,
            allocator: AllocatorKind::Axis,
            switching: SwitchRule::Progress,
            replan_online: false,
            changes: vec![
                ("control.pi.kp_per_s", serde_json::json!(PI_UNIT * kp)),
                ("control.pi.ki_per_s2", serde_json::json!(PI_UNIT * ki)),
                ("identification.enabled", serde_json::json!(false)),
                ("estimator.drift_bandwidth_factor", serde_json::json!(0.0)),
            ],
            objective: Objective::Distance,
        }
    }

    /// The velocity-gain ablation with the step's gains (Kp = 13, Ki = 0.5): the setup that was
    /// called `thesis_pi`.
    pub fn thesis_pi() -> Setup {
        Setup::thesis_pi_velocity_with(13.0, 0.5)
    }

    /// Thesis Part II: line tracking with smooth switching, all force in the wanted direction,
    /// 10 Hz, the thesis tracker. The force direction comes from our allocator: the thesis's own
    /// LM solver was unstable (see the `thesis_lm` runs).
    pub fn thesis_line(switching: SwitchRule) -> Setup {
        Setup {
            label: "thesis",
            aliases: &[],
            description: "thesis Part II: line tracking (eq. 1-5) at the largest force, thesis tracker, 10 Hz",
            rate_hz: 10.0,
            tracker: TrackerMode::Thesis,
            controller: ControllerKind::Line,
            allocator: AllocatorKind::Optimal,
            switching,
            replan_online: false,
            // The thesis identified nothing online and scheduled nothing by its rate (issue 26
            // is ours).
            changes: vec![
                ("identification.enabled", serde_json::json!(false)),
                ("estimator.drift_bandwidth_factor", serde_json::json!(0.0)),
            ],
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
            aliases: &[],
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

    /// `best` at another loop rate, under its own label (the robustness sweep's step at 10, 30
    /// and 100 Hz is an experiment per rate, `best` in each).
    pub fn best_at(rate_hz: f64) -> Setup {
        Setup {
            rate_hz,
            ..Setup::best()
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
            ControllerKind::Pi => "PI per axis, velocity output",
            ControllerKind::PiCurrent => "PI per axis, output the coil current in DAC counts",
            ControllerKind::Line => "line tracker (thesis Part II eq. 1-5)",
            ControllerKind::Follower => "path follower",
        };
        let allocator = match (self.controller, self.allocator) {
            (ControllerKind::PiCurrent, _) => "none (the controller sets the currents)",
            (_, AllocatorKind::Axis) => "axis (one coil per axis)",
            (_, AllocatorKind::ThesisLm) => "thesis LM",
            (_, AllocatorKind::Optimal) => "optimal",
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
        if !matches!(
            self.controller,
            ControllerKind::Pi | ControllerKind::PiCurrent
        ) {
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
