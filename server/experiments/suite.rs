//! The suite as one namespace, for callers that want it whole (`reproduce`, the tests): the
//! experiment table ([`super::table`]), the setups ([`super::setups`]), the twin
//! ([`super::twin`]) and the runner ([`super::runner`]), each in its own file.

pub use super::runner::{
    apply, config_for, overrides, overrides_for, run, run_all, run_jobs, run_with, twin_core, Job,
    Override, RunRecorder, RunResult, SuiteError,
};
pub use super::setups::{Setup, PI_UNIT};
pub use super::table::{experiments, Experiment, Goal, IdealShape, Run, Task};
pub use super::twin::Twin;
