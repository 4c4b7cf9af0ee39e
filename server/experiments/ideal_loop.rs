//! A closed loop on the twin's world with perfect measurement: the controller sees the true
//! position and the true water drift. For testing and tuning controllers apart from the vision
//! pipeline; results are simulated and labelled "ideal measurement".

use nalgebra::Vector2;

use super::metrics::Sample;
use crate::config::Config;
use crate::control::{Allocator, BeadState, Controller, Goal, Mode, Steering, SteeringInput};
use crate::physics::FieldModelError;
use crate::planning::{CombinedPlanner, GridBounds, PlanError};
use crate::rig::sim::SimWorld;

/// Run `controller` with `allocator` at `rate_hz` for `duration_s` from `start_um`, through the
/// loop's own [`Steering::step`] in hold/follow mode (the controller's goal decides which).
pub fn run_ideal(
    config: &Config,
    controller: Box<dyn Controller>,
    allocator: Box<dyn Allocator>,
    rate_hz: f64,
    duration_s: f64,
    start_um: Vector2<f64>,
) -> Result<Vec<Sample>, IdealLoopError> {
    let model = crate::config::force_model(config)?;
    let fov = (Vector2::new(-1.2e-3, -0.9e-3), Vector2::new(1.2e-3, 0.9e-3));
    let bounds = GridBounds {
        x_min_um: fov.0.x * 1e6,
        y_min_um: fov.0.y * 1e6,
        x_max_um: fov.1.x * 1e6,
        y_max_um: fov.1.y * 1e6,
    };
    let mut world = SimWorld::new(config, model.field.clone(), fov);
    world.place_bead(0, start_um * 1e-6);
    let mode = match controller.goal() {
        Goal::Follow { .. } => Mode::Follow,
        _ => Mode::Hold,
    };
    let planner = CombinedPlanner::new(&config.planning, &config.rig, bounds)?;
    let mut steering = Steering::new(
        model,
        config.coils.max_current_a,
        controller,
        allocator,
        planner,
    );
    let dt = 1.0 / rate_hz;
    let ticks = (duration_s * rate_hz).round() as usize;
    let mut samples = Vec::with_capacity(ticks);
    for k in 0..ticks {
        let bead = &world.beads()[0];
        let p = bead.position_m * 1e6;
        let step = steering.step(SteeringInput {
            bead: Some(BeadState {
                position_um: p,
                velocity_um_s: bead.velocity_m_s * 1e6,
                drift_um_s: world.drift_velocity() * 1e6,
            }),
            mode,
            enabled: true,
            obstacles: &[],
            time_s: k as f64 * dt,
            dt_s: dt,
        });
        let (out, a) = (step.output, step.allocation);
        world.command(a.currents);
        let sp = out.setpoint_um.unwrap_or(Vector2::repeat(f64::NAN));
        let medium = world.steered_medium();
        samples.push(Sample {
            t_s: k as f64 * dt,
            x_um: p.x,
            y_um: p.y,
            true_x_um: p.x,
            true_y_um: p.y,
            setpoint_x_um: sp.x,
            setpoint_y_um: sp.y,
            cross_track_um: out.cross_track_um.unwrap_or(f64::NAN),
            segment: out.segment.map_or(-1, |s| s as i64),
            request_fx_n: a.requested_n.x,
            request_fy_n: a.requested_n.y,
            force_x_n: a.force_n.x,
            force_y_n: a.force_n.y,
            i_px_a: a.currents.0[0],
            i_mx_a: a.currents.0[1],
            i_py_a: a.currents.0[2],
            i_my_a: a.currents.0[3],
            lost: false,
            water_x_um_s: medium.water_m_s.x * 1e6,
            water_y_um_s: medium.water_m_s.y * 1e6,
            drag_ratio: medium.drag_ratio,
        });
        world.step(dt);
    }
    Ok(samples)
}

#[derive(Debug, thiserror::Error)]
pub enum IdealLoopError {
    #[error(transparent)]
    Field(#[from] FieldModelError),
    #[error("planning: {0}")]
    Planning(#[from] PlanError),
}
