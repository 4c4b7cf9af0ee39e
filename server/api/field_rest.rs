//! The field and force-authority queries under `/api/v1` (`/field`, `/fieldmap`, `/authority`,
//! `/authoritymap`): read-only physics for scripts and the page's overlays, computed from the
//! field model the loop uses; the larger ones cached and computed by the compute workers
//! (`api::compute_pool`), so no request holds up the runtime's threads and no flood of them
//! takes the cores from the loop.

use axum::extract::{Query, State};
use axum::Json;
use serde::Deserialize;
use serde_json::{json, Value};

use super::error::ApiError;
use super::input_spec::{
    check_directions, check_point, field_query_error, parse_currents, parse_grid,
};
use super::replies::*;
use super::AppState;

/// `GET /field`'s query string, as it arrives; [`crate::physics::FieldQuery`] once checked.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct FieldParams {
    /// Rig frame x [um].
    pub x_um: f64,
    /// Rig frame y [um].
    pub y_um: f64,
    /// Four currents "I1,I2,I3,I4" [A], order +x, -x, +y, -y.
    pub currents: String,
    /// Bead diameter [um]; `particle.diameter_um` when left out.
    #[serde(default)]
    pub diameter_um: Option<f64>,
}

#[utoipa::path(
    get,
    path = "/field",
    tag = "field",
    summary = "Field, grad(B^2), force and velocity at a point: ?x_um=&y_um=&currents=I1,I2,I3,I4[&diameter_um=]",
    params(FieldParams),
    responses((status = 200, description = "OK", body = FieldReply), (status = 400, description = "A query parameter is missing or not a number", body = ApiError), (status = 422, description = "A value is out of range; field names it", body = ApiError))
)]
/// Field, grad(B^2), force and velocity at a point, as `microsteer field --json`.
pub async fn field(
    State(s): State<AppState>,
    query: Result<Query<FieldParams>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<crate::physics::FieldReport>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let config = &s.config;
    // The point first, then the currents' text, then their limit and the diameter: the
    // order the checks have always named the first wrong value in.
    check_point(config, q.x_um, q.y_um)?;
    let currents = q
        .currents
        .parse()
        .map_err(|e: crate::physics::CurrentsSyntaxError| {
            ApiError::invalid("currents", e.to_string())
        })?;
    let limits = crate::config::field_query_limits(config);
    let query = crate::physics::FieldQuery::new(q.x_um, q.y_um, currents, q.diameter_um, &limits)
        .map_err(|e| field_query_error(config, e))?;
    Ok(Json(query.report(
        s.field.as_ref(),
        &config.particle,
        &config.water,
    )))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct FieldMapQuery {
    /// The four coil currents [A], +x, -x, +y, -y, comma-separated, e.g. `0.8,0,0,0`; each
    /// within `coils.max_current_a`.
    pub currents: String,
    /// Cells across and down the camera view, `W,H` (default `64,48`, at most `256,192`).
    pub grid: Option<String>,
}

#[utoipa::path(
    get,
    path = "/fieldmap",
    tag = "field",
    summary = "|B| and grad B^2 over the camera view for given currents: ?currents=0.8,0,0,0&grid=64,48",
    params(FieldMapQuery),
    responses((status = 200, description = "Row by row from the cell at (x_min, y_min): `b_mt` [mT] and `grad_b2_mt2_per_mm` [mT^2/mm] per cell, with the grid's bounds [um]", body = Object), (status = 400, description = "`currents` is missing", body = ApiError), (status = 422, description = "A value is out of range; field names it", body = ApiError), (status = 503, description = "Busy: the computations of this kind in flight fill their workers (busy); try again after Retry-After seconds", body = ApiError), (status = 500, description = "The computation failed (internal): an alarm, the log says why", body = ApiError))
)]
/// The field map for the page's overlay (issue 14 item 5): |B| and grad B² at every cell centre
/// of a grid over the camera view, from the field model the loop uses (CPU path).
pub async fn fieldmap(
    State(s): State<AppState>,
    query: Result<Query<FieldMapQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let config = s.config.clone();
    let currents = parse_currents(&config, &q.currents)?;
    let (w, h) = parse_grid(q.grid.as_deref())?;
    let bounds = crate::planning::GridBounds::camera_view(&config.camera);
    let grid = crate::planning::GridSpec::new(bounds, w, h)
        .map_err(|e| ApiError::invalid("grid", e.to_string()))?;
    let model = crate::physics::ForceModel::new(s.field.clone(), &config.particle, &config.water);
    let grid_reply = GridReply::of(&grid);
    // Cached by the exact parameters; computed by a compute worker, or refused as busy.
    let key = format!("fieldmap {:?} {w}x{h}", currents.0.map(f64::to_bits));
    let answer = s
        .compute
        .get(key, move || {
            let cells = crate::authority::field_map(
                &model,
                &grid,
                &currents,
                &crate::authority::CpuAuthority,
            )
            .map_err(|e| ApiError::internal(e.to_string()))?;
            Ok(json!({
                "currents_a": currents.0,
                "grid": grid_reply,
                "b_mt": cells.iter().map(|c| c.b_mt).collect::<Vec<_>>(),
                "grad_b2_mt2_per_mm": cells.iter().map(|c| c.grad_b2_mt2_per_mm).collect::<Vec<_>>(),
            }))
        })
        .await?;
    Ok(Json(Value::clone(&answer)))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AuthorityQuery {
    /// Rig frame x [um].
    pub x_um: f64,
    /// Rig frame y [um].
    pub y_um: f64,
}

#[utoipa::path(
    get,
    path = "/authority",
    tag = "field",
    summary = "The largest speed the coils give a bead in each direction at a point, every 5 deg: ?x_um=&y_um=",
    params(AuthorityQuery),
    responses((status = 200, description = "OK", body = AuthorityReply), (status = 400, description = "A query parameter is missing or not a number", body = ApiError), (status = 422, description = "A value is out of range; field names it", body = ApiError), (status = 503, description = "Busy: the computations of this kind in flight fill their workers (busy); try again after Retry-After seconds", body = ApiError), (status = 500, description = "The computation failed (internal): an alarm, the log says why", body = ApiError))
)]
/// The force-authority map at one point, as `microsteer authority --json`: the largest speed
/// reachable exactly in each direction (every 5 deg from +x) with every current within
/// `coils.max_current_a`. One point is 72 largest-force queries, so the CPU path answers it.
pub async fn authority(
    State(s): State<AppState>,
    query: Result<Query<AuthorityQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let config = s.config.clone();
    check_point(&config, q.x_um, q.y_um)?;
    let model = crate::physics::ForceModel::new(s.field.clone(), &config.particle, &config.water);
    let (x_um, y_um) = (q.x_um, q.y_um);
    let limit = config.coils.max_current_a;
    let key = format!("authority {} {}", x_um.to_bits(), y_um.to_bits());
    let answer = s
        .compute
        .get(key, move || {
            let speeds = crate::authority::speeds_at(
                &model,
                nalgebra::Vector2::new(x_um, y_um),
                limit,
                crate::authority::DEFAULT_DIRECTIONS,
                &crate::authority::CpuAuthority,
            )
            .map_err(|e| ApiError::internal(e.to_string()))?;
            serde_json::to_value(AuthorityReply {
                backend: "cpu".into(),
                x_um,
                y_um,
                max_speed_um_s: DegreeSpeeds(speeds),
            })
            .map_err(|e| ApiError::internal(e.to_string()))
        })
        .await?;
    Ok(Json(Value::clone(&answer)))
}

#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AuthorityMapQuery {
    /// Directions per cell in the answer, a divisor of 72 (default 24: every 15 deg).
    pub directions: Option<usize>,
}

#[utoipa::path(
    get,
    path = "/authoritymap",
    tag = "field",
    summary = "The largest bead speed per cell and direction over the camera view, with each cell's slowest and fastest: ?directions=24",
    params(AuthorityMapQuery),
    responses((status = 200, description = "OK", body = AuthorityMapReply), (status = 400, description = "A query parameter is not a number", body = ApiError), (status = 422, description = "`directions` does not divide 72", body = ApiError), (status = 503, description = "Busy: the computations of this kind in flight fill their workers (busy); try again after Retry-After seconds", body = ApiError), (status = 500, description = "The computation failed (internal): an alarm, the log says why", body = ApiError))
)]
/// The force-authority map for the page's overlay (issue 14 item 5): computed once for the rig
/// (`authority_cache.rs`), 32 x 24 cells over the camera view, 72 directions, of which every
/// `72 / directions`-th is given.
pub async fn authoritymap(
    State(s): State<AppState>,
    query: Result<Query<AuthorityMapQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<AuthorityMapReply>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let all = crate::authority::DEFAULT_DIRECTIONS;
    let directions = q.directions.unwrap_or(24);
    check_directions(directions)?;
    let map = s
        .authority_maps
        .get_for_request(&s.config, super::authority_cache::MAP_WAIT)
        .await?;
    let every = all / directions;
    let cells = map.speeds_um_s.chunks(all);
    let min = |c: &[f64]| c.iter().copied().fold(f64::INFINITY, f64::min);
    let max = |c: &[f64]| c.iter().copied().fold(0.0, f64::max);
    Ok(Json(AuthorityMapReply {
        backend: map.backend.into(),
        grid: GridReply::of(&map.grid),
        directions,
        slowest_um_s: cells.clone().map(min).collect(),
        fastest_um_s: cells.clone().map(max).collect(),
        speeds_um_s: cells
            .flat_map(|c| c.iter().step_by(every).copied())
            .collect(),
    }))
}
