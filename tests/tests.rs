//! Integration tests, one binary. Each module is one area; `support` is shared by all.
//!
//! The rule (tests/README.md): assert outcomes, never a rate, a latency or a duration; never
//! sleep to let something happen, wait for the condition (`support::wait_until`, or
//! `support::returns` for "it returns and does not hang") under the one generous
//! `support::DEADLINE`. Loop tests drive the twin on a `VirtualClock`. Timings belong in the
//! criterion benchmarks (benches/) or a report.

mod allocation;
mod anywhere;
mod api;
mod attacks;
mod authority;
mod camera;
mod cli;
mod config;
mod control;
mod doctor;
mod experiments;
mod field;
mod field_calibration;
mod foxglove;
#[cfg(feature = "genicam")]
mod genicam;
mod identification;
mod jog;
mod mismatch;
mod openapi;
mod planning;
mod rate_schedule;
mod replay;
mod runs;
mod runtime;
mod safety;
mod serial;
mod served;
mod streams;
mod support;
mod timing_identification;
mod twin;
mod vision;
mod web_files;
