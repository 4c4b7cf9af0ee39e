//! What handlers may ask of the loop, and how the loop answers.
//!
//! Commands arrive on a bounded channel and are applied between ticks; each carries a oneshot
//! reply so a REST handler returns the real result or error. A client's requests are data
//! ([`super::requests`]); the commands here wrap them.

use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

pub use super::requests::{Answer, Request};
use crate::vision::MarkerCalibration;

pub use crate::control::Mode;

/// Which planner `POST plan` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlannerChoice {
    /// A* on the weight map, smoothed: the path becomes the waypoints.
    Astar,
    /// Where the potential field alone would take the bead (a streamline), and whether it gets
    /// stuck.
    Potential,
    /// The A* plan the combined planner would use as sub-targets.
    Combined,
}

/// A planner's answer, shown before Go: the plan as `microsteer plan --json` reports it
/// ([`crate::planning::PlanReport`], its keys inline) with what only the loop knows.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PlanPreview {
    pub planner: PlannerChoice,
    #[serde(flatten)]
    pub plan: crate::planning::PlanReport,
    /// The potential streamline ends in a local minimum, not at the target.
    pub stuck: bool,
    /// Planning time [ms].
    pub duration_ms: f64,
    /// Revision of the waypoints after the plan (A* replaces them).
    pub waypoints_revision: u64,
}

/// The A* weight map (thesis Algorithm 1) for display.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct CostMap {
    pub width_cells: u32,
    pub height_cells: u32,
    pub x_min_um: f64,
    pub y_min_um: f64,
    pub x_max_um: f64,
    pub y_max_um: f64,
    /// Row-major from the bottom row (j = 0 at y_min) up: the weight of each cell (0 free, up
    /// to `max_weight`), or -1 where the cell is inside an obstacle.
    pub weights: Vec<i16>,
    pub max_weight: u32,
}

/// Why a command was refused. Nothing changed.
#[derive(Clone, Debug, PartialEq, thiserror::Error, Serialize)]
#[serde(tag = "error", rename_all = "snake_case")]
pub enum CommandError {
    /// A value is out of range or malformed.
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    /// The loop's state does not allow it now (no target, a latched fault...).
    #[error("{message}")]
    Conflict { message: String },
    /// A preset that, moved into the camera's view, would leave the reservoir: it depends on
    /// the calibration in use, not on the request's values.
    #[error("{message}")]
    DoesNotFit { message: String },
    /// It refers to something that does not exist.
    #[error("{message}")]
    NotFound { message: String },
    /// Not possible with this rig (e.g. the marker plate scene on a real rig).
    #[error("{message}")]
    Unavailable { message: String },
    /// The loop has stopped.
    #[error("the control loop is not running")]
    Stopped,
}

impl CommandError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        CommandError::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    pub fn conflict(message: impl Into<String>) -> Self {
        CommandError::Conflict {
            message: message.into(),
        }
    }
}

pub type Reply<T> = oneshot::Sender<Result<T, CommandError>>;

/// An edit of a list resource (waypoints, obstacles), applied in order by the loop so that
/// edits arriving within one tick never overwrite each other.
#[derive(Clone, Debug, PartialEq)]
pub enum ListEdit<T> {
    Replace(Vec<T>),
    /// Insert at `index` (append when `None`).
    Insert {
        index: Option<usize>,
        item: T,
    },
    Update {
        index: usize,
        item: T,
    },
    Delete {
        index: usize,
    },
    Clear,
}

impl<T: Clone> ListEdit<T> {
    /// The list after the edit; `what` names the list in errors.
    pub fn applied(&self, list: &[T], what: &str) -> Result<Vec<T>, CommandError> {
        let missing = |index: usize| CommandError::NotFound {
            message: format!(
                "{what}[{index}] does not exist ({} in the list)",
                list.len()
            ),
        };
        let mut out = list.to_vec();
        match self {
            ListEdit::Replace(items) => out = items.clone(),
            ListEdit::Insert { index: None, item } => out.push(item.clone()),
            ListEdit::Insert {
                index: Some(i),
                item,
            } => {
                if *i > out.len() {
                    return Err(missing(*i));
                }
                out.insert(*i, item.clone());
            }
            ListEdit::Update { index, item } => {
                *out.get_mut(*index).ok_or_else(|| missing(*index))? = item.clone();
            }
            ListEdit::Delete { index } => {
                if *index >= out.len() {
                    return Err(missing(*index));
                }
                out.remove(*index);
            }
            ListEdit::Clear => out.clear(),
        }
        Ok(out)
    }
}

/// What the loop answers a jog with.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JogAnswer {
    /// The mode's revision (it goes up when this jog started mode jog).
    pub revision: u64,
    /// This jog switched the loop to mode jog (from another mode).
    pub started: bool,
    /// The velocity now demanded through the water [um/s].
    pub velocity_um_s: [f64; 2],
    /// The largest speed the coils give along it at the bead [um/s]; null for a zero demand.
    pub reach_um_s: Option<f64>,
    /// The demand holds this long unless sent again (`loop.jog_timeout_s`) [s].
    pub expires_in_s: f64,
}

/// What the loop is sent: a client's [`Request`] (data, as the socket names it) with its reply,
/// or one of the steps only the server itself takes (the e-stop's latch, the lease's end, the
/// calibration's save-then-apply, the twin's faults, the map computed off the loop).
pub enum Command {
    /// A client's request, answered with the loop's reply and what it wrote.
    Request {
        request: Request,
        reply: Reply<Answer>,
    },
    EmergencyStop {
        reason: String,
        reply: Reply<()>,
    },
    /// The operator holding the lease went silent: stop driving, latch a fault.
    OperatorLost {
        who: String,
    },
    /// The operator released the lease: if driving, stop (mode idle, coils zero); answers
    /// whether it was driving.
    LeaseReleased {
        who: String,
        reply: Reply<bool>,
    },
    /// The result waiting to be accepted (the handler saves it, then applies it).
    PendingCalibration {
        reply: Reply<MarkerCalibration>,
    },
    /// Use this calibration from now on (`saved_to`: the file it was saved in).
    ApplyCalibration {
        calibration: MarkerCalibration,
        saved_to: Option<std::path::PathBuf>,
        reply: Reply<u64>,
    },
    /// Twin only: inject or clear faults (tests and demonstrations).
    SimFaults {
        faults: crate::rig::sim::SimFaults,
        reply: Reply<()>,
    },
    /// The force-authority map for the speed schedule, computed off the loop (once per server).
    SpeedMap {
        map: std::sync::Arc<crate::authority::AuthorityMap>,
    },
    Shutdown,
}

impl Command {
    /// Commands that stop or hold the rig: the loop takes them before any other, so a queue of
    /// edits from a busy client cannot delay a stop. A jog is not one, even to zero: jogs keep
    /// their order among themselves (a release must not overtake the demand before it); what
    /// bounds a jog's motion is its expiry, and idle, hold and the e-stop still go first.
    pub fn is_safety(&self) -> bool {
        match self {
            Command::Request { request, .. } => request.is_stop(),
            Command::EmergencyStop { .. }
            | Command::OperatorLost { .. }
            | Command::LeaseReleased { .. }
            | Command::Shutdown => true,
            Command::PendingCalibration { .. }
            | Command::ApplyCalibration { .. }
            | Command::SimFaults { .. }
            | Command::SpeedMap { .. } => false,
        }
    }

    /// Whoever asked has stopped waiting (its request timed out): the loop drops the command
    /// rather than act on it late, when the operator has been told it failed.
    pub fn abandoned(&self) -> bool {
        match self {
            Command::Request { reply, .. } => reply.is_closed(),
            Command::ApplyCalibration { reply, .. } => reply.is_closed(),
            Command::EmergencyStop { reply, .. } | Command::SimFaults { reply, .. } => {
                reply.is_closed()
            }
            Command::LeaseReleased { reply, .. } => reply.is_closed(),
            Command::PendingCalibration { reply } => reply.is_closed(),
            Command::OperatorLost { .. } | Command::SpeedMap { .. } | Command::Shutdown => false,
        }
    }
}
