//! `microsteer doctor [--config FILE]`: checks the rig as configured, before a session on it —
//! the camera opens and delivers frames at the set rate, the coil firmware answers with its
//! identity and version, the calibration and field-calibration files exist (and how old they
//! are), the data directory is writable, and which GPU backend the authority map gets — and
//! prints a table with a fix for each failure.
//!
//! A check is `ok`, `info` (not needed by this rig, e.g. the twin's simulated camera), `warn`
//! (works, but not as well as it could) or `FAIL` (something the rig needs is missing or
//! broken): any `FAIL` exits with status 2. `--json` prints the same as one JSON object.
//!
//! The camera's rate is the camera's own: frames it counted (`seq`, from its frame ids) over
//! its own clock (the frames' timestamps), so a busy host that reads late does not make a good
//! camera look slow; frames that never arrived whole are reported beside it.

use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

use microsteer::authority::AuthorityBackend;
use microsteer::config::{
    calibration_file, hardware_config::GENICAM_CAMERA, CoilBackend, Config, ConfigSource,
    FieldModelKind,
};
use microsteer::rig::{CoilDriver, VirtualClock};
use serde::Serialize;

use super::{load_config_from, usage};

#[derive(clap::Args)]
pub struct DoctorArgs {
    /// Print the checks as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// How long to watch the camera's frames [s], at least 5 frame periods.
    #[arg(long, default_value_t = 2.0)]
    camera_s: f64,
}

/// How a check came out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Ok,
    /// Not needed by this rig.
    Info,
    /// Works, but not as well as it could.
    Warn,
    /// Needed, and missing or broken: exit status 2.
    Fail,
}

impl Status {
    fn label(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Info => "info",
            Status::Warn => "warn",
            Status::Fail => "FAIL",
        }
    }
}

/// One line of the table.
#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub status: Status,
    pub detail: String,
    /// What to do about a `warn` or `FAIL`.
    pub fix: Option<String>,
}

fn check(name: &'static str, status: Status, detail: impl Into<String>) -> Check {
    Check {
        name,
        status,
        detail: detail.into(),
        fix: None,
    }
}

impl Check {
    fn fix(mut self, fix: impl Into<String>) -> Check {
        self.fix = Some(fix.into());
        self
    }
}

#[derive(Serialize)]
struct Report<'a> {
    config: String,
    checks: &'a [Check],
    /// No `FAIL`.
    ok: bool,
}

pub fn run(args: DoctorArgs, config: Option<&Path>) -> anyhow::Result<()> {
    if !(args.camera_s.is_finite() && (0.1..=600.0).contains(&args.camera_s)) {
        return Err(usage(format!(
            "--camera-s must be between 0.1 and 600 s, got {}",
            args.camera_s
        )));
    }
    let (config, source) = load_config_from(config)?;
    let checks = vec![
        check("config", Status::Ok, source.to_string()),
        camera(&config, Duration::from_secs_f64(args.camera_s)),
        coil_firmware(&config),
        calibration(&config),
        field_calibration(&config),
        data_directory(&config),
        gpu(),
    ];
    let failed: Vec<&str> = checks
        .iter()
        .filter(|c| c.status == Status::Fail)
        .map(|c| c.name)
        .collect();
    if args.json {
        let report = Report {
            config: match &source {
                ConfigSource::File(p) => p.display().to_string(),
                ConfigSource::BuiltIn => "built-in".to_string(),
            },
            checks: &checks,
            ok: failed.is_empty(),
        };
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&checks));
    }
    if failed.is_empty() {
        Ok(())
    } else {
        Err(usage(format!(
            "the rig is not ready: {} failed (see the fixes above)",
            failed.join(", ")
        )))
    }
}

/// The checks as a text table, each fix on a line of its own under its check.
pub fn table(checks: &[Check]) -> String {
    let name_w = checks
        .iter()
        .map(|c| c.name.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let mut out = format!("{:<name_w$}  {:<6}  DETAIL\n", "CHECK", "STATUS");
    for c in checks {
        out += &format!(
            "{:<name_w$}  {:<6}  {}\n",
            c.name,
            c.status.label(),
            c.detail
        );
        if let Some(fix) = &c.fix {
            out += &format!("{:<name_w$}  {:<6}  fix: {fix}\n", "", "");
        }
    }
    out
}

/// How long ago `path` was written, as "3 d 4 h ago"; `None` when unknown.
fn age(path: &Path) -> Option<String> {
    let modified = std::fs::metadata(path).ok()?.modified().ok()?;
    let s = SystemTime::now().duration_since(modified).ok()?.as_secs();
    Some(match s {
        0..=119 => format!("{s} s ago"),
        120..=7199 => format!("{} min ago", s / 60),
        7200..=172_799 => format!("{} h ago", s / 3600),
        _ => format!("{} d {} h ago", s / 86_400, (s % 86_400) / 3600),
    })
}

fn camera(config: &Config, watch: Duration) -> Check {
    let name = "camera";
    let wanted = config.hardware.camera.trim();
    if wanted == "sim" {
        if config.hardware.coils == CoilBackend::Serial {
            return check(
                name,
                Status::Fail,
                "hardware.camera = \"sim\" with hardware.coils = \"serial\": the twin's camera cannot see a real bead",
            )
            .fix("set hardware.camera to the rig's camera (\"genicam\", a device index, a file or a URL)");
        }
        // The twin's camera on a virtual clock: it renders, nothing to wait for.
        let rendered = microsteer::rig::build_twin(config, Box::new(VirtualClock::new()))
            .map_err(|e| e.to_string())
            .and_then(|(mut rig, _)| rig.camera.next_frame().map_err(|e| e.to_string()));
        return match rendered {
            Ok(f) => check(
                name,
                Status::Info,
                format!(
                    "the twin's simulated camera: {} x {} px, a frame per tick at loop.rate_hz = {} Hz (simulated)",
                    f.width, f.height, config.control_loop.rate_hz
                ),
            ),
            Err(e) => check(name, Status::Fail, format!("the twin's camera: {e}"))
                .fix("fix the [sim] and [field] settings named in the message"),
        };
    }
    let genicam = wanted == GENICAM_CAMERA;
    let rate_hz = if genicam {
        config.genicam.frame_rate_or(config.control_loop.rate_hz)
    } else {
        config.control_loop.rate_hz
    };
    let mut found = String::new();
    #[cfg(feature = "genicam")]
    if genicam && config.genicam.device_id.trim().is_empty() {
        // Discovery only when no camera is named (it broadcasts on every interface).
        let list = microsteer::rig::genicam_camera::list_devices();
        found = if list.is_empty() {
            "; Aravis finds no camera".to_string()
        } else {
            format!(
                "; Aravis finds {}",
                list.iter()
                    .map(|d| format!("{} ({} {} {})", d.id, d.protocol, d.model, d.address))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
    }
    let mut what = describe_camera(config);
    #[cfg(feature = "genicam")]
    let opened = if genicam {
        // Opened here rather than through the rig's builder, to name what answered.
        microsteer::rig::build::open_genicam(config).map(|c| {
            what = format!("GenICam camera {}", c.settings());
            Box::new(c) as Box<dyn microsteer::rig::Camera>
        })
    } else {
        microsteer::rig::build::open_camera(config)
    };
    #[cfg(not(feature = "genicam"))]
    let opened = microsteer::rig::build::open_camera(config);
    let mut cam = match opened {
        Ok(c) => c,
        Err(e) => {
            let fix = match &e {
                microsteer::rig::BuildError::CameraSetting { key, .. } => {
                    format!("change {key} to a value the camera takes")
                }
                microsteer::rig::BuildError::GenicamNotBuilt => {
                    "install libaravis-dev libusb-1.0-0-dev and rebuild (`make build`)".to_string()
                }
                _ if genicam => "check the camera's power and cable (GigE: the link and its IP address on this subnet; USB3: the port); set genicam.device_id to one Aravis finds (leave it empty to list them here)".to_string(),
                _ => "check that the device exists (`ls /dev/video*`), the file's path, or the stream's URL".to_string(),
            };
            return check(name, Status::Fail, format!("{e}{found}")).fix(fix);
        }
    };
    // Frames for `watch`, and at least five periods.
    let watch = watch.max(Duration::from_secs_f64(5.0 / rate_hz));
    let started = Instant::now();
    let mut frames = Vec::new();
    let mut error = None;
    while started.elapsed() < watch {
        match cam.next_frame() {
            Ok(f) => frames.push((f.seq, f.timestamp_s, f.width, f.height)),
            Err(e) => {
                error = Some(e);
                break;
            }
        }
    }
    drop(cam);
    let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
        let e = error.map_or("no frame".to_string(), |e| e.to_string());
        return check(name, Status::Fail, format!("{what}: opened, but {e}{found}")).fix(
            "check that it is not triggered externally (free-running), its exposure is shorter than its period, and nothing else holds it",
        );
    };
    let size = (first.2, first.3);
    if size != (config.camera.width_px, config.camera.height_px) {
        return check(
            name,
            Status::Fail,
            format!(
                "{what}: frames of {} x {} px, [camera] says {} x {}",
                size.0, size.1, config.camera.width_px, config.camera.height_px
            ),
        )
        .fix("set camera.width_px and camera.height_px to the camera's image size");
    }
    let received = frames.len();
    let counted = last.0.saturating_sub(first.0) + 1;
    let span_s = last.1 - first.1;
    if received < 2 || span_s <= 0.0 {
        return check(
            name,
            Status::Fail,
            format!(
                "{what}: {received} frame(s) in {:.1} s{found}",
                watch.as_secs_f64()
            ),
        )
        .fix("check the camera's frame rate and trigger settings");
    }
    let measured_hz = (counted - 1) as f64 / span_s;
    let detail = format!(
        "{what}: {measured_hz:.1} Hz by its own clock (set {rate_hz} Hz), {received} of {counted} frames received whole in {:.1} s{found}",
        started.elapsed().as_secs_f64()
    );
    match rate_verdict(measured_hz, rate_hz) {
        Status::Ok => check(name, Status::Ok, detail),
        status => check(name, status, detail).fix(if genicam {
            "the exposure caps the rate (genicam.exposure_us below one period), or the link does: check the GigE link speed and packet size, or lower genicam.frame_rate_hz"
        } else {
            "set the camera's own rate to loop.rate_hz, or lower loop.rate_hz to what it delivers"
        }),
    }
}

/// A camera at least 80 % of its set rate is fine; slower, the loop runs slower than set.
pub fn rate_verdict(measured_hz: f64, set_hz: f64) -> Status {
    if measured_hz >= 0.8 * set_hz {
        Status::Ok
    } else {
        Status::Fail
    }
}

fn describe_camera(config: &Config) -> String {
    let wanted = config.hardware.camera.trim();
    if wanted == GENICAM_CAMERA {
        let id = config.genicam.device_id.trim();
        format!(
            "GenICam camera {} ({}, exposure {} us, gain {} dB)",
            if id.is_empty() {
                "(the first found)"
            } else {
                id
            },
            config.genicam.pixel_format,
            config.genicam.exposure_us,
            config.genicam.gain_db
        )
    } else {
        microsteer::rig::opencv_camera::VideoSource::parse(wanted).describe()
    }
}

fn coil_firmware(config: &Config) -> Check {
    let name = "coil firmware";
    if config.hardware.coils == CoilBackend::Sim {
        return check(
            name,
            Status::Info,
            "the twin's simulated coils (hardware.coils = \"sim\"): nothing is driven",
        );
    }
    match microsteer::rig::serial_coils::SerialCoils::from_config(config) {
        Ok(mut coils) => {
            let id = coils.identity().clone();
            let ping = coils.ping().map(|_| ());
            let off = coils.safe_off();
            let detail = format!(
                "{}: {} {} (protocol {}), limit {} A, watchdog {} ms",
                coils.device(),
                id.name,
                id.version,
                id.protocol,
                id.limit_a,
                id.watchdog_ms
            );
            match ping.and(off) {
                Ok(()) => check(name, Status::Ok, detail),
                Err(e) => check(name, Status::Fail, format!("{detail}; then {e}"))
                    .fix("check the cable and the amplifiers' supply; `microsteer coils --ping` talks to it alone"),
            }
        }
        Err(e) => check(name, Status::Fail, format!("{}: {e}", config.serial.port)).fix(
            "check serial.port (`ls /dev/ttyACM* /dev/ttyUSB*`), that nothing else holds it, serial.baud, and that the board runs firmware/microsteer_coils (`make firmware`, firmware/README.md)",
        ),
    }
}

fn calibration(config: &Config) -> Check {
    let name = "calibration";
    let path = calibration_file::calibration_path(config);
    let twin = config.hardware.camera.trim() == "sim";
    if !path.exists() {
        let detail = format!(
            "{}: none yet; the nominal scale camera.nominal_um_per_px = {} applies",
            path.display(),
            config.camera.nominal_um_per_px
        );
        let fix = "calibrate with the marker plate: the dashboard's calibration wizard, or `microsteer calibrate --image plate.png ...`";
        return if twin {
            check(name, Status::Info, detail)
        } else if config.hardware.coils == CoilBackend::Sim {
            // A dry run tracks in pixels all the same; positions in um are only nominal.
            check(name, Status::Warn, detail).fix(fix)
        } else {
            check(name, Status::Fail, detail).fix(fix)
        };
    }
    match calibration_file::load(&path) {
        Ok(cal) => check(
            name,
            Status::Ok,
            format!(
                "{}: saved {}, {:.4} um/px, {} dots, residual {:.2} px",
                path.display(),
                age(&path).unwrap_or_else(|| "at an unknown time".into()),
                cal.transform.um_per_px,
                cal.dots_used,
                cal.residual_rms_px
            ),
        ),
        Err(e) => check(name, Status::Fail, e.to_string())
            .fix("the server refuses to start on it: calibrate again, or move the file away"),
    }
}

fn field_calibration(config: &Config) -> Check {
    let name = "field calibration";
    if config.field.model != FieldModelKind::Poly55 {
        let detail =
            "none: the field is computed from the coil geometry (field.model = \"solenoid\")";
        return if config.hardware.coils == CoilBackend::Serial {
            check(name, Status::Warn, detail).fix(
                "measure the real coils' field and fit it: `microsteer fit-field`, then field.model = \"poly55\" and field.poly55_file",
            )
        } else {
            check(name, Status::Info, detail)
        };
    }
    let path = config.resolve(&config.field.poly55_file);
    if !path.exists() {
        return check(
            name,
            Status::Fail,
            format!("field.poly55_file {}: no such file", path.display()),
        )
        .fix("fit one with `microsteer fit-field SAMPLES.csv --out FILE`, or set field.model = \"solenoid\"");
    }
    match microsteer::config::field_model(config) {
        Ok(_) => check(
            name,
            Status::Ok,
            format!(
                "{}: Poly55 coefficients, written {}",
                path.display(),
                age(&path).unwrap_or_else(|| "at an unknown time".into())
            ),
        ),
        Err(e) => check(name, Status::Fail, format!("{}: {e}", path.display()))
            .fix("fit it again with `microsteer fit-field`"),
    }
}

fn data_directory(config: &Config) -> Check {
    let name = "data directory";
    let dir = config.data_dir();
    let probe = dir.join(format!(".doctor-{}", std::process::id()));
    let written = std::fs::create_dir_all(&dir)
        .and_then(|_| std::fs::write(&probe, b"microsteer doctor"))
        .and_then(|_| std::fs::remove_file(&probe));
    match written {
        Ok(()) => {
            let free = free_bytes(&dir)
                .map(|b| format!(", {:.1} GB free", b as f64 / 1e9))
                .unwrap_or_default();
            check(
                name,
                Status::Ok,
                format!("{}: writable{free}", dir.display()),
            )
        }
        Err(e) => check(
            name,
            Status::Fail,
            format!("{}: not writable ({e})", dir.display()),
        )
        .fix("set recording.data_dir (or serve --data-dir) to a directory this user may write, or fix its permissions"),
    }
}

/// Free space for this user on the file system holding `dir` [bytes].
fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `s` a statvfs to fill.
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return None;
    }
    Some(s.f_bavail as u64 * s.f_frsize as u64)
}

fn gpu() -> Check {
    let name = "GPU (authority map)";
    match microsteer::gpu::GpuAuthority::new() {
        Ok(gpu) => {
            let what = gpu.describe();
            if what.contains("CPU adapter") {
                check(name, Status::Ok, format!("{what}: correct, slower than a GPU"))
            } else {
                check(name, Status::Ok, what)
            }
        }
        Err(e) => check(
            name,
            Status::Warn,
            format!("no Vulkan adapter ({e}): the CPU path computes the map, slower"),
        )
        .fix("install the GPU's Vulkan driver, or Mesa's lavapipe (`apt-get install mesa-vulkan-drivers`, as `make deps` does)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_below_four_fifths_of_its_rate_fails() {
        assert_eq!(rate_verdict(29.0, 30.0), Status::Ok);
        assert_eq!(rate_verdict(24.0, 30.0), Status::Ok);
        assert_eq!(rate_verdict(23.9, 30.0), Status::Fail);
    }

    #[test]
    fn the_table_puts_each_fix_under_its_check() {
        let t = table(&[
            check("camera", Status::Ok, "fine"),
            check("data directory", Status::Fail, "/x: not writable").fix("chmod"),
        ]);
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].starts_with("CHECK"), "{t}");
        assert!(
            lines[2].contains("FAIL") && lines[3].trim_start().starts_with("fix: chmod"),
            "{t}"
        );
    }
}
