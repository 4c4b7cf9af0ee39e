//! Control: the controllers, the current allocation (force request -> four coil currents) and
//! the paths they follow. Pure: plain code with explicit dt, in the rig frame in micrometres;
//! imports nothing from tokio, axum, serialport or wgpu.
//!
//! | controller | source |
//! | --- | --- |
//! | [`PiController`] | thesis Part I's gains read as a velocity gain through the allocator (an ablation) |
//! | [`PiCurrentController`] | thesis Part I as built: PI per axis on the pixel error, its output the coil current in 8-bit DAC counts |
//! | [`LineTracker`] | thesis Part II eq. 1-5: line tracking with a boundary, smooth switching |
//! | [`PathFollower`] | ours: speed feed-forward from the available force, cross-track feedback, drift cancelling, planned corner speeds, point hold |

pub mod actuation;
pub mod allocator;
pub mod axis_allocator;
pub mod control_config;
pub mod controller;
pub mod field_excitation;
pub mod field_identification;
pub mod force_map;
pub mod gain_spec;
pub mod identification;
pub mod jog;
pub mod line_tracker;
pub mod optimal_allocator;
pub mod path;
pub mod path_follower;
pub mod pi_controller;
pub mod pi_current_controller;
pub mod rate_schedule;
pub mod steering;
pub mod thesis_lm_allocator;
pub mod timing_identification;

pub use actuation::{actuate, MapReach};
pub use allocator::{Allocation, Allocator, AllocatorKind};
pub use control_config::ControlConfig;
pub use controller::{
    ControlInput, ControlOutput, Controller, ControllerKind, Demand, ForceReach, Goal,
};
pub use force_map::ForceMap;
pub use gain_spec::{control_spec, ControlSpec, GainSpec};
pub use identification::{ForceGainIdentifier, GainEstimate, GainSample, IdentificationConfig};
pub use jog::JogDemand;
pub use line_tracker::{LineParams, LineTracker, SwitchRule};
pub use optimal_allocator::OptimalAllocator;
pub use path::Path;
pub use path_follower::{FollowerParams, PathFollower};
pub use pi_controller::{PiController, PiParams};
pub use pi_current_controller::{PiCurrentController, PiCurrentParams};
pub use steering::{BeadState, Decision, Mode, Steering, SteeringInput, SteeringStep};
