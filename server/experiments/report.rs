//! The suite's outputs: a markdown report with the comparison table, a CSV of samples per run,
//! SVG plots (path vs trajectory, error vs time), and one JSON object of every metric.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path as FsPath;

use plotters::prelude::*;
use serde_json::{json, Value};

use super::runner::RunResult;
use super::table::{experiments, Experiment, Goal, Task};
use crate::planning::Obstacle;

/// Is a larger value of `metric` better? (Speeds, reaching, clearance, efficiency.) Every
/// other metric is an error, a time, a count or a jump: smaller is better.
pub fn higher_is_better(metric: &str) -> bool {
    metric.contains("speed")
        || metric == "reached"
        || metric == "min_clearance_um"
        || metric == "mean_force_efficiency"
}

/// One setup of one experiment over its seeds.
#[derive(Clone, Debug, Default)]
pub struct Summary {
    /// Per metric: the median over seeds (NaN if the middle seeds have none).
    pub median: BTreeMap<String, f64>,
    /// Per metric: the 90th percentile from best to worst (nearest rank: the 9th best of 10
    /// seeds), NaN counting as worst.
    pub p90: BTreeMap<String, f64>,
    /// Per metric: the worst seed's value; NaN (null) counts as worst (never settled, never
    /// reached).
    pub worst: BTreeMap<String, f64>,
    pub seeds: usize,
    /// Share of seeds that met the experiment's goal (`None` without a goal).
    pub pass_rate: Option<f64>,
    /// Faults that ended a run early, with their seed.
    pub faults: Vec<String>,
}

/// Sort key from best to worst, NaN last.
fn rank(metric: &str, v: f64) -> f64 {
    if v.is_nan() {
        f64::INFINITY
    } else if higher_is_better(metric) {
        -v
    } else {
        v
    }
}

/// The summary of `runs` (one setup of one experiment, over seeds) against `goal`.
pub fn summary_of(runs: &[&RunResult], goal: Option<Goal>) -> Summary {
    let mut out = Summary {
        seeds: runs.len(),
        ..Summary::default()
    };
    if runs.is_empty() {
        return out;
    }
    let named: Vec<Vec<(&'static str, f64)>> = runs.iter().map(|r| r.metrics.named()).collect();
    let names: std::collections::BTreeSet<&'static str> = named
        .iter()
        .flat_map(|m| m.iter().map(|(k, _)| *k))
        .collect();
    for name in names {
        let mut v: Vec<f64> = named
            .iter()
            .map(|m| {
                m.iter()
                    .find(|(k, _)| *k == name)
                    .map_or(f64::NAN, |(_, v)| *v)
            })
            .collect();
        v.sort_by(|a, b| rank(name, *a).total_cmp(&rank(name, *b)));
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        let p90 = v[((0.9 * n as f64).ceil() as usize).clamp(1, n) - 1];
        out.median.insert(name.to_string(), median);
        out.p90.insert(name.to_string(), p90);
        out.worst.insert(name.to_string(), v[n - 1]);
    }
    out.pass_rate = goal
        .map(|g| runs.iter().filter(|r| g.passes(&r.metrics)).count() as f64 / runs.len() as f64);
    for r in runs {
        if let Some(f) = &r.fault {
            out.faults.push(format!("seed {}: {f}", r.seed));
        }
    }
    out
}

/// Every (experiment, setup label) with its runs' summary, in the suite's order.
pub fn summarise(results: &[RunResult]) -> Vec<(&'static str, &'static str, Summary)> {
    summarise_over(&experiments(), results)
}

/// [`summarise`] over a table of experiments of one's own (the robustness sweep's).
pub fn summarise_over(
    table: &[Experiment],
    results: &[RunResult],
) -> Vec<(&'static str, &'static str, Summary)> {
    let mut out = Vec::new();
    for e in table {
        for run in &e.runs {
            let runs: Vec<&RunResult> = results
                .iter()
                .filter(|r| r.experiment == e.key && r.setup.label == run.setup.label)
                .collect();
            if !runs.is_empty() {
                out.push((e.key, run.setup.label, summary_of(&runs, e.goal)));
            }
        }
    }
    out
}

fn json_metrics(m: &BTreeMap<String, f64>) -> Value {
    Value::Object(
        m.iter()
            .map(|(k, v)| {
                (
                    k.clone(),
                    if v.is_finite() { json!(v) } else { Value::Null },
                )
            })
            .collect(),
    )
}

/// One summary as JSON: `{"median": {metric: v}, "p90": {..}, "worst": {..}, "pass_rate": r
/// (null without a goal), "seeds": N}` (NaN as null).
pub fn summary_json(s: &Summary) -> Value {
    json!({
        "median": json_metrics(&s.median),
        "p90": json_metrics(&s.p90),
        "worst": json_metrics(&s.worst),
        "pass_rate": s.pass_rate,
        "seeds": s.seeds,
    })
}

/// Every metric as `{experiment: {setup: {"median": {metric: v}, "p90": {..}, "worst": {..},
/// "pass_rate": r, "seeds": N}}}` (NaN as null). A setup that was renamed is written under its
/// earlier names too (`thesis_pi_velocity` also as `thesis_pi`, and as `thesis` in the step).
pub fn metrics_json(results: &[RunResult]) -> Value {
    metrics_json_over(&experiments(), results)
}

/// [`metrics_json`] over a table of one's own.
pub fn metrics_json_over(table: &[Experiment], results: &[RunResult]) -> Value {
    let mut out = serde_json::Map::new();
    for (experiment, label, s) in summarise_over(table, results) {
        let entry = out
            .entry(experiment.to_string())
            .or_insert_with(|| json!({}));
        let v = summary_json(&s);
        let aliases = table
            .iter()
            .filter(|e| e.key == experiment)
            .flat_map(|e| e.runs.iter())
            .filter(|r| r.setup.label == label)
            .flat_map(|r| r.setup.aliases.iter().copied());
        for alias in aliases {
            entry[alias] = v.clone();
        }
        entry[label] = v;
    }
    Value::Object(out)
}

/// A table cell: a dash for none or NaN, three significant figures or so otherwise.
pub(crate) fn fmt(v: Option<f64>) -> String {
    match v {
        None => "—".into(),
        Some(x) if x.is_nan() => "—".into(),
        Some(x) if x.abs() >= 100.0 => format!("{x:.0}"),
        Some(x) if x.abs() >= 10.0 => format!("{x:.1}"),
        Some(x) => format!("{x:.2}"),
    }
}

/// The metrics shown per experiment, in order.
fn shown(key: &str) -> &'static [&'static str] {
    const FOLLOW: &[&str] = &[
        "mean_speed_um_s",
        "speed_to_limit",
        "accurate_speed_um_s",
        "mean_limit_speed_um_s",
        "rms_cross_track_um",
        "max_cross_track_um",
        "tracker_rms_cross_track_um",
        "rms_shape_error_um",
        "max_shape_error_um",
        "tracker_rms_shape_error_um",
        "lost_ticks",
    ];
    const STEP: &[&str] = &[
        "mean_speed_um_s",
        "speed_x_um_s",
        "speed_y_um_s",
        "settling_time_s",
        "std_error_x_um",
        "std_error_y_um",
        "max_error_x_um",
        "max_error_y_um",
        "max_error_um",
        "max_error_2d_um",
        "tracker_std_error_x_um",
        "tracker_std_error_y_um",
        "tracker_max_error_x_um",
        "tracker_max_error_y_um",
        "tracker_max_error_2d_um",
        "max_overshoot_um",
        "lost_ticks",
    ];
    match key {
        k if k.starts_with("step") || k == "table1" => STEP,
        "circle" | "figure_eight" | "ablation" => FOLLOW,
        k if k.starts_with("square") => &[
            "max_overshoot_um",
            "max_corner_cut_um",
            "mean_speed_um_s",
            "speed_to_limit",
            "accurate_speed_um_s",
            "rms_cross_track_um",
            "max_cross_track_um",
            "tracker_rms_cross_track_um",
            "lost_ticks",
        ],
        "allocation" => &[
            "current_jump_rms_a",
            "wasted_current_fraction",
            "mean_force_efficiency",
            "rms_cross_track_um",
            "mean_speed_um_s",
            "speed_to_limit",
            "lost_ticks",
        ],
        "time_objective" => &[
            "planned_length_um",
            "path_length_um",
            "predicted_time_s",
            "time_to_target_s",
            "reached",
            "lost_ticks",
        ],
        _ => &[
            "reached",
            "time_to_target_s",
            "stuck",
            "collisions",
            "min_clearance_um",
            "path_length_um",
            "lost_ticks",
        ],
    }
}

/// What the report says about how it was made.
#[derive(Clone, Debug)]
pub struct ReportInfo {
    pub seeds: Vec<u64>,
    pub wall_s: f64,
    /// The configuration file the runs start from.
    pub config: String,
    /// The suite's overrides common to every setup (key = value: why).
    pub overrides: Vec<String>,
}

/// The markdown report.
pub fn markdown(results: &[RunResult], info: &ReportInfo) -> String {
    let mut md = String::new();
    let seeds = info
        .seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    let _ = writeln!(
        md,
        "# microsteer: the thesis's experiments on the digital twin\n\n\
         **Simulated.** Every number in the twin columns comes from the digital twin (configuration\n\
         `{}`), run in virtual time through the whole loop: rendered frames, the tracker, the\n\
         estimator, the controller, the allocator. Each cell is the median over {} seeds ({seeds}),\n\
         then in brackets the 90th percentile and the worst seed (a dash: that seed has no value,\n\
         e.g. never settled). `pass rate` is the share of seeds that met the experiment's goal.\n\
         The thesis column is Keuning's measurement on the real rig. The suite took {:.0} s.\n",
        info.config,
        info.seeds.len(),
        info.wall_s
    );
    let _ = writeln!(
        md,
        "## Settings the suite changes\n\nOn top of the configuration file, for every run:\n"
    );
    for o in &info.overrides {
        let _ = writeln!(md, "- {o}");
    }
    let summaries = summarise(results);
    let by_key: BTreeMap<(&str, &str), &Summary> =
        summaries.iter().map(|(e, l, s)| ((*e, *l), s)).collect();
    for e in experiments() {
        let labels: Vec<&str> = e
            .runs
            .iter()
            .map(|r| r.setup.label)
            .filter(|l| by_key.contains_key(&(e.key, *l)))
            .collect();
        if labels.is_empty() {
            continue;
        }
        let _ = writeln!(md, "\n## {} (`{}`; {})\n", e.title, e.key, e.source);
        for run in &e.runs {
            let setup = &run.setup;
            if labels.contains(&setup.label) {
                let aka = if setup.aliases.is_empty() {
                    String::new()
                } else {
                    format!(
                        " (called {} before issue 25; still written so in the JSON)",
                        setup
                            .aliases
                            .iter()
                            .map(|a| format!("`{a}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                };
                let _ = writeln!(
                    md,
                    "- `{}`{aka} ({:.1} s): {}. Runs: {}.",
                    setup.label,
                    run.duration_s,
                    setup.description,
                    setup.what_it_runs(&e.task)
                );
            }
        }
        for (key, value, why) in &e.world {
            let _ = writeln!(
                md,
                "- In this experiment's world: `{key} = {value}`: {why}."
            );
        }
        if let Some(goal) = e.goal {
            let _ = writeln!(md, "- Goal of a run: {}.", goal.describe());
        }
        let _ = writeln!(md);
        let mut header = String::from("| metric | thesis, real rig |");
        let mut rule = String::from("| --- | --- |");
        for l in &labels {
            let _ = write!(header, " `{l}` on the twin |");
            rule.push_str(" --- |");
        }
        let _ = writeln!(md, "{header}\n{rule}");
        for metric in shown(e.key) {
            let thesis: Vec<String> = e
                .thesis
                .iter()
                .filter(|(m, _, _)| m == metric)
                .map(|(_, who, v)| format!("{} ({who})", fmt(Some(*v))))
                .collect();
            let mut row = format!(
                "| `{metric}` | {} |",
                if thesis.is_empty() {
                    "—".into()
                } else {
                    thesis.join(", ")
                }
            );
            for l in &labels {
                let s = by_key[&(e.key, *l)];
                let _ = write!(row, " {} |", cell(s, metric));
            }
            let _ = writeln!(md, "{row}");
        }
        if e.goal.is_some() {
            let mut row = String::from("| pass rate | — |");
            for l in &labels {
                let _ = write!(row, " {} |", fmt(by_key[&(e.key, *l)].pass_rate));
            }
            let _ = writeln!(md, "{row}");
        }
        if e.key == "table1" {
            if let Some(s) = by_key.get(&("table1", "thesis_pi_current")) {
                md.push_str(&table_one(s));
            }
        }
        for l in &labels {
            for f in &by_key[&(e.key, *l)].faults {
                let _ = writeln!(
                    md,
                    "\n`{l}` ended early, {f}: the loop latched the fault and zeroed the coils."
                );
            }
        }
        let _ = writeln!(
            md,
            "\n![{} path](plots/{}_path.svg) ![{} error](plots/{}_error.svg)",
            e.key, e.key, e.key, e.key
        );
    }
    md.push_str(NOTES);
    md
}

/// A metric's cell: median (p90, worst).
fn cell(s: &Summary, metric: &str) -> String {
    format!(
        "{} ({}, {})",
        fmt(s.median.get(metric).copied()),
        fmt(s.p90.get(metric).copied()),
        fmt(s.worst.get(metric).copied())
    )
}

/// Table I of the thesis beside `thesis_pi_current`'s reproduction of it.
fn table_one(s: &Summary) -> String {
    let mut md = String::from(
        "\nThesis Table I (the real rig, its tracker's output, steady state after 15 s) beside \
         `thesis_pi_current` on the twin (median (p90, worst) over the seeds; from the tracker's \
         estimate, as the thesis's, and from the true position):\n\n\
         | axis | std, thesis | std, twin tracker | std, twin truth | max, thesis | max, twin tracker | max, twin truth |\n\
         | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for (axis, std, max) in [("X", 1.8, 4.7), ("Y", 2.0, 7.0)] {
        let a = axis.to_lowercase();
        let _ = writeln!(
            md,
            "| {axis} | {std} | {} | {} | {max} | {} | {} |",
            cell(s, &format!("tracker_std_error_{a}_um")),
            cell(s, &format!("std_error_{a}_um")),
            cell(s, &format!("tracker_max_error_{a}_um")),
            cell(s, &format!("max_error_{a}_um")),
        );
    }
    let _ = writeln!(
        md,
        "\nSettling (the thesis: about 15 s): {} s from the tracker, {} s from the truth.",
        cell(s, "tracker_settling_time_s"),
        cell(s, "settling_time_s")
    );
    md
}

/// The notes under the tables: the fair gains and where the twin differs from the thesis's rig.
const NOTES: &str = "\n## Notes\n\n\
- **The thesis's PI, as built (`thesis_pi_current`).** The thesis (Part I II-E, II-F) runs one PI\n\
  per axis on the tracker's error, at 10 Hz, and its output is the current of the one coil on\n\
  that axis's side, sent by an Arduino to the Elmo current sources. It states neither unit of its\n\
  gains. `thesis_pi_current` reads them as **8-bit DAC counts per pixel** of error (full scale 255\n\
  counts = 0.8 A, 2.34 um/px), with the integral **summed once per frame** (counts per pixel and\n\
  frame), no anti-windup, one frame of actuation delay (the harder twin's), no prediction across\n\
  it: Kp = 13, Ki = 0.5 for the step, 3 and 1.8 for the circle, 15.5 and 1.2 for the figure-eight.\n\
  Why this reading: the output is a current (the thesis says so), the Arduino's DAC is 8-bit, the\n\
  error comes from the tracker in pixels, and the loop runs once per frame, so a summed error is\n\
  what \"Ki\" is in such a loop; and it is the reading under which the thesis's own step gains\n\
  reproduce its Table I on the twin. **Table I's drift** (the `table1` experiment): sigma 3 um/s,\n\
  the level PHYSICS.md says the thesis's figures are consistent with, with a 10 s correlation\n\
  time (a slow heat- and air-driven flow; PHYSICS.md gives no time), one bead in view (the\n\
  thesis prepared its experiments so; a second bead in its tracker's ROI corrupts the centroid),\n\
  on the harder twin otherwise. At the twin's default 3 s correlation time the same sigma gives\n\
  a steady state somewhat rougher than Table I's (median std 3.9 and 3.2 um, max 8.5 and 7.6 um\n\
  over 10 seeds), at sigma 2 um/s and 3 s about Table I's again. The other experiments keep the\n\
  twin's 15 um/s, 3 s. The force goes with the current squared, so the loop gain falls to zero at\n\
  the target and the integral does the last micrometres: the slow final approach of Fig. 9. The\n\
  integral term is held within the DAC's full scale (`control.pi_current.clamp_integral`, the\n\
  usual implementation; the thesis does not say): without it the sum winds up over the whole\n\
  approach and the bead overshoots by about the step itself. Read as mA per pixel the gains give\n\
  a bead that barely moves.\n\
- **The old reading (`thesis_pi_velocity`, an ablation; it was `thesis_pi`, and `thesis` in the\n\
  step).** The gains read as a velocity gain, kp = 20/13 Kp [1/s], ki = 20/13 Ki [1/s^2], linearised\n\
  by the axis allocator. It is not the thesis's controller: at 10 Hz the step's kp = 20 /s is\n\
  kp dt = 2 with a frame of delay, a limit cycle about the target. Kept to show what the reading of\n\
  the units does.\n\
- **Where the twin differs from the thesis's rig.** The twin's field comes from the coil model\n\
  fitted to the thesis's FEM figures, not from a measurement of its rig; its drift is a random\n\
  process (15 um/s, 3 s correlation) standing in for the heat- and air-driven flow the thesis\n\
  describes; its bead is a sphere floating freely (the thesis picked beads in the water-air\n\
  boundary layer, away from the floor's friction); its camera is a synthetic image with a known\n\
  noise level; the thesis's current sources (Elmo Whistle) are modelled as a 2.1 ms lag. The\n\
  thesis's figures are its tracker's output, the twin's are the bead's true position.\n\
- The thesis's line tracker asks for the largest force in a direction; its own Levenberg-Marquardt\n\
  allocation was unstable (its appendix \"Solver issues\"), so the `thesis` runs take the direction's\n\
  largest force from our allocator and the `allocation` experiment shows the LM solver against it.\n\
- **Metrics.** `rms_cross_track_um` / `max_cross_track_um`: the true bead's distance from the\n\
  commanded path (the waypoint polygon); `rms_shape_error_um` / `max_shape_error_um`: from the\n\
  ideal shape the waypoints stand for (the circle itself, the figure-eight's curve). The 36-gon\n\
  lies up to 2.3 um inside its circle, so a perfect follower shows about 1.6 um RMS shape error.\n\
  `tracker_*`: the same errors from the tracker's estimate through the camera calibration, what a\n\
  lab can report (the thesis's figures are its tracker's output); the plain names are from the\n\
  twin's true position, which a lab never has.\n\
  `mean_speed_um_s` of a path run: the arc length its nearest point on the path advanced, over\n\
  the time (after the first 2 s); of the step: start-to-target distance over the time to first\n\
  come within 10 um. `speed_to_limit` (issue 25, honest): the bead's progress along the commanded\n\
  path (its displacement along the path's tangent) over the progress the plant's largest speed\n\
  along the path would make at the same points and times (`mean_limit_speed_um_s`: the\n\
  allocator's largest-force query on the plant, the twin's true bead and field, at the foot on\n\
  the path, moving the bead through the water it was in: the warmed water's lower viscosity,\n\
  the floor's drag and stiction, and the water's own velocity along the path, drift and what the\n\
  other beads entrain included); cutting inside a curve or a corner earns nothing, so it stays at\n\
  or below about 1.\n\
  Before issue 25 it was the arc speed over the limit at the bead, which exceeded 1 when the bead\n\
  cut inside. `accurate_speed_um_s`: that progress counted only while within 5 um of the path, over\n\
  the whole time: a controller that saturates and wanders earns little.\n\
  `settling_time_s`: last time outside 10 um of the target, empty when the bead ends outside.\n\
  `max_error_um`: the larger per-axis steady-state maximum; `max_error_2d_um`: the largest\n\
  distance in the plane (the thesis's 8.4 um is this one, from its 4.7 and 7.0 um per axis).\n\
  Squares: `max_overshoot_um` the largest excursion outside the square, `max_corner_cut_um`\n\
  the largest inside it (a corner cut inwards).\n\
  `lost_ticks`: ticks the tracker reported the bead lost.\n\
- The planning scenes use a repulsion of twice the attraction (80 against 40): with equal\n\
  gains the field's equilibrium lies on the obstacle's surface and the bead touches it.\n\
- `wasted_current_fraction` counts ticks whose currents give less than a fifth of the force\n\
  one coil would give for the same current (opposing coils cancelling).\n\
- `time_objective`: the same A* and follower, minimising the path length (`best`) or the travel\n\
  time at the reachable speeds of the force-authority map (`best_time`), both with the map's speed\n\
  schedule. `predicted_time_s` is the plan's own figure (length over cruise speed, segment by\n\
  segment, no acceleration); `time_to_target_s` is when the true bead came within 30 um of the\n\
  target. Much of the gain comes from the schedule: it caps each segment at its slowest point, and\n\
  the quickest path is cut into shorter segments, each capped by its own.\n\
- `reached` means the true bead came within 30 um of the target; `collisions` that its edge\n\
  touched an obstacle; `stuck` that it moved less than 50 um in the last third of the run\n\
  without reaching the target.\n";

/// Write CSV samples of one run.
pub fn write_csv(path: &FsPath, r: &RunResult) -> std::io::Result<()> {
    let mut text = String::from(
        "t_s,x_um,y_um,true_x_um,true_y_um,setpoint_x_um,setpoint_y_um,cross_track_um,segment,request_fx_n,request_fy_n,force_x_n,force_y_n,i_px_a,i_mx_a,i_py_a,i_my_a,lost\n",
    );
    for s in &r.samples {
        let _ = writeln!(
            text,
            "{:.4},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{},{:.4e},{:.4e},{:.4e},{:.4e},{:.4},{:.4},{:.4},{:.4},{}",
            s.t_s, s.x_um, s.y_um, s.true_x_um, s.true_y_um, s.setpoint_x_um, s.setpoint_y_um, s.cross_track_um,
            s.segment, s.request_fx_n, s.request_fy_n, s.force_x_n, s.force_y_n, s.i_px_a, s.i_mx_a, s.i_py_a, s.i_my_a, s.lost as u8
        );
    }
    std::fs::write(path, text)
}

const COLOURS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

fn plot_error<E: std::fmt::Debug>(e: E) -> std::io::Error {
    std::io::Error::other(format!("plot: {e:?}"))
}

fn obstacles_of(e: &Experiment) -> Vec<Obstacle> {
    match &e.task {
        Task::Potential { obstacles, .. } | Task::Astar { obstacles, .. } => obstacles.clone(),
        Task::Combined { moving, .. } => moving.clone(),
        _ => Vec::new(),
    }
}

fn reference_path(e: &Experiment) -> Vec<(f64, f64)> {
    match &e.task {
        Task::Follow { path } => {
            let mut pts: Vec<(f64, f64)> = path.waypoints_um.iter().map(|p| (p.x, p.y)).collect();
            if path.closed {
                if let Some(f) = pts.first().copied() {
                    pts.push(f);
                }
            }
            pts
        }
        Task::Step { target, .. } => {
            vec![(e.start_um.x, e.start_um.y), (target.x, target.y)]
        }
        Task::Potential { target, .. }
        | Task::Astar { target, .. }
        | Task::Combined { target, .. } => {
            vec![(e.start_um.x, e.start_um.y), (target.x, target.y)]
        }
    }
}

/// Path (dashed, as in the thesis's figures) against the true trajectories of every setup.
pub fn write_path_plot(path: &FsPath, e: &Experiment, runs: &[&RunResult]) -> std::io::Result<()> {
    let root = SVGBackend::new(path, (760, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{} (simulated)", e.title), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(-1200.0..1200.0, -900.0..900.0)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("x [um]")
        .y_desc("y [um]")
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(plot_error)?;
    let ring = |x: f64, y: f64, r: f64| -> Vec<(f64, f64)> {
        (0..=72)
            .map(|k| {
                let a = k as f64 / 72.0 * std::f64::consts::TAU;
                (x + r * a.cos(), y + r * a.sin())
            })
            .collect()
    };
    if let Task::Combined { obstacles, .. } = &e.task {
        // Where the obstacles were when the path was planned.
        for o in obstacles {
            chart
                .draw_series(LineSeries::new(
                    ring(o.x_um, o.y_um, o.radius_um),
                    RGBColor(120, 120, 120).mix(0.4),
                ))
                .map_err(plot_error)?;
        }
    }
    for o in obstacles_of(e) {
        let c = o.at(0.0);
        chart
            .draw_series(std::iter::once(Polygon::new(
                ring(c.x_um, c.y_um, c.radius_um),
                RGBColor(120, 120, 120).mix(0.35),
            )))
            .map_err(plot_error)?;
        chart
            .draw_series(LineSeries::new(
                ring(c.x_um, c.y_um, c.radius_um + c.boundary_um),
                RGBColor(120, 120, 120).mix(0.6),
            ))
            .map_err(plot_error)?;
    }
    // The reference, dashed.
    let reference = reference_path(e);
    for w in reference.windows(2) {
        let (a, b) = (w[0], w[1]);
        let n = (((b.0 - a.0).hypot(b.1 - a.1)) / 25.0).ceil().max(1.0) as usize;
        for k in (0..n).step_by(2) {
            let t0 = k as f64 / n as f64;
            let t1 = ((k + 1) as f64 / n as f64).min(1.0);
            chart
                .draw_series(LineSeries::new(
                    [
                        (a.0 + (b.0 - a.0) * t0, a.1 + (b.1 - a.1) * t0),
                        (a.0 + (b.0 - a.0) * t1, a.1 + (b.1 - a.1) * t1),
                    ],
                    RED.stroke_width(2),
                ))
                .map_err(plot_error)?;
        }
    }
    for (k, r) in runs.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        if !r.planned_um.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    r.planned_um.iter().map(|p| (p[0], p[1])),
                    colour.mix(0.5).stroke_width(1),
                ))
                .map_err(plot_error)?;
        }
        chart
            .draw_series(LineSeries::new(
                r.samples.iter().map(|s| (s.true_x_um, s.true_y_um)),
                colour.stroke_width(2),
            ))
            .map_err(plot_error)?
            .label(r.setup.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(plot_error)?;
    root.present().map_err(plot_error)?;
    Ok(())
}

/// Error against time: distance from the target (step, planning) or from the path.
pub fn write_error_plot(path: &FsPath, e: &Experiment, runs: &[&RunResult]) -> std::io::Result<()> {
    // The distance from the target, or from the ideal shape (a circle's radius error signed).
    let error =
        |_: &RunResult, s: &super::metrics::Sample| -> f64 { e.ideal.signed_error_um(s.truth()) };
    let t_max = runs.iter().map(|r| r.duration_s).fold(1.0, f64::max);
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for r in runs {
        for s in r.samples.iter().filter(|s| s.t_s > 1.0) {
            let v = error(r, s);
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let pad = 0.05 * (hi - lo).max(1.0);
    let root = SVGBackend::new(path, (760, 360)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let label = match e.task {
        Task::Follow { .. } => "distance from the path [um]",
        _ => "distance from the target [um]",
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: error (simulated)", e.key), ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("t [s]")
        .y_desc(label)
        .draw()
        .map_err(plot_error)?;
    for (k, r) in runs.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(
                r.samples.iter().map(|s| (s.t_s, error(r, s))),
                colour.stroke_width(1),
            ))
            .map_err(plot_error)?
            .label(r.setup.label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(plot_error)?;
    root.present().map_err(plot_error)?;
    Ok(())
}

/// Write the report, the CSVs and the plots into `dir`.
pub fn write_all(dir: &FsPath, results: &[RunResult], info: &ReportInfo) -> std::io::Result<()> {
    std::fs::create_dir_all(dir.join("plots"))?;
    std::fs::create_dir_all(dir.join("runs"))?;
    for r in results {
        write_csv(
            &dir.join("runs").join(format!(
                "{}_{}_seed{}.csv",
                r.experiment, r.setup.label, r.seed
            )),
            r,
        )?;
    }
    for e in experiments() {
        // The plots show the first seed of every setup.
        let first = results.iter().map(|r| r.seed).min();
        let runs: Vec<&RunResult> = results
            .iter()
            .filter(|r| r.experiment == e.key && Some(r.seed) == first)
            .collect();
        if runs.is_empty() {
            continue;
        }
        write_path_plot(
            &dir.join("plots").join(format!("{}_path.svg", e.key)),
            &e,
            &runs,
        )?;
        write_error_plot(
            &dir.join("plots").join(format!("{}_error.svg", e.key)),
            &e,
            &runs,
        )?;
    }
    std::fs::write(dir.join("report.md"), markdown(results, info))?;
    std::fs::write(
        dir.join("metrics.json"),
        serde_json::to_string_pretty(&metrics_json(results)).unwrap_or_default(),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::metrics::{RunMetrics, StepMetrics, StepResult, TaskMetrics};
    use crate::experiments::setups::Setup;

    fn step_run(seed: u64, max_error_2d_um: f64, settled: bool) -> RunResult {
        let truth = StepMetrics {
            max_error_2d_um,
            settling_time_s: if settled { 2.0 } else { f64::NAN },
            ..StepMetrics::default()
        };
        RunResult {
            experiment: "step",
            seed,
            setup: Setup::best(),
            duration_s: 6.0,
            samples: Vec::new(),
            metrics: RunMetrics {
                lost_ticks: 0.0,
                faulted: false,
                task: TaskMetrics::Step(StepResult {
                    truth,
                    tracker: truth,
                }),
            },
            planned_um: Vec::new(),
            fault: None,
        }
    }

    /// Issue 25: medians of ten seeds hide up to four bad ones; the p90 (the 9th best of 10),
    /// the worst and the pass rate show them.
    #[test]
    fn a_summary_has_the_median_p90_worst_and_pass_rate() {
        let errors = [1.0, 1.2, 0.9, 1.1, 1.3, 8.0, 9.0, 1.0, 12.0, 20.0];
        let runs: Vec<RunResult> = errors
            .iter()
            .enumerate()
            .map(|(k, e)| step_run(k as u64, *e, k != 9))
            .collect();
        let refs: Vec<&RunResult> = runs.iter().collect();
        let s = summary_of(&refs, Some(crate::experiments::table::STEP_GOAL));
        assert_eq!(s.median["max_error_2d_um"], 1.25);
        assert_eq!(s.p90["max_error_2d_um"], 12.0);
        assert_eq!(s.worst["max_error_2d_um"], 20.0);
        // Six seeds within 3 um (the last one never settled either).
        assert_eq!(s.pass_rate, Some(0.6));
        // Never settled counts as worst.
        assert!(s.worst["settling_time_s"].is_nan());
        let v = summary_json(&s);
        for key in ["median", "p90", "worst", "pass_rate", "seeds"] {
            assert!(!v[key].is_null(), "{key}: {v}");
        }
    }
}
