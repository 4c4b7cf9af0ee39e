//! `reproduce --robustness`: named scenarios of a twin that does not tell the controller the
//! truth (issue 25), each run with the same experiments, setups and seeds, summarised per
//! scenario (median, p90, worst, pass rate) into a table, a pass-rate heat map per setup and
//! one JSON object `{scenario: {experiment: {setup: {"median", "p90", "worst", "pass_rate",
//! "seeds"}}}}`. Everything here is simulated.
//!
//! Every scenario starts from the harder twin (`nominal`) and changes one thing; magnitudes are
//! PHYSICS.md's ("What a real rig brings that the model does not know").

use std::fmt::Write as _;
use std::path::Path as FsPath;

use plotters::prelude::*;
use serde_json::{json, Value};

use super::report::{fmt, summarise_over, summary_json, Summary};
use super::runner::{run_jobs, Job, RunResult, SuiteError};
use super::setups::Setup;
use super::table::{
    circle_experiment, figure_eight_experiment, square_smooth_experiment, step_experiment,
    Experiment, Goal, Run, Task,
};
use super::twin::Twin;
use crate::config::Config;
use crate::control::SwitchRule;

/// One twin of the sweep.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: &'static str,
    pub description: &'static str,
    pub twin: Twin,
}

/// The scenarios, in the order of the report: `nominal` (the harder twin) and one change each.
pub fn scenarios() -> Vec<Scenario> {
    let nominal = Twin::harder();
    let with = |name, description, twin: Twin| Scenario {
        name,
        description,
        twin,
    };
    vec![
        with(
            "nominal",
            "the harder twin: alpha -15 %, diameter +5 %, coils 300 um off, field -5 %, actuation one frame + 5 ms after exposure, 10 ms exposure, 4 other beads; the loop told its delay, exposure and drift statistics exactly",
            nominal.clone(),
        ),
        with(
            "weaker",
            "the plant's force 0.6 of the model's",
            Twin {
                force_factor: Some(0.6),
                ..nominal.clone()
            },
        ),
        with(
            "stronger",
            "the plant's force 1.4 of the model's (more loop gain: the dangerous sign)",
            Twin {
                force_factor: Some(1.4),
                ..nominal.clone()
            },
        ),
        with(
            "delay_low",
            "the loop is told 0.7 of the true actuation delay",
            Twin {
                told_delay_factor: 0.7,
                ..nominal.clone()
            },
        ),
        with(
            "delay_high",
            "the loop is told 1.3 of the true actuation delay",
            Twin {
                told_delay_factor: 1.3,
                ..nominal.clone()
            },
        ),
        with(
            "drift_fast",
            "the world's drift sigma 30 um/s with a 0.5 s correlation time; the estimator is not told (it keeps 15 um/s, 3 s)",
            Twin {
                drift: Some((30.0, 0.5)),
                ..nominal.clone()
            },
        ),
        with(
            "coils",
            "per coil: gain sigma 3 %, in-plane tilt sigma 1.5 deg about its centre, offset 354 um per axis (0.5 mm RMS) instead of the fixed 300 um",
            Twin {
                coil_offset_um: 0.0,
                coil_gain_sigma: Some(0.03),
                coil_tilt_sigma_deg: Some(1.5),
                coil_offset_sigma_um: Some(500.0 / std::f64::consts::SQRT_2),
                ..nominal.clone()
            },
        ),
        with(
            "crowd",
            "six beads in view (five others), each entraining the water at the others (Stokeslet far field)",
            Twin {
                extra_beads: 5,
                hydrodynamic_coupling: Some(true),
                ..nominal.clone()
            },
        ),
        with(
            "sunk",
            "the steered bead lies on the floor: drag 3.0x Stokes (Goldman-Cox-Brenner at a 1 um gap), Coulomb stiction 5e-11 N",
            Twin {
                sunk: Some(true),
                ..nominal.clone()
            },
        ),
        with(
            "timing",
            "camera timing jitter 5 ms (the loop is not told) and 1 % of frames dropped",
            Twin {
                camera_timing: Some((0.005, 0.01)),
                ..nominal.clone()
            },
        ),
        with(
            "heating",
            "the coils warm the water (0.3 K/W, 120 s), which starts 5 K warmer than the model assumes: viscosity -11 % and falling",
            Twin {
                heating: Some(5.0),
                ..nominal
            },
        ),
    ]
}

/// The experiments of the sweep for `scenario`: the step at 10, 30 and 100 Hz (`best` at each
/// rate; the thesis's PI at its 10 Hz), the circle, the figure-eight and the smooth square, with
/// `best` and the thesis's baselines (`thesis`, Part II, and `thesis_pi_current`, Part I as
/// built; the ablation `thesis_pi_velocity` is left out to keep the sweep within 20 minutes on
/// two cores). The step's goal is issue 26's: 2-D max error within 3 um at 30 and 100 Hz, 5 um
/// at 10 Hz, 10 um for a bead on the floor; its steady state is its last 5 s (the weaker plant
/// takes about 5 s to arrive). Durations are the suite's or shorter, the shortest that still
/// give `best` most of a lap (10 s) and the thesis's PI 30 s.
pub fn experiments_for(scenario: &Scenario) -> Vec<Experiment> {
    let sunk = scenario.twin.sunk == Some(true);
    let step_goal = |um: f64| {
        Some(Goal::Step {
            max_error_2d_um: if sunk { 10.0 } else { um },
        })
    };
    let step = |key, rate_hz: f64, goal_um, extra: Vec<Run>| {
        let mut runs = vec![Run {
            setup: Setup::best_at(rate_hz),
            duration_s: 10.0,
        }];
        runs.extend(extra);
        Experiment {
            key,
            task: Task::Step {
                target: nalgebra::Vector2::new(400.0, 300.0),
                steady_from_s: None,
            },
            runs,
            goal: step_goal(goal_um),
            ..step_experiment()
        }
    };
    let run = |setup, duration_s| Run { setup, duration_s };
    vec![
        step(
            "step_10hz",
            10.0,
            5.0,
            vec![run(Setup::thesis_pi_current(), 40.0)],
        ),
        step("step_30hz", 30.0, 3.0, Vec::new()),
        step("step_100hz", 100.0, 3.0, Vec::new()),
        Experiment {
            runs: vec![
                run(Setup::best(), 10.0),
                run(Setup::thesis_line(SwitchRule::Smooth), 20.0),
                run(Setup::thesis_pi_current_with(3.0, 1.8), 30.0),
            ],
            ..circle_experiment()
        },
        Experiment {
            runs: vec![
                run(Setup::best(), 10.0),
                run(Setup::thesis_line(SwitchRule::Smooth), 25.0),
                run(Setup::thesis_pi_current_with(15.5, 1.2), 30.0),
            ],
            ..figure_eight_experiment()
        },
        Experiment {
            runs: vec![
                run(Setup::best(), 10.0),
                run(Setup::thesis_line(SwitchRule::Smooth), 20.0),
            ],
            ..square_smooth_experiment()
        },
    ]
}

/// The setups of the sweep, in the order of its tables.
pub const SETUPS: [&str; 3] = ["best", "thesis", "thesis_pi_current"];

/// One scenario's experiments and their results.
pub struct ScenarioResults {
    pub scenario: Scenario,
    pub experiments: Vec<Experiment>,
    pub results: Vec<RunResult>,
}

impl ScenarioResults {
    pub fn summaries(&self) -> Vec<(&'static str, &'static str, Summary)> {
        summarise_over(&self.experiments, &self.results)
    }
}

/// Run every experiment of every `plan` entry (a scenario and its experiments) with every seed,
/// `threads` runs at a time, the longest runs first so the cores finish together.
pub fn run_sweep(
    base: &Config,
    plan: Vec<(Scenario, Vec<Experiment>)>,
    seeds: &[u64],
    threads: usize,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Vec<ScenarioResults>, SuiteError> {
    let mut jobs: Vec<(usize, Job)> = Vec::new();
    for (k, (scenario, experiments)) in plan.iter().enumerate() {
        for e in experiments {
            for r in &e.runs {
                for &seed in seeds {
                    jobs.push((
                        k,
                        Job {
                            experiment: e,
                            setup: &r.setup,
                            duration_s: r.duration_s,
                            seed,
                            base,
                            twin: &scenario.twin,
                            label: format!("{}: ", scenario.name),
                        },
                    ));
                }
            }
        }
    }
    // Ticks (and so time) go with the duration times the rate.
    jobs.sort_by(|a, b| {
        let cost = |j: &Job| j.duration_s * j.setup.rate_hz;
        cost(&b.1).total_cmp(&cost(&a.1))
    });
    let (owners, jobs): (Vec<usize>, Vec<Job>) = jobs.into_iter().unzip();
    let results = run_jobs(&jobs, threads, progress, None)?;
    drop(jobs);
    let mut out: Vec<ScenarioResults> = plan
        .into_iter()
        .map(|(scenario, experiments)| ScenarioResults {
            scenario,
            experiments,
            results: Vec::new(),
        })
        .collect();
    for (k, r) in owners.into_iter().zip(results) {
        out[k].results.push(r);
    }
    Ok(out)
}

/// `{scenario: {experiment: {setup: {"median", "p90", "worst", "pass_rate", "seeds"}}}}`.
pub fn sweep_json(sweep: &[ScenarioResults]) -> Value {
    let mut out = serde_json::Map::new();
    for s in sweep {
        let mut by_experiment = serde_json::Map::new();
        for (experiment, setup, summary) in s.summaries() {
            by_experiment
                .entry(experiment.to_string())
                .or_insert_with(|| json!({}))[setup] = summary_json(&summary);
        }
        out.insert(s.scenario.name.to_string(), Value::Object(by_experiment));
    }
    Value::Object(out)
}

/// How the sweep was made, for its report.
#[derive(Clone, Debug)]
pub struct SweepInfo {
    pub seeds: Vec<u64>,
    pub wall_s: f64,
    pub threads: usize,
    pub config: String,
}

/// The metrics of each experiment the sweep's tables show: what its goal is made of.
fn headline(key: &str) -> &'static [&'static str] {
    match key {
        k if k.starts_with("step") => &[
            "max_error_2d_um",
            "settling_time_s",
            "tracker_max_error_2d_um",
        ],
        "circle" => &[
            "speed_to_limit",
            "rms_cross_track_um",
            "accurate_speed_um_s",
        ],
        "figure_eight" => &["mean_speed_um_s", "rms_cross_track_um", "speed_to_limit"],
        _ => &["max_overshoot_um", "max_corner_cut_um", "speed_to_limit"],
    }
}

/// The sweep's markdown report: the scenarios, the pass rates, then per experiment and setup a
/// table of scenarios with the goal's metrics (median, p90, worst).
pub fn markdown(sweep: &[ScenarioResults], info: &SweepInfo) -> String {
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# microsteer: robustness of the thesis's experiments on twins that do not tell the truth\n\n\
         **Simulated.** Every number comes from the digital twin (configuration `{}`) in virtual\n\
         time through the whole loop, {} seeds per cell ({}), {} runs at a time; the sweep took\n\
         {:.0} s of wall time. Each scenario changes one thing of the harder twin (`nominal`). A\n\
         cell is the median over the seeds with the 90th percentile and the worst seed in brackets.\n\
         No goal is set for today's controllers here: the pass rates are against the goals of\n\
         issues 15 and 26, the measure for the next issue.\n",
        info.config,
        info.seeds.len(),
        info.seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", "),
        info.threads,
        info.wall_s
    );
    let _ = writeln!(md, "## Scenarios\n");
    for s in sweep {
        let _ = writeln!(md, "- `{}`: {}.", s.scenario.name, s.scenario.description);
    }
    if let Some(first) = sweep.first() {
        let _ = writeln!(md, "\n## Goals\n");
        for e in &first.experiments {
            if let Some(g) = e.goal {
                let _ = writeln!(md, "- `{}`: {}.", e.key, g.describe());
            }
        }
        let _ = writeln!(
            md,
            "- `step_*` with `sunk`: the 2-D max error within 10 um."
        );
    }
    let experiments: Vec<&'static str> = sweep
        .first()
        .map(|s| s.experiments.iter().map(|e| e.key).collect())
        .unwrap_or_default();
    for setup in SETUPS {
        let runs_it: Vec<&str> = experiments
            .iter()
            .copied()
            .filter(|k| {
                sweep
                    .iter()
                    .any(|s| s.summaries().iter().any(|(e, l, _)| e == k && *l == setup))
            })
            .collect();
        if runs_it.is_empty() {
            continue;
        }
        let _ = writeln!(md, "\n## Pass rate of `{setup}`\n");
        let _ = writeln!(md, "![pass rate of {setup}](robustness_{setup}.svg)\n");
        let mut header = String::from("| scenario |");
        let mut rule = String::from("| --- |");
        for k in &runs_it {
            let _ = write!(header, " `{k}` |");
            rule.push_str(" --- |");
        }
        let _ = writeln!(md, "{header}\n{rule}");
        for s in sweep {
            let summaries = s.summaries();
            let mut row = format!("| `{}` |", s.scenario.name);
            for k in &runs_it {
                let rate = summaries
                    .iter()
                    .find(|(e, l, _)| e == k && *l == setup)
                    .and_then(|(_, _, x)| x.pass_rate);
                let _ = write!(row, " {} |", fmt(rate));
            }
            let _ = writeln!(md, "{row}");
        }
    }
    for key in &experiments {
        for setup in SETUPS {
            let rows: Vec<(&str, Summary)> = sweep
                .iter()
                .filter_map(|s| {
                    s.summaries()
                        .into_iter()
                        .find(|(e, l, _)| e == key && *l == setup)
                        .map(|(_, _, x)| (s.scenario.name, x))
                })
                .collect();
            if rows.is_empty() {
                continue;
            }
            let metrics = headline(key);
            let _ = writeln!(md, "\n## `{key}` with `{setup}`\n");
            let mut header = String::from("| scenario | pass rate |");
            let mut rule = String::from("| --- | --- |");
            for m in metrics {
                let _ = write!(header, " `{m}` |");
                rule.push_str(" --- |");
            }
            let _ = writeln!(md, "{header}\n{rule}");
            for (name, s) in &rows {
                let mut row = format!("| `{name}` | {} |", fmt(s.pass_rate));
                for m in metrics {
                    let _ = write!(
                        row,
                        " {} ({}, {}) |",
                        fmt(s.median.get(*m).copied()),
                        fmt(s.p90.get(*m).copied()),
                        fmt(s.worst.get(*m).copied())
                    );
                }
                let _ = writeln!(md, "{row}");
            }
            let faults: Vec<String> = rows
                .iter()
                .flat_map(|(name, s)| s.faults.iter().map(move |f| format!("`{name}` {f}")))
                .collect();
            if !faults.is_empty() {
                let _ = writeln!(
                    md,
                    "\nEnded early (the loop latched a fault and zeroed the coils): {}.",
                    faults.join("; ")
                );
            }
        }
    }
    md
}

fn plot_error<E: std::fmt::Debug>(e: E) -> std::io::Error {
    std::io::Error::other(format!("plot: {e:?}"))
}

/// The pass rate of `setup` as a heat map, scenarios down, experiments across (red 0, green 1,
/// grey where the setup does not run the experiment), each cell labelled with its rate.
pub fn write_heat_map(
    path: &FsPath,
    sweep: &[ScenarioResults],
    setup: &str,
) -> std::io::Result<()> {
    let experiments: Vec<&'static str> = sweep
        .first()
        .map(|s| s.experiments.iter().map(|e| e.key).collect())
        .unwrap_or_default();
    let (cell_w, cell_h, left, top) = (110i32, 30i32, 110i32, 60i32);
    let width = (left + cell_w * experiments.len() as i32 + 20) as u32;
    let height = (top + cell_h * sweep.len() as i32 + 20) as u32;
    let root = SVGBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let title = ("sans-serif", 16).into_font();
    root.draw(&Text::new(
        format!("pass rate of {setup} (simulated)"),
        (left, 10),
        title,
    ))
    .map_err(plot_error)?;
    let label = ("sans-serif", 12).into_font();
    for (j, key) in experiments.iter().enumerate() {
        root.draw(&Text::new(
            key.to_string(),
            (left + cell_w * j as i32 + 6, top - 18),
            label.clone(),
        ))
        .map_err(plot_error)?;
    }
    for (i, s) in sweep.iter().enumerate() {
        let y = top + cell_h * i as i32;
        root.draw(&Text::new(
            s.scenario.name.to_string(),
            (8, y + 9),
            label.clone(),
        ))
        .map_err(plot_error)?;
        let summaries = s.summaries();
        for (j, key) in experiments.iter().enumerate() {
            let x = left + cell_w * j as i32;
            let rate = summaries
                .iter()
                .find(|(e, l, _)| e == key && *l == setup)
                .and_then(|(_, _, x)| x.pass_rate);
            let colour = match rate {
                Some(r) => RGBColor(
                    (215.0 - 170.0 * r) as u8,
                    (48.0 + 130.0 * r) as u8,
                    (39.0 + 40.0 * r) as u8,
                ),
                None => RGBColor(220, 220, 220),
            };
            root.draw(&Rectangle::new(
                [(x, y), (x + cell_w - 2, y + cell_h - 2)],
                colour.filled(),
            ))
            .map_err(plot_error)?;
            if let Some(r) = rate {
                root.draw(&Text::new(
                    format!("{r:.1}"),
                    (x + cell_w / 2 - 10, y + 9),
                    label.clone().color(&WHITE),
                ))
                .map_err(plot_error)?;
            }
        }
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

/// Write `robustness.md`, `robustness.json` and a heat map per setup into `dir`.
pub fn write_all(dir: &FsPath, sweep: &[ScenarioResults], info: &SweepInfo) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    for setup in SETUPS {
        let runs = sweep
            .iter()
            .any(|s| s.results.iter().any(|r| r.setup.label == setup));
        if runs {
            write_heat_map(&dir.join(format!("robustness_{setup}.svg")), sweep, setup)?;
        }
    }
    std::fs::write(dir.join("robustness.md"), markdown(sweep, info))?;
    std::fs::write(
        dir.join("robustness.json"),
        serde_json::to_string_pretty(&sweep_json(sweep)).unwrap_or_default(),
    )?;
    Ok(())
}
