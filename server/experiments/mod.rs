//! The experiment suite: the thesis's experiments on the twin, with the thesis's controllers
//! and with the best one, and the report they make. Everything here is simulated.
//!
//! | module | owns |
//! | --- | --- |
//! | [`suite`] | the experiments, the setups, one run through the whole loop in virtual time |
//! | [`metrics`] | what the thesis measured, computed from a run's samples |
//! | [`report`] | markdown table, CSV per run, SVG plots, JSON |
//! | [`ideal_loop`] | a loop with perfect measurement, for testing the control laws alone |

pub mod ideal_loop;
pub mod metrics;
pub mod report;
pub mod suite;
