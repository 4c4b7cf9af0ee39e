//! The experiment suite: the thesis's experiments on the twin, with the thesis's controllers
//! and with the best one. Everything here is simulated.

pub mod ideal_loop;
pub mod metrics;
