//! Recorded runs and the waits, under `/api/v1`: start and stop a run (operators, with the
//! lease, as every command: through [`perform`]), list and read the catalog, edit notes and
//! tags, delete, download the samples as CSV, the MCAP file (range requests) and single frames;
//! and `GET /events`, the long-poll a script blocks on.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::{Path, Query, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use utoipa::{IntoParams, ToSchema};

use super::actions::{perform, ServerAction};
use super::auth::{actor_from_headers, Actor, Role};
use super::error::ApiError;
use super::extract::ValidJson;
use super::replies::{BodylessRefusals, CommandRefusals};
use super::AppState;
use crate::recording::replay::Export;
use crate::recording::{Recorder, RecordingError, RunFilter, RunInfo, StartRun};

/// `POST /runs`: what to record.
#[derive(Clone, Debug, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StartRunBody {
    /// Default "run".
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub notes: String,
    #[serde(default)]
    pub tags: Vec<String>,
    /// Record every Nth camera frame: 1 (the default) every frame, 0 none.
    #[serde(default = "one")]
    pub frame_decimation: u32,
}

fn one() -> u32 {
    1
}

/// `PATCH /runs/{id}`: the notes and/or the tags (replaced).
#[derive(Clone, Debug, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PatchRunBody {
    #[serde(default)]
    pub notes: Option<String>,
    #[serde(default)]
    pub tags: Option<Vec<String>>,
}

/// Filters of `GET /runs`.
#[derive(Clone, Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct RunQuery {
    /// `recording`, `completed` or `interrupted`.
    pub status: Option<String>,
    /// Runs carrying this tag.
    pub tag: Option<String>,
    /// Runs started by this client.
    pub operator: Option<String>,
    /// Name contains this (any case).
    pub name: Option<String>,
    /// Started at or after this Unix time [s].
    pub since_unix_s: Option<f64>,
    /// Started at or before this Unix time [s].
    pub until_unix_s: Option<f64>,
    /// At most this many, newest first.
    pub limit: Option<u32>,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct RunsReply {
    /// Newest first.
    pub runs: Vec<RunInfo>,
    /// The run recording now.
    pub recording: Option<i64>,
    /// False when the server runs without a data directory.
    pub enabled: bool,
}

/// Which events, after which.
#[derive(Clone, Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct EventsQuery {
    /// Only entries numbered above this (the `last` of a previous answer); default 0.
    pub after: Option<u64>,
    /// Wait this long for one [s] (at most `server.max_event_wait_s`, default 60); default 0: answer at once.
    pub wait_s: Option<f64>,
    /// Comma-separated kinds: arrived, path_done, fault, faults_cleared, mode_changed,
    /// run_started, run_stopped, model_mismatch, model_matched, timing_identified,
    /// timing_failed; default all.
    pub types: Option<String>,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct EventsReply {
    /// Each event as on the WebSocket (`event` names it) with its `seq` and `unix_time_s`.
    #[schema(value_type = Vec<Object>)]
    pub events: Vec<Value>,
    /// The newest entry's number: pass it as `after` to wait for what comes next.
    pub last: u64,
}

impl From<RecordingError> for ApiError {
    fn from(e: RecordingError) -> Self {
        let message = e.to_string();
        match e {
            RecordingError::Busy { .. } => ApiError::conflict("run_active", message),
            RecordingError::NotRecording => ApiError::conflict("not_recording", message),
            RecordingError::NoSuchRun { .. } => {
                ApiError::new(StatusCode::NOT_FOUND, "no_such_run", message)
            }
            RecordingError::NoSuchFrame { .. } => {
                ApiError::new(StatusCode::NOT_FOUND, "no_such_frame", message)
            }
            RecordingError::DiskFull { .. } => {
                ApiError::new(StatusCode::INSUFFICIENT_STORAGE, "disk_full", message)
            }
            RecordingError::ReplayBusy { .. } => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "busy", message)
            }
            RecordingError::SnapshotUnavailable { .. } => {
                ApiError::conflict("snapshot_unavailable", message)
            }
            RecordingError::Catalog(_)
            | RecordingError::File(_)
            | RecordingError::DataDir { .. } => ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "recording_failed",
                message,
            ),
        }
    }
}

fn recorder(state: &AppState) -> Result<Arc<Recorder>, ApiError> {
    state.recorder.clone().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "recording_off",
            "this server records no runs (it was started without a data directory)",
        )
    })
}

/// Run blocking recorder work off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, RecordingError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "recording_failed",
                e.to_string(),
            )
        })?
        .map_err(ApiError::from)
}

/// A refusal of a replay read: the API's error, with `Retry-After` when every replay reader
/// is busy (`503 busy`).
pub struct ReplayRefusal(ApiError);

/// How long a client is asked to wait when the replay readers are busy [s].
const REPLAY_RETRY_AFTER_S: u32 = 1;

/// How long a replay read waits for a free reader before it is answered 503 `busy`: long
/// enough for the few frames a replaying page asks for at once, short enough that a flood is
/// refused rather than queued for long (a waiting request holds no recording in memory).
const REPLAY_QUEUE_WAIT: Duration = Duration::from_secs(2);

impl From<ApiError> for ReplayRefusal {
    fn from(e: ApiError) -> Self {
        ReplayRefusal(e)
    }
}

impl From<RecordingError> for ReplayRefusal {
    fn from(e: RecordingError) -> Self {
        ReplayRefusal(e.into())
    }
}

impl IntoResponse for ReplayRefusal {
    fn into_response(self) -> Response {
        let busy = self.0.error == "busy";
        let mut response = self.0.into_response();
        if busy {
            response.headers_mut().insert(
                header::RETRY_AFTER,
                header::HeaderValue::from(REPLAY_RETRY_AFTER_S),
            );
        }
        response
    }
}

/// How long a streamed answer waits for the client to take its next piece before it gives up
/// (the client reads too slowly, or not at all): the connection is then cut, never left
/// holding a blocking thread.
const STREAM_STALL: Duration = Duration::from_secs(30);

/// What a streamed answer's task hands the body.
enum Piece {
    Data(bytes::Bytes),
    /// The answer is complete.
    End,
}

/// Stream `export` as a response body, piece by piece: its first piece is made here (so that
/// an error answers with its status before anything is sent), under `permit`; each later piece
/// takes a replay permit of its own (waiting for one: the answer has begun), is made off the
/// async workers, and is handed on only when the client has taken the one before. Memory holds
/// about one piece per answer, and only `recording.replay_reads` pieces are being made at once.
/// An error or a client that stalls past [`STREAM_STALL`] ends the body with an error, so the
/// client sees a cut answer, never a short one that looks whole.
async fn stream_export<E: Export>(
    slots: Arc<tokio::sync::Semaphore>,
    permit: tokio::sync::OwnedSemaphorePermit,
    mut export: E,
) -> Result<axum::body::Body, ApiError> {
    let (export_back, first) = blocking(move || {
        let first = export.next_piece().map_err(RecordingError::from)?;
        Ok((export, first))
    })
    .await?;
    drop(permit);
    export = export_back;
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Piece, String>>(1);
    tokio::spawn(async move {
        let mut next = first;
        loop {
            let piece = match next {
                Some(bytes) => Ok(Piece::Data(bytes.into())),
                None => Ok(Piece::End),
            };
            let end = matches!(piece, Ok(Piece::End));
            match tokio::time::timeout(STREAM_STALL, tx.send(piece)).await {
                Ok(Ok(())) if !end => {}
                // Sent the end, the client went away, or it stalled.
                _ => return,
            }
            let Ok(permit) = slots.clone().acquire_owned().await else {
                return;
            };
            let made = tokio::task::spawn_blocking(move || {
                let piece = export.next_piece();
                drop(permit);
                (export, piece)
            })
            .await;
            match made {
                Ok((back, Ok(piece))) => {
                    export = back;
                    next = piece;
                }
                Ok((_, Err(e))) => {
                    let _ = tx.send(Err(e.to_string())).await;
                    return;
                }
                Err(e) => {
                    let _ = tx.send(Err(e.to_string())).await;
                    return;
                }
            }
        }
    });
    let body = futures_util::stream::unfold(Some(rx), |rx| async move {
        let mut rx = rx?;
        match rx.recv().await {
            Some(Ok(Piece::Data(bytes))) => Some((Ok(bytes), Some(rx))),
            Some(Ok(Piece::End)) => None,
            Some(Err(message)) => Some((Err(std::io::Error::other(message)), None)),
            None => Some((
                Err(std::io::Error::other(
                    "the answer was cut: the client took too long to read it",
                )),
                None,
            )),
        }
    });
    Ok(axum::body::Body::from_stream(body))
}

/// `start_run` (REST and WebSocket): called by [`perform`] after the lease check.
pub async fn start(
    state: &AppState,
    actor: &Actor,
    body: StartRunBody,
) -> Result<RunInfo, ApiError> {
    let r = recorder(state)?;
    let operator = actor.client.clone();
    let req = StartRun {
        name: body.name,
        notes: body.notes,
        tags: body.tags,
        frame_decimation: body.frame_decimation,
        config: None,
    };
    blocking(move || r.start(req, &operator)).await
}

/// `stop_run`: the run `id`, or the one recording.
pub async fn stop(state: &AppState, id: Option<i64>) -> Result<RunInfo, ApiError> {
    let r = recorder(state)?;
    blocking(move || r.stop(id, "requested")).await
}

/// An operator (any: editing the catalog does not need the control lease).
fn operator(state: &AppState, headers: &HeaderMap) -> Result<Actor, ApiError> {
    let actor = actor_from_headers(headers, &state.token)?;
    if actor.role != Role::Operator {
        return Err(ApiError::unauthorized());
    }
    Ok(actor)
}

#[utoipa::path(
    post,
    path = "/runs",
    tag = "runs",
    summary = "Start recording a run (ticks, events, commands, every Nth frame) into an MCAP file: 201 with the run and its id",
    request_body = StartRunBody,
    responses(
        (status = 201, description = "Recording", body = RunInfo),
        (status = 507, description = "The recordings have reached recording.max_total_mb", body = ApiError),
        CommandRefusals
    ),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("start_run")))
)]
pub async fn post_run(
    State(s): State<AppState>,
    headers: HeaderMap,
    ValidJson(b): ValidJson<StartRunBody>,
) -> Result<Response, ApiError> {
    let mut actor = actor_from_headers(&headers, &s.token)?;
    let run = perform(&s, &mut actor, ServerAction::StartRun(b).into()).await?;
    Ok((StatusCode::CREATED, Json(run)).into_response())
}

#[utoipa::path(
    post,
    path = "/runs/{id}/stop",
    tag = "runs",
    summary = "Stop the run: its file is finished and it is listed completed (a run already stopped answers as it is)",
    params(("id" = i64, Path, description = "The run")),
    responses((status = 200, description = "Stopped", body = RunInfo), BodylessRefusals),
    security(("operator" = [])),
    extensions(("x-websocket-action" = json!("stop_run")))
)]
pub async fn stop_run(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<i64>,
) -> Result<Json<super::replies::Reply>, ApiError> {
    let mut actor = actor_from_headers(&headers, &s.token)?;
    perform(
        &s,
        &mut actor,
        ServerAction::StopRun { id: Some(id) }.into(),
    )
    .await
    .map(Json)
}

#[utoipa::path(
    get,
    path = "/runs",
    tag = "runs",
    summary = "The run catalog, newest first, filtered",
    params(RunQuery),
    responses((status = 200, description = "OK", body = RunsReply), (status = 500, description = "The catalog could not be read (recording_failed): an alarm, the log says why", body = ApiError))
)]
pub async fn list_runs(
    State(s): State<AppState>,
    Query(q): Query<RunQuery>,
) -> Result<Json<RunsReply>, ApiError> {
    let Some(r) = s.recorder.clone() else {
        return Ok(Json(RunsReply {
            runs: Vec::new(),
            recording: None,
            enabled: false,
        }));
    };
    let filter = RunFilter {
        status: q.status,
        tag: q.tag,
        operator: q.operator,
        name: q.name,
        since_unix_s: q.since_unix_s,
        until_unix_s: q.until_unix_s,
        limit: q.limit,
    };
    let recording = r.active_id();
    let runs = blocking(move || r.list(&filter)).await?;
    Ok(Json(RunsReply {
        runs,
        recording,
        enabled: true,
    }))
}

#[utoipa::path(
    get,
    path = "/runs/{id}",
    tag = "runs",
    summary = "One run: name, operator, start and end, status, configuration, version, notes, tags, metrics, size",
    params(("id" = i64, Path, description = "The run")),
    responses((status = 200, description = "OK", body = RunInfo), (status = 404, description = "No such run", body = ApiError), (status = 503, description = "Busy: replay reads in flight fill their workers (busy), try again after Retry-After seconds; or the server records no runs (recording_off)", body = ApiError), (status = 500, description = "The catalog or the file could not be read (recording_failed): an alarm, the log says why", body = ApiError))
)]
pub async fn get_run(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> Result<Json<RunInfo>, ApiError> {
    let r = recorder(&s)?;
    blocking(move || r.get(id)).await.map(Json)
}

#[utoipa::path(
    patch,
    path = "/runs/{id}",
    tag = "runs",
    summary = "Change the run's notes and/or tags (operators)",
    params(("id" = i64, Path, description = "The run")),
    request_body = PatchRunBody,
    responses((status = 200, description = "OK", body = RunInfo), CommandRefusals),
    security(("operator" = []))
)]
pub async fn patch_run(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<i64>,
    ValidJson(b): ValidJson<PatchRunBody>,
) -> Result<Json<RunInfo>, ApiError> {
    let actor = operator(&s, &headers)?;
    let r = recorder(&s)?;
    let result = blocking(move || r.patch(id, b.notes.as_deref(), b.tags.as_deref())).await;
    audit(&s, &actor, "patch_run", &result);
    result.map(Json)
}

#[utoipa::path(
    delete,
    path = "/runs/{id}",
    tag = "runs",
    summary = "Delete a run that is not recording: its catalog entry and its file (operators)",
    params(("id" = i64, Path, description = "The run")),
    responses((status = 200, description = "Deleted", body = Object), BodylessRefusals),
    security(("operator" = []))
)]
pub async fn delete_run(
    State(s): State<AppState>,
    headers: HeaderMap,
    Path(id): Path<i64>,
) -> Result<Json<Value>, ApiError> {
    let actor = operator(&s, &headers)?;
    let r = recorder(&s)?;
    let result = blocking(move || r.delete(id))
        .await
        .map(|()| json!({ "deleted": id }));
    audit(&s, &actor, "delete_run", &result);
    result.map(Json)
}

fn audit<T: Serialize>(
    s: &AppState,
    actor: &Actor,
    name: &'static str,
    result: &Result<T, ApiError>,
) {
    let as_value = match result {
        Ok(v) => Ok(serde_json::to_value(v).unwrap_or(Value::Null)),
        Err(e) => Err(e.clone()),
    };
    s.audit.record(actor, name, &as_value);
}

#[utoipa::path(
    get,
    path = "/runs/{id}/samples.csv",
    tag = "runs",
    summary = "One row per tick; the header names every column with its unit, `key [unit]` (1: a count, -: a name or flag). Streamed chunk by chunk (of a run still recording: what it has written out so far)",
    params(("id" = i64, Path, description = "The run")),
    responses(
        (status = 200, description = "CSV", body = String, content_type = "text/csv"),
        (status = 404, description = "No such run", body = ApiError),
        (status = 409, description = "The run is recording and its file cannot be read as it is now (snapshot_unavailable)", body = ApiError),
        (status = 503, description = "Every replay reader is busy (busy, recording.replay_reads): try again after Retry-After; or the server records no runs (recording_off)", body = ApiError),
        (status = 500, description = "The catalog or the file could not be read (recording_failed): an alarm, the log says why", body = ApiError)
    )
)]
pub async fn samples_csv(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> Result<Response, ReplayRefusal> {
    let r = recorder(&s)?;
    let permit = r.replay_permit(REPLAY_QUEUE_WAIT).await?;
    let slots = r.replay_slots();
    let export = blocking(move || r.csv_export(id)).await?;
    let body = stream_export(slots, permit, export).await?;
    Ok((
        [
            (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"run-{id}.csv\""),
            ),
        ],
        body,
    )
        .into_response())
}

#[utoipa::path(
    get,
    path = "/runs/{id}/recording.mcap",
    tag = "runs",
    summary = "The run's MCAP file (opens in Foxglove); range requests answer 206. Of a run still recording: a whole MCAP file of what it has written out so far (its chunks, with a summary and footer made for that moment; ranges are not served)",
    params(("id" = i64, Path, description = "The run")),
    responses(
        (status = 200, description = "The file (or, for a Range header, 206 with the range asked for)", body = [u8], content_type = "application/octet-stream"),
        (status = 404, description = "No such run", body = ApiError),
        (status = 409, description = "The run is recording and its file cannot be read as it is now (snapshot_unavailable)", body = ApiError),
        (status = 503, description = "Every replay reader is busy (busy, recording.replay_reads): try again after Retry-After; or the server records no runs (recording_off)", body = ApiError),
        (status = 500, description = "The catalog or the file could not be read (recording_failed): an alarm, the log says why", body = ApiError)
    )
)]
pub async fn recording_mcap(
    State(s): State<AppState>,
    Path(id): Path<i64>,
    request: Request,
) -> Result<Response, ReplayRefusal> {
    use tower::ServiceExt;
    let r = recorder(&s)?;
    let check = r.clone();
    blocking(move || check.get(id)).await?;
    let attachment = format!("attachment; filename=\"run-{id}.mcap\"");
    if r.active_id() == Some(id) {
        let permit = r.replay_permit(REPLAY_QUEUE_WAIT).await?;
        let slots = r.replay_slots();
        let live = r.clone();
        if let Some(snapshot) = blocking(move || live.live_snapshot(id)).await? {
            let len = snapshot.len();
            let body = stream_export(slots, permit, snapshot).await?;
            return Ok((
                [
                    (header::CONTENT_TYPE, "application/octet-stream".to_string()),
                    (header::CONTENT_LENGTH, len.to_string()),
                    (header::CONTENT_DISPOSITION, attachment),
                    (header::CACHE_CONTROL, "no-store".to_string()),
                ],
                body,
            )
                .into_response());
        }
    }
    let path = r.path(id);
    let served = tower_http::services::ServeFile::new_with_mime(
        &path,
        &"application/octet-stream".parse().expect("a MIME type"),
    )
    .oneshot(request)
    .await
    .map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "recording_failed",
            e.to_string(),
        )
    })?;
    let mut response = served.map(axum::body::Body::new);
    if let Ok(v) = attachment.parse() {
        response
            .headers_mut()
            .insert(header::CONTENT_DISPOSITION, v);
    }
    Ok(response)
}

/// `GET /runs/{id}/timeline`: how finely to take the ticks.
#[derive(Clone, Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct TimelineQuery {
    /// Keep every Nth tick (default 1, all); the last tick is always kept.
    pub every: Option<u64>,
}

#[utoipa::path(
    get,
    path = "/runs/{id}/timeline",
    tag = "runs",
    summary = "What the dashboard replays: the run, its tick records (every Nth), its scene changes (waypoints, path, obstacles, calibration) and its frames, each with the tick it belongs to. Streamed chunk by chunk",
    params(("id" = i64, Path, description = "The run"), TimelineQuery),
    responses(
        (status = 200, description = "`{run, every, ticks: [tick record], scenes: [scene with tick], frames: [{n, tick}]}`", body = Object),
        (status = 404, description = "No such run", body = ApiError),
        (status = 409, description = "The run is recording and its file cannot be read as it is now (snapshot_unavailable)", body = ApiError),
        (status = 503, description = "Every replay reader is busy (busy, recording.replay_reads): try again after Retry-After; or the server records no runs (recording_off)", body = ApiError),
        (status = 500, description = "The catalog or the file could not be read (recording_failed): an alarm, the log says why", body = ApiError),
        (status = 422, description = "`every` is 0", body = ApiError)
    )
)]
pub async fn timeline(
    State(s): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<TimelineQuery>,
) -> Result<Response, ReplayRefusal> {
    let every = q.every.unwrap_or(1);
    if !super::input_spec::TIMELINE_EVERY.contains(every.into()) {
        return Err(ApiError::invalid("every", "every must be at least 1 (every tick)").into());
    }
    let r = recorder(&s)?;
    let permit = r.replay_permit(REPLAY_QUEUE_WAIT).await?;
    let slots = r.replay_slots();
    let export = blocking(move || r.timeline_export(id, every)).await?;
    let body = stream_export(slots, permit, export).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response())
}

#[utoipa::path(
    get,
    path = "/runs/{id}/frames/{n}",
    tag = "runs",
    summary = "The run's nth recorded frame (from 0) as JPEG: GET /api/v1/runs/{id}/frames/{n}.jpg",
    params(("id" = i64, Path, description = "The run"), ("n" = String, Path, description = "The frame number with `.jpg`, e.g. `0.jpg`")),
    responses(
        (status = 200, description = "The JPEG", body = [u8], content_type = "image/jpeg"),
        (status = 404, description = "No such run or frame", body = ApiError),
        (status = 409, description = "The run is recording and its file cannot be read as it is now (snapshot_unavailable)", body = ApiError),
        (status = 503, description = "Every replay reader is busy (busy, recording.replay_reads): try again after Retry-After; or the server records no runs (recording_off)", body = ApiError),
        (status = 500, description = "The catalog or the file could not be read (recording_failed): an alarm, the log says why", body = ApiError),
        (status = 422, description = "`n` is not a frame number like 0.jpg", body = ApiError)
    )
)]
pub async fn frame(
    State(s): State<AppState>,
    Path((id, n)): Path<(i64, String)>,
) -> Result<Response, ReplayRefusal> {
    let n = super::input_spec::parse_frame_name(&n)?;
    let r = recorder(&s)?;
    let permit = r.replay_permit(REPLAY_QUEUE_WAIT).await?;
    let jpeg = blocking(move || {
        let jpeg = r.frame(id, n);
        drop(permit);
        jpeg
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/jpeg"),
            (header::CACHE_CONTROL, "max-age=3600"),
        ],
        jpeg,
    )
        .into_response())
}

#[utoipa::path(
    get,
    path = "/events",
    tag = "runs",
    summary = "Wait for events (long-poll): arrived, path_done, fault, run_started, run_stopped... numbered above `after`, waiting up to `wait_s`",
    params(EventsQuery),
    responses((status = 200, description = "The events (none when the wait ran out)", body = EventsReply), (status = 422, description = "`wait_s` is out of its range, or `types` names an unknown kind; field names it", body = ApiError))
)]
pub async fn events(
    State(s): State<AppState>,
    Query(q): Query<EventsQuery>,
) -> Result<Json<EventsReply>, ApiError> {
    let wait_s = q.wait_s.unwrap_or(0.0);
    let range = super::input_spec::InputSpec::of(&s.config).event_wait_s;
    if !range.contains(wait_s) {
        return Err(ApiError::invalid(
            "wait_s",
            format!("must be {} to {} s, got {wait_s}", range.min, range.max),
        ));
    }
    let kinds = q.types.map(|t| {
        t.split(',')
            .map(|k| k.trim().to_string())
            .filter(|k| !k.is_empty())
            .collect::<Vec<_>>()
    });
    if let Some(bad) = kinds
        .iter()
        .flatten()
        .find(|k| !crate::recording::event_log::KINDS.contains(&k.as_str()))
    {
        return Err(ApiError::invalid(
            "types",
            format!(
                "unknown event `{bad}`: use {}",
                crate::recording::event_log::KINDS.join(", ")
            ),
        ));
    }
    let events = s
        .events
        .wait(q.after.unwrap_or(0), Duration::from_secs_f64(wait_s), kinds)
        .await;
    Ok(Json(EventsReply {
        events,
        last: s.events.last_seq(),
    }))
}
