//! The experiment suite: the thesis's experiments on the twin, with the thesis's controllers
//! and with the best one, the robustness sweep over twins that do not tell the controller the
//! truth, and the reports they make. Everything here is simulated.
//!
//! | module | owns |
//! | --- | --- |
//! | [`table`] | the experiments: task, ideal shape, setups and durations, the thesis's figures, goals |
//! | [`setups`] | how a run is controlled: the thesis's controllers, `best`, the ablation |
//! | [`twin`] | how hard the twin is, and what the loop is told of it |
//! | [`runner`] | one run through the whole loop in virtual time; many on every core |
//! | [`metrics`] | what the thesis measured and what a lab should, per task, from a run's samples |
//! | [`robustness`] | the named scenarios and the sweep of `reproduce --robustness` |
//! | [`report`] | markdown table, CSV per run, SVG plots, JSON; the sweep's heat map |
//! | [`suite`] | the above as one namespace |
//! | [`field_run`] | field self-calibration on the twin: the excitation through the whole loop, the fit, the truth it is checked against |
//! | [`ideal_loop`] | a loop with perfect measurement, for testing the control laws alone |

pub mod field_run;
pub mod ideal_loop;
pub mod metrics;
pub mod report;
pub mod robustness;
pub mod runner;
pub mod setups;
pub mod suite;
pub mod table;
pub mod twin;
