//! Per-client frame streams over the real WebSocket (issue 16, item 1): viewers get half-size
//! frames by default, a client subscribes to another size, rate or quality, bad settings are
//! refused naming the field, no frames after `max_fps: 0`, one shared encode per setting, and
//! the clock sample a heartbeat with the client's time gets. The rig is the twin (simulated).

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

use crate::api::{listen, open_ws, start, test_config, Ws};
use crate::support::DEADLINE;

/// A session at `addr` and its hello; `operator` sends the token.
async fn connect(addr: std::net::SocketAddr, operator: bool) -> (Ws, Value) {
    let mut ws = open_ws(addr, operator).await;
    let hello = match ws.next().await.unwrap().unwrap() {
        Message::Text(t) => serde_json::from_str(&t).unwrap(),
        other => panic!("hello first, got {other:?}"),
    };
    (ws, hello)
}

/// The next message that `pick` accepts (others are skipped); fails after the deadline.
async fn next_where<T>(ws: &mut Ws, mut pick: impl FnMut(&Message) -> Option<T>) -> T {
    let deadline = tokio::time::Instant::now() + DEADLINE;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let msg = tokio::time::timeout(left, ws.next())
            .await
            .expect("the awaited message within the deadline")
            .expect("the socket open")
            .unwrap();
        if let Some(v) = pick(&msg) {
            return v;
        }
    }
}

fn text_of_type(msg: &Message, kind: &str) -> Option<Value> {
    let Message::Text(t) = msg else { return None };
    let v: Value = serde_json::from_str(t).ok()?;
    (v["type"] == kind).then_some(v)
}

/// Width and height of a frame message's JPEG, from its start-of-frame marker.
fn jpeg_size(msg: &Message) -> Option<(u32, u32)> {
    let Message::Binary(b) = msg else { return None };
    let jpeg = &b[13..];
    assert_eq!(&jpeg[..2], &[0xFF, 0xD8], "a JPEG");
    let mut k = 2;
    while k + 9 < jpeg.len() {
        assert_eq!(jpeg[k], 0xFF, "a JPEG marker at {k}");
        let marker = jpeg[k + 1];
        let len = u16::from_be_bytes([jpeg[k + 2], jpeg[k + 3]]) as usize;
        if (0xC0..=0xC2).contains(&marker) {
            let h = u16::from_be_bytes([jpeg[k + 5], jpeg[k + 6]]) as u32;
            let w = u16::from_be_bytes([jpeg[k + 7], jpeg[k + 8]]) as u32;
            return Some((w, h));
        }
        k += 2 + len;
    }
    panic!("no start-of-frame marker in the JPEG")
}

async fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn viewers_get_half_size_frames_and_may_subscribe_to_others() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;

    let before = microsteer::api::ws::unix_ms_now();
    let (mut op, hello) = connect(addr, true).await;
    assert_eq!(hello["frames"]["scale"], 1.0, "{hello}");
    let sent = hello["server_time_ms"].as_f64().unwrap();
    assert!(before <= sent && sent <= microsteer::api::ws::unix_ms_now());
    assert_eq!(next_where(&mut op, jpeg_size).await, (1024, 768));

    let (mut viewer, hello) = connect(addr, false).await;
    assert_eq!(hello["frames"]["scale"], 0.5, "{hello}");
    assert_eq!(hello["frames"]["max_fps"], 10.0);
    assert_eq!(next_where(&mut viewer, jpeg_size).await, (512, 384));
    // A second viewer shares the half-size encode.
    let (mut viewer2, _) = connect(addr, false).await;
    assert_eq!(next_where(&mut viewer2, jpeg_size).await, (512, 384));
    assert_eq!(s.state.frame_streams.extra_encodes(), 1);

    // A bad setting is refused, naming the field, and changes nothing.
    send(
        &mut viewer,
        json!({"type": "subscribe", "frames": {"scale": 0.3}}),
    )
    .await;
    let refusal = next_where(&mut viewer, |m| text_of_type(m, "reply")).await;
    assert_eq!(refusal["ok"], false);
    assert_eq!(refusal["error"]["field"], "frames.scale", "{refusal}");
    send(
        &mut viewer,
        json!({"type": "subscribe", "frames": {"max_fps": 1000}}),
    )
    .await;
    let refusal = next_where(&mut viewer, |m| text_of_type(m, "reply")).await;
    assert_eq!(refusal["error"]["field"], "frames.max_fps", "{refusal}");
    assert_eq!(next_where(&mut viewer, jpeg_size).await, (512, 384));

    // Viewers get the fixed variants only: another quality is refused by name (issue 24).
    send(
        &mut viewer,
        json!({"type": "subscribe", "frames": {"scale": 0.25, "quality": 60}}),
    )
    .await;
    let refusal = next_where(&mut viewer, |m| text_of_type(m, "reply")).await;
    assert_eq!(refusal["error"]["field"], "frames.quality", "{refusal}");
    // A quarter-size stream, then none at all (a hidden tab).
    send(
        &mut viewer,
        json!({"type": "subscribe", "frames": {"scale": 0.25}}),
    )
    .await;
    let ack = next_where(&mut viewer, |m| text_of_type(m, "subscribed")).await;
    assert_eq!(ack["frames"]["scale"], 0.25);
    assert_eq!(next_where(&mut viewer, jpeg_size).await, (256, 192));
    send(
        &mut viewer,
        json!({"type": "subscribe", "frames": {"max_fps": 0}}),
    )
    .await;
    next_where(&mut viewer, |m| text_of_type(m, "subscribed")).await;
    // After the answer not one frame, while telemetry keeps coming.
    let mut telemetry = 0;
    while telemetry < 20 {
        let msg = next_where(&mut viewer, |m| Some(m.clone())).await;
        assert!(
            !matches!(msg, Message::Binary(_)),
            "a frame after subscribing to none"
        );
        telemetry += text_of_type(&msg, "telemetry").is_some() as usize;
    }

    // An operator may ask for another quality (its own encode).
    send(
        &mut op,
        json!({"type": "subscribe", "frames": {"scale": 0.5, "quality": 60}}),
    )
    .await;
    let ack = next_where(&mut op, |m| text_of_type(m, "subscribed")).await;
    assert_eq!(ack["frames"]["quality"], 60, "{ack}");
    send(
        &mut op,
        json!({"type": "subscribe", "frames": {"scale": 1, "quality": 80}}),
    )
    .await;
    next_where(&mut op, |m| text_of_type(m, "subscribed")).await;

    // The clock sample: the client's time echoed with the server's, read between two
    // readings of this test's own clock.
    let before = microsteer::api::ws::unix_ms_now();
    send(
        &mut op,
        json!({"type": "heartbeat", "client_time_ms": 12345.5}),
    )
    .await;
    let clock = next_where(&mut op, |m| text_of_type(m, "clock")).await;
    assert_eq!(clock["client_time_ms"], 12345.5);
    let server = clock["server_time_ms"].as_f64().unwrap();
    assert!(before <= server && server <= microsteer::api::ws::unix_ms_now());

    // When the last client of a setting leaves, its encode ends.
    drop((viewer, viewer2));
    crate::support::wait_until("the viewers' encodes to end", || {
        (s.state.frame_streams.extra_encodes() == 0).then_some(())
    });
    s.handle.shutdown().await;
}

/// The next telemetry message, as text (for its size) and parsed.
async fn next_telemetry(ws: &mut Ws) -> (usize, Value) {
    next_where(ws, |m| {
        let Message::Text(t) = m else { return None };
        text_of_type(m, "telemetry").map(|v| (t.len(), v))
    })
    .await
}

/// Telemetry with `changes_only` (issue 16 item 1): once the session has had the waypoints,
/// obstacles, controller and calibration whole, later messages leave them out and say so in
/// `unchanged`, until a revision moves: then the next message carries them whole again.
/// Moving obstacles change every tick and always come. Without the subscription, and for
/// other sessions, every message stays whole.
#[tokio::test(flavor = "multi_thread")]
async fn telemetry_leaves_out_what_did_not_change_by_revision() {
    const SLOW: [&str; 5] = [
        "waypoints_um",
        "waypoints_closed",
        "obstacles",
        "control",
        "calibration",
    ];
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let (mut op, op_hello) = connect(addr, true).await;
    let (mut viewer, viewer_hello) = connect(addr, false).await;
    // Whole by default; viewers at server.viewer_telemetry_hz, operators at telemetry_hz.
    assert_eq!(
        op_hello["telemetry"],
        json!({"changes_only": false, "max_hz": 30.0})
    );
    assert_eq!(
        viewer_hello["telemetry"],
        json!({"changes_only": false, "max_hz": 10.0})
    );
    // A rate above the server's or not above 0 is refused by name, and changes nothing.
    for hz in [1000.0, 0.0] {
        send(
            &mut op,
            json!({"type": "subscribe", "telemetry": {"changes_only": true, "max_hz": hz}}),
        )
        .await;
        let refusal = next_where(&mut op, |m| text_of_type(m, "reply")).await;
        assert_eq!(refusal["error"]["field"], "telemetry.max_hz", "{refusal}");
    }
    for _ in 0..3 {
        let (_, t) = next_telemetry(&mut op).await;
        assert!(t.get("unchanged").is_none(), "still whole after a refusal");
    }

    send(
        &mut op,
        json!({"type": "subscribe", "telemetry": {"changes_only": true, "max_hz": 20}}),
    )
    .await;
    let ack = next_where(&mut op, |m| text_of_type(m, "subscribed")).await;
    assert_eq!(
        ack["telemetry"],
        json!({"changes_only": true, "max_hz": 20.0}),
        "{ack}"
    );
    // Whole at most once more (if the session's last message was before the subscription),
    // then short: the slow parts named and absent.
    let (whole_len, _) = next_where(&mut viewer, |m| {
        let Message::Text(t) = m else { return None };
        text_of_type(m, "telemetry").map(|v| (t.len(), v))
    })
    .await;
    let mut short = None;
    for _ in 0..3 {
        let (len, t) = next_telemetry(&mut op).await;
        if t.get("unchanged").is_some() {
            short = Some((len, t));
            break;
        }
    }
    let (short_len, t) = short.expect("a short telemetry message within three");
    assert_eq!(t["unchanged"], json!(SLOW), "{t}");
    for k in SLOW {
        assert!(t.get(k).is_none(), "{k} left out");
    }
    assert!(t.get("estimate").is_some() && t.get("currents_a").is_some());
    assert!(
        short_len < whole_len,
        "short {short_len} B, whole {whole_len} B"
    );

    // A new path: the first message with its revision is whole, the next short again.
    send(
        &mut op,
        json!({"type": "command", "id": 1, "action": "waypoint_preset",
               "body": {"name": "circle", "size_um": 400}}),
    )
    .await;
    let reply = next_where(&mut op, |m| text_of_type(m, "reply")).await;
    assert_eq!(reply["ok"], true, "{reply}");
    let revision = reply["result"]["revision"].as_u64().unwrap();
    let t = next_where(&mut op, |m| {
        text_of_type(m, "telemetry").filter(|t| t["revisions"]["waypoints"] == revision)
    })
    .await;
    assert!(t.get("unchanged").is_none(), "whole after the change: {t}");
    assert_eq!(t["waypoints_um"].as_array().unwrap().len(), 24);
    let (_, t) = next_telemetry(&mut op).await;
    assert_eq!(t["unchanged"], json!(SLOW), "short again: {t}");

    // A moving obstacle is in every message, with its position now.
    let motion = json!({"linear": {"vx_um_s": 20.0, "vy_um_s": 0.0}});
    send(
        &mut op,
        json!({"type": "command", "id": 2, "action": "add_obstacle",
               "body": {"x_um": 300.0, "y_um": 300.0, "radius_um": 50.0, "boundary_um": 40.0, "motion": motion}}),
    )
    .await;
    let reply = next_where(&mut op, |m| text_of_type(m, "reply")).await;
    assert_eq!(reply["ok"], true, "{reply}");
    let mut xs = Vec::new();
    while xs.len() < 5 {
        let (_, t) = next_telemetry(&mut op).await;
        let Some(o) = t["obstacles"].as_array().and_then(|o| o.first()) else {
            continue;
        };
        let unchanged = t["unchanged"].as_array().cloned().unwrap_or_default();
        assert!(!unchanged.contains(&json!("obstacles")), "{t}");
        xs.push(o["x_um"].as_f64().unwrap());
    }
    assert!(
        xs.windows(2).all(|w| w[1] >= w[0]) && xs[4] > xs[0],
        "{xs:?}"
    );

    // Asked to stop: whole again. The viewer never subscribed: always whole.
    send(
        &mut op,
        json!({"type": "subscribe", "telemetry": {"changes_only": false}}),
    )
    .await;
    next_where(&mut op, |m| text_of_type(m, "subscribed")).await;
    for ws in [&mut op, &mut viewer] {
        for _ in 0..5 {
            let (_, t) = next_telemetry(ws).await;
            assert!(t.get("unchanged").is_none() && t.get("control").is_some());
        }
    }
    s.handle.shutdown().await;
}
