//! The running system: the control loop that owns the rig, its commands and telemetry, and the
//! safety layer. Not pure: threads and channels live here.

pub mod commands;
pub mod control_loop;
pub mod loop_core;
pub mod safety;
pub mod telemetry;
pub mod timing;

pub use commands::{Command, CommandError, Mode, PlanPreview, PlannerChoice};
pub use control_loop::{spawn, EncodedFrame, LoopHandle};
pub use loop_core::{LoopCore, LoopError, Rig, TickOutcome};
pub use safety::{Fault, FaultKind, LimitedCoils};
pub use telemetry::{Event, Telemetry};
