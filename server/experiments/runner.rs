//! One run of an experiment through the whole loop on the twin (rendered frames, the real
//! tracker, the estimator, the controller, the allocator) in virtual time, and many runs on
//! every core. Every run calibrates the camera from the marker plate first (clicks 2 px off the
//! dots, as an operator would), then lets the tracker and the estimator settle for half a
//! second. The configuration of a run is `--config` with the suite's [`overrides`] on top,
//! the same list that is applied and printed.

use nalgebra::Vector2;
use serde::Serialize;

use super::metrics::{run_metrics, RunMetrics, Sample};
use super::setups::Setup;
use super::table::{Experiment, Task};
use super::twin::Twin;
use crate::config::Config;
use crate::planning::Objective;
use crate::rig::sim::SimHandle;
use crate::rig::VirtualClock;
use crate::runtime::{LoopCore, Mode, NoTickClock, PlannerChoice, Telemetry};

/// Where each run's ticks go besides its samples: `reproduce --record` keeps every run in the
/// run catalog (one run at a time, so runs are not recorded side by side).
pub trait RunRecorder: Sync {
    /// A run named `name` begins, with its configuration.
    fn begin(&self, name: &str, config: &Config) -> Result<(), String>;
    /// One tick of it, with its camera frame.
    fn tick(&self, telemetry: Telemetry, frame: Option<std::sync::Arc<crate::frame::Frame>>);
    /// It ended (`fault` when a fault cut it short).
    fn end(&self, fault: Option<&str>) -> Result<(), String>;
}

/// One run's samples and metrics.
#[derive(Clone, Debug, Serialize)]
pub struct RunResult {
    pub experiment: &'static str,
    pub seed: u64,
    pub setup: Setup,
    pub duration_s: f64,
    #[serde(skip)]
    pub samples: Vec<Sample>,
    pub metrics: RunMetrics,
    /// The planned path, when a planner made one [um].
    #[serde(skip)]
    pub planned_um: Vec<[f64; 2]>,
    /// A fault that ended the run early (the loop latched it and zeroed the coils).
    pub fault: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("config: {0}")]
    Config(String),
    #[error("twin: {0}")]
    Twin(#[from] crate::physics::FieldModelError),
    #[error("twin: {0}")]
    Rig(#[from] crate::rig::BuildError),
    #[error("loop: {0}")]
    Loop(#[from] crate::runtime::LoopError),
    #[error("{experiment}/{setup}: {message}")]
    Run {
        experiment: &'static str,
        setup: &'static str,
        message: String,
    },
}

/// One setting the suite changes in the configuration it is given, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Override {
    /// Dotted key as in the TOML file (`control.pi.kp_per_s`).
    pub key: String,
    pub value: serde_json::Value,
    pub why: &'static str,
}

/// Every setting the suite changes for `setup` and `seed` on top of `base` (the `--config`
/// file): the same list is applied ([`config_for`]) and printed by `reproduce`.
pub fn overrides(setup: &Setup, seed: u64, base: &Config, twin: &Twin) -> Vec<Override> {
    let told_delay_s = twin.told_delay_factor * twin.delay_s(setup.rate_hz);
    let mut o = vec![
        ("sim.seed", serde_json::json!(seed), "the run's seed"),
        (
            "field.apply_calibration",
            serde_json::json!(false),
            "the model the thesis's figures assume: never a field calibration saved on this machine",
        ),
        (
            "sim.extra_particles",
            serde_json::json!(twin.extra_beads),
            "twin: other beads in view",
        ),
        (
            "sim.plant.alpha_error",
            serde_json::json!(twin.alpha_error),
            "twin: the plant's alpha against the controller's",
        ),
        (
            "sim.plant.diameter_error",
            serde_json::json!(twin.diameter_error),
            "twin: the plant's bead diameter against the controller's",
        ),
        (
            "sim.plant.coil_offset_um",
            serde_json::json!(twin.coil_offset_um),
            "twin: each coil this far from where the model has it (seeded direction)",
        ),
        (
            "sim.plant.field_scale_error",
            serde_json::json!(twin.field_scale_error),
            "twin: the plant's field against the model's",
        ),
        (
            "sim.timing.actuation_delay_frames",
            serde_json::json!(twin.delay_frames),
            "twin: exposure to actuation, in frames",
        ),
        (
            "sim.timing.processing_delay_s",
            serde_json::json!(twin.processing_delay_s),
            "twin: plus processing",
        ),
        (
            "sim.timing.exposure_s",
            serde_json::json!(twin.exposure_s),
            "twin: exposure (motion blur)",
        ),
        (
            "estimator.actuation_delay_s",
            serde_json::json!(told_delay_s),
            if twin.told_delay_factor == 1.0 {
                "the loop knows its exposure-to-actuation delay (measured on a rig by a step of current)"
            } else {
                "the loop is told a wrong exposure-to-actuation delay (the scenario's factor times the true one)"
            },
        ),
        (
            "estimator.exposure_s",
            serde_json::json!(twin.exposure_s),
            "the loop knows its camera's exposure",
        ),
        ("loop.rate_hz", serde_json::json!(setup.rate_hz), "the setup's rate"),
        (
            "loop.detect_all_every",
            serde_json::json!(setup.rate_hz.round().max(1.0) as u32),
            "full-frame detection once a second (one bead in view)",
        ),
        ("tracker.mode", json_of(&setup.tracker), "the setup's tracker"),
        ("control.controller", json_of(&setup.controller), "the setup's controller"),
        ("control.allocator", json_of(&setup.allocator), "the setup's allocator"),
        ("control.line.switching", json_of(&setup.switching), "the setup's switching"),
        (
            "control.follower.reaction_s",
            // Summed in this order so that, told exactly, it is the sum it always was.
            serde_json::json!(
                2.0 / setup.rate_hz
                    + twin.told_delay_factor * (twin.delay_frames / setup.rate_hz)
                    + twin.told_delay_factor * twin.processing_delay_s
            ),
            "reaction time: two loop periods plus the actuation delay the loop is told",
        ),
        (
            "planning.repulsion",
            serde_json::json!(2.0 * base.planning.attraction),
            "twice the attraction: the field's equilibrium lies inside an obstacle's boundary, not on its surface (the thesis gives no gains for Figs. 13-15)",
        ),
    ];
    o.extend(twin.optional_overrides());
    if !setup.replan_online {
        o.push((
            "planning.replan_distance_um",
            serde_json::json!(1e9),
            "the thesis planned once",
        ));
        o.push((
            "planning.stuck_time_s",
            serde_json::json!(1e9),
            "the thesis's field had no escape from a local minimum",
        ));
    }
    let mut out: Vec<Override> = o
        .into_iter()
        .map(|(key, value, why)| Override {
            key: key.into(),
            value,
            why,
        })
        .collect();
    for (key, value) in &setup.changes {
        out.push(Override {
            key: (*key).into(),
            value: value.clone(),
            why: "the setup's own setting",
        });
    }
    out
}

/// [`overrides`] and then the experiment's own world (`Experiment::world`: Table I's drift).
pub fn overrides_for(
    experiment: &Experiment,
    setup: &Setup,
    seed: u64,
    base: &Config,
    twin: &Twin,
) -> Vec<Override> {
    let mut o = overrides(setup, seed, base, twin);
    for (key, value, why) in &experiment.world {
        o.push(Override {
            key: (*key).into(),
            value: value.clone(),
            why,
        });
    }
    o
}

/// A config value (an enum) in its TOML spelling.
fn json_of<T: Serialize>(v: &T) -> serde_json::Value {
    serde_json::to_value(v).unwrap_or(serde_json::Value::Null)
}

/// `base` with every [`Override`] of `setup` and `seed` applied; an override the config does
/// not know, or a value it refuses, is an error naming the key.
pub fn config_for(
    setup: &Setup,
    seed: u64,
    base: &Config,
    twin: &Twin,
) -> Result<Config, SuiteError> {
    apply(base, overrides(setup, seed, base, twin))
}

/// `base` with `overrides` applied, validated.
pub fn apply(base: &Config, overrides: Vec<Override>) -> Result<Config, SuiteError> {
    let mut v = serde_json::to_value(base).map_err(|e| SuiteError::Config(e.to_string()))?;
    for o in overrides {
        let mut at = &mut v;
        for part in o.key.split('.') {
            at = at
                .get_mut(part)
                .ok_or_else(|| SuiteError::Config(format!("no setting `{}`", o.key)))?;
        }
        *at = o.value;
    }
    let c: Config = serde_json::from_value(v).map_err(|e| SuiteError::Config(e.to_string()))?;
    c.validate()
        .map_err(|e| SuiteError::Config(e.to_string()))?;
    Ok(c)
}

/// Calibrate from the marker plate as an operator would: click near the centre dot and the
/// dot to its right (2 px off), accept.
pub(crate) fn calibrate(core: &mut LoopCore, sim: &SimHandle) -> Result<(), String> {
    core.start_calibration().map_err(|e| e.to_string())?;
    core.tick();
    let t = sim.renderer().transform();
    let spacing = core.config().calibration.dot_spacing_um;
    let centre = t.rig_to_px(Vector2::zeros()) + Vector2::new(2.0, -1.5);
    let right = t.rig_to_px(Vector2::new(spacing, 0.0)) + Vector2::new(-1.0, 2.0);
    core.submit_calibration(centre, right)
        .map_err(|e| e.to_string())?;
    let accepted = core.pending_calibration().map_err(|e| e.to_string())?;
    core.apply_calibration(accepted, None)
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// Choose the bead at `at_um` to steer, as the operator clicks it on the page.
pub(crate) fn select_bead_at(core: &mut LoopCore, at_um: Vector2<f64>) -> Result<(), String> {
    core.tick();
    core.select_bead_near(at_um).map_err(|e| e.to_string())?;
    Ok(())
}

/// Run one experiment with one setup on the default configuration.
pub fn run(
    experiment: &Experiment,
    setup: &Setup,
    duration_s: f64,
    seed: u64,
) -> Result<RunResult, SuiteError> {
    run_with(
        experiment,
        setup,
        duration_s,
        seed,
        &Config::default(),
        &Twin::easy(),
        None,
    )
}

/// The loop on the twin as `experiment` starts with `setup` (the suite's [`overrides`] on
/// `base` and `twin`, in virtual time): the camera calibrated, the bead at the experiment's
/// start selected, the authority map set when the experiment uses it, half a second settled;
/// with the handle on the twin's world (its truth).
pub fn twin_core(
    experiment: &Experiment,
    setup: &Setup,
    seed: u64,
    base: &Config,
    twin: &Twin,
) -> Result<(LoopCore, crate::rig::sim::SimHandle), SuiteError> {
    let fail = |message: String| SuiteError::Run {
        experiment: experiment.key,
        setup: setup.label,
        message,
    };
    let mut config = apply(base, overrides_for(experiment, setup, seed, base, twin))?;
    // The steered bead starts where the experiment does; the other beads are placed apart
    // from it.
    config.sim.start_x_um = experiment.start_um.x;
    config.sim.start_y_um = experiment.start_um.y;
    let (rig, sim) = crate::rig::build_twin(&config, Box::new(VirtualClock::new()))?;
    let mut core = LoopCore::new(config, rig)?;
    calibrate(&mut core, &sim).map_err(fail)?;
    select_bead_at(&mut core, experiment.start_um).map_err(fail)?;
    if experiment.authority_map {
        // The map `serve` uses for this rig (`config::authority_map`: one per rig per process).
        core.set_speed_map(
            crate::config::authority_map(core.config()).map_err(|e| fail(e.to_string()))?,
        );
    }
    let settle = (0.5 * setup.rate_hz).ceil() as usize;
    for _ in 0..settle {
        core.tick();
    }
    Ok((core, sim))
}

/// Run one experiment with one setup on `base` and `twin` (with the suite's [`overrides`]),
/// handing every measured tick to `recorder` too.
pub fn run_with(
    experiment: &Experiment,
    setup: &Setup,
    duration_s: f64,
    seed: u64,
    base: &Config,
    twin: &Twin,
    recorder: Option<&dyn RunRecorder>,
) -> Result<RunResult, SuiteError> {
    let fail = |message: String| SuiteError::Run {
        experiment: experiment.key,
        setup: setup.label,
        message,
    };
    let (mut core, sim) = twin_core(experiment, setup, seed, base, twin)?;
    let mut planned_um = Vec::new();
    // The plan's own figures (A*): its length and the follower time it predicts.
    let (mut planned_length_um, mut predicted_time_s) = (None, None);
    match &experiment.task {
        Task::Step { target, .. } => {
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            core.set_mode(Mode::Hold).map_err(|e| fail(e.to_string()))?;
        }
        Task::Follow { path } => {
            core.set_waypoints(path.waypoints_um.clone(), path.closed)
                .map_err(|e| fail(e.to_string()))?;
            core.set_mode(Mode::Follow)
                .map_err(|e| fail(e.to_string()))?;
        }
        Task::Potential { target, obstacles } => {
            core.set_obstacles(obstacles.clone())
                .map_err(|e| fail(e.to_string()))?;
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            // The thesis's field alone; ours escapes a local minimum by A* sub-targets.
            let mode = if setup.label == "best" {
                Mode::Combined
            } else {
                Mode::Potential
            };
            core.set_mode(mode).map_err(|e| fail(e.to_string()))?;
        }
        Task::Astar { target, obstacles } => {
            core.set_obstacles(obstacles.clone())
                .map_err(|e| fail(e.to_string()))?;
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            let plan = core
                .plan(PlannerChoice::Astar, setup.objective, &NoTickClock)
                .map_err(|e| fail(e.to_string()))?;
            planned_um = plan.plan.path_um;
            planned_length_um = Some(plan.plan.length_um);
            predicted_time_s = plan.plan.predicted_time_s;
            core.set_mode(Mode::Follow)
                .map_err(|e| fail(e.to_string()))?;
        }
        Task::Combined {
            target, obstacles, ..
        } => {
            core.set_obstacles(obstacles.clone())
                .map_err(|e| fail(e.to_string()))?;
            core.set_target(Some(*target))
                .map_err(|e| fail(e.to_string()))?;
            let plan = core
                .plan(PlannerChoice::Combined, Objective::Distance, &NoTickClock)
                .map_err(|e| fail(e.to_string()))?;
            planned_um = plan.plan.path_um;
            core.set_mode(Mode::Combined)
                .map_err(|e| fail(e.to_string()))?;
        }
    }
    let t0 = core.telemetry().time_s;
    let ticks = (duration_s * setup.rate_hz).round() as usize;
    let mut samples = Vec::with_capacity(ticks);
    let mut moved = false;
    let mut fault = None;
    let mut min_clearance = f64::INFINITY;
    let radius_um = core.config().particle.diameter_um * 0.5;
    if let Some(r) = recorder {
        let name = format!(
            "reproduce {} / {} (seed {seed})",
            experiment.key, setup.label
        );
        r.begin(&name, core.config()).map_err(fail)?;
    }
    for _ in 0..ticks {
        let out = core.tick();
        if let Some(r) = recorder {
            r.tick(out.telemetry.clone(), out.frame.clone());
        }
        let t = out.telemetry;
        let time = t.time_s - t0;
        if let Task::Combined {
            moving, after_s, ..
        } = &experiment.task
        {
            if !moved && time >= *after_s {
                core.set_obstacles(moving.clone())
                    .map_err(|e| fail(e.to_string()))?;
                moved = true;
            }
        }
        let Some(truth) = t.truth.as_ref().and_then(|b| b.first()).copied() else {
            return Err(fail("no ground truth from the twin".into()));
        };
        for o in &t.obstacles {
            let d = ((truth.x_um - o.x_um).powi(2) + (truth.y_um - o.y_um).powi(2)).sqrt()
                - o.radius_um
                - radius_um;
            min_clearance = min_clearance.min(d);
        }
        let measured = t.estimate.map_or([f64::NAN; 2], |e| [e.x_um, e.y_um]);
        let sp = t.setpoint_um.unwrap_or([f64::NAN; 2]);
        let medium = sim.with_world(|w| w.steered_medium());
        samples.push(Sample {
            t_s: time,
            x_um: measured[0],
            y_um: measured[1],
            true_x_um: truth.x_um,
            true_y_um: truth.y_um,
            setpoint_x_um: sp[0],
            setpoint_y_um: sp[1],
            cross_track_um: t.cross_track_um.unwrap_or(f64::NAN),
            segment: t.segment.map_or(-1, |s| s as i64),
            request_fx_n: t.force_request_n[0],
            request_fy_n: t.force_request_n[1],
            force_x_n: t.force_n[0],
            force_y_n: t.force_n[1],
            i_px_a: t.currents_a[0],
            i_mx_a: t.currents_a[1],
            i_py_a: t.currents_a[2],
            i_my_a: t.currents_a[3],
            lost: t.tracking.state == crate::runtime::telemetry::TrackState::Lost,
            water_x_um_s: medium.water_m_s.x * 1e6,
            water_y_um_s: medium.water_m_s.y * 1e6,
            drag_ratio: medium.drag_ratio,
        });
        if let Some(f) = t.faults.first() {
            fault = Some(format!("{:?} at {:.1} s: {}", f.kind, time, f.message));
            break;
        }
    }
    if let Some(r) = recorder {
        r.end(fault.as_deref()).map_err(fail)?;
    }
    if planned_um.is_empty() {
        planned_um = core.telemetry().planned_path_um;
    }
    // Force per ampere squared of one coil alone at the centre, the reference for how well the
    // currents are used.
    let model = crate::config::force_model(core.config())?;
    let map =
        crate::control::ForceMap::at(&model, Vector2::zeros(), core.config().coils.max_current_a);
    let one_coil_n_per_a2 = map.one_coil_force_n() / map.limit_a.powi(2);
    // The physical limit is the plant's (the twin's true bead and field), which the harder twin
    // makes differ from the controller's model, in the water the bead was in.
    let (plant, plant_field) = crate::config::plant(core.config())?;
    let plant_model = crate::physics::ForceModel::new(plant_field, &plant.particle, &plant.water);
    let floor = &core.config().sim.floor;
    let stiction_n = if floor.sunk { floor.stiction_n } else { 0.0 };
    let mut metrics = run_metrics(
        experiment,
        &samples,
        duration_s,
        min_clearance,
        one_coil_n_per_a2,
        &|p, tangent, medium| {
            limit_speed_um_s(&plant_model, map.limit_a, p, tangent, medium, stiction_n)
        },
    );
    metrics.faulted = fault.is_some();
    if let super::metrics::TaskMetrics::Plan(p) = &mut metrics.task {
        p.planned_length_um = planned_length_um;
        p.predicted_time_s = predicted_time_s;
    }
    Ok(RunResult {
        seed,
        experiment: experiment.key,
        setup: setup.clone(),
        duration_s,
        samples,
        metrics,
        planned_um,
        fault,
    })
}

/// The largest speed along `tangent` at `p_um` [um/s]: the optimal allocator's largest force
/// along it on `model` (the plant's: what physics allows, whatever the controller believes),
/// moving the bead through the water it was in. With drag c = c0 r (c0 Stokes's in the
/// model's water, r the `medium`'s drag ratio: warmer water, the floor) the force F along the
/// tangent moves it at (F - stiction) / c, and the water carries it on at its own velocity
/// u: v = max(F - s + c u.t, 0) / c, the twin's own motion law along the tangent
/// (`rig::sim::world`, step 4; the stiction acts against the whole drive there, here along
/// the tangent only, which can only raise the limit).
fn limit_speed_um_s(
    model: &crate::physics::ForceModel,
    limit_a: f64,
    p_um: Vector2<f64>,
    tangent: Vector2<f64>,
    medium: super::metrics::Medium,
    stiction_n: f64,
) -> f64 {
    use crate::control::{Allocator, ForceMap, OptimalAllocator};
    let map = ForceMap::at(model, p_um, limit_a);
    let best = OptimalAllocator::default().max_force(&map, tangent);
    let drag_n_s_per_um = map.drag_n_s_per_m * 1e-6 * medium.drag_ratio;
    let drive_n =
        best.force_n.dot(&tangent) - stiction_n + drag_n_s_per_um * medium.water_um_s.dot(&tangent);
    drive_n.max(0.0) / drag_n_s_per_um
}

/// One run to make: an experiment, a setup and how long, a seed, on a base config and a twin.
pub struct Job<'a> {
    pub experiment: &'a Experiment,
    pub setup: &'a Setup,
    pub duration_s: f64,
    pub seed: u64,
    pub base: &'a Config,
    pub twin: &'a Twin,
    /// Named in progress lines (the robustness sweep's scenario).
    pub label: String,
}

/// Run every job, `threads` at a time, reporting progress; the results in the jobs' order.
/// The first run that fails (not a fault: a fault is a result) fails them all.
pub fn run_jobs(
    jobs: &[Job],
    threads: usize,
    progress: &(dyn Fn(&str) + Sync),
    recorder: Option<&dyn RunRecorder>,
) -> Result<Vec<RunResult>, SuiteError> {
    // The recorder keeps one run at a time.
    let threads = if recorder.is_some() { 1 } else { threads };
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    let first_error = std::sync::Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(job) = jobs.get(k) else {
                    break;
                };
                let started = std::time::Instant::now();
                let what = format!(
                    "[{}/{}] {}{} with {}, seed {}",
                    k + 1,
                    jobs.len(),
                    job.label,
                    job.experiment.key,
                    job.setup.label,
                    job.seed
                );
                match run_with(
                    job.experiment,
                    job.setup,
                    job.duration_s,
                    job.seed,
                    job.base,
                    job.twin,
                    recorder,
                ) {
                    Ok(r) => {
                        progress(&format!(
                            "{what}: {:.0} s simulated in {:.1} s",
                            job.duration_s,
                            started.elapsed().as_secs_f64()
                        ));
                        results
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((k, r));
                    }
                    Err(err) => {
                        progress(&format!("{what}: FAILED: {err}"));
                        first_error
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .get_or_insert(err);
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|(k, _)| *k);
    Ok(results.into_iter().map(|(_, r)| r).collect())
}

/// Run every experiment of the suite (or those in `only`) with every seed of `seeds` on
/// `base`, `threads` runs at a time, reporting progress.
pub fn run_all(
    base: &Config,
    twin: &Twin,
    seeds: &[u64],
    threads: usize,
    only: Option<&[String]>,
    progress: &(dyn Fn(&str) + Sync),
    recorder: Option<&dyn RunRecorder>,
) -> Result<Vec<RunResult>, SuiteError> {
    let experiments: Vec<Experiment> = super::table::experiments()
        .into_iter()
        .filter(|e| only.is_none_or(|keys| keys.iter().any(|k| k == e.key)))
        .collect();
    let jobs: Vec<Job> = experiments
        .iter()
        .flat_map(|e| e.runs.iter().map(move |r| (e, r)))
        .flat_map(|(e, r)| {
            seeds.iter().map(move |&seed| Job {
                experiment: e,
                setup: &r.setup,
                duration_s: r.duration_s,
                seed,
                base,
                twin,
                label: String::new(),
            })
        })
        .collect();
    run_jobs(&jobs, threads, progress, recorder)
}
