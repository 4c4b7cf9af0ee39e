//! The `microsteer` command as a user runs it: outputs, files, and exit status 2 with a message
//! naming what is wrong for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn microsteer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run microsteer")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "failed: {}", stderr(o));
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

fn pair(v: &serde_json::Value, key: &str) -> [f64; 2] {
    let a = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("no {key} in {v}"));
    [a[0].as_f64().unwrap(), a[1].as_f64().unwrap()]
}

#[test]
fn field_reports_the_reference_values() {
    let v = json(&microsteer(&[
        "field",
        "--x-um",
        "0",
        "--y-um",
        "0",
        "--currents",
        "0.8,0,0,0",
        "--json",
    ]));
    let b = pair(&v, "b_mt");
    assert!((b[0] + 3.344).abs() < 0.001 && b[1].abs() < 1e-9, "{b:?}");
    let g = pair(&v, "grad_b2_mt2_per_mm");
    assert!((g[0] - 1.863).abs() < 0.001, "{g:?}");
    let f = pair(&v, "force_n");
    assert!(f[0] > 1.7e-10 && f[0] < 1.9e-10);
    let vel = pair(&v, "velocity_um_s");
    assert!((vel[0] - 191.0).abs() < 1.0, "{vel:?}");
}

#[test]
fn field_accepts_negative_numbers_and_the_coil_order() {
    // Coil -y at -0.5 A pulls the bead towards -y (F(I) = F(-I)); the field points away from it.
    let v = json(&microsteer(&[
        "field",
        "--x-um",
        "-250",
        "--y-um",
        "120",
        "--currents",
        "0,0,0,-0.5",
        "--json",
    ]));
    let b = pair(&v, "b_mt");
    let vel = pair(&v, "velocity_um_s");
    assert!(
        vel[1] < -50.0 && vel[0].abs() < 0.2 * vel[1].abs(),
        "{vel:?}"
    );
    assert!(b[1] < 0.0, "{b:?}");
}

#[test]
fn field_refuses_bad_input_with_status_2() {
    // (x_um, y_um, currents, extra arguments, what the message must name)
    let cases = [
        ("0", "0", "0.8,0,0", None, "4 currents"),
        ("0", "0", "0.8,0,0,0,0", None, "4 currents"),
        ("0", "0", "NaN,0,0,0", None, "not a finite number"),
        ("0", "0", "0,abc,0,0", None, "coil -x"),
        ("0", "0", "0,0,0.9,0", None, "limit"),
        ("5200", "0", "0.8,0,0,0", None, "outside the reservoir"),
        ("nan", "0", "0.8,0,0,0", None, "not a finite number"),
        (
            "0",
            "0",
            "0,0,0,0",
            Some(["--diameter-um", "-5"]),
            "diameter",
        ),
    ];
    for (x, y, currents, extra, needle) in cases {
        let mut args = vec!["field", "--x-um", x, "--y-um", y, "--currents", currents];
        args.extend(extra.iter().flatten());
        let o = microsteer(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn a_config_with_an_unknown_key_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[coils]\nturns = 1680\nwire_gauge = 0.5\n").unwrap();
    let o = microsteer(&[
        "--config",
        path.to_str().unwrap(),
        "field",
        "--x-um",
        "0",
        "--y-um",
        "0",
        "--currents",
        "0,0,0,0",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("wire_gauge"), "{}", stderr(&o));
}

fn png_size(path: &Path) -> (u32, u32) {
    let f = microsteer::rig::image_file::read_image(path.to_str().unwrap()).unwrap();
    (f.width, f.height)
}

#[test]
fn render_writes_a_frame_of_each_scene() {
    let dir = tempfile::tempdir().unwrap();
    for scene in ["particles", "marker-plate"] {
        let out: PathBuf = dir.path().join(format!("{scene}.png"));
        let o = microsteer(&[
            "render",
            "--scene",
            scene,
            "--out",
            out.to_str().unwrap(),
            "--seed",
            "3",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(png_size(&out), (1024, 768));
        assert!(String::from_utf8_lossy(&o.stdout).contains("simulated"));
    }
    let o = microsteer(&["render", "--scene", "galaxy", "--out", "x.png"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("galaxy"));
}

#[test]
fn fitted_field_file_drives_the_field_command() {
    let dir = tempfile::tempdir().unwrap();
    let samples = dir.path().join("samples.csv");
    let coefficients = dir.path().join("poly55.toml");
    let o = microsteer(&["field-samples", "--out", samples.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = microsteer(&[
        "fit-field",
        "--samples",
        samples.to_str().unwrap(),
        "--out",
        coefficients.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config = dir.path().join("fitted.toml");
    std::fs::write(
        &config,
        "[field]\nmodel = \"poly55\"\npoly55_file = \"poly55.toml\"\n",
    )
    .unwrap();
    let args = [
        "field",
        "--x-um",
        "300",
        "--y-um",
        "-200",
        "--currents",
        "0.5,0,-0.3,0",
        "--json",
    ];
    let solenoid = json(&microsteer(&args));
    let mut with_config = vec!["--config", config.to_str().unwrap()];
    with_config.extend_from_slice(&args);
    let fitted = json(&microsteer(&with_config));
    assert!(fitted["model"].as_str().unwrap().contains("Poly55"));
    let (a, b) = (pair(&solenoid, "force_n"), pair(&fitted, "force_n"));
    let rel = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() / a[0].hypot(a[1]);
    assert!(rel < 1e-4, "fitted force differs by {rel:e}");

    // A sample file with a bad row is refused with its line number.
    std::fs::write(
        &samples,
        "x_um,y_um,coil,bx_mt,by_mt\n0,0,+x,1,2\n0,0,+q,1,2\n",
    )
    .unwrap();
    let o = microsteer(&[
        "fit-field",
        "--samples",
        samples.to_str().unwrap(),
        "--out",
        coefficients.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("line 3"), "{}", stderr(&o));
}

#[test]
fn simulate_runs_the_twin_headless() {
    let o = microsteer(&[
        "simulate",
        "--virtual",
        "--duration-s",
        "2",
        "--currents",
        "0.8,0,0,0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("simulated"));
    // Bead 0 starts at (-300, -200) um and is pulled towards +x at about 190 um/s.
    let last = out.lines().last().unwrap();
    let x: f64 = last.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(x > -300.0 + 250.0 && x < -300.0 + 500.0, "{last}");
    let o = microsteer(&["simulate", "--virtual", "--currents", "0.9,0,0,0"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn allocate_answers_a_force_and_the_largest_force_query() {
    let v = json(&microsteer(&[
        "allocate",
        "--x-um",
        "300",
        "--y-um",
        "-200",
        "--force-n",
        "1e-10,-2e-10",
        "--json",
    ]));
    let f = pair(&v, "force_n");
    assert!(
        (f[0] - 1e-10).abs() < 1e-12 && (f[1] + 2e-10).abs() < 2e-12,
        "{f:?}"
    );
    assert_eq!(v["saturated"], false);
    let currents = v["currents_a"].as_array().unwrap();
    assert_eq!(currents.len(), 4);
    assert!(currents.iter().all(|i| i.as_f64().unwrap().abs() <= 0.8));

    let v = json(&microsteer(&[
        "allocate",
        "--x-um",
        "0",
        "--y-um",
        "0",
        "--direction-deg",
        "0",
        "--max",
        "--json",
    ]));
    let vel = pair(&v, "velocity_um_s");
    // 2.25 times the one-coil 191 um/s (PHYSICS.md).
    assert!(
        (vel[0] - 2.25 * 191.5).abs() < 3.0 && vel[1].abs() < 1e-6,
        "{vel:?}"
    );
    assert_eq!(v["saturated"], true);

    for (args, needle) in [
        (vec!["--force-n", "1e-10"], "FX,FY"),
        (vec!["--force-n", "1e-10,inf"], "finite"),
        (vec!["--direction-deg", "10"], "--max"),
        (vec!["--x-um", "9000"], "outside the reservoir"),
    ] {
        let mut full = vec!["allocate", "--x-um", "0", "--y-um", "0"];
        if args[0] == "--x-um" {
            full = vec!["allocate", "--y-um", "0", "--force-n", "1e-10,0"];
        }
        full.extend(args);
        let o = microsteer(&full);
        assert_eq!(o.status.code(), Some(2), "{full:?}");
        assert!(stderr(&o).contains(needle), "{full:?}: {}", stderr(&o));
    }
}

#[test]
fn authority_gives_the_largest_speed_every_5_degrees_and_the_whole_map() {
    let expected = if microsteer::gpu::GpuAuthority::new().is_ok() {
        "wgpu"
    } else {
        println!("no wgpu adapter here: the CLI falls back to the CPU path");
        "cpu"
    };
    let speeds = |v: &serde_json::Value| -> Vec<f64> {
        let m = v["max_speed_um_s"].as_object().expect("max_speed_um_s");
        assert_eq!(m.len(), 72, "{v}");
        (0..72)
            .map(|k| m[&(k * 5).to_string()].as_f64().unwrap())
            .collect()
    };
    let point = ["authority", "--x-um", "-900", "--y-um", "-600", "--json"];
    let v = json(&microsteer(&point));
    assert!(
        v["backend"].as_str().unwrap().starts_with(expected),
        "{}",
        v["backend"]
    );
    let auto = speeds(&v);
    let mut cpu_args = point.to_vec();
    cpu_args.extend(["--backend", "cpu"]);
    let v = json(&microsteer(&cpu_args));
    assert_eq!(v["backend"], "cpu");
    let cpu = speeds(&v);
    for (k, (a, c)) in auto.iter().zip(&cpu).enumerate() {
        assert!((a - c).abs() <= 1e-3 * c, "{} deg: {a} vs {c}", k * 5);
    }
    // The allocator's own largest-force query gives the same speed.
    let v = json(&microsteer(&[
        "allocate",
        "--x-um",
        "-900",
        "--y-um",
        "-600",
        "--direction-deg",
        "35",
        "--max",
        "--json",
    ]));
    let vel = pair(&v, "velocity_um_s");
    let along = nalgebra::Vector2::from(vel).norm();
    assert!(
        (cpu[7] - along).abs() <= 1e-6 * along,
        "{} vs {along}",
        cpu[7]
    );
    // The spread at (-900, -600): about 330 to 510 um/s by direction.
    let (lo, hi) = cpu
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), &s| (l.min(s), h.max(s)));
    assert!(lo < 360.0 && hi > 480.0, "{lo} .. {hi}");

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("map.json");
    let out_s = out.to_str().unwrap();
    let v = json(&microsteer(&[
        "authority",
        "--grid",
        "8,6",
        "--out",
        out_s,
        "--currents",
        "0.8,0,0.4,0",
        "--json",
    ]));
    assert!(v["backend"].as_str().unwrap().starts_with(expected));
    let map: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(map["grid"], serde_json::json!([8, 6]));
    let cells = map["max_speed_um_s"].as_array().unwrap();
    assert_eq!(cells.len(), 48);
    assert!(cells.iter().all(|c| c.as_array().unwrap().len() == 72
        && c.as_array()
            .unwrap()
            .iter()
            .all(|s| s.as_f64().unwrap() > 100.0)));
    assert_eq!(map["field"]["b_mt"].as_array().unwrap().len(), 48);

    for (args, needle) in [
        (vec!["--grid", "8,6"], "--out"),
        (vec!["--x-um", "0"], "--y-um"),
        (
            vec!["--x-um", "0", "--y-um", "0", "--backend", "opencl"],
            "auto, wgpu or cpu",
        ),
        (
            vec!["--x-um", "9000", "--y-um", "0"],
            "outside the reservoir",
        ),
        (vec!["--out", "x.json"], "--x-um"),
    ] {
        let mut full = vec!["authority"];
        full.extend(args);
        let o = microsteer(&full);
        assert_eq!(o.status.code(), Some(2), "{full:?}");
        assert!(stderr(&o).contains(needle), "{full:?}: {}", stderr(&o));
    }
}

#[test]
fn serve_refuses_real_coils_behind_the_twins_camera() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("mixed.toml");
    std::fs::write(
        &config,
        "[hardware]\ncoils = \"serial\"\ncamera = \"sim\"\n[serial]\nport = \"/dev/null\"\n",
    )
    .unwrap();
    let o = microsteer(&[
        "--config",
        config.to_str().unwrap(),
        "serve",
        "--bind",
        "127.0.0.1:0",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("hardware.camera"), "{}", stderr(&o));
}

/// `microsteer identify --timing` on the twin (issue 26, item 2): told 1.5 times the true delay,
/// it finds the twin's within 3 ms and writes the file `--out` names; a bad factor and a
/// request for two things at once are exit 2 by name.
#[test]
fn identify_timing_finds_the_twins_delay_and_saves_it() {
    let out =
        std::env::temp_dir().join(format!("microsteer-cli-timing-{}.toml", std::process::id()));
    let _ = std::fs::remove_file(&out);
    let o = microsteer(&[
        "identify",
        "--timing",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&o);
    let (found, truth) = (
        v["delay_s"].as_f64().unwrap(),
        v["true_delay_s"].as_f64().unwrap(),
    );
    assert!((found - truth).abs() <= 0.003, "{v}");
    assert!(v["source"].as_str().unwrap().contains("simulated"), "{v}");
    let saved = microsteer::config::timing_file::load(&out).unwrap();
    assert_eq!(saved.actuation_delay_s, found);
    let _ = std::fs::remove_file(&out);
    for args in [
        &["identify", "--timing", "--told-delay-factor", "0"][..],
        &["identify", "--timing", "--field"][..],
        &["identify"][..],
    ] {
        let o = microsteer(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
    }
}
