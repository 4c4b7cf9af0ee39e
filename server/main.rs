//! The `microsteer` command: the edge of the program. Parses the command line and runs one
//! subcommand (`cli/`, one file each). Bad input exits with status 2 and a message that names
//! what is wrong; other failures exit with status 1.

mod cli;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Image-based magnetic steering of microparticles, on the digital twin or a real rig.
#[derive(Parser)]
#[command(name = "microsteer", version, about)]
struct Cli {
    /// Configuration file (TOML); every key is documented in config/sim.toml. Default: the
    /// configuration built into the binary (`microsteer config --print-default` writes it).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Field, grad(B^2), force and terminal velocity of the configured bead at a point.
    Field(cli::field::FieldArgs),
    /// Currents for a force at a point: `--force-n FX,FY`, or `--direction-deg D --max` for the
    /// largest force in a direction.
    Allocate(cli::allocate::AllocateArgs),
    /// The largest speed the coils give a bead in every direction: at a point
    /// (`--x-um X --y-um Y`), or the whole map over the camera view (`--grid W,H --out map.json`).
    Authority(cli::authority::AuthorityArgs),
    /// Render one frame of the simulated camera to an image file.
    Render(cli::render::RenderArgs),
    /// Fit the Poly55 field model to field samples and write its coefficients as TOML.
    FitField(cli::fit_field::FitFieldArgs),
    /// Write field samples of the thick-solenoid model as CSV (the format fit-field reads).
    FieldSamples(cli::fit_field::FieldSamplesArgs),
    /// Identify the rig from the bead's own motion: `--field` fits per-coil gain, offset and
    /// tilt on the digital twin (simulated) and saves them to field_calibration.toml, which
    /// every later start applies (`--timing` is not built yet).
    Identify(cli::identify::IdentifyArgs),
    /// Plan a path around circular obstacles (A* on the camera view's grid, thesis Part II III).
    Plan(cli::plan::PlanArgs),
    /// Track beads in a video file or an image folder; write every detection as CSV
    /// (frame,id,x_px,y_px,area_px,err_px; pixel centre of (0, 0) at (0.5, 0.5)).
    Track(cli::track::TrackArgs),
    /// Calibrate the camera from an image of the marker plate and two clicks; saves the
    /// transform to calibration.file, which every later start loads.
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Start the control loop on the digital twin and serve the dashboard and the API.
    Serve(cli::serve::ServeArgs),
    /// Talk to the coil firmware on a serial port, to check the wiring before running the
    /// dashboard: shows its identity, then pings, applies currents for a while, or zeroes.
    Coils(cli::coils::CoilsArgs),
    /// Run the thesis's experiments on the twin (virtual time) with the thesis's controllers and
    /// the best one; write a markdown report, CSV samples and SVG plots.
    Reproduce(cli::reproduce::ReproduceArgs),
    /// Run the twin headless and print what the beads do.
    Simulate(cli::simulate::SimulateArgs),
    /// The configuration: `--print-default` writes the built-in default (config/sim.toml).
    Config(cli::config::ConfigArgs),
    /// Check the rig as configured (camera, coil firmware, calibration files, data directory,
    /// GPU) and print a table with a fix for each failure; exit status 2 when something needed
    /// is missing.
    Doctor(cli::doctor::DoctorArgs),
}

fn main() -> ExitCode {
    let Cli { config, command } = Cli::parse();
    if let Command::Serve(_) = command {
        // The server logs through tracing; one-shot commands print their results only.
        cli::serve::init_tracing();
    } else {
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
    let config = config.as_deref();
    let result = match command {
        Command::Field(args) => cli::field::run(args, config),
        Command::Allocate(args) => cli::allocate::run(args, config),
        Command::Authority(args) => cli::authority::run(args, config),
        Command::Render(args) => cli::render::run(args, config),
        Command::FitField(args) => cli::fit_field::run(args),
        Command::FieldSamples(args) => cli::fit_field::run_samples(args, config),
        Command::Identify(args) => cli::identify::run(args, config),
        Command::Plan(args) => cli::plan::run(args, config),
        Command::Track(args) => cli::track::run(args, config),
        Command::Calibrate(args) => cli::calibrate::run(args, config),
        Command::Serve(args) => cli::serve::run(args, config),
        Command::Coils(args) => cli::coils::run(args, config),
        Command::Reproduce(args) => cli::reproduce::run(args, config),
        Command::Simulate(args) => cli::simulate::run(args, config),
        Command::Config(args) => cli::config::run(args),
        Command::Doctor(args) => cli::doctor::run(args, config),
    };
    // What the server queued for stderr (see cli::log_writer) is written before the exit.
    cli::log_writer::drain(std::time::Duration::from_millis(500));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<cli::UsageError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
