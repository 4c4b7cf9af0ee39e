//! `[server]`: the HTTP server, roles and limits.

use serde::{Deserialize, Serialize};

use crate::params::{count_in, positive, ParamError, ParamResult};
use crate::secret::Secret;

/// The web server.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// Address to listen on. Default "127.0.0.1:8080" (this machine only).
    pub bind: String,
    /// Operator token; empty (the default) means: from MICROSTEER_OPERATOR_TOKEN, or a new
    /// random one printed at start. A [`Secret`]: every snapshot of the configuration (runs,
    /// recordings, logs, answers) carries `"<redacted>"` instead.
    pub operator_token: Secret,
    /// The control lease lapses after this long without a request or heartbeat from its
    /// holder [s]. Default 5.
    pub lease_timeout_s: f64,
    /// Longest `GET /api/v1/events` may wait for an event (its `wait_s`) [s]. Default 60; a
    /// proxy that cuts idle requests sooner wants less.
    pub max_event_wait_s: f64,
    /// Most waypoints accepted. Default 500.
    pub max_waypoints: usize,
    /// Largest request body [bytes]. Default 65536.
    pub max_body_bytes: usize,
    /// Telemetry messages per second per WebSocket client at most [Hz]. Default 30.
    pub telemetry_hz: f64,
    /// Serve the dashboard's files from this directory (relative to this config file), for
    /// working on the page. Default "": the files built into the binary.
    pub web_dir: String,
    /// Serve /static from this directory (relative to this config file). Default "": built in.
    pub static_dir: String,
    /// Camera frames per second a viewer's socket gets unless it subscribes otherwise [Hz].
    /// Default 10: a remote viewer on a thin link watches, it does not steer.
    pub viewer_frame_fps: f64,
    /// Telemetry messages per second a viewer's socket gets unless it subscribes otherwise,
    /// at most `telemetry_hz` [Hz]. Default 10, as its frames.
    pub viewer_telemetry_hz: f64,
    /// Size of a viewer's frames relative to the camera's (1, 0.5 or 0.25). Default 0.5 (a
    /// quarter of the pixels; about a third of the bytes).
    pub viewer_frame_scale: f64,
    /// Viewers (no token) may press the emergency stop. Default false: viewers are anonymous,
    /// and a demonstration link reaches people who are not at the rig; any of them could stop
    /// an experiment over and over. Operators always may (lease or not), and the rig keeps its
    /// hardware stop. Set true where every viewer stands at the rig.
    pub viewer_estop: bool,
    /// Host names the server answers to besides the loopback names and IP literals (a name in
    /// the Host header that is not one of them is refused: DNS rebinding). Default none.
    pub allowed_hosts: Vec<String>,
    /// Origins (`http://host:port`) whose pages may use the API and the WebSocket besides the
    /// server's own. Default none: same origin only.
    pub allowed_origins: Vec<String>,
    /// Largest WebSocket message from a client [bytes]; a larger one closes the socket with 1009.
    /// Default 1048576 (1 MiB).
    pub max_ws_message_bytes: usize,
    /// Longest a command waits for the control loop (to be queued and answered) before it is
    /// refused with 503; the loop then drops it rather than act late [s]. Default 5.
    pub command_timeout_s: f64,
    /// Commands one client may send per second, on average; more are refused with 429 (the
    /// e-stop never is). Bursts of twice this pass. Default 100.
    pub command_rate_per_s: f64,
    /// WebSocket sessions open at once, in all; more are refused with 503. Default 1000.
    pub max_ws_sessions: usize,
    /// WebSocket sessions open at once from one client address; more are refused with 429.
    /// Default 250 (a lab's viewers come from many machines; a test rig's from one).
    pub max_ws_sessions_per_address: usize,
    /// TCP connections open at once, in all (WebSocket sessions among them); one more is
    /// answered 503 and closed. Default 2000.
    pub max_connections: usize,
    /// TCP connections open at once from one client address; one more is answered 429 and
    /// closed. Default 500.
    pub max_connections_per_address: usize,
    /// Wrong operator tokens one address may send in a minute; then its requests carrying a
    /// wrong token are refused with 429 until the minute is over (the right token always
    /// passes). Default 10.
    pub max_failed_auth_per_min: u32,
    /// The longest a client may take to send a request's head, and then its body [s]; also the
    /// longest a keep-alive connection waits for its next request. Default 10.
    pub header_read_timeout_s: f64,
    /// A connection with no byte either way for this long, and no request being handled, is
    /// closed (an idle keep-alive, a silent WebSocket peer, a client that stopped reading) [s].
    /// Default 60.
    pub idle_timeout_s: f64,
    /// TCP connections beyond `max_connections[_per_address]` for clients that present the
    /// operator token in their first request (the rest over the caps are refused): idle sockets
    /// from anywhere never keep an operator's e-stop out. Default 16.
    pub operator_connections: usize,
    /// WebSocket sessions beyond `max_ws_sessions[_per_address]` for operators. Default 8.
    pub operator_sessions: usize,
    /// Threads that compute what anyone may ask for (`GET /fieldmap`, `/authority`), each at a
    /// low CPU priority; when all are busy such a request is answered 503 with Retry-After.
    /// Default 1 (the loop, the camera and the encoder keep the other cores).
    pub compute_workers: usize,
    /// Address of the Foxglove live server (`api::foxglove_live`: the Foxglove WebSocket
    /// protocol, read only, `/camera`, `/tick`, `/events`, `/scene` as in the recordings; its
    /// clients get what viewers get, `viewer_frame_fps`, `viewer_frame_scale`,
    /// `viewer_telemetry_hz`). A browser's page is served only from an origin `allowed_origins`
    /// lists (the Foxglove web app: `https://app.foxglove.dev`). Default "": off.
    pub foxglove_bind: String,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            bind: "127.0.0.1:8080".into(),
            operator_token: Secret::default(),
            lease_timeout_s: 5.0,
            max_event_wait_s: 60.0,
            max_waypoints: 500,
            max_body_bytes: 65536,
            telemetry_hz: 30.0,
            web_dir: String::new(),
            static_dir: String::new(),
            viewer_frame_fps: 10.0,
            viewer_telemetry_hz: 10.0,
            viewer_frame_scale: 0.5,
            viewer_estop: false,
            allowed_hosts: Vec::new(),
            allowed_origins: Vec::new(),
            max_ws_message_bytes: 1 << 20,
            command_timeout_s: 5.0,
            command_rate_per_s: 100.0,
            max_ws_sessions: 1000,
            max_ws_sessions_per_address: 250,
            max_connections: 2000,
            max_connections_per_address: 500,
            max_failed_auth_per_min: 10,
            header_read_timeout_s: 10.0,
            idle_timeout_s: 60.0,
            operator_connections: 16,
            operator_sessions: 8,
            compute_workers: 1,
            foxglove_bind: String::new(),
        }
    }
}

impl ServerConfig {
    pub fn validate(&self) -> ParamResult {
        if self.bind.parse::<std::net::SocketAddr>().is_err() {
            return Err(ParamError::new(
                "bind",
                format!(
                    "must be an address like 127.0.0.1:8080, got {:?}",
                    self.bind
                ),
            ));
        }
        if self.operator_token.is_redacted_placeholder() {
            return Err(ParamError::new(
                "operator_token",
                "is \"<redacted>\": this configuration is a recorded snapshot, whose secrets were removed; set the token again (or leave it empty for a new one)",
            ));
        }
        let token = self.operator_token.expose();
        if !token.is_empty()
            && (token.len() < 16
                || !token
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'))
        {
            return Err(ParamError::new(
                "operator_token",
                "must be at least 16 characters of letters, digits, - or _ (it travels in a WebSocket subprotocol)",
            ));
        }
        if !self.foxglove_bind.is_empty()
            && self.foxglove_bind.parse::<std::net::SocketAddr>().is_err()
        {
            return Err(ParamError::new(
                "foxglove_bind",
                format!(
                    "must be empty (off) or an address like 127.0.0.1:8765, got {:?}",
                    self.foxglove_bind
                ),
            ));
        }
        positive("lease_timeout_s", self.lease_timeout_s)?;
        count_in("max_waypoints", self.max_waypoints, 1, 100_000)?;
        count_in("max_body_bytes", self.max_body_bytes, 1024, 64 << 20)?;
        count_in(
            "max_ws_message_bytes",
            self.max_ws_message_bytes,
            1024,
            64 << 20,
        )?;
        positive("telemetry_hz", self.telemetry_hz)?;
        count_in("max_ws_sessions", self.max_ws_sessions, 1, 100_000)?;
        count_in("max_connections", self.max_connections, 1, 100_000)?;
        count_in(
            "max_connections_per_address",
            self.max_connections_per_address,
            1,
            self.max_connections,
        )?;
        count_in(
            "max_failed_auth_per_min",
            self.max_failed_auth_per_min as usize,
            1,
            100_000,
        )?;
        count_in(
            "max_ws_sessions_per_address",
            self.max_ws_sessions_per_address,
            1,
            self.max_ws_sessions,
        )?;
        for (key, v, max) in [
            ("max_event_wait_s", self.max_event_wait_s, 3600.0),
            ("command_timeout_s", self.command_timeout_s, 600.0),
            ("command_rate_per_s", self.command_rate_per_s, 100_000.0),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(ParamError::new(
                    key,
                    format!("must be above 0 and at most {max}, got {v}"),
                ));
            }
        }
        for (key, v) in [
            ("header_read_timeout_s", self.header_read_timeout_s),
            ("idle_timeout_s", self.idle_timeout_s),
        ] {
            if !(v.is_finite() && (0.1..=3600.0).contains(&v)) {
                return Err(ParamError::new(
                    key,
                    format!("must be from 0.1 to 3600 s, got {v}"),
                ));
            }
        }
        count_in("operator_connections", self.operator_connections, 1, 10_000)?;
        count_in("operator_sessions", self.operator_sessions, 1, 10_000)?;
        count_in("compute_workers", self.compute_workers, 1, 64)?;
        positive("viewer_frame_fps", self.viewer_frame_fps)?;
        positive("viewer_telemetry_hz", self.viewer_telemetry_hz)?;
        crate::api::frame_streams::scale_divisor(self.viewer_frame_scale)
            .map(|_| ())
            .map_err(|why| ParamError::new("viewer_frame_scale", why))
    }
}
