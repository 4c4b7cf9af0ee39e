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

    /// How far inside the camera's view a preset's waypoints are kept [px].
    pub const VIEW_MARGIN_PX: f64 = 40.0;

    /// A preset's size [um]: the circle's diameter, the figure-eight's width and height, the
    /// square's side; positive, at most the reservoir's width.
    pub fn size_range_um(reservoir_width_um: f64) -> crate::params::Range {
        crate::params::Range::above(0.0, reservoir_width_um)
    }

    /// The shift [um] that moves `shape` (placed around `centre` [um]) as a whole until every
    /// point is at least `margin_px` inside the camera's view of `view_px` (width, height) [px],
    /// seen through `transform`; a shape larger than the view is centred in it on that axis.
    /// Pure: the loop applies it with the calibration in use.
    ///
    /// The transform is a similarity: moving the centre by a pixel offset moves every point by
    /// it, so one shift per axis puts the shape inside [m, w - m] x [m, h - m].
    pub fn fit_in_view(
        shape: &[Vector2<f64>],
        centre: Vector2<f64>,
        transform: &crate::geometry::PixelTransform,
        view_px: Vector2<f64>,
        margin_px: f64,
    ) -> Vector2<f64> {
        let px: Vec<Vector2<f64>> = shape.iter().map(|p| transform.rig_to_px(*p)).collect();
        let m = margin_px;
        let shift = |lo: f64, hi: f64, size: f64| {
            let (room_lo, room_hi) = (m - lo, size - m - hi);
            if room_lo > 0.0 && room_hi < 0.0 || hi - lo > size - 2.0 * m {
                0.5 * (room_lo + room_hi)
            } else if room_lo > 0.0 {
                room_lo
            } else if room_hi < 0.0 {
                room_hi
            } else {
                0.0
            }
        };
        let span = |coord: fn(&Vector2<f64>) -> f64| {
            px.iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                    (a.min(coord(q)), b.max(coord(q)))
                })
        };
        let (u_lo, u_hi) = span(|q| q.x);
        let (v_lo, v_hi) = span(|q| q.y);
        let offset = Vector2::new(shift(u_lo, u_hi, view_px.x), shift(v_lo, v_hi, view_px.y));
        transform.px_to_rig(transform.rig_to_px(centre) + offset) - centre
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

    /// A square hanging off the view's right edge is moved left until it is `margin` inside;
    /// one inside stays; one larger than the view is centred in it.
    #[test]
    fn presets_are_fitted_into_the_view() {
        // 1 um per px, rig origin at pixel (500, 400), y up in the rig, down in the image.
        let t = crate::geometry::PixelTransform::centred(1000, 800, 1.0);
        let view = Vector2::new(1000.0, 800.0);
        let centre = Vector2::new(400.0, 0.0);
        let sq = presets::square(centre, 200.0).waypoints_um;
        // Its right side at x = 500 um is pixel 1000: 40 px too far right.
        let moved = presets::fit_in_view(&sq, centre, &t, view, 40.0);
        assert!((moved - Vector2::new(-40.0, 0.0)).norm() < 1e-9, "{moved}");
        let inside = presets::square(Vector2::zeros(), 200.0).waypoints_um;
        let moved = presets::fit_in_view(&inside, Vector2::zeros(), &t, view, 40.0);
        assert!(moved.norm() < 1e-9, "{moved}");
        // 900 um tall in an 800 px view: centred vertically (the view's middle is y = 0).
        let tall = presets::square(Vector2::new(0.0, 300.0), 900.0).waypoints_um;
        let moved = presets::fit_in_view(&tall, Vector2::new(0.0, 300.0), &t, view, 40.0);
        assert!((moved.y + 300.0).abs() < 1e-9, "{moved}");
    }
}
