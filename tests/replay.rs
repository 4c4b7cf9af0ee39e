//! Replay reads and downloads against the real `microsteer serve` (a subprocess of the test
//! build on the twin, on loopback, with a data directory of its own):
//!
//! - a dozen concurrent anonymous replay reads (frames, `samples.csv`, the timeline) of a large
//!   recorded run raise the server's memory by a bounded amount relative to one read of each
//!   (issue 24 finding 5: they raised it by 866 MB when every read took the whole file);
//! - the download of a run still recording is a whole MCAP file the `mcap` crate reads through
//!   its summary and chunk indexes, the file on disk untouched; a run cut off by `kill -9`
//!   (SIGKILL, mid-run) is repaired at the next start and reads the same way (issue 29 item 5;
//!   the Python `mcap` package reads both in `clients/python/tests`).
//!
//! Memory is measured from `/proc/<pid>/status` of the server process: its peak resident set
//! (`VmHWM`, reset through `/proc/<pid>/clear_refs` just before the reads) less its resident set
//! then. One read and twelve run in two fresh server processes, so memory one phase freed and
//! the allocator kept cannot hide the other's. Resident memory does not depend on how busy the
//! machine is (CPU time does), and the bound is generous: twelve reads may cost three times one
//! read of each kind plus 64 MB for the rest of the process (the twin keeps running, its
//! camera and encoder allocate as it goes). `MICROSTEER_BIN` runs it against another build
//! (the figures before the change were measured so).

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use microsteer::recording::catalog::{Catalog, NewRun, RunEnd};
use microsteer::recording::mcap_file::{self, RunFile};
use microsteer::recording::tick_record::TickRecord;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

use crate::support::wait_until;

const TOKEN: &str = "replay-test-operator-token";

fn binary() -> PathBuf {
    std::env::var_os("MICROSTEER_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_microsteer")))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One HTTP/1.1 answer.
struct Answer {
    status: u16,
    headers: String,
    body: Vec<u8>,
}

impl Answer {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }

    fn header(&self, name: &str) -> Option<String> {
        self.headers.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim()
                .eq_ignore_ascii_case(name)
                .then(|| v.trim().to_string())
        })
    }
}

/// A request (Connection: close), read to its end; a chunked body is decoded. `None` when the
/// connection failed or the answer was cut (a chunked body without its last chunk).
fn http(
    port: u16,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> Option<Answer> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(crate::support::DEADLINE)).ok()?;
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    req.push_str(body);
    s.write_all(req.as_bytes()).ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n")?;
    let headers = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = headers.split_whitespace().nth(1)?.parse().ok()?;
    let mut rest = &raw[split + 4..];
    let chunked = headers
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked");
    let body = if chunked {
        let mut out = Vec::new();
        loop {
            let line_end = rest.windows(2).position(|w| w == b"\r\n")?;
            let size =
                usize::from_str_radix(std::str::from_utf8(&rest[..line_end]).ok()?.trim(), 16)
                    .ok()?;
            rest = &rest[line_end + 2..];
            if size == 0 {
                break out;
            }
            out.extend_from_slice(rest.get(..size)?);
            rest = rest.get(size + 2..)?;
        }
    } else {
        rest.to_vec()
    };
    Some(Answer {
        status,
        headers,
        body,
    })
}

fn get(port: u16, path: &str) -> Option<Answer> {
    http(port, "GET", path, &[], "")
}

/// `microsteer serve` on the twin with `data` as its data directory.
struct Served {
    child: Child,
    port: u16,
}

impl Served {
    fn start(dir: &Path, data: &Path) -> Served {
        let config = dir.join("serve.toml");
        std::fs::write(
            &config,
            format!(
                "[loop]\noverrun_limit = 10000\nframe_deadline_ms = 5000\nspeed_schedule = false\n\
                 [server]\nlease_timeout_s = 60.0\n[calibration]\nfile = {:?}\n",
                dir.join("calibration.toml")
            ),
        )
        .unwrap();
        let port = free_port();
        let log = std::fs::File::create(dir.join(format!("serve-{port}.log"))).unwrap();
        let child = Command::new(binary())
            .arg("--config")
            .arg(&config)
            .args(["serve", "--bind", &format!("127.0.0.1:{port}")])
            .args(["--operator-token", TOKEN])
            .arg("--data-dir")
            .arg(data)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("run microsteer serve");
        let mut served = Served { child, port };
        wait_until("the server to answer", || {
            assert!(served.child.try_wait().unwrap().is_none(), "serve exited");
            get(port, "/api/v1/runs")
                .filter(|a| a.status == 200)
                .map(|_| ())
        });
        served
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// An operator's request with the lease `lease`.
    fn operator(&self, method: &str, path: &str, lease: Option<&str>, body: Value) -> Answer {
        let auth = format!("Bearer {TOKEN}");
        let mut headers = vec![
            ("Authorization", auth.as_str()),
            ("X-Microsteer-Client", "replay-test"),
            ("Content-Type", "application/json"),
        ];
        if let Some(l) = lease {
            headers.push(("X-Microsteer-Lease", l));
        }
        http(self.port, method, path, &headers, &body.to_string()).expect("an answer")
    }

    fn kill9(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A field of `/proc/<pid>/status` [kB].
fn proc_status_kb(pid: u32, field: &str) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no {field} in /proc/{pid}/status"))
}

/// The memory `f` costs the server [MB]: its peak resident set during `f` less its resident
/// set before. The peak is the kernel's (`VmHWM`, reset first); where it cannot be reset, the
/// resident set is sampled while `f` runs.
fn memory_cost_mb(pid: u32, f: impl FnOnce()) -> f64 {
    let reset = std::fs::write(format!("/proc/{pid}/clear_refs"), "5").is_ok();
    let before = proc_status_kb(pid, "VmRSS");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sampler = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut peak = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                peak = peak.max(proc_status_kb(pid, "VmRSS"));
                std::thread::sleep(Duration::from_millis(2));
            }
            peak
        })
    };
    f();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sampled = sampler.join().unwrap();
    let peak = if reset {
        proc_status_kb(pid, "VmHWM").max(sampled)
    } else {
        sampled
    };
    peak.saturating_sub(before) as f64 / 1024.0
}

/// What a large run holds.
struct BigRun {
    id: i64,
    ticks: u64,
    frames: u64,
    /// The last frame's JPEG.
    last_frame: Vec<u8>,
    size_bytes: u64,
}

/// A tick record as the recorder writes it.
fn tick_record(k: u64) -> TickRecord {
    let t = k as f64 / 30.0;
    TickRecord {
        tick: k,
        time_s: t,
        unix_ms: 1.7e12 + t * 1e3,
        mode: "follow".into(),
        tracking: "tracking".into(),
        measured_x_px: Some(320.0 + t.cos()),
        measured_y_px: Some(240.0 + t.sin()),
        estimate_x_um: Some(300.0 * t.cos()),
        estimate_y_um: Some(300.0 * t.sin()),
        estimate_vx_um_s: Some(-300.0 * t.sin()),
        estimate_vy_um_s: Some(300.0 * t.cos()),
        estimate_sigma_um: Some(1.5),
        truth_x_um: Some(300.0 * t.cos()),
        truth_y_um: Some(300.0 * t.sin()),
        target_x_um: None,
        target_y_um: None,
        setpoint_x_um: Some(300.0),
        setpoint_y_um: Some(0.0),
        segment: Some(k as usize % 12),
        cross_track_um: Some(0.5),
        finished: false,
        waypoint_count: 12,
        force_request_x_n: 1e-12,
        force_request_y_n: -1e-12,
        force_x_n: 1e-12,
        force_y_n: -1e-12,
        saturated: false,
        current_px_a: 0.1,
        current_mx_a: 0.0,
        current_py_a: 0.2,
        current_my_a: 0.0,
        processing_ms: 3.0,
        period_ms: 33.3,
        faults: Vec::new(),
        model_mismatch: false,
    }
}

/// Record a run of about `mb` MB into the data directory `data` as the recorder does: a tick
/// at 30 Hz, a frame every second tick (incompressible bytes in a JPEG's wrapping, as camera
/// frames are to LZ4), a chunk written out every 15 ticks (0.5 s), the catalog entry completed.
fn record_big_run(data: &Path, mb: f64) -> BigRun {
    std::fs::create_dir_all(data.join("runs")).unwrap();
    let catalog = Catalog::open(&data.join("runs.sqlite")).unwrap();
    let config = serde_json::to_value(microsteer::config::Config::default()).unwrap();
    let id = catalog
        .insert(&NewRun {
            name: "big",
            operator: "replay-test",
            started_unix_s: 1.7e9,
            config: &config,
            software_version: "test",
            notes: "",
            tags: &[],
            frame_every: 2,
        })
        .unwrap();
    let path = data.join("runs").join(format!("{id}.mcap"));
    let mut file = RunFile::create(
        &path,
        BTreeMap::from([("config".to_string(), config.to_string())]),
    )
    .unwrap();
    let frame_bytes = 60_000;
    let ticks = ((mb * 1e6) / (frame_bytes as f64 * 4.0 / 3.0 / 2.0)).ceil() as u64;
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(24);
    let (mut frames, mut last_frame) = (0, Vec::new());
    for k in 0..ticks {
        let ns = 1_700_000_000_000_000_000 + k * 33_333_333;
        if k == 0 {
            let scene = json!({"time_s": 0.0, "waypoints_um": [[300.0, 0.0], [0.0, 300.0]],
                "waypoints_closed": true, "planned_path_um": [], "obstacles": []});
            file.write(mcap_file::SCENE, ns, scene.to_string().as_bytes())
                .unwrap();
        }
        let record = serde_json::to_vec(&tick_record(k)).unwrap();
        file.write(mcap_file::TICK, ns, &record).unwrap();
        if k % 2 == 0 {
            let mut jpeg = vec![0u8; frame_bytes];
            rng.fill(&mut jpeg[..]);
            jpeg[..2].copy_from_slice(&[0xff, 0xd8]);
            file.write_jpeg(ns, &jpeg).unwrap();
            frames += 1;
            last_frame = jpeg;
        }
        if k % 15 == 14 {
            file.flush().unwrap();
        }
    }
    let size_bytes = file.finish().unwrap();
    catalog
        .finish(
            id,
            &RunEnd {
                ended_unix_s: 1.7e9 + ticks as f64 / 30.0,
                status: "completed",
                reason: "requested",
                metrics: &json!({}),
                size_bytes,
                ticks,
                frames,
                dropped: 0,
            },
        )
        .unwrap();
    BigRun {
        id,
        ticks,
        frames,
        last_frame,
        size_bytes,
    }
}

#[derive(Clone, Copy, Debug)]
enum ReplayRead {
    Timeline,
    Csv,
    Frame,
}

/// One anonymous replay read, to its end and checked; an answer 503 `busy` is retried as a
/// client does after `Retry-After` (here after a short pause: the test is about memory). How
/// many times it was refused.
fn replay_read(port: u16, run: &BigRun, what: ReplayRead) -> u32 {
    let path = match what {
        ReplayRead::Timeline => format!("/api/v1/runs/{}/timeline", run.id),
        ReplayRead::Csv => format!("/api/v1/runs/{}/samples.csv", run.id),
        ReplayRead::Frame => format!("/api/v1/runs/{}/frames/{}.jpg", run.id, run.frames - 1),
    };
    let mut refused = 0;
    let answer = wait_until("a replay read", || {
        let a = get(port, &path)?;
        if a.status == 503 {
            assert_eq!(a.json()["error"], "busy", "{path}");
            assert!(a.header("retry-after").is_some(), "503 without Retry-After");
            refused += 1;
            // wait_until polls again after its own interval.
            return None;
        }
        Some(a)
    });
    assert_eq!(
        answer.status,
        200,
        "{path}: {}",
        String::from_utf8_lossy(&answer.body)
    );
    match what {
        ReplayRead::Timeline => {
            let v = answer.json();
            assert_eq!(
                v["ticks"].as_array().map(Vec::len),
                Some(run.ticks as usize)
            );
            assert_eq!(
                v["frames"].as_array().map(Vec::len),
                Some(run.frames as usize)
            );
        }
        ReplayRead::Csv => {
            let rows = answer.body.iter().filter(|&&b| b == b'\n').count() as u64;
            assert_eq!(rows, run.ticks + 1, "a header and a row per tick");
        }
        ReplayRead::Frame => assert!(answer.body == run.last_frame, "the last frame"),
    }
    refused
}

#[test]
fn a_dozen_concurrent_replay_reads_cost_a_bounded_multiple_of_one() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mb: f64 = std::env::var("MICROSTEER_REPLAY_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(80.0);
    let run = record_big_run(&data, mb);
    let kinds = [ReplayRead::Timeline, ReplayRead::Csv, ReplayRead::Frame];

    let one = {
        let server = Served::start(dir.path(), &data);
        memory_cost_mb(server.pid(), || {
            for what in kinds {
                replay_read(server.port, &run, what);
            }
        })
    };
    let (twelve, refused) = {
        let server = Served::start(dir.path(), &data);
        let port = server.port;
        let refused = std::sync::atomic::AtomicU32::new(0);
        let cost = memory_cost_mb(server.pid(), || {
            std::thread::scope(|s| {
                for k in 0..12 {
                    let (run, refused) = (&run, &refused);
                    s.spawn(move || {
                        let n = replay_read(port, run, kinds[k % 3]);
                        refused.fetch_add(n, std::sync::atomic::Ordering::Relaxed);
                    });
                }
            });
        });
        (cost, refused.into_inner())
    };
    eprintln!(
        "replay memory, a run of {:.1} MB ({} ticks, {} frames): one read of each kind {one:.1} MB, \
         twelve concurrent {twelve:.1} MB ({refused} answers 503 busy, retried)",
        run.size_bytes as f64 / 1e6,
        run.ticks,
        run.frames
    );
    assert!(
        twelve < 3.0 * one + 64.0,
        "twelve reads cost {twelve:.1} MB, one of each {one:.1} MB"
    );
}

/// Take the lease and start a run recording every frame; its id.
fn start_run(server: &Served) -> (String, i64) {
    let lease = server.operator("POST", "/api/v1/lease", None, json!({}));
    assert_eq!(
        lease.status,
        200,
        "{}",
        String::from_utf8_lossy(&lease.body)
    );
    let lease = lease.json()["lease_id"].as_str().unwrap().to_string();
    let run = server.operator(
        "POST",
        "/api/v1/runs",
        Some(&lease),
        json!({"name": "grows", "frame_decimation": 1}),
    );
    assert_eq!(run.status, 201, "{}", String::from_utf8_lossy(&run.body));
    let id = run.json()["id"].as_i64().unwrap();
    let preset = server.operator(
        "POST",
        "/api/v1/waypoints/preset",
        Some(&lease),
        json!({"name": "circle", "size_um": 600}),
    );
    assert_eq!(preset.status, 200);
    let mode = server.operator(
        "PUT",
        "/api/v1/mode",
        Some(&lease),
        json!({"mode": "follow"}),
    );
    assert_eq!(mode.status, 200);
    (lease, id)
}

/// Every message of an MCAP file read two ways with the `mcap` crate: its summary's chunk
/// indexes (each chunk streamed by its index, checked against its message indexes), and from
/// start to end; both must agree and read to the end. The ticks on `/tick`.
fn read_with_the_mcap_crate(file: &[u8]) -> u64 {
    let summary = mcap::Summary::read(file)
        .expect("a summary that reads")
        .expect("a summary");
    let stats = summary.stats.clone().expect("statistics");
    let mut by_index = 0u64;
    let mut ticks = 0u64;
    for chunk in &summary.chunk_indexes {
        let in_chunk = summary
            .stream_chunk(file, chunk)
            .unwrap()
            .map(|m| m.unwrap())
            .inspect(|m| ticks += (m.channel.topic == "/tick") as u64)
            .count();
        if !chunk.message_index_offsets.is_empty() {
            let indexed: usize = summary
                .read_message_indexes(file, chunk)
                .unwrap()
                .values()
                .map(Vec::len)
                .sum();
            assert_eq!(indexed, in_chunk, "message indexes of {chunk:?}");
        }
        by_index += in_chunk as u64;
    }
    assert_eq!(by_index, stats.message_count);
    let mut streamed = 0u64;
    for m in mcap::MessageStream::new(file).unwrap() {
        m.expect("every message reads, to the end of the file");
        streamed += 1;
    }
    assert_eq!(streamed, by_index);
    ticks
}

#[test]
fn a_growing_run_downloads_whole_and_a_run_killed_mid_way_is_repaired_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut server = Served::start(dir.path(), &data);
    let (_lease, id) = start_run(&server);
    let durable = wait_until("60 ticks on disk", || {
        let v = get(server.port, &format!("/api/v1/runs/{id}"))?.json();
        v["flushed_ticks"].as_u64().filter(|&n| n >= 60)
    });

    // While it records: a whole file of what it has flushed, the file on disk untouched.
    let on_disk = data.join("runs").join(format!("{id}.mcap"));
    let disk_before = std::fs::read(&on_disk).unwrap();
    let live = get(server.port, &format!("/api/v1/runs/{id}/recording.mcap")).unwrap();
    assert_eq!(live.status, 200);
    assert_eq!(
        live.header("content-length").and_then(|v| v.parse().ok()),
        Some(live.body.len())
    );
    let ticks = read_with_the_mcap_crate(&live.body);
    assert!(ticks >= durable, "{ticks} ticks, {durable} were flushed");
    // The download is the file's flushed prefix as it is on disk, then a data end record (13
    // bytes) and the summary made for it.
    let flushed = (mcap::read::footer(&live.body).unwrap().summary_start - 13) as usize;
    let disk_after = std::fs::read(&on_disk).unwrap();
    assert!(disk_before.len() >= flushed && disk_after.len() >= flushed);
    assert!(
        live.body[..flushed] == disk_before[..flushed]
            && disk_after[..flushed] == disk_before[..flushed],
        "the download's data is the file's, which kept it"
    );
    assert!(
        !matches!(mcap::Summary::read(&disk_after), Ok(Some(_))),
        "the file on disk has no summary yet"
    );
    std::fs::write(dir.path().join("live.mcap"), &live.body).unwrap();

    // Killed mid-run (SIGKILL): the next start repairs the file.
    let durable = wait_until("more ticks on disk", || {
        let v = get(server.port, &format!("/api/v1/runs/{id}"))?.json();
        v["flushed_ticks"].as_u64().filter(|&n| n > durable)
    });
    server.kill9();
    let cut = std::fs::read(&on_disk).unwrap();
    assert!(
        !matches!(mcap::Summary::read(&cut), Ok(Some(_))),
        "the killed run's file has no footer"
    );
    let server = Served::start(dir.path(), &data);
    let run = get(server.port, &format!("/api/v1/runs/{id}"))
        .unwrap()
        .json();
    assert_eq!(
        (run["status"].as_str(), run["stop_reason"].as_str()),
        (Some("interrupted"), Some("crash")),
        "{run}"
    );
    let repaired = get(server.port, &format!("/api/v1/runs/{id}/recording.mcap")).unwrap();
    assert_eq!(repaired.status, 200);
    assert_eq!(
        repaired.body.len() as u64,
        run["size_bytes"].as_u64().unwrap()
    );
    let ticks = read_with_the_mcap_crate(&repaired.body);
    assert_eq!(ticks, run["ticks"].as_u64().unwrap());
    assert!(
        ticks >= durable,
        "{ticks} ticks, {durable} were on disk before the kill"
    );
    // What was on disk before the cut is kept byte for byte.
    let whole_chunks = repaired.body.len().min(cut.len());
    let same = repaired.body[..whole_chunks]
        .iter()
        .zip(&cut[..whole_chunks])
        .take_while(|(a, b)| a == b)
        .count();
    assert!(same >= flushed, "the chunks before the cut are kept");
    // A range of the repaired (now finished) file.
    let part = http(
        server.port,
        "GET",
        &format!("/api/v1/runs/{id}/recording.mcap"),
        &[("Range", "bytes=0-7")],
        "",
    )
    .unwrap();
    assert_eq!((part.status, part.body.as_slice()), (206, mcap::MAGIC));
}
