//! The safety chain against the real server (issue 11): the e-stop acts through the safety gate
//! (not the loop's queue) whatever its body, and with the loop blocked on a stalled camera.

use axum::http::StatusCode;
use futures_util::{SinkExt, StreamExt};
use microsteer::runtime::{FaultKind, Mode};
use serde_json::{json, Value};

use crate::api::{call, call_raw, start, test_config, wait_for, Server, Who, TOKEN};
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

#[tokio::test(flavor = "multi_thread")]
async fn the_estop_zeroes_the_coils_while_the_camera_is_stalled() {
    let s = start(test_config()).await;
    drive(&s).await;
    let (status, body) = call(
        &s,
        "POST",
        "/api/v1/sim/faults",
        Who::Operator("alice"),
        Some(json!({"camera_stall_ms": 120_000})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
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
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let router = microsteer::api::app(s.state.clone());
    tokio::spawn(async move { axum::serve(listener, router).await });
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message;
    let mut request = format!("ws://{addr}/api/v1/ws")
        .into_client_request()
        .unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("microsteer.v1, bearer.{TOKEN}").parse().unwrap(),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(request).await.unwrap();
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
