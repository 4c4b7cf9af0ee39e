//! The running system: the control loop that owns the rig, its commands and telemetry, and the
//! safety layer. Not pure: threads and channels live here.

pub mod commands;
pub mod control_loop;
mod loop_calibration;
mod loop_commands;
pub mod loop_core;
mod loop_excitation;
mod loop_identification;
mod loop_jog;
mod loop_mismatch;
mod loop_planning;
mod loop_requests;
mod loop_state;
mod loop_telemetry;
mod loop_timing;
mod loop_tracking;
pub mod requests;
pub mod safety;
pub mod safety_gate;
pub mod telemetry;
pub mod timing;

pub use commands::{Command, CommandError, JogAnswer, ListEdit, Mode, PlanPreview, PlannerChoice};
pub use control_loop::{set_realtime_priority, spawn, EncodedFrame, LoopHandle, TickSink};
pub use loop_core::{LoopCore, LoopError, Rig, TickOutcome};
pub use loop_planning::cost_map_of;
pub use requests::{Answer, LoopReply, Request, Written};
pub use safety::{Fault, FaultKind, LimitedCoils};
pub use safety_gate::{SafetyGate, StopReport};
pub use telemetry::{Event, Resource, Telemetry};
pub use timing::{NoTickClock, TickClock, WallTickClock};
