//! `[loop]`: the control loop's rate, fault limits and streaming.

use serde::{Deserialize, Serialize};

use crate::params::{count_in, in_range, positive, ParamError, ParamResult};

/// The control loop.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Ticks per second; the twin's camera delivers one frame per tick [Hz]. Default 30.
    pub rate_hz: f64,
    /// A driving mode falls back to idle with a latched fault when the bead has been lost for
    /// this long [s]. Default 0.5.
    pub lost_track_limit_s: f64,
    /// A tick overruns when its processing takes longer than this many loop periods. Default 1.5.
    pub overrun_factor: f64,
    /// Consecutive overruns that latch a fault. Default 5.
    pub overrun_limit: u32,
    /// Frames per second streamed to the dashboard at most [Hz]. Default 30.
    pub stream_fps: f64,
    /// JPEG quality of the streamed frames (1-100). Default 80.
    pub jpeg_quality: u32,
    /// Detect every bead in the frame (for the particle list) every this many ticks. Default 1.
    pub detect_all_every: u32,
    /// Real-time (SCHED_FIFO) priority of the loop thread, 1-99, so a busy machine does not
    /// delay its ticks; 0 keeps normal scheduling. Needs CAP_SYS_NICE (or an rtprio limit);
    /// without it the loop runs at normal priority and says so. Default 20.
    pub realtime_priority: u32,
    /// How late a camera frame may be, past the one loop period it takes, before the camera
    /// counts as stalled: the coils are zeroed and a camera fault latches, while the loop keeps
    /// its period. With serial coils, one period plus this stays below the firmware's watchdog
    /// (`serial.firmware_watchdog_ms`), so the loop acts before the firmware has to [ms].
    /// Default 400.
    pub frame_deadline_ms: u64,
    /// Schedule the path follower's cruise speed by the force-authority map (issue 14 item 4):
    /// along each segment, at most the margin times the slowest speed the coils give in its
    /// direction anywhere on it. The map is computed once, off the loop, when the server
    /// starts; until it is ready (and with false) the follower is limited only by the force
    /// where the bead is. Default true.
    pub speed_schedule: bool,
    /// Mode jog (a gamepad's stick on the page, `PUT /api/v1/jog`): the fastest velocity
    /// through the water a jog demand may ask for; a faster one is refused, naming this key
    /// [um/s]. Default 150 (about 64 px/s at the nominal 2.34 um/px).
    pub jog_max_speed_um_s: f64,
    /// A jog demand lasts this long on the loop's clock unless the operator sends it again;
    /// then the demand is zero and so are the coils (a lost page does not keep the bead
    /// moving) [s]. Default 0.5 (the page refreshes it ten times a second).
    pub jog_timeout_s: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            rate_hz: 30.0,
            lost_track_limit_s: 0.5,
            overrun_factor: 1.5,
            overrun_limit: 5,
            stream_fps: 30.0,
            jpeg_quality: 80,
            detect_all_every: 1,
            realtime_priority: 20,
            frame_deadline_ms: 400,
            speed_schedule: true,
            jog_max_speed_um_s: 150.0,
            jog_timeout_s: 0.5,
        }
    }
}

impl LoopConfig {
    pub fn validate(&self) -> ParamResult {
        let rate = self.rate_hz;
        if !(rate.is_finite() && (0.1..=10_000.0).contains(&rate)) {
            return Err(ParamError::new(
                "rate_hz",
                format!("must be between 0.1 and 10000 Hz, got {rate}"),
            ));
        }
        positive("lost_track_limit_s", self.lost_track_limit_s)?;
        if !(self.overrun_factor.is_finite() && self.overrun_factor >= 1.0) {
            return Err(ParamError::new(
                "overrun_factor",
                format!("must be at least 1, got {}", self.overrun_factor),
            ));
        }
        count_in("overrun_limit", self.overrun_limit as usize, 1, 10_000)?;
        positive("stream_fps", self.stream_fps)?;
        count_in("jpeg_quality", self.jpeg_quality as usize, 1, 100)?;
        count_in(
            "frame_deadline_ms",
            self.frame_deadline_ms as usize,
            1,
            60_000,
        )?;
        count_in(
            "detect_all_every",
            self.detect_all_every as usize,
            1,
            100_000,
        )?;
        in_range("jog_max_speed_um_s", self.jog_max_speed_um_s, 1e-3, 1e5)?;
        in_range("jog_timeout_s", self.jog_timeout_s, 0.01, 5.0)
    }
}
