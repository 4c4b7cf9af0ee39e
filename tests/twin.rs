//! The digital twin's world: current lag, inertia, stable integration at any tick length,
//! walls, contacts and dipole chaining, disturbances, faults and determinism. All results here
//! are simulated.

use microsteer::config::Config;
use microsteer::physics::{CoilId, Currents};
use microsteer::rig::sim::{SimFaults, SimRig, SimWorld};
use microsteer::rig::{Camera, CoilDriver, RigError, RigErrorKind, VirtualClock};
use nalgebra::Vector2;

/// One bead, no drift, no Brownian motion.
fn quiet() -> Config {
    let mut c = Config::default();
    c.sim.extra_particles = 0;
    c.sim.disturbances.drift_sigma_um_s = 0.0;
    c.sim.disturbances.brownian = false;
    c
}

fn world(c: &Config) -> SimWorld {
    let fov = (Vector2::new(-1.2e-3, -0.9e-3), Vector2::new(1.2e-3, 0.9e-3));
    SimWorld::new(c, microsteer::config::field_model(c).unwrap(), fov)
}

fn plus_x(i_a: f64) -> Currents {
    Currents([i_a, 0.0, 0.0, 0.0])
}

#[test]
fn coil_current_follows_the_l_over_r_lag() {
    let c = quiet();
    let tau = c.coils.time_constant_s();
    let mut w = world(&c);
    w.command(plus_x(0.5));
    w.step(tau);
    let i = w.actual_currents().get(CoilId::PlusX);
    let expected = 0.5 * (1.0 - (-1.0f64).exp());
    assert!(
        (i - expected).abs() < 1e-9,
        "after one L/R: {i} A, expected {expected}"
    );
    w.step(9.0 * tau);
    assert!((w.actual_currents().get(CoilId::PlusX) - 0.5).abs() < 0.5 * 1e-4);
    // Switching off decays the same way.
    w.command(Currents::ZERO);
    w.step(tau);
    let i = w.actual_currents().get(CoilId::PlusX);
    assert!((i - 0.5 * (-1.0f64).exp()).abs() < 1e-4, "{i}");
}

#[test]
fn amplifier_saturates_and_the_driver_refuses_out_of_range_commands() {
    let c = quiet();
    let mut w = world(&c);
    w.command(plus_x(1.5));
    w.step(0.05);
    assert!((w.actual_currents().get(CoilId::PlusX) - 0.8).abs() < 1e-9);

    let rig = SimRig::new(&c).unwrap();
    let mut coils = rig.coils();
    coils.apply(&Currents([0.0, 0.3, 0.0, 0.0])).unwrap();
    let err = coils.apply(&Currents([0.0, 0.0, -0.81, 0.0])).unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Limit);
    assert!(
        err.to_string().contains("+y") && err.to_string().contains("-0.81"),
        "{err}"
    );
    let err = coils
        .apply(&Currents([f64::NAN, 0.0, 0.0, 0.0]))
        .unwrap_err();
    assert_eq!(err.kind(), RigErrorKind::Limit);
    // The refused commands changed nothing.
    let commanded = rig.handle().with_world(|w| w.commanded_currents());
    assert_eq!(commanded, Currents([0.0, 0.3, 0.0, 0.0]));
}

#[test]
fn bead_reaches_terminal_velocity_within_a_few_ms() {
    let c = quiet();
    let mut w = world(&c);
    w.command(plus_x(0.8));
    w.step(0.03); // currents settle (14 L/R)
    w.place_bead(0, Vector2::zeros());
    let terminal_um_s = 191.5;
    w.step(1e-3);
    let v1 = w.beads()[0].velocity_m_s.x * 1e6;
    w.step(4e-3);
    let v5 = w.beads()[0].velocity_m_s.x * 1e6;
    // Inertia is modelled (tau = m_eff / c = 1.06 ms), and overdamped: terminal within ~5 ms.
    assert!(
        v1 > 0.5 * terminal_um_s && v1 < 0.7 * terminal_um_s,
        "after 1 ms: {v1} um/s"
    );
    assert!(
        (v5 / terminal_um_s - 1.0).abs() < 0.015,
        "after 5 ms: {v5} um/s"
    );
}

#[test]
fn one_coil_moves_the_bead_at_the_predicted_speed() {
    let c = quiet();
    let mut w = world(&c);
    w.command(plus_x(0.8));
    w.step(0.03);
    w.place_bead(0, Vector2::new(-50e-6, 0.0));
    w.step(0.01);
    let x0 = w.beads()[0].position_m.x;
    w.step(0.5);
    let speed = (w.beads()[0].position_m.x - x0) / 0.5 * 1e6;
    // 191 um/s at the centre (PHYSICS.md), rising slightly towards the coil.
    assert!((speed - 191.5).abs() < 4.0, "{speed} um/s");
}

#[test]
fn integration_is_stable_and_consistent_at_any_tick_length() {
    let mut c = quiet();
    let run = |c: &Config, dt: f64| {
        let mut w = world(c);
        w.place_bead(0, Vector2::new(-400e-6, 300e-6));
        w.command(Currents([0.7, 0.0, -0.5, 0.2]));
        let steps = (2.0 / dt).round() as usize;
        for k in 0..steps {
            if k == steps / 2 {
                w.command(Currents([0.0, 0.6, 0.0, 0.4]));
            }
            w.step(dt);
        }
        w.beads()[0].position_m
    };
    let fine = run(&c, 1e-3);
    let coarse = run(&c, 0.1);
    assert!(fine.iter().all(|v| v.is_finite()));
    assert!(
        (fine - coarse).norm() < 0.2e-6,
        "{:?} vs {:?}",
        fine * 1e6,
        coarse * 1e6
    );
    // Even a sub-step of a whole tick (10 Hz, as the thesis ran) stays stable and close: the
    // only error left is the coil lag resolved at tick length.
    c.sim.max_substep_s = 0.1;
    let single = run(&c, 0.1);
    assert!(single.iter().all(|v| v.is_finite()));
    assert!(
        (fine - single).norm() < 3e-6,
        "{:?} vs {:?}",
        fine * 1e6,
        single * 1e6
    );
}

#[test]
fn walls_stop_the_bead() {
    let c = quiet();
    let mut w = world(&c);
    w.place_bead(0, Vector2::new(4.8e-3, 0.0));
    w.command(plus_x(0.8));
    w.step(5.0);
    let b = &w.beads()[0];
    let limit = 5e-3 - 50e-6;
    assert!((b.position_m.x - limit).abs() < 1e-12, "{}", b.position_m.x);
    assert_eq!(b.velocity_m_s.x, 0.0);
}

#[test]
fn induced_dipoles_chain_in_line_and_repel_side_by_side() {
    let mut c = quiet();
    c.sim.extra_particles = 1;
    c.sim.extra_diameter_min_um = 100.0;
    c.sim.extra_diameter_max_um = 100.0;
    let separation_after = |dir: Vector2<f64>| {
        let mut w = world(&c);
        w.place_bead(0, -dir * 90e-6);
        w.place_bead(1, dir * 90e-6);
        // +x and -x with opposite signs: their fields add at the centre (6.7 mT along -x) and
        // their gradients cancel, so only the dipoles' own forces act.
        w.command(Currents([0.8, -0.8, 0.0, 0.0]));
        w.step(1.0);
        (w.beads()[1].position_m - w.beads()[0].position_m).norm()
    };
    let in_line = separation_after(Vector2::new(1.0, 0.0));
    let side_by_side = separation_after(Vector2::new(0.0, 1.0));
    // In line they snap into contact (and contacts keep them from overlapping)...
    assert!(
        (in_line - 100e-6).abs() < 0.5e-6,
        "in line: {} um",
        in_line * 1e6
    );
    // ...side by side they push apart.
    assert!(
        side_by_side > 185e-6,
        "side by side: {} um",
        side_by_side * 1e6
    );
}

/// Found by the harder twin: a steered bead chained to a smaller one ran away from the
/// target at ~100 um/s with the coils pulling it back. Internal forces (the dipoles' own,
/// contacts) must not move a pair's centre of drag.
#[test]
fn a_chained_pair_of_unequal_beads_does_not_propel_itself() {
    let mut c = quiet();
    c.sim.extra_particles = 1;
    c.sim.extra_diameter_min_um = 70.0;
    c.sim.extra_diameter_max_um = 70.0;
    for dir in [Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)] {
        let mut w = world(&c);
        w.place_bead(0, -dir * 50e-6);
        w.place_bead(1, dir * 40e-6);
        // The field's gradient cancels at the centre (see above), along x or along y.
        w.command(if dir.x != 0.0 {
            Currents([0.8, -0.8, 0.0, 0.0])
        } else {
            Currents([0.0, 0.0, 0.8, -0.8])
        });
        let centre = |w: &SimWorld| {
            let (a, b) = (&w.beads()[0], &w.beads()[1]);
            let (ca, cb) = (a.model.drag_n_s_per_m, b.model.drag_n_s_per_m);
            (a.position_m * ca + b.position_m * cb) / (ca + cb)
        };
        let before = centre(&w);
        w.step(1.0);
        let gap = (w.beads()[1].position_m - w.beads()[0].position_m).norm();
        assert!((gap - 85e-6).abs() < 1e-6, "chained: gap {} um", gap * 1e6);
        let moved = (centre(&w) - before).norm();
        assert!(
            moved < 5e-6,
            "the pair's centre of drag moved {} um in 1 s along {dir:?}",
            moved * 1e6
        );
    }
}

#[test]
fn without_force_the_bead_moves_with_the_water() {
    let mut c = quiet();
    c.sim.disturbances.drift_sigma_um_s = 15.0;
    let mut w = world(&c);
    let mut travelled = 0.0;
    for _ in 0..100 {
        let before = w.beads()[0].position_m;
        w.step(0.02);
        travelled += (w.beads()[0].position_m - before).norm();
        let lag = (w.beads()[0].velocity_m_s - w.drift_velocity()).norm();
        // The bead follows the water within its 1 ms velocity time constant; what is left is
        // the drift's own change over the last sub-step (~0.3 um/s of its 15 um/s).
        assert!(lag < 1.5e-6, "bead lags the water by {} um/s", lag * 1e6);
    }
    assert!(
        travelled > 1e-6,
        "drift moved the bead {} um in 2 s",
        travelled * 1e6
    );
}

#[test]
fn brownian_motion_diffuses_at_the_stokes_einstein_rate() {
    let mut c = quiet();
    c.sim.disturbances.brownian = true;
    let mut w = world(&c);
    let d = w.beads()[0].model.diffusion_m2_per_s();
    let (windows, lag_s) = (400, 0.25);
    let mut msd = 0.0;
    for _ in 0..windows {
        let before = w.beads()[0].position_m;
        w.step(lag_s);
        msd += (w.beads()[0].position_m - before).norm_squared();
    }
    let ratio = msd / windows as f64 / (4.0 * d * lag_s);
    assert!((ratio - 1.0).abs() < 0.2, "MSD / 4 D t = {ratio}");
}

#[test]
fn same_seed_same_run_bit_for_bit() {
    let c = Config::default(); // all disturbances on, five beads
    let run = |c: &Config| {
        let rig = SimRig::new(c).unwrap();
        let mut camera = rig.camera(Box::new(VirtualClock::new()));
        let mut coils = rig.coils();
        let mut frames = Vec::new();
        for k in 0..30 {
            let i = 0.02 * k as f64;
            coils.apply(&Currents([i, 0.0, 0.3, 0.6 - i])).unwrap();
            frames.push(camera.next_frame().unwrap());
        }
        let beads: Vec<(u64, u64)> = rig
            .handle()
            .beads()
            .iter()
            .map(|b| (b.x_um.to_bits(), b.y_um.to_bits()))
            .collect();
        (frames, beads)
    };
    let (frames_a, beads_a) = run(&c);
    let (frames_b, beads_b) = run(&c);
    assert_eq!(beads_a, beads_b);
    assert!(frames_a == frames_b, "frames differ between identical runs");
    let mut other = c.clone();
    other.sim.seed = 2;
    let (frames_c, beads_c) = run(&other);
    assert_ne!(beads_a, beads_c);
    assert!(frames_a.last() != frames_c.last());
}

#[test]
fn camera_delivers_numbered_frames_on_the_loop_period() {
    let c = quiet();
    let rig = SimRig::new(&c).unwrap();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    for k in 0..5u64 {
        let f = camera.next_frame().unwrap();
        assert_eq!(f.seq, k);
        assert_eq!((f.width, f.height), (1024, 768));
        let expected = (k + 1) as f64 / c.control_loop.rate_hz;
        assert!((f.timestamp_s - expected).abs() < 1e-12);
        assert!((rig.handle().time_s() - expected).abs() < 1e-12);
    }
}

#[test]
fn injected_faults_reach_the_loop_and_safe_off_still_zeroes() {
    let c = quiet();
    let rig = SimRig::new(&c).unwrap();
    let handle = rig.handle();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let mut coils = rig.coils();
    coils.apply(&plus_x(0.5)).unwrap();
    handle.set_faults(SimFaults {
        camera: Some(RigError::Timeout {
            device: "sim camera".into(),
            waited_ms: 100,
        }),
        coils: Some(RigError::Disconnected {
            device: "sim coils".into(),
            reason: "cable pulled".into(),
        }),
        ..Default::default()
    });
    assert_eq!(
        camera.next_frame().unwrap_err().kind(),
        RigErrorKind::Timeout
    );
    assert_eq!(
        coils.apply(&plus_x(0.2)).unwrap_err().kind(),
        RigErrorKind::Disconnected
    );
    coils.safe_off().unwrap();
    assert_eq!(
        handle.with_world(|w| w.commanded_currents()),
        Currents::ZERO
    );
    handle.set_faults(SimFaults::default());
    assert!(camera.next_frame().is_ok());
}

/// Issue 15, harder twin: a command acts `sim.timing`'s delay after it is sent, and the safe
/// stop acts at once.
#[test]
fn commands_act_after_the_actuation_delay_and_safe_off_at_once() {
    let mut c = quiet();
    c.control_loop.rate_hz = 100.0;
    c.sim.timing.actuation_delay_frames = 1.0;
    c.sim.timing.processing_delay_s = 0.005;
    let mut w = world(&c);
    w.command(plus_x(0.5));
    w.step(0.0149);
    assert_eq!(w.actual_currents().get(CoilId::PlusX), 0.0, "acted early");
    w.step(0.0102);
    assert!(w.actual_currents().get(CoilId::PlusX) > 0.0, "never acted");
    w.command(plus_x(0.2));
    w.command_off_now();
    w.step(0.03);
    assert_eq!(w.commanded_currents(), Currents::ZERO);
}

/// Issue 15, harder twin: the plant's bead and field differ from the controller's model by
/// `[sim.plant]`: with alpha -15 % and the field -5 % one coil moves the bead about
/// 0.85 * 0.95^2 = 0.77 as fast as the model predicts.
#[test]
fn the_plant_differs_from_the_model_by_the_configured_errors() {
    let mut c = quiet();
    c.sim.plant.alpha_error = -0.15;
    c.sim.plant.field_scale_error = -0.05;
    c.sim.plant.diameter_error = 0.05;
    let (plant, field) = microsteer::config::plant(&c).unwrap();
    assert!((plant.particle.diameter_um - 105.0).abs() < 1e-9);
    let fov = (Vector2::new(-1.2e-3, -0.9e-3), Vector2::new(1.2e-3, 0.9e-3));
    let speed = |config: &Config, field| {
        let mut w = SimWorld::new(config, field, fov);
        w.place_bead(0, Vector2::zeros());
        w.command(plus_x(0.8));
        w.step(0.05);
        let x0 = w.beads()[0].position_m.x;
        w.step(0.1);
        (w.beads()[0].position_m.x - x0) / 0.1
    };
    let mut no_diameter = c.clone();
    no_diameter.sim.plant.diameter_error = 0.0;
    let (p2, f2) = microsteer::config::plant(&no_diameter).unwrap();
    let ratio = speed(&p2, f2) / speed(&c, microsteer::config::field_model(&c).unwrap());
    assert!((ratio - 0.85 * 0.95 * 0.95).abs() < 0.01, "{ratio}");
    // The bigger bead is faster (force ~ d^3, drag ~ d), so the errors partly cancel.
    assert!(speed(&plant, field) > speed(&p2, microsteer::config::plant(&no_diameter).unwrap().1));
}
