//! Marker-plate calibration in the loop: show the plate (coils off), refine the operator's two
//! clicks, hand the result to the caller to save, then apply it. Also the twin's fault
//! injection, the other command that acts on the rig's scene.

use nalgebra::Vector2;

use super::commands::CommandError;
use super::loop_core::{camera_bounds, LoopCore};
use super::telemetry::Resource;
use crate::control::{ControlOutput, Mode};
use crate::planning::{CombinedPlanner, PathPlanner};
use crate::rig::sim::{Scene, SimFaults};
use crate::vision::marker_calibration::{self, TransformSource};
use crate::vision::{MarkerCalibration, MultiTracker, Tracker};

impl LoopCore {
    pub fn start_calibration(&mut self) -> Result<(), CommandError> {
        self.change_mode(Mode::Idle);
        self.last.output = ControlOutput::off();
        let _ = self.coils_off();
        if let Some(sim) = &self.sim {
            sim.set_scene(Scene::MarkerPlate);
        }
        self.calibration.active = true;
        self.calibration.pending = None;
        self.bump(Resource::Calibration);
        Ok(())
    }

    pub fn submit_calibration(
        &mut self,
        centre: Vector2<f64>,
        right: Vector2<f64>,
    ) -> Result<MarkerCalibration, CommandError> {
        if !self.calibration.active {
            return Err(CommandError::conflict(
                "start the calibration first (the marker plate must be in view)",
            ));
        }
        let frame = self
            .tracking
            .last_frame
            .clone()
            .ok_or_else(|| CommandError::conflict("no frame yet"))?;
        let result = marker_calibration::calibrate(
            &frame,
            centre,
            right,
            &self.config.calibration,
            &self.config.tracker,
            self.config.camera.nominal_um_per_px,
        )
        .map_err(|e| CommandError::invalid("clicks", e.to_string()))?;
        self.calibration.pending = Some(result);
        self.bump(Resource::Calibration);
        Ok(result)
    }

    /// The calibration result an operator accepts: checked here, saved by the caller (file I/O
    /// stays off the loop thread), then applied with [`LoopCore::apply_calibration`].
    pub fn pending_calibration(&self) -> Result<MarkerCalibration, CommandError> {
        self.calibration.pending.ok_or_else(|| {
            CommandError::conflict("no calibration result to accept: submit the two clicks first")
        })
    }

    /// Use `calibration` from now on (`saved_to`: the file it was saved in, if any): trackers,
    /// estimator and planners start over on the new transform; the calibration view closes.
    pub fn apply_calibration(
        &mut self,
        calibration: MarkerCalibration,
        saved_to: Option<std::path::PathBuf>,
    ) -> Result<u64, CommandError> {
        if !self.calibration.active {
            return Err(CommandError::conflict(
                "no calibration in progress: start the calibration first",
            ));
        }
        self.calibration.transform = calibration.transform;
        self.calibration.source = match saved_to {
            Some(path) => TransformSource::Calibrated(path),
            None => TransformSource::Nominal,
        };
        let bounds = camera_bounds(&self.config, &self.calibration.transform);
        let um_per_px = self.calibration.transform.um_per_px;
        self.tracking.tracker = Tracker::new(&self.config.tracker, um_per_px);
        self.tracking.multi = MultiTracker::new(&self.config.tracker, um_per_px);
        self.tracking.estimator.reset();
        self.reset_identification();
        self.tracking.last_detection = None;
        if let Ok(p) = CombinedPlanner::new(&self.config.planning, &self.config.rig, bounds) {
            self.steering.replace_planner(p);
        }
        if let Ok(p) = PathPlanner::from_settings(&self.config.planning, &self.config.rig, bounds) {
            self.path_planner = p;
            self.refresh_time_model();
        }
        self.end_calibration();
        Ok(self.bump(Resource::Calibration))
    }

    pub(super) fn end_calibration(&mut self) {
        if let Some(sim) = &self.sim {
            sim.set_scene(Scene::Particles);
        }
        if self.calibration.active {
            self.calibration.active = false;
            self.calibration.pending = None;
            self.bump(Resource::Calibration);
        }
    }

    pub fn set_sim_faults(&mut self, faults: SimFaults) -> Result<(), CommandError> {
        match &self.sim {
            Some(sim) => {
                sim.set_faults(faults);
                Ok(())
            }
            None => Err(CommandError::Unavailable {
                message: "fault injection is for the digital twin only".into(),
            }),
        }
    }
}
