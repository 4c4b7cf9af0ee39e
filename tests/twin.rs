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

// ---- issue 25: a twin that does not tell the controller the truth ---------------------------

/// A small image, for tests of the camera's timing that need many frames.
fn small_camera(mut c: Config) -> Config {
    c.camera.width_px = 160;
    c.camera.height_px = 120;
    c
}

/// The force factor is applied over the model exactly (the coil force is linear in alpha below
/// saturation), on every bead, in both directions.
#[test]
fn the_force_factor_scales_the_plants_force_over_the_models() {
    use microsteer::physics::{superpose, BeadModel};
    for factor in [0.6, 1.4] {
        let mut c = quiet();
        c.sim.plant.force_factor = factor;
        let (plant, field) = microsteer::config::plant(&c).unwrap();
        let model_field = microsteer::config::field_model(&c).unwrap();
        let p = Vector2::new(2e-4, -3e-4);
        let currents = Currents([0.5, 0.0, -0.3, 0.2]);
        let force = |config: &Config, field: &dyn microsteer::physics::FieldModel, d_um| {
            let bead = BeadModel::new(&config.particle, &config.water, d_um);
            bead.magnetic_force(&superpose(&field.coil_fields(p), &currents))
        };
        for d_um in [100.0, 70.0] {
            let ratio = force(&plant, field.as_ref(), d_um).norm()
                / force(&c, model_field.as_ref(), d_um).norm();
            assert!((ratio - factor).abs() < 1e-12, "{factor}: {ratio}");
        }
    }
}

/// PHYSICS.md: per-coil gains of 3 % alone give force-direction errors of median 1.4 deg and
/// p95 4.5 deg over the view; with tilts (1.5 deg) and offsets (0.5 mm) p95 about 5.7 deg, and
/// |F| 0.88-1.15 of the model. Checked here by taking the model's largest-force currents (the
/// patterns a bead at full speed is driven with) in each of 24 directions at 35 points over the
/// view and evaluating them on the seeded plant (the mismatch's own field), over 25 seeds, each
/// statistic within 25 % of PHYSICS.md's. (Measured: 1.2 and 3.6 deg; 5.3 deg and 0.89-1.14.
/// Least-current currents for a small force, mostly one or two coils, give about half.)
#[test]
fn per_coil_gains_and_tilts_give_the_force_direction_errors_physics_md_quotes() {
    use microsteer::control::{Allocator, ForceMap, OptimalAllocator};
    use microsteer::physics::ForceModel;
    let stats = |gain: f64, tilt_deg: f64, offset_um: f64, seeds: u64| {
        let (mut angles, mut ratios) = (Vec::new(), Vec::new());
        for seed in 1..=seeds {
            let mut c = quiet();
            c.sim.seed = seed;
            c.sim.plant.coil_gain_sigma = gain;
            c.sim.plant.coil_tilt_sigma_deg = tilt_deg;
            c.sim.plant.coil_offset_sigma_um = offset_um;
            let model = microsteer::config::force_model(&c).unwrap();
            let (plant, field) = microsteer::config::plant(&c).unwrap();
            let truth = ForceModel::new(field, &plant.particle, &plant.water);
            let mut allocator = OptimalAllocator::default();
            for ix in -3..=3 {
                for iy in -2..=2 {
                    let p_um = Vector2::new(ix as f64 * 350.0, iy as f64 * 380.0);
                    let map = ForceMap::at(&model, p_um, c.coils.max_current_a);
                    let real = ForceMap::at(&truth, p_um, c.coils.max_current_a);
                    for k in 0..24 {
                        let a = k as f64 * std::f64::consts::TAU / 24.0;
                        let best = allocator.max_force(&map, Vector2::new(a.cos(), a.sin()));
                        let (want, got) = (best.force_n, real.force(&best.currents));
                        angles.push(got.angle(&want).to_degrees());
                        ratios.push(got.norm() / want.norm());
                    }
                }
            }
        }
        angles.sort_by(f64::total_cmp);
        ratios.sort_by(f64::total_cmp);
        let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        (
            q(&angles, 0.5),
            q(&angles, 0.95),
            q(&ratios, 0.025),
            q(&ratios, 0.975),
        )
    };
    let (median, p95, _, _) = stats(0.03, 0.0, 0.0, 25);
    assert!(
        (median - 1.4).abs() < 0.4,
        "gains alone: median {median} deg"
    );
    assert!((p95 - 4.5).abs() < 1.2, "gains alone: p95 {p95} deg");
    let (_, p95, low, high) = stats(0.03, 1.5, 500.0 / std::f64::consts::SQRT_2, 25);
    assert!(
        (p95 - 5.7).abs() < 1.5,
        "gains, tilts, offsets: p95 {p95} deg"
    );
    assert!(
        low > 0.8 && low < 0.95 && high > 1.07 && high < 1.25,
        "|F| {low} to {high}"
    );
    // Without any spread, the plant is the model.
    let (_, p95, low, high) = stats(0.0, 0.0, 0.0, 2);
    assert!(p95 < 1e-5 && (low - 1.0).abs() < 1e-9 && (high - 1.0).abs() < 1e-9);
}

/// The seeded draws have the spread they are set to, both signs, and the same standard draws
/// at any spread (so a scenario scales one plant rather than drawing another).
#[test]
fn the_plants_seeded_draws_have_their_spread() {
    let mut c = quiet();
    c.sim.plant.coil_gain_sigma = 0.03;
    c.sim.plant.coil_tilt_sigma_deg = 1.5;
    c.sim.plant.coil_offset_sigma_um = 400.0;
    c.sim.plant.diameter_sigma = 0.05;
    let (mut gains, mut tilts, mut offsets, mut diameters) = (vec![], vec![], vec![], vec![]);
    for seed in 0..500u64 {
        c.sim.seed = seed;
        let d = microsteer::config::plant_draws(&c);
        gains.extend(d.gains.map(|g| g - 1.0));
        tilts.extend(d.tilts_rad.map(f64::to_degrees));
        offsets.extend(d.offsets_m.iter().flat_map(|o| [o.x * 1e6, o.y * 1e6]));
        diameters.push(d.diameter_factor - 1.0);
        let (plant, _) = microsteer::config::plant(&c).unwrap();
        assert!((plant.particle.diameter_um - 100.0 * d.diameter_factor).abs() < 1e-9);
    }
    let spread = |v: &[f64]| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        (
            mean,
            (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt(),
        )
    };
    // 2000 draws (1000 for the diameter... 500): the standard error of a sigma is sigma / sqrt(2n).
    for (name, v, sigma) in [
        ("gain", &gains, 0.03),
        ("tilt", &tilts, 1.5),
        ("offset", &offsets, 400.0),
        ("diameter", &diameters, 0.05),
    ] {
        let (mean, s) = spread(v);
        let se = sigma / (2.0 * v.len() as f64).sqrt();
        assert!(
            (s - sigma).abs() < 5.0 * se,
            "{name}: sigma {s}, set {sigma}"
        );
        assert!(
            mean.abs() < 5.0 * sigma / (v.len() as f64).sqrt(),
            "{name}: mean {mean}"
        );
        assert!(v.iter().any(|x| *x > 0.0) && v.iter().any(|x| *x < 0.0));
    }
    // The same seed at twice the spread: twice the draws.
    c.sim.seed = 7;
    let one = microsteer::config::plant_draws(&c);
    c.sim.plant.coil_gain_sigma = 0.06;
    let two = microsteer::config::plant_draws(&c);
    for k in 0..4 {
        assert!(((two.gains[k] - 1.0) - 2.0 * (one.gains[k] - 1.0)).abs() < 1e-15);
    }
}

/// A bead pulled through the water entrains it: a second bead nearby with no force of its own
/// (a non-magnetic one) moves with the Stokeslet far field of the first,
/// u = (3a / 4r)(U + (U . r^) r^), along and across the motion.
#[test]
fn a_moving_bead_entrains_the_water_at_another_by_the_stokeslet() {
    use microsteer::physics::BeadModel;
    use microsteer::rig::sim::SimBead;
    for (offset, along) in [
        (Vector2::new(600e-6, 0.0), true),
        (Vector2::new(0.0, 800e-6), false),
    ] {
        let mut c = quiet();
        c.sim.dipole_interaction = false;
        c.sim.hydrodynamic_coupling = true;
        let mut w = world(&c);
        let driven = BeadModel::new(&c.particle, &c.water, 100.0);
        let mut passive = BeadModel::new(&c.particle, &c.water, 80.0);
        passive.alpha = 0.0;
        let a = Vector2::new(-300e-6, 0.0);
        w.set_beads(vec![
            SimBead::new(driven, a),
            SimBead::new(passive, a + offset),
        ]);
        w.command(plus_x(0.8));
        w.step(0.03);
        let (p0, q0) = (w.beads()[0].position_m, w.beads()[1].position_m);
        w.step(0.02);
        let (p1, q1) = (w.beads()[0].position_m, w.beads()[1].position_m);
        let u = (p1 - p0) / 0.02;
        let moved = (q1 - q0) / 0.02;
        // The far field at the midpoint of the step, from the driven bead's own velocity.
        let r = (q0 + q1) / 2.0 - (p0 + p1) / 2.0;
        let n = r / r.norm();
        let expected = (u + n * u.dot(&n)) * (0.75 * driven.radius_m / r.norm());
        assert!(
            (moved - expected).norm() < 0.02 * expected.norm(),
            "moved {} um/s, Stokeslet {} um/s",
            moved * 1e6,
            expected * 1e6
        );
        // 1.5 a/r along the motion, 0.75 a/r across it.
        let share = if along { 1.5 } else { 0.75 } * driven.radius_m / r.norm();
        assert!(
            (moved.x / u.x - share).abs() < 0.02 * share,
            "{}",
            moved.x / u.x
        );
        // Switched off, the passive bead stays where it is.
        c.sim.hydrodynamic_coupling = false;
        let mut w = world(&c);
        w.set_beads(vec![
            SimBead::new(driven, a),
            SimBead::new(passive, a + offset),
        ]);
        w.command(plus_x(0.8));
        w.step(0.05);
        assert!((w.beads()[1].position_m - (a + offset)).norm() < 1e-12);
    }
}

/// A sunk bead has the floor's drag (Goldman, Cox & Brenner's lubrication asymptote, computed
/// here from the formula) and Coulomb stiction: it slides at (F - F_s) / (f c) above the
/// threshold and stays below it.
#[test]
fn a_sunk_bead_has_the_floors_drag_and_stiction() {
    use microsteer::physics::{superpose, BeadModel};
    let mut c = quiet();
    c.sim.floor.sunk = true;
    c.sim.floor.gap_um = 1.0;
    c.sim.floor.stiction_n = 5e-11;
    let bead = BeadModel::new(&c.particle, &c.water, 100.0);
    let gcb = 0.9588 - (8.0 / 15.0) * (1.0f64 / 50.0).ln();
    assert!((gcb - 3.045).abs() < 1e-3, "{gcb}");
    let field = microsteer::config::field_model(&c).unwrap();
    for current in [0.8, 0.6] {
        let mut w = world(&c);
        assert!((w.floor_drag_factor().unwrap() - gcb).abs() < 1e-12);
        w.place_bead(0, Vector2::new(-50e-6, 0.0));
        w.command(plus_x(current));
        w.step(0.03);
        let x0 = w.beads()[0].position_m;
        w.step(0.2);
        let v = (w.beads()[0].position_m - x0).x / 0.2;
        let mid = Vector2::new((x0.x + w.beads()[0].position_m.x) / 2.0, 0.0);
        let f = bead
            .magnetic_force(&superpose(&field.coil_fields(mid), &plus_x(current)))
            .norm();
        let expected = (f - 5e-11) / (gcb * bead.drag_n_s_per_m);
        assert!(
            (v / expected - 1.0).abs() < 0.01,
            "{current} A: {v} vs {expected}"
        );
    }
    // A force below the stiction: not a nanometre.
    let mut w = world(&c);
    w.place_bead(0, Vector2::zeros());
    w.command(plus_x(0.3));
    w.step(0.5);
    let f = bead.magnetic_force(&superpose(
        &field.coil_fields(Vector2::zeros()),
        &plus_x(0.3),
    ));
    assert!(f.norm() < 5e-11, "the test's force {f}");
    assert!(w.beads()[0].position_m.norm() < 1e-9);
}

/// The coils' heat raises the water's temperature towards k P with its time constant, exactly,
/// and the bead speeds up as the viscosity falls, exp(0.024 dT).
#[test]
fn coil_heating_warms_the_water_and_lowers_its_viscosity() {
    let mut c = quiet();
    c.sim.thermal.enabled = true;
    c.sim.thermal.kelvin_per_watt = 2.0;
    c.sim.thermal.time_constant_s = 0.5;
    let mut w = world(&c);
    w.command(plus_x(0.8));
    w.step(0.03);
    // The speed at one point (the field the same each time), and the temperature meanwhile.
    let at = Vector2::new(-200e-6, 0.0);
    let speed = |w: &mut SimWorld| {
        w.place_bead(0, at);
        w.step(0.005);
        let (x0, r0) = (w.beads()[0].position_m.x, w.water_rise_k());
        w.step(0.01);
        let (x1, r1) = (w.beads()[0].position_m.x, w.water_rise_k());
        ((x1 - x0) / 0.01, 0.5 * (r0 + r1))
    };
    let (cold, cold_rise) = speed(&mut w);
    w.step(0.955);
    let rise = w.water_rise_k();
    // 7.68 W in one coil at 0.8 A: 2 K/W (1 - e^(-t / 0.5 s)), t = 1 s (less the 2 ms rise of
    // the current).
    let power = 0.8 * 0.8 * c.coils.resistance_ohm;
    let expected = 2.0 * power * (1.0 - (-w.time_s() / 0.5).exp());
    assert!(
        (rise - expected).abs() < 0.01 * expected,
        "{rise} K vs {expected}"
    );
    assert!((w.viscosity_ratio() - (-0.024 * rise).exp()).abs() < 1e-12);
    let (warm, warm_rise) = speed(&mut w);
    let ratio = warm / cold;
    let viscosity = (0.024 * (warm_rise - cold_rise)).exp();
    assert!(
        (ratio / viscosity - 1.0).abs() < 0.005,
        "{ratio} against {viscosity}"
    );
    // Off by default: no temperature, the model's viscosity.
    let w = world(&quiet());
    assert_eq!((w.water_rise_k(), w.viscosity_ratio()), (0.0, 1.0));
}

/// The surface flow's vortex turns a force-free bead as a solid body inside its core (angle
/// U t / R) and at U R / r outside it; its shear moves it along x at g y.
#[test]
fn the_surface_flow_carries_a_bead_as_its_closed_form_says() {
    let mut c = quiet();
    c.sim.disturbances.flow_vortex_um_s = 40.0;
    c.sim.disturbances.flow_vortex_radius_um = 800.0;
    c.sim.disturbances.flow_vortex_x_um = 0.0;
    c.sim.disturbances.flow_vortex_y_um = 0.0;
    let mut w = world(&c);
    w.place_bead(0, Vector2::new(400e-6, 0.0));
    w.step(5.0);
    let p = w.beads()[0].position_m;
    // Inside the core: omega = U / R = 0.05 rad/s, the radius kept.
    assert!((p.y.atan2(p.x) - 40.0 / 800.0 * 5.0).abs() < 1e-4, "{p}");
    assert!((p.norm() - 400e-6).abs() < 1e-8);
    // Outside: speed U R / r = 32 um/s at r = 1000 um.
    w.place_bead(0, Vector2::new(0.0, 1000e-6));
    w.step(0.5);
    let q = w.beads()[0].position_m;
    let arc = 1000e-6 * (-q.x).atan2(q.y);
    // Less the first millisecond, in which the bead, placed at rest, takes up the water's
    // speed (its velocity time constant, 1.06 ms).
    let tau = w.beads()[0].model.velocity_time_constant_s();
    let expected = 32e-6 * (1.0 - tau / 0.5);
    assert!(
        (arc / 0.5 - expected).abs() < 0.01e-6,
        "{} um/s",
        arc / 0.5 * 1e6
    );
    let mut c = quiet();
    c.sim.disturbances.flow_shear_per_s = 0.02;
    let mut w = world(&c);
    w.place_bead(0, Vector2::new(0.0, 500e-6));
    w.step(2.0);
    let p = w.beads()[0].position_m;
    // Less its velocity time constant's worth at the start, as above.
    let tau = w.beads()[0].model.velocity_time_constant_s();
    assert!(
        (p.x - 0.02 * 500e-6 * (2.0 - tau)).abs() < 1e-11 && (p.y - 500e-6).abs() < 1e-12,
        "{p}"
    );
}

/// Camera timing jitter: each frame is exposed off its nominal time by a normal draw of the set
/// spread (clipped at 0.45 of a period), and carries the nominal timestamp: the loop is not
/// told.
#[test]
fn camera_jitter_moves_the_exposure_and_not_the_timestamp() {
    let mut c = small_camera(quiet());
    c.control_loop.rate_hz = 30.0;
    c.sim.timing.jitter_s = 0.005;
    let rig = SimRig::new(&c).unwrap();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let mut offsets = Vec::new();
    for k in 0..1500u64 {
        let f = camera.next_frame().unwrap();
        let nominal = (k + 1) as f64 / 30.0;
        assert!(
            (f.timestamp_s - nominal).abs() < 1e-9,
            "frame {k}: {}",
            f.timestamp_s
        );
        offsets.push(rig.handle().time_s() - nominal);
    }
    let n = offsets.len() as f64;
    let mean = offsets.iter().sum::<f64>() / n;
    let sd = (offsets.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!(mean.abs() < 5.0 * 0.005 / n.sqrt(), "mean {mean}");
    assert!(
        (sd - 0.005).abs() < 5.0 * 0.005 / (2.0 * n).sqrt(),
        "sd {sd}"
    );
    assert!(offsets.iter().all(|o| o.abs() <= 0.45 / 30.0 + 1e-12));
}

/// A dropped frame is exposed (the world moves on through it) but never delivered: the loop
/// gets the next frame, its `seq` and timestamp a period later, and never the dropped one.
#[test]
fn a_dropped_frame_never_reaches_the_loop() {
    let mut c = small_camera(quiet());
    c.sim.timing.drop_fraction = 0.2;
    let rig = SimRig::new(&c).unwrap();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let period = 1.0 / c.control_loop.rate_hz;
    let (mut delivered, mut last) = (0u64, None::<u64>);
    let mut gaps = 0u64;
    while delivered < 1500 {
        let f = camera.next_frame().unwrap();
        assert!((f.timestamp_s - (f.seq + 1) as f64 * period).abs() < 1e-9);
        assert!((rig.handle().time_s() - f.timestamp_s).abs() < 1e-9);
        if let Some(prev) = last {
            assert!(f.seq > prev);
            gaps += f.seq - prev - 1;
        }
        last = Some(f.seq);
        delivered += 1;
    }
    let exposed = last.unwrap() + 1;
    let share = gaps as f64 / exposed as f64;
    // Binomial: 0.2 +- 5 standard errors.
    let se = (0.2f64 * 0.8 / exposed as f64).sqrt();
    assert!(
        (share - 0.2).abs() < 5.0 * se,
        "dropped {share} of {exposed}"
    );
    // The loop ticks once per delivered frame and sees the gap as a longer interval.
    let mut c = small_camera(quiet());
    c.sim.timing.drop_fraction = 0.3;
    let (rig, _sim) = microsteer::rig::build_twin(&c, Box::new(VirtualClock::new())).unwrap();
    let mut core = microsteer::runtime::LoopCore::new(c.clone(), rig).unwrap();
    let mut seen = Vec::new();
    for _ in 0..200 {
        let out = core.tick();
        seen.push(out.frame.unwrap().seq);
    }
    assert!(seen.windows(2).all(|w| w[1] > w[0]));
    let skipped = seen.windows(2).filter(|w| w[1] - w[0] > 1).count();
    assert!(skipped > 20, "{skipped} gaps in 200 ticks at 30 % drops");
}

/// Every new effect on at once: the same seed still gives the same world, bit for bit.
#[test]
fn the_honest_twin_is_deterministic_with_every_effect_on() {
    let mut c = small_camera(Config::default());
    c.sim.hydrodynamic_coupling = true;
    c.sim.floor.sunk = true;
    c.sim.thermal.enabled = true;
    c.sim.thermal.start_rise_k = 3.0;
    c.sim.timing.jitter_s = 0.003;
    c.sim.timing.drop_fraction = 0.1;
    c.sim.disturbances.flow_vortex_um_s = 20.0;
    c.sim.disturbances.flow_shear_per_s = 0.01;
    c.sim.plant.coil_gain_sigma = 0.03;
    c.sim.plant.coil_tilt_sigma_deg = 1.5;
    c.sim.plant.coil_offset_sigma_um = 300.0;
    c.sim.plant.diameter_sigma = 0.05;
    c.sim.plant.force_factor = 1.2;
    let run = || {
        let rig = SimRig::new(&c).unwrap();
        let mut camera = rig.camera(Box::new(VirtualClock::new()));
        let mut coils = rig.coils();
        let mut seqs = Vec::new();
        for k in 0..60 {
            coils
                .apply(&Currents([
                    0.6,
                    0.0,
                    if k % 2 == 0 { 0.4 } else { 0.0 },
                    0.0,
                ]))
                .unwrap();
            seqs.push(camera.next_frame().unwrap().seq);
        }
        (seqs, rig.handle().beads())
    };
    let (a, b) = (run(), run());
    assert_eq!(a.0, b.0);
    assert_eq!(format!("{:?}", a.1), format!("{:?}", b.1));
}
