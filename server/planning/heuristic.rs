//! The A* heuristics of thesis Part II III-B, in the cost units of the weight map (tenths of the
//! thesis's units: an orthogonal move costs at least 100, a diagonal one at least 140).
//!
//! With `di = |node_i - target_i|`, `dj = |node_j - target_j|`, `M = max`, `m = min`:
//!
//! | heuristic | value [tenths] | admissible here |
//! | --- | --- | --- |
//! | Manhattan (thesis eq. 25, `10 (di + dj)`) | `100 (di + dj)` | no: it charges 200 for a diagonal that costs 140, so paths can be longer than optimal |
//! | Chebyshev | `100 M` | yes, but weak |
//! | Euclidean | `floor(98.99 sqrt(di^2 + dj^2))` | yes: scaled by `140 / sqrt 2` so a diagonal counts 140, not 141.4 (the thesis's 14 is `10 sqrt 2` rounded down) |
//! | Octile (default) | `100 M + 40 m` | yes and consistent: the exact cost on a free grid, so A* is optimal with few expansions |
//!
//! Pure: imports nothing from tokio, axum, serialport or wgpu.

use serde::{Deserialize, Serialize};

/// Which distance estimate A* uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Heuristic {
    /// Thesis eq. 25; inadmissible with diagonal moves.
    Manhattan,
    Chebyshev,
    Euclidean,
    /// Admissible and consistent for the 10/14 costs; optimal paths.
    #[default]
    Octile,
}

impl Heuristic {
    pub const ALL: [Heuristic; 4] = [
        Heuristic::Manhattan,
        Heuristic::Chebyshev,
        Heuristic::Euclidean,
        Heuristic::Octile,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Heuristic::Manhattan => "manhattan",
            Heuristic::Chebyshev => "chebyshev",
            Heuristic::Euclidean => "euclidean",
            Heuristic::Octile => "octile",
        }
    }

    /// The estimate [tenths] for offsets `di`, `dj` (absolute values, in cells).
    #[inline(always)]
    pub fn estimate(self, di: u32, dj: u32) -> u32 {
        match self {
            Heuristic::Manhattan => manhattan(di, dj),
            Heuristic::Chebyshev => chebyshev(di, dj),
            Heuristic::Euclidean => euclidean(di, dj),
            Heuristic::Octile => octile(di, dj),
        }
    }
}

impl std::fmt::Display for Heuristic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Heuristic {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Heuristic::ALL
            .into_iter()
            .find(|h| h.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown heuristic `{s}`: expected manhattan, chebyshev, euclidean or octile"
                )
            })
    }
}

/// Thesis eq. 25 in tenths.
#[inline(always)]
pub fn manhattan(di: u32, dj: u32) -> u32 {
    100 * (di + dj)
}

#[inline(always)]
pub fn chebyshev(di: u32, dj: u32) -> u32 {
    100 * di.max(dj)
}

/// `140 / sqrt(2)`: a diagonal step is worth 140 tenths, as it costs.
const EUCLID_SCALE: f64 = 98.994_949_366_116_65;

#[inline(always)]
pub fn euclidean(di: u32, dj: u32) -> u32 {
    let (a, b) = (di as f64, dj as f64);
    (EUCLID_SCALE * (a * a + b * b).sqrt()) as u32
}

#[inline(always)]
pub fn octile(di: u32, dj: u32) -> u32 {
    let (big, small) = if di >= dj { (di, dj) } else { (dj, di) };
    100 * big + 40 * small
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values() {
        assert_eq!(manhattan(3, 2), 500);
        assert_eq!(chebyshev(3, 2), 300);
        assert_eq!(octile(3, 2), 380);
        assert_eq!(euclidean(1, 1), 140);
        assert_eq!(euclidean(1, 0), 98);
        assert_eq!("octile".parse::<Heuristic>(), Ok(Heuristic::Octile));
        assert!("astar".parse::<Heuristic>().unwrap_err().contains("octile"));
    }

    #[test]
    fn admissible_ones_never_exceed_the_free_grid_cost() {
        for di in 0..30 {
            for dj in 0..30 {
                let exact = octile(di, dj);
                for h in [
                    Heuristic::Chebyshev,
                    Heuristic::Euclidean,
                    Heuristic::Octile,
                ] {
                    assert!(h.estimate(di, dj) <= exact, "{h} {di} {dj}");
                }
            }
        }
    }
}
