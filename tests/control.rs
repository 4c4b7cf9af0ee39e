//! Controllers in closed loop on the twin with ideal measurement (the true position and drift,
//! no camera): the control laws apart from the vision pipeline. Simulated, default disturbances.

use microsteer::config::Config;
use microsteer::control::path::presets;
use microsteer::control::{
    AllocatorKind, Controller, Demand, Goal, LineParams, LineTracker, Path, PathFollower,
    PiController, SwitchRule,
};
use microsteer::experiments::ideal_loop::run_ideal;
use microsteer::experiments::metrics::{
    max_outside_um, mean_speed_um_s, rms_distance_um, step_metrics, Sample,
};
use nalgebra::Vector2;

fn config() -> Config {
    let mut c = Config::default();
    c.sim.extra_particles = 0;
    c
}

fn run(
    mut ctl: Box<dyn Controller>,
    goal: Goal,
    alloc: AllocatorKind,
    rate_hz: f64,
    seconds: f64,
    start: Vector2<f64>,
) -> Vec<Sample> {
    ctl.set_goal(goal);
    run_ideal(&config(), ctl, alloc.build(), rate_hz, seconds, start).unwrap()
}

#[test]
fn follower_holds_a_point_to_a_fraction_of_a_micrometre() {
    let (start, target) = (Vector2::new(-400.0, -300.0), Vector2::new(400.0, 300.0));
    let s = run(
        Box::new(PathFollower::default()),
        Goal::Hold { target_um: target },
        AllocatorKind::Optimal,
        100.0,
        10.0,
        start,
    );
    let m = step_metrics(&s, start, target, 3.0, 5.0);
    assert!(m.settling_time_s < 4.0, "{m:?}");
    assert!(m.max_error_x_um < 1.0 && m.max_error_y_um < 1.0, "{m:?}");
    // It approaches at the speed the coils allow, not the thesis's one coil per axis.
    assert!(m.speed_um_s > 300.0, "{m:?}");
}

#[test]
fn follower_runs_the_circle_fast_and_close() {
    let circle = presets::circle(Vector2::zeros(), 600.0, 36);
    let s = run(
        Box::new(PathFollower::default()),
        Goal::Follow { path: circle },
        AllocatorKind::Optimal,
        100.0,
        12.0,
        Vector2::new(600.0, 0.0),
    );
    let speed = mean_speed_um_s(&s, &presets::circle(Vector2::zeros(), 600.0, 36), 3.0, 12.0);
    let rms = rms_distance_um(&s, &|p: Vector2<f64>| (p.norm() - 600.0).abs(), 3.0, 12.0);
    assert!(speed > 350.0, "{speed} um/s");
    assert!(rms < 5.0, "{rms} um");
}

#[test]
fn follower_turns_square_corners_with_little_overshoot() {
    let square = presets::square(Vector2::zeros(), 1000.0);
    let s = run(
        Box::new(PathFollower::default()),
        Goal::Follow {
            path: square.clone(),
        },
        AllocatorKind::Optimal,
        100.0,
        12.0,
        Vector2::new(-500.0, 500.0),
    );
    let overshoot = max_outside_um(&s, &square, 2.0, 12.0);
    assert!(overshoot < 10.0, "{overshoot} um");
}

#[test]
fn smooth_switching_overshoots_less_than_switching_at_the_corner() {
    // Thesis Part II Figs. 9-10: 200 um -> 50 um on the real rig.
    let square = presets::square(Vector2::zeros(), 1000.0);
    let overshoot = |switching| {
        let t = LineTracker::new(LineParams {
            switching,
            ..Default::default()
        });
        let s = run(
            Box::new(t),
            Goal::Follow {
                path: square.clone(),
            },
            AllocatorKind::Optimal,
            10.0,
            15.0,
            Vector2::new(-500.0, 500.0),
        );
        max_outside_um(&s, &square, 3.0, 15.0)
    };
    let (simple, smooth) = (
        overshoot(SwitchRule::Progress),
        overshoot(SwitchRule::Smooth),
    );
    assert!(
        smooth < 0.7 * simple,
        "smooth {smooth} um vs simple {simple} um"
    );
}

#[test]
fn line_tracker_stays_near_the_line_and_ends_an_open_path() {
    let path = Path::new(
        vec![
            Vector2::new(-600.0, -300.0),
            Vector2::new(600.0, -300.0),
            Vector2::new(600.0, 400.0),
        ],
        false,
    );
    let t = LineTracker::default();
    let s = run(
        Box::new(t),
        Goal::Follow { path: path.clone() },
        AllocatorKind::Optimal,
        10.0,
        10.0,
        Vector2::new(-600.0, -250.0),
    );
    // Within the boundary (94 um) once it is on the line.
    let worst = s
        .iter()
        .filter(|x| x.t_s > 1.0 && x.segment >= 0)
        .map(|x| path.distance_um(x.truth()))
        .fold(0.0, f64::max);
    assert!(worst < 94.0, "{worst} um");
    // At the end the demand goes off: the currents are zero.
    let last = s.last().unwrap();
    assert_eq!(
        [last.i_px_a, last.i_mx_a, last.i_py_a, last.i_my_a],
        [0.0; 4]
    );
    assert!((last.truth() - Vector2::new(600.0, 400.0)).norm() < 60.0);
}

#[test]
fn thesis_pi_gets_there_with_one_coil_per_axis() {
    let (start, target) = (Vector2::new(-400.0, -300.0), Vector2::new(400.0, 300.0));
    let pi = PiController::default();
    let s = run(
        Box::new(pi),
        Goal::Hold { target_um: target },
        AllocatorKind::Axis,
        10.0,
        40.0,
        start,
    );
    let m = step_metrics(&s, start, target, 25.0, 30.0);
    assert!(m.max_error_x_um < 15.0 && m.max_error_y_um < 15.0, "{m:?}");
    // One coil per axis at 0.8 A: no faster than about 191 um/s on each axis.
    assert!(m.speed_x_um_s < 215.0 && m.speed_y_um_s < 215.0, "{m:?}");
    // Never more than one coil per axis on.
    for x in &s {
        assert!(x.i_px_a == 0.0 || x.i_mx_a == 0.0);
        assert!(x.i_py_a == 0.0 || x.i_my_a == 0.0);
    }
}

#[test]
fn idle_controllers_demand_nothing() {
    use microsteer::control::path_follower::UniformReach;
    use microsteer::control::ControlInput;
    let mut controllers: Vec<Box<dyn Controller>> = vec![
        Box::new(PiController::default()),
        Box::new(LineTracker::default()),
        Box::new(PathFollower::default()),
    ];
    for c in &mut controllers {
        let mut reach = UniformReach(400.0);
        let mut input = ControlInput {
            time_s: 0.0,
            dt_s: 0.01,
            position_um: Vector2::new(10.0, 20.0),
            velocity_um_s: Vector2::zeros(),
            drift_um_s: Vector2::zeros(),
            reach: &mut reach,
        };
        assert_eq!(c.update(&mut input).demand, Demand::Off, "{}", c.name());
    }
}
