//! The synthetic camera: geometry and pixel convention, edges without bias, noise at the
//! configured contrast-to-noise ratio, illumination, lensing, the marker plate, image files.
//! All frames here are simulated.

use microsteer::config::{Config, SimCameraConfig};
use microsteer::frame::Frame;
use microsteer::rig::image_file::{read_image, write_image};
use microsteer::rig::sim::{Disc, SyntheticCamera, Travel, TRAVEL_POINTS};
use nalgebra::Vector2;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

/// Flat illumination: no gradient, no vignetting.
fn flat() -> SimCameraConfig {
    SimCameraConfig {
        illumination_gradient: 0.0,
        vignetting: 0.0,
        ..SimCameraConfig::default()
    }
}

fn camera(sim: &SimCameraConfig) -> SyntheticCamera {
    SyntheticCamera::new(&Config::default().camera, sim)
}

fn render(cam: &SyntheticCamera, discs: &[Disc], seed: Option<u64>) -> Frame {
    let mut frame = Frame::filled(0, 0, 0);
    let mut rng = seed.map(Xoshiro256PlusPlus::seed_from_u64);
    cam.render(
        discs,
        rng.as_mut().map(|r| r as &mut dyn rand::RngCore),
        &mut frame,
    );
    frame
}

/// Darkness-weighted centroid in a square window [px], against an empty reference frame.
fn dark_centroid(img: &Frame, empty: &Frame, around: Vector2<f64>, half: i64) -> Vector2<f64> {
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for v in (around.y as i64 - half)..=(around.y as i64 + half) {
        for u in (around.x as i64 - half)..=(around.x as i64 + half) {
            let (u, v) = (u as u32, v as u32);
            let w = empty.at(u, v) as f64 - img.at(u, v) as f64;
            sw += w;
            sx += w * (u as f64 + 0.5);
            sy += w * (v as f64 + 0.5);
        }
    }
    Vector2::new(sx / sw, sy / sw)
}

#[test]
fn a_disc_is_drawn_where_it_is_to_a_hundredth_of_a_pixel() {
    let sim = SimCameraConfig {
        lensing: false,
        ..flat()
    };
    let cam = camera(&sim);
    let empty = render(&cam, &[], None);
    for (k, &(u, v)) in [
        (100.5, 200.5),
        (300.25, 411.8),
        (700.9, 95.13),
        (512.0, 384.0),
    ]
    .iter()
    .enumerate()
    {
        let disc = Disc {
            centre_px: Vector2::new(u, v),
            radius_px: 18.0 + k as f64 * 2.3,
            contrast: 0.55,
            lens: None,
            travel: Travel::NONE,
        };
        let img = render(&cam, &[disc], None);
        let c = dark_centroid(&img, &empty, disc.centre_px, 30);
        assert!(
            (c - disc.centre_px).norm() < 0.01,
            "{c:?} vs {:?}",
            disc.centre_px
        );
    }
    // Pixel convention: centre (100.5, 200.5) is the centre of pixel (100, 200), the darkest.
    let disc = Disc {
        centre_px: Vector2::new(100.5, 200.5),
        radius_px: 3.0,
        contrast: 0.9,
        lens: None,
        travel: Travel::NONE,
    };
    let img = render(&cam, &[disc], None);
    let darkest = (95..106)
        .flat_map(|u| (195..206).map(move |v| (u, v)))
        .min_by_key(|&(u, v)| img.at(u, v))
        .unwrap();
    assert_eq!(darkest, (100, 200));
    assert_eq!(
        img.at(99, 200),
        img.at(101, 200),
        "symmetric about the pixel centre"
    );
}

#[test]
fn beads_land_at_the_true_pose_of_the_camera() {
    let sim = SimCameraConfig {
        lensing: false,
        ..flat()
    };
    let cam = camera(&sim);
    let t = cam.transform();
    assert!((t.origin_px[0] - (512.0 + sim.offset_x_px)).abs() < 1e-12);
    assert!((t.rotation_rad - sim.rotation_deg.to_radians()).abs() < 1e-15);
    let empty = render(&cam, &[], None);
    let p = Vector2::new(412.0, -233.0);
    let img = render(&cam, &[cam.bead_disc(p, 50.0)], None);
    let expected = t.rig_to_px(p);
    let c = dark_centroid(&img, &empty, expected, 30);
    assert!((c - expected).norm() < 0.01);
    // A 100 um bead is 100 / 2.338 = 42.8 px across.
    assert!((cam.bead_disc(p, 50.0).radius_px * 2.0 - 100.0 / 2.338).abs() < 1e-9);
}

#[test]
fn noise_has_the_configured_contrast_to_noise_ratio() {
    for cnr in [4.0, 12.0, 24.0] {
        let sim = SimCameraConfig {
            contrast_to_noise: cnr,
            ..flat()
        };
        let cam = camera(&sim);
        let img = render(&cam, &[], Some(9));
        let n = img.data.len() as f64;
        let mean = img.mean();
        let var = img
            .data
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        let sigma = var.sqrt();
        let contrast = sim.background_dn * sim.particle_contrast;
        let measured = contrast / sigma;
        // Quantisation adds 1/12 DN^2, noticeable only at the highest CNR.
        assert!(
            (measured / cnr - 1.0).abs() < 0.03,
            "CNR {cnr}: measured {measured}"
        );
        assert!((mean - sim.background_dn).abs() < 0.2, "mean {mean}");
        assert!((cam.background_noise_dn() - contrast / cnr).abs() < 1e-4);
    }
}

#[test]
fn shot_noise_makes_dark_areas_quieter() {
    let sim = SimCameraConfig {
        shot_noise_fraction: 0.9,
        ..flat()
    };
    let cam = camera(&sim);
    let dark = Disc {
        centre_px: Vector2::new(512.0, 384.0),
        radius_px: 120.0,
        contrast: 0.8,
        lens: None,
        travel: Travel::NONE,
    };
    let img = render(&cam, &[dark], Some(4));
    let spread = |u0: u32, v0: u32| {
        let vals: Vec<f64> = (u0..u0 + 40)
            .flat_map(|u| (v0..v0 + 40).map(move |v| (u, v)))
            .map(|(u, v)| img.at(u, v) as f64)
            .collect();
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        (vals.iter().map(|x| (x - m).powi(2)).sum::<f64>() / vals.len() as f64).sqrt()
    };
    let (inside, outside) = (spread(492, 364), spread(20, 20));
    // Variance read^2 + k S: at 20 % of the background level with 90 % shot share,
    // sigma drops to sqrt(0.1 + 0.9 * 0.2) = 0.53 of the background's.
    assert!(
        (inside / outside - 0.53).abs() < 0.06,
        "{inside} vs {outside}"
    );
}

#[test]
fn illumination_gradient_and_vignetting() {
    let sim = SimCameraConfig {
        illumination_gradient: 0.6, // +-30 %
        illumination_gradient_deg: 0.0,
        vignetting: 0.0,
        ..SimCameraConfig::default()
    };
    let cam = camera(&sim);
    let img = render(&cam, &[], None);
    let column_mean = |u: u32| (0..768).map(|v| img.at(u, v) as f64).sum::<f64>() / 768.0;
    let expected = |u: f64| sim.background_dn * (1.0 + 0.6 * ((u + 0.5 - 512.0) / 1024.0));
    assert!(
        (column_mean(0) - expected(0.0)).abs() < 0.6,
        "{}",
        column_mean(0)
    );
    assert!((column_mean(1023) - expected(1023.0)).abs() < 0.6);

    let vignetted = camera(&SimCameraConfig {
        illumination_gradient: 0.0,
        vignetting: 0.12,
        ..SimCameraConfig::default()
    });
    let img = render(&vignetted, &[], None);
    let (centre, corner) = (img.at(512, 384) as f64, img.at(0, 0) as f64);
    assert!((corner / centre - 0.88).abs() < 0.01, "{corner} / {centre}");
}

#[test]
fn beads_have_a_bright_lensing_centre_when_asked() {
    let cam = camera(&flat());
    let disc = cam.bead_disc(Vector2::zeros(), 50.0);
    let img = render(&cam, &[disc], None);
    let (u, v) = (disc.centre_px.x as u32, disc.centre_px.y as u32);
    let centre = img.at(u, v);
    let body = img.at(u + (0.6 * disc.radius_px) as u32, v);
    let background = img.at(u + (2.0 * disc.radius_px) as u32, v);
    assert!(centre as f64 > body as f64 + 0.4 * (background as f64 - body as f64));
    assert!(body < background);
}

#[test]
fn marker_plate_dots_sit_three_hundred_um_apart() {
    let config = Config::default();
    let sim = SimCameraConfig {
        lensing: false,
        ..flat()
    };
    let cam = camera(&sim);
    let discs = cam.marker_plate_discs(&config.sim.marker_plate);
    assert_eq!(discs.len(), 5);
    let empty = render(&cam, &[], None);
    let img = render(&cam, &discs, None);
    let t = cam.transform();
    let centre = dark_centroid(&img, &empty, t.rig_to_px(Vector2::zeros()), 25);
    let right = dark_centroid(&img, &empty, t.rig_to_px(Vector2::new(300.0, 0.0)), 25);
    assert!((centre - t.rig_to_px(Vector2::zeros())).norm() < 0.01);
    let spacing_px = (right - centre).norm();
    assert!(
        (spacing_px - 300.0 / sim.um_per_px).abs() < 0.02,
        "{spacing_px}"
    );
    // The right dot is to the right and, with the camera turned 0.6 degrees counter-clockwise,
    // slightly up in the image.
    let angle = (-(right.y - centre.y))
        .atan2(right.x - centre.x)
        .to_degrees();
    assert!((angle - sim.rotation_deg).abs() < 0.01, "{angle}");
}

#[test]
fn frames_round_trip_through_png() {
    let cam = camera(&SimCameraConfig::default());
    let frame = render(
        &cam,
        &[cam.bead_disc(Vector2::new(10.0, 20.0), 50.0)],
        Some(1),
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.png");
    let path = path.to_str().unwrap();
    write_image(path, &frame).unwrap();
    let back = read_image(path).unwrap();
    assert_eq!((back.width, back.height), (1024, 768));
    assert!(back.data == frame.data);
    let err = read_image(dir.path().join("missing.png").to_str().unwrap()).unwrap_err();
    assert!(err.to_string().contains("missing.png"));
}

/// Issue 15, harder twin: motion blur smears a moving bead along its travel during the
/// exposure; its dark centroid lies half way along.
#[test]
fn a_smeared_disc_is_centred_half_way_along_its_travel() {
    let cam = camera(&flat());
    let empty = render(&cam, &[], None);
    let still = Disc {
        centre_px: Vector2::new(300.5, 200.5),
        radius_px: 20.0,
        contrast: 0.55,
        lens: None,
        travel: Travel::NONE,
    };
    let moving = Disc {
        travel: Travel::straight(Vector2::new(8.0, 0.0)),
        ..still
    };
    let img = render(&cam, &[moving], None);
    let c = dark_centroid(&img, &empty, still.centre_px, 40);
    assert!((c - Vector2::new(296.5, 200.5)).norm() < 0.05, "{c:?}");
    // Darker in the middle of its travel than at its end's far edge would be for a still disc.
    assert!(img.at(297, 200) < 150);
}

/// Found by the estimator's blur model: the twin smeared a bead evenly between where it was
/// when the exposure opened and where it ended, also when it only started to move half way
/// through. The image is the mean over the exposure's time: still for the first half at 8 px
/// back, then moving to the end, the centroid lies 6 px back, not 4.
#[test]
fn a_bead_that_starts_moving_during_the_exposure_is_imaged_as_the_mean_over_time() {
    let cam = camera(&flat());
    let empty = render(&cam, &[], None);
    let half = (TRAVEL_POINTS - 1) / 2;
    let travel = Travel(std::array::from_fn(|k| {
        if k <= half {
            Vector2::new(-8.0, 0.0)
        } else {
            Vector2::new(-8.0 * (1.0 - (k - half) as f64 / half as f64), 0.0)
        }
    }));
    let disc = Disc {
        centre_px: Vector2::new(300.5, 200.5),
        radius_px: 20.0,
        contrast: 0.55,
        lens: None,
        travel,
    };
    let img = render(&cam, &[disc], None);
    let c = dark_centroid(&img, &empty, disc.centre_px, 40);
    assert!((c - Vector2::new(294.5, 200.5)).norm() < 0.05, "{c:?}");
}
