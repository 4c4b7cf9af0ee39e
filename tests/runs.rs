//! Recorded runs through the API on the twin (virtual clock): a run recorded, listed, exported
//! as CSV, read back from its MCAP file (channels, schemas, frames, range requests), edited and
//! deleted; the long-poll waits; a tiny per-run disk limit stops the recording, never the loop;
//! a run cut off (its file left unfinished, as by `kill -9`) is `interrupted` at the next open
//! and stays readable.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use microsteer::api::{app, AppState};
use microsteer::recording::{mcap_file, Recorder, StartRun};
use microsteer::rig::VirtualClock;
use microsteer::runtime::{spawn, LoopHandle};
use serde_json::{json, Value};
use tower::ServiceExt;

use crate::api::{test_config, TOKEN};
use crate::support::DEADLINE;

struct Rec {
    state: AppState,
    handle: LoopHandle,
    recorder: Arc<Recorder>,
    /// The control lease "alice" took at the start; sent with each of her requests.
    lease_id: std::sync::Mutex<Option<String>>,
    _dir: tempfile::TempDir,
}

async fn start(config: microsteer::config::Config) -> Rec {
    start_in(config, tempfile::tempdir().unwrap()).await
}

/// The server with its data directory `dir` (as it is: a catalog and runs may be there).
async fn start_in(config: microsteer::config::Config, dir: tempfile::TempDir) -> Rec {
    let (rig, _sim) = microsteer::rig::build_twin(&config, Box::new(VirtualClock::new())).unwrap();
    let handle = spawn(config.clone(), rig).unwrap();
    let recorder = Recorder::open(dir.path(), &config).unwrap();
    let state = AppState::new(config, handle.clone(), TOKEN.into())
        .unwrap()
        .with_recorder(recorder.clone());
    let r = Rec {
        state,
        handle,
        recorder,
        lease_id: Default::default(),
        _dir: dir,
    };
    // As a script does: take the lease, then send its id with every command.
    let (status, lease) = call(&r, "POST", "/api/v1/lease", true, None).await;
    assert_eq!(status, StatusCode::OK, "{lease}");
    *r.lease_id.lock().unwrap() = lease["lease_id"].as_str().map(String::from);
    r
}

async fn raw(
    r: &Rec,
    method: &str,
    path: &str,
    operator: bool,
    body: Option<Value>,
    range: Option<&str>,
) -> (StatusCode, axum::http::HeaderMap, Vec<u8>) {
    let mut req = Request::builder().method(method).uri(path);
    if operator {
        req = req
            .header("authorization", format!("Bearer {TOKEN}"))
            .header("x-microsteer-client", "alice");
        if let Some(id) = r.lease_id.lock().unwrap().clone() {
            req = req.header("x-microsteer-lease", id);
        }
    }
    if let Some(range) = range {
        req = req.header("range", range);
    }
    let req = match body {
        Some(b) => req
            .header("content-type", "application/json")
            .body(Body::from(b.to_string())),
        None => req.body(Body::empty()),
    }
    .unwrap();
    let res = app(r.state.clone()).oneshot(req).await.unwrap();
    let (status, headers) = (res.status(), res.headers().clone());
    let bytes = axum::body::to_bytes(res.into_body(), 1 << 30)
        .await
        .unwrap();
    (status, headers, bytes.to_vec())
}

async fn call(
    r: &Rec,
    method: &str,
    path: &str,
    operator: bool,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let (status, _, bytes) = raw(r, method, path, operator, body, None).await;
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

/// Poll `GET path` until `ok` holds for its answer.
async fn wait_json(r: &Rec, path: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let deadline = tokio::time::Instant::now() + DEADLINE;
    loop {
        let (_, v) = call(r, "GET", path, false, None).await;
        if ok(&v) {
            return v;
        }
        assert!(tokio::time::Instant::now() < deadline, "{path}: last {v}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Follow a circle preset.
async fn follow_circle(r: &Rec) {
    let (status, _) = call(
        r,
        "POST",
        "/api/v1/waypoints/preset",
        true,
        Some(json!({"name": "circle", "size_um": 600})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, _) = call(
        r,
        "PUT",
        "/api/v1/mode",
        true,
        Some(json!({"mode": "follow"})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_run_is_recorded_listed_exported_read_back_and_deleted() {
    let r = start(test_config()).await;
    let (status, _) = call(
        &r,
        "POST",
        "/api/v1/runs",
        false,
        Some(json!({"name": "x"})),
    )
    .await;
    assert_eq!(status, StatusCode::UNAUTHORIZED, "viewers do not record");
    let (status, run) = call(
        &r,
        "POST",
        "/api/v1/runs",
        true,
        Some(json!({"name": "circle", "notes": "first", "frame_decimation": 5})),
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{run}");
    let id = run["id"].as_i64().unwrap();
    assert_eq!(run["status"], "recording");
    let (status, busy) = call(&r, "POST", "/api/v1/runs", true, Some(json!({}))).await;
    assert_eq!(
        (status, busy["error"].as_str()),
        (StatusCode::CONFLICT, Some("run_active"))
    );
    follow_circle(&r).await;
    let live = wait_json(&r, &format!("/api/v1/runs/{id}"), |v| {
        v["ticks"].as_u64() >= Some(100) && v["frames"].as_u64() >= Some(5)
    })
    .await;
    assert_eq!(live["status"], "recording");
    let (status, stopped) = call(&r, "POST", &format!("/api/v1/runs/{id}/stop"), true, None).await;
    assert_eq!(status, StatusCode::OK, "{stopped}");
    assert_eq!(
        (stopped["status"].as_str(), stopped["stop_reason"].as_str()),
        (Some("completed"), Some("requested"))
    );
    let ticks = stopped["ticks"].as_u64().unwrap();
    assert!(stopped["metrics"]["mean_speed_um_s"].as_f64().unwrap() > 0.0);
    assert!(
        stopped["metrics"]["rms_path_distance_um"].is_number(),
        "{stopped}"
    );
    assert_eq!(stopped["config"]["loop"]["rate_hz"], 50.0);
    assert_eq!(stopped["operator"], "alice");

    // The catalog lists it, filtered.
    let (_, list) = call(
        &r,
        "GET",
        "/api/v1/runs?status=completed&name=CIRC",
        false,
        None,
    )
    .await;
    assert_eq!(list["runs"][0]["id"], id);
    let (_, none) = call(&r, "GET", "/api/v1/runs?status=interrupted", false, None).await;
    assert_eq!(none["runs"], json!([]));

    // CSV: a header with units, one row per tick.
    let (status, headers, csv) = raw(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/samples.csv"),
        false,
        None,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert!(headers["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/csv"));
    let csv = String::from_utf8(csv).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("tick [1],time_s [s],"), "{header}");
    assert!(header.contains("estimate_x_um [um]") && header.contains("current_px_a [A]"));
    assert_eq!(lines.count() as u64, ticks);

    // The replay's timeline: every tick, the scene (the circle, the calibration), every frame
    // with the tick it was taken at.
    let (status, tl) = call(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/timeline"),
        false,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(tl["ticks"].as_array().unwrap().len() as u64, ticks);
    assert_eq!(
        tl["frames"].as_array().unwrap().len() as u64,
        stopped["frames"].as_u64().unwrap()
    );
    let scenes = tl["scenes"].as_array().unwrap();
    let last_scene = scenes.last().expect("a scene");
    assert!(
        last_scene["calibration_transform"]["um_per_px"].as_f64() > Some(0.0),
        "{last_scene}"
    );
    assert!(!last_scene["waypoints_um"].as_array().unwrap().is_empty());
    let first_tick = tl["ticks"][0]["tick"].as_u64().unwrap();
    let frame_ticks: Vec<u64> = tl["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["tick"].as_u64().unwrap())
        .collect();
    assert!(frame_ticks.windows(2).all(|w| w[0] < w[1]) && frame_ticks[0] >= first_tick);
    let (_, coarse) = call(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/timeline?every=10"),
        false,
        None,
    )
    .await;
    let kept = coarse["ticks"].as_array().unwrap();
    let ids: Vec<u64> = kept.iter().map(|t| t["tick"].as_u64().unwrap()).collect();
    assert!(
        kept.len() as u64 <= ticks / 10 + 3 && kept.len() as u64 >= ticks / 10,
        "{} of {ticks}: {ids:?}",
        kept.len()
    );
    assert_eq!(
        kept.last().unwrap()["tick"],
        tl["ticks"][ticks as usize - 1]["tick"]
    );
    let (status, bad) = call(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/timeline?every=0"),
        false,
        None,
    )
    .await;
    assert_eq!(
        (status, bad["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("every"))
    );

    // The MCAP file: complete, Foxglove's image schema, a frame every 5th.
    let (status, _, file) = raw(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/recording.mcap"),
        false,
        None,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let summary = mcap::Summary::read(&file).unwrap().expect("a summary");
    let topics: Vec<(String, String)> = summary
        .channels
        .values()
        .map(|c| (c.topic.clone(), c.schema.as_ref().unwrap().name.clone()))
        .collect();
    assert!(
        topics.contains(&("/camera".into(), "foxglove.CompressedImage".into())),
        "{topics:?}"
    );
    assert!(topics.contains(&("/tick".into(), "microsteer.Tick".into())));
    let (mut frames, mut commands) = (0, Vec::new());
    assert!(mcap_file::for_each_message(&file, |m| {
        frames += (m.channel.topic == "/camera") as u64;
        if m.channel.topic == "/commands" {
            commands.push(serde_json::from_slice::<Value>(&m.data).unwrap());
        }
        true
    }));
    assert_eq!(frames, stopped["frames"].as_u64().unwrap());
    assert!(
        commands
            .iter()
            .any(|c| c["action"] == "set_mode" && c["client"] == "alice" && c["ok"] == true),
        "{commands:?}"
    );
    // A range.
    let (status, headers, part) = raw(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/recording.mcap"),
        false,
        None,
        Some("bytes=0-7"),
    )
    .await;
    assert_eq!(status, StatusCode::PARTIAL_CONTENT);
    assert_eq!(part, &file[..8]);
    assert!(headers["content-range"]
        .to_str()
        .unwrap()
        .starts_with("bytes 0-7/"));
    // A frame.
    let (status, _, jpeg) = raw(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/frames/0.jpg"),
        false,
        None,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(&jpeg[..2], &[0xff, 0xd8]);
    let (status, v) = call(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/frames/{frames}.jpg"),
        false,
        None,
    )
    .await;
    assert_eq!(
        (status, v["error"].as_str()),
        (StatusCode::NOT_FOUND, Some("no_such_frame"))
    );

    // Notes and tags; delete.
    let (status, patched) = call(
        &r,
        "PATCH",
        &format!("/api/v1/runs/{id}"),
        true,
        Some(json!({"notes": "good", "tags": ["circle", "demo"]})),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(
        (patched["notes"].as_str(), patched["tags"].clone()),
        (Some("good"), json!(["circle", "demo"]))
    );
    let (_, tagged) = call(&r, "GET", "/api/v1/runs?tag=demo", false, None).await;
    assert_eq!(tagged["runs"].as_array().unwrap().len(), 1);
    let (status, _) = call(&r, "DELETE", &format!("/api/v1/runs/{id}"), false, None).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let (status, _) = call(&r, "DELETE", &format!("/api/v1/runs/{id}"), true, None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(!r.recorder.path(id).exists());
    let (status, v) = call(&r, "GET", &format!("/api/v1/runs/{id}"), false, None).await;
    assert_eq!(
        (status, v["error"].as_str()),
        (StatusCode::NOT_FOUND, Some("no_such_run"))
    );
    r.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn scripts_wait_for_arrival_and_the_end_of_a_run() {
    let r = start(test_config()).await;
    let (_, now) = call(&r, "GET", "/api/v1/events", false, None).await;
    let after = now["last"].as_u64().unwrap();
    let (_, run) = call(
        &r,
        "POST",
        "/api/v1/runs",
        true,
        Some(json!({"name": "hold", "frame_decimation": 0})),
    )
    .await;
    let id = run["id"].as_i64().unwrap();
    call(
        &r,
        "PUT",
        "/api/v1/target",
        true,
        Some(json!({"x_um": 150, "y_um": -100})),
    )
    .await;
    call(
        &r,
        "PUT",
        "/api/v1/mode",
        true,
        Some(json!({"mode": "hold"})),
    )
    .await;
    // Blocks until the bead is there (the deadline only bounds a broken run).
    let (status, got) = call(
        &r,
        "GET",
        &format!("/api/v1/events?after={after}&types=arrived&wait_s=60"),
        false,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let arrived = &got["events"][0];
    assert_eq!(arrived["event"], "arrived", "{got}");
    assert!(arrived["distance_um"].as_f64().unwrap() <= 5.0);
    assert_eq!(arrived["target_um"], json!([150.0, -100.0]));
    let after = got["last"].as_u64().unwrap();
    // Stop over the WebSocket's action, answered as REST would.
    let mut actor = microsteer::api::auth::Actor {
        role: microsteer::api::auth::Role::Operator,
        client: "alice".into(),
        lease_id: r.lease_id.lock().unwrap().clone(),
        takes_free_lease: false,
        peer: microsteer::api::client_key::ClientKey::InProcess,
    };
    let stopped = microsteer::api::actions::perform(
        &r.state,
        &mut actor,
        serde_json::from_value(json!({"action": "stop_run", "body": {}})).unwrap(),
    )
    .await
    .unwrap();
    let stopped = serde_json::to_value(stopped).unwrap();
    assert_eq!(stopped["id"], id);
    let (_, got) = call(
        &r,
        "GET",
        &format!("/api/v1/events?after={after}&types=run_stopped&wait_s=60"),
        false,
        None,
    )
    .await;
    assert_eq!(got["events"][0]["run_id"], id, "{got}");
    assert_eq!(got["events"][0]["reason"], "requested");
    // Nothing more: the wait runs out empty.
    let (_, empty) = call(
        &r,
        "GET",
        &format!(
            "/api/v1/events?after={}&types=fault&wait_s=0.05",
            got["last"]
        ),
        false,
        None,
    )
    .await;
    assert_eq!(empty["events"], json!([]));
    let (status, bad) = call(&r, "GET", "/api/v1/events?types=lunch", false, None).await;
    assert_eq!(
        (status, bad["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("types"))
    );
    r.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_full_disk_stops_the_recording_not_the_loop() {
    let mut config = test_config();
    config.recording.max_run_mb = 0.3;
    let r = start(config).await;
    let (_, now) = call(&r, "GET", "/api/v1/events", false, None).await;
    let (_, run) = call(
        &r,
        "POST",
        "/api/v1/runs",
        true,
        Some(json!({"name": "big"})),
    )
    .await;
    let id = run["id"].as_i64().unwrap();
    follow_circle(&r).await;
    let (_, got) = call(
        &r,
        "GET",
        &format!(
            "/api/v1/events?after={}&types=run_stopped&wait_s=60",
            now["last"]
        ),
        false,
        None,
    )
    .await;
    assert_eq!(got["events"][0]["reason"], "disk_limit", "{got}");
    let (_, info) = call(&r, "GET", &format!("/api/v1/runs/{id}"), false, None).await;
    assert_eq!(
        (info["status"].as_str(), info["stop_reason"].as_str()),
        (Some("completed"), Some("disk_limit"))
    );
    assert!(info["size_bytes"].as_u64().unwrap() < 600_000, "{info}");
    // The loop drives on, no fault, and the file reads whole.
    let tick = r.handle.telemetry().tick;
    let t = r
        .handle
        .telemetry_where(DEADLINE, |t| t.tick > tick + 20)
        .await;
    assert!(t.tick > tick + 20);
    assert!(t.faults.is_empty(), "{:?}", t.faults);
    assert_eq!(t.mode, microsteer::runtime::Mode::Follow);
    let file = std::fs::read(r.recorder.path(id)).unwrap();
    assert!(mcap::Summary::read(&file).unwrap().is_some());
    // A total limit below what is kept refuses the next start.
    r.handle.shutdown().await;
}

/// Copy the data directory as it is on disk now (the catalog with its WAL, the run files): what
/// a `kill -9` or a power cut would leave. The writer goes on in this process, so its later
/// writes (or a clean finish) cannot reach the copy.
fn snapshot_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            snapshot_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn a_run_cut_off_is_interrupted_at_the_next_start_and_stays_readable() {
    let dir = tempfile::tempdir().unwrap();
    let crashed = tempfile::tempdir().unwrap();
    let config = test_config();
    let id = {
        let rt = tokio::runtime::Runtime::new().unwrap();
        rt.block_on(async {
            let (rig, _sim) =
                microsteer::rig::build_twin(&config, Box::new(VirtualClock::new())).unwrap();
            let handle = spawn(config.clone(), rig).unwrap();
            let recorder = Recorder::open(dir.path(), &config).unwrap();
            recorder.attach(&handle);
            let run = recorder
                .start(
                    StartRun {
                        name: "cut".into(),
                        frame_decimation: 1,
                        ..StartRun::default()
                    },
                    "alice",
                )
                .unwrap();
            // Wait until whole chunks holding 50 ticks are on disk (the recorder says so), then
            // take the disk as a crash would leave it.
            let deadline = std::time::Instant::now() + DEADLINE;
            while recorder.get(run.id).unwrap().flushed_ticks < 50 {
                assert!(std::time::Instant::now() < deadline);
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            let durable = recorder.get(run.id).unwrap().flushed_ticks;
            snapshot_dir(dir.path(), crashed.path());
            handle.shutdown().await;
            recorder.shutdown();
            (run.id, durable)
        })
    };
    let (id, durable) = id;
    let recorder = Recorder::open(crashed.path(), &config).unwrap();
    let run = recorder.get(id).unwrap();
    assert_eq!(
        (run.status.as_str(), run.stop_reason.as_deref()),
        ("interrupted", Some("crash"))
    );
    assert!(
        run.ticks >= durable && run.frames > 0,
        "{durable} ticks were on disk: {run:?}"
    );
    let file = std::fs::read(recorder.path(id)).unwrap();
    assert!(
        mcap::Summary::read(&file).unwrap().is_some(),
        "rewritten whole"
    );
    let csv = recorder.samples_csv(id).unwrap();
    assert_eq!(csv.lines().count() as u64, run.ticks + 1);
    assert_eq!(&recorder.frame(id, 0).unwrap()[..2], &[0xff, 0xd8]);
}

/// With a tick queue of one, most ticks cannot be handed to the recorder (they are counted as
/// dropped); every command still is recorded, and the stop waits for what came before it.
#[tokio::test(flavor = "multi_thread")]
async fn commands_are_recorded_even_when_the_tick_queue_is_full() {
    let mut config = test_config();
    config.recording.queue_ticks = 1;
    let r = start(config).await;
    let (status, run) = call(&r, "POST", "/api/v1/runs", true, Some(json!({"name": "q"}))).await;
    assert_eq!(status, StatusCode::CREATED, "{run}");
    let id = run["id"].as_i64().unwrap();
    for k in 0..20 {
        let (status, v) = call(
            &r,
            "PUT",
            "/api/v1/target",
            true,
            Some(json!({"x_um": 10.0 * k as f64, "y_um": 0.0})),
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{v}");
    }
    let (_, stopped) = call(&r, "POST", &format!("/api/v1/runs/{id}/stop"), true, None).await;
    let file = std::fs::read(r.recorder.path(id)).unwrap();
    let mut targets = Vec::new();
    assert!(mcap_file::for_each_message(&file, |m| {
        if m.channel.topic == "/commands" {
            let c: Value = serde_json::from_slice(&m.data).unwrap();
            if c["action"] == "set_target" {
                targets.push(c);
            }
        }
        true
    }));
    assert_eq!(targets.len(), 20, "{stopped}");
    assert!(targets
        .iter()
        .all(|c| c["ok"] == true && c["client"] == "alice"));
    r.handle.shutdown().await;
}

/// The token an earlier version ran with (any text: it is found by its key, not its value).
const OLD_TOKEN: &str = "an-earlier-versions-token-7f3a9c01";

/// Every file under `dir` whose bytes contain `needle`, SQLite's WAL and shared-memory files
/// included.
fn files_containing(dir: &std::path::Path, needle: &[u8]) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            found.extend(files_containing(&path, needle));
        } else if std::fs::read(&path)
            .unwrap()
            .windows(needle.len())
            .any(|w| w == needle)
        {
            found.push(path);
        }
    }
    found
}

/// A run file as the recorder wrote it before secrets were redacted: its metadata holds the
/// configuration with the token in clear. Finished, or (`cut`) left as a `kill -9` leaves it.
fn old_run_file(path: &std::path::Path, id: i64, config: &Value, cut: bool) {
    let metadata = std::collections::BTreeMap::from([
        ("id".to_string(), id.to_string()),
        ("name".to_string(), format!("old {id}")),
        ("config".to_string(), config.to_string()),
    ]);
    let mut f = mcap_file::RunFile::create(path, metadata).unwrap();
    for k in 0..40u64 {
        let ns = 1_700_000_000_000_000_000 + k * 20_000_000;
        let tick = json!({"tick": k, "time_s": k as f64 * 0.02, "mode": "follow"});
        f.write(mcap_file::TICK, ns, tick.to_string().as_bytes())
            .unwrap();
        if k % 4 == 0 {
            f.write_jpeg(ns, &[0xff, 0xd8, k as u8, 0xff, 0xd9])
                .unwrap();
        }
        // Cut off: the last ten ticks' chunk is never written out.
        if k % 10 == 9 && !(cut && k == 39) {
            f.flush().unwrap();
        }
    }
    if cut {
        std::mem::forget(f);
    } else {
        f.finish().unwrap();
    }
}

/// A data directory as an earlier version left it when it was killed: the catalog (its rows
/// still in the write-ahead log) with the token in each run's configuration snapshot, a run
/// deleted (its row's bytes left in a free page), a completed run and one cut off mid-run,
/// their files' metadata holding the token too. Written with SQLite and the MCAP writer
/// directly, as that version did.
fn old_data_dir(dir: &std::path::Path) {
    let writing = tempfile::tempdir().unwrap();
    let mut config = serde_json::to_value(test_config()).unwrap();
    config["server"]["operator_token"] = OLD_TOKEN.into();
    let db = rusqlite::Connection::open(writing.path().join("runs.sqlite")).unwrap();
    db.execute_batch(
        "PRAGMA journal_mode = WAL;
         CREATE TABLE runs (
             id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL, operator TEXT NOT NULL,
             started_unix_s REAL NOT NULL, ended_unix_s REAL, status TEXT NOT NULL,
             stop_reason TEXT, config TEXT NOT NULL, software_version TEXT NOT NULL,
             notes TEXT NOT NULL DEFAULT '', tags TEXT NOT NULL DEFAULT '[]',
             metrics TEXT NOT NULL DEFAULT '{}', size_bytes INTEGER NOT NULL DEFAULT 0,
             frame_every INTEGER NOT NULL DEFAULT 1, ticks INTEGER NOT NULL DEFAULT 0,
             frames INTEGER NOT NULL DEFAULT 0, dropped INTEGER NOT NULL DEFAULT 0);",
    )
    .unwrap();
    let insert = |name: &str, status: &str| {
        db.execute(
            "INSERT INTO runs (name, operator, started_unix_s, status, config, software_version,
                 ticks, frames) VALUES (?1, 'alice', 1.7e9, ?2, ?3, 'microsteer 0.0.9', 40, 10)",
            rusqlite::params![name, status, config.to_string()],
        )
        .unwrap();
        db.last_insert_rowid()
    };
    let completed = insert("old circle", "completed");
    let deleted = insert("deleted", "completed");
    db.execute("DELETE FROM runs WHERE id = ?1", [deleted])
        .unwrap();
    let cut = insert("old cut", "recording");
    let runs = dir.join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    old_run_file(
        &runs.join(format!("{completed}.mcap")),
        completed,
        &config,
        false,
    );
    old_run_file(&runs.join(format!("{cut}.mcap")), cut, &config, true);
    // Taken while the connection is open: the rows are in the write-ahead log.
    for name in ["runs.sqlite", "runs.sqlite-wal", "runs.sqlite-shm"] {
        let from = writing.path().join(name);
        if from.exists() {
            std::fs::copy(&from, dir.join(name)).unwrap();
        }
    }
    drop(db);
}

#[tokio::test(flavor = "multi_thread")]
async fn secrets_an_earlier_version_recorded_are_scrubbed_at_start_and_the_runs_still_read() {
    let dir = tempfile::tempdir().unwrap();
    old_data_dir(dir.path());
    assert!(
        files_containing(dir.path(), OLD_TOKEN.as_bytes()).len() >= 3,
        "the old data directory holds the token: {:?}",
        files_containing(dir.path(), OLD_TOKEN.as_bytes())
    );
    let path = dir.path().to_path_buf();
    let r = start_in(test_config(), dir).await;
    assert_eq!(
        r.recorder.scrubbed(),
        (2, 2),
        "two catalog rows and two files"
    );
    assert_eq!(
        files_containing(&path, OLD_TOKEN.as_bytes()),
        Vec::<std::path::PathBuf>::new(),
        "no file under the data directory holds the token's bytes"
    );

    // The runs list, read back and download as before, with the token redacted.
    let (status, list) = call(&r, "GET", "/api/v1/runs", false, None).await;
    assert_eq!(status, StatusCode::OK);
    let runs = list["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2, "{list}");
    for run in runs {
        assert_eq!(run["config"]["server"]["operator_token"], "<redacted>");
        assert_eq!(run["config"]["loop"]["rate_hz"], 50.0);
    }
    let cut = &runs[0];
    assert_eq!(
        (cut["status"].as_str(), cut["ticks"].as_u64()),
        (Some("interrupted"), Some(30)),
        "the cut run keeps its three flushed chunks: {cut}"
    );
    for run in runs {
        let id = run["id"].as_i64().unwrap();
        let ticks = run["ticks"].as_u64().unwrap() as usize;
        let frames = run["frames"].as_u64().unwrap() as usize;
        let (status, _, csv) = raw(
            &r,
            "GET",
            &format!("/api/v1/runs/{id}/samples.csv"),
            false,
            None,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(String::from_utf8(csv).unwrap().lines().count(), ticks + 1);
        let (status, tl) = call(
            &r,
            "GET",
            &format!("/api/v1/runs/{id}/timeline"),
            false,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(tl["ticks"].as_array().unwrap().len(), ticks);
        assert_eq!(
            tl["run"]["config"]["server"]["operator_token"],
            "<redacted>"
        );
        let (status, _, jpeg) = raw(
            &r,
            "GET",
            &format!("/api/v1/runs/{id}/frames/1.jpg"),
            false,
            None,
            None,
        )
        .await;
        assert_eq!(
            (status, jpeg),
            (StatusCode::OK, vec![0xff, 0xd8, 4, 0xff, 0xd9])
        );
        let (status, _, file) = raw(
            &r,
            "GET",
            &format!("/api/v1/runs/{id}/recording.mcap"),
            false,
            None,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK);
        let summary = mcap::Summary::read(&file).unwrap().expect("a summary");
        let meta = mcap::read::metadata(&file, &summary.metadata_indexes[0]).unwrap();
        let config: Value = serde_json::from_str(&meta.metadata["config"]).unwrap();
        assert_eq!(config["server"]["operator_token"], "<redacted>");
        let mut messages = 0;
        assert!(mcap_file::for_each_message(&file, |m| {
            assert!(!m
                .data
                .windows(OLD_TOKEN.len())
                .any(|w| w == OLD_TOKEN.as_bytes()));
            messages += 1;
            true
        }));
        assert_eq!(messages, ticks + frames);
    }
    r.handle.shutdown().await;
    drop(r);
    // A second start finds nothing to scrub.
    let again = Recorder::open(&path, &test_config()).unwrap();
    assert_eq!(again.scrubbed(), (0, 0));
}

/// An operator's commands (the lease taken over, a run started and stopped, a target) as the
/// run records them, and every export of the run: none holds the operator token.
#[tokio::test(flavor = "multi_thread")]
async fn no_export_or_command_record_of_a_run_holds_the_token() {
    let r = start(test_config()).await;
    let (status, run) = call(&r, "POST", "/api/v1/runs", true, Some(json!({"name": "t"}))).await;
    assert_eq!(status, StatusCode::CREATED);
    let id = run["id"].as_i64().unwrap();
    // A viewer's try (refused), and the operator's commands.
    let (status, _) = call(
        &r,
        "PUT",
        "/api/v1/mode",
        false,
        Some(json!({"mode": "idle"})),
    )
    .await;
    assert!(status.is_client_error(), "{status}");
    follow_circle(&r).await;
    wait_json(&r, &format!("/api/v1/runs/{id}"), |v| {
        v["flushed_ticks"].as_u64() >= Some(20)
    })
    .await;
    let token = TOKEN.as_bytes();
    let mut answers = Vec::new();
    for path in [
        "/samples.csv",
        "/timeline",
        "/recording.mcap",
        "/frames/0.jpg",
        "",
    ] {
        let (status, _, body) = raw(
            &r,
            "GET",
            &format!("/api/v1/runs/{id}{path}"),
            false,
            None,
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{path}");
        answers.push((path, body));
    }
    let (_, stopped) = call(&r, "POST", &format!("/api/v1/runs/{id}/stop"), true, None).await;
    assert_eq!(stopped["status"], "completed", "{stopped}");
    let (_, _, list) = raw(&r, "GET", "/api/v1/runs", false, None, None).await;
    let file = std::fs::read(r.recorder.path(id)).unwrap();
    let mut commands = 0;
    assert!(mcap_file::for_each_message(&file, |m| {
        commands += (m.channel.topic == "/commands") as u32;
        assert!(
            !m.data.windows(token.len()).any(|w| w == token),
            "{}",
            m.channel.topic
        );
        true
    }));
    assert!(commands >= 3, "the commands are recorded");
    answers.push(("the file", file));
    answers.push(("the list", list));
    for (what, body) in answers {
        assert!(!body.windows(token.len()).any(|w| w == token), "{what}");
    }
    r.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn replay_reads_beyond_the_bound_answer_503_busy_with_retry_after() {
    let mut config = test_config();
    config.recording.replay_reads = 1;
    let r = start(config).await;
    let (_, run) = call(&r, "POST", "/api/v1/runs", true, Some(json!({"name": "b"}))).await;
    let id = run["id"].as_i64().unwrap();
    wait_json(&r, &format!("/api/v1/runs/{id}"), |v| {
        v["flushed_ticks"].as_u64() >= Some(5)
    })
    .await;
    call(&r, "POST", &format!("/api/v1/runs/{id}/stop"), true, None).await;
    // The one reader is taken (as by a read in progress).
    let held = r.recorder.try_replay_permit().unwrap();
    for path in ["samples.csv", "timeline", "frames/0.jpg"] {
        let (status, headers, body) = raw(
            &r,
            "GET",
            &format!("/api/v1/runs/{id}/{path}"),
            false,
            None,
            None,
        )
        .await;
        let v: Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(
            (status, v["error"].as_str()),
            (StatusCode::SERVICE_UNAVAILABLE, Some("busy")),
            "{path}"
        );
        assert_eq!(headers["retry-after"], "1");
    }
    // A finished file downloads as it is, outside the bound.
    let (status, _, _) = raw(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/recording.mcap"),
        false,
        None,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    drop(held);
    let (status, _, _) = raw(
        &r,
        "GET",
        &format!("/api/v1/runs/{id}/samples.csv"),
        false,
        None,
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    r.handle.shutdown().await;
}
