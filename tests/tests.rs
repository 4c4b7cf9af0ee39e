//! Integration tests, one binary. Each module is one area.

mod allocation;
mod api;
mod camera;
mod cli;
mod config;
mod control;
mod experiments;
mod field;
mod openapi;
mod planning;
mod runtime;
mod serial;
mod twin;
mod vision;
