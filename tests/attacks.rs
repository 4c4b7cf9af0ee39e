//! The project's own attack suite (issue 24): one test per finding, each tried as another program
//! on the same machine would, over real sockets, asserting the outcome an attacker must not get.
//! Outcomes only: latencies are measured by the e-stop and load benchmarks (benches/load.rs).
//!
//! | finding | test |
//! | --- | --- |
//! | 1 the token in anonymous answers and recordings | `no_anonymous_answer_and_no_recorded_file_carries_the_operator_token` |
//! | 2 a viewer empties the holder's budget | `an_anonymous_flood_under_the_holders_label_refuses_none_of_the_holders_commands` |
//! | 3 wrong tokens lock out the right one | `the_right_tokens_estop_stops_after_a_flood_of_wrong_ones_from_its_address` |
//! | 4 no timeouts, every slot held | `half_sent_and_idle_connections_are_closed_by_their_timeouts`, `the_estop_zeroes_the_coils_with_every_connection_slot_held`, `viewers_holding_every_socket_leave_the_operators_reserve`, `api::listener` (the idle timer) |
//! | 5 replay reads whole files | `replay::` and `runs::` (reads stream through the MCAP index; benches/replay.rs measures the memory of a dozen reads) |
//! | 6 anonymous work without bound | `viewers_share_three_frame_variants_and_no_frames_start_no_encode`, `a_flood_of_field_maps_is_cached_and_bounded_by_the_workers`, `pages_of_other_sites_cannot_use_the_api_or_frame_the_page` |
//! | 7 tiny rates | `a_tiny_rate_is_refused_by_name_and_the_session_lives_on` |
//! | 8 the e-stop behind a slow subscription | `a_sockets_estop_acts_before_its_slow_telemetry_is_due`, `a_flooding_viewer_socket_is_closed_and_the_operators_estop_stands` |
//! | 9 the dead-man dropped on a full queue | `a_lapsed_lease_zeroes_the_coils_while_the_loop_is_stuck` |
//! | 10 the token printed | `process::serve_prints_the_token_only_when_it_made_it` |
//! | 11 the exit | `process::a_second_signal_exits_at_once_and_cleanly`, `process::the_process_exits_whatever_blocking_work_is_in_flight` |

use std::net::SocketAddr;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use microsteer::secret::Secret;
use serde_json::{json, Value};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

use crate::api::{listen, start, test_config, wait_for, Server, TOKEN};
use crate::support::DEADLINE;

/// A raw HTTP/1.1 answer.
struct Answer {
    status: u16,
    head: String,
    body: Vec<u8>,
}

impl Answer {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }

    fn header(&self, name: &str) -> Option<String> {
        self.head.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim()
                .eq_ignore_ascii_case(name)
                .then(|| v.trim().to_string())
        })
    }
}

/// One request on its own connection (`Connection: close`), the whole answer read.
async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, String)],
    body: Option<&str>,
) -> Answer {
    let mut s = TcpStream::connect(addr).await.expect("connect");
    let body = body.unwrap_or("");
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    if !body.is_empty() {
        req.push_str("Content-Type: application/json\r\n");
    }
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    req.push_str(body);
    s.write_all(req.as_bytes()).await.expect("send");
    let mut raw = Vec::new();
    let _ = tokio::time::timeout(DEADLINE, s.read_to_end(&mut raw)).await;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or(raw.len());
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut body = raw.get(split + 4..).unwrap_or_default().to_vec();
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        body = unchunk(&body);
    }
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    Answer { status, head, body }
}

fn unchunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let Some(end) = data.windows(2).position(|w| w == b"\r\n") else {
            return out;
        };
        let size =
            usize::from_str_radix(String::from_utf8_lossy(&data[..end]).trim(), 16).unwrap_or(0);
        if size == 0 || data.len() < end + 2 + size {
            return out;
        }
        out.extend_from_slice(&data[end + 2..end + 2 + size]);
        data = &data[end + 2 + size + 2..];
    }
}

fn bearer() -> (&'static str, String) {
    ("Authorization", format!("Bearer {TOKEN}"))
}

/// Take the lease as `client`; its id.
async fn take_lease(addr: SocketAddr, client: &str) -> String {
    let a = http(
        addr,
        "POST",
        "/api/v1/lease",
        &[bearer(), ("X-Microsteer-Client", client.into())],
        Some(r#"{"take_over": true}"#),
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.json());
    a.json()["lease_id"].as_str().unwrap().to_string()
}

fn holder(client: &str, lease: &str) -> Vec<(&'static str, String)> {
    vec![
        bearer(),
        ("X-Microsteer-Client", client.to_string()),
        ("X-Microsteer-Lease", lease.to_string()),
    ]
}

/// Hold the bead at a far target until the coils carry current.
async fn drive(s: &Server, addr: SocketAddr, lease: &str) {
    let h = holder("alice", lease);
    assert_eq!(
        http(addr, "POST", "/api/v1/reset", &h, None).await.status,
        200
    );
    let a = http(
        addr,
        "PUT",
        "/api/v1/target",
        &h,
        Some(r#"{"x_um": 400, "y_um": -300}"#),
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.json());
    let a = http(addr, "PUT", "/api/v1/mode", &h, Some(r#"{"mode": "hold"}"#)).await;
    assert_eq!(a.status, 200, "{}", a.json());
    wait_for(&s.handle, |t| t.currents_a.iter().any(|i| *i != 0.0)).await;
}

fn commanded(s: &Server) -> f64 {
    s.sim.with_world(|w| w.commanded_currents()).max_abs()
}

/// The token's bytes anywhere in `bytes`.
fn leaks(bytes: &[u8]) -> bool {
    bytes.windows(TOKEN.len()).any(|w| w == TOKEN.as_bytes())
}

/// Finding 1: the operator token was in `GET /runs` (each run's configuration snapshot) and in
/// the MCAP file's metadata. Every answer an anonymous client can get, and every file the
/// recorder writes, is searched for the token's bytes.
#[tokio::test(flavor = "multi_thread")]
async fn no_anonymous_answer_and_no_recorded_file_carries_the_operator_token() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config();
    // As `serve` has it: the token is part of the configuration the runs snapshot.
    config.server.operator_token = Secret::new(TOKEN);
    config.recording.data_dir = dir.path().display().to_string();
    let s = start(config.clone()).await;
    let recorder = microsteer::recording::Recorder::open(dir.path(), &config).unwrap();
    let state = s.state.clone().with_recorder(recorder.clone());
    let s = Server { state, ..s };
    let addr = listen(&s).await;
    let lease = take_lease(addr, "alice").await;
    let h = holder("alice", &lease);
    let run = http(
        addr,
        "POST",
        "/api/v1/runs",
        &h,
        Some(r#"{"name": "leak"}"#),
    )
    .await;
    assert_eq!(run.status, 201, "{}", run.json());
    let id = run.json()["id"].as_i64().unwrap();
    drive(&s, addr, &lease).await;
    let stop = http(addr, "POST", &format!("/api/v1/runs/{id}/stop"), &h, None).await;
    assert_eq!(stop.status, 200, "{}", stop.json());

    // Everything a viewer can read.
    let mut paths: Vec<String> = [
        "/api/v1/status",
        "/api/v1/runs",
        "/api/v1/lease",
        "/api/v1/controller",
        "/api/v1/calibration",
        "/api/v1/openapi.json",
        "/api/v1/ws/schema.json",
        "/api/v1/audit",
        "/api/v1/events?after=0",
        "/",
    ]
    .iter()
    .map(|p| p.to_string())
    .collect();
    for tail in ["", "/samples.csv", "/recording.mcap", "/timeline"] {
        paths.push(format!("/api/v1/runs/{id}{tail}"));
    }
    for path in &paths {
        let a = http(addr, "GET", path, &[], None).await;
        assert!(a.status != 0, "{path}: no answer");
        assert!(
            !leaks(&a.body) && !leaks(a.head.as_bytes()),
            "{path} carries the token"
        );
    }
    // The run's snapshot says what the token became.
    let one = http(addr, "GET", &format!("/api/v1/runs/{id}"), &[], None)
        .await
        .json();
    assert_eq!(
        one["config"]["server"]["operator_token"], "<redacted>",
        "{one}"
    );
    // A viewer's socket: hello and what follows.
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws"))
        .await
        .unwrap();
    for _ in 0..5 {
        if let Some(Ok(m)) = ws.next().await {
            assert!(
                !leaks(&m.into_data()),
                "a viewer's socket carries the token"
            );
        }
    }
    // Every file the recorder wrote (the catalog, its journal, the MCAP files).
    recorder.shutdown();
    for entry in walk(dir.path()) {
        let bytes = std::fs::read(&entry).unwrap();
        assert!(!leaks(&bytes), "{} carries the token", entry.display());
    }
    s.handle.shutdown().await;
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

/// Finding 2: the command budget was keyed by `X-Microsteer-Client` (public in `GET /lease`)
/// and charged before the role check, so an anonymous flood under the holder's label got the
/// holder's idle and hold refused with 429. Now an anonymous command is refused before any
/// budget is charged, and the holder spends its own (by lease id): every one of its commands
/// during the flood is accepted, and its stops are never limited at all.
#[tokio::test(flavor = "multi_thread")]
async fn an_anonymous_flood_under_the_holders_label_refuses_none_of_the_holders_commands() {
    let mut config = test_config();
    config.server.command_rate_per_s = 5.0;
    let s = start(config).await;
    let addr = listen(&s).await;
    let lease = take_lease(addr, "alice").await;
    let flood = tokio::spawn(async move {
        let mut refused_401 = 0;
        for k in 0..150 {
            let path = if k % 2 == 0 {
                "/api/v1/mode"
            } else {
                "/api/v1/hold"
            };
            let method = if k % 2 == 0 { "PUT" } else { "POST" };
            let body = (k % 2 == 0).then_some(r#"{"mode": "idle"}"#);
            let a = http(
                addr,
                method,
                path,
                &[("X-Microsteer-Client", "alice".into())],
                body,
            )
            .await;
            assert_ne!(a.status, 200, "an anonymous command was carried out");
            refused_401 += (a.status == 401) as usize;
        }
        refused_401
    });
    let h = holder("alice", &lease);
    // Stops past any budget: twice the burst of 10, all accepted.
    for k in 0..20 {
        let a = if k % 2 == 0 {
            http(addr, "PUT", "/api/v1/mode", &h, Some(r#"{"mode": "idle"}"#)).await
        } else {
            http(addr, "POST", "/api/v1/hold", &h, None).await
        };
        assert!(
            a.status == 200 || (a.status == 409 && a.json()["error"] != "rate_limited"),
            "the holder's stop {k} was refused: {} {}",
            a.status,
            a.json()
        );
        assert_ne!(a.status, 429, "a stop was rate-limited: {}", a.json());
    }
    // Its ordinary commands within its own budget.
    for k in 0..5 {
        let target = format!(r#"{{"x_um": {}, "y_um": 0}}"#, 100 + k);
        let a = http(addr, "PUT", "/api/v1/target", &h, Some(&target)).await;
        assert_eq!(a.status, 200, "the holder's command {k}: {}", a.json());
    }
    assert_eq!(
        flood.await.unwrap(),
        150,
        "every anonymous command was refused as unauthorised"
    );

    // The same over the dashboard's socket: the holder's session keeps its commands.
    let (mut op, _) = operator_ws(addr).await;
    for k in 0..5 {
        let target = json!({"type": "command", "id": k, "action": "set_target", "body": {"x_um": 50 + k, "y_um": 0}});
        op.send(Message::Text(target.to_string().into()))
            .await
            .unwrap();
        let reply = next_reply(&mut op, k).await;
        assert_eq!(reply["ok"], true, "{reply}");
    }
    s.handle.shutdown().await;
}

/// An operator's socket (the token's subprotocol); it takes the lease with its first command.
async fn operator_ws(
    addr: SocketAddr,
) -> (
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>,
    Value,
) {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://{addr}/api/v1/ws")
        .into_client_request()
        .unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        format!("microsteer.v1, bearer.{TOKEN}").parse().unwrap(),
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(request).await.unwrap();
    let hello = next_text(&mut ws, |v| v["type"] == "hello").await;
    // Take the lease over from a REST holder, as the page's "Take control" does.
    ws.send(Message::Text(
        json!({"type": "command", "id": "lease", "action": "lease_acquire", "body": {"take_over": true}})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let reply = next_text(&mut ws, |v| v["type"] == "reply" && v["id"] == "lease").await;
    assert_eq!(reply["ok"], true, "{reply}");
    (ws, hello)
}

async fn next_text<S>(ws: &mut S, want: impl Fn(&Value) -> bool) -> Value
where
    S: futures_util::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    let found = tokio::time::timeout(DEADLINE, async {
        while let Some(Ok(m)) = ws.next().await {
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap_or(Value::Null);
                if want(&v) {
                    return v;
                }
            }
        }
        panic!("the socket closed");
    })
    .await;
    found.expect("no such message in time")
}

async fn next_reply<S>(ws: &mut S, id: impl Into<Value>) -> Value
where
    S: futures_util::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    let id = id.into();
    next_text(ws, |v| v["type"] == "reply" && v["id"] == id).await
}

/// Finding 3: ten wrong tokens from an address made the server refuse the right token's
/// e-stop (429) while the coils drove on. Wrong tokens are still held back; the right one
/// always passes.
#[tokio::test(flavor = "multi_thread")]
async fn the_right_tokens_estop_stops_after_a_flood_of_wrong_ones_from_its_address() {
    let mut config = test_config();
    config.server.max_failed_auth_per_min = 10;
    let s = start(config).await;
    let addr = listen(&s).await;
    let lease = take_lease(addr, "alice").await;
    drive(&s, addr, &lease).await;
    let wrong = [(
        "Authorization",
        "Bearer wrong-token-guess-000000".to_string(),
    )];
    for _ in 0..30 {
        http(addr, "POST", "/api/v1/estop", &wrong, None).await;
    }
    let held_back = http(addr, "POST", "/api/v1/estop", &wrong, None).await;
    assert_eq!(
        held_back.status,
        429,
        "wrong tokens are limited: {}",
        held_back.json()
    );
    assert_eq!(held_back.json()["error"], "too_many_failed_auth");
    assert!(commanded(&s) > 0.0, "the wrong tokens stopped nothing");
    let a = http(
        addr,
        "POST",
        "/api/v1/estop",
        &[bearer()],
        Some(r#"{"reason": "right token"}"#),
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.json());
    assert_eq!(a.json()["coils_zero"], true, "{}", a.json());
    assert_eq!(commanded(&s), 0.0, "the coils are zero when it answers");
    // And over the socket, the right token's subprotocol is let in.
    let (_op, hello) = operator_ws(addr).await;
    assert_eq!(hello["role"], "operator");
    s.handle.shutdown().await;
}

/// Finding 4, the timeouts: a half-sent request stayed open for good, and so did an idle
/// connection. Both are closed by the server now (the test waits for the close; how soon is
/// the settings' business, not the test's).
#[tokio::test(flavor = "multi_thread")]
async fn half_sent_and_idle_connections_are_closed_by_their_timeouts() {
    let mut config = test_config();
    config.server.header_read_timeout_s = 0.5;
    config.server.idle_timeout_s = 1.0;
    let s = start(config).await;
    let addr = listen(&s).await;
    // Half a head, never finished.
    let mut half = TcpStream::connect(addr).await.unwrap();
    half.write_all(b"GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        .await
        .unwrap();
    // A keep-alive connection after one answer, then silence.
    let mut idle = TcpStream::connect(addr).await.unwrap();
    idle.write_all(b"GET /api/v1/lease HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        .await
        .unwrap();
    // A connection that never sends anything at all.
    let mut mute = TcpStream::connect(addr).await.unwrap();
    for (what, conn) in [
        ("half-sent", &mut half),
        ("idle keep-alive", &mut idle),
        ("mute", &mut mute),
    ] {
        let mut buf = vec![0u8; 65536];
        let closed = tokio::time::timeout(DEADLINE, async {
            loop {
                match conn.read(&mut buf).await {
                    Ok(0) | Err(_) => return,
                    Ok(_) => continue,
                }
            }
        })
        .await;
        assert!(closed.is_ok(), "the {what} connection was left open");
    }
    s.handle.shutdown().await;
}

/// Finding 4, every slot: 2000 idle sockets from four loopback addresses made the REST e-stop
/// answer 503 while the coils drove on. With every connection place held (all of loopback is
/// one network, so its share is the whole cap here), an operator's e-stop still comes in, from
/// the reserve that only the token opens; an anonymous request does not.
#[tokio::test(flavor = "multi_thread")]
async fn the_estop_zeroes_the_coils_with_every_connection_slot_held() {
    let mut config = test_config();
    config.server.max_connections = 40;
    config.server.max_connections_per_address = 40;
    let s = start(config).await;
    let addr = listen(&s).await;
    let lease = take_lease(addr, "alice").await;
    drive(&s, addr, &lease).await;
    // Hold every place, from several loopback source addresses, some half-sending.
    let mut held = Vec::new();
    for k in 0..60u8 {
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        let _ = socket.bind(SocketAddr::from(([127, 0, 0, 2 + k % 4], 0)));
        let Ok(mut c) = socket.connect(addr).await else {
            continue;
        };
        if k % 3 == 0 {
            let _ = c.write_all(b"GET /api/v1/status HTTP/1.1\r\n").await;
        }
        held.push(c);
    }
    crate::support::wait_until("the places to fill", || {
        let anonymous = std::net::TcpStream::connect(addr).and_then(|mut c| {
            use std::io::{Read, Write};
            c.set_read_timeout(Some(Duration::from_secs(5)))?;
            c.write_all(
                b"GET /api/v1/lease HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
            )?;
            let mut text = String::new();
            c.read_to_string(&mut text)?;
            Ok(text)
        });
        anonymous
            .ok()
            .filter(|t| t.contains("too_many_connections"))
            .map(|_| ())
    });
    let a = http(
        addr,
        "POST",
        "/api/v1/estop",
        &[bearer()],
        Some(r#"{"reason": "slots held"}"#),
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.json());
    assert_eq!(a.json()["coils_zero"], true, "{}", a.json());
    assert_eq!(commanded(&s), 0.0);
    drop(held);
    s.handle.shutdown().await;
}

/// Finding 6, frames: 60 viewer sockets asking for distinct qualities started 60 re-encodes.
/// Viewers now choose among fixed variants (three sizes at the stream's quality): another
/// quality is refused by name, all of them together start at most two encodes beside the
/// loop's own, and a session that asks for no frames starts none.
#[tokio::test(flavor = "multi_thread")]
async fn viewers_share_three_frame_variants_and_no_frames_start_no_encode() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let mut viewers = Vec::new();
    for k in 0..30u32 {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws"))
            .await
            .unwrap();
        let scale = [1.0, 0.5, 0.25][k as usize % 3];
        let ask = json!({"type": "subscribe", "frames": {"scale": scale, "quality": 20 + k, "max_fps": 0}});
        ws.send(Message::Text(ask.to_string().into()))
            .await
            .unwrap();
        let refusal = next_text(&mut ws, |v| v["type"] == "reply").await;
        assert_eq!(refusal["error"]["field"], "frames.quality", "{refusal}");
        // No frames at all: no encode.
        let ask = json!({"type": "subscribe", "frames": {"scale": scale, "max_fps": 0}});
        ws.send(Message::Text(ask.to_string().into()))
            .await
            .unwrap();
        next_text(&mut ws, |v| v["type"] == "subscribed").await;
        viewers.push(ws);
    }
    // The viewers' default (half size) ends with its last session's change of mind.
    crate::support::wait_until("no encode while no frames are asked for", || {
        (s.state.frame_streams.extra_encodes() == 0).then_some(())
    });
    for (k, ws) in viewers.iter_mut().enumerate() {
        let scale = [1.0, 0.5, 0.25][k % 3];
        let ask = json!({"type": "subscribe", "frames": {"scale": scale, "max_fps": 5}});
        ws.send(Message::Text(ask.to_string().into()))
            .await
            .unwrap();
        next_text(ws, |v| v["type"] == "subscribed").await;
    }
    assert!(
        s.state.frame_streams.extra_encodes() <= 2,
        "{} encodes for the viewers",
        s.state.frame_streams.extra_encodes()
    );
    s.handle.shutdown().await;
}

/// Finding 6, field maps: each `/fieldmap` cost seconds of CPU, uncached and unbounded. Now
/// the same question is answered from the cache, and a flood of distinct ones is computed by
/// the one worker at a time: the rest are refused with 503 `busy` and `Retry-After`.
#[tokio::test(flavor = "multi_thread")]
async fn a_flood_of_field_maps_is_cached_and_bounded_by_the_workers() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let path = "/api/v1/fieldmap?currents=0.8,0,0,0&grid=64,48";
    let first = http(addr, "GET", path, &[], None).await;
    assert_eq!(first.status, 200);
    let again = http(addr, "GET", path, &[], None).await;
    assert_eq!(again.body, first.body, "the same answer");
    // Twenty distinct big maps at once.
    let mut asks = Vec::new();
    for k in 0..20 {
        let path = format!("/api/v1/fieldmap?currents=0.{k:02},0.1,0,0&grid=256,192");
        asks.push(tokio::spawn(async move {
            http(addr, "GET", &path, &[], None).await
        }));
    }
    let (mut ok, mut busy) = (0, 0);
    for a in asks {
        let a = a.await.unwrap();
        match a.status {
            200 => ok += 1,
            503 => {
                assert_eq!(a.json()["error"], "busy", "{}", a.json());
                assert!(a.header("retry-after").is_some(), "{}", a.head);
                busy += 1;
            }
            other => panic!("{other}: {}", a.json()),
        }
    }
    assert!(
        ok >= 1 && busy >= 1,
        "{ok} computed, {busy} refused as busy"
    );
    s.handle.shutdown().await;
}

/// Finding 6, other sites: any web page could make the server compute with a no-cors `<img>`
/// (no Origin header), and could frame the page. Requests marked `Sec-Fetch-Site: cross-site`
/// are refused on the API; the page may not be framed (X-Frame-Options, CSP frame-ancestors).
#[tokio::test(flavor = "multi_thread")]
async fn pages_of_other_sites_cannot_use_the_api_or_frame_the_page() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let img = [
        ("Sec-Fetch-Site", "cross-site".to_string()),
        ("Sec-Fetch-Mode", "no-cors".into()),
    ];
    let a = http(
        addr,
        "GET",
        "/api/v1/fieldmap?currents=0.8,0,0,0",
        &img,
        None,
    )
    .await;
    assert_eq!(a.status, 403, "{}", a.json());
    assert_eq!(a.json()["error"], "cross_site");
    let same = [("Sec-Fetch-Site", "same-origin".to_string())];
    assert_eq!(
        http(addr, "GET", "/api/v1/lease", &same, None).await.status,
        200
    );
    let page = http(addr, "GET", "/", &[], None).await;
    assert_eq!(page.status, 200);
    assert_eq!(page.header("x-frame-options").as_deref(), Some("DENY"));
    let csp = page.header("content-security-policy").unwrap_or_default();
    assert!(csp.contains("frame-ancestors 'none'"), "{csp}");
    assert!(
        csp.contains("script-src 'self' 'sha256-"),
        "the import map by its hash: {csp}"
    );
    s.handle.shutdown().await;
}

/// Finding 7: `telemetry.max_hz` of 1e-300 panicked the session task, 1e-6 was accepted and the
/// session slept for days. Both are refused by name, and the session answers on.
#[tokio::test(flavor = "multi_thread")]
async fn a_tiny_rate_is_refused_by_name_and_the_session_lives_on() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws"))
        .await
        .unwrap();
    for (ask, field) in [
        (json!({"telemetry": {"max_hz": 1e-300}}), "telemetry.max_hz"),
        (json!({"telemetry": {"max_hz": 1e-6}}), "telemetry.max_hz"),
        (json!({"frames": {"max_fps": 1e-300}}), "frames.max_fps"),
        (json!({"frames": {"max_fps": 1e-6}}), "frames.max_fps"),
    ] {
        let mut m = ask.clone();
        m["type"] = json!("subscribe");
        ws.send(Message::Text(m.to_string().into())).await.unwrap();
        let refusal = next_text(&mut ws, |v| v["type"] == "reply").await;
        assert_eq!(refusal["error"]["field"], field, "{ask}: {refusal}");
    }
    // Alive: it answers a clock request and keeps sending telemetry.
    ws.send(Message::Text(
        json!({"type": "heartbeat", "client_time_ms": 1.0})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    next_text(&mut ws, |v| v["type"] == "clock").await;
    next_text(&mut ws, |v| v["type"] == "telemetry").await;
    s.handle.shutdown().await;
}

/// Finding 8: the session slept inside its telemetry arm, so an operator socket subscribed at
/// 0.2 Hz had its e-stop read only when the next telemetry was due. Now the e-stop is read and
/// carried out at once: its reply (coils zero by then) comes before the next telemetry, ten
/// seconds away at 0.1 Hz.
#[tokio::test(flavor = "multi_thread")]
async fn a_sockets_estop_acts_before_its_slow_telemetry_is_due() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let (mut op, _) = operator_ws(addr).await;
    op.send(Message::Text(
        json!({"type": "subscribe", "telemetry": {"max_hz": 0.1}})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    next_text(&mut op, |v| v["type"] == "subscribed").await;
    // Drive over the socket.
    for (id, action, body) in [
        ("r", "reset", None),
        ("t", "set_target", Some(json!({"x_um": 400, "y_um": -300}))),
        ("m", "set_mode", Some(json!({"mode": "hold"}))),
    ] {
        let mut command = json!({"type": "command", "id": id, "action": action});
        if let Some(body) = body {
            command["body"] = body;
        }
        op.send(Message::Text(command.to_string().into()))
            .await
            .unwrap();
        let reply = next_reply(&mut op, id).await;
        assert_eq!(reply["ok"], true, "{reply}");
    }
    wait_for(&s.handle, |t| t.currents_a.iter().any(|i| *i != 0.0)).await;
    // The telemetry just sent; the next is due in ten seconds.
    next_text(&mut op, |v| v["type"] == "telemetry").await;
    op.send(Message::Text(
        json!({"type": "command", "id": "stop", "action": "estop"})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let first = next_text(&mut op, |v| {
        v["type"] == "reply" || v["type"] == "telemetry"
    })
    .await;
    assert_eq!(
        first["type"], "reply",
        "the e-stop waited for the telemetry: {first}"
    );
    assert_eq!(first["ok"], true, "{first}");
    assert_eq!(commanded(&s), 0.0);
    s.handle.shutdown().await;
}

/// Finding 8, the other side: a viewer socket that floods messages (faster than its budget of
/// messages per second) is closed with 1008, and the operator's socket meanwhile answers and
/// stops at once.
#[tokio::test(flavor = "multi_thread")]
async fn a_flooding_viewer_socket_is_closed_and_the_operators_estop_stands() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let (mut op, _) = operator_ws(addr).await;
    let sessions_before = s.state.session_caps.open();
    let (viewer, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws"))
        .await
        .unwrap();
    let (mut to_server, mut from_server) = viewer.split();
    let flood = tokio::spawn(async move {
        let ask = json!({"type": "subscribe", "telemetry": {"max_hz": 1}}).to_string();
        for _ in 0..5000 {
            if to_server
                .send(Message::Text(ask.clone().into()))
                .await
                .is_err()
            {
                break;
            }
        }
    });
    // The server closes with 1008 and then reads, for up to ws::CLOSE_LINGER, what the client
    // still sends, so the close frame normally arrives; a client starved past that may see the
    // reset of the socket (its unread messages) first. Either way the session has ended.
    let closed = tokio::time::timeout(DEADLINE, async {
        while let Some(m) = from_server.next().await {
            match m {
                Ok(Message::Close(frame)) => return Ok(frame.map(|f| u16::from(f.code))),
                Ok(_) => continue,
                Err(e) => return Err(e.to_string()),
            }
        }
        Err("ended without a close frame".to_string())
    })
    .await
    .expect("the flooding socket was not closed");
    match &closed {
        Ok(code) => assert_eq!(*code, Some(1008), "closed with {closed:?}"),
        Err(e) => assert!(
            e.contains("reset") || e.contains("Connection") || e.contains("close"),
            "the socket ended so: {e}"
        ),
    }
    flood.abort();
    crate::support::wait_until("the flooding session to end", || {
        (s.state.session_caps.open() == sessions_before).then_some(())
    });
    op.send(Message::Text(
        json!({"type": "command", "id": "stop", "action": "estop"})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let reply = next_reply(&mut op, "stop").await;
    assert_eq!(reply["ok"], true, "{reply}");
    assert_eq!(commanded(&s), 0.0);
    s.handle.shutdown().await;
}

/// Finding 4, sockets: viewers holding every WebSocket place (server.max_ws_sessions and the
/// per-address share) leave the operator's reserve (server.operator_sessions) free: the
/// operator's socket opens and e-stops, and one more viewer is still refused.
#[tokio::test(flavor = "multi_thread")]
async fn viewers_holding_every_socket_leave_the_operators_reserve() {
    let mut config = test_config();
    config.server.max_ws_sessions = 6;
    config.server.max_ws_sessions_per_address = 6;
    let s = start(config).await;
    let addr = listen(&s).await;
    let mut viewers = Vec::new();
    for _ in 0..6 {
        let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws"))
            .await
            .expect("a viewer within the caps");
        viewers.push(ws);
    }
    let refused = tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws")).await;
    assert!(refused.is_err(), "a seventh viewer was let in");
    let (mut op, hello) = operator_ws(addr).await;
    assert_eq!(hello["role"], "operator", "{hello}");
    op.send(Message::Text(
        json!({"type": "command", "id": "stop", "action": "estop"})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let reply = next_reply(&mut op, "stop").await;
    assert_eq!(reply["ok"], true, "{reply}");
    drop(viewers);
    s.handle.shutdown().await;
}

/// Finding 9: the lease watchdog's stop went into the loop's queue with `try_send`, lost when
/// the queue was full. With the loop stuck on a stalled camera and its queue full, a lease
/// whose holder went silent now zeroes the coils through the gate at once, as the e-stop does.
#[tokio::test(flavor = "multi_thread")]
async fn a_lapsed_lease_zeroes_the_coils_while_the_loop_is_stuck() {
    let mut config = test_config();
    config.server.lease_timeout_s = 1.0;
    config.server.command_timeout_s = 600.0;
    // The stalled camera must not be what stops the coils: only the lapsed lease may.
    config.control_loop.frame_deadline_ms = 60_000;
    let s = start(config).await;
    let addr = listen(&s).await;
    let lease = take_lease(addr, "alice").await;
    drive(&s, addr, &lease).await;
    // Stall the loop, then fill its queue with the holder's own commands (they wait there).
    let h = holder("alice", &lease);
    let a = http(
        addr,
        "POST",
        "/api/v1/sim/faults",
        &h,
        Some(r#"{"camera_stall_ms": 600000}"#),
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.json());
    crate::support::wait_until("the camera to stall", || {
        s.sim.camera_stalled().then_some(())
    });
    let mut queued = Vec::new();
    for k in 0..80 {
        let h = h.clone();
        queued.push(tokio::spawn(async move {
            let target = format!(r#"{{"x_um": {k}, "y_um": 0}}"#);
            http(addr, "PUT", "/api/v1/target", &h, Some(&target)).await
        }));
    }
    // The holder falls silent; the lease lapses.
    crate::support::wait_until("the lease to lapse", || {
        s.state.lease.info().holder.is_none().then_some(())
    });
    crate::support::wait_until("the coils to be zeroed by the gate", || {
        (commanded(&s) == 0.0).then_some(())
    });
    assert!(
        s.handle
            .gate()
            .tripped_as()
            .is_some_and(|(kind, _)| kind == microsteer::runtime::FaultKind::OperatorLost),
        "{:?}",
        s.handle.gate().tripped_as()
    );
    for q in queued {
        q.abort();
    }
    s.handle.shutdown().await;
}

/// Findings 10 and 11, on the real `microsteer serve`.
mod process {
    use std::io::{BufRead, BufReader, Read};
    use std::process::{Child, Command, Stdio};
    use std::sync::{Arc, Mutex};

    use crate::served::drain;
    use crate::support::wait_until;

    struct Serving {
        child: Child,
        stdout: Arc<Mutex<String>>,
        stderr: Arc<Mutex<String>>,
        addr: String,
        _dir: tempfile::TempDir,
    }

    impl Drop for Serving {
        fn drop(&mut self) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }

    /// `serve` on the twin with `extra` config lines and `args`; waits until it listens.
    fn serve(extra: &str, args: &[&str], env: &[(&str, &str)]) -> Serving {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("serve.toml");
        std::fs::write(
            &config,
            format!(
                "[loop]\noverrun_limit = 10000\nframe_deadline_ms = 5000\n{extra}\n[server]\nlease_timeout_s = 60.0\n[calibration]\nfile = {:?}\n[recording]\ndata_dir = {:?}\n",
                dir.path().join("calibration.toml"),
                dir.path().join("data"),
            ),
        )
        .unwrap();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_microsteer"));
        cmd.args([
            "--config",
            config.to_str().unwrap(),
            "serve",
            "--bind",
            "127.0.0.1:0",
        ])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env("RUST_LOG", "warn")
        .env_remove("MICROSTEER_OPERATOR_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("run microsteer serve");
        let stderr = Arc::new(Mutex::new(String::new()));
        drain(child.stderr.take().unwrap(), stderr.clone());
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let stdout = Arc::new(Mutex::new(String::new()));
        let mut addr = None;
        let mut line = String::new();
        while addr.is_none() || !stdout.lock().unwrap().contains("API docs") {
            line.clear();
            assert!(
                out.read_line(&mut line).unwrap() > 0,
                "serve ended early: {}",
                stderr.lock().unwrap()
            );
            stdout.lock().unwrap().push_str(&line);
            if let Some(rest) = line.split("dashboard (viewers):").nth(1) {
                addr = Some(
                    rest.trim()
                        .trim_start_matches("http://")
                        .trim_end_matches('/')
                        .to_string(),
                );
            }
        }
        drain(out, stdout.clone());
        Serving {
            child,
            stdout,
            stderr,
            addr: addr.unwrap(),
            _dir: dir,
        }
    }

    fn signal(s: &Serving, sig: i32) {
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(s.child.id() as i32, sig) }, 0);
    }

    fn wait_exit(s: &mut Serving) -> std::process::ExitStatus {
        let child = &mut s.child;
        wait_until("the server to exit", || child.try_wait().unwrap())
    }

    const TOKEN: &str = "process-attack-token-0123";

    /// One request written as it is; the whole answer.
    fn raw_http(addr: &str, request: &str) -> String {
        use std::io::Write;
        let mut c = std::net::TcpStream::connect(addr).unwrap();
        c.write_all(request.as_bytes()).unwrap();
        let mut text = String::new();
        let _ = c.read_to_string(&mut text);
        text
    }

    /// Finding 10: `serve` printed `#token=...` even when the token came from the environment
    /// or a file (stdout may be a shared log). It prints it only when it made it.
    #[test]
    fn serve_prints_the_token_only_when_it_made_it() {
        let file_dir = tempfile::tempdir().unwrap();
        let file = file_dir.path().join("token");
        std::fs::write(&file, format!("{TOKEN}\n")).unwrap();
        for (what, args, env) in [
            (
                "the environment",
                vec![],
                vec![("MICROSTEER_OPERATOR_TOKEN", TOKEN)],
            ),
            (
                "a file",
                vec!["--operator-token-file", file.to_str().unwrap()],
                vec![],
            ),
        ] {
            let mut s = serve("", &args, &env);
            signal(&s, libc::SIGTERM);
            wait_exit(&mut s);
            let out = s.stdout.lock().unwrap().clone();
            assert!(
                !out.contains(TOKEN),
                "the token from {what} was printed: {out}"
            );
            assert!(out.contains("#token=<your operator token>"), "{out}");
        }
        let mut s = serve("", &[], &[]);
        signal(&s, libc::SIGTERM);
        wait_exit(&mut s);
        let out = s.stdout.lock().unwrap().clone();
        let made = out
            .split("#token=")
            .nth(1)
            .map(|t| t.split_whitespace().next().unwrap_or("").to_string())
            .unwrap_or_default();
        assert_eq!(
            made.len(),
            32,
            "a generated token is printed for its operator: {out}"
        );
    }

    /// Finding 11: a second SIGINT/SIGTERM segfaulted in the frame encoder (3 of 3) or was
    /// ignored. It exits at once with status 130, never by a signal of its own.
    #[test]
    fn a_second_signal_exits_at_once_and_cleanly() {
        for k in 0..3 {
            let mut s = serve("", &["--operator-token", TOKEN], &[]);
            // Viewers streaming frames at full size, so the encoders are busy when the
            // signals come, and a long-poll of the events waiting in a handler.
            let viewers = stream_frames(&s.addr, 3);
            let mut poll = std::net::TcpStream::connect(&s.addr).unwrap();
            {
                use std::io::Write;
                poll.write_all(b"GET /api/v1/events?types=path_done&wait_s=30 HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").unwrap();
            }
            let long_poll = std::thread::spawn(move || {
                let mut sink = Vec::new();
                let _ = poll.read_to_end(&mut sink);
            });
            // A round trip after it: the server has read the long-poll by now.
            let status = raw_http(
                &s.addr,
                "GET /api/v1/status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
            );
            assert!(status.starts_with("HTTP/1.1 200"), "{status}");
            signal(&s, libc::SIGTERM);
            wait_until("the first signal to be taken", || {
                s.stderr
                    .lock()
                    .unwrap()
                    .contains("coils zeroed")
                    .then_some(())
            });
            signal(
                &s,
                if k % 2 == 0 {
                    libc::SIGINT
                } else {
                    libc::SIGTERM
                },
            );
            let status = wait_exit(&mut s);
            use std::os::unix::process::ExitStatusExt;
            assert_eq!(
                status.signal(),
                None,
                "ended by a signal: {status:?}: {}",
                s.stderr.lock().unwrap()
            );
            let log = s.stderr.lock().unwrap().clone();
            // The second signal ends it, not the ordinary shutdown the first one started
            // (which the long-poll and the streams hold up to the drain's end).
            assert!(
                status.code() == Some(130)
                    || (status.code() == Some(0) && log.contains("did not drain")),
                "{status:?}: {log}"
            );
            assert!(
                log.contains("again: exiting at once") || status.code() == Some(0),
                "{log}"
            );
            drop(viewers);
            let _ = long_poll.join();
        }
    }

    /// `n` WebSocket viewers asking for every frame at full size, each read on a thread of
    /// its own until the server goes away; once each has its first frame.
    fn stream_frames(addr: &str, n: usize) -> Vec<std::thread::JoinHandle<()>> {
        use tokio_tungstenite::tungstenite::{self, Message};
        let (first_tx, first_rx) = std::sync::mpsc::channel();
        let readers = (0..n)
            .map(|_| {
                let url = format!("ws://{addr}/api/v1/ws");
                let first = first_tx.clone();
                std::thread::spawn(move || {
                    let Ok((mut ws, _)) = tungstenite::connect(url) else {
                        return;
                    };
                    let ask = r#"{"type": "subscribe", "frames": {"scale": 1.0, "max_fps": 30}}"#;
                    if ws.send(Message::Text(ask.into())).is_err() {
                        return;
                    }
                    let mut told = false;
                    while let Ok(m) = ws.read() {
                        if !told && matches!(m, Message::Binary(_)) {
                            let _ = first.send(());
                            told = true;
                        }
                    }
                })
            })
            .collect();
        for _ in 0..n {
            first_rx
                .recv_timeout(crate::support::DEADLINE)
                .expect("a viewer's first frame");
        }
        readers
    }

    /// Finding 11: dropping the runtime waited for blocking work (the start-up authority map,
    /// viewers' field maps), so the process took ~10 s or more to exit. With a blocking job
    /// stuck for ten minutes (the twin's `blocking_stall_ms`), the start-up authority map and a
    /// 256x192 field map in flight, SIGTERM still ends the process, with success, the coils
    /// zeroed first.
    #[test]
    fn the_process_exits_whatever_blocking_work_is_in_flight() {
        let mut s = serve("speed_schedule = true", &["--operator-token", TOKEN], &[]);
        let addr = s.addr.clone();
        let stuck = raw_http(
            &addr,
            &format!("POST /api/v1/lease HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nContent-Length: 0\r\n\r\n"),
        );
        let lease = stuck
            .split("\"lease_id\":\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .expect("a lease")
            .to_string();
        let body = r#"{"blocking_stall_ms": 600000}"#;
        let injected = raw_http(
            &addr,
            &format!("POST /api/v1/sim/faults HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nAuthorization: Bearer {TOKEN}\r\nX-Microsteer-Lease: {lease}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}", body.len()),
        );
        assert!(injected.starts_with("HTTP/1.1 200"), "{injected}");
        std::thread::spawn(move || {
            if let Ok(mut c) = std::net::TcpStream::connect(&addr) {
                use std::io::Write;
                let _ = c.write_all(b"GET /api/v1/fieldmap?currents=0.8,0.2,0,0&grid=256,192 HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
                let mut sink = Vec::new();
                let _ = c.read_to_end(&mut sink);
            }
        });
        signal(&s, libc::SIGTERM);
        let status = wait_exit(&mut s);
        let log = s.stderr.lock().unwrap().clone();
        assert!(status.success(), "{status:?}: {log}");
        assert!(log.contains("SIGTERM: coils zeroed (confirmed"), "{log}");
    }
}
