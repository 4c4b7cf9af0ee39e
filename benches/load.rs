//! Load benchmark (issues 6 and 16): the real server binary on the twin at 30 Hz, WebSocket
//! viewers and operators and REST polling on loopback. Reports the loop's period and jitter
//! (p50/p99, goal: p99 jitter under 1 ms), frames and bytes per viewer and in all, the server
//! process's CPU, and the e-stop's latency idle and under the load (issue 11 item 7: request
//! to the driver's confirmed zero, p50/p99, goal p99 < 2 ms), with clients flooding the cost map.
//!
//! Run: `cargo bench --bench load` (MICROSTEER_LOAD_SECONDS, default 20; MICROSTEER_LOAD_VIEWERS,
//! default 50; MICROSTEER_LOAD_OPERATORS, default 0; MICROSTEER_LOAD_VIEWER_FULL=1 makes every
//! viewer subscribe to full-size frames at 30 fps, what every client got before per-client
//! streams; MICROSTEER_LOAD_ESTOPS, default 30 each idle and loaded; MICROSTEER_LOAD_COSTMAP_FLOOD,
//! default 20 clients). Issue 16's figures: 200 viewers + 2 operators, with and without
//! MICROSTEER_LOAD_VIEWER_FULL. A baseline: MICROSTEER_LOAD_BIN (its binary) and MICROSTEER_LOAD_DIR
//! (its checkout, where it finds its config/sim.toml). Not a pass/fail test: it prints what it
//! measured.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A minimal HTTP/1.1 GET (the server closes after answering).
fn http_get(port: u16, path: &str) -> Option<String> {
    http(port, "GET", path, "", None).map(|(_, body)| body)
}

/// A minimal HTTP/1.1 request with extra header lines `headers` (each ending in CRLF) and an
/// optional JSON body; the status and the body.
fn http(
    port: u16,
    method: &str,
    path: &str,
    headers: &str,
    body: Option<&str>,
) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n{headers}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let status = text.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, http_body(&text)?))
}

fn http_body(text: &str) -> Option<String> {
    let body = text.split_once("\r\n\r\n")?.1.to_string();
    // A chunked body: take the JSON between the first chunk header and the end.
    if text
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        let mut out = String::new();
        let mut rest = body.as_str();
        while let Some((size, tail)) = rest.split_once("\r\n") {
            let n = usize::from_str_radix(size.trim(), 16).ok()?;
            if n == 0 {
                break;
            }
            out.push_str(&tail[..n]);
            rest = &tail[n + 2..];
        }
        return Some(out);
    }
    Some(body)
}

const TOKEN: &str = "load-test-token-16c";
/// What the dashboard page asks for: telemetry with only the parts whose revision moved.
const CHANGES_ONLY: &str = r#"{"type":"subscribe","telemetry":{"changes_only":true}}"#;

/// Header lines for commands from operator `client`, which takes the lease over first.
fn operator_headers(port: u16, client: &str) -> String {
    let auth = format!("Authorization: Bearer {TOKEN}\r\nX-Microsteer-Client: {client}\r\n");
    let lease = http(
        port,
        "POST",
        "/api/v1/lease",
        &auth,
        Some(r#"{"take_over":true}"#),
    )
    .and_then(|(_, b)| serde_json::from_str::<Value>(&b).ok())
    .and_then(|v| v["lease_id"].as_str().map(str::to_string))
    .expect("take the lease");
    let h = format!("{auth}X-Microsteer-Lease: {lease}\r\n");
    h
}

/// `n` emergency stops, each from a driving rig (reset, a target, hold, the coils on): the
/// server's own latency (request in to the driver's confirmed zero, `latency_ms` of the reply)
/// and the round trip seen here [ms].
fn estop_latencies(port: u16, n: usize) -> Vec<(f64, f64)> {
    let h = operator_headers(port, "estop-bench");
    let coils_on = || {
        http_get(port, "/api/v1/status")
            .and_then(|b| serde_json::from_str::<Value>(&b).ok())
            .is_some_and(|v| {
                v["currents_a"]
                    .as_array()
                    .is_some_and(|a| a.iter().any(|i| i.as_f64().unwrap_or(0.0) != 0.0))
            })
    };
    let mut out = Vec::new();
    for k in 0..n {
        http(port, "POST", "/api/v1/reset", &h, None);
        let x = if k % 2 == 0 { 300 } else { -300 };
        let target = format!(r#"{{"x_um":{x},"y_um":200}}"#);
        http(port, "PUT", "/api/v1/target", &h, Some(&target));
        http(port, "PUT", "/api/v1/mode", &h, Some(r#"{"mode":"hold"}"#));
        let asked = Instant::now();
        while !coils_on() && asked.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        let sent = Instant::now();
        let answer = http(
            port,
            "POST",
            "/api/v1/estop",
            &h,
            Some(r#"{"reason":"bench"}"#),
        );
        let round_trip_ms = sent.elapsed().as_secs_f64() * 1e3;
        if let Some((200, body)) = answer {
            if let Some(ms) = serde_json::from_str::<Value>(&body)
                .ok()
                .and_then(|v| v["latency_ms"].as_f64())
            {
                out.push((ms, round_trip_ms));
            }
        }
    }
    out
}

/// A working scene, as an operator sets one up: the Circle preset (24 waypoints), three
/// obstacles, and Go; telemetry then carries a path and obstacles as in use.
fn set_scene(port: u16) {
    let h = operator_headers(port, "scene-bench");
    http(port, "POST", "/api/v1/reset", &h, None);
    let preset = r#"{"name":"circle","size_um":400}"#;
    http(port, "POST", "/api/v1/waypoints/preset", &h, Some(preset));
    for (x, y) in [(-600, 300), (600, -300), (0, 500)] {
        let o = format!(r#"{{"x_um":{x},"y_um":{y},"radius_um":60,"boundary_um":40}}"#);
        http(port, "POST", "/api/v1/obstacles", &h, Some(&o));
    }
    http(port, "POST", "/api/v1/go", &h, None);
}

/// The `p` quantile (0..1) of `xs`, nearest rank.
fn quantile(xs: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of the whole line (utime, stime) are 12 and 13 after the name.
    Some(fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?)
}

/// The binary under test: this build's, or MICROSTEER_LOAD_BIN (a baseline).
fn binary() -> String {
    std::env::var("MICROSTEER_LOAD_BIN")
        .unwrap_or_else(|_| env!("CARGO_BIN_EXE_microsteer").to_string())
}

/// The wall clock, Unix epoch [ns].
fn unix_ns() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0)
}

/// Start `serve` on `port` with its stderr piped; wait until it answers.
fn start_server(port: u16, stderr: Stdio) -> Child {
    let child = Command::new(binary())
        .args([
            "serve",
            "--bind",
            &format!("127.0.0.1:{port}"),
            "--operator-token",
            TOKEN,
        ])
        // A baseline binary runs in its own checkout (MICROSTEER_LOAD_DIR), with the
        // config/sim.toml it knows.
        .current_dir(
            std::env::var("MICROSTEER_LOAD_DIR")
                .unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string()),
        )
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("start the server");
    let started = Instant::now();
    while http_get(port, "/api/v1/status").is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the server did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    child
}

/// The anonymous floods of issue 24 until `deadline`: viewer sockets with their own frame
/// settings, and field maps asked for as fast as they come. Returns the tasks.
fn attack_floods(
    runtime: &tokio::runtime::Handle,
    port: u16,
    deadline: Instant,
    fieldmaps: Arc<AtomicU64>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = Vec::new();
    for k in 0..60u32 {
        tasks.push(runtime.spawn(async move {
            let Ok((mut ws, _)) =
                tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{port}/api/v1/ws")).await
            else {
                return;
            };
            use futures_util::SinkExt;
            let scale = [1.0, 0.5, 0.25][k as usize % 3];
            for fps in [0, 30] {
                let ask = format!(
                    r#"{{"type":"subscribe","frames":{{"scale":{scale},"quality":{},"max_fps":{fps}}}}}"#,
                    20 + k
                );
                let _ = ws
                    .send(tokio_tungstenite::tungstenite::Message::Text(ask.into()))
                    .await;
            }
            while Instant::now() < deadline {
                if tokio::time::timeout(Duration::from_millis(500), ws.next())
                    .await
                    .is_ok_and(|m| m.is_none())
                {
                    break;
                }
            }
        }));
    }
    for c in 0..8u32 {
        let fieldmaps = fieldmaps.clone();
        tasks.push(runtime.spawn_blocking(move || {
            let mut k = 0u32;
            while Instant::now() < deadline {
                k += 1;
                let path = format!(
                    "/api/v1/fieldmap?currents=0.{},0.{},0,0&grid=256,192",
                    c % 9 + 1,
                    k % 9 + 1
                );
                if let Some((200, _)) = http(port, "GET", &path, "", None) {
                    fieldmaps.fetch_add(1, Ordering::Relaxed);
                }
            }
        }));
    }
    tasks
}

/// SIGTERM to the coils' zero, `n` times, each on a fresh server under the attack floods:
/// (the stderr line read here [ms], the server's own stamp where it prints one [ms]).
fn sigterm_latencies(n: usize) -> Vec<(f64, Option<f64>)> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut out = Vec::new();
    for _ in 0..n {
        let port = free_port();
        let mut child = start_server(port, Stdio::piped());
        let mut err = child.stderr.take().unwrap();
        let (line_tx, line_rx) = std::sync::mpsc::channel::<(Instant, String)>();
        std::thread::spawn(move || {
            let mut text = String::new();
            let mut buf = [0u8; 4096];
            while let Ok(k) = err.read(&mut buf) {
                if k == 0 {
                    break;
                }
                text.push_str(&String::from_utf8_lossy(&buf[..k]));
                if text.contains("coils zeroed") {
                    let _ = line_tx.send((Instant::now(), text.clone()));
                    text.clear();
                }
            }
        });
        let h = operator_headers(port, "sigterm-bench");
        http(
            port,
            "PUT",
            "/api/v1/target",
            &h,
            Some(r#"{"x_um":300,"y_um":200}"#),
        );
        http(port, "PUT", "/api/v1/mode", &h, Some(r#"{"mode":"hold"}"#));
        let deadline = Instant::now() + Duration::from_secs(3);
        let tasks = attack_floods(
            runtime.handle(),
            port,
            deadline,
            Arc::new(AtomicU64::new(0)),
        );
        std::thread::sleep(Duration::from_secs(2));
        let sent = Instant::now();
        let sent_ns = unix_ns();
        let _ = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status();
        if let Ok((seen, line)) = line_rx.recv_timeout(Duration::from_secs(10)) {
            let stamped = line
                .split("unix_ns=")
                .nth(1)
                .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
                .and_then(|d| d.parse::<u128>().ok())
                .map(|ns| ns.saturating_sub(sent_ns) as f64 / 1e6);
            out.push((seen.duration_since(sent).as_secs_f64() * 1e3, stamped));
        }
        let _ = child.wait();
        for t in tasks {
            t.abort();
        }
    }
    out
}

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        // SIGTERM: the server zeroes the coils and exits.
        let _ = Command::new("kill").arg(self.0.id().to_string()).status();
        let _ = self.0.wait();
    }
}

fn main() {
    let seconds: f64 = std::env::var("MICROSTEER_LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let viewers: usize = std::env::var("MICROSTEER_LOAD_VIEWERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    let operators: usize = std::env::var("MICROSTEER_LOAD_OPERATORS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let viewers_full = std::env::var("MICROSTEER_LOAD_VIEWER_FULL").is_ok_and(|v| v == "1");
    let estops: usize = std::env::var("MICROSTEER_LOAD_ESTOPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let flooders: usize = std::env::var("MICROSTEER_LOAD_COSTMAP_FLOOD")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let pollers = 4usize;
    let attack = std::env::var("MICROSTEER_LOAD_ATTACK").is_ok_and(|v| v == "1");
    let sigterms: usize = std::env::var("MICROSTEER_LOAD_SIGTERMS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let port = free_port();
    let server = Server(start_server(port, Stdio::null()));
    let pid = server.0.id();
    std::thread::sleep(Duration::from_secs(1));
    // The e-stop on an idle server first; again below under the load.
    let estop_idle = estop_latencies(port, estops);
    set_scene(port);

    let frames = Arc::new(AtomicU64::new(0));
    let telemetry = Arc::new(AtomicU64::new(0));
    let bytes = Arc::new(AtomicU64::new(0));
    let telemetry_bytes = Arc::new(AtomicU64::new(0));
    let per_viewer: Arc<Vec<AtomicU64>> =
        Arc::new((0..viewers).map(|_| AtomicU64::new(0)).collect());
    let operator_frames = Arc::new(AtomicU64::new(0));
    let operator_bytes = Arc::new(AtomicU64::new(0));
    let polls = Arc::new(AtomicU64::new(0));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let cpu_start = cpu_ticks(pid).unwrap_or(0);
    let wall_start = Instant::now();
    let mut timing_samples: Vec<Value> = Vec::new();
    let costmaps = Arc::new(AtomicU64::new(0));
    let estop_loaded = Arc::new(std::sync::Mutex::new(Vec::new()));
    let loop_faults = Arc::new(AtomicU64::new(0));
    let fieldmaps = Arc::new(AtomicU64::new(0));
    runtime.block_on(async {
        let mut tasks = Vec::new();
        // The loop's camera-deadline and overrun faults, as events on a watching socket.
        let faults = loop_faults.clone();
        tasks.push(tokio::spawn(async move {
            let Ok((mut ws, _)) =
                tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{port}/api/v1/ws")).await
            else {
                return;
            };
            use futures_util::SinkExt;
            let _ = ws
                .send(tokio_tungstenite::tungstenite::Message::Text(
                    r#"{"type":"subscribe","frames":{"max_fps":0}}"#.into(),
                ))
                .await;
            while Instant::now() < deadline {
                if let Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(t)))) =
                    tokio::time::timeout(Duration::from_millis(500), ws.next()).await
                {
                    if t.contains("\"type\":\"event\"")
                        && (t.contains("camera_failed") || t.contains("loop_overrun"))
                    {
                        faults.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }));
        if attack {
            tasks.extend(attack_floods(
                &tokio::runtime::Handle::current(),
                port,
                deadline,
                fieldmaps.clone(),
            ));
        }
        for v in 0..viewers {
            let (frames, telemetry, bytes, telemetry_bytes, per_viewer) = (
                frames.clone(),
                telemetry.clone(),
                bytes.clone(),
                telemetry_bytes.clone(),
                per_viewer.clone(),
            );
            tasks.push(tokio::spawn(async move {
                let Ok((mut ws, _)) =
                    tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{port}/api/v1/ws"))
                        .await
                else {
                    return;
                };
                // As the page does: changes-only telemetry; or, as every client got before
                // per-client streams, full frames at 30 fps and whole telemetry.
                use futures_util::SinkExt;
                let ask = if viewers_full {
                    r#"{"type":"subscribe","frames":{"scale":1,"max_fps":30}}"#
                } else {
                    CHANGES_ONLY
                };
                let _ = ws
                    .send(tokio_tungstenite::tungstenite::Message::Text(ask.into()))
                    .await;
                while Instant::now() < deadline {
                    match tokio::time::timeout(Duration::from_millis(500), ws.next()).await {
                        Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Binary(b)))) => {
                            frames.fetch_add(1, Ordering::Relaxed);
                            per_viewer[v].fetch_add(1, Ordering::Relaxed);
                            bytes.fetch_add(b.len() as u64, Ordering::Relaxed);
                        }
                        Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(t)))) => {
                            if t.contains("\"type\":\"telemetry\"") {
                                telemetry.fetch_add(1, Ordering::Relaxed);
                                telemetry_bytes.fetch_add(t.len() as u64, Ordering::Relaxed);
                            }
                            bytes.fetch_add(t.len() as u64, Ordering::Relaxed);
                        }
                        Ok(Some(Ok(_))) | Err(_) => {}
                        _ => break,
                    }
                }
            }));
        }
        for _ in 0..operators {
            let (frames, bytes) = (operator_frames.clone(), operator_bytes.clone());
            tasks.push(tokio::spawn(async move {
                use tokio_tungstenite::tungstenite::client::IntoClientRequest;
                let mut request = format!("ws://127.0.0.1:{port}/api/v1/ws")
                    .into_client_request()
                    .unwrap();
                request.headers_mut().insert(
                    "sec-websocket-protocol",
                    "microsteer.v1, bearer.load-test-token-16c".parse().unwrap(),
                );
                let Ok((mut ws, _)) = tokio_tungstenite::connect_async(request).await else {
                    return;
                };
                use futures_util::SinkExt;
                let _ = ws
                    .send(tokio_tungstenite::tungstenite::Message::Text(
                        CHANGES_ONLY.into(),
                    ))
                    .await;
                while Instant::now() < deadline {
                    match tokio::time::timeout(Duration::from_millis(500), ws.next()).await {
                        Ok(Some(Ok(m))) => {
                            if m.is_binary() {
                                frames.fetch_add(1, Ordering::Relaxed);
                            }
                            bytes.fetch_add(m.len() as u64, Ordering::Relaxed);
                        }
                        Err(_) => {}
                        _ => break,
                    }
                }
            }));
        }
        // Anonymous clients asking for the cost map as fast as it comes.
        for _ in 0..flooders {
            let costmaps = costmaps.clone();
            tasks.push(tokio::task::spawn_blocking(move || {
                while Instant::now() < deadline {
                    if http_get(port, "/api/v1/costmap").is_some() {
                        costmaps.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }));
        }
        // The e-stops under load, once the viewers are in.
        let sampled = estop_loaded.clone();
        tasks.push(tokio::task::spawn_blocking(move || {
            std::thread::sleep(Duration::from_secs_f64((seconds / 10.0).clamp(0.5, 2.0)));
            *sampled.lock().unwrap() = estop_latencies(port, estops);
        }));
        for _ in 0..pollers {
            let polls = polls.clone();
            tasks.push(tokio::task::spawn_blocking(move || {
                while Instant::now() < deadline {
                    if http_get(port, "/api/v1/status").is_some() {
                        polls.fetch_add(1, Ordering::Relaxed);
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            }));
        }
        // The server's own period statistics cover its last 300 ticks (10 s at 30 Hz).
        while Instant::now() < deadline {
            tokio::time::sleep(Duration::from_secs_f64((seconds / 4.0).clamp(1.0, 10.0))).await;
            if let Some(v) = tokio::task::spawn_blocking(move || http_get(port, "/api/v1/status"))
                .await
                .ok()
                .flatten()
                .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            {
                timing_samples.push(v["timing"].clone());
            }
        }
        for t in tasks {
            let _ = t.await;
        }
    });
    let wall = wall_start.elapsed().as_secs_f64();
    let cpu = cpu_ticks(pid)
        .unwrap_or(cpu_start)
        .saturating_sub(cpu_start) as f64
        / 100.0;
    drop(server);

    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let worst = |k: &str| {
        timing_samples
            .iter()
            .map(|t| f(t, k))
            .fold(f64::NAN, f64::max)
    };
    let median = |k: &str| {
        let mut xs: Vec<f64> = timing_samples
            .iter()
            .map(|t| f(t, k))
            .filter(|x| x.is_finite())
            .collect();
        xs.sort_by(f64::total_cmp);
        xs.get(xs.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let counts: Vec<u64> = per_viewer
        .iter()
        .map(|c| c.load(Ordering::Relaxed))
        .collect();
    let (min_f, max_f) = (
        counts.iter().min().copied().unwrap_or(0),
        counts.iter().max().copied().unwrap_or(0),
    );
    let setting = if viewers_full {
        "full size at 30 fps with whole telemetry (as before per-client streams)"
    } else {
        "the viewer default (half size, 10 fps) with changes-only telemetry"
    };
    let attacks = if attack {
        " + the anonymous attack floods (60 sockets with their own frame settings, 8 clients flooding 256x192 field maps)"
    } else {
        ""
    };
    println!("load benchmark ({}): {viewers} WebSocket viewers at {setting} + {operators} operators + {pollers} REST pollers (10 Hz each) + {flooders} clients flooding GET /costmap{attacks}, {wall:.1} s, loop at 30 Hz on the twin (simulated)", binary());
    println!("| measure | value |");
    println!("| --- | --- |");
    println!(
        "| loop period p50 (median of windows) | {:.3} ms |",
        median("period_p50_ms")
    );
    println!(
        "| loop period p99 (worst window) | {:.3} ms |",
        worst("period_p99_ms")
    );
    println!(
        "| loop period jitter p99 (worst window), goal < 1 ms | {:.3} ms |",
        worst("jitter_p99_ms")
    );
    println!(
        "| loop processing per tick (last) | {:.3} ms |",
        timing_samples
            .last()
            .map_or(f64::NAN, |t| f(t, "processing_ms"))
    );
    println!(
        "| frames per viewer per second (mean; min..max viewer) | {:.1} ({:.1}..{:.1}) |",
        frames.load(Ordering::Relaxed) as f64 / viewers as f64 / wall,
        min_f as f64 / wall,
        max_f as f64 / wall
    );
    println!(
        "| telemetry messages per viewer per second | {:.1} |",
        telemetry.load(Ordering::Relaxed) as f64 / viewers as f64 / wall
    );
    println!(
        "| telemetry bytes per viewer per second (mean message) | {:.1} kB/s ({:.0} B) |",
        telemetry_bytes.load(Ordering::Relaxed) as f64 / viewers.max(1) as f64 / wall / 1e3,
        telemetry_bytes.load(Ordering::Relaxed) as f64
            / telemetry.load(Ordering::Relaxed).max(1) as f64
    );
    println!(
        "| REST polls answered per second | {:.1} |",
        polls.load(Ordering::Relaxed) as f64 / wall
    );
    println!(
        "| bytes per viewer per second | {:.1} kB/s |",
        bytes.load(Ordering::Relaxed) as f64 / viewers.max(1) as f64 / wall / 1e3
    );
    println!(
        "| bytes sent to viewers per second, in all | {:.1} MB/s |",
        bytes.load(Ordering::Relaxed) as f64 / wall / 1e6
    );
    if operators > 0 {
        println!(
            "| operator frames per second (mean) | {:.1} |",
            operator_frames.load(Ordering::Relaxed) as f64 / operators as f64 / wall
        );
        println!(
            "| bytes per operator per second | {:.1} kB/s |",
            operator_bytes.load(Ordering::Relaxed) as f64 / operators as f64 / wall / 1e3
        );
    }
    println!(
        "| GET /costmap answered per second (the flood) | {:.1} |",
        costmaps.load(Ordering::Relaxed) as f64 / wall
    );
    println!(
        "| server CPU (user + system) | {:.0} % of one core |",
        cpu / wall * 100.0
    );
    println!(
        "| camera-deadline and overrun faults latched by the loop, goal 0 | {} |",
        loop_faults.load(Ordering::Relaxed)
    );
    if attack {
        println!(
            "| field maps answered per second (the flood) | {:.2} |",
            fieldmaps.load(Ordering::Relaxed) as f64 / wall
        );
    }
    // Before the safety gate the e-stop went through the loop's queue: one tick, 33.3 ms at
    // 30 Hz, at best.
    let loaded = estop_loaded.lock().unwrap().clone();
    for (what, samples) in [("idle", &estop_idle), ("under the load above", &loaded)] {
        let server: Vec<f64> = samples.iter().map(|s| s.0).collect();
        let trip: Vec<f64> = samples.iter().map(|s| s.1).collect();
        println!(
            "| e-stop, {what}: request to coils zero p50 / p99 ({} stops), goal p99 < 2 ms (one frame: 33.3 ms) | {:.3} / {:.3} ms |",
            samples.len(),
            quantile(&server, 0.5),
            quantile(&server, 0.99)
        );
        println!(
            "| e-stop, {what}: round trip seen by the client p50 / p99 | {:.3} / {:.3} ms |",
            quantile(&trip, 0.5),
            quantile(&trip, 0.99)
        );
    }
    if sigterms > 0 {
        let samples = sigterm_latencies(sigterms);
        let seen: Vec<f64> = samples.iter().map(|s| s.0).collect();
        let stamped: Vec<f64> = samples.iter().filter_map(|s| s.1).collect();
        println!(
            "| SIGTERM to the 'coils zeroed' line read here, under the attack floods, p50 / p99 ({} starts) | {:.1} / {:.1} ms |",
            samples.len(),
            quantile(&seen, 0.5),
            quantile(&seen, 0.99)
        );
        if !stamped.is_empty() {
            println!(
                "| SIGTERM to the coils' zero by the server's own clock, p50 / p99, goal p99 <= 100 ms | {:.2} / {:.2} ms |",
                quantile(&stamped, 0.5),
                quantile(&stamped, 0.99)
            );
        }
    }
}
