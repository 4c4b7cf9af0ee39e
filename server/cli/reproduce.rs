//! `microsteer reproduce`: the thesis's experiments on the twin, as a markdown report, CSV
//! samples and SVG plots (or one JSON object of every metric).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use microsteer::config::Config;
use microsteer::experiments::{report, suite};
use microsteer::recording::{Recorder, RecordingConfig, StartRun};

use super::usage;

#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// Output folder.
    #[arg(long, default_value = "out/reproduce")]
    out: PathBuf,
    /// Print one JSON object of every metric on stdout.
    #[arg(long)]
    json: bool,
    /// Seed of the twin.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only these experiments (comma-separated keys: step, circle, figure_eight,
    /// square_simple, square_smooth, allocation, potential, local_minimum, astar, combined).
    #[arg(long)]
    only: Option<String>,
    /// Record every run into the run catalog, as `serve` records: replay them in the
    /// dashboard, export CSV, open the MCAP file in Foxglove. Runs one at a time.
    #[arg(long)]
    record: bool,
    /// The data directory for `--record` (default: as `serve`'s, $XDG_DATA_HOME/microsteer
    /// or ~/.local/share/microsteer).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// With `--record`: keep every Nth camera frame (0: none).
    #[arg(long, default_value_t = 5)]
    frame_decimation: u32,
}

/// `--record`: each run of the suite becomes a run in the catalog.
struct CatalogRecorder {
    recorder: Arc<Recorder>,
    frame_decimation: u32,
    /// (id, name) of every run recorded.
    recorded: Mutex<Vec<(i64, String)>>,
}

impl suite::RunRecorder for CatalogRecorder {
    fn begin(&self, name: &str, config: &Config) -> Result<(), String> {
        // A run an error cut short before its end is closed first.
        if self.recorder.active_id().is_some() {
            let _ = self.recorder.stop(None, "aborted");
        }
        let run = self
            .recorder
            .start(
                StartRun {
                    name: name.into(),
                    notes: "microsteer reproduce on the digital twin (simulated)".into(),
                    tags: vec!["reproduce".into(), "simulated".into()],
                    frame_decimation: self.frame_decimation,
                    config: serde_json::to_value(config).ok(),
                },
                "reproduce",
            )
            .map_err(|e| format!("cannot record: {e}"))?;
        self.recorded
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((run.id, run.name));
        Ok(())
    }

    fn tick(
        &self,
        telemetry: microsteer::runtime::Telemetry,
        frame: Option<Arc<microsteer::frame::Frame>>,
    ) {
        self.recorder.record_tick(Arc::new(telemetry), frame);
    }

    fn end(&self, fault: Option<&str>) -> Result<(), String> {
        let reason = fault.map_or("requested".to_string(), |f| format!("fault: {f}"));
        self.recorder
            .stop(None, &reason)
            .map(|_| ())
            .map_err(|e| format!("cannot finish the recording: {e}"))
    }
}

pub fn run(args: ReproduceArgs) -> anyhow::Result<()> {
    let ReproduceArgs {
        out,
        json,
        seed,
        only,
        record,
        data_dir,
        frame_decimation,
    } = args;
    let keys: Vec<&str> = suite::experiments().iter().map(|e| e.key).collect();
    let wanted: Option<Vec<String>> = only
        .as_deref()
        .map(|o| o.split(',').map(|k| k.trim().to_string()).collect());
    if let Some(w) = &wanted {
        if let Some(bad) = w.iter().find(|k| !keys.contains(&k.as_str())) {
            return Err(usage(format!(
                "unknown experiment `{bad}`: use {}",
                keys.join(", ")
            )));
        }
    }
    let started = std::time::Instant::now();
    // The run catalog records one run at a time.
    let threads = if record {
        1
    } else {
        std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(4)
    };
    eprintln!(
        "reproducing the thesis's experiments on the digital twin (simulated), {threads} at a time"
    );
    let catalog = if record {
        let dir = data_dir.unwrap_or_else(RecordingConfig::default_data_dir);
        let recorder = Recorder::open(&dir, &Config::default())
            .with_context(|| format!("cannot record runs in {}", dir.display()))?;
        eprintln!("recording every run into {}", dir.display());
        Some(CatalogRecorder {
            recorder,
            frame_decimation,
            recorded: Mutex::new(Vec::new()),
        })
    } else {
        None
    };
    let results = suite::run_all(
        seed,
        threads,
        wanted.as_deref(),
        &|line| eprintln!("{line}"),
        catalog.as_ref().map(|c| c as &dyn suite::RunRecorder),
    )?;
    if let Some(c) = &catalog {
        c.recorder.shutdown();
        for (id, name) in c.recorded.lock().unwrap_or_else(|p| p.into_inner()).iter() {
            eprintln!("recorded run {id}: {name}");
        }
    }
    let wall = started.elapsed().as_secs_f64();
    report::write_all(&out, &results, seed, wall)
        .with_context(|| format!("writing {}", out.display()))?;
    if json {
        println!("{}", report::metrics_json(&results));
    } else {
        println!("{}", report::markdown(&results, seed, wall));
    }
    eprintln!(
        "wrote {}/report.md, runs/*.csv, plots/*.svg in {wall:.0} s",
        out.display()
    );
    Ok(())
}
