//! The safety chain against the real server (issue 11): the e-stop acts through the safety gate
//! (not the loop's queue) whatever its body, and with the loop blocked on a stalled camera.

use axum::http::StatusCode;
use futures_util::{SinkExt, StreamExt};
use microsteer::runtime::{FaultKind, Mode};
use serde_json::{json, Value};

use crate::api::{
    call, call_raw, listen, open_ws, start, test_config, wait_for, Server, Who, TOKEN,
};
use crate::support::DEADLINE;

/// Drive the bead (hold at a far target) until the coils carry current.
async fn drive(s: &Server) {
    let op = || Who::Operator("alice");
    let (status, body) = call(s, "POST", "/api/v1/reset", op(), None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    call(
        s,
        "PUT",
        "/api/v1/target",
        op(),
        Some(json!({"x_um": 400, "y_um": -300})),
    )
    .await;
    let (status, body) = call(
        s,
        "PUT",
        "/api/v1/mode",
        op(),
        Some(json!({"mode": "hold"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    wait_for(&s.handle, |t| t.currents_a.iter().any(|i| *i != 0.0)).await;
}

fn commanded(s: &Server) -> f64 {
    s.sim.with_world(|w| w.commanded_currents()).max_abs()
}

fn assert_stopped(s: &Server, what: &str, status: StatusCode, body: &Value) {
    assert_eq!(status, StatusCode::OK, "{what}: {body}");
    assert_eq!(body["stopped"], true, "{what}: {body}");
    assert_eq!(body["coils_zero"], true, "{what}: {body}");
    assert!(body["latency_ms"].as_f64().is_some(), "{what}: {body}");
    assert_eq!(
        commanded(s),
        0.0,
        "{what}: the coils are zero when it answers"
    );
}

/// Make the twin's camera hang for `ms` (the loop's next read waits for it).
async fn stall_camera(s: &Server, ms: u64) {
    let (status, body) = call(
        s,
        "POST",
        "/api/v1/sim/faults",
        Who::Operator("alice"),
        Some(json!({"camera_stall_ms": ms})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
}

/// The refusal's message names `words`.
fn assert_says(body: &Value, words: &str) {
    assert!(
        body["message"].as_str().is_some_and(|m| m.contains(words)),
        "the message should name {words:?}: {body}"
    );
}

/// A WebSocket upgrade the server must refuse: its status and JSON body (null when the refusal
/// came without one).
async fn ws_refusal(
    request: impl tokio_tungstenite::tungstenite::client::IntoClientRequest + Unpin,
) -> (StatusCode, Value) {
    match tokio_tungstenite::connect_async(request).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
            let body = response
                .body()
                .as_deref()
                .map_or(Value::Null, |b| serde_json::from_slice(b).unwrap());
            (response.status(), body)
        }
        Ok(_) => panic!("the server let the socket in"),
        Err(e) => panic!("{e}"),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn the_estop_zeroes_the_coils_while_the_camera_is_stalled() {
    let s = start(test_config()).await;
    drive(&s).await;
    stall_camera(&s, 120_000).await;
    // A body that is not JSON at all still stops.
    let (status, body) = call_raw(
        &s,
        "POST",
        "/api/v1/estop",
        Who::Operator("bob"),
        Some("stop".into()),
    )
    .await;
    assert_stopped(&s, "e-stop during the stall", status, &body);
    assert!(
        s.sim.camera_stalled(),
        "the e-stop acted before the stall ended (it did not wait for the loop)"
    );
    // End the stall (from the twin's side: the loop thread is the one that is stuck). The loop
    // then latches the stop; nothing it writes gets through until reset.
    s.sim.set_faults(Default::default());
    wait_for(&s.handle, |t| {
        t.faults.iter().any(|f| f.kind == FaultKind::EmergencyStop) && t.mode == Mode::Idle
    })
    .await;
    assert_eq!(commanded(&s), 0.0);
    s.handle.shutdown().await;
}

/// A camera that hangs must not hold the coils on (it used to block the tick for the camera's
/// own 2 s timeout, longer than the firmware's 1 s watchdog, and the twin's stall forever): past
/// `loop.frame_deadline_ms` the loop zeroes the coils and latches a camera fault, and it goes on
/// ticking through the stall.
#[tokio::test(flavor = "multi_thread")]
async fn a_stalled_camera_zeroes_the_coils_by_its_deadline_and_the_loop_keeps_ticking() {
    let mut config = test_config();
    config.control_loop.frame_deadline_ms = 300;
    let s = start(config).await;
    drive(&s).await;
    stall_camera(&s, 600_000).await;
    wait_for(&s.handle, |t| {
        t.faults.iter().any(|f| f.kind == FaultKind::CameraFailed)
    })
    .await;
    let t = s.handle.telemetry();
    assert!(
        s.sim.camera_stalled(),
        "caught while the camera still hangs"
    );
    assert_eq!(t.mode, Mode::Idle);
    let fault = t
        .faults
        .iter()
        .find(|f| f.kind == FaultKind::CameraFailed)
        .unwrap();
    assert!(
        fault.message.contains("frame_deadline_ms"),
        "the fault names the deadline: {}",
        fault.message
    );
    assert_eq!(commanded(&s), 0.0, "the coils are zero");
    // The loop still ticks (it answers commands and publishes telemetry) through the stall.
    let tick = t.tick;
    wait_for(&s.handle, |t| t.tick > tick + 3).await;
    assert!(s.sim.camera_stalled());
    // Driving is refused until reset; after the stall and a reset the loop tracks again.
    let (status, _) = call(
        &s,
        "PUT",
        "/api/v1/mode",
        Who::Operator("alice"),
        Some(json!({"mode": "hold"})),
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT);
    // The stall ends: frames come again (the fault stays latched until reset), then a reset
    // and the loop drives again.
    let seq = s.handle.telemetry().frame.seq;
    s.sim.set_faults(Default::default());
    wait_for(&s.handle, |t| t.frame.seq > seq + 2).await;
    assert!(s
        .handle
        .telemetry()
        .faults
        .iter()
        .any(|f| f.kind == FaultKind::CameraFailed));
    drive(&s).await;
    s.handle.shutdown().await;
}

/// `GET /costmap` is anonymous: it used to be computed on the loop thread, one map per request,
/// so a crowd of viewers could load the loop. Now 200 at once cost one map, built off the loop,
/// and an e-stop in the middle of the flood still stops.
#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_viewers_on_the_cost_map_builds_one_map_and_the_estop_still_acts() {
    let s = start(test_config()).await;
    let (status, body) = call(
        &s,
        "POST",
        "/api/v1/obstacles",
        Who::Operator("alice"),
        Some(json!({"x_um": 150, "y_um": 100, "radius_um": 80, "boundary_um": 60})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    drive(&s).await;
    let built = s.state.cost_maps.built();
    let tick = s.handle.telemetry().tick;
    let flood = futures::future::join_all(
        (0..200).map(|_| call(&s, "GET", "/api/v1/costmap", Who::Viewer, None)),
    );
    let estop = call_raw(
        &s,
        "POST",
        "/api/v1/estop",
        Who::Operator("bob"),
        Some("{}".into()),
    );
    let (answers, (status, body)) = tokio::join!(flood, estop);
    assert_stopped(&s, "e-stop during the flood", status, &body);
    let first = &answers[0].1;
    assert!(
        first["weights"]
            .as_array()
            .is_some_and(|w| w.contains(&json!(-1))),
        "the map shows the obstacle: {first}"
    );
    for (status, map) in &answers {
        assert_eq!(*status, StatusCode::OK);
        assert_eq!(map, first, "every viewer sees the same map");
    }
    assert_eq!(s.state.cost_maps.built() - built, 1, "one map for the 200");
    wait_for(&s.handle, |t| t.tick > tick + 3).await;
    s.handle.shutdown().await;
}

/// A request used to wait for the loop for as long as the loop took, and a command the loop
/// reached late was carried out late. Now it is refused with 503 after
/// `server.command_timeout_s` and dropped, except a stop, which is still carried out.
#[tokio::test(flavor = "multi_thread")]
async fn a_command_the_loop_cannot_answer_in_time_is_refused_with_503_and_dropped() {
    let mut config = test_config();
    // The loop blocks on the stalled camera (a deadline longer than the test).
    config.control_loop.frame_deadline_ms = 60_000;
    // Long enough for a loop that answers (a busy machine), short for one that is blocked.
    config.server.command_timeout_s = 2.0;
    let s = start(config).await;
    drive(&s).await;
    let target = s.handle.telemetry().target_um;
    stall_camera(&s, 600_000).await;
    // The loop may take an edit or two before its next tick reaches the camera.
    let mut target = target;
    let mut body = Value::Null;
    for k in 0..100 {
        let x = -100.0 - f64::from(k);
        let (status, answer) = call(
            &s,
            "PUT",
            "/api/v1/target",
            Who::Operator("alice"),
            Some(json!({"x_um": x, "y_um": 100})),
        )
        .await;
        if status == StatusCode::SERVICE_UNAVAILABLE {
            eprintln!("refused after {k} edits");
            body = answer;
            break;
        }
        assert_eq!(status, StatusCode::OK, "{answer}");
        target = Some([x, 100.0]);
    }
    assert_says(&body, "server.command_timeout_s");
    let (status, body) = call(
        &s,
        "PUT",
        "/api/v1/mode",
        Who::Operator("alice"),
        Some(json!({"mode": "idle"})),
    )
    .await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
    assert_says(&body, "a stop is still carried out");
    assert!(
        s.sim.camera_stalled(),
        "both refused while the loop was blocked"
    );
    // The loop comes back: the stop is carried out, the target edit is not.
    s.sim.set_faults(Default::default());
    wait_for(&s.handle, |t| t.mode == Mode::Idle).await;
    let tick = s.handle.telemetry().tick;
    wait_for(&s.handle, |t| t.tick > tick + 3).await;
    assert_eq!(
        s.handle.telemetry().target_um,
        target,
        "the late edit was dropped"
    );
    s.handle.shutdown().await;
}

/// One client could fill the loop's command queue (64 deep) ahead of every other: its commands
/// are now limited to `server.command_rate_per_s` (bursts of twice that), the e-stop never.
#[tokio::test(flavor = "multi_thread")]
async fn one_client_flooding_commands_is_rate_limited_and_its_estop_is_not() {
    let mut config = test_config();
    config.server.command_rate_per_s = 5.0;
    let s = start(config).await;
    let alice = || Who::Operator("alice");
    // Take the lease, then send the 60 at once through one router (building a router per
    // request, as `call` does, would spread them over seconds on a busy machine).
    let (status, _) = call(&s, "POST", "/api/v1/lease", alice(), None).await;
    assert_eq!(status, StatusCode::OK);
    let lease = s.leases.lock().unwrap().get("alice").cloned().unwrap();
    let router = microsteer::api::app(s.state.clone());
    let answers = futures::future::join_all((0..60).map(|k| {
        use tower::ServiceExt;
        let req = axum::http::Request::builder()
            .method("PUT")
            .uri("/api/v1/target")
            .header("authorization", format!("Bearer {TOKEN}"))
            .header("x-microsteer-client", "alice")
            .header("x-microsteer-lease", lease.clone())
            .header("content-type", "application/json")
            .body(axum::body::Body::from(
                json!({"x_um": k, "y_um": 0}).to_string(),
            ))
            .unwrap();
        let router = router.clone();
        async move {
            let res = router.oneshot(req).await.unwrap();
            let status = res.status();
            let bytes = axum::body::to_bytes(res.into_body(), 1 << 20)
                .await
                .unwrap();
            (
                status,
                serde_json::from_slice::<Value>(&bytes).unwrap_or(Value::Null),
            )
        }
    }))
    .await;
    let limited: Vec<&Value> = answers
        .iter()
        .filter(|(status, _)| *status == StatusCode::TOO_MANY_REQUESTS)
        .map(|(_, body)| body)
        .collect();
    // Ten pass at once (two seconds' worth), a few more as the bucket refills.
    assert!(limited.len() >= 30, "{} of 60 limited", limited.len());
    assert!(answers.iter().any(|(status, _)| *status == StatusCode::OK));
    assert_eq!(limited[0]["error"], "rate_limited");
    assert_says(limited[0], "server.command_rate_per_s");
    let (status, body) = call_raw(&s, "POST", "/api/v1/estop", alice(), None).await;
    assert_stopped(&s, "e-stop from the flooding client", status, &body);
    // Another client has a bucket of its own (refused here for the lease, not the rate).
    let (status, body) = call(
        &s,
        "PUT",
        "/api/v1/target",
        Who::Operator("bob"),
        Some(json!({"x_um": 1, "y_um": 1})),
    )
    .await;
    assert_ne!(status, StatusCode::TOO_MANY_REQUESTS, "{body}");
    s.handle.shutdown().await;
}

/// Nothing capped the WebSocket sessions: one machine opening sockets in a loop could take
/// every session the server carries. Now each address has `server.max_ws_sessions_per_address`.
#[tokio::test(flavor = "multi_thread")]
async fn websocket_sessions_are_capped_per_address_and_a_closed_one_frees_its_place() {
    let mut config = test_config();
    config.server.max_ws_sessions_per_address = 3;
    let s = start(config).await;
    let addr = listen(&s).await;
    let url = format!("ws://{addr}/api/v1/ws");
    let mut open = Vec::new();
    for _ in 0..3 {
        open.push(open_ws(addr, false).await);
    }
    // A fourth from the same address is refused.
    let (status, body) = ws_refusal(url.as_str()).await;
    assert_eq!(status, StatusCode::TOO_MANY_REQUESTS);
    assert_eq!(body["error"], "too_many_sessions", "{body}");
    assert_says(&body, "server.max_ws_sessions_per_address");
    assert_eq!(s.state.session_caps.open(), 3);
    // One closes: its place is free again.
    let mut closing = open.pop().unwrap();
    closing.close(None).await.unwrap();
    while closing.next().await.is_some() {}
    let deadline = tokio::time::Instant::now() + DEADLINE;
    while s.state.session_caps.open() != 2 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the closed session did not free its place"
        );
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    let (_ws, _) = tokio_tungstenite::connect_async(url.as_str())
        .await
        .unwrap();
    s.handle.shutdown().await;
}

/// Nothing capped TCP connections either: one more than `server.max_connections_per_address`
/// from one address is answered 429 (JSON) and closed before HTTP reads it.
#[tokio::test(flavor = "multi_thread")]
async fn tcp_connections_are_capped_per_address() {
    let mut config = test_config();
    config.server.max_connections_per_address = 2;
    let s = start(config).await;
    let addr = listen(&s).await;
    let _first = open_ws(addr, false).await;
    let second = open_ws(addr, false).await;
    let url = format!("ws://{addr}/api/v1/ws");
    // A third from the same address is refused.
    let (status, body) = ws_refusal(url.as_str()).await;
    assert_eq!(status, StatusCode::TOO_MANY_REQUESTS);
    if !body.is_null() {
        assert_eq!(body["error"], "too_many_connections", "{body}");
    }
    // Closing one frees its place.
    drop(second);
    let deadline = tokio::time::Instant::now() + DEADLINE;
    loop {
        match tokio_tungstenite::connect_async(url.as_str()).await {
            Ok(_) => break,
            Err(e) => assert!(
                tokio::time::Instant::now() < deadline,
                "the closed connection's place did not come free: {e}"
            ),
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    s.handle.shutdown().await;
}

/// Wrong tokens could be tried as fast as the network allows. After
/// `server.max_failed_auth_per_min` of them from one address, its requests with a wrong token
/// are refused with 429 for the rest of the minute; the right token still passes (issue 24:
/// guesses from the operator's own machine must not lock the operator out), and viewers are not
/// held back.
#[tokio::test(flavor = "multi_thread")]
async fn wrong_tokens_are_limited_per_address_and_viewers_still_watch() {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut config = test_config();
    config.server.max_failed_auth_per_min = 4;
    let s = start(config).await;
    let addr = listen(&s).await;
    let with_token = |token: &str| {
        let mut request = format!("ws://{addr}/api/v1/ws")
            .into_client_request()
            .unwrap();
        request.headers_mut().insert(
            "sec-websocket-protocol",
            format!("microsteer.v1, bearer.{token}").parse().unwrap(),
        );
        request
    };
    for _ in 0..4 {
        let (status, _) = ws_refusal(with_token("wrong-token-guess-0000")).await;
        assert_eq!(status, StatusCode::FORBIDDEN);
    }
    let (status, body) = ws_refusal(with_token("wrong-token-guess-0001")).await;
    assert_eq!(status, StatusCode::TOO_MANY_REQUESTS, "{body}");
    assert_eq!(body["error"], "too_many_failed_auth");
    assert_says(&body, "server.max_failed_auth_per_min");
    // The right token is let in all the same, and so is a viewer from the same address.
    let (_op, _) = tokio_tungstenite::connect_async(with_token(TOKEN))
        .await
        .expect("the right token passes");
    let _viewer = open_ws(addr, false).await;
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn every_authenticated_estop_stops_whatever_its_body() {
    let s = start(test_config()).await;
    for (what, body) in [
        ("no body", None),
        ("a word", Some("stop".to_string())),
        (
            "unknown fields",
            Some(r#"{"reason":"x","now":1}"#.to_string()),
        ),
        ("a reason", Some(r#"{"reason":"test"}"#.to_string())),
        ("null", Some("null".to_string())),
    ] {
        drive(&s).await;
        let (status, answer) =
            call_raw(&s, "POST", "/api/v1/estop", Who::Operator("bob"), body).await;
        assert_stopped(&s, what, status, &answer);
    }
    // The scheme is case-insensitive.
    drive(&s).await;
    let req = axum::http::Request::builder()
        .method("POST")
        .uri("/api/v1/estop")
        .header("authorization", format!("bearer {TOKEN}"))
        .body(axum::body::Body::empty())
        .unwrap();
    use tower::ServiceExt;
    let res = microsteer::api::app(s.state.clone())
        .oneshot(req)
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::OK, "lower-case bearer");
    assert_eq!(commanded(&s), 0.0);
    // Viewers may not (server.viewer_estop is false by default), and nothing changes.
    drive(&s).await;
    let (status, _) = call(&s, "POST", "/api/v1/estop", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert!(commanded(&s) > 0.0);
    let (_, audit) = call(&s, "GET", "/api/v1/audit", Who::Operator("alice"), None).await;
    let stops = audit["entries"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["action"] == "estop" && e["ok"] == true)
        .count();
    assert_eq!(stops, 6, "{audit}");
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_websocket_estop_with_a_null_body_stops() {
    let s = start(test_config()).await;
    let addr = crate::api::listen(&s).await;
    use tokio_tungstenite::tungstenite::Message;
    let mut ws = crate::api::open_ws(addr, true).await;
    drive(&s).await;
    ws.send(Message::Text(
        json!({"type": "command", "id": "stop", "action": "estop", "body": null})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let deadline = tokio::time::Instant::now() + DEADLINE;
    let reply = loop {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no reply to the e-stop"
        );
        if let Some(Ok(Message::Text(t))) = ws.next().await {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "reply" && v["id"] == "stop" {
                break v;
            }
        }
    };
    assert_eq!(reply["ok"], true, "{reply}");
    assert_stopped(&s, "WebSocket, body null", StatusCode::OK, &reply["result"]);
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_spoofed_keep_alive_does_not_hold_the_lease() {
    let mut c = test_config();
    c.server.lease_timeout_s = 3.0;
    let s = start(c).await;
    drive(&s).await;
    // The holder goes silent; an anonymous client sends its name once in a while, and another
    // operator (with the token but not the lease id) reads the status too.
    let state = s.state.clone();
    let spoofer = tokio::spawn(async move {
        loop {
            for auth in [None, Some(format!("Bearer {TOKEN}"))] {
                let mut req = axum::http::Request::builder()
                    .uri("/api/v1/status")
                    .header("x-microsteer-client", "alice");
                if let Some(a) = auth {
                    req = req.header("authorization", a);
                }
                let req = req.body(axum::body::Body::empty()).unwrap();
                use tower::ServiceExt;
                let _ = microsteer::api::app(state.clone()).oneshot(req).await;
            }
            // The attacker's pace, not a wait for anything.
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
    });
    wait_for(&s.handle, |t| {
        t.faults.iter().any(|f| f.kind == FaultKind::OperatorLost)
    })
    .await;
    spoofer.abort();
    assert_eq!(commanded(&s), 0.0);
    let (_, lease) = call(&s, "GET", "/api/v1/lease", Who::Viewer, None).await;
    assert!(lease["lease"]["holder"].is_null(), "{lease}");
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn commands_need_the_lease_id_and_releasing_while_driving_stops() {
    let s = start(test_config()).await;
    drive(&s).await;
    // The token and the holder's name without the lease id are refused.
    let req = axum::http::Request::builder()
        .method("PUT")
        .uri("/api/v1/mode")
        .header("authorization", format!("Bearer {TOKEN}"))
        .header("x-microsteer-client", "alice")
        .header("content-type", "application/json")
        .body(axum::body::Body::from(r#"{"mode":"idle"}"#))
        .unwrap();
    use tower::ServiceExt;
    let res = microsteer::api::app(s.state.clone())
        .oneshot(req)
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::CONFLICT);
    assert!(
        commanded(&s) > 0.0,
        "still driving: the refused command changed nothing"
    );
    // Releasing while driving leaves the rig safe before it answers.
    let (status, body) = call(&s, "DELETE", "/api/v1/lease", Who::Operator("alice"), None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["stopped"], true, "{body}");
    assert_eq!(s.handle.telemetry().mode, Mode::Idle);
    assert_eq!(commanded(&s), 0.0);
    let (_, audit) = call(&s, "GET", "/api/v1/audit", Who::Operator("alice"), None).await;
    assert!(
        audit["entries"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["action"] == "lease_release" && e["ok"] == true),
        "{audit}"
    );
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_crashed_loop_zeroes_the_coils_and_status_says_so() {
    let s = start(test_config()).await;
    drive(&s).await;
    let mut events = s.handle.subscribe_events();
    s.sim.set_faults(microsteer::rig::sim::SimFaults {
        coils_panic: true,
        ..Default::default()
    });
    let deadline = tokio::time::Instant::now() + DEADLINE;
    let crashed = loop {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no loop_crashed event"
        );
        if let Ok(Ok(microsteer::runtime::Event::LoopCrashed {
            message,
            coils_zero,
        })) = tokio::time::timeout(std::time::Duration::from_secs(1), events.recv()).await
        {
            assert!(coils_zero);
            break message;
        }
    };
    assert!(crashed.contains("panicked"), "{crashed}");
    assert_eq!(commanded(&s), 0.0);
    let (status, body) = call(&s, "GET", "/api/v1/status", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{body}");
    assert_eq!(body["error"], "loop_crashed", "{body}");
    // The e-stop still answers (through the gate), and nothing hangs.
    let (status, body) = call(&s, "POST", "/api/v1/estop", Who::Operator("alice"), None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    s.handle.shutdown().await;
}

/// The real `microsteer serve` on the twin, for the exit paths.
mod process {
    use std::io::{BufRead, BufReader, Read, Write};
    use std::net::TcpStream;
    use std::process::{Child, Command, Stdio};
    use std::sync::{Arc, Mutex};

    use serde_json::{json, Value};

    use crate::support::wait_until;

    const TOKEN: &str = "process-test-token";

    pub struct Served {
        pub child: Child,
        pub addr: String,
        pub stderr: Arc<Mutex<String>>,
        _dir: tempfile::TempDir,
    }

    pub fn serve() -> Served {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("serve.toml");
        std::fs::write(
            &config,
            format!(
                "[loop]\noverrun_limit = 10000\n[server]\nlease_timeout_s = 60.0\n[calibration]\nfile = {:?}\n",
                dir.path().join("calibration.toml")
            ),
        )
        .unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_microsteer"))
            .args([
                "--config",
                config.to_str().unwrap(),
                "serve",
                "--bind",
                "127.0.0.1:0",
            ])
            .args(["--operator-token", TOKEN])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("run microsteer serve");
        let stderr = Arc::new(Mutex::new(String::new()));
        let mut err = child.stderr.take().unwrap();
        let sink = stderr.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = err.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut addr = None;
        let mut line = String::new();
        while addr.is_none() {
            line.clear();
            assert!(
                out.read_line(&mut line).unwrap() > 0,
                "serve ended early: {}",
                stderr.lock().unwrap()
            );
            if let Some(rest) = line.split("dashboard (viewers):").nth(1) {
                let url = rest
                    .trim()
                    .trim_start_matches("http://")
                    .trim_end_matches('/');
                addr = Some(url.to_string());
            }
        }
        std::thread::spawn(move || for _ in out.lines() {});
        let served = Served {
            child,
            addr: addr.unwrap(),
            stderr,
            _dir: dir,
        };
        wait_until("the server to track the bead", || {
            let (code, body) = served.http("GET", "/api/v1/status", None, None);
            (code == 200 && !body["estimate"].is_null()).then_some(())
        });
        served
    }

    impl Served {
        /// One HTTP/1.1 request (Connection: close); the status and the JSON body.
        pub fn http(
            &self,
            method: &str,
            path: &str,
            lease: Option<&str>,
            body: Option<Value>,
        ) -> (u16, Value) {
            let Ok(mut s) = TcpStream::connect(&self.addr) else {
                return (0, Value::Null);
            };
            let body = body.map(|b| b.to_string()).unwrap_or_default();
            let mut req = format!(
                "{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n",
                self.addr,
                body.len()
            );
            if let Some(l) = lease {
                req.push_str(&format!("X-Microsteer-Lease: {l}\r\n"));
            }
            req.push_str("\r\n");
            req.push_str(&body);
            if s.write_all(req.as_bytes()).is_err() {
                return (0, Value::Null);
            }
            let mut text = String::new();
            let _ = s.read_to_string(&mut text);
            let code = text
                .split_whitespace()
                .nth(1)
                .and_then(|c| c.parse().ok())
                .unwrap_or(0);
            let json = text
                .split("\r\n\r\n")
                .nth(1)
                .and_then(|b| serde_json::from_str(b).ok())
                .unwrap_or(Value::Null);
            (code, json)
        }

        /// Take the lease and hold the bead at a far target until the coils carry current.
        pub fn drive(&self) -> String {
            let (code, lease) = self.http("POST", "/api/v1/lease", None, None);
            assert_eq!(code, 200, "{lease}");
            let id = lease["lease_id"].as_str().unwrap().to_string();
            let target = json!({"x_um": 400, "y_um": -300});
            assert_eq!(
                self.http("PUT", "/api/v1/target", Some(&id), Some(target))
                    .0,
                200
            );
            let mode = json!({"mode": "hold"});
            assert_eq!(
                self.http("PUT", "/api/v1/mode", Some(&id), Some(mode)).0,
                200
            );
            wait_until("the coils to carry current", || {
                let (_, s) = self.http("GET", "/api/v1/status", None, None);
                let on = s["currents_a"]
                    .as_array()
                    .is_some_and(|a| a.iter().any(|i| i.as_f64() != Some(0.0)));
                on.then_some(())
            });
            id
        }

        /// Wait for the process to end; its exit status.
        pub fn wait_exit(&mut self) -> std::process::ExitStatus {
            let child = &mut self.child;
            wait_until("the server to exit", || child.try_wait().unwrap())
        }

        pub fn log(&self) -> String {
            self.stderr.lock().unwrap().clone()
        }
    }

    impl Drop for Served {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    #[test]
    fn sigterm_zeroes_the_coils_first_and_exits_despite_a_slow_client() {
        let mut s = serve();
        s.drive();
        // A client that never finishes its request.
        let mut slow = TcpStream::connect(&s.addr).unwrap();
        slow.write_all(b"GET /api/v1/status HTTP/1.1\r\nHost: x\r\n")
            .unwrap();
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(s.child.id() as i32, libc::SIGTERM) }, 0);
        let status = s.wait_exit();
        let log = s.log();
        assert!(status.success(), "{status:?}: {log}");
        let zeroed = log.find("SIGTERM: coils zeroed (confirmed").expect(&log);
        // Zeroed before HTTP drained (or gave up on the slow client).
        let drained = log.find("HTTP did not drain").unwrap_or(log.len());
        assert!(zeroed < drained, "{log}");
        drop(slow);
    }

    #[test]
    fn a_loop_panic_ends_the_process_with_a_failure() {
        let mut s = serve();
        let lease = s.drive();
        let (code, body) = s.http(
            "POST",
            "/api/v1/sim/faults",
            Some(&lease),
            Some(json!({"coils": "panic"})),
        );
        assert_eq!(code, 200, "{body}");
        let status = s.wait_exit();
        let log = s.log();
        assert!(!status.success(), "{log}");
        assert!(log.contains("the control loop crashed"), "{log}");
    }
}

async fn raw(s: &Server, req: axum::http::Request<axum::body::Body>) -> (StatusCode, Value) {
    use tower::ServiceExt;
    let res = microsteer::api::app(s.state.clone())
        .oneshot(req)
        .await
        .unwrap();
    let status = res.status();
    let bytes = axum::body::to_bytes(res.into_body(), 1 << 20)
        .await
        .unwrap();
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

#[tokio::test(flavor = "multi_thread")]
async fn foreign_hosts_and_origins_are_refused_and_every_4xx_is_json() {
    let s = start(test_config()).await;
    let get = |host: &str, origin: Option<&str>| {
        let mut r = axum::http::Request::builder()
            .uri("/api/v1/status")
            .header("host", host);
        if let Some(o) = origin {
            r = r.header("origin", o);
        }
        r.body(axum::body::Body::empty()).unwrap()
    };
    // DNS rebinding: a page on evil.example whose name now points here.
    let (status, body) = raw(&s, get("evil.example:8080", None)).await;
    assert_eq!(
        (status, body["error"].as_str()),
        (StatusCode::FORBIDDEN, Some("host_refused"))
    );
    for ok in ["127.0.0.1:8080", "localhost:8080", "[::1]:8080"] {
        assert_eq!(raw(&s, get(ok, None)).await.0, StatusCode::OK, "{ok}");
    }
    // Another site's page, same host: refused; the server's own origin: fine.
    let (status, body) = raw(&s, get("127.0.0.1:8080", Some("http://evil.example"))).await;
    assert_eq!(
        (status, body["error"].as_str()),
        (StatusCode::FORBIDDEN, Some("origin_refused"))
    );
    let (status, _) = raw(&s, get("127.0.0.1:8080", Some("http://127.0.0.1:8080"))).await;
    assert_eq!(status, StatusCode::OK);
    // Path-index errors and wrong methods answer JSON too.
    let (status, body) = call(
        &s,
        "DELETE",
        "/api/v1/waypoints/abc",
        Who::Operator("alice"),
        None,
    )
    .await;
    assert_eq!(
        (status, body["field"].as_str()),
        (StatusCode::BAD_REQUEST, Some("index")),
        "{body}"
    );
    let (status, body) = call(&s, "PATCH", "/api/v1/target", Who::Operator("alice"), None).await;
    assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(body["error"], "method_not_allowed", "{body}");
    // From a client without a token, anything that changes is refused before it is looked at.
    let (status, body) = call(&s, "PATCH", "/api/v1/target", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(body["error"], "unauthorized", "{body}");
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn obstacles_are_bounded_by_the_reservoir_and_the_waypoint_cap_holds_under_concurrency() {
    let mut c = test_config();
    c.server.max_waypoints = 5;
    let s = start(c).await;
    let (status, body) = call(
        &s,
        "POST",
        "/api/v1/obstacles",
        Who::Operator("alice"),
        Some(json!({"x_um": 0, "y_um": 0, "radius_um": 1e308, "boundary_um": 1e308})),
    )
    .await;
    assert!(status.is_client_error(), "{status} {body}");
    assert_eq!(body["field"], "obstacles[0].radius_um", "{body}");
    let (_, obstacles) = call(&s, "GET", "/api/v1/obstacles", Who::Viewer, None).await;
    assert_eq!(obstacles["obstacles"], json!([]));
    // Twenty additions at once, five allowed.
    call(
        &s,
        "DELETE",
        "/api/v1/waypoints",
        Who::Operator("alice"),
        None,
    )
    .await;
    let adds = (0..20).map(|k| {
        call(
            &s,
            "POST",
            "/api/v1/waypoints",
            Who::Operator("alice"),
            Some(json!({"x_um": 10 * k, "y_um": 0})),
        )
    });
    let answers = futures_util::future::join_all(adds).await;
    let created = answers
        .iter()
        .filter(|(st, _)| *st == StatusCode::CREATED)
        .count();
    let (_, w) = call(&s, "GET", "/api/v1/waypoints", Who::Viewer, None).await;
    assert_eq!(w["waypoints"].as_array().unwrap().len(), 5, "{w}");
    assert_eq!(created, 5);
    // Viewers' refused attempts do not fill the audit log.
    let (_, before) = call(&s, "GET", "/api/v1/audit", Who::Operator("alice"), None).await;
    for _ in 0..50 {
        call(
            &s,
            "PUT",
            "/api/v1/target",
            Who::Viewer,
            Some(json!({"x_um": 0, "y_um": 0})),
        )
        .await;
    }
    let (_, after) = call(&s, "GET", "/api/v1/audit", Who::Operator("alice"), None).await;
    let added =
        after["entries"].as_array().unwrap().len() - before["entries"].as_array().unwrap().len();
    assert_eq!(added, 0, "{after}");
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_websocket_message_over_the_cap_is_closed_with_1009() {
    let s = start(test_config()).await;
    let addr = crate::api::listen(&s).await;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message;
    // A foreign page's socket is refused before the upgrade.
    let mut foreign = format!("ws://{addr}/api/v1/ws")
        .into_client_request()
        .unwrap();
    foreign
        .headers_mut()
        .insert("origin", "http://evil.example".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(foreign).await.is_err());
    let mut ws = crate::api::open_ws(addr, false).await;
    let big = "x".repeat(2 << 20);
    let _ = ws.send(Message::Text(big.into())).await;
    let deadline = tokio::time::Instant::now() + DEADLINE;
    let code = loop {
        assert!(tokio::time::Instant::now() < deadline, "not closed");
        match ws.next().await {
            Some(Ok(Message::Close(Some(frame)))) => break u16::from(frame.code),
            Some(Ok(_)) => continue,
            other => panic!("closed without a close frame: {other:?}"),
        }
    };
    assert_eq!(code, 1009);
    s.handle.shutdown().await;
}
