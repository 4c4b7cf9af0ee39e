//! `microsteer doctor`: on the twin, with a broken configuration, and with GenICam cameras
//! (Aravis's simulated GigE Vision camera on loopback, and none). The simulated AVR is in
//! tests/hil (`make hil`).

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

/// `microsteer [--config CONFIG] doctor --json` in `dir`, its data home in `dir`; the exit
/// status and the checks by name.
fn doctor(dir: &Path, config: Option<&str>, extra: &[&str]) -> (Option<i32>, Value, Output) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_microsteer"));
    if let Some(c) = config {
        std::fs::write(dir.join("rig.toml"), c).unwrap();
        cmd.args(["--config", "rig.toml"]);
    }
    let out = cmd
        .args(["doctor", "--json", "--camera-s", "1"])
        .args(extra)
        .current_dir(dir)
        .env("XDG_DATA_HOME", dir.join("xdg"))
        .output()
        .expect("run microsteer doctor");
    let report: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code(), report, out)
}

fn check<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no {name} in {report}"))
}

#[test]
fn on_the_twin_every_check_passes_and_the_files_go_to_the_data_home() {
    let dir = tempfile::tempdir().unwrap();
    let (code, report, _) = doctor(dir.path(), None, &[]);
    assert_eq!(code, Some(0), "{report}");
    assert_eq!(report["config"], "built-in");
    assert_eq!(check(&report, "camera")["status"], "info");
    assert!(check(&report, "camera")["detail"]
        .as_str()
        .unwrap()
        .contains("simulated"));
    let data = dir.path().join("xdg").join("microsteer");
    assert_eq!(check(&report, "data directory")["status"], "ok");
    assert!(check(&report, "data directory")["detail"]
        .as_str()
        .unwrap()
        .starts_with(data.to_str().unwrap()));
    assert!(check(&report, "calibration")["detail"]
        .as_str()
        .unwrap()
        .starts_with(data.join("calibration.toml").to_str().unwrap()));
    for name in ["coil firmware", "field calibration", "GPU (authority map)"] {
        assert_ne!(check(&report, name)["status"], "fail", "{report}");
    }
}

#[cfg(feature = "genicam")]
#[test]
fn what_the_rig_needs_and_lacks_fails_with_a_fix_and_status_2() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a-file"), "").unwrap();
    let config = "[field]\nmodel = \"poly55\"\npoly55_file = \"fits/coils.toml\"\n\
                  [recording]\ndata_dir = \"a-file/data\"\n\
                  [hardware]\ncoils = \"serial\"\ncamera = \"genicam\"\n\
                  [genicam]\ndevice_id = \"127.0.0.1\"\n\
                  [serial]\nport = \"/nonexistent/ttyACM9\"\nopen_timeout_ms = 200\n";
    // Nothing answers on the loopback camera port while this runs.
    let port = crate::genicam::loopback_camera_port();
    let (code, report, out) = doctor(dir.path(), Some(config), &[]);
    drop(port);
    assert_eq!(code, Some(2), "{report}");
    assert_eq!(report["ok"], false);
    for (name, fix) in [
        ("field calibration", "fit-field"),
        ("data directory", "recording.data_dir"),
        ("coil firmware", "serial.port"),
        ("camera", "genicam.device_id"),
        ("calibration", "marker plate"),
    ] {
        let c = check(&report, name);
        assert_eq!(c["status"], "fail", "{c}");
        assert!(c["fix"].as_str().unwrap().contains(fix), "{c}");
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not ready"), "{stderr}");
    // The table: each fix under its check.
    let out = Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(["--config", "rig.toml", "doctor", "--camera-s", "1"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let table = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = table.lines().collect();
    let at = lines
        .iter()
        .position(|l| l.starts_with("field calibration"))
        .unwrap();
    assert!(
        lines[at].contains("FAIL") && lines[at + 1].contains("fix: "),
        "{table}"
    );
}

#[cfg(feature = "genicam")]
#[test]
fn a_gige_camera_is_named_and_watched_at_its_rate() {
    let dir = tempfile::tempdir().unwrap();
    let _camera = crate::genicam::StockFakeCamera::start();
    let config = "[hardware]\ncamera = \"genicam\"\n\
                  [camera]\nwidth_px = 512\nheight_px = 512\n\
                  [genicam]\ndevice_id = \"127.0.0.1\"\nroi = [0, 0, 512, 512]\nframe_rate_hz = 10.0\n\
                  [loop]\nrate_hz = 10.0\n";
    let (code, report, _) = doctor(dir.path(), Some(config), &[]);
    let camera = check(&report, "camera");
    assert_eq!(camera["status"], "ok", "{report}");
    let detail = camera["detail"].as_str().unwrap();
    assert!(
        detail.contains("Aravis Fake") && detail.contains("512 x 512 px Mono8"),
        "{detail}"
    );
    // A dry run (real camera, twin's coils) without a calibration: a warning, not a failure.
    assert_eq!(check(&report, "calibration")["status"], "warn");
    assert_eq!(code, Some(0), "{report}");
}
