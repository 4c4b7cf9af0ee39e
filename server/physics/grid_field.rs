//! A field model precomputed on a grid and interpolated: fast enough for every tick and every bead.
//!
//! The source model (normally [`SolenoidField`]) is sampled once at the nodes of a square grid
//! that covers the reservoir with two spare rows of nodes around it. At each node it stores, for
//! every coil, the five independent numbers B_x, B_y, dB_x/dx, dB_x/dy (= dB_y/dx) and dB_y/dy. A
//! query interpolates all twenty with one tensor-product cubic Lagrange stencil (4 x 4 nodes), so
//! field and gradient are both accurate to O(h^4); the gradient is interpolated from exact node
//! gradients rather than obtained by differentiating the interpolant, which would lose an order.
//!
//! Interpolation error, measured against the exact model over the whole reservoir
//! (`tests/field.rs::grid_matches_the_exact_model`): at the default 250 um spacing the largest
//! error is below 1e-7 of the centre field for B and below 1e-6 of the centre gradient for the
//! gradient — far below anything the rig could notice.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::{Matrix2, Vector2};

use super::coils::CoilGeometry;
use super::field_model::{CoilFields, FieldModel, UnitField};
use super::solenoid_field::SolenoidField;

/// Values stored per node: five per coil.
const PER_NODE: usize = 20;

#[derive(Clone, Debug)]
pub struct GridField {
    spacing_m: f64,
    /// Nodes per side; node k sits at (k - half_nodes) * spacing.
    nodes_per_side: usize,
    half_nodes: usize,
    values: Vec<[f64; PER_NODE]>,
    description: String,
}

impl GridField {
    /// Sample `source` on a grid of `spacing_m` covering |x|, |y| <= `half_width_m`.
    pub fn build(source: &dyn FieldModel, half_width_m: f64, spacing_m: f64) -> GridField {
        assert!(spacing_m > 0.0 && half_width_m > 0.0);
        let half_nodes = (half_width_m / spacing_m).ceil() as usize + 2;
        let n = 2 * half_nodes + 1;
        let mut values = vec![[0.0; PER_NODE]; n * n];
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(8);
        let rows_per_thread = n.div_ceil(threads);
        std::thread::scope(|scope| {
            for (chunk_index, chunk) in values.chunks_mut(rows_per_thread * n).enumerate() {
                scope.spawn(move || {
                    for (offset, slot) in chunk.iter_mut().enumerate() {
                        let index = chunk_index * rows_per_thread * n + offset;
                        let (i, j) = (index % n, index / n);
                        let p = Vector2::new(
                            (i as f64 - half_nodes as f64) * spacing_m,
                            (j as f64 - half_nodes as f64) * spacing_m,
                        );
                        *slot = pack(&source.coil_fields(p));
                    }
                });
            }
        });
        GridField {
            spacing_m,
            nodes_per_side: n,
            half_nodes,
            values,
            description: format!(
                "{} on a {:.0} um grid ({n} x {n} nodes), cubic interpolation",
                source.describe(),
                spacing_m * 1e6
            ),
        }
    }

    /// The grid of the thick-solenoid model for this geometry, built once per process and shared
    /// (building it costs about a tenth of a second).
    pub fn solenoid(
        geometry: CoilGeometry,
        radial_filaments: usize,
        axial_filaments: usize,
        half_width_m: f64,
        spacing_m: f64,
    ) -> Arc<GridField> {
        static CACHE: OnceLock<Mutex<HashMap<Vec<u64>, Arc<GridField>>>> = OnceLock::new();
        let key: Vec<u64> = [
            geometry.inner_radius_m,
            geometry.outer_radius_m,
            geometry.length_m,
            geometry.turns,
            geometry.near_face_m,
            half_width_m,
            spacing_m,
        ]
        .iter()
        .map(|v| v.to_bits())
        .chain([radial_filaments as u64, axial_filaments as u64])
        .collect();
        let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
        if let Some(grid) = cache.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
            return grid.clone();
        }
        // Build outside the lock; two threads racing here only duplicate work.
        let exact = SolenoidField::new(geometry, radial_filaments, axial_filaments);
        let grid = Arc::new(GridField::build(&exact, half_width_m, spacing_m));
        cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(key)
            .or_insert(grid)
            .clone()
    }

    pub fn spacing_m(&self) -> f64 {
        self.spacing_m
    }
}

fn pack(fields: &CoilFields) -> [f64; PER_NODE] {
    let mut out = [0.0; PER_NODE];
    for (c, f) in fields.iter().enumerate() {
        out[5 * c..5 * c + 5].copy_from_slice(&[
            f.b.x,
            f.b.y,
            f.grad[(0, 0)],
            f.grad[(0, 1)],
            f.grad[(1, 1)],
        ]);
    }
    out
}

/// Cubic Lagrange weights for nodes -1, 0, 1, 2 at fraction `t` of the cell [0, 1].
fn cubic_weights(t: f64) -> [f64; 4] {
    let (tm1, tm2, tp1) = (t - 1.0, t - 2.0, t + 1.0);
    [
        -t * tm1 * tm2 / 6.0,
        tp1 * tm1 * tm2 / 2.0,
        -tp1 * t * tm2 / 2.0,
        tp1 * t * tm1 / 6.0,
    ]
}

impl FieldModel for GridField {
    fn coil_fields(&self, p_m: Vector2<f64>) -> CoilFields {
        let n = self.nodes_per_side;
        // Cell index so that nodes i-1 .. i+2 exist; outside the grid this extrapolates from the
        // border cell (callers keep points inside the reservoir).
        let locate = |x: f64| {
            let t = x / self.spacing_m + self.half_nodes as f64;
            let i = (t.floor() as isize).clamp(1, n as isize - 3) as usize;
            (i, t - i as f64)
        };
        let (i, tx) = locate(p_m.x);
        let (j, ty) = locate(p_m.y);
        let wx = cubic_weights(tx);
        let wy = cubic_weights(ty);
        let mut acc = [0.0; PER_NODE];
        for (dj, wyj) in wy.iter().enumerate() {
            let row = (j + dj - 1) * n;
            let mut row_acc = [0.0; PER_NODE];
            for (di, wxi) in wx.iter().enumerate() {
                let node = &self.values[row + i + di - 1];
                for k in 0..PER_NODE {
                    row_acc[k] += wxi * node[k];
                }
            }
            for k in 0..PER_NODE {
                acc[k] += wyj * row_acc[k];
            }
        }
        std::array::from_fn(|c| {
            let v = &acc[5 * c..5 * c + 5];
            UnitField {
                b: Vector2::new(v[0], v[1]),
                grad: Matrix2::new(v[2], v[3], v[3], v[4]),
            }
        })
    }

    fn describe(&self) -> String {
        self.description.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_reproduce_cubics() {
        for &t in &[0.0, 0.25, 0.5, 0.9, 1.0] {
            let w = cubic_weights(t);
            let nodes = [-1.0f64, 0.0, 1.0, 2.0];
            for deg in 0..4 {
                let interp: f64 = w.iter().zip(nodes).map(|(w, x)| w * x.powi(deg)).sum();
                assert!((interp - t.powi(deg)).abs() < 1e-14, "t={t} deg={deg}");
            }
        }
    }
}
