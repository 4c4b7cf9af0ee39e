//! `microsteer coils`: talk to the coil firmware on a serial port (identity, then a ping, held
//! currents, or zero) to check the wiring before running the dashboard.

use std::path::Path;
use std::time::{Duration, Instant};

use microsteer::physics::Currents;
use microsteer::rig::serial_coils::SerialCoils;
use microsteer::rig::CoilDriver;

use super::{check_currents, load_config, usage};

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("action").required(true).args(["ping", "currents", "zero"])))]
pub struct CoilsArgs {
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
    #[arg(long, allow_hyphen_values = true)]
    currents: Option<Currents>,
    /// Zero all four coils.
    #[arg(long)]
    zero: bool,
    /// How long --currents holds the currents before zeroing them [s].
    #[arg(long, allow_hyphen_values = true, default_value_t = 2.0)]
    hold_s: f64,
}

pub fn run(args: CoilsArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let mut settings = config.serial.clone();
    if let Some(port) = args.port {
        settings.port = port;
    }
    if let Some(baud) = args.baud {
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
    if let Some(c) = &args.currents {
        check_currents(&config, c)?;
    }
    let hold_s = args.hold_s;
    if !(hold_s.is_finite() && (0.0..=600.0).contains(&hold_s)) {
        return Err(usage(format!(
            "--hold-s must be between 0 and 600 s, got {hold_s}"
        )));
    }
    let mut coils = SerialCoils::open(&settings, config.coils.max_current_a)?;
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
    match (args.currents, args.zero) {
        (Some(c), _) => {
            let held = (|| -> anyhow::Result<()> {
                coils.apply(&c)?;
                println!(
                    "applied {:?} A (+x, -x, +y, -y), as the firmware reports; holding {hold_s} s",
                    coils.applied().0
                );
                let until = Instant::now() + Duration::from_secs_f64(hold_s);
                let step = Duration::from_millis((settings.heartbeat_ms / 2).max(1));
                while let Some(left) = until.checked_duration_since(Instant::now()) {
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
        (None, true) => {
            coils.safe_off()?;
            println!("zeroed: applied {:?} A", coils.applied().0);
        }
        (None, false) => {
            let t0 = Instant::now();
            let applied = coils.ping()?;
            println!(
                "ping: {:.1} ms round trip; applied {:?} A (+x, -x, +y, -y)",
                t0.elapsed().as_secs_f64() * 1e3,
                applied.0
            );
        }
    }
    Ok(())
}
