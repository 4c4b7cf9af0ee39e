//! Everything a client may ask the rig to do, in one place: REST handlers and WebSocket
//! commands both build an [`Action`] and call [`perform`], so both get the same checks (role,
//! lease, values) and the same answers.
//!
//! Long on purpose: one dispatch for every action, so REST and the socket
//! cannot drift apart.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::auth::{Actor, Role};
use super::error::ApiError;
use super::AppState;
use crate::control::path::presets::PresetName;
use crate::planning::Obstacle;
use crate::rig::sim::SimFaults;
use crate::rig::RigError;
use crate::runtime::{Command, CommandError, ListEdit, Mode, PlannerChoice};

/// A point of the rig frame [um].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PointBody {
    pub x_um: f64,
    pub y_um: f64,
}

impl PointBody {
    fn vector(self) -> Vector2<f64> {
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
/// into the current one; its schema is the controller's ([`crate::config::ControlConfig`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(transparent)]
pub struct ControllerPatch(pub Value);

impl utoipa::PartialSchema for ControllerPatch {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        <crate::config::ControlConfig as utoipa::PartialSchema>::schema()
    }
}

impl utoipa::ToSchema for ControllerPatch {}

/// How far inside the camera's view a preset's waypoints are kept [px].
pub const PRESET_MARGIN_PX: f64 = 40.0;

/// A fault to inject into the twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum InjectedFault {
    Timeout,
    Disconnected,
    Protocol,
    /// Coils only: the driver panics on its next write (a bug in the loop thread), to show
    /// that a crashed loop zeroes the coils, answers 503 and stops the server.
    Panic,
}

impl InjectedFault {
    /// The faults a camera may be given, by their wire names: all but `panic`, which is for
    /// the coils only (`perform` refuses it for the camera; the document states this list).
    pub const CAMERA: [&'static str; 3] = ["timeout", "disconnected", "protocol"];
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SimFaultsBody {
    #[serde(default)]
    pub camera: Option<InjectedFault>,
    #[serde(default)]
    pub coils: Option<InjectedFault>,
    /// The camera hangs this long from its next frame [ms], at most 600000 (a camera that
    /// stops answering; the loop's frame deadline turns it into a camera fault).
    #[serde(default)]
    pub camera_stall_ms: Option<u64>,
    /// A job on the server's blocking pool hangs this long [ms], at most 600000 (a stuck file
    /// read or computation): a stop signal must not wait for it.
    #[serde(default)]
    pub blocking_stall_ms: Option<u64>,
}

impl SimFaultsBody {
    fn faults(self) -> SimFaults {
        let make = |f: Option<InjectedFault>, device: &str| {
            f.map(|f| match f {
                InjectedFault::Timeout => RigError::Timeout {
                    device: device.into(),
                    waited_ms: 1000,
                },
                InjectedFault::Disconnected => RigError::Disconnected {
                    device: device.into(),
                    reason: "injected".into(),
                },
                InjectedFault::Protocol | InjectedFault::Panic => RigError::Protocol {
                    device: device.into(),
                    message: "injected".into(),
                },
            })
        };
        let coils_panic = self.coils == Some(InjectedFault::Panic);
        SimFaults {
            camera: make(self.camera, "sim camera"),
            coils: make(
                self.coils.filter(|f| *f != InjectedFault::Panic),
                "sim coils",
            ),
            camera_stall_ms: self.camera_stall_ms,
            coils_panic,
        }
    }
}

/// Every command, as sent over the WebSocket: `{"type": "command", "id": 1, "action":
/// "set_target", "body": {"x_um": 100, "y_um": 0}}`. Each has a REST twin (see the docs page).
#[derive(Clone, Debug, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(
    tag = "action",
    content = "body",
    rename_all = "snake_case",
    deny_unknown_fields
)]
pub enum Action {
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
    Plan {
        planner: PlannerChoice,
        /// `distance` (default: `planning.objective`) or `time` (A* only).
        #[serde(default)]
        objective: Option<crate::planning::Objective>,
    },
    /// Any subset of `{controller, allocator, pi, line, follower}`; the rest stays.
    SetController(ControllerPatch),
    SetMode {
        mode: Mode,
    },
    /// Follow the waypoints if there are any, else hold the target (decided by the loop).
    Go,
    /// Stop moving and hold the bead where it is now (target, waypoints and obstacles stay).
    Hold,
    /// Drive by hand (a gamepad): move through the water at this velocity until
    /// `loop.jog_timeout_s` passes without another; switches to mode jog.
    Jog(JogBody),
    SelectParticle {
        id: u32,
    },
    Estop {
        #[serde(default)]
        reason: String,
    },
    Reset,
    CalibrationStart,
    CalibrationClicks {
        centre_px: PixelBody,
        right_px: PixelBody,
    },
    CalibrationAccept,
    CalibrationCancel,
    LeaseAcquire {
        #[serde(default)]
        take_over: bool,
    },
    LeaseRelease,
    SimFaults(SimFaultsBody),
    /// Start recording a run (`POST /runs`).
    StartRun(super::runs::StartRunBody),
    /// Stop the run `id`, or the one recording (`POST /runs/{id}/stop`).
    StopRun {
        #[serde(default)]
        id: Option<i64>,
    },
}

impl Action {
    /// The resource whose revision the action's answer carries.
    fn resource(&self) -> Option<&'static str> {
        Some(match self {
            Action::SetTarget(_) | Action::ClearTarget => "target",
            Action::SetWaypoints(_)
            | Action::AddWaypoint(_)
            | Action::MoveWaypoint { .. }
            | Action::DeleteWaypoint { .. }
            | Action::ClearWaypoints
            | Action::WaypointPreset(_)
            | Action::Plan { .. } => "waypoints",
            Action::SetObstacles(_)
            | Action::AddObstacle(_)
            | Action::MoveObstacle { .. }
            | Action::DeleteObstacle { .. }
            | Action::ClearObstacles => "obstacles",
            Action::SetController(_) => "controller",
            Action::SetMode { .. } | Action::Go | Action::Hold | Action::Jog(_) => "mode",
            Action::SelectParticle { .. } => "particles",
            Action::CalibrationAccept => "calibration",
            _ => return None,
        })
    }

    /// The stops: never rate-limited (issue 24 item 2). The e-stop, hold, idle and the lease
    /// release are never queued behind another command either (the WebSocket reader starts them,
    /// the loop takes them first).
    ///
    /// A zero jog (the stick released) is a stop in spirit: it is never rate-limited, so a
    /// release is never refused with 429 while the demand before it holds for up to
    /// `loop.jog_timeout_s`; it only ever takes force away, so exempting it gives a lease holder
    /// nothing `hold` does not. But it keeps its place among the session's commands and the
    /// loop's queue (it is no [`crate::runtime::Command::is_safety`]): started beside them, a release could
    /// overtake the non-zero jog sent before it, and that demand would then push for another
    /// `loop.jog_timeout_s`. A non-zero jog drives the coils and is charged like any command.
    pub fn never_limited(&self) -> bool {
        match self {
            Action::Estop { .. }
            | Action::Hold
            | Action::SetMode { mode: Mode::Idle }
            | Action::LeaseRelease => true,
            Action::Jog(j) => j.is_release(),
            _ => false,
        }
    }

    /// A short name for the audit log.
    pub fn name(&self) -> &'static str {
        match self {
            Action::SetTarget(_) => "set_target",
            Action::ClearTarget => "clear_target",
            Action::SetWaypoints(_) => "set_waypoints",
            Action::AddWaypoint(_) => "add_waypoint",
            Action::MoveWaypoint { .. } => "move_waypoint",
            Action::DeleteWaypoint { .. } => "delete_waypoint",
            Action::ClearWaypoints => "clear_waypoints",
            Action::WaypointPreset(_) => "waypoint_preset",
            Action::SetObstacles(_) => "set_obstacles",
            Action::AddObstacle(_) => "add_obstacle",
            Action::MoveObstacle { .. } => "move_obstacle",
            Action::DeleteObstacle { .. } => "delete_obstacle",
            Action::ClearObstacles => "clear_obstacles",
            Action::Plan { .. } => "plan",
            Action::SetController(_) => "set_controller",
            Action::SetMode { .. } => "set_mode",
            Action::Go => "go",
            Action::Hold => "hold",
            Action::Jog(_) => "jog",
            Action::SelectParticle { .. } => "select_particle",
            Action::Estop { .. } => "estop",
            Action::Reset => "reset",
            Action::CalibrationStart => "calibration_start",
            Action::CalibrationClicks { .. } => "calibration_clicks",
            Action::CalibrationAccept => "calibration_accept",
            Action::CalibrationCancel => "calibration_cancel",
            Action::LeaseAcquire { .. } => "lease_acquire",
            Action::LeaseRelease => "lease_release",
            Action::SimFaults(_) => "sim_faults",
            Action::StartRun(_) => "start_run",
            Action::StopRun { .. } => "stop_run",
        }
    }
}

fn finite(field: &str, v: f64) -> Result<(), ApiError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ApiError::invalid(
            field,
            format!("{v} is not a finite number"),
        ))
    }
}

fn point(field: &str, p: PointBody) -> Result<Vector2<f64>, ApiError> {
    finite(&format!("{field}.x_um"), p.x_um)?;
    finite(&format!("{field}.y_um"), p.y_um)?;
    Ok(p.vector())
}

/// JSON merge of `patch` into `base` (objects recursively, anything else replaced).
fn merge(base: &mut Value, patch: Value) {
    match (base, patch) {
        (Value::Object(b), Value::Object(p)) => {
            for (k, v) in p {
                merge(b.entry(k).or_insert(Value::Null), v);
            }
        }
        (b, p) => *b = p,
    }
}

/// Check the actor's right to `action`, charge its budget, apply it, and answer with its result.
pub async fn perform(
    state: &AppState,
    actor: &mut Actor,
    action: Action,
) -> Result<Value, ApiError> {
    let name = action.name();
    let resource = action.resource();
    let detail = state.recorder.as_ref().map(|_| format!("{action:?}"));
    // Identify and authorise first, then charge: a refused request spends no budget, and the
    // budget is the authorised caller's own (issue 24 item 2).
    let result = match authorize(state, actor, &action).and_then(|()| charge(state, actor, &action))
    {
        Ok(()) => perform_inner(state, actor, action).await,
        Err(e) => Err(e),
    };
    // Viewers' refused attempts and rate-limited floods are logged, not kept: nobody may push
    // the operators' actions out of the audit log.
    let flood = result.as_ref().is_err_and(|e| e.error == "rate_limited");
    let viewer_refused = actor.role == Role::Viewer && result.is_err();
    // A gamepad refreshes its jog ten times a second: the audit log keeps the jogs that
    // started mode jog or were refused, not every refresh (the run recording keeps them all).
    let jog_refresh = name == "jog"
        && result
            .as_ref()
            .is_ok_and(|v| v["started"] != Value::Bool(true));
    if viewer_refused || flood {
        tracing::debug!(target: "audit", client = %actor.client, action = name, "refused, not audited");
    } else {
        if !jog_refresh {
            state.audit.record(actor, name, &result);
        }
        if let (Some(recorder), Some(detail)) = (&state.recorder, detail) {
            recorder.command(json!({
                "client": actor.client,
                "role": actor.role,
                "action": name,
                "detail": detail,
                "ok": result.is_ok(),
                "error": result.as_ref().err().map(|e| e.error),
                "message": result.as_ref().err().map(|e| e.message.clone()),
            }));
        }
    }
    // Read-your-writes: answer once the published state carries the change.
    if let (Ok(value), Some(resource)) = (&result, resource) {
        let revision = value
            .get("revision")
            .or_else(|| value.get("waypoints_revision"))
            .and_then(Value::as_u64);
        if let Some(r) = revision {
            state
                .loop_handle
                .telemetry_where(std::time::Duration::from_secs(1), |t| {
                    let rev = &t.revisions;
                    let now = match resource {
                        "target" => rev.target,
                        "waypoints" => rev.waypoints,
                        "obstacles" => rev.obstacles,
                        "controller" => rev.controller,
                        "mode" => rev.mode,
                        "calibration" => rev.calibration,
                        _ => rev.particles,
                    };
                    now >= r
                })
                .await;
        }
    }
    result
}

/// May `actor` ask for `action` at all: the role, and for anything but the stops and the lease
/// itself, the lease (by its id).
fn authorize(state: &AppState, actor: &mut Actor, action: &Action) -> Result<(), ApiError> {
    match action {
        // Any operator may stop the rig, lease or not: safety comes first. Viewers only when
        // `server.viewer_estop` says so.
        Action::Estop { .. } => {
            if actor.role != Role::Operator && !state.config.server.viewer_estop {
                return Err(ApiError::unauthorized());
            }
            Ok(())
        }
        Action::LeaseAcquire { .. } | Action::LeaseRelease => {
            if actor.role != Role::Operator {
                return Err(ApiError::unauthorized());
            }
            Ok(())
        }
        _ => state.lease.authorize(actor),
    }
}

/// Spend one command from the authorised caller's budget ([`Actor::budget`]); the stops never
/// spend any.
fn charge(state: &AppState, actor: &Actor, action: &Action) -> Result<(), ApiError> {
    if action.never_limited() {
        return Ok(());
    }
    let budget = actor.budget();
    if state.rate_limit.allow(&budget) {
        return Ok(());
    }
    Err(ApiError::new(
        axum::http::StatusCode::TOO_MANY_REQUESTS,
        "rate_limited",
        format!(
            "{budget} sent more than {} commands a second (server.command_rate_per_s): slow down (stops are never limited)",
            state.rate_limit.rate_per_s()
        ),
    ))
}

async fn perform_inner(
    state: &AppState,
    actor: &mut Actor,
    action: Action,
) -> Result<Value, ApiError> {
    let handle = &state.loop_handle;
    let max_waypoints = state.config.server.max_waypoints;
    let revision = |r: u64| json!({ "revision": r });
    match action {
        Action::SetTarget(p) => {
            let t = point("target", p)?;
            let r = handle
                .request(|reply| Command::SetTarget {
                    target_um: Some(t),
                    reply,
                })
                .await?;
            Ok(revision(r))
        }
        Action::ClearTarget => {
            let r = handle
                .request(|reply| Command::SetTarget {
                    target_um: None,
                    reply,
                })
                .await?;
            Ok(revision(r))
        }
        Action::SetWaypoints(body) => {
            if body.waypoints.len() > max_waypoints {
                return Err(ApiError::invalid(
                    "waypoints",
                    format!(
                        "{} waypoints, at most {max_waypoints} (server.max_waypoints)",
                        body.waypoints.len()
                    ),
                ));
            }
            let points = body
                .waypoints
                .iter()
                .enumerate()
                .map(|(k, p)| point(&format!("waypoints[{k}]"), *p))
                .collect::<Result<Vec<_>, _>>()?;
            edit_waypoints(state, ListEdit::Replace(points), Some(body.closed)).await
        }
        Action::AddWaypoint(b) => {
            let count = handle.telemetry().waypoints_um.len();
            // One more on a full list: a conflict with the list, not an invalid value (the
            // loop checks it again where edits are applied one at a time).
            if count >= max_waypoints {
                return Err(ApiError::conflict(
                    "conflict",
                    format!(
                        "the list is full: already {count} waypoints, at most {max_waypoints} (server.max_waypoints)"
                    ),
                ));
            }
            let p = point(
                "waypoint",
                PointBody {
                    x_um: b.x_um,
                    y_um: b.y_um,
                },
            )?;
            edit_waypoints(
                state,
                ListEdit::Insert {
                    index: b.index,
                    item: p,
                },
                None,
            )
            .await
        }
        Action::MoveWaypoint { index, x_um, y_um } => {
            let p = point("waypoint", PointBody { x_um, y_um })?;
            edit_waypoints(state, ListEdit::Update { index, item: p }, None).await
        }
        Action::DeleteWaypoint { index } => {
            edit_waypoints(state, ListEdit::Delete { index }, None).await
        }
        Action::ClearWaypoints => edit_waypoints(state, ListEdit::Clear, None).await,
        Action::WaypointPreset(body) => waypoint_preset(state, body).await,
        Action::SetObstacles(body) => {
            edit_obstacles(state, ListEdit::Replace(body.obstacles)).await
        }
        Action::AddObstacle(o) => {
            edit_obstacles(
                state,
                ListEdit::Insert {
                    index: None,
                    item: o,
                },
            )
            .await
        }
        Action::MoveObstacle { index, obstacle } => {
            edit_obstacles(
                state,
                ListEdit::Update {
                    index,
                    item: obstacle,
                },
            )
            .await
        }
        Action::DeleteObstacle { index } => edit_obstacles(state, ListEdit::Delete { index }).await,
        Action::ClearObstacles => edit_obstacles(state, ListEdit::Clear).await,
        Action::Plan { planner, objective } => {
            let objective = objective.unwrap_or(state.config.planning.objective);
            if objective == crate::planning::Objective::Time && planner == PlannerChoice::Astar {
                // The time objective needs the force-authority map: computed once, off the loop,
                // and handed over before the plan (commands arrive in order).
                let map = state
                    .authority_maps
                    .get_for_request(&state.config, super::authority_cache::REQUEST_WAIT)
                    .await?;
                let _ = handle.notify(Command::SpeedMap { map });
            }
            let preview = handle
                .request(|reply| Command::Plan {
                    planner,
                    objective,
                    reply,
                })
                .await?;
            Ok(serde_json::to_value(preview).unwrap_or(Value::Null))
        }
        Action::SetController(ControllerPatch(patch)) => {
            if !patch.is_object() {
                return Err(ApiError::invalid("controller", "expected a JSON object"));
            }
            let mut current =
                serde_json::to_value(&handle.telemetry().control).unwrap_or(Value::Null);
            merge(&mut current, patch);
            let control: crate::config::ControlConfig =
                serde_path_to_error::deserialize(current)
                    .map_err(|e| ApiError::invalid(e.path().to_string(), e.inner().to_string()))?;
            let r = handle
                .request(|reply| Command::SetController { control, reply })
                .await?;
            Ok(revision(r))
        }
        Action::SetMode { mode } => {
            let r = handle
                .request(|reply| Command::SetMode { mode, reply })
                .await?;
            Ok(revision(r))
        }
        Action::Go => {
            let r = handle.request(|reply| Command::Go { reply }).await?;
            Ok(revision(r))
        }
        Action::Hold => {
            let r = handle.request(|reply| Command::HoldHere { reply }).await?;
            Ok(revision(r))
        }
        Action::Jog(body) => {
            finite("vx_um_s", body.vx_um_s)?;
            finite("vy_um_s", body.vy_um_s)?;
            let velocity_um_s = Vector2::new(body.vx_um_s, body.vy_um_s);
            let answer = handle
                .request(|reply| Command::Jog {
                    velocity_um_s,
                    reply,
                })
                .await?;
            Ok(serde_json::to_value(answer).unwrap_or(Value::Null))
        }
        Action::SelectParticle { id } => {
            let r = handle
                .request(|reply| Command::SelectParticle { id, reply })
                .await?;
            Ok(revision(r))
        }
        Action::Estop { reason } => estop(state, actor, &reason),
        Action::Reset => {
            handle.request(|reply| Command::Reset { reply }).await?;
            Ok(json!({ "reset": true }))
        }
        Action::CalibrationStart => {
            handle
                .request(|reply| Command::StartCalibration { reply })
                .await?;
            Ok(json!({ "calibrating": true }))
        }
        Action::CalibrationClicks {
            centre_px,
            right_px,
        } => {
            for (field, p) in [("centre_px", centre_px), ("right_px", right_px)] {
                finite(&format!("{field}.x_px"), p.x_px)?;
                finite(&format!("{field}.y_px"), p.y_px)?;
            }
            let result = handle
                .request(|reply| Command::SubmitCalibration {
                    centre_click_px: Vector2::new(centre_px.x_px, centre_px.y_px),
                    right_click_px: Vector2::new(right_px.x_px, right_px.y_px),
                    reply,
                })
                .await?;
            Ok(json!({
                "transform": result.transform,
                "rotation_deg": result.transform.rotation_rad.to_degrees(),
                "centre_dot_px": result.centre_dot_px,
                "right_dot_px": result.right_dot_px,
                "dots_used": result.dots_used,
                "residual_rms_px": result.residual_rms_px,
            }))
        }
        Action::CalibrationAccept => {
            // Saved here, off the loop thread, before the loop uses it: a calibration that
            // could not be saved is not applied.
            let calibration = handle
                .request(|reply| Command::PendingCalibration { reply })
                .await?;
            let path = crate::config::calibration_file::calibration_path(&state.config);
            let saved_path = path.clone();
            tokio::task::spawn_blocking(move || {
                crate::config::calibration_file::save(&saved_path, &calibration)
            })
            .await
            .map_err(|e| CommandError::Unavailable {
                message: format!("could not save the calibration: {e}"),
            })?
            .map_err(|e| CommandError::Unavailable {
                message: format!("could not save the calibration: {e}"),
            })?;
            let r = handle
                .request(|reply| Command::ApplyCalibration {
                    calibration,
                    saved_to: Some(path),
                    reply,
                })
                .await?;
            Ok(revision(r))
        }
        Action::CalibrationCancel => {
            handle
                .request(|reply| Command::CancelCalibration { reply })
                .await?;
            Ok(json!({ "calibrating": false }))
        }
        Action::LeaseAcquire { take_over } => {
            let (previous, lease_id) = state.lease.acquire(actor, take_over)?;
            if let Some(p) = &previous {
                tracing::info!(from = %p, to = %actor.client, "control lease taken over");
            }
            Ok(json!({
                "lease": state.lease.info(),
                "taken_from": previous,
                "lease_id": lease_id,
            }))
        }
        Action::LeaseRelease => {
            let released = state.lease.release(actor)?;
            actor.lease_id = None;
            // Nobody is at the controls any more: if the loop was driving, it stops (coils
            // zero, mode idle) before this answers.
            let stopped = if released {
                let who = actor.client.clone();
                handle
                    .request(|reply| Command::LeaseReleased { who, reply })
                    .await?
            } else {
                false
            };
            Ok(json!({ "lease": state.lease.info(), "stopped": stopped }))
        }
        Action::SimFaults(body) => {
            if body.camera == Some(InjectedFault::Panic) {
                return Err(ApiError::invalid("camera", "panic is for the coils only"));
            }
            let stall = super::input_spec::CAMERA_STALL_MS;
            for (field, ms) in [
                ("camera_stall_ms", body.camera_stall_ms),
                ("blocking_stall_ms", body.blocking_stall_ms),
            ] {
                if ms.is_some_and(|ms| !stall.contains(ms.into())) {
                    return Err(ApiError::invalid(
                        field,
                        format!("at most {} ms (10 min)", stall.max),
                    ));
                }
            }
            let stall = body.blocking_stall_ms;
            let faults = body.faults();
            handle
                .request(|reply| Command::SimFaults { faults, reply })
                .await?;
            // The twin took the faults (a real rig refuses them above): now the stuck job.
            if let Some(ms) = stall.filter(|ms| *ms > 0) {
                tokio::task::spawn_blocking(move || {
                    std::thread::sleep(std::time::Duration::from_millis(ms))
                });
            }
            Ok(json!({ "injected": true }))
        }
        Action::StartRun(body) => super::runs::start(state, actor, body).await,
        Action::StopRun { id } => super::runs::stop(state, id).await,
    }
}

/// Trip the safety gate from this thread (the coils are zero when it returns, whatever the loop
/// is doing), then tell the loop to latch the fault and go idle. A driver that does not confirm
/// zero is an alarm: a 500 naming the reason, an event to every client, the audit log.
fn estop(state: &AppState, actor: &Actor, reason: &str) -> Result<Value, ApiError> {
    let reason = if reason.trim().is_empty() {
        format!("emergency stop by {}", actor.client)
    } else {
        format!(
            "{} (by {})",
            reason.chars().take(200).collect::<String>(),
            actor.client
        )
    };
    let handle = &state.loop_handle;
    let report = handle.gate().trip(&reason);
    let (reply, _) = tokio::sync::oneshot::channel();
    // Best effort: a loop that is busy or gone latches it from the gate at its next write.
    let _ = handle.notify(Command::EmergencyStop {
        reason: reason.clone(),
        reply,
    });
    match report.error {
        None => Ok(json!({
            "stopped": true,
            "coils_zero": report.coils_zero,
            "latency_ms": report.latency_ms,
        })),
        Some(e) => {
            let message = format!("emergency stop: the coil driver did not confirm zero: {e}");
            handle.publish_event(crate::runtime::Event::Fault {
                fault: crate::runtime::Fault {
                    kind: crate::runtime::FaultKind::CoilDriverFailed,
                    message: message.clone(),
                    time_s: handle.telemetry().time_s,
                },
            });
            Err(ApiError::new(
                axum::http::StatusCode::INTERNAL_SERVER_ERROR,
                "coils_not_zero",
                message,
            ))
        }
    }
}

async fn edit_waypoints(
    state: &AppState,
    edit: ListEdit<Vector2<f64>>,
    closed: Option<bool>,
) -> Result<Value, ApiError> {
    let r = state
        .loop_handle
        .request(|reply| Command::EditWaypoints {
            edit,
            closed,
            reply,
        })
        .await?;
    Ok(json!({ "revision": r }))
}

/// Set the preset's waypoints, closed, moved so that the whole shape is in the camera's view.
async fn waypoint_preset(state: &AppState, body: PresetBody) -> Result<Value, ApiError> {
    let width_um = state.config.rig.reservoir_width_um;
    if !super::input_spec::preset_size_um(width_um).contains(body.size_um) {
        return Err(ApiError::invalid(
            "size_um",
            format!(
                "must be positive and at most the reservoir's width of {width_um} um, got {}",
                body.size_um
            ),
        ));
    }
    let t = state.loop_handle.telemetry();
    let transform = t.calibration.transform;
    let (w, h) = (
        state.config.camera.width_px as f64,
        state.config.camera.height_px as f64,
    );
    let centre = match body.centre_um {
        Some(c) => {
            crate::geometry::check_in_reservoir("centre_um", c[0], c[1], width_um)
                .map_err(|e| ApiError::invalid("centre_um", e.to_string()))?;
            Vector2::new(c[0], c[1])
        }
        None => t
            .target_um
            .map(Vector2::from)
            .or(t.estimate.map(|e| Vector2::new(e.x_um, e.y_um)))
            .unwrap_or_else(|| transform.px_to_rig(Vector2::new(0.5 * w, 0.5 * h))),
    };
    let shape = body.name.path(centre, body.size_um).waypoints_um;
    // The transform is a similarity: moving the centre by a pixel offset moves every point by
    // it, so one shift per axis puts the shape inside [m, w - m] x [m, h - m] (or centres it
    // there when it is larger).
    let px: Vec<Vector2<f64>> = shape.iter().map(|p| transform.rig_to_px(*p)).collect();
    let m = PRESET_MARGIN_PX;
    let shift = |lo: f64, hi: f64, size: f64| {
        let (room_lo, room_hi) = (m - lo, size - m - hi);
        if room_lo > 0.0 && room_hi < 0.0 || hi - lo > size - 2.0 * m {
            0.5 * (room_lo + room_hi)
        } else if room_lo > 0.0 {
            room_lo
        } else if room_hi < 0.0 {
            room_hi
        } else {
            0.0
        }
    };
    let (u_lo, u_hi) = px
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
            (a.min(q.x), b.max(q.x))
        });
    let (v_lo, v_hi) = px
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
            (a.min(q.y), b.max(q.y))
        });
    let offset = Vector2::new(shift(u_lo, u_hi, w), shift(v_lo, v_hi, h));
    let moved = transform.px_to_rig(transform.rig_to_px(centre) + offset) - centre;
    let points: Vec<Vector2<f64>> = shape.iter().map(|p| p + moved).collect();
    // A valid size and centre may still not fit: the shape moved into the view can reach past
    // the reservoir's edge (a large shape where the view is off centre). That depends on the
    // calibration in use, not on the request's values: a conflict, not an invalid value.
    let axis = crate::geometry::reservoir_axis_um(width_um);
    if let Some(p) = points
        .iter()
        .find(|p| !(axis.contains(p.x) && axis.contains(p.y)))
    {
        return Err(ApiError::conflict(
            "does_not_fit",
            format!(
                "the {:?} of {} um placed in the camera's view reaches ({:.0}, {:.0}) um, outside the reservoir (|x|, |y| <= {} um): choose a smaller size",
                body.name,
                body.size_um,
                p.x,
                p.y,
                axis.max
            ),
        ));
    }
    let count = points.len();
    let centre = centre + moved;
    let r = state
        .loop_handle
        .request(|reply| Command::EditWaypoints {
            edit: ListEdit::Replace(points),
            closed: Some(true),
            reply,
        })
        .await?;
    Ok(json!({ "revision": r, "count": count, "centre_um": [centre.x, centre.y] }))
}

async fn edit_obstacles(state: &AppState, edit: ListEdit<Obstacle>) -> Result<Value, ApiError> {
    let r = state
        .loop_handle
        .request(|reply| Command::EditObstacles { edit, reply })
        .await?;
    Ok(json!({ "revision": r }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn websocket_commands_parse_into_actions() {
        let a: Action = serde_json::from_value(
            json!({"action": "set_target", "body": {"x_um": 1.0, "y_um": 2.0}}),
        )
        .unwrap();
        assert_eq!(
            a,
            Action::SetTarget(PointBody {
                x_um: 1.0,
                y_um: 2.0
            })
        );
        let a: Action = serde_json::from_value(json!({"action": "reset"})).unwrap();
        assert_eq!(a, Action::Reset);
        let a: Action =
            serde_json::from_value(json!({"action": "set_mode", "body": {"mode": "follow"}}))
                .unwrap();
        assert_eq!(a, Action::SetMode { mode: Mode::Follow });
        assert!(serde_json::from_value::<Action>(json!({"action": "launch"})).is_err());
        assert!(serde_json::from_value::<Action>(
            json!({"action": "set_target", "body": {"x_um": 1.0}})
        )
        .is_err());
    }

    #[test]
    fn merge_patches_objects() {
        let mut base = json!({"a": 1, "b": {"c": 2, "d": 3}});
        merge(&mut base, json!({"b": {"c": 5}, "e": true}));
        assert_eq!(base, json!({"a": 1, "b": {"c": 5, "d": 3}, "e": true}));
    }
}
