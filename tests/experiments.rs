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
    let m = &r.metrics;
    // Goal (issue 4): steady-state maximum error at most 3 um (thesis 8.4 um).
    assert!(m["max_error_um"] <= 3.0, "{m:?}");
    assert!(m["settling_time_s"] < 4.0, "{m:?}");
    assert_eq!(m["lost_ticks"], 0.0);
}

/// Issue 14 item 3: across the view, the path A* plans for time beats the shortest path in
/// travel time on the twin, as predicted, and both arrive without losing the bead (simulated).
#[test]
fn the_quickest_path_beats_the_shortest_one_on_the_twin() {
    let e = experiment("time_objective");
    let shortest = run(&e, &Setup::best(), 10.0, 1).unwrap();
    let quickest = run(&e, &Setup::best_time(), 10.0, 1).unwrap();
    for r in [&shortest, &quickest] {
        assert!(r.fault.is_none(), "{}: {:?}", r.setup.label, r.fault);
        assert_eq!(
            r.metrics["reached"], 1.0,
            "{}: {:?}",
            r.setup.label, r.metrics
        );
        assert_eq!(r.metrics["lost_ticks"], 0.0, "{}", r.setup.label);
        // The prediction (cruise speeds, no acceleration) is within 10 % of the run.
        let (predicted, measured) = (r.metrics["predicted_time_s"], r.metrics["time_to_target_s"]);
        assert!(
            (predicted - measured).abs() <= 0.1 * measured,
            "{}: predicted {predicted} s, measured {measured} s",
            r.setup.label
        );
    }
    let (s, q) = (&shortest.metrics, &quickest.metrics);
    assert!(
        q["time_to_target_s"] < s["time_to_target_s"],
        "quickest {q:?} vs shortest {s:?}"
    );
    assert!(q["predicted_time_s"] < s["predicted_time_s"]);
    assert!(s["planned_length_um"] <= q["planned_length_um"] + 1e-6);
}

#[test]
fn the_thesis_pi_drives_one_coil_per_axis_and_smooth_switching_helps() {
    let step = experiment("step");
    let r = run(&step, &Setup::thesis_pi(), 12.0, 1).unwrap();
    assert!(
        r.metrics["speed_x_um_s"] < 215.0 && r.metrics["speed_y_um_s"] < 215.0,
        "{:?}",
        r.metrics
    );
    for s in &r.samples {
        assert!(s.i_px_a == 0.0 || s.i_mx_a == 0.0, "both x coils on");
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
    assert!(
        smooth.metrics["max_overshoot_um"] < simple.metrics["max_overshoot_um"],
        "smooth {} vs simple {}",
        smooth.metrics["max_overshoot_um"],
        simple.metrics["max_overshoot_um"]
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
    assert_eq!(thesis.metrics["stuck"], 1.0, "{:?}", thesis.metrics);
    assert_eq!(thesis.metrics["reached"], 0.0);
    let best = run(&e, &Setup::best(), 10.0, 1).unwrap();
    assert_eq!(best.metrics["reached"], 1.0, "{:?}", best.metrics);
    assert_eq!(best.metrics["collisions"], 0.0);
}

#[test]
fn reproduce_writes_the_report_csv_plots_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let data = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(["reproduce", "--json", "--only", "square_smooth", "--out"])
        .arg(dir.path())
        .args(["--record", "--frame-decimation", "10", "--data-dir"])
        .arg(data.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for who in ["thesis", "best"] {
        let overshoot = v["square_smooth"][who]["max_overshoot_um"]
            .as_f64()
            .unwrap();
        assert!(overshoot.is_finite() && overshoot >= 0.0);
        assert!(v["square_smooth"][who]["mean_speed_um_s"].as_f64().unwrap() > 100.0);
    }
    // The goal: corner overshoot at most 20 um (thesis 50 um with smooth switching).
    assert!(
        v["square_smooth"]["best"]["max_overshoot_um"]
            .as_f64()
            .unwrap()
            <= 20.0
    );
    let report = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
    assert!(
        report.contains("Simulated") && report.contains("| `max_overshoot_um` | 50.0 (thesis)")
    );
    assert!(dir.path().join("runs/square_smooth_best.csv").exists());
    let svg = std::fs::read_to_string(dir.path().join("plots/square_smooth_path.svg")).unwrap();
    assert!(svg.starts_with("<svg") || svg.contains("<svg"));
    assert!(String::from_utf8_lossy(&o.stderr).contains("square_smooth with best"));
    // `--record`: both runs are in the catalog, whole (a row per sample of the report's CSV),
    // with their own setup and every 10th frame.
    let recorder =
        microsteer::recording::Recorder::open(data.path(), &microsteer::config::Config::default())
            .unwrap();
    let runs = recorder
        .list(&microsteer::recording::RunFilter::default())
        .unwrap();
    assert_eq!(runs.len(), 2, "{runs:?}");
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
        let report_csv =
            std::fs::read_to_string(dir.path().join(format!("runs/square_smooth_{who}.csv")))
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
    assert_ne!(
        runs[0].config["control"]["controller"], runs[1].config["control"]["controller"],
        "each run keeps its own setup"
    );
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
    assert_eq!(a.planned_um, b.planned_um);
}
