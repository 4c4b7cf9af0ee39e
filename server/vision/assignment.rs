//! Minimum-cost assignment with a gate: which detection belongs to which track.
//!
//! Tracks and detections are matched so that the *sum* of the costs is smallest (the Hungarian
//! method, Kuhn 1955, in its O(n^3) shortest-augmenting-path form with dual potentials), not
//! each track taking its nearest detection in turn: when two beads pass close, a greedy
//! nearest-neighbour match lets the first track steal the second's detection and swaps ids.
//! Pairs beyond the gate are forbidden, and leaving a track or a detection unmatched costs
//! `unmatched_cost` each, so a far-fetched match never beats "lost one, new one".
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

/// Cost of a forbidden pair: large, but finite so the potentials stay finite.
const FORBIDDEN: f64 = 1e15;

/// Assign rows to columns. `cost(i, j)` is the cost of pairing row `i` with column `j`, or
/// `None` when the pair is beyond the gate (a NaN cost counts as `None`). Returns, per row,
/// the matched column.
pub fn assign(
    rows: usize,
    cols: usize,
    cost: impl Fn(usize, usize) -> Option<f64>,
    unmatched_cost: f64,
) -> Vec<Option<usize>> {
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    // Square problem of size rows + cols: row i may take its own "unmatched" column cols + i,
    // column j its own "unmatched" row rows + j; dummy meets dummy for free.
    let n = rows + cols;
    let unmatched = if unmatched_cost.is_finite() {
        unmatched_cost.max(0.0)
    } else {
        FORBIDDEN / 4.0
    };
    let a = |i: usize, j: usize| -> f64 {
        match (i < rows, j < cols) {
            (true, true) => match cost(i, j) {
                Some(c) if c.is_finite() => c.clamp(0.0, FORBIDDEN),
                _ => FORBIDDEN,
            },
            (true, false) => {
                if j - cols == i {
                    unmatched
                } else {
                    FORBIDDEN
                }
            }
            (false, true) => {
                if i - rows == j {
                    unmatched
                } else {
                    FORBIDDEN
                }
            }
            (false, false) => 0.0,
        }
    };
    let column_of_row = hungarian(n, a);
    (0..rows)
        .map(|i| {
            let j = column_of_row[i];
            (j < cols && cost(i, j).is_some_and(f64::is_finite)).then_some(j)
        })
        .collect()
}

/// Square minimum-cost perfect matching; returns the column of each row. Rows are added one
/// at a time; each addition finds the cheapest augmenting path with Dijkstra-like steps over
/// reduced costs `a(i, j) - u[i] - v[j]`, keeping `u[i] + v[j] <= a(i, j)` throughout.
fn hungarian(n: usize, a: impl Fn(usize, usize) -> f64) -> Vec<usize> {
    // Index 0 is a virtual column/row; real ones are 1..=n.
    let mut u = vec![0.0f64; n + 1];
    let mut v = vec![0.0f64; n + 1];
    let mut row_of_col = vec![0usize; n + 1];
    let mut previous = vec![0usize; n + 1];
    for row in 1..=n {
        row_of_col[0] = row;
        let mut col = 0usize;
        let mut min_reduced = vec![f64::INFINITY; n + 1];
        let mut done = vec![false; n + 1];
        loop {
            done[col] = true;
            let i = row_of_col[col];
            let mut delta = f64::INFINITY;
            let mut next = 0usize;
            for j in 1..=n {
                if done[j] {
                    continue;
                }
                let reduced = a(i - 1, j - 1) - u[i] - v[j];
                if reduced < min_reduced[j] {
                    min_reduced[j] = reduced;
                    previous[j] = col;
                }
                if min_reduced[j] < delta {
                    delta = min_reduced[j];
                    next = j;
                }
            }
            if next == 0 {
                // Cannot happen with finite costs; stop rather than loop.
                break;
            }
            for j in 0..=n {
                if done[j] {
                    u[row_of_col[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_reduced[j] -= delta;
                }
            }
            col = next;
            if row_of_col[col] == 0 {
                break;
            }
        }
        // Augment along the path back to the virtual column.
        while col != 0 {
            let prev = previous[col];
            row_of_col[col] = row_of_col[prev];
            col = prev;
        }
    }
    let mut column_of_row = vec![0usize; n];
    for j in 1..=n {
        if row_of_col[j] > 0 {
            column_of_row[row_of_col[j] - 1] = j - 1;
        }
    }
    column_of_row
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beats_greedy_nearest_neighbour() {
        // Track 0 is nearest to detection 0, but taking it leaves track 1 only detection 1 far
        // away; the optimum gives detection 0 to track 1.
        let c = [[1.0, 4.0], [2.0, 100.0]];
        let m = assign(2, 2, |i, j| Some(c[i][j]), 1000.0);
        assert_eq!(m, vec![Some(1), Some(0)]);
    }

    #[test]
    fn gate_and_unmatched() {
        // Track 1 has nothing within its gate; detection 2 is new.
        let c = [[Some(1.0), None, None], [None, None, None]];
        let m = assign(2, 3, |i, j| c[i][j], 50.0);
        assert_eq!(m, vec![Some(0), None]);
        assert_eq!(assign(3, 0, |_, _| Some(1.0), 1.0), vec![None; 3]);
    }

    #[test]
    fn matches_brute_force_on_small_problems() {
        // Deterministic pseudo-random costs; compare with all permutations of 4.
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) as f64 / (1u64 << 31) as f64
        };
        for _ in 0..50 {
            let c: Vec<Vec<f64>> = (0..4)
                .map(|_| (0..4).map(|_| next() * 10.0).collect())
                .collect();
            let m = assign(4, 4, |i, j| Some(c[i][j]), 1e6);
            let total: f64 = m.iter().enumerate().map(|(i, j)| c[i][j.unwrap()]).sum();
            let mut best = f64::INFINITY;
            let mut perm = [0, 1, 2, 3];
            permute(&mut perm, 0, &mut |p| {
                best = best.min((0..4).map(|i| c[i][p[i]]).sum());
            });
            assert!((total - best).abs() < 1e-9, "{total} vs {best}");
        }
    }

    fn permute(p: &mut [usize; 4], k: usize, f: &mut impl FnMut(&[usize; 4])) {
        if k == p.len() {
            f(p);
            return;
        }
        for i in k..p.len() {
            p.swap(k, i);
            permute(p, k + 1, f);
            p.swap(k, i);
        }
    }
}
