//! What a client may ask of the loop, as data: one serde enum, [`Request`], with the names and
//! bodies the WebSocket uses (`{"action": "set_target", "body": {"x_um": 100, "y_um": 0}}`),
//! and the loop's typed answers. The API wraps a request in its action (beside what the API does
//! itself: the lease, the e-stop, the runs) and the loop's [`super::Command::Request`] carries
//! it to [`super::LoopCore::request`] (`loop_requests.rs`), which applies it on the loop's own state (merging a
//! controller patch, fitting a preset into the view, checking the waypoint cap) and answers
//! with the [`LoopReply`] and the [`Written`] resource a reader must see (read-your-writes).
//!
//! Adding a command: a variant here (its body a struct the REST handler takes as it is), its arm
//! in `LoopCore::request` (`loop_requests.rs`), and the REST handler (`api/rest.rs`, with its
//! line in `api::api_router`); the name is derived (`strum`), the resource is
//! the one the loop reports it wrote.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::commands::{JogAnswer, Mode, PlanPreview, PlannerChoice};
use super::telemetry::Resource;
use crate::control::path::presets::PresetName;
use crate::geometry::PixelTransform;
use crate::planning::Obstacle;

/// A point of the rig frame [um].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PointBody {
    pub x_um: f64,
    pub y_um: f64,
}

impl PointBody {
    pub fn vector(self) -> Vector2<f64> {
        Vector2::new(self.x_um, self.y_um)
    }
}

/// A jog demand: the velocity through the water to move the bead at, rig frame [um/s]. It holds
/// for `loop.jog_timeout_s` unless sent again; zero (the stick released) stops pushing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JogBody {
    pub vx_um_s: f64,
    pub vy_um_s: f64,
}

impl JogBody {
    /// Both components exactly zero (-0.0 too): no push at all. A NaN is not a release (it is
    /// charged, then refused by name).
    pub fn is_release(&self) -> bool {
        self.vx_um_s == 0.0 && self.vy_um_s == 0.0
    }
}

/// A point of the pixel frame [px].
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PixelBody {
    pub x_px: f64,
    pub y_px: f64,
}

#[derive(Clone, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct WaypointsBody {
    pub waypoints: Vec<PointBody>,
    /// Join the last waypoint back to the first and go round again. Default false.
    #[serde(default)]
    pub closed: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct InsertWaypointBody {
    pub x_um: f64,
    pub y_um: f64,
    /// Insert before this index; append when left out.
    #[serde(default)]
    pub index: Option<usize>,
}

#[derive(Clone, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ObstaclesBody {
    pub obstacles: Vec<Obstacle>,
}

/// A waypoint preset (`control::path::presets`): the waypoints are replaced by the shape, closed.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PresetBody {
    pub name: PresetName,
    /// Size [um]: the circle's diameter, the figure-eight's width and height, the square's side;
    /// positive, at most the reservoir's width.
    pub size_um: f64,
    /// Centre [um]; when left out, the target, else the bead, else the middle of the view. The
    /// shape is moved until all of it is at least 40 px inside the camera's view.
    #[serde(default)]
    pub centre_um: Option<[f64; 2]>,
}

/// Any subset of the controller resource (`{controller, allocator, pi, line, follower}`), merged
/// by the loop into the one in use; its schema is the controller's
/// ([`crate::config::ControlConfig`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(transparent)]
pub struct ControllerPatch(pub Value);

impl utoipa::PartialSchema for ControllerPatch {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        <crate::config::ControlConfig as utoipa::PartialSchema>::schema()
    }
}

impl utoipa::ToSchema for ControllerPatch {}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SelectBody {
    pub id: u32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlanBody {
    pub planner: PlannerChoice,
    /// What A* minimises: `distance` (default: `planning.objective`) or `time`, the travel time at
    /// the speeds the force-authority map gives (A* only).
    #[serde(default)]
    pub objective: Option<crate::planning::Objective>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModeBody {
    pub mode: Mode,
}

#[derive(Clone, Copy, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClicksBody {
    pub centre_px: PixelBody,
    pub right_px: PixelBody,
}

/// The loop's requests, as sent over the WebSocket: `{"type": "command", "id": 1, "action":
/// "set_target", "body": {"x_um": 100, "y_um": 0}}`. Each has a REST twin whose body is the
/// variant's (see the docs page).
#[derive(
    Clone,
    Debug,
    PartialEq,
    Deserialize,
    utoipa::ToSchema,
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(
    tag = "action",
    content = "body",
    rename_all = "snake_case",
    deny_unknown_fields
)]
#[strum(serialize_all = "snake_case")]
pub enum Request {
    SetTarget(PointBody),
    ClearTarget,
    SetWaypoints(WaypointsBody),
    AddWaypoint(InsertWaypointBody),
    MoveWaypoint {
        index: usize,
        x_um: f64,
        y_um: f64,
    },
    DeleteWaypoint {
        index: usize,
    },
    ClearWaypoints,
    WaypointPreset(PresetBody),
    SetObstacles(ObstaclesBody),
    AddObstacle(Obstacle),
    MoveObstacle {
        index: usize,
        obstacle: Obstacle,
    },
    DeleteObstacle {
        index: usize,
    },
    ClearObstacles,
    Plan(PlanBody),
    /// Any subset of `{controller, allocator, pi, line, follower}`; the rest stays.
    SetController(ControllerPatch),
    SetMode(ModeBody),
    /// Follow the waypoints if there are any, else hold the target (decided by the loop).
    Go,
    /// Stop moving and hold the bead where it is now (target, waypoints and obstacles stay).
    Hold,
    /// Drive by hand (a gamepad): move through the water at this velocity until
    /// `loop.jog_timeout_s` passes without another; switches to mode jog.
    Jog(JogBody),
    SelectParticle(SelectBody),
    Reset,
    CalibrationStart,
    CalibrationClicks(ClicksBody),
    CalibrationCancel,
    /// Identify what the model cannot know (issue 26): `timing` drives a short open-loop
    /// excitation and fits the actuation delay and the exposure to the response
    /// (`identification.timing_duration_s`; the result in the telemetry's
    /// `timing_identification` and the event `timing_identified`, saved beside the camera
    /// calibration). The field self-calibration is not run by the loop yet (`microsteer
    /// identify --field`): `field` is not a value here until it is.
    Identify(IdentifyBody),
}

/// What to identify.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum IdentifyWhat {
    Timing,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentifyBody {
    pub what: IdentifyWhat,
}

/// An identification started: it runs for about `duration_s` of loop time.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct IdentifyingReply {
    pub what: IdentifyWhat,
    /// How long its excitation runs [s].
    pub duration_s: f64,
}

impl Request {
    /// The name the socket uses (the serde tag), for the audit log.
    pub fn name(&self) -> &'static str {
        self.into()
    }

    /// The stops among the loop's requests: hold and idle (issue 24: never rate-limited, taken
    /// by the loop before anything queued). A zero jog is never rate-limited either but keeps
    /// its place in the queue (the API's `never_limited` says why).
    pub fn is_stop(&self) -> bool {
        matches!(
            self,
            Request::Hold | Request::SetMode(ModeBody { mode: Mode::Idle })
        )
    }
}

/// The resource a request changed and its revision after the change: the API answers once the
/// published state carries it (read-your-writes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Written {
    pub resource: Resource,
    pub revision: u64,
}

/// The loop's answer to a request.
#[derive(Clone, Debug, PartialEq)]
pub struct Answer {
    pub reply: LoopReply,
    pub written: Option<Written>,
}

impl Answer {
    /// `resource` is at `revision` now; the reply is that revision.
    pub fn revised(resource: Resource, revision: u64) -> Answer {
        Answer {
            reply: LoopReply::Revision(RevisionReply { revision }),
            written: Some(Written { resource, revision }),
        }
    }

    /// A reply that changed no resource with a revision.
    pub fn reply(reply: LoopReply) -> Answer {
        Answer {
            reply,
            written: None,
        }
    }
}

/// What the loop answers, as the REST endpoints answer it (each with its schema in the document).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum LoopReply {
    Revision(RevisionReply),
    Preset(PresetReply),
    Plan(PlanPreview),
    Jog(JogAnswer),
    Reset(ResetReply),
    Calibrating(CalibratingReply),
    Clicks(ClicksReply),
    Identifying(IdentifyingReply),
}

/// The changed resource's revision: the state published now carries the change.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct RevisionReply {
    pub revision: u64,
}

/// The preset's waypoints are set (closed).
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PresetReply {
    pub revision: u64,
    /// How many waypoints.
    pub count: usize,
    /// The centre used [um]: the one asked for, moved so that the whole shape is in view.
    pub centre_um: [f64; 2],
}

/// The latched faults are cleared.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ResetReply {
    pub reset: bool,
}

/// Whether the marker-plate view is up now.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct CalibratingReply {
    pub calibrating: bool,
}

/// The calibration the clicks give, waiting to be accepted.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ClicksReply {
    pub transform: PixelTransform,
    pub rotation_deg: f64,
    pub centre_dot_px: [f64; 2],
    pub right_dot_px: [f64; 2],
    pub dots_used: usize,
    pub residual_rms_px: f64,
}

/// JSON merge of `patch` into `base` (objects recursively, anything else replaced): how a
/// controller patch applies to the controller in use.
pub fn merge(base: &mut Value, patch: Value) {
    match (base, patch) {
        (Value::Object(b), Value::Object(p)) => {
            for (k, v) in p {
                merge(b.entry(k).or_insert(Value::Null), v);
            }
        }
        (b, p) => *b = p,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;
    use strum::VariantNames;

    #[test]
    fn requests_parse_by_the_sockets_names() {
        let a: Request = serde_json::from_value(
            json!({"action": "set_target", "body": {"x_um": 1.0, "y_um": 2.0}}),
        )
        .unwrap();
        assert_eq!(
            a,
            Request::SetTarget(PointBody {
                x_um: 1.0,
                y_um: 2.0
            })
        );
        assert_eq!(a.name(), "set_target");
        let a: Request = serde_json::from_value(json!({"action": "reset"})).unwrap();
        assert_eq!(a, Request::Reset);
        let a: Request =
            serde_json::from_value(json!({"action": "set_mode", "body": {"mode": "follow"}}))
                .unwrap();
        assert_eq!(a, Request::SetMode(ModeBody { mode: Mode::Follow }));
        assert!(serde_json::from_value::<Request>(json!({"action": "launch"})).is_err());
        assert!(serde_json::from_value::<Request>(
            json!({"action": "set_target", "body": {"x_um": 1.0}})
        )
        .is_err());
    }

    /// The derived names are serde's tags: every name is one serde knows (its error, if any,
    /// is about the body, never an unknown variant).
    #[test]
    fn derived_names_are_the_serde_tags() {
        for name in Request::VARIANTS {
            if let Err(e) = serde_json::from_value::<Request>(json!({"action": name})) {
                assert!(!e.to_string().contains("unknown variant"), "{name}: {e}");
            }
        }
        let hold: Request = serde_json::from_value(json!({"action": "hold"})).unwrap();
        assert_eq!(hold.name(), "hold");
        let clicks: Request = serde_json::from_value(json!({"action": "calibration_clicks",
            "body": {"centre_px": {"x_px": 1, "y_px": 2}, "right_px": {"x_px": 3, "y_px": 4}}}))
        .unwrap();
        assert_eq!(clicks.name(), "calibration_clicks");
    }

    #[test]
    fn merge_patches_objects() {
        let mut base = json!({"a": 1, "b": {"c": 2, "d": 3}});
        merge(&mut base, json!({"b": {"c": 5}, "e": true}));
        assert_eq!(base, json!({"a": 1, "b": {"c": 5, "d": 3}, "e": true}));
    }
}
