//! The HTTP edge: REST under `/api/v1`, the WebSocket at `/api/v1/ws`, the OpenAPI spec and its
//! docs page, and the browser dashboard's files.
//!
//! [`app`] builds the router from an [`AppState`]; `main` serves it and the tests drive it
//! with `oneshot` requests and through a real listener. Handlers never touch the rig: they talk
//! to the control loop through its [`LoopHandle`].

pub mod actions;
pub mod audit;
pub mod auth;
pub mod auth_failures;
pub mod authority_cache;
pub mod caller;
pub mod client_key;
pub mod compute_pool;
pub mod cost_map_cache;
pub mod error;
pub mod extract;
pub mod field_rest;
pub mod foxglove_live;
pub mod frame_streams;
pub mod http_server;
pub mod input_spec;
pub mod listener;
pub mod openapi;
pub mod rate_limit;
pub mod replies;
pub mod rest;
pub mod runs;
pub mod session_caps;
pub mod telemetry_stream;
pub mod timing_store;
pub mod web_files;
pub mod ws;
pub mod ws_commands;

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{DefaultBodyLimit, State, WebSocketUpgrade};
use axum::http::{header, HeaderMap, Uri};
use axum::response::{IntoResponse, Response};
use axum::Router;
use tokio::sync::watch;
use tower_http::services::{ServeDir, ServeFile};

use crate::config::Config;
use crate::physics::FieldModel;
use crate::runtime::{Command, LoopHandle};
use audit::AuditLog;
use auth::{presented_token, token_matches, Actor, Lease, Role};
use client_key::ClientKey;
use error::ApiError;
#[allow(unused_imports)]
use ws::ServerMessage;

/// What every handler shares. Cheap to clone.
#[derive(Clone)]
pub struct AppState {
    pub loop_handle: LoopHandle,
    pub config: Arc<Config>,
    /// The operator token (never serialised or printed: [`crate::secret::Secret`]).
    pub token: crate::secret::Secret,
    pub lease: Arc<Lease>,
    pub audit: Arc<AuditLog>,
    /// The field model, for `GET field`.
    pub field: Arc<dyn FieldModel>,
    /// The latest telemetry as one JSON text, serialised once for every client.
    pub telemetry_json: watch::Receiver<Arc<telemetry_stream::TelemetryJson>>,
    /// Camera frames per (size, quality) in use, for the WebSocket sessions.
    pub frame_streams: Arc<frame_streams::FrameStreams>,
    /// The run recorder, when the server has a data directory ([`AppState::with_recorder`]).
    pub recorder: Option<Arc<crate::recording::Recorder>>,
    /// What scripts wait for (`GET /events`).
    pub events: Arc<crate::recording::EventLog>,
    /// `GET /costmap`, built off the loop and shared by every client.
    pub cost_maps: Arc<cost_map_cache::CostMapCache>,
    /// `GET /authoritymap`, computed once for the rig when first asked for.
    pub authority_maps: Arc<authority_cache::AuthorityMapCache>,
    /// The anonymous physics (`/fieldmap`, `/authority`): cached, on `server.compute_workers`.
    pub compute: Arc<compute_pool::ComputePool>,
    /// Commands per client (`server.command_rate_per_s`).
    pub rate_limit: Arc<rate_limit::RateLimiter>,
    /// Open WebSocket sessions per address and in all.
    pub session_caps: Arc<session_caps::SessionCaps>,
    /// Operators' sessions beyond those caps (`server.operator_sessions`).
    pub operator_sessions: Arc<session_caps::SessionCaps>,
    /// Wrong tokens per address (`server.max_failed_auth_per_min`).
    pub auth_failures: Arc<auth_failures::AuthFailures>,
    /// TCP connections open, in all and per network, on every port this state is served on
    /// ([`http_server::serve_router`]: the HTTP port and Foxglove live together).
    pub connection_caps: listener::ConnectionCaps,
    sessions: Arc<AtomicU64>,
}

impl AppState {
    /// Wire the state to a running loop. Spawns (on the current tokio runtime) the tasks that
    /// serialise telemetry and frames once per change, and the lease watchdog.
    pub fn new(
        config: Config,
        loop_handle: LoopHandle,
        token: crate::secret::Secret,
    ) -> Result<AppState, crate::physics::FieldModelError> {
        let field = crate::config::field_model(&config)?;
        let lease = Arc::new(Lease::new(Duration::from_secs_f64(
            config.server.lease_timeout_s,
        )));

        let json_rx = telemetry_stream::spawn(&loop_handle, lease.clone());

        let frame_streams = frame_streams::FrameStreams::new(
            loop_handle.subscribe_frames(),
            config.control_loop.jpeg_quality,
        );

        // A lease whose holder went silent lapses; if the loop was driving, it stops: through
        // the safety gate at once, as the e-stop does (coils zero on this task, every current
        // refused until a reset), and the loop is told with a send that waits for room in its
        // queue rather than one that is lost when the queue is full (issue 24 item 6).
        let watch_lease = lease.clone();
        let watch_loop = loop_handle.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(250));
            loop {
                tick.tick().await;
                if !watch_loop.is_running() {
                    break;
                }
                if let Some(who) = watch_lease.expire() {
                    // Stop first, then say so (a log line may wait on its reader).
                    let t = watch_loop.telemetry();
                    if t.mode.drives() || t.currents_a.iter().any(|i| *i != 0.0) {
                        watch_loop.gate().trip_as(
                            crate::runtime::FaultKind::OperatorLost,
                            &format!("no heartbeat from the operator holding the lease ({who})"),
                        );
                    }
                    tracing::warn!(client = %who, "operator heartbeat lost: lease released");
                    // The loop latches the fault if it drives (it decides: the telemetry read
                    // above may be a tick old).
                    let _ = watch_loop.send(Command::OperatorLost { who }).await;
                }
            }
        });

        // The speed schedule's map: computed once, off the loop, then handed to the loop.
        let authority_maps = Arc::new(authority_cache::AuthorityMapCache::default());
        if config.control_loop.speed_schedule {
            let (maps, config, to_loop) = (
                authority_maps.clone(),
                Arc::new(config.clone()),
                loop_handle.clone(),
            );
            tokio::spawn(async move {
                match maps.get(&config).await {
                    Ok(map) => {
                        let _ = to_loop.notify(crate::runtime::Command::SpeedMap { map });
                    }
                    Err(e) => tracing::warn!("no speed schedule: {}", e.message),
                }
            });
        }

        let events = crate::recording::EventLog::spawn(&loop_handle, config.recording.arrive_um);
        timing_store::spawn(&loop_handle, &config);
        let rate_limit = Arc::new(rate_limit::RateLimiter::new(
            config.server.command_rate_per_s,
        ));
        let auth_failures = Arc::new(auth_failures::AuthFailures::new(
            config.server.max_failed_auth_per_min,
        ));
        let session_caps = session_caps::SessionCaps::sessions(
            config.server.max_ws_sessions,
            config.server.max_ws_sessions_per_address,
        );
        let operator_sessions =
            session_caps::SessionCaps::operator_sessions(config.server.operator_sessions);
        let compute = compute_pool::ComputePool::new(config.server.compute_workers);
        let connection_caps =
            listener::ConnectionCaps::of(&listener::ListenerSettings::of(&config.server));
        Ok(AppState {
            loop_handle,
            config: Arc::new(config),
            token,
            lease,
            audit: Arc::new(AuditLog::new(1000)),
            field,
            telemetry_json: json_rx,
            frame_streams,
            recorder: None,
            events,
            cost_maps: Default::default(),
            authority_maps,
            compute,
            rate_limit,
            session_caps,
            operator_sessions,
            auth_failures,
            connection_caps,
            sessions: Arc::new(AtomicU64::new(1)),
        })
    }

    /// Record runs with `recorder`: it takes the loop's ticks and events from now on.
    pub fn with_recorder(mut self, recorder: Arc<crate::recording::Recorder>) -> AppState {
        recorder.attach(&self.loop_handle);
        self.recorder = Some(recorder);
        self
    }

    fn resolve(&self, dir: &str) -> PathBuf {
        self.config.resolve(dir)
    }
}

/// The API's routes (paths without the `/api/v1` prefix) and the OpenAPI document, both from
/// the handlers' `#[utoipa::path]` annotations: a handler is routed exactly where, and with the
/// methods, its document entry says.
pub fn api_router() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    use utoipa::OpenApi;
    use utoipa_axum::router::OpenApiRouter;
    use utoipa_axum::routes;
    OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .routes(routes!(rest::status))
        .routes(routes!(rest::particles))
        .routes(routes!(rest::select_particle))
        .routes(routes!(
            rest::get_target,
            rest::put_target,
            rest::delete_target
        ))
        .routes(routes!(
            rest::get_waypoints,
            rest::put_waypoints,
            rest::post_waypoint,
            rest::delete_waypoints
        ))
        .routes(routes!(rest::waypoint_preset))
        .routes(routes!(rest::put_waypoint, rest::delete_waypoint))
        .routes(routes!(
            rest::get_obstacles,
            rest::put_obstacles,
            rest::post_obstacle,
            rest::delete_obstacles
        ))
        .routes(routes!(rest::put_obstacle, rest::delete_obstacle))
        .routes(routes!(rest::plan))
        .routes(routes!(rest::cost_map))
        .routes(routes!(rest::get_controller, rest::put_controller))
        .routes(routes!(rest::controller_spec))
        .routes(routes!(rest::get_mode, rest::put_mode))
        .routes(routes!(rest::go))
        .routes(routes!(rest::hold))
        .routes(routes!(rest::put_jog))
        .routes(routes!(rest::estop))
        .routes(routes!(rest::reset))
        .routes(routes!(field_rest::field))
        .routes(routes!(field_rest::authority))
        .routes(routes!(field_rest::fieldmap))
        .routes(routes!(field_rest::authoritymap))
        .routes(routes!(rest::get_calibration))
        .routes(routes!(rest::calibration_start))
        .routes(routes!(rest::calibration_clicks))
        .routes(routes!(rest::calibration_accept))
        .routes(routes!(rest::calibration_cancel))
        .routes(routes!(rest::identify))
        .routes(routes!(
            rest::get_lease,
            rest::post_lease,
            rest::delete_lease
        ))
        .routes(routes!(rest::lease_heartbeat))
        .routes(routes!(rest::frame_jpeg))
        .routes(routes!(rest::audit))
        .routes(routes!(rest::sim_faults))
        .routes(routes!(rest::sim_truth))
        .routes(routes!(runs::post_run, runs::list_runs))
        .routes(routes!(runs::get_run, runs::patch_run, runs::delete_run))
        .routes(routes!(runs::stop_run))
        .routes(routes!(runs::samples_csv))
        .routes(routes!(runs::recording_mcap))
        .routes(routes!(runs::frame))
        .routes(routes!(runs::timeline))
        .routes(routes!(runs::events))
        .routes(routes!(openapi::spec_handler))
        .routes(routes!(openapi::docs_handler))
        .routes(routes!(ws::schema_handler))
        .routes(routes!(ws_upgrade))
        .split_for_parts()
}

/// The router: API, WebSocket, docs, and the dashboard's files (embedded in the binary, or
/// from `server.web_dir` / `server.static_dir` when those are set).
pub fn app(state: AppState) -> Router {
    let api = api_router().0.fallback(rest::not_found);
    let max_body = state.config.server.max_body_bytes;
    let mut router = Router::new().nest("/api/v1", api);
    let static_dir = &state.config.server.static_dir;
    if !static_dir.is_empty() {
        router = router.nest_service("/static", ServeDir::new(state.resolve(static_dir)));
    }
    let web_dir = &state.config.server.web_dir;
    if !web_dir.is_empty() {
        let web = state.resolve(web_dir);
        router = router
            .nest_service("/vendor", ServeDir::new(web.join("node_modules")))
            .fallback_service(ServeDir::new(&web).fallback(ServeFile::new(web.join("index.html"))));
    } else {
        router = router.fallback(embedded_file);
    }
    let body_timeout = Duration::from_secs_f64(state.config.server.header_read_timeout_s);
    router
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard))
        .layer(DefaultBodyLimit::max(max_body))
        // A body that trickles in is cut off like a head that does (server.header_read_timeout_s).
        .layer(tower_http::timeout::RequestBodyTimeoutLayer::new(
            body_timeout,
        ))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

/// A file of the page, /vendor or /static from inside the binary.
async fn embedded_file(uri: Uri, headers: HeaderMap) -> axum::response::Response {
    use web_files::Tree;
    let path = uri.path();
    let (tree, rest) = if let Some(rest) = path.strip_prefix("/vendor/") {
        (Tree::Vendor, rest)
    } else if let Some(rest) = path.strip_prefix("/static/") {
        (Tree::Static, rest)
    } else {
        (Tree::Page, path)
    };
    let rest = Uri::try_from(format!("/{}", rest.trim_start_matches('/'))).unwrap_or_default();
    web_files::serve(tree, &rest, &headers)
}

/// The port-less host of a Host header value (`[::1]:8080` -> `::1`, `a.b:80` -> `a.b`).
fn host_name(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    match host.rsplit_once(':') {
        Some((name, port)) if port.chars().all(|c| c.is_ascii_digit()) => name,
        _ => host,
    }
}

/// Against DNS rebinding: a name in the Host header must be a loopback name or a configured
/// one; an IP literal cannot be rebound and is accepted.
pub fn host_allowed(host: &str, allowed: &[String]) -> bool {
    let name = host_name(host.trim());
    name.parse::<std::net::IpAddr>().is_ok()
        || name.eq_ignore_ascii_case("localhost")
        || allowed.iter().any(|a| a.eq_ignore_ascii_case(name))
}

/// A page may use the API only from the server's own origin (its host:port is the Host
/// header) or a configured one.
pub fn origin_allowed(origin: &str, host: Option<&str>, allowed: &[String]) -> bool {
    let origin = origin.trim();
    if allowed
        .iter()
        .any(|a| a.trim_end_matches('/').eq_ignore_ascii_case(origin))
    {
        return true;
    }
    let authority = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"));
    matches!((authority, host), (Some(a), Some(h)) if a.eq_ignore_ascii_case(h.trim()))
}

/// Every request: the Host and Origin checks, cross-site requests kept off the API, wrong
/// tokens limited per network, every 4xx under `/api/` answered as JSON (the router's own
/// refusals, a path index that is not a number, a wrong method, are text), and the security
/// headers on every answer.
async fn guard(
    State(s): State<AppState>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let headers = req.headers();
    let host = headers.get(header::HOST).and_then(|v| v.to_str().ok());
    if let Some(h) = host {
        if !host_allowed(h, &s.config.server.allowed_hosts) {
            return ApiError::new(
                axum::http::StatusCode::FORBIDDEN,
                "host_refused",
                format!("this server does not answer to the host {h:?}: use 127.0.0.1 or localhost, or add it to server.allowed_hosts"),
            )
            .into_response();
        }
    }
    let origin = headers
        .get(header::ORIGIN)
        .map(|o| o.to_str().unwrap_or(""));
    if let Some(origin) = origin {
        if !origin_allowed(origin, host, &s.config.server.allowed_origins) {
            return ApiError::new(
                axum::http::StatusCode::FORBIDDEN,
                "origin_refused",
                format!("pages from {origin:?} may not use this server (same origin only; see server.allowed_origins)"),
            )
            .into_response();
        }
    }
    let api = req.uri().path().starts_with("/api/");
    // A page of another site may not make the server work for it: an <img> or a form reaches
    // the API without an Origin header, but browsers say where it came from (Fetch Metadata).
    // An origin the configuration allows (it sent Origin, checked above) may.
    let cross_site = headers
        .get("sec-fetch-site")
        .is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"cross-site"));
    if api && cross_site && origin.is_none() {
        return ApiError::new(
            axum::http::StatusCode::FORBIDDEN,
            "cross_site",
            "requests from pages of other sites may not use the API (Sec-Fetch-Site: cross-site); open the dashboard itself, or list the page's origin in server.allowed_origins",
        )
        .into_response();
    }
    let peer = ClientKey::of(
        req.extensions()
            .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
            .map(|c| c.0.ip()),
    );
    // Counted per network (a request from inside the process has none). Only wrong tokens are
    // held back: the right one always passes, so a flood of guesses from the operator's own
    // machine cannot lock the operator out of the e-stop.
    let wrong_token =
        presented_token(headers).is_some_and(|t| !token_matches(&t, s.token.expose()));
    if wrong_token && peer != ClientKey::InProcess {
        if let Some(left) = s.auth_failures.blocked(peer) {
            return ApiError::new(
                axum::http::StatusCode::TOO_MANY_REQUESTS,
                "too_many_failed_auth",
                format!(
                    "too many wrong operator tokens from {peer} (server.max_failed_auth_per_min): try again in {} s",
                    left.as_secs() + 1
                ),
            )
            .into_response();
        }
    }
    // A request that changes something, from a client that presents no token at all, is
    // refused here, before its body is read: an anonymous client cannot make the server wait
    // for a body or parse one (the e-stop is the one exception, when server.viewer_estop).
    let changes = !matches!(
        *req.method(),
        axum::http::Method::GET | axum::http::Method::HEAD | axum::http::Method::OPTIONS
    );
    if api
        && changes
        && presented_token(headers).is_none()
        && !(s.config.server.viewer_estop && req.uri().path() == "/api/v1/estop")
    {
        return ApiError::unauthorized().into_response();
    }
    let connect_src = host
        .map(|h| format!("ws://{h} wss://{h}"))
        .unwrap_or_default();
    let res = next.run(req).await;
    if peer != ClientKey::InProcess
        && res
            .extensions()
            .get::<auth_failures::AuthFailed>()
            .is_some()
    {
        s.auth_failures.record(peer);
    }
    let status = res.status();
    let content_type = res
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let mut res =
        if api && status.is_client_error() && !content_type.starts_with("application/json") {
            let bytes = axum::body::to_bytes(res.into_body(), 64 << 10)
                .await
                .unwrap_or_default();
            let text = String::from_utf8_lossy(&bytes).trim().to_string();
            let message = if text.is_empty() {
                status.canonical_reason().unwrap_or("refused").to_string()
            } else {
                text
            };
            let code = match status.as_u16() {
                405 => "method_not_allowed",
                404 => "not_found",
                413 => "too_large",
                415 => "unsupported_media_type",
                _ => "bad_request",
            };
            ApiError::new(status, code, message).into_response()
        } else if content_type.starts_with("text/html") {
            page_with_policy(res, &connect_src).await
        } else {
            res
        };
    let h = res.headers_mut();
    // Never inside another site's frame (clickjacking the e-stop or the lease), never sniffed
    // as another type, no address of ours in another site's Referer.
    h.insert(
        header::X_FRAME_OPTIONS,
        header::HeaderValue::from_static("DENY"),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        header::HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        header::HeaderValue::from_static("no-referrer"),
    );
    if api {
        // Another site's page cannot read our answers even as an image.
        h.insert(
            header::HeaderName::from_static("cross-origin-resource-policy"),
            header::HeaderValue::from_static("same-origin"),
        );
    }
    res
}

/// An HTML page with its Content-Security-Policy: scripts from this server only (an inline
/// script, the import map, named by its hash), connections to this server only, and never
/// framed (`frame-ancestors 'none'`).
async fn page_with_policy(res: Response, connect_src: &str) -> Response {
    use sha2::Digest;
    let (mut parts, body) = res.into_parts();
    let Ok(bytes) = axum::body::to_bytes(body, 4 << 20).await else {
        return ApiError::internal("the page could not be read").into_response();
    };
    let text = String::from_utf8_lossy(&bytes);
    let mut hashes = String::new();
    for inline in inline_scripts(&text) {
        use base64::Engine;
        let digest = sha2::Sha256::digest(inline.as_bytes());
        hashes.push_str(&format!(
            " 'sha256-{}'",
            base64::engine::general_purpose::STANDARD.encode(digest)
        ));
    }
    let policy = format!(
        "default-src 'self'; script-src 'self'{hashes}; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self' {connect_src}; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
    );
    if let Ok(v) = header::HeaderValue::from_str(policy.trim()) {
        parts.headers.insert(header::CONTENT_SECURITY_POLICY, v);
    }
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, axum::body::Body::from(bytes))
}

/// The text of each `<script>` element without a `src` (as the browser hashes it).
fn inline_scripts(html: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(open) = rest.find("<script") {
        let after = &rest[open..];
        let Some(tag_end) = after.find('>') else {
            break;
        };
        let tag = &after[..tag_end];
        let body = &after[tag_end + 1..];
        let Some(close) = body.find("</script>") else {
            break;
        };
        if !tag.contains("src=") {
            out.push(&body[..close]);
        }
        rest = &body[close..];
    }
    out
}

/// Upgrade to the WebSocket; the subprotocol `bearer.<token>` makes the client an operator.
#[utoipa::path(
    get,
    path = "/ws",
    tag = "docs",
    summary = "The WebSocket (subprotocols microsteer.v1, and bearer.<token> for an operator): messages as /api/v1/ws/schema.json",
    responses(
        (status = 101, description = "Switching protocols; then the server sends ServerMessage and the client ClientMessage", body = ServerMessage),
        (status = 400, description = "Not a WebSocket upgrade: the Connection, Upgrade, Sec-WebSocket-Version or Sec-WebSocket-Key header is missing or wrong (bad_request)", body = ApiError),
        (status = 426, description = "The connection cannot be upgraded (bad_request)", body = ApiError),
        (status = 403, description = "The operator token in the subprotocol is wrong", body = ApiError),
        (status = 429, description = "This address has server.max_ws_sessions_per_address sessions open (too_many_sessions)", body = ApiError),
        (status = 503, description = "The server has server.max_ws_sessions sessions open (too_many_sessions)", body = ApiError),
    )
)]
pub async fn ws_upgrade(
    State(state): State<AppState>,
    headers: HeaderMap,
    extensions: axum::http::Extensions,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    let offered: Vec<String> = headers
        .get_all(header::SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(',').map(|p| p.trim().to_string()))
        .collect();
    let role = match offered.iter().find_map(|p| p.strip_prefix("bearer.")) {
        None => Role::Viewer,
        Some(token) if token_matches(token, state.token.expose()) => Role::Operator,
        Some(_) => return Err(ApiError::forbidden("the operator token is wrong")),
    };
    let peer = ClientKey::of(
        extensions
            .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
            .map(|c| c.0.ip()),
    );
    // An operator over the caps takes a place from the operators' reserve.
    let slot = match state.session_caps.admit(peer) {
        Ok(slot) => slot,
        Err(_) if role == Role::Operator => state.operator_sessions.admit(peer)?,
        Err(refused) => return Err(refused),
    };
    let n = state.sessions.fetch_add(1, Ordering::Relaxed);
    let actor = Actor {
        role,
        client: format!("browser-{n}"),
        lease_id: None,
        // The session keeps the id of a lease it takes.
        takes_free_lease: true,
        peer,
    };
    // Per session at debug only: anonymous clients must not be able to fill the log.
    tracing::debug!(client = %actor.client, ?role, "websocket session");
    // Viewers send heartbeats and subscriptions: a few hundred bytes.
    let max = match role {
        Role::Operator => state.config.server.max_ws_message_bytes,
        Role::Viewer => state
            .config
            .server
            .max_ws_message_bytes
            .min(ws::VIEWER_MESSAGE_BYTES),
    };
    Ok(ws
        .max_message_size(max)
        // A frame up to 4x the cap is read to its end (so the close frame 1009 reaches the
        // client instead of a reset); the message is refused all the same.
        .max_frame_size(max.saturating_mul(4))
        .protocols(["microsteer.v1"])
        .on_upgrade(move |socket| async move {
            ws::session(socket, state, actor).await;
            drop(slot);
        })
        .into_response())
}
