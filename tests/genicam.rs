//! GenICam cameras through Aravis, against Aravis's own simulated GigE Vision camera on the
//! loopback interface: the stock `arv-fake-gv-camera-0.8` (Debian `aravis-tools`, installed by
//! `make test`) for what its picture shows in closed form (its diagonal ramp), and the same
//! camera in this process showing the twin's bead (`rig::genicam_fake`) for tracking.
//!
//! GigE Vision control is UDP port 3956 on the camera's address, one per machine on 127.0.0.1:
//! every test here holds [`loopback_camera_port`] (a file lock, so other test processes on
//! the machine wait too) while a camera runs. No test broadcasts: each names its camera by
//! address (`genicam.device_id = "127.0.0.1"`), which Aravis reaches by unicast.

use std::os::unix::io::AsRawFd;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use microsteer::config::{Config, GenicamConfig};
use microsteer::frame::Frame;
use microsteer::rig::genicam_camera::{GenicamCamera, GenicamError};
use microsteer::rig::genicam_fake::FakeGigECamera;
use microsteer::rig::sim::SyntheticCamera;
use microsteer::rig::{Camera, RigErrorKind};
use nalgebra::Vector2;
use rand::SeedableRng;

use crate::served::Served;
use crate::support::wait_until;

/// The loopback GigE Vision port, held while a fake camera runs.
pub struct LoopbackCameraPort(#[allow(dead_code)] std::fs::File);

/// Wait for the loopback camera port (another test, here or in another process, may hold it).
pub fn loopback_camera_port() -> LoopbackCameraPort {
    let path = std::env::temp_dir().join("microsteer-gige-loopback-3956.lock");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // SAFETY: flock on a descriptor this function owns; it blocks until the lock is free.
    let locked = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) };
    assert_eq!(locked, 0, "flock {}", path.display());
    LoopbackCameraPort(file)
}

/// The camera answers its address (it opens; it is closed again at once).
pub fn camera_answers() -> bool {
    aravis::Camera::new(Some("127.0.0.1")).is_ok()
}

/// `arv-fake-gv-camera-0.8 -i 127.0.0.1`, killed on drop.
pub struct StockFakeCamera {
    child: Child,
    _port: LoopbackCameraPort,
}

impl StockFakeCamera {
    pub fn start() -> StockFakeCamera {
        let port = loopback_camera_port();
        let child = Command::new("arv-fake-gv-camera-0.8")
            .args(["-i", "127.0.0.1"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| {
                panic!("arv-fake-gv-camera-0.8 (Debian aravis-tools; `make test` installs it): {e}")
            });
        let camera = StockFakeCamera { child, _port: port };
        wait_until("arv-fake-gv-camera-0.8 to answer on 127.0.0.1", || {
            camera_answers().then_some(())
        });
        camera
    }

    /// Stop it: the camera is gone.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for StockFakeCamera {
    fn drop(&mut self) {
        self.kill();
    }
}

fn settings(f: impl FnOnce(&mut GenicamConfig)) -> GenicamConfig {
    let mut s = GenicamConfig {
        device_id: "127.0.0.1".into(),
        ..GenicamConfig::default()
    };
    f(&mut s);
    s
}

fn open(s: &GenicamConfig, size: (u32, u32)) -> Result<GenicamCamera, GenicamError> {
    GenicamCamera::open(s, 20.0, size, Duration::from_secs(10))
}

/// The offset `k` for which every pixel is Aravis's ramp `floor(((x + y + k) % 255) * scale)`
/// (arvfakecamera.c, Mono8; `scale` = 1 + gain + log10(exposure / 10 ms)), if there is one.
fn ramp8_offset(f: &Frame, scale: f64) -> Option<u64> {
    (0..255u64).find(|k| {
        (0..f.height).all(|y| {
            (0..f.width).all(|x| {
                let v = ((x as u64 + y as u64 + k) % 255) as f64 * scale;
                f.at(x, y) == v.clamp(0.0, 255.0) as u8
            })
        })
    })
}

/// As [`ramp8_offset`] for Mono16, `(256 x + 256 k + 256 y) % 65535`, read back at 8 bits
/// (rounded, value x 255 / 65535).
fn ramp16_offset(f: &Frame) -> Option<u64> {
    let eight = |v: u64| ((v * 255 + 32767) / 65535) as u8;
    (0..65535u64).find(|k| {
        (0..f.height).all(|y| {
            (0..f.width).all(|x| f.at(x, y) == eight((256 * (x as u64 + y as u64 + k)) % 65535))
        })
    })
}

#[test]
fn the_stock_fake_camera_delivers_its_ramp_as_set_and_a_lost_camera_is_an_error() {
    let mut fake = StockFakeCamera::start();
    // A ROI and a doubled exposure, read back and visible in the picture.
    let s = settings(|s| {
        s.roi = vec![16, 8, 128, 64];
        s.exposure_us = 20_000.0;
        s.frame_rate_hz = 20.0;
    });
    let mut cam = open(&s, (128, 64)).unwrap();
    let set = cam.settings().clone();
    assert_eq!(
        (set.vendor.as_str(), set.model.as_str()),
        ("Aravis", "Fake"),
        "{set:?}"
    );
    assert_eq!((set.width, set.height), (128, 64));
    assert_eq!(set.pixel_format, "Mono8");
    assert_eq!(set.exposure_us, 20_000.0);
    assert_eq!(set.frame_rate_hz, Some(20.0));
    let scale = 1.0 + (2.0f64).log10();
    let frames: Vec<Frame> = (0..3).map(|_| cam.next_frame().unwrap()).collect();
    let mut last: Option<(u64, f64, u64)> = None;
    for f in &frames {
        assert_eq!((f.width, f.height), (128, 64));
        let k = ramp8_offset(f, scale)
            .unwrap_or_else(|| panic!("frame {} is not the ramp at scale {scale}", f.seq));
        if let Some((seq, t, k0)) = last {
            assert!(f.seq > seq && f.timestamp_s > t, "{} after {seq}", f.seq);
            // The ramp moves by one per frame the camera sends: the frame count the camera's
            // ids give is the one its pictures show.
            assert_eq!(
                (k + 255 - k0) % 255,
                (f.seq - seq) % 255,
                "seq {seq} -> {}",
                f.seq
            );
        }
        last = Some((f.seq, f.timestamp_s, k));
    }
    drop(cam);
    // Mono16 at 10 ms (scale 1), to 8 bits by its depth.
    let s16 = settings(|s| {
        s.pixel_format = "Mono16".into();
        s.roi = vec![0, 0, 64, 32];
    });
    let mut cam = open(&s16, (64, 32)).unwrap();
    let f = cam.next_frame().unwrap();
    assert!(ramp16_offset(&f).is_some(), "not the Mono16 ramp");
    drop(cam);
    // What the camera cannot do is refused by name.
    let e = open(&settings(|s| s.pixel_format = "Mono12".into()), (512, 512))
        .err()
        .unwrap();
    assert!(
        matches!(&e, GenicamError::Setting { key, message } if key == "genicam.pixel_format" && message.contains("Mono16")),
        "{e}"
    );
    // No ROI is the whole sensor (2048 x 2048 px on this one), which [camera] must match.
    let e = open(&settings(|_| {}), (1024, 768)).err().unwrap();
    assert!(
        matches!(&e, GenicamError::Setting { key, message } if key == "camera.width_px" && message.contains("2048 x 2048")),
        "{e}"
    );
    let e = open(&settings(|s| s.roi = vec![2000, 0, 100, 100]), (100, 100))
        .err()
        .unwrap();
    assert!(
        matches!(&e, GenicamError::Setting { key, .. } if key == "genicam.roi"),
        "{e}"
    );
    // The camera goes away while frames are being read: an error the loop latches as a fault.
    let mut cam = open(&settings(|s| s.roi = vec![0, 0, 64, 64]), (64, 64)).unwrap();
    cam.next_frame().unwrap();
    fake.kill();
    let e = wait_until("the lost camera to be reported", || cam.next_frame().err());
    assert!(
        matches!(e.kind(), RigErrorKind::Timeout | RigErrorKind::Disconnected),
        "{e}"
    );
}

/// The twin's bead at a known place in a 640 x 480 picture, fresh noise each frame, each frame
/// stamped by a camera clock of its own: frame id x 50 ms from an epoch far from the host's.
fn bead_picture(centre_px: Vector2<f64>) -> Box<microsteer::rig::genicam_fake::Picture> {
    let mut config = Config::default();
    config.camera.width_px = 640;
    config.camera.height_px = 480;
    let renderer = SyntheticCamera::new(&config.camera, &config.sim.camera);
    let mut disc = renderer.bead_disc(Vector2::zeros(), config.particle.diameter_um * 0.5);
    disc.centre_px = centre_px;
    Box::new(move |frame_id, width, height, bytes_per_pixel, pixels| {
        if (width, height) == (640, 480) {
            let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(frame_id);
            let mut frame = Frame::filled(0, 0, 0);
            renderer.render(&[disc], Some(&mut rng), &mut frame);
            for (out, &v) in pixels.chunks_exact_mut(bytes_per_pixel).zip(&frame.data) {
                out.copy_from_slice(
                    &u16::from(v).wrapping_mul(257).to_le_bytes()[..bytes_per_pixel],
                );
            }
        }
        Some(CAMERA_EPOCH_NS + frame_id * FRAME_NS)
    })
}

const CAMERA_EPOCH_NS: u64 = 7_000_000_000_000;
const FRAME_NS: u64 = 50_000_000;

#[test]
fn serve_tracks_a_bead_on_a_gige_camera_with_the_cameras_timestamps_and_faults_when_it_is_lost() {
    let port = loopback_camera_port();
    let bead = Vector2::new(322.4, 236.7);
    let fake = FakeGigECamera::start("127.0.0.1", "MS01", Some(bead_picture(bead))).unwrap();
    wait_until("the fake camera to answer", || {
        camera_answers().then_some(())
    });
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("gige.toml");
    std::fs::write(
        &config,
        "[hardware]\ncamera = \"genicam\"\n\
         [camera]\nwidth_px = 640\nheight_px = 480\n\
         [genicam]\ndevice_id = \"127.0.0.1\"\nroi = [0, 0, 640, 480]\nframe_rate_hz = 20.0\n\
         [loop]\nrate_hz = 20.0\noverrun_limit = 10000\nframe_deadline_ms = 2000\n\
         [recording]\ndata_dir = \"data\"\n",
    )
    .unwrap();
    let served = Served::start(
        std::path::Path::new(env!("CARGO_BIN_EXE_microsteer")),
        &["--config", config.to_str().unwrap()],
        dir.path(),
        &[("RUST_LOG", "info")],
    );
    let status = wait_until("serve to track the bead on the GigE camera", || {
        let (code, s) = served.get_json("/api/v1/status");
        (code == 200
            && s["tracking"]["state"] == "tracking"
            && s["frame"]["seq"].as_u64() > Some(5))
        .then_some(s)
    });
    assert_eq!(status["simulated"], false, "{status}");
    assert_eq!(status["frame"]["width"], 640);
    let (x, y) = (
        status["tracking"]["x_px"].as_f64().unwrap(),
        status["tracking"]["y_px"].as_f64().unwrap(),
    );
    assert!(
        (x - bead.x).abs() < 0.3 && (y - bead.y).abs() < 0.3,
        "tracked at ({x}, {y}), drawn at {bead:?}"
    );
    // The frame's time is the camera's: 50 ms per frame id from the first frame, exactly (the
    // host's arrival times would scatter).
    let seq = status["frame"]["seq"].as_u64().unwrap();
    let t = status["frame"]["timestamp_s"].as_f64().unwrap();
    assert!(
        (t - seq as f64 * FRAME_NS as f64 * 1e-9).abs() < 1e-6,
        "frame {seq} at {t} s"
    );
    assert!(
        served.log().contains("genicam: Aravis Fake (id MS01"),
        "{}",
        served.log()
    );
    // The camera goes away: a camera fault, as for any camera.
    drop(fake);
    wait_until("a camera fault once the camera is gone", || {
        let (_, s) = served.get_json("/api/v1/status");
        s["faults"]
            .as_array()
            .is_some_and(|f| f.iter().any(|f| f["kind"] == "camera_failed"))
            .then_some(())
    });
    drop(served);
    drop(port);
}
