//! The binary starts anywhere (issue 29 item 1): copied alone into an empty folder, with no
//! config file, it serves the page on the built-in default configuration, says so in its first
//! log line, and keeps its runs in the XDG data home, writing nothing where it was started.
//!
//! `cargo test` runs it on the test build's binary; `make smoke` on the release binary
//! (`MICROSTEER_BIN=target/release/microsteer`), whose page is built in (a debug build reads
//! web/ from the source tree).

use std::path::PathBuf;

use crate::served::Served;
use crate::support::wait_until;

#[test]
fn the_binary_alone_in_an_empty_folder_serves_the_page_on_the_built_in_config() {
    let binary = std::env::var_os("MICROSTEER_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_microsteer")));
    let root = tempfile::tempdir().unwrap();
    let empty = root.path().join("empty");
    let home = root.path().join("home");
    std::fs::create_dir_all(&empty).unwrap();
    std::fs::create_dir_all(&home).unwrap();
    let copy = empty.join("microsteer");
    std::fs::copy(&binary, &copy).unwrap();
    let served = Served::start(
        &copy,
        &[],
        &empty,
        &[
            ("HOME", home.to_str().unwrap()),
            ("XDG_DATA_HOME", ""),
            ("RUST_LOG", "info"),
        ],
    );
    let first = wait_until("the first log line", || served.first_log_line());
    assert!(
        first.contains("configuration: the built-in default configuration"),
        "{first}"
    );
    let (code, head, page) = served.get("/");
    assert_eq!(code, 200, "{head}");
    assert!(page.contains("<title>microsteer</title>"), "{page}");
    for asset in ["/js/connection.js", "/vendor/uplot/dist/uPlot.esm.js"] {
        let (code, head, _) = served.get(asset);
        assert_eq!(code, 200, "{asset}: {head}");
    }
    let (code, status) = served.get_json("/api/v1/status");
    assert_eq!(
        (code, &status["simulated"]),
        (200, &serde_json::json!(true))
    );
    // Runs go to the XDG default under HOME; nothing is written beside the binary.
    let data = home.join(".local/share/microsteer");
    wait_until("the run catalog in the data home", || {
        data.join("runs.sqlite").exists().then_some(())
    });
    let beside: Vec<_> = std::fs::read_dir(&empty)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(beside, vec![std::ffi::OsString::from("microsteer")]);
}

/// `microsteer config --print-default` writes the configuration the binary runs on without a
/// file: config/sim.toml as it was built in, which parses and validates as it is.
#[test]
fn config_print_default_writes_the_built_in_configuration() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_microsteer"))
        .args(["config", "--print-default"])
        .current_dir(std::env::temp_dir())
        .output()
        .expect("run microsteer config --print-default");
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8(out.stdout).expect("UTF-8");
    assert_eq!(text, include_str!("../config/sim.toml"));
    let config: microsteer::config::Config = toml::from_str(&text).expect("it parses");
    config.validate().expect("it validates");
}
