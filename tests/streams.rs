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

    // A quarter-size stream, then none at all (a hidden tab).
    send(
        &mut viewer,
        json!({"type": "subscribe", "frames": {"scale": 0.25, "quality": 60}}),
    )
    .await;
    let ack = next_where(&mut viewer, |m| text_of_type(m, "subscribed")).await;
    assert_eq!(ack["frames"]["scale"], 0.25);
    assert_eq!(ack["frames"]["quality"], 60);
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
