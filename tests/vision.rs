//! The vision stack against the twin's ground truth (all results are simulated: the twin's
//! synthetic camera with the settings named in each test), the camera sources, the
//! calibration file and the `track` command.

use microsteer::config::{calibration_file, Config, SimCameraConfig, TrackerMode};
use microsteer::frame::Frame;
use microsteer::geometry::PixelTransform;
use microsteer::physics::Currents;
use microsteer::rig::image_file::write_image;
use microsteer::rig::image_folder_camera::ImageFolderCamera;
use microsteer::rig::opencv_camera::{CaptureOptions, OpencvCamera, VideoSource};
use microsteer::rig::sim::{Disc, Scene, SimRig, SyntheticCamera};
use microsteer::rig::{Camera, CoilDriver, RigError, RigErrorKind, VirtualClock};
use microsteer::vision::marker_calibration::{calibrate, TransformSource};
use microsteer::vision::particle_detector::DetectorParams;
use microsteer::vision::{
    CalibrationError, KalmanEstimator, LuenbergerObserver, MovingAverageVelocity, MultiTracker,
    ParticleDetector, TrackLost, Tracker,
};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

/// The default config with the simulated camera changed by `f`, and its renderer.
fn camera_with(f: impl FnOnce(&mut SimCameraConfig)) -> (Config, SyntheticCamera) {
    let mut config = Config::default();
    f(&mut config.sim.camera);
    let cam = SyntheticCamera::new(&config.camera, &config.sim.camera);
    (config, cam)
}

/// A bead of `diameter_um` drawn with its centre at `centre_px` exactly.
fn bead_at(cam: &SyntheticCamera, centre_px: Vector2<f64>, diameter_um: f64) -> Disc {
    let mut disc = cam.bead_disc(Vector2::zeros(), diameter_um * 0.5);
    disc.centre_px = centre_px;
    disc
}

fn render(cam: &SyntheticCamera, discs: &[Disc], rng: &mut Xoshiro256PlusPlus) -> Frame {
    let mut frame = Frame::filled(0, 0, 0);
    cam.render(discs, Some(rng), &mut frame);
    frame
}

fn um_per_px(config: &Config) -> f64 {
    config.sim.camera.um_per_px
}

/// Localisation statistics of one mode at one contrast-to-noise ratio.
#[derive(Debug, Default)]
struct Accuracy {
    rmse_px: f64,
    rmse_axis_px: f64,
    max_px: f64,
    lost: usize,
    frames: usize,
    mean_err_px: f64,
}

/// Static beads: 12 sub-pixel positions, 6 noisy frames each, a fresh tracker per position
/// started by a click 3 px off.
fn static_accuracy(cnr: f64, mode: TrackerMode) -> Accuracy {
    let (config, cam) = camera_with(|c| c.contrast_to_noise = cnr);
    let mut positions = Xoshiro256PlusPlus::seed_from_u64(11);
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(cnr as u64 * 1000 + 7);
    let (mut se, mut max, mut lost, mut n, mut err_sum) = (0.0, 0.0f64, 0, 0, 0.0);
    for _ in 0..12 {
        let truth = Vector2::new(
            300.0 + positions.random::<f64>() * 400.0,
            250.0 + positions.random::<f64>() * 250.0,
        );
        let mut tracker = Tracker::with_mode(&config.tracker, um_per_px(&config), mode);
        tracker.start_at(truth.x + 3.0, truth.y - 2.0);
        for k in 0..6 {
            let mut frame = render(&cam, &[bead_at(&cam, truth, 100.0)], &mut noise);
            frame.seq = k;
            n += 1;
            match tracker.update(&frame, None) {
                Ok(d) => {
                    let e = (d.position_px() - truth).norm();
                    se += e * e;
                    max = max.max(e);
                    err_sum += d.err_px;
                }
                Err(_) => lost += 1,
            }
        }
    }
    let found = (n - lost).max(1) as f64;
    Accuracy {
        rmse_px: (se / found).sqrt(),
        rmse_axis_px: (se / found / 2.0).sqrt(),
        max_px: max,
        lost,
        frames: n,
        mean_err_px: err_sum / found,
    }
}

#[test]
fn static_accuracy_table_and_refined_goals() {
    println!("static localisation (simulated, 100 um bead, lensing on, default illumination):");
    println!("mode     CNR  RMSE px (2-D)  RMSE px/axis  max px  mean err_px  lost/frames");
    for cnr in [24.0, 8.0, 4.0] {
        for mode in [TrackerMode::Refined, TrackerMode::Thesis] {
            let a = static_accuracy(cnr, mode);
            println!(
                "{:8} {cnr:3}  {:13.4}  {:12.4}  {:6.3}  {:11.4}  {}/{}",
                format!("{mode:?}").to_lowercase(),
                a.rmse_px,
                a.rmse_axis_px,
                a.max_px,
                a.mean_err_px,
                a.lost,
                a.frames
            );
            if mode == TrackerMode::Refined {
                let goal = if cnr >= 24.0 {
                    0.03
                } else if cnr >= 8.0 {
                    0.07
                } else {
                    f64::INFINITY
                };
                assert!(a.rmse_px <= goal, "refined at CNR {cnr}: {a:?}");
                // Within 0.5 px or reported lost, never a jump.
                assert!(a.max_px < 0.5, "refined at CNR {cnr}: {a:?}");
                // The error estimate is honest: within a factor 1.5 of the observed scatter.
                let ratio = a.mean_err_px / a.rmse_axis_px;
                assert!(
                    (0.67..1.5).contains(&ratio),
                    "err_px vs observed at CNR {cnr}: {a:?}"
                );
            }
        }
    }
}

#[test]
fn no_pixel_locking() {
    // Low noise shows locking best. True x fractions spread evenly over [0, 1).
    let (config, cam) = camera_with(|c| c.contrast_to_noise = 24.0);
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(3);
    let n = 200;
    for mode in [TrackerMode::Refined, TrackerMode::Thesis] {
        let mut histogram = [0usize; 10];
        let mut bias = [(0.0f64, 0usize); 10];
        for k in 0..n {
            let truth = Vector2::new(500.0 + k as f64 / n as f64, 380.3 + 0.37 * k as f64 % 1.0);
            let frame = render(&cam, &[bead_at(&cam, truth, 100.0)], &mut noise);
            let mut tracker = Tracker::with_mode(&config.tracker, um_per_px(&config), mode);
            tracker.start_at(truth.x, truth.y);
            let d = tracker.update(&frame, None).unwrap();
            histogram[((d.x_px.fract() * 10.0) as usize).min(9)] += 1;
            let b = &mut bias[(truth.x.fract() * 10.0) as usize];
            b.0 += d.x_px - truth.x;
            b.1 += 1;
        }
        let bias: Vec<f64> = bias.iter().map(|(s, c)| s / *c as f64).collect();
        println!("{mode:?}: histogram of fractional x (10 bins, {n} frames): {histogram:?}");
        println!(
            "{mode:?}: mean x error per true fraction bin [px]: {:?}",
            bias.iter()
                .map(|b| (b * 1e4).round() / 1e4)
                .collect::<Vec<_>>()
        );
        if mode == TrackerMode::Refined {
            // Uniform: 20 per bin expected; locking would pile estimates up near 0 and 0.5.
            assert!(
                histogram.iter().all(|&c| (14..=26).contains(&c)),
                "{histogram:?}"
            );
            assert!(bias.iter().all(|b| b.abs() < 0.01), "{bias:?}");
        }
    }
}

#[test]
fn two_touching_particles_are_two() {
    let (config, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(5);
    let mut detector = ParticleDetector::new(DetectorParams::from_config(
        &config.tracker,
        um_per_px(&config),
    ));
    let r_px = |d_um: f64| 0.5 * d_um / um_per_px(&config);
    for (angle_deg, d2_um) in [
        (0.0f64, 100.0),
        (45.0, 100.0),
        (90.0, 100.0),
        (130.0, 70.0),
        (200.0, 110.0),
    ] {
        let a = Vector2::new(480.3, 390.6);
        let dir = Vector2::new(
            f64::cos(angle_deg.to_radians()),
            f64::sin(angle_deg.to_radians()),
        );
        // In contact: centres exactly one radius plus the other apart.
        let b = a + dir * (r_px(100.0) + r_px(d2_um));
        let frame = render(
            &cam,
            &[bead_at(&cam, a, 100.0), bead_at(&cam, b, d2_um)],
            &mut noise,
        );
        let found = detector.detect(&frame).unwrap().to_vec();
        assert_eq!(found.len(), 2, "angle {angle_deg}: {found:?}");
        for truth in [a, b] {
            let e = found
                .iter()
                .map(|d| (d.position_px() - truth).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(e < 0.5, "angle {angle_deg}: error {e} px");
        }
        // The ROI tracker on bead a is not pulled by its neighbour.
        let mut tracker = Tracker::new(&config.tracker, um_per_px(&config));
        tracker.start_at(a.x + 2.0, a.y + 1.0);
        let d = tracker.update(&frame, None).unwrap();
        assert!(
            (d.position_px() - a).norm() < 0.5,
            "angle {angle_deg}: {d:?}"
        );
    }
}

#[test]
fn a_30_percent_illumination_gradient_does_not_break_tracking() {
    for direction_deg in [0.0, 90.0, 210.0] {
        let (config, cam) = camera_with(|c| {
            c.illumination_gradient = 0.6;
            c.illumination_gradient_deg = direction_deg;
        });
        let mut noise = Xoshiro256PlusPlus::seed_from_u64(9);
        let truths: Vec<Vector2<f64>> = [
            (90.2, 90.7),
            (930.4, 85.1),
            (512.5, 384.5),
            (95.9, 680.3),
            (935.6, 676.8),
            (300.1, 500.2),
            (720.7, 250.4),
            (512.3, 700.9),
        ]
        .iter()
        .map(|&(x, y)| Vector2::new(x, y))
        .collect();
        let discs: Vec<Disc> = truths.iter().map(|&p| bead_at(&cam, p, 100.0)).collect();
        let frame = render(&cam, &discs, &mut noise);
        let mut detector = ParticleDetector::new(DetectorParams::from_config(
            &config.tracker,
            um_per_px(&config),
        ));
        let found = detector.detect(&frame).unwrap().to_vec();
        assert_eq!(
            found.len(),
            truths.len(),
            "gradient direction {direction_deg}: {found:?}"
        );
        for &truth in &truths {
            let mut tracker = Tracker::new(&config.tracker, um_per_px(&config));
            tracker.start_at(truth.x - 2.0, truth.y + 2.0);
            let d = tracker.update(&frame, None).unwrap();
            assert!(
                (d.position_px() - truth).norm() < 0.1,
                "direction {direction_deg}, bead at {truth}: {d:?}"
            );
            let e = found
                .iter()
                .map(|f| (f.position_px() - truth).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                e < 0.1,
                "detector, direction {direction_deg}, bead at {truth}: {e}"
            );
        }
    }
}

#[test]
fn ring_shaped_beads_with_a_bright_lensing_centre_are_found() {
    // A strong lens: the centre is brighter than the background, so thresholding leaves a ring.
    let (config, cam) = camera_with(|c| {
        c.lens_peak = 1.4;
        c.lens_radius_fraction = 0.3;
    });
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(21);
    let truth = Vector2::new(400.7, 300.2);
    let frame = render(&cam, &[bead_at(&cam, truth, 100.0)], &mut noise);
    let centre = frame.at(400, 300) as f64;
    let background = frame.at(460, 300) as f64;
    assert!(
        centre > background,
        "the lensing centre must be bright: {centre} vs {background}"
    );
    let mut tracker = Tracker::new(&config.tracker, um_per_px(&config));
    tracker.start_at(truth.x + 4.0, truth.y - 3.0);
    let d = tracker.update(&frame, None).unwrap();
    assert!((d.position_px() - truth).norm() < 0.05, "{d:?}");
    // The filled blob's area is that of the whole disc, not of the ring.
    let disc_area = std::f64::consts::PI * d.radius_px * d.radius_px;
    assert!((d.area_px / disc_area - 1.0).abs() < 0.1, "{d:?}");
    let mut detector = ParticleDetector::new(DetectorParams::from_config(
        &config.tracker,
        um_per_px(&config),
    ));
    assert_eq!(detector.detect(&frame).unwrap().len(), 1);
}

#[test]
fn at_cnr_4_a_moving_bead_is_within_half_a_pixel_or_lost_never_a_jump() {
    let (config, cam) = camera_with(|c| c.contrast_to_noise = 4.0);
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(4);
    let neighbour = Vector2::new(560.0, 380.0);
    let mut tracker = Tracker::new(&config.tracker, um_per_px(&config));
    let path = |k: usize| {
        let t = k as f64 * 0.06;
        Vector2::new(480.0 + 40.0 * t.cos(), 380.0 + 40.0 * t.sin())
    };
    tracker.start_at(path(0).x, path(0).y);
    let (mut found, mut worst) = (0, 0.0f64);
    for k in 0..100 {
        let truth = path(k);
        let frame = render(
            &cam,
            &[bead_at(&cam, truth, 100.0), bead_at(&cam, neighbour, 80.0)],
            &mut noise,
        );
        if let Ok(d) = tracker.update(&frame, None) {
            let e = (d.position_px() - truth).norm();
            worst = worst.max(e);
            assert!(e < 0.5, "frame {k}: {e} px from the truth: {d:?}");
            found += 1;
        }
    }
    println!("CNR 4, moving bead with a neighbour (simulated): {found}/100 found, worst error {worst:.3} px");
    assert!(found >= 90);
}

#[test]
fn a_second_particle_in_the_roi_corrupts_only_the_thesis_tracker() {
    let (config, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(8);
    let truth = Vector2::new(400.4, 400.6);
    let other = truth + Vector2::new(0.0, -46.0);
    let frame = render(
        &cam,
        &[bead_at(&cam, truth, 100.0), bead_at(&cam, other, 90.0)],
        &mut noise,
    );
    let mut refined = Tracker::with_mode(&config.tracker, um_per_px(&config), TrackerMode::Refined);
    refined.start_at(truth.x, truth.y);
    let d = refined.update(&frame, None).unwrap();
    assert!((d.position_px() - truth).norm() < 0.05, "{d:?}");
    // The thesis's stated limitation (Part I II-D): the moments take in both particles.
    let mut thesis = Tracker::with_mode(&config.tracker, um_per_px(&config), TrackerMode::Thesis);
    thesis.start_at(truth.x, truth.y);
    match thesis.update(&frame, None) {
        Ok(d) => assert!((d.position_px() - truth).norm() > 1.0, "{d:?}"),
        Err(e) => assert!(matches!(e, TrackLost::AreaGate { .. }), "{e}"),
    }
}

/// Found by the harder twin's other beads: clicking a second bead kept the first one's area as
/// the thesis tracker's reference, so a bigger bead was refused by the area gate.
#[test]
fn the_thesis_tracker_measures_the_reference_area_anew_at_each_click() {
    let (config, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(9);
    let small = Vector2::new(300.3, 300.7);
    let big = Vector2::new(700.6, 450.2);
    let frame = render(
        &cam,
        &[bead_at(&cam, small, 60.0), bead_at(&cam, big, 110.0)],
        &mut noise,
    );
    let mut thesis = Tracker::with_mode(&config.tracker, um_per_px(&config), TrackerMode::Thesis);
    thesis.start_at(small.x, small.y);
    let first = thesis.update(&frame, None).unwrap();
    assert!((first.position_px() - small).norm() < 1.0, "{first:?}");
    thesis.start_at(big.x, big.y);
    let second = thesis
        .update(&frame, None)
        .expect("the clicked bigger bead is tracked, not refused by the smaller one's area");
    assert!((second.position_px() - big).norm() < 1.0, "{second:?}");
}

#[test]
fn a_lost_bead_is_recovered_by_a_full_frame_search_and_never_swapped_for_another() {
    let (config, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(12);
    let start = Vector2::new(400.2, 380.4);
    let mut tracker = Tracker::new(&config.tracker, um_per_px(&config));
    tracker.start_at(start.x, start.y);
    tracker
        .update(
            &render(&cam, &[bead_at(&cam, start, 100.0)], &mut noise),
            None,
        )
        .unwrap();
    // It jumps 80 px (out of the ROI and beyond max_jump_px x 2 = 60 px): lost in that frame...
    let moved = start + Vector2::new(80.0, 0.0);
    let frame = render(&cam, &[bead_at(&cam, moved, 100.0)], &mut noise);
    assert!(tracker.update(&frame, None).is_err());
    // ...and found by the full-frame search in the next (radius 90 px).
    let d = tracker.update(&frame, None).unwrap();
    assert!((d.position_px() - moved).norm() < 0.1, "{d:?}");
    // The bead vanishes; another one 300 px away is never adopted.
    let far = moved + Vector2::new(0.0, 300.0);
    let frame = render(&cam, &[bead_at(&cam, far, 100.0)], &mut noise);
    for _ in 0..4 {
        assert!(tracker.update(&frame, None).is_err());
    }
    assert!((tracker.last().unwrap().position_px() - moved).norm() < 0.1);
}

#[test]
fn track_ids_stay_with_their_beads_when_they_pass_close() {
    let (config, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(13);
    let mut multi = MultiTracker::new(&config.tracker, um_per_px(&config));
    // Two 100 um beads (43 px) on lines 45 px apart, passing each other at 5 px per frame each.
    let a = |k: usize| Vector2::new(380.0 + 5.0 * k as f64, 360.0);
    let b = |k: usize| Vector2::new(620.0 - 5.0 * k as f64, 405.0);
    let mut ids: [Option<u32>; 2] = [None, None];
    for k in 0..48 {
        let truths = [a(k), b(k)];
        let frame = render(
            &cam,
            &[
                bead_at(&cam, truths[0], 100.0),
                bead_at(&cam, truths[1], 100.0),
            ],
            &mut noise,
        );
        let tracks = multi.update(&frame).unwrap().to_vec();
        for (slot, truth) in ids.iter_mut().zip(truths) {
            let nearest = tracks
                .iter()
                .filter(|t| t.misses == 0)
                .min_by(|x, y| {
                    (x.detection.position_px() - truth)
                        .norm()
                        .total_cmp(&(y.detection.position_px() - truth).norm())
                })
                .unwrap_or_else(|| panic!("frame {k}: no track near {truth}"));
            let e = (nearest.detection.position_px() - truth).norm();
            assert!(e < 0.5, "frame {k}: {e} px");
            match slot {
                None => *slot = Some(nearest.id),
                Some(id) => assert_eq!(*id, nearest.id, "frame {k}: the ids swapped"),
            }
        }
    }
    assert_ne!(ids[0], ids[1]);
}

#[test]
fn every_bead_of_the_twin_is_found_and_keeps_its_id() {
    let config = Config::default();
    let rig = SimRig::new(&config).unwrap();
    let handle = rig.handle();
    let transform = rig.renderer().transform();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let mut coils = rig.coils();
    let mut multi = MultiTracker::new(&config.tracker, transform.um_per_px);
    coils.apply(&Currents([0.0, 0.0, 0.6, 0.0])).unwrap();
    let mut ids: Vec<Option<u32>> = vec![None; handle.beads().len()];
    for k in 0..30 {
        let frame = camera.next_frame().unwrap();
        let tracks = multi.update(&frame).unwrap().to_vec();
        for (slot, bead) in ids.iter_mut().zip(handle.beads()) {
            let truth = transform.rig_to_px(Vector2::new(bead.x_um, bead.y_um));
            let t = tracks
                .iter()
                .filter(|t| t.misses == 0)
                .min_by(|x, y| {
                    (x.detection.position_px() - truth)
                        .norm()
                        .total_cmp(&(y.detection.position_px() - truth).norm())
                })
                .unwrap();
            let e = (t.detection.position_px() - truth).norm();
            assert!(
                e < 0.5,
                "frame {k}: bead of {} um at {truth}: {e} px",
                bead.diameter_um
            );
            match slot {
                None => *slot = Some(t.id),
                Some(id) => assert_eq!(*id, t.id, "frame {k}: id changed"),
            }
        }
    }
    coils.safe_off().unwrap();
}

/// Velocity RMSE against the truth and the lag (the shift of the truth, in 0.1-frame steps,
/// that fits the estimate best) [um/s], [s].
fn rmse_and_lag(
    estimates: &[Option<Vector2<f64>>],
    truth: &[Vector2<f64>],
    dt_s: f64,
    skip: usize,
) -> (f64, f64) {
    let rmse_at = |lag_frames: f64| {
        let (mut s, mut n) = (0.0, 0);
        for (i, e) in estimates.iter().enumerate().skip(skip) {
            let t = i as f64 - lag_frames;
            let j = t.floor() as usize;
            if t < 0.0 || j + 1 >= truth.len() {
                continue;
            }
            if let Some(e) = e {
                let a = t - j as f64;
                s += (e - (truth[j] * (1.0 - a) + truth[j + 1] * a)).norm_squared();
                n += 1;
            }
        }
        (s / n.max(1) as f64).sqrt()
    };
    let lag = (0..60)
        .map(|k| k as f64 * 0.1)
        .min_by(|a, b| rmse_at(*a).total_cmp(&rmse_at(*b)))
        .unwrap_or(0.0);
    (rmse_at(0.0), lag * dt_s)
}

#[test]
fn kalman_has_lower_velocity_error_at_lower_lag_than_a_moving_average() {
    // The twin at 30 Hz (simulated): one 100 um bead, drift and Brownian motion on, the coils
    // switched every 0.5 s with a 3 rad/s ripple; the real refined tracker on rendered frames.
    // Truth: the bead's velocity at each frame. The Kalman filter is told the force the
    // commanded currents make at its estimated position, with the force model 15 % weak.
    let mut config = Config::default();
    config.sim.extra_particles = 0;
    config.sim.start_x_um = 0.0;
    config.sim.start_y_um = 0.0;
    // The filter as a velocity sensor, open loop: no hold subtracts its drift here, so the
    // rate schedule's drift bandwidth limit (issue 26, item 5), which keeps a closed loop
    // stable by learning the force model's error into the drift slowly, is off. With it on
    // (0.25) this velocity error is about 11.6 um/s against 7.3 for N = 1: the price of the
    // limit as a sensor, paid for a loop that holds (tests/rate_schedule.rs).
    config.estimator.drift_bandwidth_factor = 0.0;
    let dt = 1.0 / config.control_loop.rate_hz;
    let rig = SimRig::new(&config).unwrap();
    let handle = rig.handle();
    let transform = rig.renderer().transform();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let mut coils = rig.coils();
    let model = microsteer::config::force_model(&config).unwrap();
    let mut tracker = Tracker::new(&config.tracker, transform.um_per_px);
    let mut kalman = KalmanEstimator::for_rig(
        &config.estimator,
        &config.particle,
        &config.water,
        &config.coils,
    );
    let mut observer =
        LuenbergerObserver::new(&model.bead, dt, config.estimator.observer_poles).unwrap();
    let windows = [1usize, 2, 4, 8];
    let mut averages: Vec<MovingAverageVelocity> = windows
        .iter()
        .map(|&n| MovingAverageVelocity::new(n))
        .collect();
    let origin = transform.rig_to_px(Vector2::zeros());
    tracker.start_at(origin.x, origin.y);
    let frames = 300;
    let mut truth = Vec::new();
    let mut kalman_v = Vec::new();
    let mut observer_v = Vec::new();
    let mut average_v: Vec<Vec<Option<Vector2<f64>>>> = vec![Vec::new(); windows.len()];
    let (mut last_z, mut observer_next): (Option<Vector2<f64>>, Option<Vector2<f64>>) =
        (None, None);
    for k in 0..frames {
        let t = k as f64 * dt;
        let mut c = [0.0; 4];
        c[(t / 0.5) as usize % 4] = 0.6 + 0.2 * (3.0 * t).sin();
        let currents = Currents(c);
        coils.apply(&currents).unwrap();
        let at = kalman
            .estimate()
            .map_or(Vector2::zeros(), |e| e.position_um);
        let force = model.evaluate(at * 1e-6, &currents).force_n * 0.85;
        kalman.predict(force, dt).unwrap();
        if let Some(z) = last_z {
            // Eq. 14: u(k) is the force from now on; the result is the next frame's estimate.
            observer_next = Some(observer.step(force, z).unwrap().0);
        }
        let frame = camera.next_frame().unwrap();
        let bead = handle.beads()[0];
        let d = tracker.update(&frame, None).unwrap();
        let z = d.position_um(&transform);
        let _ = kalman.update(z, d.sigma_um(&transform));
        truth.push(Vector2::new(bead.vx_um_s, bead.vy_um_s));
        kalman_v.push(kalman.estimate().map(|e| e.velocity_um_s));
        observer_v.push(observer_next);
        for (a, out) in averages.iter_mut().zip(average_v.iter_mut()) {
            out.push(a.push(frame.timestamp_s, z));
        }
        last_z = Some(z);
    }
    coils.safe_off().unwrap();
    let skip = 15;
    let (kalman_rmse, kalman_lag) = rmse_and_lag(&kalman_v, &truth, dt, skip);
    println!("velocity estimates on the twin (simulated, 30 Hz, CNR 12, refined tracker, {frames} frames):");
    println!("estimator                    RMSE um/s   lag ms");
    println!(
        "kalman (force model -15 %)   {kalman_rmse:9.2}   {:6.0}",
        kalman_lag * 1e3
    );
    for (n, v) in windows.iter().zip(&average_v) {
        let (rmse, lag) = rmse_and_lag(v, &truth, dt, skip);
        println!(
            "moving average N={n} + diff   {rmse:9.2}   {:6.0}",
            lag * 1e3
        );
        assert!(kalman_rmse < rmse, "N={n}: kalman {kalman_rmse} vs {rmse}");
        assert!(kalman_lag <= lag, "N={n}: kalman lag {kalman_lag} vs {lag}");
    }
    let (obs_rmse, obs_lag) = rmse_and_lag(&observer_v, &truth, dt, skip);
    println!(
        "luenberger, poles {:?}    {obs_rmse:9.2}   {:6.0}",
        config.estimator.observer_poles,
        obs_lag * 1e3
    );
    assert!(kalman_rmse < obs_rmse);
    assert!(kalman_rmse < 5.0, "{kalman_rmse}");
    let e = kalman.estimate().unwrap();
    assert!(e.velocity_cov_um2_s2[(0, 0)] > 0.0 && e.position_cov_um2[(0, 0)] > 0.0);
}

/// The marker plate under a camera of known pose, with noise.
fn plate_frame(pose: (f64, f64, f64, f64), seed: u64) -> (Config, SyntheticCamera, Frame) {
    let (um_per_px, rotation_deg, ox, oy) = pose;
    let (config, cam) = camera_with(|c| {
        c.um_per_px = um_per_px;
        c.rotation_deg = rotation_deg;
        c.offset_x_px = ox;
        c.offset_y_px = oy;
    });
    let discs = cam.marker_plate_discs(&config.sim.marker_plate);
    let frame = render(&cam, &discs, &mut Xoshiro256PlusPlus::seed_from_u64(seed));
    (config, cam, frame)
}

fn calibration_errors(found: &PixelTransform, truth: &PixelTransform) -> (f64, f64, f64) {
    // Offset in the rig frame: where the found transform puts the true origin [um].
    let origin_um = found.px_to_rig(Vector2::from(truth.origin_px)).norm();
    let rotation_deg = (found.rotation_rad - truth.rotation_rad).to_degrees().abs();
    let scale = (found.um_per_px / truth.um_per_px - 1.0).abs();
    (origin_um, rotation_deg, scale)
}

#[test]
fn calibration_recovers_a_known_offset_rotation_and_scale() {
    println!("marker-plate calibration (simulated, default CNR, clicks 4 px off):");
    for (k, pose) in [
        (2.3215, -1.37, 23.7, -15.2),
        (2.3480, 2.9, -31.4, 12.8),
        (2.338, 0.6, 7.3, -4.1),
    ]
    .into_iter()
    .enumerate()
    {
        let (mut config, cam, frame) = plate_frame(pose, 30 + k as u64);
        let truth = cam.transform();
        let s = config.calibration.dot_spacing_um;
        let centre_click = truth.rig_to_px(Vector2::zeros()) + Vector2::new(4.0, -3.0);
        let right_click = truth.rig_to_px(Vector2::new(s, 0.0)) + Vector2::new(-3.0, 4.0);
        for all in [true, false] {
            config.calibration.use_all_dots = all;
            let cal = calibrate(
                &frame,
                centre_click,
                right_click,
                &config.calibration,
                &config.tracker,
                config.camera.nominal_um_per_px,
            )
            .unwrap();
            let (offset_um, rotation_deg, scale) = calibration_errors(&cal.transform, &truth);
            println!(
                "pose {pose:?}, {} dots: offset {offset_um:.3} um, rotation {rotation_deg:.4} deg, scale {:.4} %",
                cal.dots_used,
                scale * 100.0
            );
            assert_eq!(cal.dots_used, if all { 5 } else { 2 });
            assert!(
                offset_um < 0.5 && rotation_deg < 0.05 && scale < 0.001,
                "{cal:?}"
            );
        }
    }
}

#[test]
fn calibration_refuses_bad_clicks_with_clear_errors() {
    let (config, cam, frame) = plate_frame((2.338, 0.6, 7.3, -4.1), 40);
    let t = cam.transform();
    let s = config.calibration.dot_spacing_um;
    let run = |c: Vector2<f64>, r: Vector2<f64>| {
        calibrate(
            &frame,
            c,
            r,
            &config.calibration,
            &config.tracker,
            config.camera.nominal_um_per_px,
        )
    };
    let centre = t.rig_to_px(Vector2::zeros());
    let right = t.rig_to_px(Vector2::new(s, 0.0));
    let left = t.rig_to_px(Vector2::new(-s, 0.0));
    let empty = t.rig_to_px(Vector2::new(s * 0.5, s * 0.5));
    let e = run(empty, right).unwrap_err();
    assert!(
        matches!(
            e,
            CalibrationError::NoDot {
                which: "centre",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("not on a marker dot"));
    let e = run(centre, centre + Vector2::new(5.0, 3.0)).unwrap_err();
    assert!(matches!(e, CalibrationError::SameDot { .. }), "{e}");
    let e = run(centre, left).unwrap_err();
    assert!(matches!(e, CalibrationError::NotToTheRight { .. }), "{e}");
    let e = run(Vector2::new(f64::NAN, 3.0), right).unwrap_err();
    assert!(matches!(e, CalibrationError::BadClick { .. }), "{e}");
    let e = run(centre, Vector2::new(5000.0, 3.0)).unwrap_err();
    assert!(
        matches!(e, CalibrationError::BadClick { which: "right", .. }),
        "{e}"
    );
    // A blank frame has no dots at all.
    let blank = Frame::filled(1024, 768, 190);
    let e = calibrate(
        &blank,
        centre,
        right,
        &config.calibration,
        &config.tracker,
        2.34,
    )
    .unwrap_err();
    assert!(matches!(e, CalibrationError::NoDot { .. }), "{e}");
}

#[test]
fn calibration_is_saved_and_reloaded_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let config_path = dir.path().join("rig.toml");
    std::fs::write(&config_path, "[calibration]\nfile = \"cal/camera.toml\"\n").unwrap();
    let config = Config::load(&config_path).unwrap();
    // No file yet: the nominal transform.
    let (nominal, source) = calibration_file::load_transform(&config).unwrap();
    assert_eq!(source, TransformSource::Nominal);
    assert_eq!(nominal.um_per_px, config.camera.nominal_um_per_px);
    let (_, cam, frame) = plate_frame((2.3215, -1.37, 23.7, -15.2), 50);
    let t = cam.transform();
    let cal = calibrate(
        &frame,
        t.rig_to_px(Vector2::zeros()),
        t.rig_to_px(Vector2::new(300.0, 0.0)),
        &config.calibration,
        &config.tracker,
        config.camera.nominal_um_per_px,
    )
    .unwrap();
    let path = calibration_file::calibration_path(&config);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    calibration_file::save(&path, &cal).unwrap();
    let (loaded, source) = calibration_file::load_transform(&config).unwrap();
    assert_eq!(source, TransformSource::Calibrated(path.clone()));
    assert_eq!(loaded, cal.transform);
    // A damaged file is an error naming it, never silently the nominal transform.
    std::fs::write(&path, "transform = 3\n").unwrap();
    let e = calibration_file::load_transform(&config).unwrap_err();
    assert!(e.to_string().contains("camera.toml"), "{e}");
}

fn write_frames(dir: &std::path::Path, names: &[&str], frames: &[Frame]) {
    for (name, frame) in names.iter().zip(frames) {
        write_image(&dir.join(name).to_string_lossy(), frame).unwrap();
    }
}

#[test]
fn image_folder_replays_frames_in_name_order_with_seq_and_timestamps() {
    let dir = tempfile::tempdir().unwrap();
    let frames: Vec<Frame> = [30u8, 10, 20]
        .iter()
        .map(|&v| Frame::filled(64, 48, v))
        .collect();
    write_frames(
        dir.path(),
        &["frame_2.png", "frame_0.png", "frame_1.png"],
        &frames,
    );
    std::fs::write(dir.path().join("notes.txt"), "not an image").unwrap();
    let mut camera = ImageFolderCamera::open(dir.path(), 20.0).unwrap();
    assert_eq!(camera.len(), 3);
    for k in 0..3u64 {
        let f = camera.next_frame().unwrap();
        assert_eq!((f.seq, f.data[0]), (k, [10, 20, 30][k as usize]));
        assert!((f.timestamp_s - k as f64 * 0.05).abs() < 1e-12);
    }
    let e = camera.next_frame().unwrap_err();
    assert_eq!(e.kind(), RigErrorKind::Disconnected);
    assert!(camera.ended());
    // Missing and empty folders fail at open; an odd-sized image fails when reached.
    assert!(ImageFolderCamera::open(&dir.path().join("missing"), 20.0).is_err());
    let empty = tempfile::tempdir().unwrap();
    let e = ImageFolderCamera::open(empty.path(), 20.0).err().unwrap();
    assert!(e.to_string().contains("no image files"), "{e}");
    write_frames(dir.path(), &["frame_3.png"], &[Frame::filled(32, 32, 0)]);
    let mut camera = ImageFolderCamera::open(dir.path(), 20.0).unwrap();
    for _ in 0..3 {
        camera.next_frame().unwrap();
    }
    assert_eq!(
        camera.next_frame().unwrap_err().kind(),
        RigErrorKind::Protocol
    );
}

/// An MJPEG AVI of `frames` (written through OpenCV).
fn write_video(path: &std::path::Path, frames: &[Frame]) {
    use opencv::prelude::*;
    let (w, h) = (frames[0].width as i32, frames[0].height as i32);
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut writer = opencv::videoio::VideoWriter::new(
        path.to_str().unwrap(),
        fourcc,
        25.0,
        opencv::core::Size::new(w, h),
        true,
    )
    .unwrap();
    assert!(writer.is_opened().unwrap());
    for f in frames {
        let grey = opencv::core::Mat::new_rows_cols_with_data(h, w, &f.data).unwrap();
        let mut bgr = opencv::core::Mat::default();
        opencv::imgproc::cvt_color(&grey, &mut bgr, opencv::imgproc::COLOR_GRAY2BGR, 0).unwrap();
        writer.write(&bgr).unwrap();
    }
    writer.release().unwrap();
}

#[test]
fn video_file_frames_through_opencv_and_typed_errors_for_bad_sources() {
    let (config, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(60);
    let truths: Vec<Vector2<f64>> = (0..12)
        .map(|k| Vector2::new(400.3 + 2.5 * k as f64, 380.6))
        .collect();
    let frames: Vec<Frame> = truths
        .iter()
        .map(|&p| render(&cam, &[bead_at(&cam, p, 100.0)], &mut noise))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("beads.avi");
    write_video(&path, &frames);
    let mut camera = OpencvCamera::open(
        VideoSource::parse(path.to_str().unwrap()),
        CaptureOptions::default(),
    )
    .unwrap();
    let mut tracker = Tracker::new(&config.tracker, um_per_px(&config));
    tracker.start_at(truths[0].x, truths[0].y);
    let mut last_t = -1.0;
    for (k, truth) in truths.iter().enumerate() {
        let f = camera.next_frame().unwrap();
        assert_eq!(f.seq, k as u64);
        assert!(
            f.timestamp_s > last_t,
            "timestamps increase: {} after {last_t}",
            f.timestamp_s
        );
        last_t = f.timestamp_s;
        assert_eq!((f.width, f.height), (1024, 768));
        // JPEG compression costs some precision, not the bead.
        let d = tracker.update(&f, None).unwrap();
        assert!((d.position_px() - truth).norm() < 0.5, "frame {k}: {d:?}");
    }
    let end = camera.next_frame().unwrap_err();
    assert_eq!(end.kind(), RigErrorKind::Disconnected);
    assert!(camera.ended());
    // Bad sources fail fast with a typed error, never hang.
    let missing = OpencvCamera::open(
        VideoSource::File(dir.path().join("missing.avi")),
        CaptureOptions::default(),
    );
    assert!(matches!(missing, Err(RigError::Disconnected { .. })));
    let junk = dir.path().join("junk.avi");
    std::fs::write(&junk, b"this is not a video").unwrap();
    let junk = OpencvCamera::open(VideoSource::File(junk), CaptureOptions::default());
    assert!(
        matches!(junk, Err(RigError::Disconnected { .. })),
        "{:?}",
        junk.err()
    );
    assert_eq!(VideoSource::parse("3"), VideoSource::Device(3));
    assert_eq!(
        VideoSource::parse("rtsp://10.0.0.1/cam"),
        VideoSource::Url("rtsp://10.0.0.1/cam".to_string())
    );
}

/// An MJPEG-over-HTTP server on 127.0.0.1 that sends `frames` grey frames, then holds the
/// connection open in silence (a stalled camera). Returns the URL.
fn stalling_mjpeg_stream(frames: usize) -> String {
    use opencv::prelude::*;
    use std::io::{Read, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let grey = opencv::core::Mat::new_rows_cols_with_default(
        48,
        64,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(120.0),
    )
    .unwrap();
    let mut jpeg = opencv::core::Vector::<u8>::new();
    opencv::imgcodecs::imencode(".jpg", &grey, &mut jpeg, &opencv::core::Vector::new()).unwrap();
    let jpeg = jpeg.to_vec();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for stream in listener.incoming() {
            let Ok(mut s) = stream else { return };
            let mut request = [0u8; 2048];
            let _ = s.read(&mut request);
            let _ = s.write_all(b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\n\r\n");
            for _ in 0..frames {
                let _ = write!(
                    s,
                    "--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                    jpeg.len()
                );
                let _ = s.write_all(&jpeg);
                let _ = s.write_all(b"\r\n");
            }
            let _ = s.flush();
            held.push(s);
        }
    });
    format!("http://127.0.0.1:{port}/stream.mjpg")
}

#[test]
fn a_live_stream_that_stalls_times_out_and_never_hangs() {
    // FFmpeg probes a few frames before it reports the stream open.
    let url = stalling_mjpeg_stream(8);
    let options = CaptureOptions {
        open_timeout_ms: 2000,
        frame_timeout_ms: 300,
    };
    let mut camera = OpencvCamera::open(VideoSource::parse(&url), options).unwrap();
    // Live sources drop the oldest queued frame when the reader lags: seq may skip, never
    // repeat or go back. Once the stream stalls, a read ends in an error: the reads return
    // (how fast is not asserted; a hang fails after the shared deadline).
    let (frames, error) = crate::support::returns("reading the stalling stream", move || {
        let (mut frames, mut last_seq) = (0u64, None);
        let error = loop {
            match camera.next_frame() {
                Ok(f) => {
                    assert_eq!((f.width, f.height), (64, 48));
                    assert!(
                        last_seq.is_none_or(|s| f.seq > s),
                        "seq {} after {last_seq:?}",
                        f.seq
                    );
                    last_seq = Some(f.seq);
                    frames += 1;
                    assert!(frames <= 8);
                }
                Err(e) => break e,
            }
        };
        (frames, error)
    });
    assert!(frames >= 3, "{frames} frames");
    assert_eq!(error.kind(), RigErrorKind::Timeout, "{error}");
    // A device or a stream that is not there fails at once.
    let quick = CaptureOptions {
        open_timeout_ms: 1000,
        frame_timeout_ms: 300,
    };
    for source in [
        VideoSource::Device(97),
        VideoSource::parse("http://127.0.0.1:9/none.mjpg"),
    ] {
        let e = OpencvCamera::open(source, quick).err().unwrap();
        assert_eq!(e.kind(), RigErrorKind::Disconnected, "{e}");
    }
}

#[test]
fn track_command_writes_the_csv_and_refuses_bad_input() {
    let (_, cam) = camera_with(|_| {});
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(70);
    let dir = tempfile::tempdir().unwrap();
    let frames_dir = dir.path().join("frames");
    std::fs::create_dir(&frames_dir).unwrap();
    let a = |k: usize| Vector2::new(500.2 + 3.0 * k as f64, 380.4);
    let b = Vector2::new(200.7, 200.3);
    let frames: Vec<Frame> = (0..6)
        .map(|k| {
            render(
                &cam,
                &[bead_at(&cam, a(k), 100.0), bead_at(&cam, b, 80.0)],
                &mut noise,
            )
        })
        .collect();
    let names: Vec<String> = (0..6).map(|k| format!("f{k:03}.png")).collect();
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    write_frames(&frames_dir, &names, &frames);
    let exe = env!("CARGO_BIN_EXE_microsteer");
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");
    let csv = dir.path().join("out.csv");
    let run = |args: &[&str]| {
        std::process::Command::new(exe)
            .args(["--config", config])
            .args(args)
            .output()
            .unwrap()
    };
    let out = run(&[
        "track",
        frames_dir.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("fps"), "{stdout}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("frame,id,x_px,y_px,area_px,err_px"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 6);
    for (k, row) in rows.iter().enumerate() {
        assert_eq!((row[0], row[1]), (k as f64, 0.0));
        assert!(
            (Vector2::new(row[2], row[3]) - a(k)).norm() < 0.1,
            "{row:?}"
        );
    }
    let out = run(&[
        "track",
        frames_dir.to_str().unwrap(),
        "--all",
        "--mode",
        "refined",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(text.lines().count(), 1 + 12);
    let out = run(&[
        "track",
        frames_dir.to_str().unwrap(),
        "--mode",
        "thesis",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Bad input: exit status 2 and a message naming what is wrong.
    let out = run(&["track", "/no/such/place", "--csv", csv.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/place"));
    let out = run(&[
        "track",
        frames_dir.to_str().unwrap(),
        "--mode",
        "magic",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn calibrate_command_on_a_rendered_plate() {
    let dir = tempfile::tempdir().unwrap();
    let plate = dir.path().join("plate.png");
    let cal = dir.path().join("cal.toml");
    let exe = env!("CARGO_BIN_EXE_microsteer");
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");
    let run = |args: &[&str]| {
        std::process::Command::new(exe)
            .args(["--config", config])
            .args(args)
            .output()
            .unwrap()
    };
    assert!(run(&[
        "render",
        "--scene",
        "marker-plate",
        "--out",
        plate.to_str().unwrap()
    ])
    .status
    .success());
    let out = run(&[
        "calibrate",
        "--image",
        plate.to_str().unwrap(),
        "--centre-px",
        "521,378",
        "--right-px",
        "647,381",
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t = calibration_file::load(&cal).unwrap().transform;
    // The default twin: origin (519.3, 379.9) px, 0.6 deg, 2.338 um/px.
    assert!((Vector2::from(t.origin_px) - Vector2::new(519.3, 379.9)).norm() * t.um_per_px < 0.5);
    assert!(
        (t.rotation_rad.to_degrees() - 0.6).abs() < 0.05
            && (t.um_per_px / 2.338 - 1.0).abs() < 1e-3
    );
    let out = run(&[
        "calibrate",
        "--image",
        plate.to_str().unwrap(),
        "--centre-px",
        "300,300",
        "--right-px",
        "647,381",
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not on a marker dot"));
}

#[test]
fn malformed_frames_and_predictions_never_panic() {
    let config = Config::default();
    let bad = Frame {
        width: 100,
        height: 100,
        data: vec![0; 10],
        seq: 0,
        timestamp_s: 0.0,
    };
    let mut noise = Xoshiro256PlusPlus::seed_from_u64(80);
    let random = Frame {
        width: 256,
        height: 200,
        data: (0..256 * 200).map(|_| noise.random::<u8>()).collect(),
        seq: 0,
        timestamp_s: 0.0,
    };
    let frames = [
        bad,
        Frame::filled(0, 0, 0),
        Frame::filled(3, 3, 0),
        Frame::filled(64, 64, 0),
        Frame::filled(64, 64, 255),
        Frame::filled(1024, 768, 190),
        random,
    ];
    let predictions = [
        None,
        Some(Vector2::new(f64::NAN, 1.0)),
        Some(Vector2::new(-1e9, 1e9)),
        Some(Vector2::new(10.0, 10.0)),
    ];
    for mode in [TrackerMode::Refined, TrackerMode::Thesis] {
        let mut tracker = Tracker::with_mode(&config.tracker, 2.34, mode);
        assert!(matches!(
            tracker.update(&frames[5], None),
            Err(TrackLost::NoStart)
        ));
        tracker.start_at(32.0, 32.0);
        for frame in &frames {
            for p in predictions {
                let _ = tracker.update(frame, p);
            }
            let _ = tracker.acquire(frame, None);
        }
    }
    let mut multi = MultiTracker::new(&config.tracker, 2.34);
    let mut detector = ParticleDetector::new(DetectorParams::from_config(&config.tracker, 2.34));
    for frame in &frames {
        let _ = multi.update(frame);
        let _ = detector.detect(frame);
    }
    assert!(detector.detect(&frames[0]).is_err());
    assert!(detector.detect(&frames[5]).unwrap().is_empty());
}

#[test]
fn sim_toml_spells_out_the_vision_defaults() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");
    let config = Config::load(std::path::Path::new(path)).unwrap();
    let defaults = Config::default();
    assert_eq!(config.tracker, defaults.tracker);
    assert_eq!(config.estimator, defaults.estimator);
    assert_eq!(config.calibration, defaults.calibration);
    for (text, key) in [
        (
            "[tracker]\nroi_half_width_px = 2\n",
            "tracker.roi_half_width_px",
        ),
        (
            "[tracker]\nmax_diameter_um = 10\n",
            "tracker.max_diameter_um",
        ),
        ("[tracker]\nmode = \"fancy\"\n", "fancy"),
        (
            "[estimator]\nobserver_poles = [1.2, 0.5]\n",
            "estimator.observer_poles",
        ),
        (
            "[calibration]\ndot_diameter_um = 400\n",
            "calibration.dot_diameter_um",
        ),
        ("[calibration]\nfil = \"x\"\n", "fil"),
    ] {
        let e = Config::parse(text).unwrap_err().to_string();
        assert!(e.contains(key), "{text}: {e}");
    }
}

#[test]
fn the_twin_marker_plate_scene_calibrates() {
    // Through the SimRig camera (noise from the twin's own stream), like the dashboard will.
    let config = Config::default();
    let rig = SimRig::new(&config).unwrap();
    rig.handle().set_scene(Scene::MarkerPlate);
    let truth = rig.renderer().transform();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let frame = camera.next_frame().unwrap();
    let cal = calibrate(
        &frame,
        truth.rig_to_px(Vector2::zeros()) + Vector2::new(-5.0, 2.0),
        truth.rig_to_px(Vector2::new(300.0, 0.0)) + Vector2::new(3.0, 3.0),
        &config.calibration,
        &config.tracker,
        config.camera.nominal_um_per_px,
    )
    .unwrap();
    let (offset_um, rotation_deg, scale) = calibration_errors(&cal.transform, &truth);
    assert!(
        offset_um < 0.5 && rotation_deg < 0.05 && scale < 1e-3,
        "{cal:?}"
    );
}
