//! The shapes of the REST answers and of the refusals, as types: the OpenAPI document's
//! response schemas are generated from them, and `tests/openapi.rs` checks real answers
//! against those schemas.

use serde::Serialize;
use utoipa::{IntoResponses, ToSchema};

use super::actions::PointBody;
use super::audit::AuditEntry;
use super::auth::{LeaseInfo, Role};
use super::error::ApiError;
use crate::config::ControlConfig;
use crate::recording::RunInfo;
use crate::rig::sim::BeadTruth;
pub use crate::runtime::requests::{
    CalibratingReply, ClicksReply, LoopReply, PresetReply, ResetReply, RevisionReply,
};
use crate::runtime::telemetry::{CalibrationInfo, ObstacleInfo, ParticleInfo};
use crate::runtime::{Mode, Telemetry};

/// The answer to any command ([`super::actions::perform`]): what REST answers with, and a
/// WebSocket `reply`'s `result`. Each endpoint's own shape is in the document.
#[derive(Clone, Debug, Serialize)]
#[serde(untagged)]
pub enum Reply {
    /// The loop's answer.
    Loop(LoopReply),
    Stopped(StoppedReply),
    LeaseTaken(LeaseTakenReply),
    LeaseReleased(LeaseReleasedReply),
    Injected(InjectedReply),
    Run(RunInfo),
}

/// Everything at once: the latest telemetry, with the lease and who is asking.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct StatusReply {
    #[serde(flatten)]
    pub telemetry: Telemetry,
    pub lease: LeaseInfo,
    pub role: Role,
    pub client: String,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ParticlesReply {
    pub particles: Vec<ParticleInfo>,
    /// Id of the steered bead.
    pub selected: Option<u32>,
    pub revision: u64,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct TargetReply {
    /// The target [um], null when there is none.
    pub target: Option<PointBody>,
    pub revision: u64,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct WaypointsReply {
    /// The waypoints [um].
    pub waypoints: Vec<PointBody>,
    /// The last waypoint joins back to the first.
    pub closed: bool,
    pub revision: u64,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ObstaclesReply {
    pub obstacles: Vec<ObstacleInfo>,
    pub revision: u64,
}

/// The controller, allocator and every gain, with the controller's revision.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ControllerReply {
    #[serde(flatten)]
    pub control: ControlConfig,
    pub revision: u64,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ModeReply {
    pub mode: Mode,
    pub revision: u64,
}

/// The emergency stop is latched: the safety gate refuses every non-zero current until reset.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct StoppedReply {
    pub stopped: bool,
    /// The coil driver confirmed zero (else the answer is a 500 `coils_not_zero`).
    pub coils_zero: bool,
    /// From the request reaching the gate to the driver's confirmation [ms].
    pub latency_ms: f64,
}

/// The faults are injected into the twin.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct InjectedReply {
    pub injected: bool,
}

/// Field, grad(B^2), force and velocity at a point, as `microsteer field --json`.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FieldReply {
    pub x_um: f64,
    pub y_um: f64,
    /// [A], +x, -x, +y, -y.
    pub currents_a: [f64; 4],
    pub diameter_um: f64,
    pub b_mt: [f64; 2],
    pub grad_b2_mt2_per_mm: [f64; 2],
    pub force_n: [f64; 2],
    pub velocity_um_s: [f64; 2],
    /// The field model in use.
    pub model: String,
}

/// The transform in use, a pending result, and the calibration's revision.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct CalibrationReply {
    #[serde(flatten)]
    pub calibration: CalibrationInfo,
    pub rotation_deg: f64,
    pub revision: u64,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct LeaseReply {
    pub lease: LeaseInfo,
}

/// The lease given back; `stopped`: the rig was driving and is now idle with the coils zero.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct LeaseReleasedReply {
    pub lease: LeaseInfo,
    pub stopped: bool,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct LeaseTakenReply {
    pub lease: LeaseInfo,
    /// The operator it was taken from, when taken over.
    pub taken_from: Option<String>,
    /// The lease's id (128 random bits, hex): send it in `X-Microsteer-Lease` with every
    /// command and heartbeat. Only the holder knows it.
    pub lease_id: String,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct HeartbeatReply {
    pub lease: LeaseInfo,
    /// The lease id sent is the lease held now (and it was refreshed).
    pub holder: bool,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct AuditReply {
    pub entries: Vec<AuditEntry>,
}

/// The twin's ground truth.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct TruthReply {
    pub simulated: bool,
    pub time_s: f64,
    pub beads: Vec<BeadTruth>,
}

/// How an operator command may be refused; nothing changed. The body is always the error.
#[allow(dead_code)]
#[derive(IntoResponses)]
pub enum CommandRefusals {
    /// The body is not JSON of this shape; `field` names where.
    #[response(status = 400)]
    BadRequest(ApiError),
    /// No operator token (`unauthorized`): viewers may only watch; or no lease id in
    /// `X-Microsteer-Lease` (`lease_required`): take the lease first.
    #[response(status = 401)]
    Unauthorized(ApiError),
    /// The operator token is wrong.
    #[response(status = 403)]
    Forbidden(ApiError),
    /// The index or id names nothing.
    #[response(status = 404)]
    NotFound(ApiError),
    /// Another operator holds the lease (`lease_held`), the lease id is not the lease held now
    /// (`lease_required`: it lapsed or was released), or the rig's state does not allow it now
    /// (`conflict`: e.g. one more item on a list at its cap; `does_not_fit`: a preset).
    #[response(status = 409)]
    Conflict(ApiError),
    /// The body is larger than `server.max_body_bytes`.
    #[response(status = 413)]
    TooLarge(ApiError),
    /// A value is out of range; `field` names it.
    #[response(status = 422)]
    Invalid(ApiError),
    /// This client sent more than `server.command_rate_per_s` commands a second (`rate_limited`).
    #[response(status = 429)]
    RateLimited(ApiError),
    /// The control loop has stopped, did not answer within `server.command_timeout_s` (the
    /// command was dropped), or this rig cannot do it.
    #[response(status = 503)]
    Unavailable(ApiError),
}

/// How an operator command without a body may be refused; nothing changed.
#[allow(dead_code)]
#[derive(IntoResponses)]
pub enum BodylessRefusals {
    /// No operator token (`unauthorized`): viewers may only watch; or no lease id in
    /// `X-Microsteer-Lease` (`lease_required`): take the lease first.
    #[response(status = 401)]
    Unauthorized(ApiError),
    /// The operator token is wrong.
    #[response(status = 403)]
    Forbidden(ApiError),
    /// The index names nothing.
    #[response(status = 404)]
    NotFound(ApiError),
    /// Another operator holds the lease (`lease_held`), the lease id is not the lease held now
    /// (`lease_required`: it lapsed or was released), or the rig's state does not allow it now.
    #[response(status = 409)]
    Conflict(ApiError),
    /// This client sent more than `server.command_rate_per_s` commands a second (`rate_limited`).
    #[response(status = 429)]
    RateLimited(ApiError),
    /// The control loop has stopped, did not answer within `server.command_timeout_s` (the
    /// command was dropped), or this rig cannot do it.
    #[response(status = 503)]
    Unavailable(ApiError),
}

/// The largest speed per direction, keyed by degrees counter-clockwise from +x ("0", "5", ...),
/// in direction order.
#[derive(Clone, Debug)]
pub struct DegreeSpeeds(pub Vec<f64>);

impl Serialize for DegreeSpeeds {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let n = self.0.len().max(1) as f64;
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (k, v) in self.0.iter().enumerate() {
            let deg = (360.0 * k as f64 / n * 1e6).round() / 1e6;
            map.serialize_entry(&format!("{deg}"), v)?;
        }
        map.end()
    }
}

/// The force-authority map at one point, as `microsteer authority --json`.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct AuthorityReply {
    /// Which backend computed it: "cpu", "wgpu-gpu" or "wgpu-cpu-adapter".
    pub backend: String,
    pub x_um: f64,
    pub y_um: f64,
    /// Largest speed [um/s] reachable exactly in each direction, keyed by degrees ("0", "5", ...).
    #[schema(value_type = std::collections::BTreeMap<String, f64>)]
    pub max_speed_um_s: DegreeSpeeds,
}

/// A grid's size and bounds in the rig frame [um]; cells row by row from (x_min, y_min).
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct GridReply {
    pub width_cells: u32,
    pub height_cells: u32,
    pub x_min_um: f64,
    pub y_min_um: f64,
    pub x_max_um: f64,
    pub y_max_um: f64,
}

impl GridReply {
    pub fn of(grid: &crate::planning::GridSpec) -> GridReply {
        let b = grid.bounds();
        GridReply {
            width_cells: grid.width_cells(),
            height_cells: grid.height_cells(),
            x_min_um: b.x_min_um,
            y_min_um: b.y_min_um,
            x_max_um: b.x_max_um,
            y_max_um: b.y_max_um,
        }
    }
}

/// The force-authority map over the camera view.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct AuthorityMapReply {
    /// Which backend computed it: "cpu", "wgpu-gpu" or "wgpu-cpu-adapter".
    pub backend: String,
    pub grid: GridReply,
    /// Directions given per cell in `speeds_um_s`: k * 360 / directions deg from +x.
    pub directions: usize,
    /// Per cell, the largest speed in its slowest direction (of the map's 72) [um/s].
    pub slowest_um_s: Vec<f64>,
    /// Per cell, the largest speed in its fastest direction (of 72) [um/s].
    pub fastest_um_s: Vec<f64>,
    /// Per cell and direction, `[cell * directions + k]`, the largest speed [um/s].
    pub speeds_um_s: Vec<f64>,
}
