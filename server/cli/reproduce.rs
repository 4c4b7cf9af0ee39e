//! `microsteer reproduce`: the thesis's experiments on the twin, over several seeds, as a
//! markdown report, CSV samples and SVG plots (or one JSON object of every metric's median, p90,
//! worst seed and pass rate); with `--robustness`, the same over the named scenarios of a twin
//! that does not tell the controller the truth.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use microsteer::config::Config;
use microsteer::experiments::{report, robustness, suite};
use microsteer::recording::{Recorder, RecordingConfig, StartRun};

use super::{load_config_from, usage};

#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// Output folder.
    #[arg(long, default_value = "out/reproduce")]
    out: PathBuf,
    /// Print `{experiment: {setup: {"median": {..}, "p90": {..}, "worst": {..}, "pass_rate": r,
    /// "seeds": N}}}` on stdout (with `--robustness`: `{scenario: {experiment: {setup: ..}}}`).
    #[arg(long)]
    json: bool,
    /// The robustness sweep: every scenario (`--scenarios`) x the step at 10, 30 and 100 Hz,
    /// the circle, the figure-eight and the smooth square, with `best` and the thesis's
    /// baselines; writes robustness.md, robustness.json and a pass-rate heat map per setup.
    #[arg(long)]
    robustness: bool,
    /// With `--robustness`: only these scenarios (comma-separated: nominal, weaker, stronger,
    /// delay_low, delay_high, drift_fast, coils, crowd, sunk, timing, heating).
    #[arg(long)]
    scenarios: Option<String>,
    /// With `--robustness`: only these setups (comma-separated: best, thesis,
    /// thesis_pi_current); an experiment none of them runs is left out.
    #[arg(long)]
    setups: Option<String>,
    /// First seed of the twin; the runs use `seeds` seeds from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// How many seeds each setup runs with.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// Runs at a time (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Only these experiments (comma-separated keys: step, table1, circle, figure_eight,
    /// square_simple, square_smooth, ablation, allocation, potential, local_minimum, astar,
    /// time_objective, combined; with `--robustness`: step_10hz, step_30hz, step_100hz, circle,
    /// figure_eight, square_smooth).
    #[arg(long)]
    only: Option<String>,
    /// The twin: `harder` (the plant differs from the controller's model, actuation one frame
    /// plus 5 ms after exposure, motion blur, 4 other beads) or `easy` (none of these).
    #[arg(long, default_value = "harder", value_parser = ["harder", "easy"])]
    twin: String,
    /// Plant alpha against the controller's, relative (harder: -0.15).
    #[arg(long, allow_hyphen_values = true)]
    alpha_error: Option<f64>,
    /// Plant bead diameter against the controller's, relative (harder: 0.05).
    #[arg(long, allow_hyphen_values = true)]
    diameter_error: Option<f64>,
    /// Each coil this far from where the model has it [um] (harder: 300).
    #[arg(long)]
    coil_offset_um: Option<f64>,
    /// Plant field against the model's, relative (harder: -0.05).
    #[arg(long, allow_hyphen_values = true)]
    field_scale_error: Option<f64>,
    /// Exposure-to-actuation delay in loop periods (harder: 1).
    #[arg(long)]
    delay_frames: Option<f64>,
    /// Further actuation delay [s] (harder: 0.005).
    #[arg(long)]
    processing_delay_s: Option<f64>,
    /// Exposure time, for motion blur [s] (harder: 0.01).
    #[arg(long)]
    exposure_s: Option<f64>,
    /// Other beads in view (harder: 4).
    #[arg(long)]
    extra_beads: Option<usize>,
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

pub fn run(args: ReproduceArgs, config_path: Option<&Path>) -> anyhow::Result<()> {
    let ReproduceArgs {
        out,
        json,
        robustness,
        scenarios,
        setups,
        seed,
        seeds,
        jobs,
        only,
        twin,
        alpha_error,
        diameter_error,
        coil_offset_um,
        field_scale_error,
        delay_frames,
        processing_delay_s,
        exposure_s,
        extra_beads,
        record,
        data_dir,
        frame_decimation,
    } = args;
    let mut twin = if twin == "easy" {
        suite::Twin::easy()
    } else {
        suite::Twin::harder()
    };
    let set = |slot: &mut f64, v: Option<f64>| {
        if let Some(v) = v {
            *slot = v;
        }
    };
    set(&mut twin.alpha_error, alpha_error);
    set(&mut twin.diameter_error, diameter_error);
    set(&mut twin.coil_offset_um, coil_offset_um);
    set(&mut twin.field_scale_error, field_scale_error);
    set(&mut twin.delay_frames, delay_frames);
    set(&mut twin.processing_delay_s, processing_delay_s);
    set(&mut twin.exposure_s, exposure_s);
    if let Some(n) = extra_beads {
        twin.extra_beads = n;
    }
    let (base, source) = load_config_from(config_path)?;
    let config_label = match &source {
        microsteer::config::ConfigSource::File(path) => path.display().to_string(),
        microsteer::config::ConfigSource::BuiltIn => "the built-in config/sim.toml".to_string(),
    };
    let list = |s: &Option<String>| -> Option<Vec<String>> {
        s.as_deref()
            .map(|o| o.split(',').map(|k| k.trim().to_string()).collect())
    };
    let wanted = list(&only);
    let keys: Vec<&str> = if robustness {
        robustness::experiments_for(&robustness::scenarios()[0])
            .iter()
            .map(|e| e.key)
            .collect()
    } else {
        suite::experiments().iter().map(|e| e.key).collect()
    };
    if let Some(w) = &wanted {
        if let Some(bad) = w.iter().find(|k| !keys.contains(&k.as_str())) {
            return Err(usage(format!(
                "unknown experiment `{bad}`{}: use {}",
                if robustness { " for --robustness" } else { "" },
                keys.join(", ")
            )));
        }
    }
    if scenarios.is_some() && !robustness {
        return Err(usage("--scenarios needs --robustness"));
    }
    if setups.is_some() && !robustness {
        return Err(usage("--setups needs --robustness"));
    }
    if robustness && record {
        return Err(usage("--record does not go with --robustness"));
    }
    if seeds == 0 {
        return Err(usage("--seeds must be at least 1"));
    }
    if jobs == Some(0) {
        return Err(usage("--jobs must be at least 1"));
    }
    let seed_list: Vec<u64> = (seed..seed.saturating_add(seeds)).collect();
    if robustness {
        let threads =
            jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        return run_robustness(RobustnessRun {
            base: &base,
            config_label: config_label.clone(),
            out: &out,
            json,
            scenarios: list(&scenarios),
            setups: list(&setups),
            only: wanted,
            seeds: seed_list,
            threads,
        });
    }
    // The run catalog records one run at a time.
    let threads = if record {
        1
    } else {
        jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    };
    eprintln!(
        "reproducing the thesis's experiments on the digital twin (simulated) from {}, {} seeds, {threads} runs at a time",
        config_label,
        seed_list.len()
    );
    // Every setting the suite changes, as applied: the common ones once, then each setup's.
    let mut common: Option<Vec<suite::Override>> = None;
    let mut per_setup = Vec::new();
    for e in suite::experiments()
        .iter()
        .filter(|e| wanted.as_ref().is_none_or(|w| w.iter().any(|k| k == e.key)))
    {
        for run in &e.runs {
            let setup = &run.setup;
            let o = suite::overrides_for(e, setup, seed, &base, &twin);
            per_setup.push((e.key, setup.label, o.clone()));
            common = Some(match common {
                None => o,
                Some(c) => c.into_iter().filter(|x| o.contains(x)).collect(),
            });
        }
    }
    let common = common.unwrap_or_default();
    let line = |o: &suite::Override| format!("`{} = {}`: {}", o.key, o.value, o.why);
    eprintln!("overrides on top of {config_label} (every run):");
    for o in &common {
        eprintln!("  {}", line(o));
    }
    for (experiment, label, o) in &per_setup {
        let own: Vec<String> = o
            .iter()
            .filter(|x| !common.contains(x))
            .map(|x| format!("{} = {}", x.key, x.value))
            .collect();
        eprintln!("  {experiment}/{label}: {}", own.join(", "));
    }
    let catalog = if record {
        let dir = data_dir.unwrap_or_else(RecordingConfig::default_data_dir);
        let recorder = Recorder::open(&dir, &base)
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
    let started = std::time::Instant::now();
    let results = suite::run_all(
        &base,
        &twin,
        &seed_list,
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
    let info = report::ReportInfo {
        seeds: seed_list,
        wall_s: started.elapsed().as_secs_f64(),
        config: config_label.clone(),
        overrides: common
            .iter()
            .map(|o| {
                if o.key == "sim.seed" {
                    format!("`sim.seed` = each of the seeds: {}", o.why)
                } else {
                    line(o)
                }
            })
            .collect(),
    };
    report::write_all(&out, &results, &info)
        .with_context(|| format!("writing {}", out.display()))?;
    if json {
        println!("{}", report::metrics_json(&results));
    } else {
        println!("{}", report::markdown(&results, &info));
    }
    eprintln!(
        "wrote {}/report.md, runs/*.csv, plots/*.svg in {:.0} s",
        out.display(),
        info.wall_s
    );
    Ok(())
}

/// What `--robustness` runs.
struct RobustnessRun<'a> {
    base: &'a Config,
    /// Where the base configuration came from (a file, or the built-in one).
    config_label: String,
    out: &'a Path,
    json: bool,
    scenarios: Option<Vec<String>>,
    setups: Option<Vec<String>>,
    only: Option<Vec<String>>,
    seeds: Vec<u64>,
    threads: usize,
}

/// `reproduce --robustness`: the sweep, its report and its JSON.
fn run_robustness(r: RobustnessRun) -> anyhow::Result<()> {
    let all = robustness::scenarios();
    let names: Vec<&str> = all.iter().map(|s| s.name).collect();
    if let Some(w) = &r.scenarios {
        if let Some(bad) = w.iter().find(|k| !names.contains(&k.as_str())) {
            return Err(usage(format!(
                "unknown scenario `{bad}`: use {}",
                names.join(", ")
            )));
        }
    }
    if let Some(w) = &r.setups {
        if let Some(bad) = w.iter().find(|k| !robustness::SETUPS.contains(&k.as_str())) {
            return Err(usage(format!(
                "unknown setup `{bad}` for --robustness: use {}",
                robustness::SETUPS.join(", ")
            )));
        }
    }
    let keep_setup = |label: &str| {
        r.setups
            .as_ref()
            .is_none_or(|w| w.iter().any(|k| k == label))
    };
    let plan: Vec<_> = all
        .into_iter()
        .filter(|s| {
            r.scenarios
                .as_ref()
                .is_none_or(|w| w.iter().any(|k| k == s.name))
        })
        .map(|s| {
            let experiments = robustness::experiments_for(&s)
                .into_iter()
                .filter(|e| r.only.as_ref().is_none_or(|w| w.iter().any(|k| k == e.key)))
                .map(|mut e| {
                    e.runs.retain(|run| keep_setup(run.setup.label));
                    e
                })
                .filter(|e| !e.runs.is_empty())
                .collect();
            (s, experiments)
        })
        .collect();
    eprintln!(
        "robustness sweep on the digital twin (simulated) from {}: {} scenarios, {} seeds, {} runs at a time",
        r.config_label,
        plan.len(),
        r.seeds.len(),
        r.threads
    );
    for (s, _) in &plan {
        let setup = suite::Setup::best();
        let own: Vec<String> = suite::overrides(&setup, r.seeds[0], r.base, &s.twin)
            .iter()
            .filter(|o| o.key.starts_with("sim.") || o.key.starts_with("estimator."))
            .map(|o| format!("{} = {}", o.key, o.value))
            .collect();
        eprintln!("  {}: {}", s.name, own.join(", "));
    }
    let started = std::time::Instant::now();
    let sweep = robustness::run_sweep(r.base, plan, &r.seeds, r.threads, &|line| {
        eprintln!("{line}")
    })?;
    let info = robustness::SweepInfo {
        seeds: r.seeds,
        wall_s: started.elapsed().as_secs_f64(),
        threads: r.threads,
        config: r.config_label.clone(),
    };
    robustness::write_all(r.out, &sweep, &info)
        .with_context(|| format!("writing {}", r.out.display()))?;
    if r.json {
        println!("{}", robustness::sweep_json(&sweep));
    } else {
        println!("{}", robustness::markdown(&sweep, &info));
    }
    eprintln!(
        "wrote {}/robustness.md, robustness.json, robustness_*.svg in {:.0} s",
        r.out.display(),
        info.wall_s
    );
    Ok(())
}
