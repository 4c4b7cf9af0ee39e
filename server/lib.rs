//! microsteer: image-based magnetic steering of microparticles.
//!
//! A camera looks down a microscope at ~100 um superparamagnetic beads floating in water; four
//! air-core coils around the reservoir pull on them. Each tick the server tracks the bead in the
//! frame, estimates its state, runs a controller or planner, turns the wanted force into four coil
//! currents and applies them within safe limits. Until a real rig is attached everything runs
//! against the digital twin in [`rig::sim`].
//!
//! Module map (pure modules import nothing from tokio, axum, serialport or wgpu):
//!
//! | module | owns |
//! | --- | --- |
//! | [`authority`] | the force-authority map: largest speed per cell and direction, field maps — pure |
//! | [`config`] | TOML -> typed, validated configuration |
//! | [`geometry`] | the rig frame, the pixel frame and the transform between them |
//! | [`gpu`] | the wgpu compute backend of the authority map (WGSL shaders) |
//! | [`frame`] | camera frames (8-bit grey images with sequence number and timestamp) |
//! | [`physics`] | coil field models, the force on a bead, drag — pure |
//! | [`planning`] | obstacles, the A* weight map and search, smoothing, potential fields, the combined planner — pure |
//! | [`rig`] | the hardware seams (`Camera`, `CoilDriver`, `Clock`) and the digital twin |
//! | [`vision`] | tracker, all-particle detection and ids, state estimation, marker calibration |
//! | [`recording`] | recorded runs: MCAP files, the SQLite catalog, CSV export, the waits' event log |
//! | [`secret`] | secrets (the operator token) that serialise and print as `<redacted>` |
//!
//! Coil order is always `[+x, -x, +y, -y]` (see [`physics::CoilId`]).

pub mod api;
pub mod authority;
pub mod config;
pub mod control;
pub mod experiments;
pub mod frame;
pub mod geometry;
pub mod gpu;
pub mod params;
pub mod physics;
pub mod planning;
pub mod recording;
pub mod rig;
pub mod runtime;
pub mod secret;
pub mod vision;
