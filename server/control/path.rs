//! A path: waypoints joined by straight segments, in the rig frame [um].

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Waypoints in order; `closed` joins the last back to the first and goes round again.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub waypoints_um: Vec<Vector2<f64>>,
    pub closed: bool,
}

/// Where a point lies relative to one segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentFrame {
    /// Segment start and end [um].
    pub from: Vector2<f64>,
    pub to: Vector2<f64>,
    /// Unit vector along the segment.
    pub tangent: Vector2<f64>,
    /// Unit vector to the left of the tangent.
    pub normal: Vector2<f64>,
    /// Segment length [um].
    pub length_um: f64,
    /// Progress: 0 at `from`, 1 at `to` (thesis Part II s), unclamped.
    pub progress: f64,
    /// Signed cross-track error: positive left of the direction of travel [um] (thesis e).
    pub cross_track_um: f64,
    /// Direction of the segment, counter-clockwise from +x [rad] (thesis chi_f).
    pub heading_rad: f64,
}

impl SegmentFrame {
    pub fn new(from: Vector2<f64>, to: Vector2<f64>, p: Vector2<f64>) -> SegmentFrame {
        let d = to - from;
        let length_um = d.norm().max(1e-9);
        let tangent = d / length_um;
        let normal = Vector2::new(-tangent.y, tangent.x);
        let r = p - from;
        SegmentFrame {
            from,
            to,
            tangent,
            normal,
            length_um,
            progress: r.dot(&tangent) / length_um,
            cross_track_um: r.dot(&normal),
            heading_rad: tangent.y.atan2(tangent.x),
        }
    }

    /// The foot of the perpendicular from the point (thesis P').
    pub fn foot(&self) -> Vector2<f64> {
        self.from + self.tangent * (self.progress * self.length_um)
    }
}

impl Path {
    pub fn new(waypoints_um: Vec<Vector2<f64>>, closed: bool) -> Path {
        Path {
            waypoints_um,
            closed,
        }
    }

    /// Number of segments (a closed path has one more).
    pub fn segment_count(&self) -> usize {
        let n = self.waypoints_um.len();
        match (n, self.closed) {
            (0 | 1, _) => 0,
            (n, true) => n,
            (n, false) => n - 1,
        }
    }

    /// Segment `k` (wrapping on closed paths): (start, end).
    pub fn segment(&self, k: usize) -> Option<(Vector2<f64>, Vector2<f64>)> {
        let count = self.segment_count();
        if count == 0 {
            return None;
        }
        let k = if self.closed { k % count } else { k };
        if k >= count {
            return None;
        }
        let n = self.waypoints_um.len();
        Some((self.waypoints_um[k], self.waypoints_um[(k + 1) % n]))
    }

    /// The frame of segment `k` seen from `p`.
    pub fn frame(&self, k: usize, p: Vector2<f64>) -> Option<SegmentFrame> {
        self.segment(k).map(|(a, b)| SegmentFrame::new(a, b, p))
    }

    /// Is `k` the last segment of an open path?
    pub fn is_last(&self, k: usize) -> bool {
        !self.closed && k + 1 >= self.segment_count()
    }

    /// Distance from `p` to the nearest point of the path [um].
    pub fn distance_um(&self, p: Vector2<f64>) -> f64 {
        (0..self.segment_count())
            .filter_map(|k| self.frame(k, p))
            .map(|f| {
                let s = f.progress.clamp(0.0, 1.0);
                (f.from + f.tangent * (s * f.length_um) - p).norm()
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// Total length [um].
    pub fn length_um(&self) -> f64 {
        (0..self.segment_count())
            .filter_map(|k| self.segment(k))
            .map(|(a, b)| (b - a).norm())
            .sum()
    }
}

/// Preset shapes (the thesis's experiments), centred on `centre`.
pub mod presets {
    use super::*;
    use std::f64::consts::TAU;

    /// The presets by name, as the API and the page offer them (`POST /api/v1/waypoints/preset`).
    #[derive(
        Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, utoipa::ToSchema,
    )]
    #[serde(rename_all = "kebab-case")]
    pub enum PresetName {
        /// [`circle`] of diameter `size_um`, 24 waypoints.
        Circle,
        /// [`figure_eight`] `size_um` wide and tall, 32 waypoints.
        FigureEight,
        /// [`square`] of side `size_um`.
        Square,
    }

    impl PresetName {
        /// The preset around `centre` [um], of size `size_um` [um] (diameter, width and height, or
        /// side), closed.
        pub fn path(self, centre: Vector2<f64>, size_um: f64) -> Path {
            match self {
                PresetName::Circle => circle(centre, 0.5 * size_um, 24),
                PresetName::FigureEight => figure_eight(centre, size_um, size_um, 32),
                PresetName::Square => square(centre, size_um),
            }
        }
    }

    /// A circle of `radius_um` with `points` waypoints, counter-clockwise, closed.
    pub fn circle(centre: Vector2<f64>, radius_um: f64, points: usize) -> Path {
        let points = points.max(3);
        Path::new(
            (0..points)
                .map(|k| {
                    let a = TAU * k as f64 / points as f64;
                    centre + Vector2::new(a.cos(), a.sin()) * radius_um
                })
                .collect(),
            true,
        )
    }

    /// A figure-eight (lemniscate of Gerono) `width_um` wide and `height_um` tall, closed.
    pub fn figure_eight(
        centre: Vector2<f64>,
        width_um: f64,
        height_um: f64,
        points: usize,
    ) -> Path {
        let points = points.max(8);
        Path::new(
            (0..points)
                .map(|k| {
                    let t = TAU * k as f64 / points as f64;
                    centre
                        + Vector2::new(0.5 * width_um * t.sin(), 0.5 * height_um * (2.0 * t).sin())
                })
                .collect(),
            true,
        )
    }

    /// A square of side `side_um`, clockwise from the top-left corner (thesis Fig. 9), closed.
    pub fn square(centre: Vector2<f64>, side_um: f64) -> Path {
        let h = 0.5 * side_um;
        Path::new(
            vec![
                centre + Vector2::new(-h, h),
                centre + Vector2::new(h, h),
                centre + Vector2::new(h, -h),
                centre + Vector2::new(-h, -h),
            ],
            true,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_measures_progress_and_signed_error() {
        let f = SegmentFrame::new(
            Vector2::new(0.0, 0.0),
            Vector2::new(100.0, 0.0),
            Vector2::new(25.0, 10.0),
        );
        assert!((f.progress - 0.25).abs() < 1e-12);
        assert!(
            (f.cross_track_um - 10.0).abs() < 1e-12,
            "left of travel is positive"
        );
        assert!((f.foot() - Vector2::new(25.0, 0.0)).norm() < 1e-12);
        assert!(f.heading_rad.abs() < 1e-12);
    }

    #[test]
    fn closed_paths_wrap_and_open_ones_end() {
        let sq = presets::square(Vector2::zeros(), 200.0);
        assert_eq!(sq.segment_count(), 4);
        assert_eq!(sq.segment(5), sq.segment(1));
        assert!((sq.length_um() - 800.0).abs() < 1e-9);
        let open = Path::new(sq.waypoints_um.clone(), false);
        assert_eq!(open.segment_count(), 3);
        assert!(open.segment(3).is_none() && open.is_last(2));
        assert!((sq.distance_um(Vector2::new(0.0, 130.0)) - 30.0).abs() < 1e-9);
    }
}
