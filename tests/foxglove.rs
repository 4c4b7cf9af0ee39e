//! Foxglove live (issue 29 item 3): a client speaking the Foxglove WebSocket protocol
//! (`foxglove.websocket.v1`, tokio-tungstenite here) gets `serverInfo` and the channels with the
//! recordings' schemas, subscribes, and decodes what comes: a camera frame (JPEG through
//! OpenCV, at the viewers' size, showing the bead where the tracker sees it), ticks that match
//! their schema, the scene on change, the loop's events. Clients that flood or stop reading slow
//! neither the loop nor a stop. The rig is the twin (simulated) on a virtual clock.

use std::collections::HashMap;

use futures_util::{SinkExt, StreamExt};
use microsteer::api::foxglove_live;
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

use super::api::{call, start, test_config, wait_for, Server, Who, Ws};
use crate::support::DEADLINE;

/// Serve Foxglove live for `s` on a free loopback port; the stop sender keeps it running.
async fn serve_foxglove(s: &Server) -> (std::net::SocketAddr, tokio::sync::watch::Sender<bool>) {
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let addr = foxglove_live::start("127.0.0.1:0", s.state.clone(), stopped)
        .await
        .unwrap();
    (addr, stop)
}

async fn connect(addr: std::net::SocketAddr) -> Ws {
    let mut request = format!("ws://{addr}/").into_client_request().unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        foxglove_live::SUBPROTOCOL.parse().unwrap(),
    );
    let (ws, response) = tokio_tungstenite::connect_async(request).await.unwrap();
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        foxglove_live::SUBPROTOCOL,
        "the server selects the subprotocol"
    );
    ws
}

/// The next message, or a failure after the deadline (a broken run only).
async fn next(ws: &mut Ws) -> Message {
    tokio::time::timeout(DEADLINE, ws.next())
        .await
        .expect("a message within the deadline")
        .expect("the socket open")
        .unwrap()
}

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        if let Message::Text(t) = next(ws).await {
            return serde_json::from_str(&t).unwrap();
        }
    }
}

/// A Message Data: (subscription id, receive time [ns], payload).
fn message_data(m: &Message) -> Option<(u32, u64, &[u8])> {
    let Message::Binary(b) = m else { return None };
    assert_eq!(b[0], 0x01, "opcode Message Data");
    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
    let time = u64::from_le_bytes(b[5..13].try_into().unwrap());
    Some((sub, time, &b[13..]))
}

/// The schemas a real recording holds, by topic: (schema name, encoding, data).
fn recorded_schemas() -> HashMap<String, (String, String, String)> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("1.mcap");
    let f = microsteer::recording::mcap_file::RunFile::create(&path, Default::default()).unwrap();
    f.finish().unwrap();
    let buf = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
    summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("a schema");
            (
                c.topic.clone(),
                (
                    s.name.clone(),
                    s.encoding.clone(),
                    String::from_utf8(s.data.to_vec()).unwrap(),
                ),
            )
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_foxglove_client_subscribes_and_decodes_what_the_recordings_hold() {
    let s = start(test_config()).await;
    let (addr, _stop) = serve_foxglove(&s).await;
    let mut ws = connect(addr).await;
    let info = next_json(&mut ws).await;
    assert_eq!(info["op"], "serverInfo");
    assert_eq!(
        info["capabilities"],
        json!([]),
        "read only: no capabilities"
    );
    let advertise = next_json(&mut ws).await;
    assert_eq!(advertise["op"], "advertise");
    // Every channel with the schema a recording writes for its topic.
    let recorded = recorded_schemas();
    let mut channels = HashMap::new();
    for c in advertise["channels"].as_array().unwrap() {
        let topic = c["topic"].as_str().unwrap().to_string();
        let (name, encoding, data) = &recorded[&topic];
        assert_eq!(c["schemaName"], *name, "{topic}");
        assert_eq!(c["schemaEncoding"], *encoding, "{topic}");
        assert_eq!(c["schema"], *data, "{topic}");
        assert_eq!(c["encoding"], "json");
        channels.insert(topic, (c["id"].as_u64().unwrap(), c["schema"].clone()));
    }
    let mut topics: Vec<&str> = channels.keys().map(String::as_str).collect();
    topics.sort();
    assert_eq!(topics, ["/camera", "/events", "/scene", "/tick"]);

    // Subscribe to all four, ids of our choosing.
    let ids: HashMap<u32, &str> = [
        (10, "/camera"),
        (11, "/tick"),
        (12, "/events"),
        (13, "/scene"),
    ]
    .into_iter()
    .collect();
    let subscriptions: Vec<Value> = ids
        .iter()
        .map(|(id, topic)| json!({"id": id, "channelId": channels[*topic].0}))
        .collect();
    ws.send(Message::Text(
        json!({"op": "subscribe", "subscriptions": subscriptions})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();

    let tick_schema: Value = serde_json::from_str(channels["/tick"].1.as_str().unwrap()).unwrap();
    let tick_validator = jsonschema::validator_for(&tick_schema).unwrap();
    let (mut frame_seen, mut ticks, mut scenes, mut changed_event) = (false, 0, Vec::new(), false);
    let mut edited = false;
    let deadline = tokio::time::Instant::now() + DEADLINE;
    while !(frame_seen && ticks >= 3 && scenes.len() >= 2 && changed_event) {
        assert!(
            tokio::time::Instant::now() < deadline,
            "frame {frame_seen}, ticks {ticks}, scenes {}, event {changed_event}",
            scenes.len()
        );
        let m = next(&mut ws).await;
        if let Message::Text(t) = &m {
            panic!("a status where none was due: {t}");
        }
        let Some((sub, time_ns, payload)) = message_data(&m) else {
            continue;
        };
        let v: Value = serde_json::from_slice(payload).unwrap();
        match ids[&sub] {
            "/camera" if !frame_seen => {
                assert_eq!(
                    (v["format"].as_str(), v["frame_id"].as_str()),
                    (Some("jpeg"), Some("camera"))
                );
                let stamp = v["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000
                    + v["timestamp"]["nsec"].as_u64().unwrap();
                assert_eq!(stamp, time_ns, "the image's stamp is its receive time");
                let jpeg = microsteer::recording::mcap_file::jpeg_of(payload).expect("base64 JPEG");
                let image = opencv::imgcodecs::imdecode(
                    &Vector::<u8>::from_slice(&jpeg),
                    opencv::imgcodecs::IMREAD_GRAYSCALE,
                )
                .unwrap();
                // The viewers' size (server.viewer_frame_scale = 0.5 of 1024 x 768).
                assert_eq!((image.cols(), image.rows()), (512, 384));
                // The bead is in the picture where the tracker sees it: its dark body
                // (contrast 0.55 on the twin) inside a window around the tracked position.
                let t = s.handle.telemetry();
                let (u, v) = (
                    (t.tracking.x_px.unwrap() / 2.0) as i32,
                    (t.tracking.y_px.unwrap() / 2.0) as i32,
                );
                let window = opencv::core::Rect::new(u - 15, v - 15, 31, 31);
                let roi = Mat::roi(&image, window).unwrap();
                let mut darkest = 0.0;
                opencv::core::min_max_loc(
                    &roi,
                    Some(&mut darkest),
                    None,
                    None,
                    None,
                    &opencv::core::no_array(),
                )
                .unwrap();
                let mean = opencv::core::mean(&image, &opencv::core::no_array()).unwrap()[0];
                assert!(
                    darkest < 0.75 * mean,
                    "the bead's body at ({u}, {v}): darkest {darkest}, image mean {mean}"
                );
                frame_seen = true;
            }
            "/tick" => {
                let errors: Vec<String> = tick_validator
                    .iter_errors(&v)
                    .map(|e| e.to_string())
                    .collect();
                assert!(
                    errors.is_empty(),
                    "a tick matches its schema: {errors:?}\n{v}"
                );
                ticks += 1;
            }
            "/scene" => {
                scenes.push(v);
                if !edited {
                    // The scene came at once; change it, and it comes again (and the loop's
                    // `changed` event with it).
                    edited = true;
                    let (status, _) = call(
                        &s,
                        "PUT",
                        "/api/v1/waypoints",
                        Who::Operator("alice"),
                        Some(json!({"waypoints": [{"x_um": 10, "y_um": 20}, {"x_um": 110, "y_um": 20}]})),
                    )
                    .await;
                    assert_eq!(status, 200);
                }
            }
            "/events" => {
                changed_event |= v["event"] == "changed" && v["resource"] == "waypoints";
            }
            _ => {}
        }
    }
    assert_eq!(scenes[0]["waypoints_um"], json!([]));
    assert_eq!(
        scenes.last().unwrap()["waypoints_um"],
        json!([[10.0, 20.0], [110.0, 20.0]])
    );

    // Unsubscribed, the camera stops; a request the server does not serve gets a status.
    ws.send(Message::Text(
        json!({"op": "unsubscribe", "subscriptionIds": [10, 11, 12, 13]})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    ws.send(Message::Text(
        json!({"op": "getParameters", "parameterNames": []})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let status = loop {
        if let Message::Text(t) = next(&mut ws).await {
            break serde_json::from_str::<Value>(&t).unwrap();
        }
    };
    assert_eq!(status["op"], "status");
    assert!(
        status["message"].as_str().unwrap().contains("read only"),
        "{status}"
    );
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn clients_that_flood_or_stop_reading_delay_neither_the_loop_nor_a_stop() {
    let s = start(test_config()).await;
    let (addr, _stop) = serve_foxglove(&s).await;
    // Without the subprotocol, or from a name that could be rebound: refused.
    let plain = format!("ws://{addr}/").into_client_request().unwrap();
    match tokio_tungstenite::connect_async(plain).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 400),
        other => panic!("expected a 400, got {other:?}"),
    }
    let mut rebound = format!("ws://{addr}/").into_client_request().unwrap();
    rebound
        .headers_mut()
        .insert("host", "evil.example".parse().unwrap());
    rebound.headers_mut().insert(
        "sec-websocket-protocol",
        foxglove_live::SUBPROTOCOL.parse().unwrap(),
    );
    match tokio_tungstenite::connect_async(rebound).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 403),
        other => panic!("expected a 403, got {other:?}"),
    }

    // One client subscribes to everything and never reads; another floods the server with
    // subscriptions, refusals and nonsense, and never reads either.
    let mut stalled = connect(addr).await;
    let all: Vec<Value> = (1..=4).map(|c| json!({"id": c, "channelId": c})).collect();
    stalled
        .send(Message::Text(
            json!({"op": "subscribe", "subscriptions": all})
                .to_string()
                .into(),
        ))
        .await
        .unwrap();
    let mut flood = connect(addr).await;
    let flooding = tokio::spawn(async move {
        for k in 0..3000u32 {
            let m = match k % 3 {
                0 => {
                    json!({"op": "subscribe", "subscriptions": [{"id": k, "channelId": 1 + k % 4}]})
                }
                1 => json!({"op": "unsubscribe", "subscriptionIds": [k - 1]}),
                _ => json!({"op": "callService"}),
            };
            if flood
                .send(Message::Text(m.to_string().into()))
                .await
                .is_err()
            {
                break;
            }
        }
        flood
    });
    // The loop goes on ticking...
    let from = s.handle.telemetry().tick;
    wait_for(&s.handle, |t| t.tick > from + 200).await;
    // ...and a stop is answered, the coils confirmed at zero.
    let (status, answer) = call(&s, "POST", "/api/v1/estop", Who::Operator("alice"), None).await;
    assert_eq!(
        (status.as_u16(), &answer["coils_zero"]),
        (200, &json!(true)),
        "{answer}"
    );
    wait_for(&s.handle, |t| {
        !t.faults.is_empty() && t.currents_a == [0.0; 4]
    })
    .await;
    // The flood may still be blocked on a server that stopped reading it: that is its problem.
    flooding.abort();
    drop(stalled);
    s.handle.shutdown().await;
}

/// A connection to Foxglove live with `origin` in the Origin header, as a browser's page makes
/// it: the upgrade's status (101 when accepted) and the refusal's body.
async fn connect_from(addr: std::net::SocketAddr, origin: &str) -> (u16, String) {
    let mut request = format!("ws://{addr}/").into_client_request().unwrap();
    let headers = request.headers_mut();
    headers.insert(
        "sec-websocket-protocol",
        foxglove_live::SUBPROTOCOL.parse().unwrap(),
    );
    headers.insert("origin", origin.parse().unwrap());
    match tokio_tungstenite::connect_async(request).await {
        Ok((_ws, response)) => (response.status().as_u16(), String::new()),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => (
            r.status().as_u16(),
            String::from_utf8_lossy(r.body().as_deref().unwrap_or_default()).into_owned(),
        ),
        Err(e) => panic!("connecting from {origin}: {e}"),
    }
}

/// A page of another site in the user's browser could open ws://127.0.0.1:<port> and read the
/// camera: Foxglove live answers only its own origin and those of `server.allowed_origins` (the
/// API's rule, `api::origin_allowed`); clients that send no Origin (Foxglove's desktop app,
/// scripts: `connect`) are not browsers' pages and are served.
#[tokio::test(flavor = "multi_thread")]
async fn pages_of_other_sites_may_not_read_foxglove_live() {
    let mut config = test_config();
    config.server.allowed_origins = vec!["https://app.foxglove.dev".into()];
    let s = start(config).await;
    let (addr, _stop) = serve_foxglove(&s).await;
    for origin in [
        "https://evil.example",
        "http://localhost.evil.example",
        "null",
    ] {
        let (status, body) = connect_from(addr, origin).await;
        assert_eq!(status, 403, "{origin}: {body}");
        assert!(body.contains("origin_refused"), "{origin}: {body}");
    }
    // The server's own origin (the port's host) and a configured one are served.
    for origin in [
        format!("http://{addr}"),
        "https://app.foxglove.dev".to_string(),
    ] {
        assert_eq!(connect_from(addr, &origin).await.0, 101, "{origin}");
    }
    let mut script = connect(addr).await;
    assert_eq!(next_json(&mut script).await["op"], "serverInfo");
    s.handle.shutdown().await;
}

/// A client sends what a viewer may: past its budget of messages
/// (`api::ws::VIEWER_MESSAGES_PER_S`, bursts of twice) it is closed with 1008 (the server reads
/// what it still sends for a while, so the close frame arrives; a client starved past that may
/// see the socket's reset first), and its session's place is free again.
#[tokio::test(flavor = "multi_thread")]
async fn a_client_sending_faster_than_a_viewer_may_is_closed_with_1008() {
    let s = start(test_config()).await;
    let (addr, _stop) = serve_foxglove(&s).await;
    let sessions_before = s.state.session_caps.open();
    let mut ws = connect(addr).await;
    // 400 messages that need no answer: even spread over 15 s they are over the budget.
    let quiet = json!({"op": "unsubscribe", "subscriptionIds": []}).to_string();
    for _ in 0..400 {
        if ws.send(Message::Text(quiet.clone().into())).await.is_err() {
            break;
        }
    }
    let closed = tokio::time::timeout(DEADLINE, async {
        while let Some(m) = ws.next().await {
            match m {
                Ok(Message::Close(frame)) => return Ok(frame.map(|f| u16::from(f.code))),
                Ok(_) => continue,
                Err(e) => return Err(e.to_string()),
            }
        }
        Err("the stream ended without a close frame".into())
    })
    .await
    .expect("the flooding client was not closed");
    match &closed {
        Ok(code) => assert_eq!(*code, Some(1008), "closed with {closed:?}"),
        Err(e) => assert!(
            e.contains("reset") || e.contains("Connection") || e.contains("close"),
            "the socket ended so: {e}"
        ),
    }
    crate::support::wait_until("the flooding session to end", || {
        (s.state.session_caps.open() == sessions_before).then_some(())
    });
    s.handle.shutdown().await;
}
