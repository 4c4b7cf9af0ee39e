//! Replay throughput (issue 24 finding 5): reading a recorded run through its MCAP chunk index
//! as the replay endpoints do, on a synthetic run of about 40 MB (MICROSTEER_REPLAY_MB) written
//! as the recorder writes one (ticks at 30 Hz, a 60 kB frame every second tick, a chunk every
//! 0.5 s): the timeline and `samples.csv` whole, the last frame (one chunk read), the index of
//! the run still growing (a scan of its record headers) and its live snapshot. Throughput is
//! reported per MB of recording. Not a pass/fail test.
//!
//! Run: `cargo bench --bench replay`.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use microsteer::recording::catalog::{Catalog, NewRun, RunEnd};
use microsteer::recording::mcap_file::{self, RunFile};
use microsteer::recording::replay::{collect, SnapshotExport};
use microsteer::recording::run_index::{self, RunReader};
use microsteer::recording::Recorder;
use rand::{Rng, SeedableRng};
use serde_json::json;

/// Write the run into `data`; its id, frames and size [bytes].
fn record(data: &Path, mb: f64) -> (i64, u64, u64) {
    std::fs::create_dir_all(data.join("runs")).unwrap();
    let catalog = Catalog::open(&data.join("runs.sqlite")).unwrap();
    let config = serde_json::to_value(microsteer::config::Config::default()).unwrap();
    let id = catalog
        .insert(&NewRun {
            name: "bench",
            operator: "bench",
            started_unix_s: 1.7e9,
            config: &config,
            software_version: "bench",
            notes: "",
            tags: &[],
            frame_every: 2,
        })
        .unwrap();
    let path = data.join("runs").join(format!("{id}.mcap"));
    let mut file = RunFile::create(&path, BTreeMap::new()).unwrap();
    let frame_bytes = 60_000;
    let ticks = (mb * 1e6 / (frame_bytes as f64 * 4.0 / 3.0 / 2.0)).ceil() as u64;
    let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(5);
    let mut frames = 0;
    for k in 0..ticks {
        let ns = 1_700_000_000_000_000_000 + k * 33_333_333;
        let tick = json!({"tick": k, "time_s": k as f64 / 30.0, "mode": "follow",
            "estimate_x_um": (k as f64).cos(), "estimate_y_um": (k as f64).sin(),
            "current_px_a": 0.1, "faults": []});
        file.write(mcap_file::TICK, ns, tick.to_string().as_bytes())
            .unwrap();
        if k % 2 == 0 {
            let mut jpeg = vec![0u8; frame_bytes];
            rng.fill(&mut jpeg[..]);
            jpeg[..2].copy_from_slice(&[0xff, 0xd8]);
            file.write_jpeg(ns, &jpeg).unwrap();
            frames += 1;
        }
        if k % 15 == 14 {
            file.flush().unwrap();
        }
    }
    let size = file.finish().unwrap();
    catalog
        .finish(
            id,
            &RunEnd {
                ended_unix_s: 1.8e9,
                status: "completed",
                reason: "requested",
                metrics: &json!({}),
                size_bytes: size,
                ticks,
                frames,
                dropped: 0,
            },
        )
        .unwrap();
    (id, frames, size)
}

fn replay(c: &mut Criterion) {
    let mb: f64 = std::env::var("MICROSTEER_REPLAY_MB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40.0);
    let dir = tempfile::tempdir().unwrap();
    let (id, frames, size) = record(dir.path(), mb);
    let recorder = Recorder::open(dir.path(), &microsteer::config::Config::default()).unwrap();
    let path = recorder.path(id);
    let mut group = c.benchmark_group("replay");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10));
    group.throughput(Throughput::Bytes(size));
    group.bench_function("timeline_whole_run", |b| {
        b.iter(|| {
            black_box(
                collect(recorder.timeline_export(id, 1).unwrap())
                    .unwrap()
                    .len(),
            )
        })
    });
    group.bench_function("samples_csv_whole_run", |b| {
        b.iter(|| black_box(collect(recorder.csv_export(id).unwrap()).unwrap().len()))
    });
    group.bench_function("live_snapshot_whole_run", |b| {
        b.iter(|| {
            // As for a run still recording: a scan of the flushed prefix, then its bytes and a
            // summary written for it.
            let reader = RunReader::open(&path, Some(size)).unwrap();
            black_box(collect(SnapshotExport::new(reader).unwrap()).unwrap().len())
        })
    });
    group.throughput(Throughput::Elements(1));
    group.bench_function("last_frame", |b| {
        b.iter(|| black_box(recorder.frame(id, frames - 1).unwrap().len()))
    });
    group.bench_function("index_by_summary", |b| {
        b.iter(|| {
            let mut f = std::fs::File::open(&path).unwrap();
            black_box(
                run_index::RunIndex::from_summary(&mut f)
                    .unwrap()
                    .chunks
                    .len(),
            )
        })
    });
    group.bench_function("index_by_scan", |b| {
        b.iter(|| {
            let f = std::fs::File::open(&path).unwrap();
            black_box(run_index::scan(&f, size).unwrap().index.chunks.len())
        })
    });
    group.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
