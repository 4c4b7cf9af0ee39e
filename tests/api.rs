//! The server: every endpoint through `app().oneshot`, every class of bad input, roles and the
//! lease, e-stop, faults injected through the twin, shutdown, and a real listener with a
//! WebSocket client that steers the bead. The rig is the twin (simulated), on a virtual clock:
//! the loop ticks as fast as it can and the twin's time moves one tick per tick, so nothing here
//! depends on how fast the machine is. (The lease lapses on the wall clock: `api::auth` reads
//! `Instant` itself, so the silent-operator test waits on wall time.)

use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use futures_util::{SinkExt, StreamExt};
use microsteer::api::openapi::document;
use microsteer::api::{app, AppState};
use microsteer::config::Config;
use microsteer::rig::sim::SimHandle;
use microsteer::rig::VirtualClock;
use microsteer::runtime::{spawn, LoopHandle};
use serde_json::{json, Value};
use tower::ServiceExt;

use crate::support::{tolerate_overruns, DEADLINE};

pub(crate) const TOKEN: &str = "test-operator-token";

pub(crate) struct Server {
    pub(crate) state: AppState,
    pub(crate) handle: LoopHandle,
    pub(crate) sim: SimHandle,
    /// The lease id each named operator got from `POST /lease` (the helper acquires one before
    /// an operator's first command, as a script would).
    pub(crate) leases: std::sync::Mutex<std::collections::HashMap<&'static str, String>>,
}

pub(crate) fn test_config() -> Config {
    let mut c = Config::default();
    c.control_loop.rate_hz = 50.0;
    tolerate_overruns(&mut c);
    c.server.lease_timeout_s = 60.0;
    // The force-authority map costs seconds of CPU per server: only the tests of the speed
    // schedule turn it on.
    c.control_loop.speed_schedule = false;
    c.calibration.file = std::env::temp_dir()
        .join(format!("microsteer-api-test-{}.toml", std::process::id()))
        .to_string_lossy()
        .into_owned();
    c
}

pub(crate) async fn start(config: Config) -> Server {
    let (rig, sim) = microsteer::rig::build_twin(&config, Box::new(VirtualClock::new())).unwrap();
    let handle = spawn(config.clone(), rig).unwrap();
    let state = AppState::new(config, handle.clone(), TOKEN.into()).unwrap();
    // Wait for the first frames and the bead.
    wait_for(&handle, |t| t.estimate.is_some()).await;
    Server {
        state,
        handle,
        sim,
        leases: Default::default(),
    }
}

/// A WebSocket client's end of `/api/v1/ws`.
pub(crate) type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Serve `s` on a free loopback port (a real listener, for WebSocket tests).
pub(crate) async fn listen(s: &Server) -> std::net::SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    // As `serve` runs it: connections capped with the operator's reserve, the timeouts, and the
    // peer's address kept (the limits count by network). It ends with the test's runtime.
    let (_stop, stop) = tokio::sync::watch::channel(false);
    let state = s.state.clone();
    tokio::spawn(async move {
        let _stop = _stop;
        microsteer::api::http_server::serve(listener, state, stop, Duration::from_secs(1)).await
    });
    addr
}

/// Open `/api/v1/ws` at `addr`: as an operator (the token's subprotocol) or a viewer.
pub(crate) async fn open_ws(addr: std::net::SocketAddr, operator: bool) -> Ws {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://{addr}/api/v1/ws")
        .into_client_request()
        .unwrap();
    if operator {
        request.headers_mut().insert(
            "sec-websocket-protocol",
            format!("microsteer.v1, bearer.{TOKEN}").parse().unwrap(),
        );
    }
    tokio_tungstenite::connect_async(request).await.unwrap().0
}

/// Poll the published telemetry until `ok`; the deadline is only for a broken run.
pub(crate) async fn wait_for(
    handle: &LoopHandle,
    ok: impl Fn(&microsteer::runtime::Telemetry) -> bool,
) {
    let deadline = tokio::time::Instant::now() + DEADLINE;
    while !ok(&handle.telemetry()) {
        assert!(
            tokio::time::Instant::now() < deadline,
            "condition not met within {DEADLINE:?}: faults {:?}",
            handle.telemetry().faults
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[derive(Clone, Copy)]
pub(crate) enum Who {
    Viewer,
    Operator(&'static str),
    WrongToken,
}

pub(crate) async fn call(
    s: &Server,
    method: &str,
    path: &str,
    who: Who,
    body: Option<Value>,
) -> (StatusCode, Value) {
    call_raw(s, method, path, who, body.map(|b| b.to_string())).await
}

pub(crate) async fn call_raw(
    s: &Server,
    method: &str,
    path: &str,
    who: Who,
    body: Option<String>,
) -> (StatusCode, Value) {
    if let Who::Operator(name) = &who {
        let needs_lease = method != "GET" && path != "/api/v1/lease" && path != "/api/v1/estop";
        let known = s.leases.lock().unwrap().contains_key(name);
        if needs_lease && !known {
            // As a script would: take the lease before the first command (refused while
            // another holds it; the command then shows the refusal).
            send(s, "POST", "/api/v1/lease", Who::Operator(name), None).await;
        }
    }
    let operator = match &who {
        Who::Operator(name) => Some(*name),
        _ => None,
    };
    let mut answer = send(s, method, path, who, body.clone()).await;
    // 503 `busy` (a computation done once, e.g. the force-authority map, still running; every
    // worker taken): ask again, as a client honouring Retry-After would, until the deadline.
    let deadline = tokio::time::Instant::now() + DEADLINE;
    while answer.0 == StatusCode::SERVICE_UNAVAILABLE
        && answer.1["error"] == "busy"
        && tokio::time::Instant::now() < deadline
    {
        tokio::time::sleep(std::time::Duration::from_millis(250)).await;
        answer = send(s, method, path, who, body.clone()).await;
    }
    match operator {
        // The lease lapsed (a short lease_timeout_s on a busy machine): take it again and
        // retry once, as a script would.
        Some(name) if answer.1["error"] == "lease_required" => {
            send(s, "POST", "/api/v1/lease", Who::Operator(name), None).await;
            send(s, method, path, Who::Operator(name), body).await
        }
        _ => answer,
    }
}

async fn send(
    s: &Server,
    method: &str,
    path: &str,
    who: Who,
    body: Option<String>,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(path);
    let mut operator = None;
    match who {
        Who::Viewer => {}
        Who::Operator(name) => {
            operator = Some(name);
            req = req
                .header("authorization", format!("Bearer {TOKEN}"))
                .header("x-microsteer-client", name);
            if let Some(id) = s.leases.lock().unwrap().get(name) {
                req = req.header("x-microsteer-lease", id);
            }
        }
        Who::WrongToken => req = req.header("authorization", "Bearer nope"),
    }
    let req = match body {
        Some(b) => req
            .header("content-type", "application/json")
            .body(Body::from(b)),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let res = app(s.state.clone()).oneshot(req).await.unwrap();
    let status = res.status();
    let bytes = axum::body::to_bytes(res.into_body(), 10 << 20)
        .await
        .unwrap();
    let value: Value = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
    if let (Some(name), "/api/v1/lease", true) = (operator, path, status.is_success()) {
        let mut leases = s.leases.lock().unwrap();
        match (method, value["lease_id"].as_str()) {
            ("POST", Some(id)) => {
                leases.insert(name, id.to_string());
            }
            ("DELETE", _) => {
                leases.remove(name);
            }
            _ => {}
        }
    }
    (status, value)
}

#[tokio::test(flavor = "multi_thread")]
async fn every_endpoint_is_routed_and_guarded_by_its_role() {
    let s = start(test_config()).await;
    let doc = document();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            let method = method.to_uppercase();
            let path = path
                .replace("{index}", "0")
                .replace("{id}", "1")
                .replace("{n}", "0.jpg");
            if path.ends_with("/ws") {
                continue; // an upgrade: tested with a WebSocket client below
            }
            if op["x-role"] == "viewer" {
                let (status, body) = call(&s, &method, &path, Who::Viewer, None).await;
                assert_ne!(body["error"], "not_found", "{method} {path} is not routed");
                if path.ends_with("/field")
                    || path.ends_with("/authority")
                    || path.ends_with("/fieldmap")
                {
                    assert_eq!(
                        status,
                        StatusCode::BAD_REQUEST,
                        "{method} {path} without a query"
                    );
                } else if path.contains("/runs/") {
                    // This server records no runs (no data directory): tests/runs.rs has them.
                    assert_eq!(
                        (status, body["error"].as_str()),
                        (StatusCode::SERVICE_UNAVAILABLE, Some("recording_off")),
                        "{method} {path}"
                    );
                } else if path.ends_with("/docs") || path.ends_with("/frame.jpg") {
                    assert!(
                        status.is_success() || status == StatusCode::SERVICE_UNAVAILABLE,
                        "{method} {path}: {status}"
                    );
                } else {
                    assert_eq!(status, StatusCode::OK, "{method} {path}: {body}");
                }
            } else {
                assert_eq!(op["x-role"], "operator", "{method} {path}");
                let body = op["requestBody"].is_object().then(|| json!({}));
                let (status, answer) = call(&s, &method, &path, Who::Viewer, body.clone()).await;
                assert_ne!(
                    answer["error"], "not_found",
                    "{method} {path} is not routed"
                );
                // Viewers are refused before anything else (or the body is refused unparsed).
                assert!(
                    status == StatusCode::UNAUTHORIZED || status == StatusCode::BAD_REQUEST,
                    "{method} {path} as a viewer: {status} {answer}"
                );
                let (status, _) = call(&s, &method, &path, Who::WrongToken, body).await;
                assert!(
                    status == StatusCode::FORBIDDEN || status == StatusCode::BAD_REQUEST,
                    "{method} {path} with a wrong token: {status}"
                );
            }
        }
    }
    // The spec lists them all, and an unknown path is a JSON 404.
    let (status, spec) = call(&s, "GET", "/api/v1/openapi.json", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(spec["paths"]["/api/v1/waypoints/{index}"]["put"].is_object());
    let (status, body) = call(&s, "GET", "/api/v1/nothing", Who::Viewer, None).await;
    assert_eq!(
        (status, body["error"].as_str()),
        (StatusCode::NOT_FOUND, Some("not_found"))
    );
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_input_is_refused_with_the_field_named_and_changes_nothing() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    let (_, before) = call(&s, "GET", "/api/v1/target", Who::Viewer, None).await;
    let cases: Vec<(&str, &str, String, StatusCode, &str)> = vec![
        (
            "PUT",
            "/api/v1/target",
            r#"{"x_um": "a", "y_um": 0}"#.into(),
            StatusCode::BAD_REQUEST,
            "x_um",
        ),
        (
            "PUT",
            "/api/v1/target",
            r#"{"x_um": 1}"#.into(),
            StatusCode::BAD_REQUEST,
            "y_um",
        ),
        (
            "PUT",
            "/api/v1/target",
            r#"{"x_um": NaN, "y_um": 0}"#.into(),
            StatusCode::BAD_REQUEST,
            "",
        ),
        (
            "PUT",
            "/api/v1/target",
            r#"{"x_um": 1e999, "y_um": 0}"#.into(),
            StatusCode::BAD_REQUEST,
            "",
        ),
        (
            "PUT",
            "/api/v1/target",
            r#"{"x_um": 9000, "y_um": 0}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "target",
        ),
        (
            "PUT",
            "/api/v1/target",
            r#"{"x_um": 1, "y_um": 0, "z_um": 3}"#.into(),
            StatusCode::BAD_REQUEST,
            "",
        ),
        (
            "PUT",
            "/api/v1/target",
            "not json".into(),
            StatusCode::BAD_REQUEST,
            "",
        ),
        (
            "POST",
            "/api/v1/obstacles",
            r#"{"x_um": 0, "y_um": 0, "radius_um": -5, "boundary_um": 10}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "obstacles",
        ),
        (
            "PUT",
            "/api/v1/mode",
            r#"{"mode": "warp"}"#.into(),
            StatusCode::BAD_REQUEST,
            "mode",
        ),
        (
            "PUT",
            "/api/v1/controller",
            r#"{"follower": {"speed_margin": 7}}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "follower.speed_margin",
        ),
        (
            "PUT",
            "/api/v1/controller",
            r#"{"follower": {"speed": 7}}"#.into(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "follower",
        ),
        (
            "PUT",
            "/api/v1/waypoints/7",
            r#"{"x_um": 0, "y_um": 0}"#.into(),
            StatusCode::NOT_FOUND,
            "",
        ),
        (
            "PUT",
            "/api/v1/mode",
            r#"{"mode": "hold"}"#.into(),
            StatusCode::CONFLICT,
            "",
        ),
    ];
    for (method, path, body, want, field) in cases {
        let (status, answer) = call_raw(&s, method, path, op(), Some(body.clone())).await;
        assert_eq!(status, want, "{method} {path} {body}: {answer}");
        assert!(
            answer["error"].is_string() && answer["message"].is_string(),
            "{answer}"
        );
        if !field.is_empty() {
            let f = answer["field"].as_str().unwrap_or("");
            assert!(
                f.contains(field),
                "{method} {path} {body}: field {f:?}, expected {field}"
            );
        }
    }
    // Too many waypoints and obstacles, and an oversize body.
    let many: Vec<Value> = (0..501)
        .map(|k| json!({"x_um": k as f64, "y_um": 0.0}))
        .collect();
    let (status, answer) = call(
        &s,
        "PUT",
        "/api/v1/waypoints",
        op(),
        Some(json!({"waypoints": many})),
    )
    .await;
    assert_eq!(
        (status, answer["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("waypoints"))
    );
    let obstacles: Vec<Value> = (0..40)
        .map(|k| json!({"x_um": k as f64 * 10.0, "y_um": 0, "radius_um": 5, "boundary_um": 5}))
        .collect();
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/obstacles",
        op(),
        Some(json!({"obstacles": obstacles})),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    let huge = format!(
        r#"{{"waypoints": [{}]}}"#,
        vec![r#"{"x_um": 1, "y_um": 1}"#; 5000].join(",")
    );
    let (status, _) = call_raw(&s, "PUT", "/api/v1/waypoints", op(), Some(huge)).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    // None of it changed anything.
    let (_, after) = call(&s, "GET", "/api/v1/target", Who::Viewer, None).await;
    assert_eq!(before, after);
    let t = s.handle.telemetry();
    assert!(t.waypoints_um.is_empty() && t.obstacles.is_empty() && t.faults.is_empty());
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn viewers_and_wrong_tokens_change_nothing() {
    let s = start(test_config()).await;
    let body = json!({"x_um": 100, "y_um": 100});
    let (status, _) = call(&s, "PUT", "/api/v1/target", Who::Viewer, Some(body.clone())).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/target",
        Who::WrongToken,
        Some(body.clone()),
    )
    .await;
    assert_eq!(status, StatusCode::FORBIDDEN);
    let (status, _) = call(&s, "POST", "/api/v1/estop", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let t = s.handle.telemetry();
    assert!(t.target_um.is_none() && t.revisions.target == 0 && t.faults.is_empty());
    // Viewers' denials are logged, not kept in the audit log (they cannot flood it).
    let (_, audit) = call(&s, "GET", "/api/v1/audit", Who::Operator("alice"), None).await;
    let denied = audit["entries"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["ok"] == false && e["role"] == "viewer")
        .count();
    assert_eq!(denied, 0, "{audit}");
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn one_operator_holds_the_lease_until_it_is_handed_over() {
    let s = start(test_config()).await;
    let target = json!({"x_um": 50, "y_um": 50});
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/target",
        Who::Operator("alice"),
        Some(target.clone()),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (_, lease) = call(&s, "GET", "/api/v1/lease", Who::Viewer, None).await;
    assert_eq!(lease["lease"]["holder"], "alice");
    // Bob, who could not take it, has no lease id: a missing credential.
    let (status, answer) = call(
        &s,
        "PUT",
        "/api/v1/target",
        Who::Operator("bob"),
        Some(target.clone()),
    )
    .await;
    assert_eq!(
        (status, answer["error"].as_str()),
        (StatusCode::UNAUTHORIZED, Some("lease_required"))
    );
    // With an id that is not alice's: the lease is held.
    s.leases
        .lock()
        .unwrap()
        .insert("bob", microsteer::api::auth::new_token());
    let (status, answer) = call(
        &s,
        "PUT",
        "/api/v1/target",
        Who::Operator("bob"),
        Some(target.clone()),
    )
    .await;
    assert_eq!(
        (status, answer["error"].as_str()),
        (StatusCode::CONFLICT, Some("lease_held"))
    );
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/lease",
        Who::Operator("bob"),
        Some(json!({})),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT);
    let (status, answer) = call(
        &s,
        "POST",
        "/api/v1/lease",
        Who::Operator("bob"),
        Some(json!({"take_over": true})),
    )
    .await;
    assert_eq!(
        (status, answer["taken_from"].as_str()),
        (StatusCode::OK, Some("alice"))
    );
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/target",
        Who::Operator("alice"),
        Some(target.clone()),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT);
    // Any operator may still stop the rig.
    let (status, _) = call(&s, "POST", "/api/v1/estop", Who::Operator("alice"), None).await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = call(&s, "DELETE", "/api/v1/lease", Who::Operator("bob"), None).await;
    assert_eq!(status, StatusCode::OK);
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn emergency_stop_latches_until_reset() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 400, "y_um": 0})),
    )
    .await;
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    wait_for(&s.handle, |t| t.currents_a.iter().any(|i| *i != 0.0)).await;
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/estop",
        op(),
        Some(json!({"reason": "test"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    // The command is applied before the next tick: zero at once.
    assert_eq!(s.sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    wait_for(&s.handle, |t| t.mode == microsteer::runtime::Mode::Idle).await;
    let (_, status_body) = call(&s, "GET", "/api/v1/status", Who::Viewer, None).await;
    assert_eq!(status_body["faults"][0]["kind"], "emergency_stop");
    assert!(status_body["faults"][0]["message"]
        .as_str()
        .unwrap()
        .contains("test"));
    assert_eq!(status_body["currents_a"], json!([0.0, 0.0, 0.0, 0.0]));
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "latched");
    let (status, _) = call(&s, "POST", "/api/v1/reset", op(), None).await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn watchdog_faults_from_the_twin_zero_the_coils() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": -300, "y_um": 200})),
    )
    .await;
    call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    // The camera stops delivering.
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/sim/faults",
        op(),
        Some(json!({"camera": "timeout"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    wait_for(&s.handle, |t| {
        t.faults
            .iter()
            .any(|f| f.kind == microsteer::runtime::FaultKind::CameraFailed)
    })
    .await;
    assert_eq!(s.sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    call(&s, "POST", "/api/v1/sim/faults", op(), Some(json!({}))).await;
    call(&s, "POST", "/api/v1/reset", op(), None).await;
    wait_for(&s.handle, |t| t.faults.is_empty() && t.estimate.is_some()).await;
    // The bead is lost while driving.
    call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    s.sim.place_bead(0, 4000.0, -4000.0);
    for k in 1..5 {
        // Keep the other beads out of the ROI too.
        s.sim.place_bead(k, -4000.0 + 300.0 * k as f64, 4000.0);
    }
    wait_for(&s.handle, |t| {
        t.faults
            .iter()
            .any(|f| f.kind == microsteer::runtime::FaultKind::TrackLost)
    })
    .await;
    assert_eq!(s.sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn shutdown_zeroes_the_coils() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 500, "y_um": 300})),
    )
    .await;
    call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    wait_for(&s.handle, |t| t.currents_a.iter().any(|i| *i != 0.0)).await;
    s.handle.shutdown().await;
    assert_eq!(s.sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    assert!(!s.handle.is_running());
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 0, "y_um": 0})),
    )
    .await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_silent_operator_loses_the_lease_and_the_rig_stops() {
    let mut c = test_config();
    c.server.lease_timeout_s = 0.5;
    let s = start(c).await;
    let op = || Who::Operator("alice");
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 300, "y_um": 300})),
    )
    .await;
    call(
        &s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    // No heartbeat: the lease lapses and the drive stops with a latched fault.
    wait_for(&s.handle, |t| {
        t.faults
            .iter()
            .any(|f| f.kind == microsteer::runtime::FaultKind::OperatorLost)
    })
    .await;
    assert_eq!(s.sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    let (_, lease) = call(&s, "GET", "/api/v1/lease", Who::Viewer, None).await;
    assert!(lease["lease"]["holder"].is_null());
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn authority_answers_the_largest_speed_every_5_degrees() {
    let s = start(test_config()).await;
    let (status, v) = call(
        &s,
        "GET",
        "/api/v1/authority?x_um=-900&y_um=-600",
        Who::Viewer,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["backend"], "cpu");
    let speeds = v["max_speed_um_s"].as_object().unwrap();
    assert_eq!(speeds.len(), 72);
    let config = test_config();
    let model = microsteer::config::force_model(&config).unwrap();
    let want = microsteer::authority::speeds_at(
        &model,
        nalgebra::Vector2::new(-900.0, -600.0),
        config.coils.max_current_a,
        72,
        &microsteer::authority::CpuAuthority,
    )
    .unwrap();
    for (k, w) in want.iter().enumerate() {
        let got = speeds[&(k * 5).to_string()].as_f64().unwrap();
        assert!((got - w).abs() <= 1e-9 * w, "{} deg: {got} vs {w}", k * 5);
    }
    let (status, v) = call(
        &s,
        "GET",
        "/api/v1/authority?x_um=9000&y_um=0",
        Who::Viewer,
        None,
    )
    .await;
    assert_eq!(
        (status, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("x_um"))
    );
    let (status, _) = call(&s, "GET", "/api/v1/authority?x_um=0", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    s.handle.shutdown().await;
}

/// `GET /authoritymap`: the force-authority map over the camera view, 32 x 24 cells. Each cell's
/// speeds are the point query's (`GET /authority` at the cell centre), every 72 / D-th direction,
/// and its slowest and fastest are those of all 72; the map is computed once and shared. A D
/// that does not divide 72 is refused by name.
#[tokio::test(flavor = "multi_thread")]
async fn authoritymap_gives_every_cells_speeds_and_its_slowest_direction() {
    let s = start(test_config()).await;
    let (status, v) = call(&s, "GET", "/api/v1/authoritymap", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::OK, "{v}");
    let (w, h) = (
        v["grid"]["width_cells"].as_u64().unwrap() as usize,
        v["grid"]["height_cells"].as_u64().unwrap() as usize,
    );
    assert_eq!((w, h, v["directions"].as_u64()), (32, 24, Some(24)));
    let f = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (slowest, fastest, speeds) = (f("slowest_um_s"), f("fastest_um_s"), f("speeds_um_s"));
    assert_eq!((slowest.len(), speeds.len()), (w * h, w * h * 24));
    let (x0, y0) = (
        v["grid"]["x_min_um"].as_f64().unwrap(),
        v["grid"]["y_min_um"].as_f64().unwrap(),
    );
    let (dx, dy) = (
        (v["grid"]["x_max_um"].as_f64().unwrap() - x0) / w as f64,
        (v["grid"]["y_max_um"].as_f64().unwrap() - y0) / h as f64,
    );
    // A corner cell, a middle one and one in between, against the point query.
    for (i, j) in [(0, 0), (16, 12), (5, 19)] {
        let (x, y) = (x0 + (i as f64 + 0.5) * dx, y0 + (j as f64 + 0.5) * dy);
        let (status, p) = call(
            &s,
            "GET",
            &format!("/api/v1/authority?x_um={x}&y_um={y}"),
            Who::Viewer,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{p}");
        let all: Vec<f64> = (0..72)
            .map(|k| p["max_speed_um_s"][(k * 5).to_string()].as_f64().unwrap())
            .collect();
        let cell = j * w + i;
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b;
        let min = all.iter().copied().fold(f64::INFINITY, f64::min);
        let max = all.iter().copied().fold(0.0, f64::max);
        assert!(
            close(slowest[cell], min) && close(fastest[cell], max),
            "cell ({i}, {j})"
        );
        for k in 0..24 {
            assert!(
                close(speeds[cell * 24 + k], all[k * 3]),
                "cell ({i}, {j}) at {} deg",
                k * 15
            );
        }
        assert!(min > 0.0 && min < max, "cell ({i}, {j}): {min}..{max} um/s");
    }
    // The authority varies over the view (issue 14: by tens of per cent).
    let lo = slowest.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = slowest.iter().copied().fold(0.0, f64::max);
    assert!(hi > 1.1 * lo, "slowest direction from {lo} to {hi} um/s");

    let (status, v72) = call(
        &s,
        "GET",
        "/api/v1/authoritymap?directions=72",
        Who::Viewer,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(v72["speeds_um_s"].as_array().unwrap().len(), w * h * 72);
    assert_eq!(
        v72["slowest_um_s"], v["slowest_um_s"],
        "the one map, shared"
    );
    for q in ["directions=7", "directions=0"] {
        let (status, e) = call(
            &s,
            "GET",
            &format!("/api/v1/authoritymap?{q}"),
            Who::Viewer,
            None,
        )
        .await;
        assert_eq!(
            (status, e["field"].as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some("directions")),
            "{q}: {e}"
        );
    }
    s.handle.shutdown().await;
}

/// `GET /fieldmap`: |B| and grad B^2 over the camera view. B is linear in the currents, so half
/// the current gives half |B| and a quarter of grad B^2 in every cell; the +x coil alone pulls
/// towards +x and its field grows towards it. Bad currents and grids are refused by name.
#[tokio::test(flavor = "multi_thread")]
async fn fieldmap_gives_b_and_grad_b2_over_the_view() {
    let s = start(test_config()).await;
    let get = |q: &'static str| call(&s, "GET", q, Who::Viewer, None);
    let (status, full) = get("/api/v1/fieldmap?currents=0.8,0,0,0&grid=9,7").await;
    assert_eq!(status, StatusCode::OK, "{full}");
    let (_, half) = get("/api/v1/fieldmap?currents=0.4,0,0,0&grid=9,7").await;
    assert_eq!(full["grid"]["width_cells"], 9);
    let (b, b2) = (
        full["b_mt"].as_array().unwrap(),
        half["b_mt"].as_array().unwrap(),
    );
    let (g, g2) = (
        full["grad_b2_mt2_per_mm"].as_array().unwrap(),
        half["grad_b2_mt2_per_mm"].as_array().unwrap(),
    );
    assert_eq!((b.len(), g.len()), (63, 63));
    for k in 0..63 {
        let (bf, bh) = (b[k].as_f64().unwrap(), b2[k].as_f64().unwrap());
        assert!(
            bf > 0.0 && (bh - 0.5 * bf).abs() <= 1e-9 * bf,
            "cell {k}: {bf} {bh}"
        );
        for axis in 0..2 {
            let (gf, gh) = (g[k][axis].as_f64().unwrap(), g2[k][axis].as_f64().unwrap());
            assert!(
                (gh - 0.25 * gf).abs() <= 1e-9 * gf.abs().max(1e-12),
                "cell {k}"
            );
        }
    }
    // The middle row (j = 3): |B| grows towards +x, and the pull at the centre is along +x.
    let row: Vec<f64> = (0..9).map(|i| b[3 * 9 + i].as_f64().unwrap()).collect();
    assert!(row.windows(2).all(|w| w[1] > w[0]), "{row:?}");
    let centre = &g[3 * 9 + 4];
    assert!(
        centre[0].as_f64().unwrap() > 10.0 * centre[1].as_f64().unwrap().abs(),
        "{centre}"
    );
    for (query, field) in [
        ("/api/v1/fieldmap?currents=0.9,0,0,0", "currents"),
        ("/api/v1/fieldmap?currents=0.1,0", "currents"),
        ("/api/v1/fieldmap?currents=a,b,c,d", "currents"),
        ("/api/v1/fieldmap?currents=0,0,0,0&grid=1000,10", "grid"),
        ("/api/v1/fieldmap?currents=0,0,0,0&grid=ten", "grid"),
    ] {
        let (status, v) = get(query).await;
        assert_eq!(
            (status, v["field"].as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some(field)),
            "{query}: {v}"
        );
    }
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn field_and_plan_answer_like_the_cli() {
    let s = start(test_config()).await;
    let (status, v) = call(
        &s,
        "GET",
        "/api/v1/field?x_um=0&y_um=0&currents=0.8,0,0,0",
        Who::Viewer,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert!(
        (v["velocity_um_s"][0].as_f64().unwrap() - 191.5).abs() < 1.0,
        "{v}"
    );
    let (status, v) = call(
        &s,
        "GET",
        "/api/v1/field?x_um=0&y_um=0&currents=0.9,0,0,0",
        Who::Viewer,
        None,
    )
    .await;
    assert_eq!(
        (status, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("currents"))
    );
    let op = || Who::Operator("alice");
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 700, "y_um": 300})),
    )
    .await;
    let b = s.handle.telemetry().estimate.unwrap();
    // An obstacle between the bead and the target.
    let mid = json!({"x_um": (b.x_um + 700.0) / 2.0, "y_um": (b.y_um + 300.0) / 2.0, "radius_um": 120, "boundary_um": 60});
    let (status, _) = call(&s, "POST", "/api/v1/obstacles", op(), Some(mid.clone())).await;
    assert_eq!(status, StatusCode::CREATED);
    let (status, plan) = call(
        &s,
        "POST",
        "/api/v1/plan",
        op(),
        Some(json!({"planner": "astar"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{plan}");
    let path = plan["path_um"].as_array().unwrap();
    assert!(path.len() >= 3, "goes round: {plan}");
    let (cx, cy) = (mid["x_um"].as_f64().unwrap(), mid["y_um"].as_f64().unwrap());
    for p in path {
        let d =
            ((p[0].as_f64().unwrap() - cx).powi(2) + (p[1].as_f64().unwrap() - cy).powi(2)).sqrt();
        assert!(d > 120.0, "waypoint inside the obstacle: {p}");
    }
    let (_, wps) = call(&s, "GET", "/api/v1/waypoints", Who::Viewer, None).await;
    assert_eq!(
        wps["waypoints"].as_array().unwrap().len(),
        path.len(),
        "A* replaced the waypoints"
    );
    let (status, plan) = call(
        &s,
        "POST",
        "/api/v1/plan",
        op(),
        Some(json!({"planner": "potential"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{plan}");
    assert!(plan["stuck"].is_boolean());
    s.handle.shutdown().await;
}

/// Issue 14 item 3: `POST plan {"objective": "time"}` runs A* on travel time at the speeds of
/// the force-authority map (computed on first use, off the loop) and says what the follower will
/// take, `predicted_time_s`; across the view it is quicker than the shortest path (simulated).
/// The objective is checked by name.
#[tokio::test(flavor = "multi_thread")]
async fn plan_with_the_time_objective_predicts_a_quicker_path() {
    // The plans are compared from one start: no drift carrying the bead away between them
    // (on a busy machine seconds pass between the calls).
    let mut config = test_config();
    config.sim.disturbances.drift_sigma_um_s = 0.0;
    let s = start(config).await;
    let op = || Who::Operator("alice");
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 900, "y_um": 600})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let plan = |objective: Option<&str>| {
        let mut body = json!({"planner": "astar"});
        if let Some(o) = objective {
            body["objective"] = json!(o);
        }
        call(&s, "POST", "/api/v1/plan", op(), Some(body))
    };
    // The test config computes no map at start (loop.speed_schedule off): no time to predict.
    let (status, shortest) = plan(None).await;
    assert_eq!(status, StatusCode::OK, "{shortest}");
    assert_eq!(shortest["objective"], "distance");
    assert!(shortest["predicted_time_s"].is_null(), "{shortest}");
    let (status, quick) = plan(Some("time")).await;
    assert_eq!(status, StatusCode::OK, "{quick}");
    assert_eq!(quick["objective"], "time");
    // Now the loop has the map: the distance plan predicts its time as well.
    let (status, shortest) = plan(Some("distance")).await;
    assert_eq!(status, StatusCode::OK, "{shortest}");
    let (t_short, t_quick) = (
        shortest["predicted_time_s"].as_f64().unwrap(),
        quick["predicted_time_s"].as_f64().unwrap(),
    );
    assert!(
        t_quick < t_short,
        "time {t_quick} s vs distance {t_short} s"
    );
    let (l_short, l_quick) = (
        shortest["length_um"].as_f64().unwrap(),
        quick["length_um"].as_f64().unwrap(),
    );
    assert!(l_short <= l_quick * (1.0 + 1e-9), "{l_short} vs {l_quick}");
    // predicted_time_s is the follower's time along the path at the schedule's speeds.
    let map = s.state.authority_maps.get(&s.state.config).await.unwrap();
    let model = microsteer::planning::TimeModel {
        field: map,
        cruise_um_s: s.state.config.control.follower.cruise_um_s,
        margin: s.state.config.control.follower.speed_margin,
    };
    let points: Vec<nalgebra::Vector2<f64>> = quick["path_um"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| nalgebra::Vector2::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect();
    let want = model.polyline_time_s(&points);
    assert!((t_quick - want).abs() <= 1e-9 * want, "{t_quick} vs {want}");
    // Refused by name, nothing changed: an unknown objective, and time for a planner other
    // than A*.
    let before = s.handle.telemetry().waypoints_um.clone();
    let (status, v) = plan(Some("fastest")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{v}");
    assert_eq!(v["field"], "objective", "{v}");
    let (status, v) = call(
        &s,
        "POST",
        "/api/v1/plan",
        op(),
        Some(json!({"planner": "combined", "objective": "time"})),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(v["field"], "objective", "{v}");
    assert_eq!(s.handle.telemetry().waypoints_um.clone(), before);
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_websocket_client_sees_frames_and_telemetry_and_steers_the_bead() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;

    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message;
    let mut request = format!("ws://{addr}/api/v1/ws")
        .into_client_request()
        .unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("microsteer.v1, bearer.{TOKEN}").parse().unwrap(),
    );
    let (mut ws, response) = tokio_tungstenite::connect_async(request).await.unwrap();
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        "microsteer.v1"
    );
    let hello: Value = match ws.next().await.unwrap().unwrap() {
        Message::Text(t) => serde_json::from_str(&t).unwrap(),
        other => panic!("hello first, got {other:?}"),
    };
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["role"], "operator");
    assert_eq!(hello["rig"]["camera"]["width_px"], 1024);

    let (mut frames, mut telemetry) = (0, 0);
    let target = (350.0, -250.0);
    ws.send(Message::Text(json!({"type": "command", "id": 1, "action": "set_target", "body": {"x_um": target.0, "y_um": target.1}}).to_string().into())).await.unwrap();
    ws.send(Message::Text(
        json!({"type": "command", "id": 2, "action": "set_mode", "body": {"mode": "hold"}})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let mut replies = 0;
    let deadline = tokio::time::Instant::now() + DEADLINE;
    let mut reached = false;
    // Until every outcome is seen: the loop runs on a virtual clock, so the bead may arrive
    // before many frames have been streamed (those go out at `stream_fps` of wall time).
    while tokio::time::Instant::now() < deadline
        && !(reached && replies == 2 && frames > 5 && telemetry > 5)
    {
        let Ok(Some(Ok(msg))) = tokio::time::timeout(Duration::from_secs(2), ws.next()).await
        else {
            continue;
        };
        match msg {
            Message::Binary(b) => {
                assert_eq!(b[0], 1, "opcode");
                assert_eq!(u32::from_le_bytes([b[1], b[2], b[3], b[4]]), 1, "channel");
                assert_eq!(&b[13..15], &[0xFF, 0xD8], "JPEG");
                frames += 1;
            }
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                match v["type"].as_str() {
                    Some("telemetry") => {
                        telemetry += 1;
                        if let Some(truth) = v["truth"].as_array() {
                            let (x, y) = (
                                truth[0]["x_um"].as_f64().unwrap(),
                                truth[0]["y_um"].as_f64().unwrap(),
                            );
                            // The truth, not the estimate: the twin's camera is uncalibrated
                            // here, so allow for its small offset and scale error.
                            reached |=
                                ((x - target.0).powi(2) + (y - target.1).powi(2)).sqrt() < 25.0;
                        }
                    }
                    Some("reply") => {
                        assert_eq!(v["ok"], true, "{v}");
                        replies += 1;
                    }
                    _ => {}
                }
                ws.send(Message::Text(
                    json!({"type": "heartbeat"}).to_string().into(),
                ))
                .await
                .unwrap();
            }
            _ => {}
        }
    }
    assert_eq!(replies, 2);
    assert!(
        frames > 5 && telemetry > 5,
        "frames {frames}, telemetry {telemetry}"
    );
    assert!(
        reached,
        "the bead reached the target set over the WebSocket"
    );

    // A viewer's command is refused with a reply, not obeyed.
    let (mut viewer, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws"))
        .await
        .unwrap();
    viewer.next().await.unwrap().unwrap();
    viewer
        .send(Message::Text(
            json!({"type": "command", "id": 9, "action": "estop"})
                .to_string()
                .into(),
        ))
        .await
        .unwrap();
    let mut refused = false;
    let deadline = tokio::time::Instant::now() + DEADLINE;
    while tokio::time::Instant::now() < deadline {
        if let Ok(Some(Ok(Message::Text(t)))) =
            tokio::time::timeout(Duration::from_secs(2), viewer.next()).await
        {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "reply" {
                assert_eq!(v["ok"], false);
                assert_eq!(v["error"]["error"], "unauthorized");
                refused = true;
                break;
            }
        }
    }
    assert!(refused);
    assert!(s.handle.telemetry().faults.is_empty());
    // A wrong token is refused at the upgrade.
    let mut bad = format!("ws://{addr}/api/v1/ws")
        .into_client_request()
        .unwrap();
    bad.headers_mut().insert(
        "sec-websocket-protocol",
        "microsteer.v1, bearer.wrong".parse().unwrap(),
    );
    assert!(tokio_tungstenite::connect_async(bad).await.is_err());
    s.handle.shutdown().await;
}

/// The session over an in-memory duplex: the WebSocket logic without a network.
#[tokio::test(flavor = "multi_thread")]
async fn the_session_runs_over_any_sink_and_stream() {
    use axum::extract::ws::Message;
    use futures::channel::mpsc;
    use std::pin::Pin;
    use std::task::{Context, Poll};

    struct Duplex {
        to_client: mpsc::UnboundedSender<Message>,
        from_client: mpsc::UnboundedReceiver<Result<Message, axum::Error>>,
    }
    impl futures_util::Sink<Message> for Duplex {
        type Error = mpsc::SendError;
        fn poll_ready(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Pin::new(&mut self.get_mut().to_client).poll_ready(cx)
        }
        fn start_send(self: Pin<&mut Self>, item: Message) -> Result<(), Self::Error> {
            Pin::new(&mut self.get_mut().to_client).start_send(item)
        }
        fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Pin::new(&mut self.get_mut().to_client).poll_flush(cx)
        }
        fn poll_close(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Pin::new(&mut self.get_mut().to_client).poll_close(cx)
        }
    }
    impl futures_util::Stream for Duplex {
        type Item = Result<Message, axum::Error>;
        fn poll_next(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
            Pin::new(&mut self.get_mut().from_client).poll_next(cx)
        }
    }

    let s = start(test_config()).await;
    let (to_client, mut client_rx) = mpsc::unbounded();
    let (client_tx, from_client) = mpsc::unbounded();
    let actor = microsteer::api::auth::Actor {
        role: microsteer::api::auth::Role::Operator,
        client: "duplex".into(),
        lease_id: None,
        takes_free_lease: true,
        peer: microsteer::api::client_key::ClientKey::InProcess,
    };
    let task = tokio::spawn(microsteer::api::ws::session(
        Duplex {
            to_client,
            from_client,
        },
        s.state.clone(),
        actor,
    ));
    let first = client_rx.next().await.unwrap();
    let Message::Text(hello) = first else {
        panic!("hello first")
    };
    assert!(hello.as_str().contains("\"hello\""));
    client_tx
        .unbounded_send(Ok(Message::Text(json!({"type": "command", "id": "x", "action": "set_target", "body": {"x_um": 10, "y_um": 20}}).to_string().into())))
        .unwrap();
    client_tx
        .unbounded_send(Ok(Message::Text("garbage".into())))
        .unwrap();
    let (mut ok_reply, mut bad_reply) = (false, false);
    while !(ok_reply && bad_reply) {
        if let Message::Text(t) = client_rx.next().await.unwrap() {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["type"] == "reply" {
                if v["id"] == "x" {
                    assert_eq!(v["ok"], true);
                    ok_reply = true;
                } else {
                    assert_eq!(v["error"]["error"], "bad_request");
                    bad_reply = true;
                }
            }
        }
    }
    // The command over the duplex reached the loop.
    assert_eq!(s.handle.telemetry().target_um, Some([10.0, 20.0]));
    // Regression (issue 14): a slow command blocked the whole session. A time plan waits for
    // the force-authority map (seconds, computed on first use); the session ran it inline, read
    // nothing meanwhile, and the browser's heartbeats went unread until its lease lapsed, nor
    // could that session's e-stop get through. Now commands run beside the session, in order:
    // the heartbeat's clock reply and the e-stop are answered first, and the plan, then the
    // command queued behind it, in their order.
    let send = |v: Value| {
        client_tx
            .unbounded_send(Ok(Message::Text(v.to_string().into())))
            .unwrap()
    };
    send(
        json!({"type": "command", "id": "slow", "action": "plan", "body": {"planner": "astar", "objective": "time"}}),
    );
    send(
        json!({"type": "command", "id": "after", "action": "set_target", "body": {"x_um": 30, "y_um": 40}}),
    );
    send(json!({"type": "heartbeat", "client_time_ms": 1234.0}));
    send(json!({"type": "command", "id": "stop", "action": "estop"}));
    let mut order = Vec::new();
    while order.len() < 4 {
        if let Message::Text(t) = client_rx.next().await.unwrap() {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["type"] == "reply" {
                if v["id"] == "slow" && v["error"]["error"] == "busy" {
                    // The map it waits for took longer than a request waits (a busy
                    // machine): answered busy after that wait, still the slow one.
                } else {
                    assert_eq!(v["ok"], true, "{v}");
                }
                if v["id"] == "slow" && v["ok"] == true {
                    assert_eq!(v["result"]["objective"], "time", "{v}");
                }
                order.push(v["id"].as_str().unwrap().to_string());
            } else if v["type"] == "clock" {
                order.push("clock".into());
            }
        }
    }
    let at = |k: &str| order.iter().position(|o| o == k).unwrap();
    assert!(
        at("clock") < at("slow") && at("stop") < at("slow"),
        "{order:?}"
    );
    assert!(at("slow") < at("after"), "{order:?}");
    assert_eq!(s.handle.telemetry().target_um, Some([30.0, 40.0]));
    client_tx.unbounded_send(Ok(Message::Close(None))).unwrap();
    task.await.unwrap();
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn hold_stops_the_bead_where_it_is_and_keeps_the_target() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    let (status, _) = call(&s, "POST", "/api/v1/hold", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 300, "y_um": 200})),
    )
    .await;
    let (status, _) = call(&s, "POST", "/api/v1/hold", op(), None).await;
    assert_eq!(status, StatusCode::OK);
    let here = s.handle.telemetry().estimate.unwrap();
    wait_for(&s.handle, |t| t.setpoint_um.is_some()).await;
    let t = s.handle.telemetry();
    assert_eq!(t.mode, microsteer::runtime::Mode::Hold);
    assert_eq!(t.target_um, Some([300.0, 200.0]), "the target stays");
    let p = t.setpoint_um.unwrap();
    let off = ((p[0] - here.x_um).powi(2) + (p[1] - here.y_um).powi(2)).sqrt();
    assert!(off < 5.0, "holds where the bead was, {off} um away");
    // Latched faults refuse it, like any mode that drives.
    call(&s, "POST", "/api/v1/estop", op(), None).await;
    let (status, _) = call(&s, "POST", "/api/v1/hold", op(), None).await;
    assert_eq!(status, StatusCode::CONFLICT);
    s.handle.shutdown().await;
}

/// Go is decided by the loop from what it has, not by the page from the telemetry it last saw:
/// the dashboard's Go right after a preset (before the preset came back in telemetry) asked to
/// hold a target that was never set, and was refused (CI, the field-overlay browser test).
#[tokio::test(flavor = "multi_thread")]
async fn go_follows_the_waypoints_else_holds_the_target() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    let (status, body) = call(&s, "POST", "/api/v1/go", op(), None).await;
    assert_eq!(status, StatusCode::CONFLICT);
    assert!(
        body["message"]
            .as_str()
            .is_some_and(|m| m.contains("set a target or add waypoints")),
        "{body}"
    );
    assert_eq!(s.handle.telemetry().mode, microsteer::runtime::Mode::Idle);
    call(
        &s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 300, "y_um": 200})),
    )
    .await;
    let (status, _) = call(&s, "POST", "/api/v1/go", op(), None).await;
    assert_eq!(status, StatusCode::OK);
    wait_for(&s.handle, |t| t.mode == microsteer::runtime::Mode::Hold).await;
    // A preset and Go back to back: Go follows the preset, with the target still set.
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        op(),
        Some(json!({"name": "circle", "size_um": 400})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = call(&s, "POST", "/api/v1/go", op(), None).await;
    assert_eq!(status, StatusCode::OK);
    wait_for(&s.handle, |t| t.mode == microsteer::runtime::Mode::Follow).await;
    assert_eq!(s.handle.telemetry().target_um, Some([300.0, 200.0]));
    s.handle.shutdown().await;
}

/// The speed schedule (issue 14 item 4): with `loop.speed_schedule`, the loop gets the shared
/// force-authority map once it is computed and, following a path, caps the cruise speed on
/// each segment at the margin times the slowest speed along it — `authority::speed_schedule`
/// for that map and path, shown in telemetry as `speed_cap_um_s`. The bead's speed over
/// ground stays under the caps (simulated).
#[tokio::test(flavor = "multi_thread")]
async fn following_a_path_the_cruise_speed_is_capped_by_the_authority_map() {
    let mut config = test_config();
    config.control_loop.speed_schedule = true;
    // The test drives in long stretches without a command: on a busy machine they pass the
    // 60 s lease (wall clock), and the dead-man would stop the run.
    config.server.lease_timeout_s = 600.0;
    let s = start(config.clone()).await;
    let op = || Who::Operator("alice");
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        op(),
        Some(json!({"name": "square", "size_um": 600})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, body) = call(&s, "POST", "/api/v1/go", op(), None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let map = s.state.authority_maps.get(&s.state.config).await.unwrap();
    let t = s.handle.telemetry();
    let path = microsteer::control::Path::new(
        t.waypoints_um
            .iter()
            .map(|p| nalgebra::Vector2::new(p[0], p[1]))
            .collect(),
        t.waypoints_closed,
    );
    let caps = microsteer::authority::speed_schedule(
        &map,
        &path,
        config.control.follower.speed_margin,
        25.0,
    );
    assert_eq!(caps.len(), path.segment_count());
    assert!(caps.iter().all(|c| c.is_finite() && *c > 0.0), "{caps:?}");
    wait_for(&s.handle, |t| t.speed_cap_um_s.is_some()).await;
    // Two laps' worth of segments: every cap shown is the schedule's for its segment.
    let mut seen = std::collections::BTreeSet::new();
    let mut speeds = Vec::new();
    let mut ticks = s.handle.subscribe_telemetry();
    let deadline = tokio::time::Instant::now() + crate::support::DEADLINE;
    while seen.len() < caps.len() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "segments seen: {seen:?}"
        );
        ticks.changed().await.unwrap();
        let t = ticks.borrow_and_update().clone();
        let (Some(k), Some(cap)) = (t.segment, t.speed_cap_um_s) else {
            continue;
        };
        // Scaled by the identified force gain (issue 26), as the telemetry says.
        let scale = t.identification.map_or(1.0, |i| i.speed_scale);
        let want = caps[k % caps.len()] * scale;
        assert!(
            (cap - want).abs() <= 1e-9 * want,
            "segment {k}: {cap} vs {want}"
        );
        seen.insert(k % caps.len());
        if let Some(e) = &t.estimate {
            speeds.push((e.vx_um_s.hypot(e.vy_um_s), want));
        }
    }
    // Over ground, the estimate's speed: its median under the cap (with 5 % for the estimate's
    // noise and the drift the follower cancels).
    let mut over: Vec<f64> = speeds.iter().map(|(v, c)| v / c).collect();
    over.sort_by(f64::total_cmp);
    let median = over[over.len() / 2];
    assert!(median <= 1.05, "median speed / cap = {median}");
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn obstacles_in_telemetry_carry_their_base_and_motion() {
    let s = start(test_config()).await;
    let motion = json!({"sinusoidal": {"amplitude_x_um": 50.0, "amplitude_y_um": 0.0,
        "period_s": 4.0, "phase_rad": 0.0}});
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/obstacles",
        Who::Operator("alice"),
        Some(
            json!({"x_um": 100, "y_um": -50, "radius_um": 80, "boundary_um": 40,
            "motion": motion}),
        ),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED);
    let (_, body) = call(&s, "GET", "/api/v1/status", Who::Viewer, None).await;
    let o = &body["obstacles"][0];
    assert_eq!(
        (o["base_x_um"].as_f64(), o["base_y_um"].as_f64()),
        (Some(100.0), Some(-50.0))
    );
    assert_eq!(o["motion"], motion);
    assert_eq!(o["moving"], true);
    s.handle.shutdown().await;
}

/// Patches of different controller fields sent at once all land: the loop merges each into the
/// controller in use, one at a time (a merge into a snapshot read beside the loop lost all but
/// the last of a burst, each writing back the fields the others had just changed).
#[tokio::test(flavor = "multi_thread")]
async fn concurrent_controller_patches_of_different_fields_all_land() {
    let s = start(test_config()).await;
    // (section, key, a value in its range per round, none of them the default)
    let fields = [
        ("follower", "cruise_um_s", [4100.0, 4200.0, 4300.0]),
        ("follower", "speed_margin", [0.91, 0.92, 0.93]),
        ("follower", "cross_gain_per_s", [11.0, 12.0, 13.0]),
        ("follower", "cross_ki_per_s2", [21.0, 22.0, 23.0]),
        ("pi", "kp_per_s", [31.0, 32.0, 33.0]),
        ("pi", "ki_per_s2", [0.06, 0.07, 0.08]),
        ("pi", "switch_radius_um", [24.0, 25.0, 26.0]),
        ("pi", "saturation_um_s", [191.0, 192.0, 193.0]),
    ];
    for round in 0..3 {
        let patches = fields.iter().map(|(section, key, values)| {
            call(
                &s,
                "PUT",
                "/api/v1/controller",
                Who::Operator("alice"),
                Some(json!({ *section: { *key: values[round] } })),
            )
        });
        for (status, answer) in futures_util::future::join_all(patches).await {
            assert_eq!(status, StatusCode::OK, "{answer}");
        }
        let (_, now) = call(&s, "GET", "/api/v1/controller", Who::Viewer, None).await;
        for (section, key, values) in &fields {
            assert_eq!(
                now[section][key].as_f64(),
                Some(values[round]),
                "round {round}: {section}.{key} was lost: {now}"
            );
        }
    }
    s.handle.shutdown().await;
}

/// Issue 26, item 2 over REST: `POST /identify {"what": "timing"}` starts the timing
/// identification on the loop, its progress and result come in the telemetry, the result is
/// saved beside the calibration (here its own file) and read by the next start; `field` is
/// refused by name (the loop does not run it yet); a bad `what` names the field.
#[tokio::test(flavor = "multi_thread")]
async fn identify_timing_runs_on_the_loop_saves_it_and_the_next_start_reads_it() {
    let mut config = test_config();
    let file = std::env::temp_dir().join(format!(
        "microsteer-api-identify-{}.timing.toml",
        std::process::id()
    ));
    let _ = std::fs::remove_file(&file);
    config.identification.timing_file = file.to_string_lossy().into_owned();
    let s = start(config.clone()).await;
    let op = || Who::Operator("alice");
    let (status, v) = call(
        &s,
        "POST",
        "/api/v1/identify",
        Who::Viewer,
        Some(json!({"what": "timing"})),
    )
    .await;
    assert_eq!(status, StatusCode::UNAUTHORIZED, "{v}");
    // A value it does not know (`field` too: the loop does not run the field calibration yet)
    // is refused by name.
    for what in ["gain", "field"] {
        let (status, v) = call(
            &s,
            "POST",
            "/api/v1/identify",
            op(),
            Some(json!({ "what": what })),
        )
        .await;
        assert!(status.is_client_error(), "{what}: {status} {v}");
        assert_eq!(v["field"], "what", "{what}: {v}");
    }
    let (status, v) = call(
        &s,
        "POST",
        "/api/v1/identify",
        op(),
        Some(json!({"what": "timing"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["what"], "timing", "{v}");
    wait_for(&s.handle, |t| {
        t.timing_identification
            .as_ref()
            .is_some_and(|i| i.state != "running")
    })
    .await;
    let info = s.handle.telemetry().timing_identification.clone().unwrap();
    assert_eq!(info.state, "done", "{info:?}");
    let delay = info.delay_s.unwrap();
    // The default twin acts at once (no `sim.timing`): the delay found is the input lag's
    // few milliseconds at most.
    assert!((0.0..0.01).contains(&delay), "{info:?}");
    assert_eq!(s.handle.telemetry().calibration_status.timing, "identified");
    let deadline = tokio::time::Instant::now() + DEADLINE;
    while !file.exists() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no timing file saved"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let saved = microsteer::config::timing_file::load(&file).unwrap();
    assert_eq!(saved.actuation_delay_s, delay);
    assert_eq!(saved.rate_hz, config.control_loop.rate_hz);
    s.handle.shutdown().await;
    // The next start at this rate uses it.
    let s = start(config).await;
    let t = s.handle.telemetry();
    assert_eq!(t.calibration_status.timing, "identified");
    assert_eq!(t.identification.unwrap().delay_s, delay);
    s.handle.shutdown().await;
    let _ = std::fs::remove_file(&file);
}
