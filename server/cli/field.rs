//! `microsteer field`: field, grad(B^2), force and terminal velocity at a point: a
//! [`FieldQuery`] checked and answered as `GET /api/v1/field` checks and answers it (the same
//! [`microsteer::physics::FieldReport`]).

use std::path::Path;

use microsteer::physics::{Currents, FieldQuery};

use super::{load_config, usage};

#[derive(clap::Args)]
pub struct FieldArgs {
    /// x of the point in the rig frame [um].
    #[arg(long, allow_hyphen_values = true)]
    x_um: f64,
    /// y of the point in the rig frame [um].
    #[arg(long, allow_hyphen_values = true)]
    y_um: f64,
    /// Four coil currents [A] in the order +x,-x,+y,-y.
    #[arg(long, allow_hyphen_values = true)]
    currents: Currents,
    /// Bead diameter [um] (default: particle.diameter_um of the config).
    #[arg(long, allow_hyphen_values = true)]
    diameter_um: Option<f64>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: FieldArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let FieldArgs {
        x_um,
        y_um,
        currents,
        diameter_um,
        json,
    } = args;
    let limits = microsteer::config::field_query_limits(&config);
    let query = FieldQuery::new(x_um, y_um, currents, diameter_um, &limits)
        .map_err(|e| usage(e.to_string()))?;
    let model = microsteer::config::force_model(&config).map_err(|e| usage(e.to_string()))?;
    let r = query.report(model.field.as_ref(), &config.particle, &config.water);
    let d_um = query.diameter_um;
    if json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let norm = |v: [f64; 2]| nalgebra::Vector2::from(v).norm();
    println!("point          ({x_um}, {y_um}) um, bead {d_um} um");
    println!("currents       {:?} A (+x, -x, +y, -y)", currents.0);
    println!(
        "B              [{:.4}, {:.4}] mT  (|B| {:.4} mT)",
        r.b_mt[0],
        r.b_mt[1],
        norm(r.b_mt)
    );
    println!(
        "grad(B^2)      [{:.4}, {:.4}] mT^2/mm",
        r.grad_b2_mt2_per_mm[0], r.grad_b2_mt2_per_mm[1]
    );
    println!(
        "force          [{:.4e}, {:.4e}] N",
        r.force_n[0], r.force_n[1]
    );
    println!(
        "velocity       [{:.2}, {:.2}] um/s  (|v| {:.2} um/s)",
        r.velocity_um_s[0],
        r.velocity_um_s[1],
        norm(r.velocity_um_s)
    );
    println!("model          {}", r.model);
    Ok(())
}
