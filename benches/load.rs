//! Load benchmark (issues 6 and 16): the real server binary on the twin at 30 Hz, WebSocket
//! viewers and operators and REST polling on loopback. Reports the loop's period and jitter
//! (p50/p99, goal: p99 jitter under 1 ms), frames and bytes per viewer and in all, and the
//! server process's CPU.
//!
//! Run: `cargo bench --bench load` (MICROSTEER_LOAD_SECONDS, default 20; MICROSTEER_LOAD_VIEWERS,
//! default 50; MICROSTEER_LOAD_OPERATORS, default 0; MICROSTEER_LOAD_VIEWER_FULL=1 makes every
//! viewer subscribe to full-size frames at 30 fps, what every client got before per-client
//! streams). Issue 16's figures: 200 viewers + 2 operators, with and without
//! MICROSTEER_LOAD_VIEWER_FULL. Not a pass/fail test: it prints what it measured.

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
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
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

fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of the whole line (utime, stime) are 12 and 13 after the name.
    Some(fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?)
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
    let pollers = 4usize;
    let port = free_port();
    let server = Server(
        Command::new(env!("CARGO_BIN_EXE_microsteer"))
            .args([
                "serve",
                "--bind",
                &format!("127.0.0.1:{port}"),
                "--operator-token",
                "load-test-token-16c",
            ])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start the server"),
    );
    let pid = server.0.id();
    let started = Instant::now();
    while http_get(port, "/api/v1/status").is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the server did not start"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(1));

    let frames = Arc::new(AtomicU64::new(0));
    let telemetry = Arc::new(AtomicU64::new(0));
    let bytes = Arc::new(AtomicU64::new(0));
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
    runtime.block_on(async {
        let mut tasks = Vec::new();
        for v in 0..viewers {
            let (frames, telemetry, bytes, per_viewer) = (
                frames.clone(),
                telemetry.clone(),
                bytes.clone(),
                per_viewer.clone(),
            );
            tasks.push(tokio::spawn(async move {
                let Ok((mut ws, _)) =
                    tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{port}/api/v1/ws"))
                        .await
                else {
                    return;
                };
                if viewers_full {
                    use futures_util::SinkExt;
                    let full = r#"{"type":"subscribe","frames":{"scale":1,"max_fps":30}}"#;
                    let _ = ws
                        .send(tokio_tungstenite::tungstenite::Message::Text(full.into()))
                        .await;
                }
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
        "full size at 30 fps (as before per-client streams)"
    } else {
        "the viewer default (half size, 10 fps)"
    };
    println!("load benchmark: {viewers} WebSocket viewers at {setting} + {operators} operators + {pollers} REST pollers (10 Hz each), {wall:.1} s, loop at 30 Hz on the twin (simulated)");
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
        "| server CPU (user + system) | {:.0} % of one core |",
        cpu / wall * 100.0
    );
}
