//! `microsteer track`: track beads in a video file or an image folder and write every detection
//! as CSV.

use std::io::Write;
use std::path::{Path, PathBuf};

use microsteer::config::{Config, TrackerMode};
use microsteer::rig::image_folder_camera::ImageFolderCamera;
use microsteer::rig::opencv_camera::{CaptureOptions, OpencvCamera, VideoSource};
use microsteer::rig::{Camera, RigError};
use microsteer::vision::marker_calibration::TransformSource;
use microsteer::vision::{MultiTracker, Tracker};

use super::{load_config, parse, usage};

#[derive(clap::Args)]
pub struct TrackArgs {
    /// A video file, or a folder of images (taken in file-name order).
    path: PathBuf,
    /// thesis or refined (default: tracker.mode of the config).
    #[arg(long)]
    mode: Option<TrackerMode>,
    /// Every bead, with stable track ids (default: one bead, id 0).
    #[arg(long)]
    all: bool,
    /// The CSV file to write.
    #[arg(long)]
    csv: PathBuf,
    /// Start the single-bead tracker at X,Y [px] (default: the bead nearest the centre of
    /// the first frame).
    #[arg(long, value_parser = parse::point_px)]
    start_px: Option<[f64; 2]>,
}

/// Open a video file or an image folder as a camera.
fn open_recording(config: &Config, path: &Path) -> anyhow::Result<Box<dyn Camera>> {
    if path.is_dir() {
        let folder = ImageFolderCamera::open(path, config.control_loop.rate_hz)
            .map_err(|e| usage(e.to_string()))?;
        Ok(Box::new(folder))
    } else if path.is_file() {
        let video = OpencvCamera::open(
            VideoSource::File(path.to_path_buf()),
            CaptureOptions::default(),
        )
        .map_err(|e| {
            usage(format!(
                "{e} (not a video file OpenCV can read, nor an image folder)"
            ))
        })?;
        Ok(Box::new(video))
    } else {
        Err(usage(format!(
            "{}: no such video file or image folder",
            path.display()
        )))
    }
}

/// Whether a camera error means a recording has simply ended.
fn recording_ended(error: &RigError) -> bool {
    matches!(error, RigError::Disconnected { reason, .. } if reason.starts_with("end of"))
}

pub fn run(args: TrackArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let config = load_config(config)?;
    let TrackArgs {
        path,
        mode,
        all,
        csv,
        start_px,
    } = args;
    let (transform, source) = microsteer::config::calibration_file::load_transform(&config)
        .map_err(|e| usage(e.to_string()))?;
    let mode = mode.unwrap_or(config.tracker.mode);
    let mut camera = open_recording(&config, &path)?;
    let file = std::fs::File::create(&csv)
        .map_err(|e| usage(format!("cannot write {}: {e}", csv.display())))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(out, "frame,id,x_px,y_px,area_px,err_px")?;
    let mut tracker = Tracker::with_mode(&config.tracker, transform.um_per_px, mode);
    let mut multi = MultiTracker::new(&config.tracker, transform.um_per_px);
    let (mut frames, mut rows, mut lost) = (0u64, 0u64, 0u64);
    let mut tracking_s = 0.0;
    let started = std::time::Instant::now();
    loop {
        let frame = match camera.next_frame() {
            Ok(frame) => frame,
            Err(e) if recording_ended(&e) => break,
            Err(e) => return Err(anyhow::Error::new(e).context(format!("reading frame {frames}"))),
        };
        let t = std::time::Instant::now();
        if all {
            let tracks = multi.update(&frame)?;
            tracking_s += t.elapsed().as_secs_f64();
            for track in tracks.iter().filter(|t| t.misses == 0) {
                let d = &track.detection;
                writeln!(
                    out,
                    "{frames},{},{:.4},{:.4},{:.1},{:.4}",
                    track.id, d.x_px, d.y_px, d.area_px, d.err_px
                )?;
                rows += 1;
            }
        } else {
            let result = if frames == 0 {
                match start_px {
                    Some([x, y]) => {
                        tracker.start_at(x, y);
                        tracker.update(&frame, None)
                    }
                    None => tracker.acquire(&frame, None),
                }
            } else {
                tracker.update(&frame, None)
            };
            tracking_s += t.elapsed().as_secs_f64();
            match result {
                Ok(d) => {
                    writeln!(
                        out,
                        "{frames},0,{:.4},{:.4},{:.1},{:.4}",
                        d.x_px, d.y_px, d.area_px, d.err_px
                    )?;
                    rows += 1;
                }
                Err(_) => lost += 1,
            }
        }
        frames += 1;
    }
    out.flush()?;
    let total_s = started.elapsed().as_secs_f64();
    let calibration = match source {
        TransformSource::Calibrated(p) => format!("calibration {}", p.display()),
        TransformSource::Nominal => "nominal scale (no calibration file)".to_string(),
    };
    println!(
        "{frames} frames, {rows} detections{}, {mode:?} mode{}, {} um/px ({calibration})",
        if all {
            String::new()
        } else {
            format!(", {lost} frames lost")
        },
        if all { ", all particles" } else { "" },
        transform.um_per_px
    );
    println!(
        "{:.1} fps tracking ({:.3} ms per frame), {:.1} fps including decoding; wrote {}",
        frames as f64 / tracking_s.max(1e-9),
        tracking_s * 1e3 / (frames.max(1)) as f64,
        frames as f64 / total_s.max(1e-9),
        csv.display()
    );
    Ok(())
}
