//! Vision speed on simulated 1024 x 768 frames of the twin (default config: CNR 12, lensing,
//! 10 % illumination gradient, 12 % vignetting). Goals (issue 3): ROI tracking under 0.1 ms
//! per frame, full-frame detection of all particles under 3 ms.

use std::time::Duration;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use microsteer::config::{Config, TrackerMode};
use microsteer::rig::sim::SimRig;
use microsteer::rig::{Camera, VirtualClock};
use microsteer::vision::particle_detector::DetectorParams;
use microsteer::vision::{KalmanEstimator, MultiTracker, ParticleDetector, Tracker};
use nalgebra::Vector2;

fn twin_frame() -> (Config, microsteer::frame::Frame, Vector2<f64>, f64) {
    let config = Config::default();
    let rig = SimRig::new(&config).expect("twin");
    let transform = rig.renderer().transform();
    let mut camera = rig.camera(Box::new(VirtualClock::new()));
    let frame = camera.next_frame().expect("frame");
    let bead = rig.handle().beads()[0];
    let p = transform.rig_to_px(Vector2::new(bead.x_um, bead.y_um));
    (config, frame, p, transform.um_per_px)
}

fn roi_tracking(c: &mut Criterion) {
    let (config, frame, p, um_per_px) = twin_frame();
    for mode in [TrackerMode::Refined, TrackerMode::Thesis] {
        let mut tracker = Tracker::with_mode(&config.tracker, um_per_px, mode);
        tracker.start_at(p.x, p.y);
        tracker.update(&frame, None).expect("bead found");
        let prediction = Some(p + Vector2::new(1.3, -0.8));
        let name = format!("roi_tracking_{}", format!("{mode:?}").to_lowercase());
        c.bench_function(&name, |b| {
            b.iter(|| black_box(tracker.update(black_box(&frame), prediction)))
        });
    }
}

fn full_frame(c: &mut Criterion) {
    let (config, frame, _, um_per_px) = twin_frame();
    let mut detector =
        ParticleDetector::new(DetectorParams::from_config(&config.tracker, um_per_px));
    assert_eq!(detector.detect(&frame).expect("detect").len(), 5);
    c.bench_function("full_frame_detection_1024x768_5_beads", |b| {
        b.iter(|| black_box(detector.detect(black_box(&frame)).map(|d| d.len())))
    });
    let mut multi = MultiTracker::new(&config.tracker, um_per_px);
    c.bench_function("multi_tracker_update_1024x768_5_beads", |b| {
        b.iter(|| black_box(multi.update(black_box(&frame)).map(|t| t.len())))
    });
}

fn estimation(c: &mut Criterion) {
    let config = Config::default();
    let mut kalman = KalmanEstimator::for_rig(
        &config.estimator,
        &config.particle,
        &config.water,
        &config.coils,
    );
    kalman.update(Vector2::zeros(), 0.05).expect("start");
    let force = Vector2::new(1e-10, -2e-10);
    let mut x = 0.0;
    c.bench_function("kalman_predict_and_update", |b| {
        b.iter(|| {
            x += 0.01;
            kalman.predict(force, 1.0 / 30.0).expect("predict");
            black_box(kalman.update(Vector2::new(x, 0.0), 0.05).ok())
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(40).measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
    targets = roi_tracking, full_frame, estimation
}
criterion_main!(benches);
