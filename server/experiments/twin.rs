//! How hard the twin is: how its plant differs from the controller's model, its delays, blur
//! and timing, the other beads, the water, and what the loop is told of all this (issues 15
//! and 25). Each part becomes config overrides (`runner::overrides`), printed by `reproduce`.

use serde::Serialize;

/// The twin a run faces. The first group is always applied; the `Option`s, when `None`, leave
/// the `--config` file's own setting (so the default suite is unchanged by them).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Twin {
    /// `sim.plant.alpha_error`: plant alpha relative to the model's, minus 1.
    pub alpha_error: f64,
    /// `sim.plant.diameter_error`.
    pub diameter_error: f64,
    /// `sim.plant.coil_offset_um` [um].
    pub coil_offset_um: f64,
    /// `sim.plant.field_scale_error`.
    pub field_scale_error: f64,
    /// `sim.timing.actuation_delay_frames` [loop periods].
    pub delay_frames: f64,
    /// `sim.timing.processing_delay_s` [s].
    pub processing_delay_s: f64,
    /// `sim.timing.exposure_s` [s].
    pub exposure_s: f64,
    /// `sim.extra_particles`: other beads in view.
    pub extra_beads: usize,
    /// What the loop is told of the actuation delay, relative to the true one
    /// (`estimator.actuation_delay_s` and the follower's reaction time): 1 is told exactly.
    pub told_delay_factor: f64,
    /// `sim.plant.force_factor`: the plant's force over the model's.
    pub force_factor: Option<f64>,
    /// `sim.plant.diameter_sigma`.
    pub diameter_sigma: Option<f64>,
    /// `sim.plant.coil_gain_sigma`.
    pub coil_gain_sigma: Option<f64>,
    /// `sim.plant.coil_tilt_sigma_deg` [deg].
    pub coil_tilt_sigma_deg: Option<f64>,
    /// `sim.plant.coil_offset_sigma_um` [um].
    pub coil_offset_sigma_um: Option<f64>,
    /// The world's drift (`sim.disturbances.drift_sigma_um_s`, `drift_correlation_s`); the
    /// estimator keeps `[estimator]`'s: it is not told [um/s, s].
    pub drift: Option<(f64, f64)>,
    /// `sim.disturbances.flow_vortex_um_s` and `flow_shear_per_s`.
    pub flow: Option<(f64, f64)>,
    /// `sim.hydrodynamic_coupling`.
    pub hydrodynamic_coupling: Option<bool>,
    /// `sim.floor.sunk`.
    pub sunk: Option<bool>,
    /// `sim.timing.jitter_s` [s] and `drop_fraction`.
    pub camera_timing: Option<(f64, f64)>,
    /// `sim.thermal.enabled` with `start_rise_k` [K].
    pub heating: Option<f64>,
}

impl Twin {
    /// The harder twin's defaults: alpha -15 %, bead diameter +5 %, coils 300 um off, field
    /// -5 %, actuation one frame plus 5 ms after exposure, 10 ms exposure, 4 other beads; the
    /// loop told its delay and exposure exactly.
    pub fn harder() -> Twin {
        Twin {
            alpha_error: -0.15,
            diameter_error: 0.05,
            coil_offset_um: 300.0,
            field_scale_error: -0.05,
            delay_frames: 1.0,
            processing_delay_s: 0.005,
            exposure_s: 0.01,
            extra_beads: 4,
            ..Twin::easy()
        }
    }

    /// The plant is the controller's model, no delay, no blur, the steered bead alone.
    pub fn easy() -> Twin {
        Twin {
            alpha_error: 0.0,
            diameter_error: 0.0,
            coil_offset_um: 0.0,
            field_scale_error: 0.0,
            delay_frames: 0.0,
            processing_delay_s: 0.0,
            exposure_s: 0.0,
            extra_beads: 0,
            told_delay_factor: 1.0,
            force_factor: None,
            diameter_sigma: None,
            coil_gain_sigma: None,
            coil_tilt_sigma_deg: None,
            coil_offset_sigma_um: None,
            drift: None,
            flow: None,
            hydrodynamic_coupling: None,
            sunk: None,
            camera_timing: None,
            heating: None,
        }
    }

    /// The true exposure-to-actuation delay at `rate_hz` [s].
    pub fn delay_s(&self, rate_hz: f64) -> f64 {
        self.delay_frames / rate_hz + self.processing_delay_s
    }

    /// The config settings of the twin's optional parts that are set (dotted key, value, why).
    pub fn optional_overrides(&self) -> Vec<(&'static str, serde_json::Value, &'static str)> {
        use serde_json::json;
        let mut o = Vec::new();
        let mut put = |key, value, why| o.push((key, value, why));
        if let Some(f) = self.force_factor {
            put(
                "sim.plant.force_factor",
                json!(f),
                "twin: the plant's force over the model's",
            );
        }
        if let Some(s) = self.diameter_sigma {
            put(
                "sim.plant.diameter_sigma",
                json!(s),
                "twin: the steered bead's diameter spread (seeded)",
            );
        }
        if let Some(s) = self.coil_gain_sigma {
            put(
                "sim.plant.coil_gain_sigma",
                json!(s),
                "twin: per-coil gain spread (seeded)",
            );
        }
        if let Some(s) = self.coil_tilt_sigma_deg {
            put(
                "sim.plant.coil_tilt_sigma_deg",
                json!(s),
                "twin: per-coil in-plane tilt spread (seeded)",
            );
        }
        if let Some(s) = self.coil_offset_sigma_um {
            put(
                "sim.plant.coil_offset_sigma_um",
                json!(s),
                "twin: per-coil offset spread per axis (seeded)",
            );
        }
        if let Some((sigma, tau)) = self.drift {
            put(
                "sim.disturbances.drift_sigma_um_s",
                json!(sigma),
                "twin: the world's drift (the estimator keeps its own)",
            );
            put(
                "sim.disturbances.drift_correlation_s",
                json!(tau),
                "twin: the world's drift correlation time (the estimator keeps its own)",
            );
        }
        if let Some((vortex, shear)) = self.flow {
            put(
                "sim.disturbances.flow_vortex_um_s",
                json!(vortex),
                "twin: a slow vortex in the surface flow",
            );
            put(
                "sim.disturbances.flow_shear_per_s",
                json!(shear),
                "twin: a flow gradient",
            );
        }
        if let Some(on) = self.hydrodynamic_coupling {
            put(
                "sim.hydrodynamic_coupling",
                json!(on),
                "twin: moving beads entrain the water at the others",
            );
        }
        if let Some(on) = self.sunk {
            put(
                "sim.floor.sunk",
                json!(on),
                "twin: the steered bead lies on the floor",
            );
        }
        if let Some((jitter, drops)) = self.camera_timing {
            put(
                "sim.timing.jitter_s",
                json!(jitter),
                "twin: camera timing jitter (the loop is not told)",
            );
            put(
                "sim.timing.drop_fraction",
                json!(drops),
                "twin: dropped frames",
            );
        }
        if let Some(rise) = self.heating {
            put(
                "sim.thermal.enabled",
                json!(true),
                "twin: coil heating warms the water",
            );
            put(
                "sim.thermal.start_rise_k",
                json!(rise),
                "twin: the water starts warmer (earlier runs of the session)",
            );
        }
        o
    }
}
