//! The WebSocket at `/api/v1/ws`: one per browser.
//!
//! Protocol (version 1):
//!
//! - The server speaks first: `{"type": "hello", "protocol": 1, "session", "role",
//!   "capabilities", "rig", "calibration", "simulated"}`.
//! - Frames are binary messages `[opcode u8 = 1][channel u32 LE = 1][timestamp_ns u64 LE][JPEG]`
//!   (the layout of Foxglove's ws-protocol), encoded once per frame for every client; newest
//!   wins, so a slow client skips frames.
//! - Telemetry is `{"type": "telemetry", ...}` (the fields of `GET /api/v1/status`), newest
//!   wins, at most `server.telemetry_hz` per second for operators and
//!   `server.viewer_telemetry_hz` for viewers (hello's `telemetry`). After `{"type":
//!   "subscribe", "telemetry": {"changes_only": true, "max_hz": 5}}` the parts that change only
//!   by command are left out while their revisions stay as last sent, and `unchanged` names
//!   them (`api::telemetry_stream`); `max_hz` sets the rate.
//!   Events are `{"type": "event", ...}`;
//!   `{"type": "heartbeat", "time_s"}` every second.
//! - The client sends `{"type": "heartbeat"}` (keeps the lease this session holds: the session
//!   keeps the lease id it acquired, by `lease_acquire` or its first command while the lease is
//!   free) and commands
//!   `{"type": "command", "id": 7, "action": "set_target", "body": {...}}`, answered by
//!   `{"type": "reply", "id": 7, "ok": true, "result": {...}}` or `"ok": false, "error": {...}`.
//!   Commands are the same actions, with the same checks, as the REST endpoints. They run one at
//!   a time, in order, beside the session (`api::ws_commands`): a slow one (a time plan waiting
//!   for the force-authority map) holds up the commands behind it but never the session's
//!   frames, telemetry, heartbeats or e-stop, which is answered at once.
//! - Operators authenticate with the subprotocol `bearer.<token>` beside `microsteer.v1`; the
//!   server answers with `microsteer.v1`.
//!
//! The session is written over any `Sink` + `Stream` of messages so a test can drive it.
//! Every text message's JSON Schema, generated from [`ServerMessage`] and [`ClientMessage`], is
//! served at `/api/v1/ws/schema.json`.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, Utf8Bytes};
use bytes::Bytes;
use futures_util::{Sink, SinkExt, Stream, StreamExt};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::watch;
use utoipa::{OpenApi, ToSchema};

use super::actions::{perform, EstopBody, ServerAction};
use super::auth::{Actor, LeaseInfo, Role};
use super::error::ApiError;
use super::frame_streams::{FrameRequest, FrameSetting, RateGate};
use super::replies::Reply;
use super::telemetry_stream::{
    TelemetryRequest, TelemetrySetting, TelemetrySubscription, SLOW_KEYS,
};
use super::ws_commands::CommandQueue;
use super::AppState;
use crate::control::gain_spec::{ALLOCATORS, CONTROLLERS};
use crate::runtime::telemetry::CalibrationInfo;
use crate::runtime::{Event, Mode, PlannerChoice, Telemetry};

/// Opcode of a frame message.
pub const OPCODE_FRAME: u8 = 1;
/// The camera channel.
pub const CHANNEL_CAMERA: u32 = 1;

/// A frame as one binary WebSocket message.
pub fn frame_message(timestamp_ns: u64, jpeg: &[u8]) -> Bytes {
    let mut out = Vec::with_capacity(13 + jpeg.len());
    out.push(OPCODE_FRAME);
    out.extend_from_slice(&CHANNEL_CAMERA.to_le_bytes());
    out.extend_from_slice(&timestamp_ns.to_le_bytes());
    out.extend_from_slice(jpeg);
    Bytes::from(out)
}

/// The schema of a field that may hold any JSON value (a number, a string, an object...).
fn any_json() -> utoipa::openapi::Object {
    utoipa::openapi::ObjectBuilder::new()
        .schema_type(utoipa::openapi::schema::SchemaType::AnyValue)
        .build()
}

/// What a client sends (text messages).
#[derive(Deserialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ClientMessage {
    /// Keeps an operator's lease (send one at least every few seconds while holding it). With
    /// `client_time_ms` (the client's clock, Unix ms) the server answers with a `clock`
    /// message at once, from which the client estimates the offset between the two clocks.
    Heartbeat { client_time_ms: Option<f64> },
    /// Which camera frames this session gets (size, quality, rate); answered by `subscribed`.
    Subscribe {
        frames: Option<FrameRequest>,
        /// `{"changes_only": true}`: telemetry leaves out what did not change (by revision).
        telemetry: Option<TelemetryRequest>,
    },
    /// A command: the REST endpoints' actions, with their checks; answered by a `reply` with the
    /// same `id`.
    Command {
        /// Any JSON value; the reply carries it back.
        #[schema(schema_with = any_json)]
        id: Value,
        #[serde(flatten)]
        #[schema(value_type = super::actions::Action)]
        action: Value,
    },
}

/// What the server sends as text; frames are binary (see the module doc).
// Built once per message and serialised at once, never stored: the variants' sizes don't matter.
#[allow(clippy::large_enum_variant)]
#[derive(Serialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// First, once.
    Hello(Hello),
    /// The latest state, newest wins, at most the session's `max_hz` per second.
    Telemetry(TelemetryMessage),
    /// Something happened.
    Event(Event),
    /// Every second.
    Heartbeat(HeartbeatMessage),
    /// The answer to a command.
    Reply(ReplyMessage),
    /// The answer to a heartbeat that carried the client's time.
    Clock(ClockMessage),
    /// The answer to `subscribe`: the frames this session gets from now on.
    Subscribed(SubscribedMessage),
}

/// A clock sample: the client's send time echoed and the server's time when it answered.
/// Offset (server minus client) ≈ `server_time_ms` − (sent + received) / 2, best from the
/// sample with the shortest round trip (as NTP filters its samples).
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ClockMessage {
    /// The heartbeat's `client_time_ms`.
    pub client_time_ms: f64,
    /// The server's wall clock when it answered, Unix [ms].
    pub server_time_ms: f64,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct SubscribedMessage {
    pub frames: FrameSetting,
    pub telemetry: TelemetrySetting,
}

/// The server's wall clock, Unix epoch [ms] (the clock frame timestamps are on).
pub fn unix_ms_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64() * 1e3)
        .unwrap_or(0.0)
}

/// The first message of a session.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Hello {
    /// The protocol version, 1.
    pub protocol: u32,
    /// This session's client name (for the lease and the audit log).
    pub session: String,
    pub role: Role,
    pub capabilities: Capabilities,
    pub rig: RigInfo,
    pub calibration: CalibrationInfo,
    pub simulated: bool,
    pub lease: LeaseInfo,
    /// The server's wall clock when it sent this, Unix [ms].
    pub server_time_ms: f64,
    /// The frames this session gets until it subscribes otherwise (viewers: smaller and fewer).
    pub frames: FrameSetting,
    /// The telemetry this session gets until it subscribes otherwise (viewers: fewer).
    pub telemetry: TelemetrySetting,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct Capabilities {
    pub frames: FrameCapability,
    /// This session may send commands (an operator).
    pub commands: bool,
    pub planners: Vec<PlannerChoice>,
    pub modes: Vec<Mode>,
    pub controllers: Vec<&'static str>,
    pub allocators: Vec<&'static str>,
    /// `sim_faults` works (the twin).
    pub fault_injection: bool,
}

/// How frames arrive.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct FrameCapability {
    pub opcode: u8,
    pub channel: u32,
    pub encoding: &'static str,
    /// The sizes `subscribe` accepts, relative to the camera image.
    pub scales: [f64; 3],
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct RigInfo {
    pub reservoir_width_um: f64,
    pub camera: CameraSize,
    pub max_current_a: f64,
    /// Always `["+x", "-x", "+y", "-y"]`.
    pub coil_order: [&'static str; 4],
    pub loop_rate_hz: f64,
    pub max_waypoints: usize,
    pub max_obstacles: usize,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct CameraSize {
    pub width_px: u32,
    pub height_px: u32,
}

/// The telemetry (as `GET /api/v1/status` without `role` and `client`) and the lease.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct TelemetryMessage {
    #[serde(flatten)]
    pub telemetry: Telemetry,
    pub lease: LeaseInfo,
    /// The parts left out, as last sent whole (only with `changes_only`); these keys are then
    /// absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unchanged: Option<Vec<String>>,
}

#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct HeartbeatMessage {
    /// Loop time [s].
    pub time_s: f64,
    pub lease: LeaseInfo,
    /// The server's wall clock when it sent this, Unix [ms].
    pub server_time_ms: f64,
}

/// `ok` with the REST answer as `result`, or not `ok` with the REST refusal as `error`.
#[derive(Clone, Debug, Serialize, ToSchema)]
pub struct ReplyMessage {
    /// The command's `id` (null when the message could not be read).
    #[schema(schema_with = any_json)]
    pub id: Value,
    pub ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(schema_with = any_json)]
    pub result: Option<Reply>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<ApiError>,
}

impl ReplyMessage {
    /// The reply to the command `id`: its answer, or its refusal.
    pub fn answer(id: Value, result: Result<Reply, ApiError>) -> ReplyMessage {
        match result {
            Ok(reply) => ReplyMessage {
                id,
                ok: true,
                result: Some(reply),
                error: None,
            },
            Err(error) => ReplyMessage::refusal(id, error),
        }
    }

    /// A refusal of the command `id` (null: a message that could not be read).
    pub fn refusal(id: Value, error: ApiError) -> ReplyMessage {
        ReplyMessage {
            id,
            ok: false,
            result: None,
            error: Some(error),
        }
    }
}

/// A text message, serialised once.
fn text(message: &ServerMessage) -> Message {
    let body = serde_json::to_string(message).unwrap_or_else(|e| {
        tracing::error!(error = %e, "a server message could not be serialised");
        String::from("{}")
    });
    Message::Text(Utf8Bytes::from(body))
}

#[derive(OpenApi)]
#[openapi(components(schemas(ServerMessage, ClientMessage)))]
struct WsDoc;

/// The WebSocket messages' JSON Schema (2020-12): `ServerMessage` and `ClientMessage` and
/// everything they use under `$defs`.
pub fn schema() -> Value {
    fn rewrite(v: &mut Value) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get_mut("$ref") {
                    *r = r.replace("#/components/schemas/", "#/$defs/");
                }
                m.values_mut().for_each(rewrite);
            }
            Value::Array(a) => a.iter_mut().for_each(rewrite),
            _ => {}
        }
    }
    let doc = serde_json::to_value(WsDoc::openapi()).unwrap_or(Value::Null);
    let mut defs = doc["components"]["schemas"].clone();
    rewrite(&mut defs);
    // With `changes_only`, a telemetry message may leave out the slow parts (see `unchanged`).
    if let Some(Value::Array(required)) = defs.pointer_mut("/Telemetry/required") {
        required.retain(|k| !k.as_str().is_some_and(|k| SLOW_KEYS.contains(&k)));
    }
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": "/api/v1/ws/schema.json",
        "title": "microsteer WebSocket protocol 1 (/api/v1/ws)",
        "description": "Text messages: the server sends ServerMessage, the client ClientMessage. \
            Frames are binary: [opcode u8 = 1][channel u32 LE = 1][timestamp_ns u64 LE][JPEG].",
        "anyOf": [{"$ref": "#/$defs/ServerMessage"}, {"$ref": "#/$defs/ClientMessage"}],
        "$defs": defs,
    })
}

#[utoipa::path(
    get,
    path = "/ws/schema.json",
    tag = "docs",
    summary = "The WebSocket messages' JSON Schema (2020-12), generated from their types",
    responses((status = 200, description = "The JSON Schema", body = Object))
)]
pub async fn schema_handler() -> axum::Json<Value> {
    static SCHEMA: std::sync::OnceLock<Value> = std::sync::OnceLock::new();
    axum::Json(SCHEMA.get_or_init(schema).clone())
}

/// The frames a session of `role` gets until it subscribes otherwise: operators the loop's
/// own stream, viewers `server.viewer_frame_fps` at `server.viewer_frame_scale`.
pub fn default_frames(state: &AppState, role: Role) -> FrameSetting {
    let c = &state.config;
    match role {
        Role::Operator => FrameSetting {
            max_fps: c.control_loop.stream_fps,
            scale: 1.0,
            quality: c.control_loop.jpeg_quality,
        },
        Role::Viewer => FrameSetting {
            max_fps: c.server.viewer_frame_fps.min(c.control_loop.stream_fps),
            scale: c.server.viewer_frame_scale,
            quality: c.control_loop.jpeg_quality,
        },
    }
}

/// The telemetry a session of `role` gets until it subscribes otherwise: whole, operators at
/// `server.telemetry_hz`, viewers at `server.viewer_telemetry_hz` (no faster).
pub fn default_telemetry(state: &AppState, role: Role) -> TelemetrySetting {
    let s = &state.config.server;
    TelemetrySetting {
        changes_only: false,
        max_hz: match role {
            Role::Operator => s.telemetry_hz,
            Role::Viewer => s.viewer_telemetry_hz.min(s.telemetry_hz),
        },
    }
}

/// The hello message for this session.
pub fn hello(state: &AppState, session: &str, role: Role) -> ServerMessage {
    let c = &state.config;
    let t = state.loop_handle.telemetry();
    let hello = Hello {
        protocol: 1,
        session: session.to_string(),
        role,
        capabilities: Capabilities {
            frames: FrameCapability {
                opcode: OPCODE_FRAME,
                channel: CHANNEL_CAMERA,
                encoding: "jpeg",
                scales: super::frame_streams::SCALES,
            },
            commands: role == Role::Operator,
            planners: vec![
                PlannerChoice::Astar,
                PlannerChoice::Potential,
                PlannerChoice::Combined,
            ],
            modes: vec![
                Mode::Idle,
                Mode::Hold,
                Mode::Follow,
                Mode::Potential,
                Mode::Combined,
                Mode::Jog,
            ],
            controllers: CONTROLLERS.iter().map(|c| c.1).collect(),
            allocators: ALLOCATORS.iter().map(|a| a.1).collect(),
            fault_injection: t.simulated,
        },
        rig: RigInfo {
            reservoir_width_um: c.rig.reservoir_width_um,
            camera: CameraSize {
                width_px: c.camera.width_px,
                height_px: c.camera.height_px,
            },
            max_current_a: c.coils.max_current_a,
            coil_order: ["+x", "-x", "+y", "-y"],
            loop_rate_hz: c.control_loop.rate_hz,
            max_waypoints: c.server.max_waypoints,
            max_obstacles: c.planning.max_obstacles,
        },
        calibration: t.calibration.clone(),
        simulated: t.simulated,
        lease: state.lease.info(),
        server_time_ms: unix_ms_now(),
        frames: default_frames(state, role),
        telemetry: default_telemetry(state, role),
    };
    ServerMessage::Hello(hello)
}

/// Client messages read ahead of the session at most; a client that sends faster than its
/// session can answer is closed (1008) rather than buffered without bound.
pub const INBOX: usize = 256;
/// ... and their bytes at most (256 operator messages of 1 MiB would be 256 MiB).
pub const INBOX_BYTES: usize = 4 << 20;
/// The largest message a viewer may send [bytes]: viewers send heartbeats and subscriptions,
/// a few hundred bytes; `server.max_ws_message_bytes` is for operators' waypoint lists.
pub const VIEWER_MESSAGE_BYTES: usize = 4096;
/// Messages a session may send per second, on average, with bursts of twice that: viewers
/// and operators. Past it the session is closed (1008): parsing a flood costs the threads the
/// stops run on.
pub const VIEWER_MESSAGES_PER_S: f64 = 20.0;
pub const OPERATOR_MESSAGES_PER_S: f64 = 400.0;
/// Stops (hold, idle, lease release) of one session being carried out at once, at most.
pub const STOPS_IN_FLIGHT: usize = 4;

/// What the reader hands the session.
enum Inbound {
    /// A text message that is neither an e-stop nor a stop (the reader has those in hand).
    Text(Utf8Bytes),
    /// The reply to an e-stop the reader carried out.
    Reply(ReplyMessage),
    /// The reply to a stop, and the session's lease id as the stop left it.
    Stop(ReplyMessage, Option<String>),
}

/// Why the reader stopped.
enum ReaderEnd {
    Closed,
    /// A message over the session's cap: close with 1009.
    TooBig,
    /// More messages, or bytes, waiting for the session than it may have, or faster than the
    /// session's rate: close with 1008.
    Flooded,
}

/// A session's inbound budget: messages per second (a token bucket) and bytes waiting. Foxglove
/// live's sessions have a viewer's (`api::foxglove_live`).
pub(crate) struct InboundBudget {
    rate_per_s: f64,
    tokens: f64,
    at: std::time::Instant,
    waiting_bytes: Arc<std::sync::atomic::AtomicUsize>,
}

impl InboundBudget {
    pub(crate) fn new(role: Role) -> InboundBudget {
        let rate_per_s = match role {
            Role::Viewer => VIEWER_MESSAGES_PER_S,
            Role::Operator => OPERATOR_MESSAGES_PER_S,
        };
        InboundBudget {
            rate_per_s,
            tokens: 2.0 * rate_per_s,
            at: std::time::Instant::now(),
            waiting_bytes: Arc::default(),
        }
    }

    /// One more message: false when the session is over its rate.
    pub(crate) fn take(&mut self) -> bool {
        let now = std::time::Instant::now();
        let refill = now.duration_since(self.at).as_secs_f64() * self.rate_per_s;
        self.tokens = (self.tokens + refill).min(2.0 * self.rate_per_s);
        self.at = now;
        if self.tokens < 1.0 {
            return false;
        }
        self.tokens -= 1.0;
        true
    }
}

/// Read the client's messages as they come, whatever the session is doing (a send to a slow
/// client, a long telemetry gap): an e-stop is carried out here at once, and the other stops
/// (hold, idle, lease release) are started here at once beside it, so no stop waits behind
/// anything the session does (issue 24 item 5); heartbeats refresh the lease this session holds
/// (`lease`) here too. Everything else goes to the session through `inbox`, within the
/// session's budget of messages and bytes.
/// The stream comes back with the end, for the closing handshake ([`linger`]).
async fn read_client<R>(
    mut rx: R,
    state: AppState,
    actor: Actor,
    lease: watch::Receiver<Option<String>>,
    inbox: tokio::sync::mpsc::Sender<Inbound>,
    budget: InboundBudget,
) -> (ReaderEnd, R)
where
    R: Stream<Item = Result<Message, axum::Error>> + Unpin,
{
    let end = read_messages(&mut rx, state, actor, lease, inbox, budget).await;
    (end, rx)
}

/// How long a session closed by the server (1008, 1009) still reads, and drops, what the client
/// sends, waiting for its Close: a socket closed with unread data in it is reset (RST), and a
/// reset can destroy the Close frame on its way, so the client would never learn why.
pub(crate) const CLOSE_LINGER: Duration = Duration::from_secs(1);

/// After sending a Close: read and drop the client's messages until its Close, its end, or
/// [`CLOSE_LINGER`] (a client that goes on sending holds its place no longer than that).
pub(crate) async fn linger<R>(mut rx: R)
where
    R: Stream<Item = Result<Message, axum::Error>> + Unpin,
{
    let _ = tokio::time::timeout(CLOSE_LINGER, async {
        while let Some(Ok(m)) = rx.next().await {
            if matches!(m, Message::Close(_)) {
                break;
            }
        }
    })
    .await;
}

async fn read_messages<R>(
    mut rx: R,
    state: AppState,
    mut actor: Actor,
    lease: watch::Receiver<Option<String>>,
    inbox: tokio::sync::mpsc::Sender<Inbound>,
    mut budget: InboundBudget,
) -> ReaderEnd
where
    R: Stream<Item = Result<Message, axum::Error>> + Unpin,
{
    let stops = Arc::new(tokio::sync::Semaphore::new(STOPS_IN_FLIGHT));
    loop {
        let message = match rx.next().await {
            Some(Ok(m)) => m,
            Some(Err(e)) => {
                let text = e.to_string();
                if text.contains("too long") || text.contains("Space limit") {
                    // Larger than the session's cap: never parsed.
                    return ReaderEnd::TooBig;
                }
                return ReaderEnd::Closed;
            }
            None => return ReaderEnd::Closed,
        };
        // Every message counts, pings and binary ones too.
        if !budget.take() {
            return ReaderEnd::Flooded;
        }
        let body = match message {
            Message::Text(body) => body,
            Message::Close(_) => return ReaderEnd::Closed,
            _ => continue,
        };
        // Only the session that holds the lease (by its id) refreshes it.
        if let Some(id) = lease.borrow().as_deref() {
            state.lease.heartbeat(id);
        }
        let inbound = match stop_of(body.as_str()) {
            Some(Stop::Estop { id, reason }) => {
                actor.lease_id = lease.borrow().clone();
                let estop = ServerAction::Estop(EstopBody { reason }).into();
                let result = perform(&state, &mut actor, estop).await;
                Inbound::Reply(ReplyMessage::answer(id, result))
            }
            Some(Stop::Other { id, action }) => {
                let mut stopper = actor.clone();
                stopper.lease_id = lease.borrow().clone();
                let Ok(permit) = stops.clone().try_acquire_owned() else {
                    let err = ApiError::bad_request(format!(
                        "{STOPS_IN_FLIGHT} stops of this session are still being carried out: wait for their replies"
                    ));
                    let reply = ReplyMessage::refusal(id, err);
                    if inbox.try_send(Inbound::Reply(reply)).is_err() {
                        return ReaderEnd::Flooded;
                    }
                    continue;
                };
                let (state, inbox) = (state.clone(), inbox.clone());
                tokio::spawn(async move {
                    let (reply, after) = super::ws_commands::run(state, stopper, id, action).await;
                    drop(permit);
                    let _ = inbox.send(Inbound::Stop(reply, after.lease_id)).await;
                });
                continue;
            }
            None => {
                let bytes = body.len();
                let waiting = budget
                    .waiting_bytes
                    .fetch_add(bytes, std::sync::atomic::Ordering::Relaxed);
                if waiting + bytes > INBOX_BYTES {
                    return ReaderEnd::Flooded;
                }
                Inbound::Text(body)
            }
        };
        if inbox.try_send(inbound).is_err() {
            return ReaderEnd::Flooded;
        }
    }
}

/// A stop among the client's messages.
enum Stop {
    /// Carried out in the reader itself: `{"type": "command", "action": "estop", ...}` with any
    /// body (none, null, malformed: it stops all the same).
    Estop { id: Value, reason: String },
    /// Hold, idle, lease release: started beside the session (`{"id", "action", "body"}`).
    Other { id: Value, action: Value },
}

/// The stop a text message is, if it is one.
fn stop_of(text: &str) -> Option<Stop> {
    // Cheap first: most messages are no stop.
    if !["estop", "hold", "idle", "lease_release"]
        .iter()
        .any(|w| text.contains(w))
    {
        return None;
    }
    if let Some((id, reason)) = estop_of(text) {
        return Some(Stop::Estop { id, reason });
    }
    let v: Value = serde_json::from_str(text).ok()?;
    if v.get("type").and_then(Value::as_str) != Some("command") || !is_stop(&v) {
        return None;
    }
    let id = v.get("id").cloned().unwrap_or(Value::Null);
    let mut action = v;
    if let Value::Object(m) = &mut action {
        m.remove("type");
        m.remove("id");
    }
    Some(Stop::Other { id, action })
}

/// An e-stop command's id and reason: `{"type": "command", "action": "estop", ...}` with any
/// body (none, null, malformed: it stops all the same).
fn estop_of(text: &str) -> Option<(Value, String)> {
    // Cheap first: most messages are not e-stops.
    if !text.contains("estop") {
        return None;
    }
    let v: Value = serde_json::from_str(text).ok()?;
    if v.get("type").and_then(Value::as_str) != Some("command")
        || v.get("action").and_then(Value::as_str) != Some("estop")
    {
        return None;
    }
    let reason = v
        .get("body")
        .and_then(|b| b.get("reason"))
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string();
    Some((v.get("id").cloned().unwrap_or(Value::Null), reason))
}

/// Run one client session until it closes.
pub async fn session<S>(socket: S, state: AppState, mut actor: Actor)
where
    S: Sink<Message> + Stream<Item = Result<Message, axum::Error>> + Send + Unpin + 'static,
{
    let (mut tx, rx) = socket.split();
    let (lease_tx, lease_rx) = watch::channel(actor.lease_id.clone());
    let (inbox_tx, mut inbox) = tokio::sync::mpsc::channel(INBOX);
    let budget = InboundBudget::new(actor.role);
    let waiting_bytes = budget.waiting_bytes.clone();
    let mut reader = tokio::spawn(read_client(
        rx,
        state.clone(),
        actor.clone(),
        lease_rx,
        inbox_tx,
        budget,
    ));
    let mut telemetry = state.telemetry_json.clone();
    let mut telemetry_wanted = TelemetrySubscription::new(default_telemetry(&state, actor.role));
    let mut frames = FrameSubscription::new(&state, default_frames(&state, actor.role));
    let mut events = state.loop_handle.subscribe_events();
    let mut heartbeat = tokio::time::interval(Duration::from_secs(1));
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // Telemetry newest-wins at the session's rate: a change arms the timer for when the next
    // message is due (never a sleep inside an arm: everything else goes on meanwhile).
    let mut last_telemetry = tokio::time::Instant::now() - telemetry_wanted.setting.gap();
    let telemetry_due = tokio::time::sleep_until(tokio::time::Instant::now());
    tokio::pin!(telemetry_due);
    let mut telemetry_pending = false;
    let mut commands = CommandQueue::default();

    if tx
        .send(text(&hello(&state, &actor.client, actor.role)))
        .await
        .is_err()
    {
        reader.abort();
        return;
    }
    // Send what there is now, then follow the changes.
    telemetry.mark_changed();
    let end = loop {
        tokio::select! {
            changed = telemetry.changed(), if !telemetry_pending => {
                if changed.is_err() { break None; }
                telemetry_pending = true;
                telemetry_due.as_mut().reset(last_telemetry + telemetry_wanted.setting.gap());
            }
            () = &mut telemetry_due, if telemetry_pending => {
                telemetry_pending = false;
                // A reply that is ready goes first: its command's effect is in this telemetry.
                if let Some(finished) = commands.finished_now() {
                    let reply = commands.done(&state, &mut actor, finished);
                    let _ = lease_tx.send(actor.lease_id.clone());
                    if tx.send(text(&ServerMessage::Reply(reply))).await.is_err() { break None; }
                }
                let body: Arc<str> = telemetry_wanted.pick(&telemetry.borrow_and_update());
                last_telemetry = tokio::time::Instant::now();
                if tx.send(Message::Text(Utf8Bytes::from(&*body))).await.is_err() { break None; }
            }
            frame = frames.next() => {
                let Some(frame) = frame else { break None };
                if let Some(bytes) = frame {
                    if tx.send(Message::Binary(bytes)).await.is_err() { break None; }
                }
            }
            event = events.recv() => {
                match event {
                    Ok(e) => {
                        if tx.send(text(&ServerMessage::Event(e))).await.is_err() { break None; }
                    }
                    // A slow client misses events; it is not disconnected.
                    Err(RecvError::Lagged(_)) => continue,
                    Err(RecvError::Closed) => break None,
                }
            }
            _ = heartbeat.tick() => {
                let beat = ServerMessage::Heartbeat(HeartbeatMessage {
                    time_s: state.loop_handle.telemetry().time_s,
                    lease: state.lease.info(),
                    server_time_ms: unix_ms_now(),
                });
                if tx.send(text(&beat)).await.is_err() { break None; }
            }
            finished = commands.finished() => {
                let reply = commands.done(&state, &mut actor, finished);
                let _ = lease_tx.send(actor.lease_id.clone());
                if tx.send(text(&ServerMessage::Reply(reply))).await.is_err() { break None; }
            }
            inbound = inbox.recv() => {
                let Some(inbound) = inbound else {
                    // The reader ended: why.
                    break (&mut reader).await.ok();
                };
                let reply = match inbound {
                    Inbound::Reply(reply) => Some(ServerMessage::Reply(reply)),
                    Inbound::Stop(reply, lease_id) => {
                        actor.lease_id = lease_id;
                        let _ = lease_tx.send(actor.lease_id.clone());
                        Some(ServerMessage::Reply(reply))
                    }
                    Inbound::Text(body) => {
                        waiting_bytes.fetch_sub(body.len(), std::sync::atomic::Ordering::Relaxed);
                        handle_client_text(
                            &state, &mut actor, &mut frames, &mut telemetry_wanted, &mut commands,
                            body.as_str(),
                        )
                    }
                };
                if let Some(reply) = reply {
                    if tx.send(text(&reply)).await.is_err() { break None; }
                }
            }
        }
    };
    reader.abort();
    let close = match end {
        Some((ReaderEnd::TooBig, rx)) => Some((1009, "message too big", rx)),
        Some((ReaderEnd::Flooded, rx)) => Some((
            1008,
            "too many messages: slow down and wait for the answers",
            rx,
        )),
        _ => None,
    };
    if let Some((code, reason, rx)) = close {
        let _ = tx
            .send(Message::Close(Some(axum::extract::ws::CloseFrame {
                code,
                reason: Utf8Bytes::from(reason),
            })))
            .await;
        let _ = tx.flush().await;
        linger(rx).await;
    }
}

/// The frames one session gets: its setting, the shared stream of that size and quality (none
/// at all while it asks for no frames: `max_fps` 0 starts no encode), and its own rate gate.
struct FrameSubscription {
    setting: FrameSetting,
    stream: Option<watch::Receiver<Option<Bytes>>>,
    gate: RateGate,
}

impl FrameSubscription {
    fn new(state: &AppState, setting: FrameSetting) -> Self {
        let gate = RateGate::new(setting.max_fps);
        let stream = (!gate.closed()).then(|| {
            let mut stream = state.frame_streams.subscribe(&setting);
            // Send the newest frame at once.
            stream.mark_changed();
            stream
        });
        FrameSubscription {
            setting,
            stream,
            gate,
        }
    }

    /// The next frame to send (`Some(None)`: a frame skipped by the rate), `None` when the
    /// stream ended. Pending while the client asked for no frames.
    async fn next(&mut self) -> Option<Option<Bytes>> {
        let Some(stream) = self.stream.as_mut() else {
            return std::future::pending().await;
        };
        stream.changed().await.ok()?;
        let frame = stream.borrow_and_update().clone();
        Some(frame.filter(|_| self.gate.pass(std::time::Instant::now())))
    }

    /// Apply a `subscribe` request: the answer to send, `subscribed` or the refusal.
    fn apply(
        &mut self,
        state: &AppState,
        role: Role,
        request: &FrameRequest,
        telemetry: TelemetrySetting,
    ) -> ServerMessage {
        let limits = super::frame_streams::FrameLimits::of(state, role);
        match self.setting.updated(request, &limits) {
            Ok(setting) => {
                if setting != self.setting {
                    *self = FrameSubscription::new(state, setting);
                }
                ServerMessage::Subscribed(SubscribedMessage {
                    frames: self.setting,
                    telemetry,
                })
            }
            Err((field, why)) => ServerMessage::Reply(ReplyMessage::refusal(
                Value::Null,
                ApiError::invalid(&field, why),
            )),
        }
    }
}

fn handle_client_text(
    state: &AppState,
    actor: &mut Actor,
    frames: &mut FrameSubscription,
    telemetry: &mut TelemetrySubscription,
    queue: &mut CommandQueue,
    body: &str,
) -> Option<ServerMessage> {
    let message: ClientMessage = match serde_json::from_str(body) {
        Ok(m) => m,
        Err(e) => {
            let err = ApiError::bad_request(format!("not a client message: {e}"));
            return Some(ServerMessage::Reply(ReplyMessage::refusal(
                Value::Null,
                err,
            )));
        }
    };
    match message {
        ClientMessage::Heartbeat { client_time_ms } => client_time_ms
            .filter(|t| t.is_finite())
            .map(|client_time_ms| {
                ServerMessage::Clock(ClockMessage {
                    client_time_ms,
                    server_time_ms: unix_ms_now(),
                })
            }),
        ClientMessage::Subscribe {
            frames: frame_request,
            telemetry: telemetry_request,
        } => {
            // Both parts apply, or (one refused) neither.
            let wanted = match telemetry.setting.updated(
                &telemetry_request.unwrap_or_default(),
                state.config.server.telemetry_hz,
            ) {
                Ok(w) => w,
                Err((field, why)) => {
                    let err = ApiError::invalid(&field, why);
                    return Some(ServerMessage::Reply(ReplyMessage::refusal(
                        Value::Null,
                        err,
                    )));
                }
            };
            let answer = frames.apply(
                state,
                actor.role,
                &frame_request.unwrap_or_default(),
                wanted,
            );
            if matches!(answer, ServerMessage::Subscribed(_)) {
                telemetry.setting = wanted;
            }
            Some(answer)
        }
        ClientMessage::Command { id, action } => queue
            .push(state, actor, id, action)
            .map(ServerMessage::Reply),
    }
}

/// Hold, idle and releasing the lease: started at once by the reader, never behind a slow
/// command or the session's sends (the loop takes them first too).
fn is_stop(action: &Value) -> bool {
    match action.get("action").and_then(Value::as_str) {
        Some("hold" | "lease_release") => true,
        Some("set_mode") => action.pointer("/body/mode").and_then(Value::as_str) == Some("idle"),
        _ => false,
    }
}
