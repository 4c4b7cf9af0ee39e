//! `microsteer allocate`: the currents for a force at a point, or the largest force in a
//! direction, from one of the allocators.

use std::path::Path;

use microsteer::control::{AllocatorKind, ForceMap};
use nalgebra::Vector2;

use super::{check_point, load_config, parse, usage};

#[derive(clap::Args)]
pub struct AllocateArgs {
    /// x of the point in the rig frame [um].
    #[arg(long, allow_hyphen_values = true)]
    x_um: f64,
    /// y of the point in the rig frame [um].
    #[arg(long, allow_hyphen_values = true)]
    y_um: f64,
    /// Requested force [N] as FX,FY.
    #[arg(long, allow_hyphen_values = true, value_parser = parse::force, conflicts_with_all = ["direction_deg", "max"])]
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
}

enum Request {
    Force(Vector2<f64>),
    /// Direction [deg].
    Largest(f64),
}

pub fn run(args: AllocateArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let request = match (args.force_n, args.direction_deg, args.max) {
        (Some(f), None, false) => Request::Force(f),
        (None, Some(d), true) if d.is_finite() => Request::Largest(d),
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
    let (x_um, y_um) = (args.x_um, args.y_um);
    check_point(&config, x_um, y_um)?;
    let model = microsteer::config::force_model(&config).map_err(|e| usage(e.to_string()))?;
    let map = ForceMap::at(&model, Vector2::new(x_um, y_um), config.coils.max_current_a);
    let mut allocator = args.allocator.build();
    let a = match request {
        Request::Force(f) => allocator.allocate(&map, f),
        Request::Largest(deg) => {
            let (s, c) = deg.to_radians().sin_cos();
            allocator.max_force(&map, Vector2::new(c, s))
        }
    };
    let velocity = map.velocity_um_s(a.force_n);
    if args.json {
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
        return Ok(());
    }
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
    Ok(())
}
