//! Control: current allocation (force request -> four coil currents), the controllers, and the
//! limits. Pure: plain code with explicit dt, in the rig frame in micrometres; imports nothing
//! from tokio, axum, serialport or wgpu.

pub mod allocator;
pub mod axis_allocator;
pub mod force_map;
pub mod optimal_allocator;
pub mod thesis_lm_allocator;

pub use allocator::{Allocation, Allocator, AllocatorKind};
pub use force_map::ForceMap;
