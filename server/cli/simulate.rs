//! `microsteer simulate`: run the twin headless (held currents, or the demo) and print what
//! bead 0 does.

use std::path::Path;

use microsteer::physics::Currents;
use microsteer::rig::sim::SimRig;
use microsteer::rig::{Camera, Clock, CoilDriver, VirtualClock, WallClock};

use super::{check_currents, load_config, usage};

#[derive(clap::Args)]
pub struct SimulateArgs {
    /// How long to run [s of simulated time].
    #[arg(long, allow_hyphen_values = true, default_value_t = 8.0)]
    duration_s: f64,
    /// Run as fast as possible instead of in real time.
    #[arg(long = "virtual")]
    virtual_time: bool,
    /// Hold these currents [A] (+x,-x,+y,-y) instead of the demo (each coil in turn).
    #[arg(long, allow_hyphen_values = true)]
    currents: Option<Currents>,
    /// Seconds between printed lines.
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.5)]
    print_every_s: f64,
}

pub fn run(args: SimulateArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let SimulateArgs {
        duration_s,
        virtual_time,
        currents,
        print_every_s,
    } = args;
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
    if let Some(c) = &currents {
        check_currents(&config, c)?;
    }
    let rig = SimRig::new(&config).map_err(|e| usage(e.to_string()))?;
    let handle = rig.handle();
    let clock: Box<dyn Clock> = if virtual_time {
        Box::new(VirtualClock::new())
    } else {
        Box::new(WallClock::new())
    };
    let mut camera = rig.camera(clock);
    let mut coils = rig.coils();
    let rate_hz = config.control_loop.rate_hz;
    let ticks = (duration_s * rate_hz).round() as u64;
    let every = ((print_every_s * rate_hz).round() as u64).max(1);
    println!(
        "digital twin (simulated): {} beads, {} Hz, {} time, field: {}",
        handle.beads().len(),
        rate_hz,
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
            let t = tick as f64 / rate_hz;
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
