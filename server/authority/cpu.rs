//! The CPU path: the optimal allocator's exact largest-force query ([`OptimalAllocator::max_force`],
//! the same numbers `MapReach` gives the controllers) cell by cell, on every core.

use nalgebra::Vector2;

use super::{AuthorityBackend, AuthorityError, CellProblem, FieldCell};
use crate::control::{Allocator, OptimalAllocator};
use crate::physics::{superpose, CoilFields, Currents};

/// The reference and fallback backend.
#[derive(Clone, Copy, Debug, Default)]
pub struct CpuAuthority;

/// `f` over `items` split across the machine's cores, results in order.
fn parallel_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&[T]) -> Vec<R> + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let chunk = items.len().div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|part| scope.spawn(|| f(part)))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect()
    })
}

impl CpuAuthority {
    /// The largest speed [um/s] of one cell in each direction.
    pub fn cell_speeds(cell: &CellProblem, directions: &[Vector2<f64>]) -> Vec<f64> {
        // One allocator per cell: its previous answer only breaks exact ties and orders the
        // search, so neighbouring directions reuse it.
        let mut solver = OptimalAllocator::default();
        directions
            .iter()
            .map(|&u| {
                let best = solver.max_force(&cell.map, u);
                cell.map.velocity_um_s(best.force_n).norm()
            })
            .collect()
    }
}

impl AuthorityBackend for CpuAuthority {
    fn name(&self) -> &'static str {
        "cpu"
    }

    fn describe(&self) -> String {
        format!(
            "cpu (exact largest-force query on {} threads)",
            std::thread::available_parallelism().map_or(1, |n| n.get())
        )
    }

    fn max_speeds_um_s(
        &self,
        cells: &[CellProblem],
        directions: &[Vector2<f64>],
    ) -> Result<Vec<f64>, AuthorityError> {
        let out = parallel_map(cells, |part| {
            part.iter()
                .flat_map(|c| CpuAuthority::cell_speeds(c, directions))
                .collect()
        });
        if out.len() != cells.len() * directions.len() {
            return Err(AuthorityError::Backend {
                backend: "cpu",
                message: "a worker thread panicked".into(),
            });
        }
        Ok(out)
    }

    fn field_cells(
        &self,
        cells: &[CoilFields],
        currents: &Currents,
    ) -> Result<Vec<FieldCell>, AuthorityError> {
        Ok(cells
            .iter()
            .map(|fields| {
                let s = superpose(fields, currents);
                // T -> mT; T^2/m -> mT^2/mm is x 1e6 x 1e-3.
                let g = s.grad_b_squared() * 1e3;
                FieldCell {
                    b_mt: s.b_t.norm() * 1e3,
                    grad_b2_mt2_per_mm: [g.x, g.y],
                }
            })
            .collect())
    }
}
