//! The experiment suite: runs through the whole loop on the twin, and its command. Simulated.

use std::process::Command;

use microsteer::experiments::suite::{experiments, run, Setup};

fn experiment(key: &str) -> microsteer::experiments::suite::Experiment {
    experiments().into_iter().find(|e| e.key == key).unwrap()
}

#[test]
fn the_best_controller_holds_a_step_target_within_the_goal() {
    let e = experiment("step");
    let r = run(&e, &Setup::best(), 6.0, 1).unwrap();
    assert!(r.fault.is_none(), "{:?}", r.fault);
    let m = r.metrics.step().unwrap().truth;
    // Goal (issue 4): steady-state maximum error at most 3 um (thesis 8.4 um, in the plane).
    assert!(m.max_error_2d_um <= 3.0, "{m:?}");
    assert!(m.max_error_x_um.max(m.max_error_y_um) <= m.max_error_2d_um);
    assert!(m.settling_time_s < 4.0, "{m:?}");
    assert_eq!(r.metrics.lost_ticks, 0.0);
    // The tracker's estimate, through the calibrated camera, tells about the same.
    let seen = r.metrics.step().unwrap().tracker;
    assert!(
        (seen.max_error_2d_um - m.max_error_2d_um).abs() < 1.0,
        "{seen:?}"
    );
}

/// Found by the harder twin (issue 15): with commands acting one frame plus 5 ms after the
/// exposure, and a 10 ms exposure, the Kalman filter predicted each start and stop a delay
/// early and took the smear's middle for the bead's position; it refused the true positions as
/// outliers and the bead was reported lost for 236 of 1000 ticks (max error 79 um). The filter
/// now predicts with the force acting over each part of a frame interval, measures the
/// smear's middle, and the controller steers the state predicted for when its command acts.
#[test]
fn the_step_holds_its_goal_with_the_actuation_delay_and_motion_blur() {
    use microsteer::experiments::suite::{run_with, Twin};
    let e = experiment("step");
    let twin = Twin {
        delay_frames: 1.0,
        processing_delay_s: 0.005,
        exposure_s: 0.01,
        ..Twin::easy()
    };
    let config = microsteer::config::Config::default();
    let r = run_with(&e, &Setup::best(), 6.0, 1, &config, &twin, None).unwrap();
    assert!(r.fault.is_none(), "{:?}", r.fault);
    let m = r.metrics.step().unwrap().truth;
    assert!(m.max_error_x_um.max(m.max_error_y_um) <= 2.0, "{m:?}");
    assert!(r.metrics.lost_ticks <= 3.0, "{:?}", r.metrics);
}

/// Issue 14 item 3: across the view, the path A* plans for time beats the shortest path in
/// travel time on the twin, as predicted, and both arrive without losing the bead (simulated).
#[test]
fn the_quickest_path_beats_the_shortest_one_on_the_twin() {
    let e = experiment("time_objective");
    let shortest = run(&e, &Setup::best(), 10.0, 1).unwrap();
    let quickest = run(&e, &Setup::best_time(), 10.0, 1).unwrap();
    let plan = |r: &microsteer::experiments::suite::RunResult| *r.metrics.plan().unwrap();
    for r in [&shortest, &quickest] {
        assert!(r.fault.is_none(), "{}: {:?}", r.setup.label, r.fault);
        assert!(plan(r).reached, "{}: {:?}", r.setup.label, r.metrics);
        assert_eq!(r.metrics.lost_ticks, 0.0, "{}", r.setup.label);
        // The prediction (cruise speeds, no acceleration) is within 10 % of the run.
        let (predicted, measured) = (plan(r).predicted_time_s.unwrap(), plan(r).time_to_target_s);
        assert!(
            (predicted - measured).abs() <= 0.1 * measured,
            "{}: predicted {predicted} s, measured {measured} s",
            r.setup.label
        );
    }
    let (s, q) = (plan(&shortest), plan(&quickest));
    assert!(
        q.time_to_target_s < s.time_to_target_s,
        "quickest {q:?} vs shortest {s:?}"
    );
    assert!(q.predicted_time_s < s.predicted_time_s);
    assert!(s.planned_length_um.unwrap() <= q.planned_length_um.unwrap() + 1e-6);
}

#[test]
fn the_thesis_pi_drives_one_coil_per_axis_and_smooth_switching_helps() {
    let step = experiment("step");
    for setup in [Setup::thesis_pi(), Setup::thesis_pi_current()] {
        let r = run(&step, &setup, 12.0, 1).unwrap();
        let m = r.metrics.step().unwrap().truth;
        assert!(
            m.speed_x_um_s < 215.0 && m.speed_y_um_s < 215.0,
            "{}: {m:?}",
            setup.label
        );
        for s in &r.samples {
            assert!(s.i_px_a == 0.0 || s.i_mx_a == 0.0, "both x coils on");
            assert!(s.i_py_a == 0.0 || s.i_my_a == 0.0, "both y coils on");
        }
    }
    let simple = run(
        &experiment("square_simple"),
        &Setup::thesis_line(microsteer::control::SwitchRule::Progress),
        12.0,
        1,
    )
    .unwrap();
    let smooth = run(
        &experiment("square_smooth"),
        &Setup::thesis_line(microsteer::control::SwitchRule::Smooth),
        12.0,
        1,
    )
    .unwrap();
    let overshoot = |r: &microsteer::experiments::suite::RunResult| {
        r.metrics.follow().unwrap().max_overshoot_um.unwrap()
    };
    assert!(
        overshoot(&smooth) < overshoot(&simple),
        "smooth {} vs simple {}",
        overshoot(&smooth),
        overshoot(&simple)
    );
}

#[test]
fn the_potential_field_gets_stuck_where_the_thesis_did_and_ours_does_not() {
    let e = experiment("local_minimum");
    let thesis = run(
        &e,
        &Setup::thesis_line(microsteer::control::SwitchRule::Smooth),
        20.0,
        1,
    )
    .unwrap();
    let t = thesis.metrics.plan().unwrap();
    assert!(t.stuck && !t.reached, "{t:?}");
    let best = run(&e, &Setup::best(), 10.0, 1).unwrap();
    let b = best.metrics.plan().unwrap();
    assert!(b.reached && !b.collisions, "{b:?}");
}

#[test]
fn reproduce_writes_the_report_csv_plots_and_json() {
    let dir = tempfile::tempdir().unwrap();
    // `--config` is honoured: a file that caps the follower's cruise speed caps `best`.
    let config = dir.path().join("slow.toml");
    let sim = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");
    let text = std::fs::read_to_string(sim)
        .unwrap()
        .replace("cruise_um_s = 5000.0", "cruise_um_s = 150.0")
        .replace(
            "\"../web\"",
            &format!("\"{}/web\"", env!("CARGO_MANIFEST_DIR")),
        )
        .replace(
            "\"../static\"",
            &format!("\"{}/static\"", env!("CARGO_MANIFEST_DIR")),
        );
    std::fs::write(&config, text).unwrap();
    let data = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args([
            "reproduce",
            "--json",
            "--only",
            "square_smooth",
            "--twin",
            "easy",
        ])
        .args(["--seeds", "2", "--jobs", "2", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.path())
        .args(["--record", "--frame-decimation", "10", "--data-dir"])
        .arg(data.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for who in ["thesis", "best"] {
        let s = &v["square_smooth"][who];
        assert_eq!(s["seeds"], 2, "{s}");
        let rate = s["pass_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&rate), "{s}");
        for k in ["median", "p90", "worst"] {
            assert!(s[k]["max_corner_cut_um"].as_f64().unwrap() >= 0.0, "{s}");
            let overshoot = s[k]["max_overshoot_um"].as_f64().unwrap();
            assert!(overshoot.is_finite() && overshoot >= 0.0);
            assert!(s[k]["mean_speed_um_s"].as_f64().unwrap() > 60.0, "{s}");
            assert!(s[k]["lost_ticks"].as_f64().is_some());
        }
        // The worst seed is no better than the median.
        assert!(
            s["worst"]["max_overshoot_um"].as_f64() >= s["median"]["max_overshoot_um"].as_f64()
        );
    }
    let best = v["square_smooth"]["best"]["median"]["mean_speed_um_s"]
        .as_f64()
        .unwrap();
    assert!(best < 160.0, "cruise 150 um/s from --config, got {best}");
    // Every override is printed, with the setup's own.
    for key in [
        "sim.seed",
        "sim.extra_particles",
        "loop.rate_hz",
        "planning.repulsion",
    ] {
        assert!(stderr.contains(key), "{key} not printed: {stderr}");
    }
    assert!(stderr.contains(&*config.to_string_lossy()));
    let report = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    assert!(
        report.contains("Simulated") && report.contains("| `max_overshoot_um` | 50.0 (thesis)"),
        "{report}"
    );
    assert!(report.contains("`lost_ticks`") && report.contains("rate 100 Hz"));
    assert!(dir
        .path()
        .join("runs/square_smooth_best_seed1.csv")
        .exists());
    assert!(dir
        .path()
        .join("runs/square_smooth_best_seed2.csv")
        .exists());
    let svg = std::fs::read_to_string(dir.path().join("plots/square_smooth_path.svg")).unwrap();
    assert!(svg.starts_with("<svg") || svg.contains("<svg"));
    assert!(stderr.contains("square_smooth with best, seed 2"));
    // `--record`: every run (2 setups x 2 seeds) is in the catalog, whole (a row per sample of the report's CSV),
    // with their own setup and every 10th frame.
    let recorder =
        microsteer::recording::Recorder::open(data.path(), &microsteer::config::Config::default())
            .unwrap();
    let runs = recorder
        .list(&microsteer::recording::RunFilter::default())
        .unwrap();
    assert_eq!(runs.len(), 4, "{runs:?}");
    for run in &runs {
        let who = if run.name.contains("/ best") {
            "best"
        } else {
            "thesis"
        };
        assert_eq!(
            (run.status.as_str(), run.stop_reason.as_deref(), run.dropped),
            ("completed", Some("requested"), 0),
            "{}",
            run.name
        );
        let seed = if run.name.contains("(seed 2)") { 2 } else { 1 };
        let report_csv = std::fs::read_to_string(
            dir.path()
                .join(format!("runs/square_smooth_{who}_seed{seed}.csv")),
        )
        .unwrap();
        assert_eq!(
            run.ticks as usize,
            report_csv.lines().count() - 1,
            "{}",
            run.name
        );
        assert_eq!(run.frames, run.ticks.div_ceil(10), "{}", run.name);
        assert!(run.tags.contains(&"simulated".to_string()));
        let csv = recorder.samples_csv(run.id).unwrap();
        assert_eq!(csv.lines().count() as u64, run.ticks + 1);
    }
    // Each run keeps its own setup: both controllers are among the recorded runs.
    let controllers: std::collections::BTreeSet<String> = runs
        .iter()
        .map(|r| r.config["control"]["controller"].to_string())
        .collect();
    assert_eq!(controllers.len(), 2, "{controllers:?}");
    let o = Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(["reproduce", "--only", "triangle"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// Regression (issue 10): the tick read the wall clock (overruns) and the combined planner timed
/// its replans, so a run depended on the machine's speed and the suite had to switch the overrun
/// fault off. Now time is an argument: the same seed gives the same run, bit for bit, with the
/// loop's limits as configured.
#[test]
fn the_same_seed_gives_the_same_run_bit_for_bit() {
    let e = experiment("combined");
    let a = run(&e, &Setup::best(), 4.0, 7).unwrap();
    let b = run(&e, &Setup::best(), 4.0, 7).unwrap();
    assert!(a.fault.is_none(), "{:?}", a.fault);
    assert_eq!(a.samples.len(), b.samples.len());
    for (x, y) in a.samples.iter().zip(&b.samples) {
        // Debug prints every f64 exactly (the shortest text that reads back to the same bits),
        // and NaN (no setpoint) as NaN, which == would call different.
        assert_eq!(
            format!("{x:?}"),
            format!("{y:?}"),
            "the runs part at t = {} s",
            x.t_s
        );
    }
    // NaN metrics (never reached) compare by their text, like the samples.
    assert_eq!(format!("{:?}", a.metrics), format!("{:?}", b.metrics));
    // And the robustness sweep's harshest twins too: the same seed, the same run.
    use microsteer::experiments::robustness::scenarios;
    let step = experiment("step");
    for name in ["crowd", "timing", "heating"] {
        let twin = scenarios()
            .into_iter()
            .find(|s| s.name == name)
            .unwrap()
            .twin;
        let config = microsteer::config::Config::default();
        let go = || {
            microsteer::experiments::suite::run_with(
                &step,
                &Setup::best(),
                2.0,
                3,
                &config,
                &twin,
                None,
            )
            .unwrap()
        };
        let (a, b) = (go(), go());
        assert_eq!(
            format!("{:?}", a.samples),
            format!("{:?}", b.samples),
            "{name}"
        );
    }
    assert_eq!(a.planned_um, b.planned_um);
}

/// Issue 15: the thesis's PI gains per experiment, converted by one factor (20/13), so the
/// integral time Kp / Ki is the thesis's; every override is applied from the list that is
/// printed, and the harder twin's parts reach the configuration.
#[test]
fn fair_gains_and_every_override_reach_the_config() {
    use microsteer::config::Config;
    use microsteer::experiments::suite::{config_for, overrides, Twin};
    let base = Config::default();
    let gains = |key: &str| {
        let e = experiment(key);
        let setup = &e
            .runs
            .iter()
            .find(|r| r.setup.controller == microsteer::control::ControllerKind::Pi)
            .unwrap()
            .setup;
        let c = config_for(setup, 3, &base, &Twin::easy()).unwrap();
        (c.control.pi.kp_per_s, c.control.pi.ki_per_s2)
    };
    // Thesis Fig. 9 (13, 0.5), Fig. 10 (3, 1.8), Fig. 11 (15.5, 1.2): integral times 26, 1.67, 12.9 s.
    for (key, ti) in [
        ("step", 26.0),
        ("circle", 3.0 / 1.8),
        ("figure_eight", 15.5 / 1.2),
    ] {
        let (kp, ki) = gains(key);
        assert!((kp / ki - ti).abs() < 1e-9, "{key}: {kp} / {ki}");
    }
    assert!((gains("step").0 - 20.0).abs() < 1e-9);
    // The thesis's controller as built gets its gains as they are, in DAC counts per pixel.
    for (key, kp, ki) in [
        ("step", 13.0, 0.5),
        ("circle", 3.0, 1.8),
        ("figure_eight", 15.5, 1.2),
    ] {
        let e = experiment(key);
        let setup = &e
            .runs
            .iter()
            .find(|r| r.setup.label == "thesis_pi_current")
            .unwrap()
            .setup;
        let c = config_for(setup, 3, &base, &Twin::easy()).unwrap();
        assert_eq!(
            c.control.controller,
            microsteer::control::ControllerKind::PiCurrent
        );
        assert_eq!(
            (
                c.control.pi_current.kp_counts_per_px,
                c.control.pi_current.ki_counts_per_px
            ),
            (kp, ki),
            "{key}"
        );
    }
    let best = Setup::best();
    let twin = Twin::harder();
    let c = config_for(&best, 5, &base, &twin).unwrap();
    assert_eq!(c.sim.seed, 5);
    assert_eq!(c.sim.plant.alpha_error, -0.15);
    assert_eq!(c.sim.timing.actuation_delay_frames, 1.0);
    assert_eq!(c.sim.extra_particles, 4);
    assert_eq!(c.control_loop.rate_hz, 100.0);
    // Every override's key exists and holds the listed value.
    let v = serde_json::to_value(&c).unwrap();
    for o in overrides(&best, 5, &base, &twin) {
        let got = o.key.split('.').fold(&v, |v, k| &v[k]);
        assert_eq!(*got, o.value, "{}", o.key);
    }
    // An ablation setup differs from `best` in exactly one thing.
    let no_drift = Setup::ablation()
        .into_iter()
        .find(|s| s.label == "best_no_drift")
        .unwrap();
    let c = config_for(&no_drift, 5, &base, &twin).unwrap();
    assert!(!c.control.follower.drift_compensation);
    let e = experiment("potential");
    assert!(best.what_it_runs(&e.task).contains("planner: combined"));
}

/// Issue 25: Table I of the thesis (settling about 15 s, steady-state std 1.8 and 2.0 um and
/// largest error 4.7 and 7.0 um per axis), reproduced by the thesis's controller as built at the
/// thesis's drift: one seed here (the report runs ten), checked within Table I's spread.
#[test]
fn the_thesis_pi_as_built_reproduces_table_one() {
    use microsteer::experiments::suite::{run_with, Twin};
    let e = experiment("table1");
    let run = &e.runs[0];
    assert_eq!(run.setup.label, "thesis_pi_current");
    let config = microsteer::config::Config::default();
    let r = run_with(
        &e,
        &run.setup,
        run.duration_s,
        2,
        &config,
        &Twin::harder(),
        None,
    )
    .unwrap();
    assert!(r.fault.is_none(), "{:?}", r.fault);
    let m = r.metrics.step().unwrap().tracker;
    assert!(m.settling_time_s <= 20.0, "{m:?}");
    for (std, max) in [
        (m.std_error_x_um, m.max_error_x_um),
        (m.std_error_y_um, m.max_error_y_um),
    ] {
        assert!(
            (1.0..=4.0).contains(&std) && (3.0..=10.0).contains(&max),
            "{m:?}"
        );
    }
    // One coil per axis, each at whole DAC counts of 0.8 A / 255.
    for s in &r.samples {
        assert!(s.i_px_a == 0.0 || s.i_mx_a == 0.0);
        for i in [s.i_px_a, s.i_mx_a, s.i_py_a, s.i_my_a] {
            let counts = i / 0.8 * 255.0;
            assert!((counts - counts.round()).abs() < 1e-3, "{i} A");
        }
    }
}

/// Issue 25: every scenario of the sweep changes what the controller faces, against `nominal`
/// with the same seed: the plant moves the bead elsewhere under the same currents, or the
/// camera's timing differs, or the loop is told a wrong delay; and what it is not told stays
/// as it was (the estimator's drift statistics).
#[test]
fn every_robustness_scenario_changes_what_the_controller_faces() {
    use microsteer::config::Config;
    use microsteer::experiments::robustness::scenarios;
    use microsteer::experiments::suite::config_for;
    use microsteer::physics::Currents;
    use microsteer::rig::sim::{SimRig, SimWorld};
    use microsteer::rig::{Camera, VirtualClock};
    use nalgebra::Vector2;
    let base = Config::default();
    let all = scenarios();
    let names: Vec<&str> = all.iter().map(|s| s.name).collect();
    for want in [
        "nominal",
        "weaker",
        "stronger",
        "delay_low",
        "delay_high",
        "drift_fast",
        "coils",
        "crowd",
        "sunk",
        "timing",
        "heating",
    ] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    let config = |twin| config_for(&Setup::best(), 4, &base, twin).unwrap();
    // The steered bead after 1.5 s of a fixed current pattern.
    let open_loop = |c: &Config| {
        let (plant, field) = microsteer::config::plant(c).unwrap();
        let fov = (Vector2::new(-1.2e-3, -0.9e-3), Vector2::new(1.2e-3, 0.9e-3));
        let mut w = SimWorld::new(&plant, field, fov);
        w.command(Currents([0.7, 0.0, 0.4, 0.0]));
        w.step(1.5);
        w.beads()[0].position_m * 1e6
    };
    // The world's time against the frames' timestamps, and the last frame's number after 500
    // delivered (at 1 % drops, none dropped in 500 has a chance of 0.7 %; the seed is fixed).
    let camera = |c: &Config| {
        let mut c = c.clone();
        (c.camera.width_px, c.camera.height_px) = (160, 120);
        let rig = SimRig::new(&c).unwrap();
        let mut camera = rig.camera(Box::new(VirtualClock::new()));
        let (mut off, mut last_seq) = (0.0f64, 0);
        for _ in 0..500 {
            let f = camera.next_frame().unwrap();
            off = off.max((rig.handle().time_s() - f.timestamp_s).abs());
            last_seq = f.seq;
        }
        (off, last_seq)
    };
    let nominal = config(&all[0].twin);
    let (p0, t0) = (open_loop(&nominal), camera(&nominal));
    let delay0 = nominal.estimator.actuation_delay_s;
    for s in &all[1..] {
        let c = config(&s.twin);
        // Never told: the estimator keeps the nominal drift statistics.
        assert_eq!(
            c.estimator.drift_sigma_um_s,
            nominal.estimator.drift_sigma_um_s
        );
        assert_eq!(
            c.estimator.drift_correlation_s,
            nominal.estimator.drift_correlation_s
        );
        let moved = (open_loop(&c) - p0).norm();
        let timing = camera(&c);
        let told = c.estimator.actuation_delay_s / delay0;
        let changed = match s.name {
            "delay_low" => (told - 0.7).abs() < 1e-12,
            "delay_high" => (told - 1.3).abs() < 1e-12,
            "timing" => timing.0 > 1e-4 && timing.1 > t0.1,
            _ => moved > 2.0,
        };
        assert!(
            changed,
            "{}: the bead {moved} um off nominal's, timing {timing:?} (nominal {t0:?}), told {told} of the delay",
            s.name
        );
        // The sim's true delay is the nominal's in every scenario.
        assert_eq!(
            c.sim.timing.actuation_delay_frames,
            nominal.sim.timing.actuation_delay_frames
        );
    }
}

/// Issue 25 (bounded; `make robustness` runs the whole sweep): a few scenarios x one seed x
/// short experiments through the sweep, its JSON `{scenario: {experiment: {setup: {"median",
/// "p90", "worst", "pass_rate", "seeds"}}}}`, its report and its heat maps.
#[test]
fn the_robustness_sweep_writes_its_table_json_and_heat_map() {
    use microsteer::experiments::robustness::{
        experiments_for, run_sweep, scenarios, sweep_json, write_all, SweepInfo,
    };
    let plan: Vec<_> = scenarios()
        .into_iter()
        .filter(|s| ["nominal", "stronger", "timing"].contains(&s.name))
        .map(|s| {
            let experiments: Vec<_> = experiments_for(&s)
                .into_iter()
                .filter(|e| ["step_30hz", "circle"].contains(&e.key))
                .map(|mut e| {
                    e.runs
                        .retain(|r| ["best", "thesis"].contains(&r.setup.label));
                    // Long enough for the step to arrive (1000 um at about 300 um/s), so
                    // its approach speed is defined; the circle's three seconds suffice.
                    for r in &mut e.runs {
                        r.duration_s = if e.key == "circle" { 3.0 } else { 5.0 };
                    }
                    e
                })
                .collect();
            (s, experiments)
        })
        .collect();
    let base = microsteer::config::Config::default();
    let sweep = run_sweep(&base, plan, &[1], 2, &|_| {}).unwrap();
    let v = sweep_json(&sweep);
    let scenarios_in = v.as_object().unwrap();
    assert_eq!(scenarios_in.len(), 3, "{v}");
    for (scenario, experiments) in scenarios_in {
        for (experiment, setups) in [
            ("step_30hz", &["best"][..]),
            ("circle", &["best", "thesis"]),
        ] {
            for setup in setups {
                let s = &experiments[experiment][setup];
                for key in ["median", "p90", "worst"] {
                    assert!(s[key].is_object(), "{scenario}/{experiment}/{setup}: {s}");
                }
                assert_eq!(s["seeds"], 1);
                let rate = s["pass_rate"].as_f64().unwrap();
                assert!(rate == 0.0 || rate == 1.0, "{s}");
            }
        }
        assert!(experiments["circle"]["best"]["median"]["speed_to_limit"].is_number());
    }
    // The plant changed: the stronger one is faster on the step.
    let speed = |s: &str| {
        v[s]["step_30hz"]["best"]["median"]["mean_speed_um_s"]
            .as_f64()
            .unwrap()
    };
    assert!(speed("stronger") > speed("nominal"), "{v}");
    let dir = tempfile::tempdir().unwrap();
    let info = SweepInfo {
        seeds: vec![1],
        wall_s: 1.0,
        threads: 2,
        config: "default".into(),
    };
    write_all(dir.path(), &sweep, &info).unwrap();
    let md = std::fs::read_to_string(dir.path().join("robustness.md")).unwrap();
    assert!(
        md.contains("Simulated") && md.contains("`timing`") && md.contains("robustness_best.svg")
    );
    let svg = std::fs::read_to_string(dir.path().join("robustness_best.svg")).unwrap();
    assert!(
        svg.contains("<svg") && svg.contains("stronger") && svg.contains("circle"),
        "{svg}"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robustness.json")).unwrap())
            .unwrap();
    assert_eq!(json, v);
}

/// Issue 25: `speed_to_limit` is progress over what the plant allows in the water the bead was
/// in. Measured against the model's still water the circle scored 1.14 in warmed water
/// (`heating`) and 1.12 among beads that entrain the water (`crowd`), faster than physics
/// allows; with the twin's own water it stays at or below 1 (2 % for the foot on the path
/// standing in for the bead). The warmed water's drag follows the closed form exp(c dT) of its
/// first-order heating.
#[test]
fn the_limit_speed_is_the_plants_in_the_water_the_bead_was_in() {
    use microsteer::experiments::robustness::{experiments_for, run_sweep, scenarios};
    let plan: Vec<_> = scenarios()
        .into_iter()
        .filter(|s| ["heating", "crowd"].contains(&s.name))
        .map(|s| {
            let experiments: Vec<_> = experiments_for(&s)
                .into_iter()
                .filter(|e| e.key == "circle")
                .map(|mut e| {
                    e.runs.retain(|r| r.setup.label == "best");
                    e.runs[0].duration_s = 4.0;
                    e
                })
                .collect();
            (s, experiments)
        })
        .collect();
    let base = microsteer::config::Config::default();
    let sweep = run_sweep(&base, plan, &[1], 2, &|_| {}).unwrap();
    for s in &sweep {
        let run = &s.results[0];
        let microsteer::experiments::metrics::TaskMetrics::Follow(f) = &run.metrics.task else {
            panic!("{}: not a path run", s.scenario.name);
        };
        assert!(
            f.speed_to_limit <= 1.02 && f.speed_to_limit > 0.5,
            "{}: speed_to_limit {}",
            s.scenario.name,
            f.speed_to_limit
        );
        if s.scenario.name == "heating" {
            // The rise relaxes towards k P (P between 0 and the four coils at full current)
            // with time constant tau, so after t it is within (1 - e^(-t/tau)) of the way from
            // the starting rise to 0 or to k P_max. The run's clock starts after calibration
            // and the half-second settle, within 1 s of the twin's.
            let thermal = &base.sim.thermal;
            let start_k = s.scenario.twin.heating.unwrap();
            let power_w = 4.0 * base.coils.resistance_ohm * base.coils.max_current_a.powi(2);
            let hottest_k = thermal.kelvin_per_watt * power_w;
            assert!(hottest_k > start_k);
            for x in &run.samples {
                let way = 1.0 - (-(x.t_s + 1.0) / thermal.time_constant_s).exp();
                let (lo_k, hi_k) = (start_k * (1.0 - way), start_k + (hottest_k - start_k) * way);
                let (lo, hi) = (
                    (thermal.viscosity_per_k * hi_k).exp(),
                    (thermal.viscosity_per_k * lo_k).exp(),
                );
                assert!(
                    x.drag_ratio >= lo && x.drag_ratio <= hi && hi - lo < 0.05,
                    "drag ratio {} at {} s outside [{lo}, {hi}]",
                    x.drag_ratio,
                    x.t_s
                );
            }
        } else {
            // The water's velocity at the bead is recorded; off the floor and in the model's
            // water the drag is Stokes's.
            let most = run
                .samples
                .iter()
                .map(|x| x.water_x_um_s.hypot(x.water_y_um_s))
                .fold(0.0, f64::max);
            assert!(most > 0.0, "no water velocity recorded");
            assert!(run.samples.iter().all(|x| x.drag_ratio == 1.0));
        }
    }
}

/// `reproduce --robustness`'s arguments: a scenario or setup it does not know, an experiment that
/// is not in the sweep, `--scenarios` or `--setups` without `--robustness`: exit status 2, the
/// name in the message.
#[test]
fn reproduce_robustness_refuses_what_it_does_not_know() {
    for (args, needle) in [
        (
            &["--robustness", "--scenarios", "nominal,tsunami"][..],
            "tsunami",
        ),
        (&["--robustness", "--only", "table1"], "table1"),
        (&["--scenarios", "nominal"], "--robustness"),
        (&["--robustness", "--setups", "best,thesis_pi"], "thesis_pi"),
        (&["--setups", "best"], "--robustness"),
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_microsteer"))
            .arg("reproduce")
            .args(args)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(needle),
            "{args:?}"
        );
    }
}
