//! REST handlers under `/api/v1`: reads answer from the latest telemetry; writes build an
//! [`Action`] and go through [`perform`], exactly as the WebSocket's commands do.

use axum::body::Bytes;
use axum::extract::{FromRequest, Path, Query, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::de::DeserializeOwned;
use serde::Deserialize;
use serde_json::{json, Value};

use super::actions::{
    perform, Action, InsertWaypointBody, ObstaclesBody, PixelBody, PointBody, SimFaultsBody,
    WaypointsBody,
};
use super::auth::{actor_from_headers, Actor, Role};
use super::error::ApiError;
use super::AppState;
use crate::physics::{CoilId, Currents};
use crate::planning::Obstacle;
use crate::runtime::{Mode, PlannerChoice};

/// A JSON body whose errors name the field: `{"error": "bad_request", "field": "waypoints[2].x_um"}`.
pub struct ValidJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ValidJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::new(
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "too_large",
                    "the request body is too large",
                )
            } else {
                ApiError::bad_request(format!("could not read the body: {e}"))
            }
        })?;
        let mut de = serde_json::Deserializer::from_slice(&bytes);
        serde_path_to_error::deserialize(&mut de)
            .map(ValidJson)
            .map_err(|e| super::error::from_serde(e.path().to_string(), e.into_inner().to_string()))
    }
}

fn actor(state: &AppState, headers: &HeaderMap) -> Result<Actor, ApiError> {
    let actor = actor_from_headers(headers, &state.token)?;
    state.lease.heartbeat(&actor.client);
    Ok(actor)
}

async fn act(
    state: &AppState,
    headers: &HeaderMap,
    action: Action,
) -> Result<Json<Value>, ApiError> {
    let actor = actor(state, headers)?;
    perform(state, &actor, action).await.map(Json)
}

/// `201 Created` for additions.
async fn created(
    state: &AppState,
    headers: &HeaderMap,
    action: Action,
) -> Result<Response, ApiError> {
    act(state, headers, action)
        .await
        .map(|body| (StatusCode::CREATED, body).into_response())
}

pub async fn status(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    let who = actor(&s, &headers)?;
    let mut v = serde_json::to_value(&*s.loop_handle.telemetry()).unwrap_or(Value::Null);
    if let Value::Object(m) = &mut v {
        m.insert("lease".into(), json!(s.lease.info()));
        m.insert("role".into(), json!(who.role));
        m.insert("client".into(), json!(who.client));
    }
    Ok(Json(v))
}

pub async fn particles(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    Json(json!({
        "particles": t.particles,
        "selected": t.particles.iter().find(|p| p.steered).map(|p| p.id),
        "revision": t.revisions.particles,
    }))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectBody {
    pub id: u32,
}

pub async fn select_particle(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<SelectBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SelectParticle { id: b.id }).await
}

pub async fn get_target(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    Json(json!({
        "target": t.target_um.map(|p| json!({"x_um": p[0], "y_um": p[1]})),
        "revision": t.revisions.target,
    }))
}

pub async fn put_target(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<PointBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SetTarget(b)).await
}

pub async fn delete_target(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::ClearTarget).await
}

pub async fn get_waypoints(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    Json(json!({
        "waypoints": t.waypoints_um.iter().map(|p| json!({"x_um": p[0], "y_um": p[1]})).collect::<Vec<_>>(),
        "closed": t.waypoints_closed,
        "revision": t.revisions.waypoints,
    }))
}

pub async fn put_waypoints(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<WaypointsBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SetWaypoints(b)).await
}

pub async fn post_waypoint(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<InsertWaypointBody>,
) -> Result<Response, ApiError> {
    created(&s, &headers, Action::AddWaypoint(b)).await
}

pub async fn put_waypoint(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(index): Path<usize>,
    ValidJson(b): ValidJson<PointBody>,
) -> Result<Json<Value>, ApiError> {
    act(
        &s,
        &headers,
        Action::MoveWaypoint {
            index,
            x_um: b.x_um,
            y_um: b.y_um,
        },
    )
    .await
}

pub async fn delete_waypoint(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(index): Path<usize>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::DeleteWaypoint { index }).await
}

pub async fn delete_waypoints(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::ClearWaypoints).await
}

pub async fn get_obstacles(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    Json(json!({ "obstacles": t.obstacles, "revision": t.revisions.obstacles }))
}

pub async fn put_obstacles(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<ObstaclesBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SetObstacles(b)).await
}

pub async fn post_obstacle(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<Obstacle>,
) -> Result<Response, ApiError> {
    created(&s, &headers, Action::AddObstacle(b)).await
}

pub async fn put_obstacle(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(index): Path<usize>,
    ValidJson(b): ValidJson<Obstacle>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::MoveObstacle { index, obstacle: b }).await
}

pub async fn delete_obstacle(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(index): Path<usize>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::DeleteObstacle { index }).await
}

pub async fn delete_obstacles(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::ClearObstacles).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanBody {
    pub planner: PlannerChoice,
}

pub async fn plan(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<PlanBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::Plan { planner: b.planner }).await
}

/// The A* weight map for the obstacles now (viewers may see it).
pub async fn cost_map(State(s): State<AppState>) -> Result<Json<Value>, ApiError> {
    let map = s
        .loop_handle
        .request(|reply| crate::runtime::Command::CostMap { reply })
        .await?;
    Ok(Json(serde_json::to_value(map).unwrap_or(Value::Null)))
}

pub async fn get_controller(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    let mut v = serde_json::to_value(&t.control).unwrap_or(Value::Null);
    if let Value::Object(m) = &mut v {
        m.insert("revision".into(), json!(t.revisions.controller));
    }
    Json(v)
}

pub async fn put_controller(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<Value>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SetController(b)).await
}

pub async fn get_mode(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    Json(json!({ "mode": t.mode, "revision": t.revisions.mode }))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeBody {
    pub mode: Mode,
}

pub async fn put_mode(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<ModeBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SetMode { mode: b.mode }).await
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct EstopBody {
    #[serde(default)]
    pub reason: String,
}

pub async fn estop(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    // An empty body is fine: stopping must never fail on a formality.
    let reason = if body.is_empty() {
        String::new()
    } else {
        serde_json::from_slice::<EstopBody>(&body)
            .map_err(|e| ApiError::bad_request(format!("the body is not valid: {e}")))?
            .reason
    };
    act(&s, &headers, Action::Estop { reason }).await
}

pub async fn hold(State(s): State<AppState>, headers: HeaderMap) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::Hold).await
}

pub async fn reset(State(s): State<AppState>, headers: HeaderMap) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::Reset).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldQuery {
    pub x_um: f64,
    pub y_um: f64,
    /// Four currents "I1,I2,I3,I4" [A], order +x, -x, +y, -y.
    pub currents: String,
    #[serde(default)]
    pub diameter_um: Option<f64>,
}

/// Field, grad(B^2), force and velocity at a point, as `microsteer field --json`.
pub async fn field(
    State(s): State<AppState>,
    query: Result<Query<FieldQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<crate::physics::FieldReport>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let config = &s.config;
    crate::geometry::check_in_reservoir("point", q.x_um, q.y_um, config.rig.reservoir_width_um)
        .map_err(|e| match &e {
            crate::geometry::PointError::NotFinite { axis, .. } => {
                ApiError::invalid(*axis, e.to_string())
            }
            crate::geometry::PointError::OutsideReservoir { .. } => {
                ApiError::invalid("x_um", e.to_string())
            }
        })?;
    let parts: Vec<&str> = q.currents.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(ApiError::invalid(
            "currents",
            format!("expected 4 currents +x,-x,+y,-y, got {}", parts.len()),
        ));
    }
    let mut currents = [0.0; 4];
    for ((slot, part), coil) in currents.iter_mut().zip(&parts).zip(CoilId::ALL) {
        *slot = part
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                ApiError::invalid(
                    "currents",
                    format!("current of coil {coil} is `{part}`, not a finite number"),
                )
            })?;
    }
    let currents = Currents(currents);
    currents
        .check_limit(config.coils.max_current_a)
        .map_err(|e| ApiError::invalid("currents", e.to_string()))?;
    let d_um = q.diameter_um.unwrap_or(config.particle.diameter_um);
    if !(d_um.is_finite() && d_um > 0.0) {
        return Err(ApiError::invalid(
            "diameter_um",
            format!("must be positive, got {d_um}"),
        ));
    }
    let bead = crate::physics::BeadModel::new(&config.particle, &config.water, d_um);
    Ok(Json(crate::physics::FieldReport::at(
        s.field.as_ref(),
        &bead,
        d_um,
        q.x_um,
        q.y_um,
        &currents,
    )))
}

pub async fn get_calibration(State(s): State<AppState>) -> Json<Value> {
    let t = s.loop_handle.telemetry();
    let mut v = serde_json::to_value(&t.calibration).unwrap_or(Value::Null);
    if let Value::Object(m) = &mut v {
        m.insert(
            "rotation_deg".into(),
            json!(t.calibration.transform.rotation_rad.to_degrees()),
        );
        m.insert("revision".into(), json!(t.revisions.calibration));
    }
    Json(v)
}

pub async fn calibration_start(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::CalibrationStart).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClicksBody {
    pub centre_px: PixelBody,
    pub right_px: PixelBody,
}

pub async fn calibration_clicks(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<ClicksBody>,
) -> Result<Json<Value>, ApiError> {
    act(
        &s,
        &headers,
        Action::CalibrationClicks {
            centre_px: b.centre_px,
            right_px: b.right_px,
        },
    )
    .await
}

pub async fn calibration_accept(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::CalibrationAccept).await
}

pub async fn calibration_cancel(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::CalibrationCancel).await
}

pub async fn get_lease(State(s): State<AppState>) -> Json<Value> {
    Json(json!({ "lease": s.lease.info() }))
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct LeaseBody {
    #[serde(default)]
    pub take_over: bool,
}

pub async fn post_lease(
    State(s): State<AppState>,
    headers: HeaderMap,
    body: Bytes,
) -> Result<Json<Value>, ApiError> {
    let take_over = if body.is_empty() {
        false
    } else {
        serde_json::from_slice::<LeaseBody>(&body)
            .map_err(|e| ApiError::bad_request(format!("the body is not valid: {e}")))?
            .take_over
    };
    act(&s, &headers, Action::LeaseAcquire { take_over }).await
}

pub async fn delete_lease(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::LeaseRelease).await
}

pub async fn lease_heartbeat(
    State(s): State<AppState>,
    headers: HeaderMap,
) -> Result<Json<Value>, ApiError> {
    let who = actor(&s, &headers)?;
    if who.role != Role::Operator {
        return Err(ApiError::unauthorized());
    }
    Ok(Json(
        json!({ "lease": s.lease.info(), "holder": s.lease.holds(&who.client) }),
    ))
}

pub async fn audit(State(s): State<AppState>, headers: HeaderMap) -> Result<Json<Value>, ApiError> {
    if actor(&s, &headers)?.role != Role::Operator {
        return Err(ApiError::unauthorized());
    }
    Ok(Json(json!({ "entries": s.audit.recent() })))
}

pub async fn sim_faults(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<SimFaultsBody>,
) -> Result<Json<Value>, ApiError> {
    act(&s, &headers, Action::SimFaults(b)).await
}

/// The twin's ground truth (simulated).
pub async fn sim_truth(State(s): State<AppState>) -> Result<Json<Value>, ApiError> {
    let t = s.loop_handle.telemetry();
    match &t.truth {
        Some(beads) => Ok(Json(
            json!({ "simulated": true, "time_s": t.time_s, "beads": beads }),
        )),
        None => Err(ApiError::not_found("no ground truth: this is a real rig")),
    }
}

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

pub async fn not_found() -> ApiError {
    ApiError::not_found("no such endpoint: see /api/v1/docs")
}
