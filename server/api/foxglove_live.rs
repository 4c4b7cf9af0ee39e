//! Foxglove live (issue 29 item 3): the loop's data as it happens, for the Foxglove app, on a
//! port of its own (`server.foxglove_bind`, `serve --foxglove-bind ADDR`; off by default).
//!
//! The Foxglove WebSocket protocol (subprotocol `foxglove.websocket.v1`,
//! <https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md>), implemented here on the
//! server's own axum stack rather than through the `foxglove` crate's SDK server: this way a
//! Foxglove client is bounded exactly as the page's viewers are (its frames come from the same
//! shared encodes, `api::frame_streams`, at `server.viewer_frame_fps` and
//! `server.viewer_frame_scale`, newest wins, each client at its own rate; its ticks at
//! `server.viewer_telemetry_hz`), it counts against the same session caps, and it needs no second
//! WebSocket stack and runtime in the binary. It is served as the API is
//! ([`super::http_server::serve_router`]): the header-read and idle timeouts, and connections
//! counted with the HTTP port's in `server.max_connections[_per_address]`. A client's messages
//! are a viewer's: at most [`super::ws::VIEWER_MESSAGE_BYTES`] each and
//! [`super::ws::VIEWER_MESSAGES_PER_S`] a second (closed with 1008 past it). The SDK's server buffers a backlog of messages per
//! client (1024 by default) and would have needed the same rate limits written around it. The
//! part of the protocol a read-only server speaks is small: `serverInfo` and `advertise` on
//! connect, `subscribe`/`unsubscribe` from the client, binary Message Data back, `status` for
//! what it refuses.
//!
//! Channels, with the recording's schemas and JSON messages (`recording::mcap_file`), so a
//! layout made on a recorded run works live and the other way round:
//!
//! | id | topic | schema | what |
//! | --- | --- | --- | --- |
//! | 1 | `/camera` | `foxglove.CompressedImage` | the camera, JPEG (base64 in JSON, as in the file) |
//! | 2 | `/tick` | `microsteer.Tick` | one tick ([`crate::recording::tick_record::TickRecord`]) |
//! | 3 | `/events` | `microsteer.Event` | the loop's events, as on the page's WebSocket |
//! | 4 | `/scene` | `microsteer.Scene` | waypoints, planned path, obstacles: on subscribe and on change |
//!
//! Read only: no `clientPublish`, parameters or services; nothing a client sends reaches the
//! loop. The loop hands its telemetry, frames and events over watch and broadcast channels that
//! never wait for a reader, so a slow or hostile client can delay nothing but itself: a client
//! that stops reading is dropped after [`SEND_TIMEOUT`].
//!
//! Browsers: the Host check guards it against DNS rebinding, and the Origin check as on the
//! API's WebSocket (`api::origin_allowed`: the server's own origin or one in
//! `server.allowed_origins`) keeps other sites' pages out: a page anywhere on the web could
//! otherwise open `ws://127.0.0.1:8765` in the user's browser and read the camera. Clients that
//! are not browsers (Foxglove's desktop app, scripts) send no Origin and are not concerned; the
//! Foxglove web app is a page of `https://app.foxglove.dev`, which must then be listed in
//! `server.allowed_origins`.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, Utf8Bytes, WebSocket};
use axum::extract::{State, WebSocketUpgrade};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Router;
use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::watch;

use super::client_key::ClientKey;
use super::error::ApiError;
use super::frame_streams::RateGate;
use super::http_server::ServeEnd;
use super::AppState;
use crate::recording::mcap_file;
use crate::recording::tick_record::{self, TickRecord};

/// The WebSocket subprotocol of the Foxglove protocol, version 1.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Opcode of a server's binary Message Data.
pub const OPCODE_MESSAGE_DATA: u8 = 0x01;

/// A client whose socket takes no data for this long is dropped (it holds a session's place).
pub const SEND_TIMEOUT: Duration = Duration::from_secs(10);

/// A WebSocket ping this often, so that a client subscribed to nothing (or to a quiet channel)
/// is not closed by the connection's idle timeout (`server.idle_timeout_s`, at least 1 s).
pub const PING_EVERY: Duration = Duration::from_secs(5);

/// The topics, by channel id (1-based: the id is the index plus one).
pub const TOPICS: [&str; 4] = [
    mcap_file::CAMERA,
    mcap_file::TICK,
    mcap_file::EVENTS,
    mcap_file::SCENE,
];

fn channel_id(topic: &str) -> u32 {
    TOPICS
        .iter()
        .position(|t| *t == topic)
        .map_or(0, |k| k as u32 + 1)
}

/// The `advertise` message: every channel with its JSON Schema, as the recordings have them.
pub fn advertise() -> Value {
    let schemas = mcap_file::channel_schemas();
    let channels: Vec<Value> = TOPICS
        .iter()
        .map(|topic| {
            let schema = schemas
                .iter()
                .find(|(t, _)| t == topic)
                .map(|(_, s)| s.clone())
                .unwrap_or(Value::Null);
            json!({
                "id": channel_id(topic),
                "topic": topic,
                "encoding": "json",
                "schemaName": schema["title"],
                "schemaEncoding": "jsonschema",
                "schema": schema.to_string(),
            })
        })
        .collect();
    json!({"op": "advertise", "channels": channels})
}

/// A binary Message Data: opcode, subscription id (u32 LE), receive time (u64 LE, Unix [ns]),
/// the payload.
pub fn message_data(subscription: u32, time_ns: u64, payload: &[u8]) -> Bytes {
    let mut out = Vec::with_capacity(13 + payload.len());
    out.push(OPCODE_MESSAGE_DATA);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&time_ns.to_le_bytes());
    out.extend_from_slice(payload);
    Bytes::from(out)
}

fn unix_ns_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The router of the Foxglove port: the upgrade at any path, behind the Host and Origin checks.
pub fn app(state: AppState) -> Router {
    Router::new()
        .fallback(upgrade)
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

/// Serve Foxglove live on `tcp` until `stop` turns true, then drain for at most `drain`: as
/// the API is served ([`super::http_server::serve_router`]).
pub async fn serve(
    tcp: tokio::net::TcpListener,
    state: AppState,
    stop: watch::Receiver<bool>,
    drain: Duration,
) -> ServeEnd {
    let router = app(state.clone());
    super::http_server::serve_router(tcp, &state, router, stop, drain).await
}

/// Bind `addr` and serve Foxglove live there (on a task) until `stop` turns true; the address
/// bound.
pub async fn start(
    addr: &str,
    state: AppState,
    stop: watch::Receiver<bool>,
) -> std::io::Result<SocketAddr> {
    let tcp = tokio::net::TcpListener::bind(addr).await?;
    let bound = tcp.local_addr()?;
    tokio::spawn(serve(tcp, state, stop, Duration::from_secs(1)));
    Ok(bound)
}

/// The Host check against DNS rebinding, and the Origin check against other sites' pages, as
/// the API's guard has them (`api::host_allowed`, `api::origin_allowed`).
async fn guard(
    State(s): State<AppState>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok());
    if let Some(h) = host {
        if !super::host_allowed(h, &s.config.server.allowed_hosts) {
            return ApiError::new(
                StatusCode::FORBIDDEN,
                "host_refused",
                format!("this server does not answer to the host {h:?}: use 127.0.0.1 or localhost, or add it to server.allowed_hosts"),
            )
            .into_response();
        }
    }
    if let Some(origin) = req.headers().get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        if !super::origin_allowed(origin, host, &s.config.server.allowed_origins) {
            return ApiError::new(
                StatusCode::FORBIDDEN,
                "origin_refused",
                format!("pages from {origin:?} may not read Foxglove live (same origin only; the Foxglove web app: add \"https://app.foxglove.dev\" to server.allowed_origins)"),
            )
            .into_response();
        }
    }
    next.run(req).await
}

async fn upgrade(
    State(state): State<AppState>,
    headers: HeaderMap,
    extensions: axum::http::Extensions,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let ws = ws.map_err(|_| {
        ApiError::bad_request(format!(
            "Foxglove live: connect with a WebSocket client speaking {SUBPROTOCOL} (the Foxglove app: Open connection, Foxglove WebSocket, ws://this-address)"
        ))
    })?;
    let offered = headers
        .get_all(header::SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        return Err(ApiError::bad_request(format!(
            "the WebSocket subprotocol {SUBPROTOCOL} is required (the Foxglove WebSocket protocol)"
        )));
    }
    let peer = ClientKey::of(
        extensions
            .get::<axum::extract::ConnectInfo<SocketAddr>>()
            .map(|c| c.0.ip()),
    );
    // A viewer's place: no operator reserve here.
    let slot = state.session_caps.admit(peer)?;
    // Per session at debug only, as the API's viewers: anonymous clients must not fill the log.
    tracing::debug!(%peer, "Foxglove live session");
    // A client sends subscriptions, a few hundred bytes: a viewer's cap.
    let max = state
        .config
        .server
        .max_ws_message_bytes
        .min(super::ws::VIEWER_MESSAGE_BYTES);
    Ok(ws
        .max_message_size(max)
        // A frame up to 4x the cap is read to its end (so the close frame 1009 reaches the
        // client instead of a reset); the message is refused all the same.
        .max_frame_size(max.saturating_mul(4))
        .protocols([SUBPROTOCOL])
        .on_upgrade(move |socket| async move {
            session(socket, state).await;
            drop(slot);
        }))
}

/// What one client subscribed to: subscription id per channel (one each, as the protocol says).
#[derive(Default)]
struct Subscriptions {
    by_channel: HashMap<u32, u32>,
}

impl Subscriptions {
    fn of(&self, topic: &str) -> Option<u32> {
        self.by_channel.get(&channel_id(topic)).copied()
    }

    /// Apply a client's text message; the `status` to answer with, if any.
    fn apply(&mut self, text: &str) -> Option<Value> {
        let status = |level: u8, message: String| {
            Some(json!({"op": "status", "level": level, "message": message}))
        };
        let v: Value = match serde_json::from_str(text) {
            Ok(v) => v,
            Err(e) => return status(2, format!("not JSON: {e}")),
        };
        match v["op"].as_str() {
            Some("subscribe") => {
                let Some(list) = v["subscriptions"].as_array() else {
                    return status(2, "subscribe: `subscriptions` must be an array".into());
                };
                let mut refused = Vec::new();
                for s in list {
                    let (Some(id), Some(channel)) = (s["id"].as_u64(), s["channelId"].as_u64())
                    else {
                        refused.push(format!("{s}: needs numbers id and channelId"));
                        continue;
                    };
                    let (Ok(id), Ok(channel)) = (u32::try_from(id), u32::try_from(channel)) else {
                        refused.push(format!("{s}: id and channelId must fit in 32 bits"));
                        continue;
                    };
                    if !(1..=TOPICS.len() as u32).contains(&channel) {
                        refused.push(format!("channel {channel} is not advertised"));
                    } else if self.by_channel.values().any(|&other| other == id) {
                        refused.push(format!("subscription id {id} is in use"));
                    } else {
                        match self.by_channel.entry(channel) {
                            std::collections::hash_map::Entry::Occupied(_) => {
                                refused.push(format!("channel {channel} is already subscribed"))
                            }
                            std::collections::hash_map::Entry::Vacant(slot) => {
                                slot.insert(id);
                            }
                        }
                    }
                }
                (!refused.is_empty()).then(|| json!({"op": "status", "level": 2, "message": format!("subscribe: {}", refused.join("; "))}))
            }
            Some("unsubscribe") => {
                let Some(ids) = v["subscriptionIds"].as_array() else {
                    return status(2, "unsubscribe: `subscriptionIds` must be an array".into());
                };
                let ids: Vec<u64> = ids.iter().filter_map(Value::as_u64).collect();
                self.by_channel.retain(|_, id| !ids.contains(&(*id as u64)));
                None
            }
            Some(op) => status(
                1,
                format!(
                    "{op}: not supported, this server is read only (subscribe and unsubscribe)"
                ),
            ),
            None => status(2, "a message needs an `op`".into()),
        }
    }
}

/// The scene without its time: what decides whether `/scene` changed.
fn scene_key(scene: &Value) -> Value {
    let mut key = scene.clone();
    if let Value::Object(m) = &mut key {
        m.remove("time_s");
    }
    key
}

/// This server's session id for the protocol: when it started (Unix ms), so that a client that
/// reconnects to the same server keeps its state and one that reaches a restarted server does
/// not.
fn session_id() -> &'static str {
    static ID: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    ID.get_or_init(|| format!("microsteer-{}", unix_ns_now() / 1_000_000))
}

/// Send `m` unless the client takes no data for [`SEND_TIMEOUT`]; false when it is gone.
async fn send(tx: &mut futures_util::stream::SplitSink<WebSocket, Message>, m: Message) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, tx.send(m)).await,
        Ok(Ok(()))
    )
}

/// Run one Foxglove client until it leaves, the loop stops, or it stops reading.
async fn session(socket: WebSocket, state: AppState) {
    let (mut tx, mut rx) = socket.split();
    let text = |v: Value| Message::Text(Utf8Bytes::from(v.to_string()));
    let info = json!({
        "op": "serverInfo",
        "name": format!("microsteer {}", env!("CARGO_PKG_VERSION")),
        "capabilities": [],
        "metadata": {
            "simulated": state.loop_handle.telemetry().simulated.to_string(),
            "loop_rate_hz": state.config.control_loop.rate_hz.to_string(),
        },
        "sessionId": session_id(),
    });
    if !send(&mut tx, text(info)).await || !send(&mut tx, text(advertise())).await {
        return;
    }
    let viewer = super::ws::default_frames(&state, super::auth::Role::Viewer);
    let mut subscriptions = Subscriptions::default();
    let mut telemetry = state.loop_handle.subscribe_telemetry();
    let server = &state.config.server;
    let tick_hz = server.viewer_telemetry_hz.min(server.telemetry_hz);
    let mut ticks = RateGate::new(tick_hz);
    // The scene is looked at no faster than ticks are sent (moving obstacles change it every
    // tick); what changed in between comes with the next look.
    let mut scene_gate = RateGate::new(tick_hz);
    let mut frames: Option<(watch::Receiver<Option<Bytes>>, RateGate)> = None;
    let mut events = state.loop_handle.subscribe_events();
    let mut last_scene: Option<Value> = None;
    // A viewer's budget of messages, as on the API's WebSocket.
    let mut budget = super::ws::InboundBudget::new(super::auth::Role::Viewer);
    let mut ping = tokio::time::interval_at(tokio::time::Instant::now() + PING_EVERY, PING_EVERY);
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    // Why the server closes the session, when it does.
    let mut close: Option<(u16, &str)> = None;
    loop {
        // The camera's shared encode runs only while this client wants it.
        match (subscriptions.of(mcap_file::CAMERA), frames.is_some()) {
            (Some(_), false) => {
                let mut stream = state.frame_streams.subscribe(&viewer);
                stream.mark_changed();
                frames = Some((stream, RateGate::new(viewer.max_fps)));
            }
            (None, true) => frames = None,
            _ => {}
        }
        if subscriptions.of(mcap_file::SCENE).is_none() {
            last_scene = None;
        }
        let wants_telemetry = subscriptions.of(mcap_file::TICK).is_some()
            || subscriptions.of(mcap_file::SCENE).is_some();
        let wants_events = subscriptions.of(mcap_file::EVENTS).is_some();
        tokio::select! {
            incoming = rx.next() => {
                let message = match incoming {
                    Some(Ok(m)) => m,
                    Some(Err(e)) => {
                        let text = e.to_string();
                        if text.contains("too long") || text.contains("Space limit") {
                            close = Some((1009, "message too big"));
                        }
                        break;
                    }
                    None => break,
                };
                // Every message counts, pings and binary ones too.
                if !budget.take() {
                    close = Some((1008, "too many messages: subscribe once, then read"));
                    break;
                }
                match message {
                    Message::Text(body) => {
                        let had_scene = subscriptions.of(mcap_file::SCENE).is_some();
                        let had_events = subscriptions.of(mcap_file::EVENTS).is_some();
                        if let Some(status) = subscriptions.apply(body.as_str()) {
                            if !send(&mut tx, text(status)).await { break; }
                        }
                        if !had_scene && subscriptions.of(mcap_file::SCENE).is_some() {
                            // The scene at once, not at its next change.
                            telemetry.mark_changed();
                        }
                        if !had_events && subscriptions.of(mcap_file::EVENTS).is_some() {
                            // Events from now on, not those queued before the subscription.
                            events = state.loop_handle.subscribe_events();
                        }
                    }
                    Message::Binary(_) => {
                        let status = json!({"op": "status", "level": 1, "message": "binary messages are not supported: this server is read only"});
                        if !send(&mut tx, text(status)).await { break; }
                    }
                    Message::Close(_) => break,
                    _ => {}
                }
            }
            _ = ping.tick() => {
                if !send(&mut tx, Message::Ping(Bytes::new())).await { break; }
            }
            changed = telemetry.changed(), if wants_telemetry => {
                if changed.is_err() { break; }
                let t = telemetry.borrow_and_update().clone();
                let time_ns = if t.frame.captured_unix_ms > 0.0 {
                    (t.frame.captured_unix_ms * 1e6) as u64
                } else {
                    unix_ns_now()
                };
                let look = last_scene.is_none() || scene_gate.pass(Instant::now());
                if let (Some(sub), true) = (subscriptions.of(mcap_file::SCENE), look) {
                    let scene = tick_record::scene(&t);
                    let key = scene_key(&scene);
                    if last_scene.as_ref() != Some(&key) {
                        last_scene = Some(key);
                        let m = message_data(sub, time_ns, scene.to_string().as_bytes());
                        if !send(&mut tx, Message::Binary(m)).await { break; }
                    }
                }
                if let Some(sub) = subscriptions.of(mcap_file::TICK) {
                    if ticks.pass(Instant::now()) {
                        let record = serde_json::to_vec(&TickRecord::from_telemetry(&t)).unwrap_or_default();
                        if !send(&mut tx, Message::Binary(message_data(sub, time_ns, &record))).await { break; }
                    }
                }
            }
            frame = async {
                match frames.as_mut() {
                    Some((stream, _)) => stream.changed().await.map(|_| stream.borrow_and_update().clone()),
                    None => std::future::pending().await,
                }
            } => {
                let Ok(frame) = frame else { break };
                let (Some(frame), Some(sub)) = (frame, subscriptions.of(mcap_file::CAMERA)) else { continue };
                let passes = frames.as_mut().is_some_and(|(_, gate)| gate.pass(Instant::now()));
                // A page frame message: [opcode][channel u32][timestamp_ns u64][JPEG].
                if !passes || frame.len() < 13 { continue; }
                let mut ts = [0u8; 8];
                ts.copy_from_slice(&frame[5..13]);
                let time_ns = u64::from_le_bytes(ts);
                let image = mcap_file::compressed_image(time_ns, &frame[13..]).to_string();
                if !send(&mut tx, Message::Binary(message_data(sub, time_ns, image.as_bytes()))).await { break; }
            }
            event = events.recv(), if wants_events => {
                match event {
                    Ok(e) => {
                        let Some(sub) = subscriptions.of(mcap_file::EVENTS) else { continue };
                        let data = serde_json::to_vec(&e).unwrap_or_default();
                        if !send(&mut tx, Message::Binary(message_data(sub, unix_ns_now(), &data))).await { break; }
                    }
                    // A slow client misses events; it is not disconnected.
                    Err(RecvError::Lagged(_)) => continue,
                    Err(RecvError::Closed) => break,
                }
            }
        }
    }
    if let Some((code, reason)) = close {
        let _ = send(
            &mut tx,
            Message::Close(Some(axum::extract::ws::CloseFrame {
                code,
                reason: Utf8Bytes::from(reason),
            })),
        )
        .await;
        super::ws::linger(rx).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subscriptions_are_one_per_channel_and_refusals_say_why() {
        let mut s = Subscriptions::default();
        assert!(s
            .apply(r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1},{"id":8,"channelId":2}]}"#)
            .is_none());
        assert_eq!(s.of("/camera"), Some(7));
        assert_eq!(s.of("/tick"), Some(8));
        let again = s
            .apply(r#"{"op":"subscribe","subscriptions":[{"id":9,"channelId":1},{"id":7,"channelId":3},{"id":10,"channelId":99}]}"#)
            .unwrap();
        let message = again["message"].as_str().unwrap();
        assert!(
            message.contains("channel 1 is already subscribed"),
            "{message}"
        );
        assert!(message.contains("subscription id 7 is in use"), "{message}");
        assert!(
            message.contains("channel 99 is not advertised"),
            "{message}"
        );
        assert_eq!(s.of("/events"), None);
        assert!(s
            .apply(r#"{"op":"unsubscribe","subscriptionIds":[7]}"#)
            .is_none());
        assert_eq!(s.of("/camera"), None);
        let publish = s.apply(r#"{"op":"advertise","channels":[]}"#).unwrap();
        assert_eq!(publish["level"], 1);
        assert_eq!(s.apply("nonsense").unwrap()["level"], 2);
    }

    #[test]
    fn message_data_is_the_protocols_layout() {
        let m = message_data(0x0102_0304, 0x1122_3344_5566_7788, b"xyz");
        assert_eq!(m[0], 1);
        assert_eq!(&m[1..5], &[4, 3, 2, 1]);
        assert_eq!(&m[5..13], &[0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11]);
        assert_eq!(&m[13..], b"xyz");
    }

    #[test]
    fn the_advertised_schemas_are_the_recordings() {
        let a = advertise();
        let channels = a["channels"].as_array().unwrap();
        assert_eq!(channels.len(), 4);
        for c in channels {
            let topic = c["topic"].as_str().unwrap();
            let (_, schema) = mcap_file::channel_schemas()
                .into_iter()
                .find(|(t, _)| *t == topic)
                .unwrap();
            assert_eq!(c["schema"], schema.to_string());
            assert_eq!(c["schemaName"], schema["title"]);
            assert_eq!(c["id"], channel_id(topic));
        }
        assert_eq!(channels[0]["schemaName"], "foxglove.CompressedImage");
    }
}
