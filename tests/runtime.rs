//! The whole loop on the twin in virtual time: rendered frames -> tracker -> estimator ->
//! controller -> allocator -> coils, and the safety layer. Simulated; the test calls `tick`
//! itself, so time moves one tick per call whatever the machine's speed.

use microsteer::config::Config;
use microsteer::rig::sim::{SimFaults, SimHandle};
use microsteer::rig::{RigError, VirtualClock};
use microsteer::runtime::{Event, FaultKind, LoopCore, Mode};
use nalgebra::Vector2;

pub(crate) fn core(config: Config) -> (LoopCore, SimHandle) {
    let (rig, sim) = microsteer::rig::build_twin(&config, Box::new(VirtualClock::new())).unwrap();
    let mut c = config;
    // Tests never read or write a calibration file.
    c.calibration.file = "/nonexistent/microsteer-test-calibration.toml".into();
    (LoopCore::new(c, rig).unwrap(), sim)
}

fn one_bead() -> Config {
    let mut c = Config::default();
    c.sim.extra_particles = 0;
    c.control_loop.rate_hz = 60.0;
    c
}

pub(crate) fn truth(sim: &SimHandle) -> Vector2<f64> {
    let b = sim.beads()[0];
    Vector2::new(b.x_um, b.y_um)
}

pub(crate) fn run(core: &mut LoopCore, ticks: usize) {
    for _ in 0..ticks {
        core.tick();
    }
}

#[test]
fn the_loop_tracks_the_bead_and_holds_it_at_a_target() {
    let (mut core, sim) = core(one_bead());
    run(&mut core, 5);
    let t = core.telemetry();
    let est = t.estimate.expect("acquired the bead");
    // The estimate (through the nominal calibration) is near the truth; the twin's camera is
    // offset and rotated a little, so allow for the uncalibrated transform.
    assert!((Vector2::new(est.x_um, est.y_um) - truth(&sim)).norm() < 30.0);
    let target = Vector2::new(250.0, 150.0);
    core.set_target(Some(target)).unwrap();
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 60 * 6);
    let t = core.telemetry();
    let est = t.estimate.unwrap();
    // The loop holds its estimate at the target...
    assert!(
        (Vector2::new(est.x_um, est.y_um) - target).norm() < 5.0,
        "{est:?}"
    );
    // ...and the coils never exceeded their limit.
    assert!(t.currents_a.iter().all(|i| i.abs() <= 0.8));
    assert_eq!(t.mode, Mode::Hold);
    assert!(t.faults.is_empty());
}

#[test]
fn emergency_stop_zeroes_the_currents_at_once_and_latches() {
    let (mut core, sim) = core(one_bead());
    run(&mut core, 3);
    core.set_target(Some(Vector2::new(300.0, 0.0))).unwrap();
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 10);
    assert!(sim.with_world(|w| w.commanded_currents()).max_abs() > 0.0);
    core.emergency_stop("test");
    // Zero before the next tick.
    assert_eq!(sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    run(&mut core, 5);
    let t = core.telemetry();
    assert_eq!(t.mode, Mode::Idle);
    assert_eq!(t.faults[0].kind, FaultKind::EmergencyStop);
    assert_eq!(t.currents_a, [0.0; 4]);
    // Latched: driving is refused until reset.
    assert!(core.set_mode(Mode::Hold).is_err());
    core.reset();
    assert!(core.telemetry().faults.is_empty());
    core.set_mode(Mode::Hold).unwrap();
}

#[test]
fn an_emergency_stop_at_full_speed_keeps_the_track() {
    // The bead stops within milliseconds when the coils go off (overdamped); the estimator
    // must predict that stop, not the force from before the e-stop, or it refuses the
    // stopped bead as an outlier and reports it lost.
    let (mut core, _sim) = core(one_bead());
    run(&mut core, 3);
    let start = core.position_um().unwrap();
    core.set_target(Some(start + Vector2::new(800.0, 0.0)))
        .unwrap();
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 40);
    let v = core.telemetry().estimate.unwrap();
    assert!(v.vx_um_s.hypot(v.vy_um_s) > 150.0, "moving fast: {v:?}");
    core.emergency_stop("test");
    for _ in 0..20 {
        let outcome = core.tick();
        let lost: Vec<_> = outcome
            .events
            .iter()
            .filter(|e| matches!(e, Event::TrackLost { .. }))
            .collect();
        assert!(
            lost.is_empty(),
            "the track was lost after the e-stop: {lost:?}"
        );
    }
    let v = core.telemetry().estimate.unwrap();
    assert!(v.vx_um_s.hypot(v.vy_um_s) < 60.0, "stopped: {v:?}");
}

#[test]
fn a_camera_that_stops_latches_a_fault_and_zeroes_the_coils() {
    let (mut core, sim) = core(one_bead());
    run(&mut core, 3);
    core.set_target(Some(Vector2::new(-200.0, 100.0))).unwrap();
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 5);
    sim.set_faults(SimFaults {
        camera: Some(RigError::Timeout {
            device: "sim camera".into(),
            waited_ms: 100,
        }),
        coils: None,
        ..Default::default()
    });
    run(&mut core, 2);
    let t = core.telemetry();
    assert!(
        t.faults.iter().any(|f| f.kind == FaultKind::CameraFailed),
        "{:?}",
        t.faults
    );
    assert_eq!(sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    assert_eq!(t.mode, Mode::Idle);
}

#[test]
fn a_failing_coil_driver_latches_a_fault() {
    let (mut core, sim) = core(one_bead());
    run(&mut core, 3);
    core.set_target(Some(Vector2::new(200.0, 100.0))).unwrap();
    core.set_mode(Mode::Hold).unwrap();
    sim.set_faults(SimFaults {
        camera: None,
        coils: Some(RigError::Disconnected {
            device: "sim coils".into(),
            reason: "cable pulled".into(),
        }),
        ..Default::default()
    });
    run(&mut core, 2);
    let t = core.telemetry();
    assert!(t
        .faults
        .iter()
        .any(|f| f.kind == FaultKind::CoilDriverFailed));
    assert_eq!(sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
}

#[test]
fn a_lost_bead_stops_the_coils_and_latches_after_the_limit() {
    let (mut core, sim) = core(one_bead());
    run(&mut core, 3);
    core.set_target(Some(Vector2::new(200.0, 100.0))).unwrap();
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 10);
    // The bead vanishes from view (it is carried out of the field of view).
    sim.place_bead(0, 3500.0, 3500.0);
    run(&mut core, 2);
    let t = core.telemetry();
    assert_eq!(t.currents_a, [0.0; 4], "never drive blind");
    assert!(t.faults.is_empty(), "not yet: the limit is 0.5 s");
    run(&mut core, 40);
    let t = core.telemetry();
    assert!(
        t.faults.iter().any(|f| f.kind == FaultKind::TrackLost),
        "{:?}",
        t.faults
    );
    assert_eq!(t.mode, Mode::Idle);
}

#[test]
fn shutdown_zeroes_the_coils() {
    let (mut core, sim) = core(one_bead());
    run(&mut core, 3);
    core.set_target(Some(Vector2::new(300.0, 0.0))).unwrap();
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 10);
    core.shutdown();
    assert_eq!(sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    // Dropping the loop state zeroes them too (every exit path).
    core.set_mode(Mode::Hold).unwrap();
    run(&mut core, 5);
    assert!(sim.with_world(|w| w.commanded_currents()).max_abs() > 0.0);
    drop(core);
    assert_eq!(sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
}

#[test]
fn bad_targets_and_modes_without_goals_are_refused() {
    let (mut core, _sim) = core(one_bead());
    assert!(core.set_mode(Mode::Hold).is_err(), "no target");
    assert!(core.set_mode(Mode::Follow).is_err(), "no waypoints");
    let err = core
        .set_target(Some(Vector2::new(6000.0, 0.0)))
        .unwrap_err();
    assert!(err.to_string().contains("outside the reservoir"), "{err}");
    let err = core
        .set_target(Some(Vector2::new(f64::NAN, 0.0)))
        .unwrap_err();
    assert!(err.to_string().contains("finite"), "{err}");
    let err = core
        .set_waypoints(
            vec![Vector2::new(0.0, 0.0), Vector2::new(0.0, 9000.0)],
            false,
        )
        .unwrap_err();
    assert!(err.to_string().contains("waypoints[1]"), "{err}");
}
