//! REST handlers under `/api/v1`: reads answer from the latest telemetry; writes build an
//! [`Action`] and go through [`perform`], exactly as the WebSocket's commands do.
//!
//! Longer than most files on purpose: each handler carries the
//! `utoipa` annotation the OpenAPI document is generated from, next to the code it describes.

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::Value;

use super::actions::{
    perform, Action, ClicksBody, ControllerPatch, EstopBody, InsertWaypointBody, JogBody,
    LeaseBody, ModeBody, ObstaclesBody, PlanBody, PointBody, PresetBody, SelectBody, ServerAction,
    SimFaultsBody, WaypointsBody,
};
use super::auth::Role;
use super::caller::Caller;
use super::error::ApiError;
pub use super::extract::{Index, ValidJson};
use super::replies::*;
use super::AppState;
use crate::control::ControlSpec;
use crate::planning::Obstacle;
use crate::runtime::commands::CostMap;
use crate::runtime::requests::{IdentifyBody, IdentifyingReply};
use crate::runtime::{JogAnswer, PlanPreview, Request};

async fn act(
    state: &AppState,
    caller: Caller,
    action: impl Into<Action>,
) -> Result<Json<Reply>, ApiError> {
    let Caller(mut actor) = caller;
    perform(state, &mut actor, action.into()).await.map(Json)
}

/// `201 Created` for additions.
async fn created(
    state: &AppState,
    caller: Caller,
    action: impl Into<Action>,
) -> Result<Response, ApiError> {
    act(state, caller, action)
        .await
        .map(|body| (StatusCode::CREATED, body).into_response())
}

#[utoipa::path(
    get,
    path = "/status",
    tag = "status",
    summary = "Everything at once: mode, bead and estimate, target, path and segment, currents_a (+x, -x, +y, -y), faults, lease, loop timing, revisions",
    responses((status = 200, description = "OK", body = StatusReply), (status = 403, description = "The operator token is wrong", body = ApiError), (status = 503, description = "The control loop crashed (loop_crashed, with the reason): nothing here would be live", body = ApiError))
)]
pub async fn status(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<StatusReply>, ApiError> {
    let Caller(who) = caller;
    if let Some(reason) = s.loop_handle.crashed() {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "loop_crashed",
            reason,
        ));
    }
    Ok(Json(StatusReply {
        telemetry: (*s.loop_handle.telemetry()).clone(),
        lease: s.lease.info(),
        role: who.role,
        client: who.client,
    }))
}

#[utoipa::path(
    get,
    path = "/particles",
    tag = "particles",
    summary = "Every tracked bead with its stable id; which one is steered",
    responses((status = 200, description = "OK", body = ParticlesReply))
)]
pub async fn particles(State(s): State<AppState>) -> Json<ParticlesReply> {
    let t = s.loop_handle.telemetry();
    Json(ParticlesReply {
        particles: t.particles.clone(),
        selected: t.particles.iter().find(|p| p.steered).map(|p| p.id),
        revision: t.revisions.particles,
    })
}

#[utoipa::path(
    put,
    path = "/particles/selected",
    tag = "particles",
    summary = "Steer the bead with this id",
    request_body = SelectBody,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("select_particle")))
)]
pub async fn select_particle(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<SelectBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::SelectParticle(b)).await
}

#[utoipa::path(
    get,
    path = "/target",
    tag = "target",
    summary = "The target [um]",
    responses((status = 200, description = "OK", body = TargetReply))
)]
pub async fn get_target(State(s): State<AppState>) -> Json<TargetReply> {
    let t = s.loop_handle.telemetry();
    Json(TargetReply {
        target: t.target_um.map(point_body),
        revision: t.revisions.target,
    })
}

#[utoipa::path(
    put,
    path = "/target",
    tag = "target",
    summary = "Set the target [um]",
    request_body = PointBody,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("set_target")))
)]
pub async fn put_target(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<PointBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::SetTarget(b)).await
}

#[utoipa::path(
    delete,
    path = "/target",
    tag = "target",
    summary = "Clear the target",
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("clear_target")))
)]
pub async fn delete_target(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::ClearTarget).await
}

#[utoipa::path(
    get,
    path = "/waypoints",
    tag = "waypoints",
    summary = "The waypoints [um] and whether the path is closed",
    responses((status = 200, description = "OK", body = WaypointsReply))
)]
pub async fn get_waypoints(State(s): State<AppState>) -> Json<WaypointsReply> {
    let t = s.loop_handle.telemetry();
    Json(WaypointsReply {
        waypoints: t.waypoints_um.iter().copied().map(point_body).collect(),
        closed: t.waypoints_closed,
        revision: t.revisions.waypoints,
    })
}

#[utoipa::path(
    put,
    path = "/waypoints",
    tag = "waypoints",
    summary = "Replace all waypoints",
    request_body = WaypointsBody,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("set_waypoints")))
)]
pub async fn put_waypoints(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<WaypointsBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::SetWaypoints(b)).await
}

#[utoipa::path(
    post,
    path = "/waypoints",
    tag = "waypoints",
    summary = "Append (or insert before index) one waypoint",
    request_body = InsertWaypointBody,
    responses((status = 201, description = "Created", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("add_waypoint")))
)]
pub async fn post_waypoint(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<InsertWaypointBody>,
) -> Result<Response, ApiError> {
    created(&s, caller, Request::AddWaypoint(b)).await
}

#[utoipa::path(
    put,
    path = "/waypoints/{index}",
    tag = "waypoints",
    summary = "Move one waypoint",
    params(("index" = usize, Path, description = "Position in the list, from 0")),
    request_body = PointBody,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("move_waypoint")))
)]
pub async fn put_waypoint(
    State(s): State<AppState>,
    caller: Caller,
    Index(index): Index,
    ValidJson(b): ValidJson<PointBody>,
) -> Result<Json<Reply>, ApiError> {
    act(
        &s,
        caller,
        Request::MoveWaypoint {
            index,
            x_um: b.x_um,
            y_um: b.y_um,
        },
    )
    .await
}

#[utoipa::path(
    delete,
    path = "/waypoints/{index}",
    tag = "waypoints",
    summary = "Remove one waypoint",
    params(("index" = usize, Path, description = "Position in the list, from 0")),
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("delete_waypoint")))
)]
pub async fn delete_waypoint(
    State(s): State<AppState>,
    caller: Caller,
    Index(index): Index,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::DeleteWaypoint { index }).await
}

#[utoipa::path(
    delete,
    path = "/waypoints",
    tag = "waypoints",
    summary = "Clear the waypoints",
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("clear_waypoints")))
)]
pub async fn delete_waypoints(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::ClearWaypoints).await
}

#[utoipa::path(
    post,
    path = "/waypoints/preset",
    tag = "waypoints",
    summary = "Replace the waypoints with a preset shape from control::path::presets (closed), moved so that all of it is in view",
    request_body = PresetBody,
    responses((status = 200, description = "OK", body = PresetReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("waypoint_preset")))
)]
pub async fn waypoint_preset(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<PresetBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::WaypointPreset(b)).await
}

#[utoipa::path(
    get,
    path = "/obstacles",
    tag = "obstacles",
    summary = "The virtual obstacles, where they are now",
    responses((status = 200, description = "OK", body = ObstaclesReply))
)]
pub async fn get_obstacles(State(s): State<AppState>) -> Json<ObstaclesReply> {
    let t = s.loop_handle.telemetry();
    Json(ObstaclesReply {
        obstacles: t.obstacles.clone(),
        revision: t.revisions.obstacles,
    })
}

#[utoipa::path(
    put,
    path = "/obstacles",
    tag = "obstacles",
    summary = "Replace all obstacles",
    request_body = ObstaclesBody,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("set_obstacles")))
)]
pub async fn put_obstacles(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<ObstaclesBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::SetObstacles(b)).await
}

#[utoipa::path(
    post,
    path = "/obstacles",
    tag = "obstacles",
    summary = "Add one obstacle",
    request_body = Obstacle,
    responses((status = 201, description = "Created", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("add_obstacle")))
)]
pub async fn post_obstacle(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<Obstacle>,
) -> Result<Response, ApiError> {
    created(&s, caller, Request::AddObstacle(b)).await
}

#[utoipa::path(
    put,
    path = "/obstacles/{index}",
    tag = "obstacles",
    summary = "Replace one obstacle",
    params(("index" = usize, Path, description = "Position in the list, from 0")),
    request_body = Obstacle,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("move_obstacle")))
)]
pub async fn put_obstacle(
    State(s): State<AppState>,
    caller: Caller,
    Index(index): Index,
    ValidJson(b): ValidJson<Obstacle>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::MoveObstacle { index, obstacle: b }).await
}

#[utoipa::path(
    delete,
    path = "/obstacles/{index}",
    tag = "obstacles",
    summary = "Remove one obstacle",
    params(("index" = usize, Path, description = "Position in the list, from 0")),
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("delete_obstacle")))
)]
pub async fn delete_obstacle(
    State(s): State<AppState>,
    caller: Caller,
    Index(index): Index,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::DeleteObstacle { index }).await
}

#[utoipa::path(
    delete,
    path = "/obstacles",
    tag = "obstacles",
    summary = "Clear the obstacles",
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("clear_obstacles")))
)]
pub async fn delete_obstacles(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::ClearObstacles).await
}

#[utoipa::path(
    post,
    path = "/plan",
    tag = "planning",
    summary = "Run a planner from the bead to the target and return its path (A* also replaces the waypoints)",
    request_body = PlanBody,
    responses((status = 200, description = "OK", body = PlanPreview), CommandRefusals, (status = 500, description = "The force-authority map the time objective needs could not be computed (internal): an alarm, the log says why", body = ApiError)),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("plan")))
)]
pub async fn plan(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<PlanBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::Plan(b)).await
}

#[utoipa::path(
    get,
    path = "/costmap",
    tag = "planning",
    summary = "The A* weight map (Algorithm 1) for the obstacles where they are now: weights row by row from y_min, -1 inside an obstacle",
    responses((status = 200, description = "OK (built off the control loop, once per change of the obstacles or the calibration, and shared by every client)", body = CostMap), (status = 500, description = "The map could not be built (internal): an alarm, the log says why", body = ApiError))
)]
/// The A* weight map for the obstacles now (viewers may see it).
pub async fn cost_map(State(s): State<AppState>) -> Result<Response, ApiError> {
    let body = s
        .cost_maps
        .get(&s.config, s.loop_handle.telemetry())
        .await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

#[utoipa::path(
    get,
    path = "/controller",
    tag = "controller",
    summary = "Controller kind, allocator and every gain",
    responses((status = 200, description = "OK", body = ControllerReply))
)]
pub async fn get_controller(State(s): State<AppState>) -> Json<ControllerReply> {
    let t = s.loop_handle.telemetry();
    Json(ControllerReply {
        control: t.control.clone(),
        revision: t.revisions.controller,
    })
}

#[utoipa::path(
    put,
    path = "/controller",
    tag = "controller",
    summary = "Change any subset of controller, allocator and gains (ranges: GET /controller/spec)",
    request_body = ControllerPatch,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("set_controller")))
)]
pub async fn put_controller(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<ControllerPatch>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::SetController(b)).await
}

#[utoipa::path(
    get,
    path = "/controller/spec",
    tag = "controller",
    summary = "Every controller's gains and settings (label, unit, range, default, meaning: what the configuration's validation checks) and the allocators",
    responses((status = 200, description = "OK", body = ControlSpec))
)]
pub async fn controller_spec() -> Json<ControlSpec> {
    Json(crate::control::control_spec())
}

#[utoipa::path(
    get,
    path = "/mode",
    tag = "mode",
    summary = "The mode",
    responses((status = 200, description = "OK", body = ModeReply))
)]
pub async fn get_mode(State(s): State<AppState>) -> Json<ModeReply> {
    let t = s.loop_handle.telemetry();
    Json(ModeReply {
        mode: t.mode,
        revision: t.revisions.mode,
    })
}

#[utoipa::path(
    put,
    path = "/mode",
    tag = "mode",
    summary = "Set the mode: idle, hold, follow, potential, combined, jog (jog with no demand until PUT /jog)",
    request_body = ModeBody,
    responses((status = 200, description = "OK", body = RevisionReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("set_mode")))
)]
pub async fn put_mode(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<ModeBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::SetMode(b)).await
}

#[utoipa::path(
    post,
    path = "/estop",
    tag = "safety",
    summary = "Emergency stop: the safety gate zeroes the coils from this request (not through the loop) and refuses any current until reset; any operator, lease or not; any body or none (a JSON {reason} is kept, anything else is ignored)",
    request_body = inline(Option<EstopBody>),
    responses((status = 200, description = "Stopped: coils_zero as the driver confirmed, latency_ms", body = StoppedReply), (status = 401, description = "No operator token (and server.viewer_estop is false)", body = ApiError), (status = 403, description = "The operator token is wrong", body = ApiError), (status = 500, description = "The coil driver did not confirm zero (coils_not_zero): an alarm", body = ApiError)),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("estop")))
)]
pub async fn estop(
    State(s): State<AppState>,
    caller: Caller,
    body: Bytes,
) -> Result<Json<Reply>, ApiError> {
    // Stopping must never fail on a formality: whatever the body, it stops.
    let reason = estop_reason(&body);
    act(&s, caller, ServerAction::Estop(EstopBody { reason })).await
}

/// The reason of an e-stop body: `{"reason": "..."}`, else nothing (an empty, malformed or
/// other body still stops).
pub fn estop_reason(body: &[u8]) -> String {
    serde_json::from_slice::<Value>(body)
        .ok()
        .and_then(|v| v.get("reason").and_then(Value::as_str).map(str::to_string))
        .unwrap_or_default()
}

#[utoipa::path(
    post,
    path = "/go",
    tag = "mode",
    summary = "Go with what is set: follow the waypoints if there are any, else hold the target (mode follow or hold, decided by the loop; 409 when there is neither)",
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("go")))
)]
pub async fn go(State(s): State<AppState>, caller: Caller) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::Go).await
}

#[utoipa::path(
    post,
    path = "/hold",
    tag = "mode",
    summary = "Stop moving: hold the bead where it is now (mode hold; target, waypoints and obstacles stay)",
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("hold")))
)]
pub async fn hold(State(s): State<AppState>, caller: Caller) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::Hold).await
}

#[utoipa::path(
    put,
    path = "/jog",
    tag = "mode",
    summary = "Drive by hand (the page's gamepad): move the bead through the water at {vx_um_s, vy_um_s} [um/s] (mode jog) until loop.jog_timeout_s passes without another; zero stops pushing. Refused, never clipped: 422 (field velocity_um_s) for a component beyond ±loop.jog_max_speed_um_s; 409 (naming velocity_um_s) for a vector longer than that limit or faster than the coils give in that direction at the bead",
    request_body = JogBody,
    responses((status = 200, description = "OK: the demand in force and how long it holds", body = JogAnswer), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("jog")))
)]
pub async fn put_jog(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<JogBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::Jog(b)).await
}

#[utoipa::path(
    post,
    path = "/reset",
    tag = "safety",
    summary = "Clear latched faults (mode idle)",
    responses((status = 200, description = "OK", body = ResetReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("reset")))
)]
pub async fn reset(State(s): State<AppState>, caller: Caller) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::Reset).await
}

#[utoipa::path(
    get,
    path = "/calibration",
    tag = "calibration",
    summary = "The camera-to-rig transform in use, and a pending result",
    responses((status = 200, description = "OK", body = CalibrationReply))
)]
pub async fn get_calibration(State(s): State<AppState>) -> Json<CalibrationReply> {
    let t = s.loop_handle.telemetry();
    Json(CalibrationReply {
        calibration: t.calibration.clone(),
        rotation_deg: t.calibration.transform.rotation_rad.to_degrees(),
        revision: t.revisions.calibration,
    })
}

#[utoipa::path(
    post,
    path = "/calibration/start",
    tag = "calibration",
    summary = "Show the marker plate (the twin switches scenes); coils off",
    responses((status = 200, description = "OK", body = CalibratingReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("calibration_start")))
)]
pub async fn calibration_start(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::CalibrationStart).await
}

#[utoipa::path(
    post,
    path = "/calibration/clicks",
    tag = "calibration",
    summary = "Submit the clicks on the centre dot and the dot to its right [px]",
    request_body = ClicksBody,
    responses((status = 200, description = "OK", body = ClicksReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("calibration_clicks")))
)]
pub async fn calibration_clicks(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<ClicksBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::CalibrationClicks(b)).await
}

#[utoipa::path(
    post,
    path = "/calibration/accept",
    tag = "calibration",
    summary = "Accept the result: saved, and used everywhere pixels meet micrometres",
    responses((status = 200, description = "OK", body = RevisionReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("calibration_accept")))
)]
pub async fn calibration_accept(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, ServerAction::CalibrationAccept).await
}

#[utoipa::path(
    post,
    path = "/calibration/cancel",
    tag = "calibration",
    summary = "Leave the calibration without changing it",
    responses((status = 200, description = "OK", body = CalibratingReply), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("calibration_cancel")))
)]
pub async fn calibration_cancel(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::CalibrationCancel).await
}

#[utoipa::path(
    post,
    path = "/identify",
    tag = "identification",
    summary = "Identify what the model cannot know: {\"what\": \"timing\"} drives a short open-loop excitation and fits the actuation delay and the exposure (the bead must be tracked; progress and result in the telemetry's timing_identification, saved beside the calibration); the field self-calibration is not run by the loop yet (microsteer identify --field)",
    request_body = IdentifyBody,
    responses((status = 200, description = "Started", body = IdentifyingReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("identify")))
)]
pub async fn identify(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<IdentifyBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, Request::Identify(b)).await
}

#[utoipa::path(
    get,
    path = "/lease",
    tag = "lease",
    summary = "Who holds the control lease",
    responses((status = 200, description = "OK", body = LeaseReply))
)]
pub async fn get_lease(State(s): State<AppState>) -> Json<LeaseReply> {
    Json(LeaseReply {
        lease: s.lease.info(),
    })
}

#[utoipa::path(
    post,
    path = "/lease",
    tag = "lease",
    summary = "Take the control lease (take_over: true to take it from another operator; the body may be empty): the answer's lease_id goes in X-Microsteer-Lease with every command and heartbeat",
    request_body = inline(Option<LeaseBody>),
    responses((status = 200, description = "OK", body = LeaseTakenReply), (status = 400, description = "The body is not valid", body = ApiError), (status = 401, description = "No operator token", body = ApiError), (status = 403, description = "The operator token is wrong", body = ApiError), (status = 409, description = "Another operator holds the lease (lease_held)", body = ApiError)),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("lease_acquire")))
)]
pub async fn post_lease(
    State(s): State<AppState>,
    caller: Caller,
    body: Bytes,
) -> Result<Json<Reply>, ApiError> {
    // No body, or JSON null (the document's schema allows both): take a free lease.
    let take_over = if body.iter().all(u8::is_ascii_whitespace) {
        false
    } else {
        let refused = |e: String| ApiError::bad_request(format!("the body is not valid: {e}"));
        match serde_json::from_slice::<Value>(&body).map_err(|e| refused(e.to_string()))? {
            Value::Null => false,
            // An object only (serde would also read the struct from an array).
            v @ Value::Object(_) => {
                serde_json::from_value::<LeaseBody>(v)
                    .map_err(|e| refused(e.to_string()))?
                    .take_over
            }
            _ => return Err(refused("expected a JSON object or null".into())),
        }
    };
    act(
        &s,
        caller,
        ServerAction::LeaseAcquire(LeaseBody { take_over }),
    )
    .await
}

#[utoipa::path(
    delete,
    path = "/lease",
    tag = "lease",
    summary = "Release the control lease (X-Microsteer-Lease): if the rig was driving it stops first (mode idle, coils zero; stopped: true)",
    responses((status = 200, description = "OK", body = LeaseReleasedReply), (status = 401, description = "No operator token (unauthorized), or no lease id (lease_required)", body = ApiError), (status = 403, description = "The operator token is wrong", body = ApiError), (status = 409, description = "Another operator holds the lease (lease_held)", body = ApiError)),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("lease_release")))
)]
pub async fn delete_lease(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, ServerAction::LeaseRelease).await
}

#[utoipa::path(
    post,
    path = "/lease/heartbeat",
    tag = "lease",
    summary = "Keep the lease alive: the token and the lease id (X-Microsteer-Lease) together; holder says whether it is the lease held now (a command carrying the id refreshes it too)",
    responses((status = 200, description = "OK", body = HeartbeatReply), (status = 401, description = "No operator token (unauthorized), or no lease id (lease_required)", body = ApiError), (status = 403, description = "The operator token is wrong", body = ApiError)),
    security(("operator" = []))
)]
pub async fn lease_heartbeat(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<HeartbeatReply>, ApiError> {
    let Caller(who) = caller;
    if who.role != Role::Operator {
        return Err(ApiError::unauthorized());
    }
    // A heartbeat is the lease id's: without it there is nothing to keep alive.
    let Some(id) = who.lease_id.as_deref() else {
        return Err(super::auth::lease_required());
    };
    Ok(Json(HeartbeatReply {
        lease: s.lease.info(),
        holder: s.lease.heartbeat(id),
    }))
}

#[utoipa::path(
    get,
    path = "/audit",
    tag = "audit",
    summary = "The audit log: who did what, when, with what outcome",
    responses((status = 200, description = "OK", body = AuditReply), (status = 401, description = "No operator token", body = ApiError), (status = 403, description = "The operator token is wrong", body = ApiError)),
    security(("operator" = []))
)]
pub async fn audit(
    State(s): State<AppState>,
    caller: Caller,
) -> Result<Json<AuditReply>, ApiError> {
    if caller.0.role != Role::Operator {
        return Err(ApiError::unauthorized());
    }
    Ok(Json(AuditReply {
        entries: s.audit.recent(),
    }))
}

#[utoipa::path(
    post,
    path = "/sim/faults",
    tag = "sim",
    summary = "Twin only: inject camera or coil faults (timeout, disconnected, protocol; null clears)",
    request_body = SimFaultsBody,
    responses((status = 200, description = "OK", body = InjectedReply), CommandRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("sim_faults")))
)]
pub async fn sim_faults(
    State(s): State<AppState>,
    caller: Caller,
    ValidJson(b): ValidJson<SimFaultsBody>,
) -> Result<Json<Reply>, ApiError> {
    act(&s, caller, ServerAction::SimFaults(b)).await
}

#[utoipa::path(
    get,
    path = "/sim/truth",
    tag = "sim",
    summary = "Twin only: the simulated beads' true positions",
    responses((status = 200, description = "OK", body = TruthReply), (status = 404, description = "A real rig: no ground truth", body = ApiError))
)]
/// The twin's ground truth (simulated).
pub async fn sim_truth(State(s): State<AppState>) -> Result<Json<TruthReply>, ApiError> {
    let t = s.loop_handle.telemetry();
    match &t.truth {
        Some(beads) => Ok(Json(TruthReply {
            simulated: true,
            time_s: t.time_s,
            beads: beads.clone(),
        })),
        None => Err(ApiError::not_found("no ground truth: this is a real rig")),
    }
}

#[utoipa::path(
    get,
    path = "/frame.jpg",
    tag = "camera",
    summary = "The newest camera frame as JPEG (header x-frame-seq: its sequence number)",
    responses((status = 200, description = "OK", body = [u8], content_type = "image/jpeg"), (status = 503, description = "No frame yet", body = ApiError))
)]
/// The newest camera frame as JPEG.
pub async fn frame_jpeg(State(s): State<AppState>) -> Result<Response, ApiError> {
    let frame = s.loop_handle.latest_frame().ok_or_else(|| {
        ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "no_frame", "no frame yet")
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/jpeg".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (
                header::HeaderName::from_static("x-frame-seq"),
                frame.seq.to_string(),
            ),
        ],
        frame.jpeg.clone(),
    )
        .into_response())
}

/// A rig-frame pair [um] as the API's point.
fn point_body(p: [f64; 2]) -> PointBody {
    PointBody {
        x_um: p[0],
        y_um: p[1],
    }
}

pub async fn not_found() -> ApiError {
    ApiError::not_found("no such endpoint: see /api/v1/docs")
}
