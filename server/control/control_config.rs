//! The control settings: which controller and allocator drive, and every controller's gains
//! (changeable at run time through the API). Each gain struct checks itself beside its
//! controller; this composes them.

use serde::{Deserialize, Serialize};

/// Which controller drives, and the gains of each (they can be changed at run time).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// `"follower"` (default: ours), `"line"` (thesis Part II), `"pi_current"` (thesis Part I as
    /// built) or `"pi"` (thesis Part I's gains as a velocity gain: an ablation).
    pub controller: crate::control::ControllerKind,
    /// `"optimal"` (default), `"axis"` (thesis Part I) or `"thesis-lm"` (thesis Part II).
    pub allocator: crate::control::AllocatorKind,
    pub pi: crate::control::PiParams,
    pub pi_current: crate::control::PiCurrentParams,
    pub line: crate::control::LineParams,
    pub follower: crate::control::FollowerParams,
}

impl ControlConfig {
    /// Check every gain; errors name the key below `control.`.
    pub fn validate(&self) -> Result<(), crate::params::ParamError> {
        self.pi.validate().map_err(|e| e.within("pi"))?;
        self.pi_current
            .validate()
            .map_err(|e| e.within("pi_current"))?;
        self.line.validate().map_err(|e| e.within("line"))?;
        self.follower.validate().map_err(|e| e.within("follower"))
    }

    /// The configured controller, with its goal idle.
    pub fn build_controller(&self) -> Box<dyn crate::control::Controller> {
        use crate::control::{
            ControllerKind, LineTracker, PathFollower, PiController, PiCurrentController,
        };
        match self.controller {
            ControllerKind::Pi => Box::new(PiController::new(self.pi.clone())),
            ControllerKind::PiCurrent => {
                Box::new(PiCurrentController::new(self.pi_current.clone()))
            }
            ControllerKind::Line => Box::new(LineTracker::new(self.line.clone())),
            ControllerKind::Follower => Box::new(PathFollower::new(self.follower.clone())),
        }
    }
}
