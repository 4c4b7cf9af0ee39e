//! The `microsteer` command: the edge of the program. Parses the command line, loads the
//! configuration, builds the rig and runs one subcommand. Bad input exits with status 2 and a
//! message that names what is wrong; other failures exit with status 1.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use nalgebra::Vector2;

use microsteer::config::{Config, TrackerMode};
use microsteer::control::{AllocatorKind, ForceMap};
use microsteer::physics::{poly55, CoilId, Currents, SolenoidField};
use microsteer::rig::image_file::write_image;
use microsteer::rig::image_folder_camera::ImageFolderCamera;
use microsteer::rig::opencv_camera::{CaptureOptions, OpencvCamera, VideoSource};
use microsteer::rig::sim::{Scene, SimRig};
use microsteer::rig::{Camera, CoilDriver, VirtualClock, WallClock};
use microsteer::vision::marker_calibration::{self, TransformSource};
use microsteer::vision::{MultiTracker, Tracker};

/// Image-based magnetic steering of microparticles, on the digital twin or a real rig.
#[derive(Parser)]
#[command(name = "microsteer", version, about)]
struct Cli {
    /// Configuration file (TOML); every key is documented in config/sim.toml.
    #[arg(long, global = true, default_value = "config/sim.toml")]
    config: PathBuf,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Field, grad(B^2), force and terminal velocity of the configured bead at a point.
    Field {
        /// x of the point in the rig frame [um].
        #[arg(long, allow_hyphen_values = true)]
        x_um: f64,
        /// y of the point in the rig frame [um].
        #[arg(long, allow_hyphen_values = true)]
        y_um: f64,
        /// Four coil currents [A] in the order +x,-x,+y,-y.
        #[arg(long, allow_hyphen_values = true, value_parser = parse_currents)]
        currents: Currents,
        /// Bead diameter [um] (default: particle.diameter_um of the config).
        #[arg(long, allow_hyphen_values = true)]
        diameter_um: Option<f64>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Currents for a force at a point: `--force-n FX,FY`, or `--direction-deg D --max` for the
    /// largest force in a direction.
    Allocate {
        /// x of the point in the rig frame [um].
        #[arg(long, allow_hyphen_values = true)]
        x_um: f64,
        /// y of the point in the rig frame [um].
        #[arg(long, allow_hyphen_values = true)]
        y_um: f64,
        /// Requested force [N] as FX,FY.
        #[arg(long, allow_hyphen_values = true, value_parser = parse_force, conflicts_with_all = ["direction_deg", "max"])]
        force_n: Option<Vector2<f64>>,
        /// Direction of the largest-force query, counter-clockwise from +x [deg].
        #[arg(long, allow_hyphen_values = true, requires = "max")]
        direction_deg: Option<f64>,
        /// Ask for the largest force along --direction-deg.
        #[arg(long, requires = "direction_deg")]
        max: bool,
        /// optimal (default), axis or thesis-lm.
        #[arg(long, default_value = "optimal")]
        allocator: AllocatorKind,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Render one frame of the simulated camera to an image file.
    Render {
        /// What is under the microscope: particles or marker-plate.
        #[arg(long, default_value = "particles")]
        scene: Scene,
        /// Output image (.png recommended).
        #[arg(long)]
        out: PathBuf,
        /// Seed of the twin (bead placement, drift, camera noise); default sim.seed.
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Fit the Poly55 field model to field samples and write its coefficients as TOML.
    FitField {
        /// CSV with columns x_um,y_um,coil,bx_mt,by_mt (optionally current_a).
        #[arg(long)]
        samples: PathBuf,
        /// Coefficient file to write; point field.poly55_file at it.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write field samples of the thick-solenoid model as CSV (the format fit-field reads).
    FieldSamples {
        #[arg(long)]
        out: PathBuf,
        /// Samples cover |x|, |y| <= this [um].
        #[arg(long, allow_hyphen_values = true, default_value_t = 1500.0)]
        half_extent_um: f64,
        /// Sample spacing [um].
        #[arg(long, allow_hyphen_values = true, default_value_t = 150.0)]
        spacing_um: f64,
    },
    /// Plan a path around circular obstacles (A* on the camera view's grid, thesis Part II III).
    Plan {
        /// JSON list of obstacles: [{"x_um", "y_um", "radius_um", "boundary_um"}, ...].
        #[arg(long)]
        obstacles: PathBuf,
        /// Start X,Y in the rig frame [um].
        #[arg(long, allow_hyphen_values = true, value_parser = parse_point_um)]
        from: [f64; 2],
        /// Goal X,Y in the rig frame [um].
        #[arg(long, allow_hyphen_values = true, value_parser = parse_point_um)]
        to: [f64; 2],
        /// Grid WxH in cells (default planning.grid_width_cells x planning.grid_height_cells).
        #[arg(long, value_parser = parse_grid)]
        grid: Option<(u32, u32)>,
        /// manhattan, chebyshev, euclidean or octile (default planning.heuristic).
        #[arg(long)]
        heuristic: Option<microsteer::planning::Heuristic>,
        /// none, los or any-angle (default planning.smoothing).
        #[arg(long)]
        smooth: Option<microsteer::planning::Smoothing>,
        /// Plan N times (weight map and search) and report the median time as median_ms.
        #[arg(long)]
        repeat: Option<u32>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Track beads in a video file or an image folder; write every detection as CSV
    /// (frame,id,x_px,y_px,area_px,err_px; pixel centre of (0, 0) at (0.5, 0.5)).
    Track {
        /// A video file, or a folder of images (taken in file-name order).
        path: PathBuf,
        /// thesis or refined (default: tracker.mode of the config).
        #[arg(long)]
        mode: Option<TrackerMode>,
        /// Every bead, with stable track ids (default: one bead, id 0).
        #[arg(long)]
        all: bool,
        /// The CSV file to write.
        #[arg(long)]
        csv: PathBuf,
        /// Start the single-bead tracker at X,Y [px] (default: the bead nearest the centre of
        /// the first frame).
        #[arg(long, value_parser = parse_point_px)]
        start_px: Option<[f64; 2]>,
    },
    /// Calibrate the camera from an image of the marker plate and two clicks; saves the
    /// transform to calibration.file, which every later start loads.
    Calibrate {
        /// Image of the marker plate (e.g. from `render --scene marker-plate`).
        #[arg(long)]
        image: PathBuf,
        /// The click on the centre dot, X,Y [px].
        #[arg(long, value_parser = parse_point_px)]
        centre_px: [f64; 2],
        /// The click on the dot to the right of the centre, X,Y [px].
        #[arg(long, value_parser = parse_point_px)]
        right_px: [f64; 2],
        /// Write here instead of calibration.file.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Start the control loop on the digital twin and serve the dashboard and the API.
    Serve {
        /// Listen address (default server.bind, 127.0.0.1:8080).
        #[arg(long)]
        bind: Option<String>,
        /// Operator token (default: MICROSTEER_OPERATOR_TOKEN, server.operator_token, or a new
        /// random token, printed).
        #[arg(long)]
        operator_token: Option<String>,
        /// Seed of the twin (default sim.seed).
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Talk to the coil firmware on a serial port, to check the wiring before running the
    /// dashboard: shows its identity, then pings, applies currents for a while, or zeroes.
    #[command(group(clap::ArgGroup::new("action").required(true).args(["ping", "currents", "zero"])))]
    Coils {
        /// Serial port path, e.g. /dev/ttyACM0 (default serial.port of the config).
        #[arg(long)]
        port: Option<String>,
        /// Baud rate [bit/s] (default serial.baud of the config).
        #[arg(long)]
        baud: Option<u32>,
        /// Heartbeat: report the currents the firmware applies now and the round-trip time.
        #[arg(long)]
        ping: bool,
        /// Apply four currents [A] in the order +x,-x,+y,-y, hold them for --hold-s with
        /// heartbeats, then zero them.
        #[arg(long, allow_hyphen_values = true, value_parser = parse_currents)]
        currents: Option<Currents>,
        /// Zero all four coils.
        #[arg(long)]
        zero: bool,
        /// How long --currents holds the currents before zeroing them [s].
        #[arg(long, allow_hyphen_values = true, default_value_t = 2.0)]
        hold_s: f64,
    },
    /// Run the thesis's experiments on the twin (virtual time) with the thesis's controllers and
    /// the best one; write a markdown report, CSV samples and SVG plots.
    Reproduce {
        /// Output folder.
        #[arg(long, default_value = "out/reproduce")]
        out: PathBuf,
        /// Print one JSON object of every metric on stdout.
        #[arg(long)]
        json: bool,
        /// Seed of the twin.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Only these experiments (comma-separated keys: step, circle, figure_eight,
        /// square_simple, square_smooth, allocation, potential, local_minimum, astar, combined).
        #[arg(long)]
        only: Option<String>,
    },
    /// Run the twin headless and print what the beads do.
    Simulate {
        /// How long to run [s of simulated time].
        #[arg(long, allow_hyphen_values = true, default_value_t = 8.0)]
        duration_s: f64,
        /// Run as fast as possible instead of in real time.
        #[arg(long = "virtual")]
        virtual_time: bool,
        /// Hold these currents [A] (+x,-x,+y,-y) instead of the demo (each coil in turn).
        #[arg(long, allow_hyphen_values = true, value_parser = parse_currents)]
        currents: Option<Currents>,
        /// Seconds between printed lines.
        #[arg(long, allow_hyphen_values = true, default_value_t = 0.5)]
        print_every_s: f64,
    },
}

/// Input that the user must fix: exit status 2.
#[derive(Debug)]
struct UsageError(String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

fn usage(message: impl Into<String>) -> anyhow::Error {
    UsageError(message.into()).into()
}

fn parse_currents(text: &str) -> Result<Currents, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 4 {
        return Err(format!(
            "expected 4 currents in the order +x,-x,+y,-y, got {}",
            parts.len()
        ));
    }
    let mut out = [0.0; 4];
    for ((slot, part), coil) in out.iter_mut().zip(&parts).zip(CoilId::ALL) {
        let v: f64 = part
            .parse()
            .map_err(|_| format!("current of coil {coil} is `{part}`, not a number"))?;
        if !v.is_finite() {
            return Err(format!(
                "current of coil {coil} is {v}, not a finite number"
            ));
        }
        *slot = v;
    }
    Ok(Currents(out))
}

fn parse_force(text: &str) -> Result<Vector2<f64>, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(format!(
            "expected FX,FY in newtons, got {} values",
            parts.len()
        ));
    }
    let mut out = [0.0; 2];
    for ((slot, part), axis) in out.iter_mut().zip(&parts).zip(["FX", "FY"]) {
        let v: f64 = part
            .parse()
            .map_err(|_| format!("{axis} is `{part}`, not a number"))?;
        if !v.is_finite() {
            return Err(format!("{axis} is {v}, not a finite number"));
        }
        *slot = v;
    }
    Ok(Vector2::new(out[0], out[1]))
}

fn parse_point_um(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(format!("expected X,Y in um, got `{text}`"));
    }
    let mut out = [0.0; 2];
    for ((slot, part), axis) in out.iter_mut().zip(&parts).zip(["X", "Y"]) {
        let v: f64 = part
            .parse()
            .map_err(|_| format!("{axis} is `{part}`, not a number"))?;
        if !v.is_finite() {
            return Err(format!("{axis} is {v}, not a finite number"));
        }
        *slot = v;
    }
    Ok(out)
}

fn parse_point_px(text: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 2 {
        return Err(format!("expected X,Y in pixels, got `{text}`"));
    }
    let mut out = [0.0; 2];
    for (slot, part) in out.iter_mut().zip(&parts) {
        let v: f64 = part
            .parse()
            .map_err(|_| format!("`{part}` is not a number"))?;
        if !v.is_finite() {
            return Err(format!("{v} is not a finite number"));
        }
        *slot = v;
    }
    Ok(out)
}

fn parse_grid(text: &str) -> Result<(u32, u32), String> {
    let (w, h) = text
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH in cells (e.g. 64x48), got `{text}`"))?;
    let w: u32 = w
        .trim()
        .parse()
        .map_err(|_| format!("grid width `{w}` is not a whole number"))?;
    let h: u32 = h
        .trim()
        .parse()
        .map_err(|_| format!("grid height `{h}` is not a whole number"))?;
    Ok((w, h))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Serve { .. }) {
        // One-shot commands end quietly when their output pipe closes (`microsteer ... | head`),
        // as Unix tools do, instead of panicking on the write. The server keeps Rust's default:
        // a client that hangs up is an error to handle, not a reason to exit.
        #[cfg(unix)]
        // SAFETY: resetting a signal's disposition to the default at start-up, before any other
        // thread exists.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<UsageError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

fn load_config(path: &std::path::Path) -> anyhow::Result<Config> {
    Config::load(path).map_err(|e| usage(e.to_string()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Field {
            x_um,
            y_um,
            currents,
            diameter_um,
            json,
        } => {
            let config = load_config(&cli.config)?;
            field(&config, x_um, y_um, currents, diameter_um, json)
        }
        Command::Allocate {
            x_um,
            y_um,
            force_n,
            direction_deg,
            max,
            allocator,
            json,
        } => {
            let config = load_config(&cli.config)?;
            let request = match (force_n, direction_deg, max) {
                (Some(f), None, false) => AllocationRequest::Force(f),
                (None, Some(d), true) if d.is_finite() => AllocationRequest::Largest(d),
                (None, Some(d), true) => {
                    return Err(usage(format!(
                        "--direction-deg is {d}, not a finite number"
                    )))
                }
                _ => {
                    return Err(usage(
                        "give either --force-n FX,FY or --direction-deg D --max",
                    ))
                }
            };
            allocate(&config, x_um, y_um, request, allocator, json)
        }
        Command::Render { scene, out, seed } => {
            let mut config = load_config(&cli.config)?;
            if let Some(seed) = seed {
                config.sim.seed = seed;
            }
            render(&config, scene, &out)
        }
        Command::FitField { samples, out } => fit_field(&samples, &out),
        Command::FieldSamples {
            out,
            half_extent_um,
            spacing_um,
        } => {
            let config = load_config(&cli.config)?;
            if !(spacing_um.is_finite() && spacing_um > 0.0) {
                return Err(usage(format!(
                    "--spacing-um must be positive, got {spacing_um}"
                )));
            }
            let limit = config.rig.reservoir_width_um * 0.5;
            if !(half_extent_um.is_finite() && half_extent_um > 0.0 && half_extent_um <= limit) {
                return Err(usage(format!(
                    "--half-extent-um must be between 0 and the reservoir half width {limit}, got {half_extent_um}"
                )));
            }
            let model = SolenoidField::new(
                microsteer::physics::CoilGeometry::from_config(&config.coils),
                config.field.radial_filaments,
                config.field.axial_filaments,
            );
            let csv = poly55::samples_csv(&model, half_extent_um, spacing_um);
            std::fs::write(&out, csv).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Plan {
            obstacles,
            from,
            to,
            grid,
            heuristic,
            smooth,
            repeat,
            json,
        } => {
            let config = load_config(&cli.config)?;
            let request = PlanRequest {
                obstacles_file: obstacles,
                from,
                to,
                grid,
                heuristic,
                smooth,
                repeat,
                json,
            };
            plan(&config, &request)
        }
        Command::Track {
            path,
            mode,
            all,
            csv,
            start_px,
        } => {
            let config = load_config(&cli.config)?;
            track(&config, &path, mode, all, &csv, start_px)
        }
        Command::Calibrate {
            image,
            centre_px,
            right_px,
            out,
        } => {
            let config = load_config(&cli.config)?;
            calibrate(&config, &image, centre_px, right_px, out)
        }
        Command::Serve {
            bind,
            operator_token,
            seed,
        } => {
            let mut config = load_config(&cli.config)?;
            if let Some(b) = bind {
                config.server.bind = b;
            }
            if let Some(s) = seed {
                config.sim.seed = s;
            }
            if let Some(t) = operator_token {
                config.server.operator_token = t;
            } else if config.server.operator_token.is_empty() {
                if let Ok(t) = std::env::var("MICROSTEER_OPERATOR_TOKEN") {
                    config.server.operator_token = t;
                }
            }
            config.validate().map_err(|e| usage(e.to_string()))?;
            serve(config)
        }
        Command::Coils {
            port,
            baud,
            ping: _,
            currents,
            zero,
            hold_s,
        } => {
            let config = load_config(&cli.config)?;
            let action = match (currents, zero) {
                (Some(c), _) => CoilsAction::Currents(c),
                (None, true) => CoilsAction::Zero,
                (None, false) => CoilsAction::Ping,
            };
            coils(&config, port, baud, action, hold_s)
        }
        Command::Reproduce {
            out,
            json,
            seed,
            only,
        } => reproduce(&out, json, seed, only.as_deref()),
        Command::Simulate {
            duration_s,
            virtual_time,
            currents,
            print_every_s,
        } => {
            let config = load_config(&cli.config)?;
            simulate(&config, duration_s, virtual_time, currents, print_every_s)
        }
    }
}

fn field(
    config: &Config,
    x_um: f64,
    y_um: f64,
    currents: Currents,
    diameter_um: Option<f64>,
    json: bool,
) -> anyhow::Result<()> {
    check_point(config, x_um, y_um)?;
    let limit = config.coils.max_current_a;
    if let Some((coil, i)) = currents.first_out_of_range(limit) {
        return Err(usage(format!(
            "current of coil {coil} is {i} A, beyond the amplifier limit of ±{limit} A"
        )));
    }
    let d_um = diameter_um.unwrap_or(config.particle.diameter_um);
    if !(d_um.is_finite() && d_um > 0.0) {
        return Err(usage(format!("--diameter-um must be positive, got {d_um}")));
    }
    let mut model = microsteer::config::force_model(config).map_err(|e| usage(e.to_string()))?;
    model.bead = microsteer::physics::BeadModel::new(&config.particle, &config.water, d_um);
    let at = model.evaluate(Vector2::new(x_um, y_um) * 1e-6, &currents);
    let b_mt = at.field.b_t * 1e3;
    // T^2/m -> mT^2/mm: x 1e6 (T^2 -> mT^2) x 1e-3 (per m -> per mm).
    let grad_b2 = at.field.grad_b_squared() * 1e3;
    let velocity = at.velocity_m_s * 1e6;
    if json {
        let out = serde_json::json!({
            "x_um": x_um,
            "y_um": y_um,
            "currents_a": currents.0,
            "diameter_um": d_um,
            "b_mt": [b_mt.x, b_mt.y],
            "grad_b2_mt2_per_mm": [grad_b2.x, grad_b2.y],
            "force_n": [at.force_n.x, at.force_n.y],
            "velocity_um_s": [velocity.x, velocity.y],
            "model": model.field.describe(),
        });
        println!("{out}");
    } else {
        println!("point          ({x_um}, {y_um}) um, bead {d_um} um");
        println!("currents       {:?} A (+x, -x, +y, -y)", currents.0);
        println!(
            "B              [{:.4}, {:.4}] mT  (|B| {:.4} mT)",
            b_mt.x,
            b_mt.y,
            b_mt.norm()
        );
        println!(
            "grad(B^2)      [{:.4}, {:.4}] mT^2/mm",
            grad_b2.x, grad_b2.y
        );
        println!(
            "force          [{:.4e}, {:.4e}] N",
            at.force_n.x, at.force_n.y
        );
        println!(
            "velocity       [{:.2}, {:.2}] um/s  (|v| {:.2} um/s)",
            velocity.x,
            velocity.y,
            velocity.norm()
        );
        println!("model          {}", model.field.describe());
    }
    Ok(())
}

enum AllocationRequest {
    Force(Vector2<f64>),
    /// Direction [deg].
    Largest(f64),
}

/// Refuse a point that is not a finite position inside the reservoir.
fn check_point(config: &Config, x_um: f64, y_um: f64) -> anyhow::Result<()> {
    for (name, v) in [("--x-um", x_um), ("--y-um", y_um)] {
        if !v.is_finite() {
            return Err(usage(format!("{name} is {v}, not a finite number")));
        }
    }
    let half = config.rig.reservoir_width_um * 0.5;
    if x_um.abs() > half || y_um.abs() > half {
        return Err(usage(format!(
            "point ({x_um}, {y_um}) um is outside the reservoir (|x|, |y| <= {half} um)"
        )));
    }
    Ok(())
}

fn allocate(
    config: &Config,
    x_um: f64,
    y_um: f64,
    request: AllocationRequest,
    kind: AllocatorKind,
    json: bool,
) -> anyhow::Result<()> {
    check_point(config, x_um, y_um)?;
    let model = microsteer::config::force_model(config).map_err(|e| usage(e.to_string()))?;
    let map = ForceMap::at(&model, Vector2::new(x_um, y_um), config.coils.max_current_a);
    let mut allocator = kind.build();
    let a = match request {
        AllocationRequest::Force(f) => allocator.allocate(&map, f),
        AllocationRequest::Largest(deg) => {
            let (s, c) = deg.to_radians().sin_cos();
            allocator.max_force(&map, Vector2::new(c, s))
        }
    };
    let velocity = map.velocity_um_s(a.force_n);
    if json {
        let out = serde_json::json!({
            "x_um": x_um,
            "y_um": y_um,
            "allocator": allocator.name(),
            "currents_a": a.currents.0,
            "force_n": [a.force_n.x, a.force_n.y],
            "velocity_um_s": [velocity.x, velocity.y],
            "target_force_n": [a.target_n.x, a.target_n.y],
            "residual_n": a.residual_n,
            "saturated": a.saturated,
        });
        println!("{out}");
    } else {
        println!(
            "point          ({x_um}, {y_um}) um, allocator {}",
            allocator.name()
        );
        println!(
            "currents       {:?} A (+x, -x, +y, -y)",
            a.currents.0.map(|i| (i * 1e4).round() / 1e4)
        );
        println!(
            "force          [{:.4e}, {:.4e}] N (target [{:.4e}, {:.4e}])",
            a.force_n.x, a.force_n.y, a.target_n.x, a.target_n.y
        );
        println!(
            "velocity       [{:.2}, {:.2}] um/s  (|v| {:.2} um/s)",
            velocity.x,
            velocity.y,
            velocity.norm()
        );
        println!(
            "residual       {:.3e} N{}",
            a.residual_n,
            if a.saturated { ", saturated" } else { "" }
        );
    }
    Ok(())
}

fn render(config: &Config, scene: Scene, out: &std::path::Path) -> anyhow::Result<()> {
    let rig = SimRig::new(config).map_err(|e| usage(e.to_string()))?;
    rig.handle().set_scene(scene);
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let frame = camera.next_frame()?;
    let path = out.to_string_lossy();
    write_image(&path, &frame)?;
    let t = rig.renderer().transform();
    println!(
        "wrote {path}: {} x {} px, {scene:?} (simulated), seed {}, true scale {} um/px, rotation {:.3} deg, rig origin at ({:.2}, {:.2}) px",
        frame.width,
        frame.height,
        config.sim.seed,
        t.um_per_px,
        t.rotation_rad.to_degrees(),
        t.origin_px[0],
        t.origin_px[1]
    );
    Ok(())
}

fn fit_field(samples: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(samples)
        .map_err(|e| usage(format!("cannot read {}: {e}", samples.display())))?;
    let rows = poly55::parse_samples_csv(&text)
        .map_err(|e| usage(format!("{}: {e}", samples.display())))?;
    let file = poly55::fit(&rows, &samples.display().to_string())
        .map_err(|e| usage(format!("{}: {e}", samples.display())))?;
    let mut text = String::from(
        "# Poly55 field model written by `microsteer fit-field`.\n\
         # B per ampere [mT/A] of each coil as a 5th-order polynomial in x, y [mm] (rig frame),\n\
         # monomials in Matlab's poly55 order: p00 p10 p01 p20 p11 p02 p30 p21 p12 p03 p40 p31\n\
         # p22 p13 p04 p50 p41 p32 p23 p14 p05. Use it with [field] model = \"poly55\".\n",
    );
    text.push_str(&toml::to_string(&file)?);
    std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    for coil in &file.coil {
        println!(
            "coil {}: rms residual Bx {:.3e}, By {:.3e} mT/A",
            coil.name, coil.rms_residual_mt_per_a[0], coil.rms_residual_mt_per_a[1]
        );
    }
    println!("wrote {} from {}", out.display(), file.source);
    Ok(())
}

/// The rig `[hardware]` asks for: the twin (default), or a camera through OpenCV and the coil
/// firmware on a serial port. A real camera with the twin's coils is a dry run (tracking a live
/// feed with no coils driven); the twin's camera with real coils is refused (it cannot see a
/// real bead).
fn build_rig(config: &Config) -> anyhow::Result<(microsteer::runtime::Rig, &'static str)> {
    use microsteer::config::CoilBackend;
    let real_camera = config.hardware.camera.trim() != "sim";
    match (real_camera, config.hardware.coils) {
        (false, CoilBackend::Sim) => {
            let twin = SimRig::new(config).map_err(|e| usage(e.to_string()))?;
            let rig = microsteer::runtime::Rig {
                camera: Box::new(twin.camera(Box::new(WallClock::new()))),
                coils: Box::new(twin.coils()),
                sim: Some(Box::new(twin.handle())),
            };
            Ok((rig, "the digital twin (simulated rig)"))
        }
        (false, CoilBackend::Serial) => Err(usage(
            "hardware.coils = \"serial\" needs a real camera: set hardware.camera to a device index, video file or URL",
        )),
        (true, coils) => {
            let source = microsteer::rig::opencv_camera::VideoSource::parse(&config.hardware.camera);
            let camera = microsteer::rig::opencv_camera::OpencvCamera::open(source, Default::default())
                .map_err(|e| anyhow::anyhow!("hardware.camera: {e}"))?;
            let (coil_driver, what): (Box<dyn microsteer::rig::CoilDriver>, &'static str) = match coils {
                CoilBackend::Serial => (
                    Box::new(
                        microsteer::rig::serial_coils::SerialCoils::from_config(config)
                            .map_err(|e| anyhow::anyhow!("serial coils: {e}"))?,
                    ),
                    "the real rig (camera and coils)",
                ),
                CoilBackend::Sim => (
                    Box::new(SimRig::new(config).map_err(|e| usage(e.to_string()))?.coils()),
                    "a live camera with simulated coils (dry run: nothing is driven)",
                ),
            };
            let rig = microsteer::runtime::Rig {
                camera: Box::new(camera),
                coils: coil_driver,
                sim: None,
            };
            Ok((rig, what))
        }
    }
}

fn serve(mut config: Config) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,tower_http=warn")),
        )
        .with_target(false)
        .init();
    let generated = config.server.operator_token.is_empty();
    if generated {
        config.server.operator_token = microsteer::api::auth::new_token();
    }
    let token = config.server.operator_token.clone();
    let (rig, what) = build_rig(&config)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("server")
        .build()?;
    runtime.block_on(async move {
        let handle = microsteer::runtime::spawn(config.clone(), rig)?;
        let listener = tokio::net::TcpListener::bind(&config.server.bind)
            .await
            .with_context(|| format!("cannot listen on {}", config.server.bind))?;
        let addr = listener.local_addr()?;
        let state = microsteer::api::AppState::new(config.clone(), handle.clone(), token.clone())?;
        println!("microsteer on {what}, loop at {} Hz", config.control_loop.rate_hz);
        println!("  dashboard (viewers):   http://{addr}/");
        println!("  dashboard (operator):  http://{addr}/#token={token}");
        println!("  API docs:              http://{addr}/api/v1/docs");
        if generated {
            println!("  operator token (new each start; set MICROSTEER_OPERATOR_TOKEN to fix it): {token}");
        }
        println!("Ctrl-C stops the loop and zeroes the coils.");
        let shutdown = async {
            let ctrl_c = tokio::signal::ctrl_c();
            #[cfg(unix)]
            {
                let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .expect("install the SIGTERM handler");
                tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} }
            }
            #[cfg(not(unix))]
            {
                let _ = ctrl_c.await;
            }
        };
        let served = axum::serve(listener, microsteer::api::app(state))
            .with_graceful_shutdown(shutdown)
            .await;
        // Every exit path: stop the loop, which zeroes the coils.
        handle.shutdown().await;
        println!("stopped; coils zeroed");
        served.map_err(anyhow::Error::from)
    })
}

fn reproduce(
    out: &std::path::Path,
    json: bool,
    seed: u64,
    only: Option<&str>,
) -> anyhow::Result<()> {
    use microsteer::experiments::{report, suite};
    let keys: Vec<&str> = suite::experiments().iter().map(|e| e.key).collect();
    let wanted: Option<Vec<String>> =
        only.map(|o| o.split(',').map(|k| k.trim().to_string()).collect());
    if let Some(w) = &wanted {
        if let Some(bad) = w.iter().find(|k| !keys.contains(&k.as_str())) {
            return Err(usage(format!(
                "unknown experiment `{bad}`: use {}",
                keys.join(", ")
            )));
        }
    }
    let started = std::time::Instant::now();
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(4);
    eprintln!(
        "reproducing the thesis's experiments on the digital twin (simulated), {threads} at a time"
    );
    let results = suite::run_all(seed, threads, wanted.as_deref(), &|line| {
        eprintln!("{line}")
    })?;
    let wall = started.elapsed().as_secs_f64();
    report::write_all(out, &results, seed, wall)
        .with_context(|| format!("writing {}", out.display()))?;
    if json {
        println!("{}", report::metrics_json(&results));
    } else {
        println!("{}", report::markdown(&results, seed, wall));
    }
    eprintln!(
        "wrote {}/report.md, runs/*.csv, plots/*.svg in {wall:.0} s",
        out.display()
    );
    Ok(())
}

fn simulate(
    config: &Config,
    duration_s: f64,
    virtual_time: bool,
    currents: Option<Currents>,
    print_every_s: f64,
) -> anyhow::Result<()> {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(usage(format!(
            "--duration-s must be positive, got {duration_s}"
        )));
    }
    if !(print_every_s.is_finite() && print_every_s > 0.0) {
        return Err(usage(format!(
            "--print-every-s must be positive, got {print_every_s}"
        )));
    }
    let limit = config.coils.max_current_a;
    if let Some((coil, i)) = currents.and_then(|c| c.first_out_of_range(limit)) {
        return Err(usage(format!(
            "current of coil {coil} is {i} A, beyond the amplifier limit of ±{limit} A"
        )));
    }
    let rig = SimRig::new(config).map_err(|e| usage(e.to_string()))?;
    let handle = rig.handle();
    let clock: Box<dyn microsteer::rig::Clock> = if virtual_time {
        Box::new(VirtualClock::new())
    } else {
        Box::new(WallClock::new())
    };
    let mut camera = rig.camera(clock);
    let mut coils = rig.coils();
    let ticks = (duration_s * config.control_loop.rate_hz).round() as u64;
    let every = ((print_every_s * config.control_loop.rate_hz).round() as u64).max(1);
    println!(
        "digital twin (simulated): {} beads, {} Hz, {} time, field: {}",
        handle.beads().len(),
        config.control_loop.rate_hz,
        if virtual_time { "virtual" } else { "real" },
        handle.with_world(|w| w.field_model().describe())
    );
    println!("   t_s    x_um     y_um    vx_um_s  vy_um_s   I+x    I-x    I+y    I-y  (bead 0; currents in A)");
    // The demo: each coil in turn at 0.6 A for a quarter of the run, pulling bead 0 round a square.
    let demo = |t: f64| {
        let quarter = ((t / duration_s * 4.0).floor() as usize).min(3);
        let mut c = [0.0; 4];
        c[[0, 2, 1, 3][quarter]] = 0.6;
        Currents(c)
    };
    let result = (|| -> anyhow::Result<()> {
        for tick in 0..ticks {
            let t = tick as f64 / config.control_loop.rate_hz;
            coils.apply(&currents.unwrap_or_else(|| demo(t)))?;
            let frame = camera.next_frame()?;
            if tick % every == 0 || tick + 1 == ticks {
                let b = handle.beads()[0];
                let i = handle.actual_currents().0;
                println!(
                    "{:6.2} {:8.1} {:8.1} {:8.1} {:8.1}  {:5.2}  {:5.2}  {:5.2}  {:5.2}",
                    frame.timestamp_s, b.x_um, b.y_um, b.vx_um_s, b.vy_um_s, i[0], i[1], i[2], i[3]
                );
            }
        }
        Ok(())
    })();
    // Coils off on every exit path.
    coils.safe_off()?;
    result
}

/// What `microsteer coils` does after the handshake.
enum CoilsAction {
    Ping,
    Currents(Currents),
    Zero,
}

fn coils(
    config: &Config,
    port: Option<String>,
    baud: Option<u32>,
    action: CoilsAction,
    hold_s: f64,
) -> anyhow::Result<()> {
    use microsteer::rig::serial_coils::SerialCoils;
    let mut settings = config.serial.clone();
    if let Some(port) = port {
        settings.port = port;
    }
    if let Some(baud) = baud {
        settings.baud = baud;
    }
    if settings.port.trim().is_empty() {
        return Err(usage(
            "give --port PATH (e.g. /dev/ttyACM0), or set serial.port in the config",
        ));
    }
    settings.validate(true).map_err(|e| {
        let (key, message) = (e.key, e.message);
        let flag = match key.as_str() {
            "baud" => "--baud",
            "port" => "--port",
            _ => "",
        };
        usage(format!("serial.{key} {flag}: {message}"))
    })?;
    let limit = config.coils.max_current_a;
    if let CoilsAction::Currents(c) = &action {
        if let Some((coil, i)) = c.first_out_of_range(limit) {
            return Err(usage(format!(
                "current of coil {coil} is {i} A, beyond coils.max_current_a of ±{limit} A"
            )));
        }
    }
    if !(hold_s.is_finite() && (0.0..=600.0).contains(&hold_s)) {
        return Err(usage(format!(
            "--hold-s must be between 0 and 600 s, got {hold_s}"
        )));
    }
    let mut coils = SerialCoils::open(&settings, limit)?;
    let id = coils.identity().clone();
    println!(
        "{}: {} {} (protocol {}), limit {} A, DAC step {} A, watchdog {} ms",
        coils.device(),
        id.name,
        id.version,
        id.protocol,
        id.limit_a,
        id.step_a,
        id.watchdog_ms
    );
    match action {
        CoilsAction::Ping => {
            let t0 = std::time::Instant::now();
            let applied = coils.ping()?;
            println!(
                "ping: {:.1} ms round trip; applied {:?} A (+x, -x, +y, -y)",
                t0.elapsed().as_secs_f64() * 1e3,
                applied.0
            );
        }
        CoilsAction::Zero => {
            coils.safe_off()?;
            println!("zeroed: applied {:?} A", coils.applied().0);
        }
        CoilsAction::Currents(c) => {
            let held = (|| -> anyhow::Result<()> {
                coils.apply(&c)?;
                println!(
                    "applied {:?} A (+x, -x, +y, -y), as the firmware reports; holding {hold_s} s",
                    coils.applied().0
                );
                let until = std::time::Instant::now() + std::time::Duration::from_secs_f64(hold_s);
                let step = std::time::Duration::from_millis((settings.heartbeat_ms / 2).max(1));
                while let Some(left) = until.checked_duration_since(std::time::Instant::now()) {
                    std::thread::sleep(left.min(step));
                    // Unchanged currents: a heartbeat when one is due.
                    coils.apply(&c)?;
                }
                Ok(())
            })();
            // Coils off on every exit path (the firmware's watchdog is the backstop).
            let off = coils.safe_off();
            held?;
            off?;
            println!("zeroed");
        }
    }
    Ok(())
}

/// The arguments of `microsteer plan`.
struct PlanRequest {
    obstacles_file: PathBuf,
    from: [f64; 2],
    to: [f64; 2],
    grid: Option<(u32, u32)>,
    heuristic: Option<microsteer::planning::Heuristic>,
    smooth: Option<microsteer::planning::Smoothing>,
    repeat: Option<u32>,
    json: bool,
}

fn plan(config: &Config, req: &PlanRequest) -> anyhow::Result<()> {
    use microsteer::planning::{
        obstacle_limits, GridBounds, GridSpec, Obstacle, PathPlanner, PlanOptions,
    };
    let file = req.obstacles_file.display();
    let text = std::fs::read_to_string(&req.obstacles_file)
        .map_err(|e| usage(format!("cannot read {file}: {e}")))?;
    let obstacles: Vec<Obstacle> = serde_json::from_str(&text).map_err(|e| {
        usage(format!(
            "{file}: {e} (expected a list of {{\"x_um\", \"y_um\", \"radius_um\", \"boundary_um\"}})"
        ))
    })?;
    let (w, h) = req.grid.unwrap_or((
        config.planning.grid_width_cells,
        config.planning.grid_height_cells,
    ));
    let grid = GridSpec::new(GridBounds::camera_view(&config.camera), w, h)
        .map_err(|e| usage(format!("--grid: {e}")))?;
    let max_weight = config.planning.max_weight.clamp(1, 255) as u8;
    let mut planner = PathPlanner::new(
        grid,
        max_weight,
        obstacle_limits(&config.planning, &config.rig),
    );
    let options = PlanOptions {
        heuristic: req.heuristic.unwrap_or(config.planning.heuristic),
        smoothing: req.smooth.unwrap_or(config.planning.smoothing),
    };
    let (from, to) = (Vector2::from(req.from), Vector2::from(req.to));
    let run_once = |planner: &mut PathPlanner| -> anyhow::Result<microsteer::planning::Plan> {
        planner
            .set_obstacles(&obstacles, 0.0)
            .map_err(|e| usage(format!("{file}: {e}")))?;
        planner
            .plan(from, to, options)
            .map_err(|e| usage(e.to_string()))
    };
    let result = run_once(&mut planner)?;
    let median_ms = match req.repeat {
        None => None,
        Some(0) => return Err(usage("--repeat must be at least 1")),
        Some(n) => {
            let mut times: Vec<f64> = Vec::with_capacity(n as usize);
            for _ in 0..n {
                let t0 = std::time::Instant::now();
                std::hint::black_box(run_once(&mut planner)?);
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            times.sort_by(f64::total_cmp);
            Some(times[times.len() / 2])
        }
    };
    let path: Vec<[f64; 2]> = result.waypoints_um.iter().map(|p| [p.x, p.y]).collect();
    if req.json {
        let mut out = serde_json::json!({
            "path_um": path,
            "cost": result.cost,
            "expanded": result.expanded,
            "grid_cost": result.grid_cost,
            "start_moved": result.start_moved,
            "grid": [w, h],
            "heuristic": options.heuristic.name(),
            "smooth": options.smoothing.name(),
        });
        if let Some(ms) = median_ms {
            out["median_ms"] = serde_json::json!(ms);
        }
        println!("{out}");
    } else {
        let points: Vec<String> = path
            .iter()
            .map(|p| format!("[{:.1}, {:.1}]", p[0], p[1]))
            .collect();
        println!("path_um        [{}]", points.join(", "));
        println!("cost           {}", result.cost);
        println!("expanded       {}", result.expanded);
        println!(
            "grid           {w} x {h} cells, heuristic {}, smoothing {}{}",
            options.heuristic,
            options.smoothing,
            if result.start_moved {
                ", start moved out of an obstacle"
            } else {
                ""
            }
        );
        if let Some(ms) = median_ms {
            println!("median_ms      {ms:.4}");
        }
    }

    Ok(())
}

/// Open a video file or an image folder as a camera.
fn open_recording(config: &Config, path: &std::path::Path) -> anyhow::Result<Box<dyn Camera>> {
    if path.is_dir() {
        let folder = ImageFolderCamera::open(path, config.control_loop.rate_hz)
            .map_err(|e| usage(e.to_string()))?;
        Ok(Box::new(folder))
    } else if path.is_file() {
        let video = OpencvCamera::open(
            VideoSource::File(path.to_path_buf()),
            CaptureOptions::default(),
        )
        .map_err(|e| {
            usage(format!(
                "{e} (not a video file OpenCV can read, nor an image folder)"
            ))
        })?;
        Ok(Box::new(video))
    } else {
        Err(usage(format!(
            "{}: no such video file or image folder",
            path.display()
        )))
    }
}

/// Whether a camera error means a recording has simply ended.
fn recording_ended(error: &microsteer::rig::RigError) -> bool {
    matches!(error, microsteer::rig::RigError::Disconnected { reason, .. }
        if reason.starts_with("end of"))
}

fn track(
    config: &Config,
    path: &std::path::Path,
    mode: Option<TrackerMode>,
    all: bool,
    csv: &std::path::Path,
    start_px: Option<[f64; 2]>,
) -> anyhow::Result<()> {
    use std::io::Write;
    let (transform, source) = microsteer::config::calibration_file::load_transform(config)
        .map_err(|e| usage(e.to_string()))?;
    let mode = mode.unwrap_or(config.tracker.mode);
    let mut camera = open_recording(config, path)?;
    let file = std::fs::File::create(csv)
        .map_err(|e| usage(format!("cannot write {}: {e}", csv.display())))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(out, "frame,id,x_px,y_px,area_px,err_px")?;
    let mut tracker = Tracker::with_mode(&config.tracker, transform.um_per_px, mode);
    let mut multi = MultiTracker::new(&config.tracker, transform.um_per_px);
    let (mut frames, mut rows, mut lost) = (0u64, 0u64, 0u64);
    let mut tracking_s = 0.0;
    let started = std::time::Instant::now();
    loop {
        let frame = match camera.next_frame() {
            Ok(frame) => frame,
            Err(e) if recording_ended(&e) => break,
            Err(e) => return Err(anyhow::Error::new(e).context(format!("reading frame {frames}"))),
        };
        let t = std::time::Instant::now();
        if all {
            let tracks = multi.update(&frame)?;
            tracking_s += t.elapsed().as_secs_f64();
            for track in tracks.iter().filter(|t| t.misses == 0) {
                let d = &track.detection;
                writeln!(
                    out,
                    "{frames},{},{:.4},{:.4},{:.1},{:.4}",
                    track.id, d.x_px, d.y_px, d.area_px, d.err_px
                )?;
                rows += 1;
            }
        } else {
            let result = if frames == 0 {
                match start_px {
                    Some([x, y]) => {
                        tracker.start_at(x, y);
                        tracker.update(&frame, None)
                    }
                    None => tracker.acquire(&frame, None),
                }
            } else {
                tracker.update(&frame, None)
            };
            tracking_s += t.elapsed().as_secs_f64();
            match result {
                Ok(d) => {
                    writeln!(
                        out,
                        "{frames},0,{:.4},{:.4},{:.1},{:.4}",
                        d.x_px, d.y_px, d.area_px, d.err_px
                    )?;
                    rows += 1;
                }
                Err(_) => lost += 1,
            }
        }
        frames += 1;
    }
    out.flush()?;
    let total_s = started.elapsed().as_secs_f64();
    let calibration = match source {
        TransformSource::Calibrated(p) => format!("calibration {}", p.display()),
        TransformSource::Nominal => "nominal scale (no calibration file)".to_string(),
    };
    println!(
        "{frames} frames, {rows} detections{}, {mode:?} mode{}, {} um/px ({calibration})",
        if all {
            String::new()
        } else {
            format!(", {lost} frames lost")
        },
        if all { ", all particles" } else { "" },
        transform.um_per_px
    );
    println!(
        "{:.1} fps tracking ({:.3} ms per frame), {:.1} fps including decoding; wrote {}",
        frames as f64 / tracking_s.max(1e-9),
        tracking_s * 1e3 / (frames.max(1)) as f64,
        frames as f64 / total_s.max(1e-9),
        csv.display()
    );
    Ok(())
}

fn calibrate(
    config: &Config,
    image: &std::path::Path,
    centre_px: [f64; 2],
    right_px: [f64; 2],
    out: Option<PathBuf>,
) -> anyhow::Result<()> {
    let frame = microsteer::rig::image_file::read_image(&image.to_string_lossy())
        .map_err(|e| usage(e.to_string()))?;
    let calibration = marker_calibration::calibrate(
        &frame,
        Vector2::from(centre_px),
        Vector2::from(right_px),
        &config.calibration,
        &config.tracker,
        config.camera.nominal_um_per_px,
    )
    .map_err(|e| usage(e.to_string()))?;
    let path =
        out.unwrap_or_else(|| microsteer::config::calibration_file::calibration_path(config));
    microsteer::config::calibration_file::save(&path, &calibration)?;
    let t = calibration.transform;
    println!(
        "rig origin at ({:.3}, {:.3}) px, rotation {:.4} deg, scale {:.5} um/px, from {} dots (rms {:.3} px); wrote {}",
        t.origin_px[0],
        t.origin_px[1],
        t.rotation_rad.to_degrees(),
        t.um_per_px,
        calibration.dots_used,
        calibration.residual_rms_px,
        path.display()
    );
    Ok(())
}
