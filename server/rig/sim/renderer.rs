//! The synthetic microscope camera: what the tracker sees.
//!
//! Brightfield image formation, per pixel:
//!
//! - Illumination: background level times a linear gradient times vignetting,
//!   `B0 (1 + g s) (1 - v r^2)`, s in [-1/2, 1/2] across the image along the gradient
//!   direction, r the distance from the centre relative to the corner.
//! - Beads (and marker dots) are absorbers: the image is the illumination times the product of
//!   every disc's transmission. A disc's edge is the disc convolved with the optical blur and
//!   integrated over the pixel area, modelled as `cover = erfc((d - R) / (sqrt 2 s)) / 2` with
//!   s^2 = blur^2 + 1/12 (the pixel's box has variance 1/12 px^2); transmission
//!   `1 - contrast cover`. The lensing of a real bead (a bright spot at its centre) adds
//!   `(peak - (1 - contrast)) exp(-d^2 / 2 w^2) cover`.
//! - Noise: Gaussian with variance `read^2 + k S` at clean level S (read noise plus shot
//!   noise), set so that the contrast-to-noise ratio at the background is the configured one.
//!   Normal deviates come from a 65536-entry inverse-CDF table indexed by 16 random bits (four
//!   per 64-bit draw): at 8-bit output the table's quantisation is invisible, and the frame
//!   stays within budget.
//! - Quantisation to 8 bits, rounding, saturating at 0 and 255.

use nalgebra::Vector2;
use rand::RngCore;

use crate::config::{CameraConfig, MarkerPlateConfig, SimCameraConfig};
use crate::frame::Frame;
use crate::geometry::PixelTransform;

/// Entries in the normal-deviate table.
const NORMAL_TABLE: usize = 1 << 16;
/// Entries in the noise-sigma-by-level table (levels above 255 can occur before clipping).
const SIGMA_LEVELS: usize = 512;

/// One dark disc to draw, in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disc {
    pub centre_px: Vector2<f64>,
    pub radius_px: f64,
    /// Fractional darkening of the body (0..1).
    pub contrast: f64,
    /// Bright lensing centre: (Gaussian width [px], brightness relative to background).
    pub lens: Option<(f64, f64)>,
    /// Where the disc was during the exposure, ending at `centre_px`: motion blur (the image
    /// is the mean over the exposure). [`Travel::NONE`] for a still disc.
    pub travel: Travel,
}

/// Points of a [`Travel`]: 8 equal parts of the exposure (1.25 ms at 10 ms, finer than the
/// coils' 2.1 ms lag, so a start or stop within the exposure is imaged as it happens).
pub const TRAVEL_POINTS: usize = 9;

/// A disc's positions during the exposure relative to where it ends [px], at equal steps of
/// time from the opening (first) to the end (last, always zero). Between the points it moves
/// in straight lines.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Travel(pub [Vector2<f64>; TRAVEL_POINTS]);

impl Travel {
    /// Still during the exposure.
    pub const NONE: Travel = Travel([Vector2::new(0.0, 0.0); TRAVEL_POINTS]);

    /// At constant velocity, `smear_px` in all, ending at the disc's centre.
    pub fn straight(smear_px: Vector2<f64>) -> Travel {
        let last = (TRAVEL_POINTS - 1) as f64;
        Travel(std::array::from_fn(|k| -smear_px * (1.0 - k as f64 / last)))
    }

    fn length_px(&self) -> f64 {
        self.0.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
    }

    /// Where it was a fraction `f` (0..1) of the exposure after the opening.
    fn at(&self, f: f64) -> Vector2<f64> {
        let x = f.clamp(0.0, 1.0) * (TRAVEL_POINTS - 1) as f64;
        let k = (x.floor() as usize).min(TRAVEL_POINTS - 2);
        let t = x - k as f64;
        self.0[k] * (1.0 - t) + self.0[k + 1] * t
    }

    /// The smallest circle about the middle of the bounding box that holds every point:
    /// (centre offset, radius) [px].
    fn bounds(&self) -> (Vector2<f64>, f64) {
        let (mut lo, mut hi) = (self.0[0], self.0[0]);
        for p in &self.0 {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let mid = 0.5 * (lo + hi);
        let r = self.0.iter().map(|p| (p - mid).norm()).fold(0.0, f64::max);
        (mid, r)
    }
}

/// The renderer: fixed illumination and noise tables, built once.
pub struct SyntheticCamera {
    width: u32,
    height: u32,
    transform: PixelTransform,
    params: SimCameraConfig,
    /// Clean background level per pixel [DN].
    background: Vec<f32>,
    /// Noise sigma at the background level per pixel [DN].
    background_sigma: Vec<f32>,
    sigma_by_level: Vec<f32>,
    normal: Vec<f32>,
    edge_sigma_px: f64,
}

impl SyntheticCamera {
    pub fn new(camera: &CameraConfig, sim: &SimCameraConfig) -> Self {
        let (w, h) = (camera.width_px, camera.height_px);
        let transform = PixelTransform {
            origin_px: [
                w as f64 * 0.5 + sim.offset_x_px,
                h as f64 * 0.5 + sim.offset_y_px,
            ],
            rotation_rad: sim.rotation_deg.to_radians(),
            um_per_px: sim.um_per_px,
        };
        // Noise: sigma0 at the background level B0, split into read and shot parts.
        let b0 = sim.background_dn;
        let sigma0 = b0 * sim.particle_contrast / sim.contrast_to_noise;
        let read_var = (1.0 - sim.shot_noise_fraction) * sigma0 * sigma0;
        let shot_per_dn = sim.shot_noise_fraction * sigma0 * sigma0 / b0;
        let sigma_by_level: Vec<f32> = (0..SIGMA_LEVELS)
            .map(|s| (read_var + shot_per_dn * s as f64).sqrt() as f32)
            .collect();
        let (cx, cy) = (w as f64 * 0.5, h as f64 * 0.5);
        let (sin, cos) = sim.illumination_gradient_deg.to_radians().sin_cos();
        let half_extent = cx * cos.abs() + cy * sin.abs();
        let corner2 = cx * cx + cy * cy;
        let mut background = Vec::with_capacity((w * h) as usize);
        let mut background_sigma = Vec::with_capacity((w * h) as usize);
        for v in 0..h {
            for u in 0..w {
                let (x, y) = (u as f64 + 0.5 - cx, v as f64 + 0.5 - cy);
                // Counter-clockwise on screen: image v points down.
                let s = (x * cos - y * sin) / (2.0 * half_extent);
                let level = b0
                    * (1.0 + sim.illumination_gradient * s)
                    * (1.0 - sim.vignetting * (x * x + y * y) / corner2);
                background.push(level as f32);
                background_sigma.push((read_var + shot_per_dn * level.max(0.0)).sqrt() as f32);
            }
        }
        SyntheticCamera {
            width: w,
            height: h,
            transform,
            params: sim.clone(),
            background,
            background_sigma,
            sigma_by_level,
            normal: normal_table(),
            edge_sigma_px: (sim.blur_sigma_px * sim.blur_sigma_px + 1.0 / 12.0).sqrt(),
        }
    }

    /// The camera's true pose: what calibration must recover.
    pub fn transform(&self) -> PixelTransform {
        self.transform
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// Noise sigma at the background level at the image centre [DN].
    pub fn background_noise_dn(&self) -> f64 {
        self.sigma_by_level[self.params.background_dn.round() as usize] as f64
    }

    /// The disc of a bead of `radius_um` at rig position `p_um`.
    pub fn bead_disc(&self, p_um: Vector2<f64>, radius_um: f64) -> Disc {
        let radius_px = radius_um / self.transform.um_per_px;
        let p = &self.params;
        Disc {
            centre_px: self.transform.rig_to_px(p_um),
            radius_px,
            contrast: p.particle_contrast,
            lens: p
                .lensing
                .then_some((p.lens_radius_fraction * radius_px, p.lens_peak)),
            travel: Travel::NONE,
        }
    }

    /// The marker plate (thesis appendix "Markers"): a centre dot at the rig origin and dots one
    /// spacing to its right, left, above and below.
    pub fn marker_plate_discs(&self, plate: &MarkerPlateConfig) -> Vec<Disc> {
        let s = plate.dot_spacing_um;
        [(0.0, 0.0), (s, 0.0), (-s, 0.0), (0.0, s), (0.0, -s)]
            .into_iter()
            .map(|(x, y)| Disc {
                centre_px: self.transform.rig_to_px(Vector2::new(x, y)),
                radius_px: plate.dot_diameter_um * 0.5 / self.transform.um_per_px,
                contrast: plate.dot_contrast,
                lens: None,
                travel: Travel::NONE,
            })
            .collect()
    }

    /// Draw `discs` into `frame` (resized to the camera), with noise from `rng`, or noise-free
    /// (clean image, still quantised) when `rng` is `None`.
    pub fn render(&self, discs: &[Disc], mut rng: Option<&mut dyn RngCore>, frame: &mut Frame) {
        let (w, h) = (self.width as usize, self.height as usize);
        frame.width = self.width;
        frame.height = self.height;
        frame.data.resize(w * h, 0);
        let reach = 4.0 * self.edge_sigma_px + 1.0;
        let mut transmission = vec![1.0f32; w];
        let mut noise = NoiseSource::default();
        for v in 0..h {
            let row = v * w;
            let bg = &self.background[row..row + w];
            let out = &mut frame.data[row..row + w];
            match rng.as_deref_mut() {
                Some(r) => {
                    // Four pixels per 64-bit draw, 16 bits each.
                    let sig = &self.background_sigma[row..row + w];
                    let table = &self.normal[..];
                    for ((o, b), s) in out.chunks_mut(4).zip(bg.chunks(4)).zip(sig.chunks(4)) {
                        let bits = r.next_u64();
                        for k in 0..o.len() {
                            let n = table[((bits >> (16 * k)) & 0xFFFF) as usize];
                            o[k] = quantise(b[k] + s[k] * n);
                        }
                    }
                }
                None => {
                    for (o, &b) in out.iter_mut().zip(bg) {
                        *o = quantise(b);
                    }
                }
            }
            // Discs crossing this row: the span they touch, redrawn with their transmission.
            let yc = v as f64 + 0.5;
            let (mut lo, mut hi) = (w, 0);
            for disc in discs {
                // A smeared disc: the circle about the middle of its travel that holds it.
                let (offset, spread) = disc.travel.bounds();
                let mid = disc.centre_px + offset;
                let dy = yc - mid.y;
                let r = disc.radius_px + reach + spread;
                if dy.abs() >= r {
                    continue;
                }
                let half = (r * r - dy * dy).sqrt();
                let u0 = (mid.x - half).floor().max(0.0) as usize;
                let u1 = ((mid.x + half).ceil().max(0.0) as usize).min(w);
                // Samples at equal steps of time, about two per pixel moved.
                let samples = (2.0 * disc.travel.length_px()).ceil().clamp(1.0, 32.0) as usize;
                for (u, t) in transmission.iter_mut().enumerate().take(u1).skip(u0) {
                    let pixel = Vector2::new(u as f64 + 0.5, yc);
                    let mean = if samples == 1 {
                        self.disc_transmission(disc, (pixel - disc.centre_px).norm())
                    } else {
                        (0..samples)
                            .map(|k| {
                                let f = (k as f64 + 0.5) / samples as f64;
                                let c = disc.centre_px + disc.travel.at(f);
                                self.disc_transmission(disc, (pixel - c).norm())
                            })
                            .sum::<f64>()
                            / samples as f64
                    };
                    *t *= mean as f32;
                }
                lo = lo.min(u0);
                hi = hi.max(u1);
            }
            for u in lo..hi {
                let clean = bg[u] * transmission[u];
                transmission[u] = 1.0;
                out[u] = match rng.as_deref_mut() {
                    Some(r) => {
                        let level = (clean.max(0.0) as usize).min(SIGMA_LEVELS - 1);
                        quantise(clean + self.sigma_by_level[level] * noise.next(r, &self.normal))
                    }
                    None => quantise(clean),
                };
            }
        }
    }

    /// Transmission of `disc` at distance `d` [px] from its centre.
    fn disc_transmission(&self, disc: &Disc, d: f64) -> f64 {
        let cover =
            0.5 * erfc((d - disc.radius_px) / (std::f64::consts::SQRT_2 * self.edge_sigma_px));
        let mut t = 1.0 - disc.contrast * cover;
        if let Some((width, peak)) = disc.lens {
            t += (peak - (1.0 - disc.contrast)) * (-0.5 * d * d / (width * width)).exp() * cover;
        }
        t
    }
}

fn quantise(x: f32) -> u8 {
    (x + 0.5).clamp(0.0, 255.0) as u8
}

/// Hands out four table-normal deviates per 64-bit random draw.
#[derive(Default)]
struct NoiseSource {
    bits: u64,
    left: u8,
}

impl NoiseSource {
    #[inline]
    fn next(&mut self, rng: &mut (impl RngCore + ?Sized), table: &[f32]) -> f32 {
        if self.left == 0 {
            self.bits = rng.next_u64();
            self.left = 4;
        }
        let index = (self.bits & 0xFFFF) as usize;
        self.bits >>= 16;
        self.left -= 1;
        table[index]
    }
}

/// Standard normal quantiles at the midpoints (k + 1/2) / 65536, rescaled to unit variance.
fn normal_table() -> Vec<f32> {
    let raw: Vec<f64> = (0..NORMAL_TABLE)
        .map(|k| inverse_normal_cdf((k as f64 + 0.5) / NORMAL_TABLE as f64))
        .collect();
    let var = raw.iter().map(|x| x * x).sum::<f64>() / NORMAL_TABLE as f64;
    let scale = 1.0 / var.sqrt();
    raw.iter().map(|x| (x * scale) as f32).collect()
}

/// Inverse of the standard normal CDF: P. J. Acklam's rational approximation (relative error
/// below 1.15e-9).
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383_577_518_672_69e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    const P_LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - P_LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Complementary error function: Abramowitz & Stegun 7.1.26 (absolute error below 1.5e-7).
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let tail = poly * (-z * z).exp();
    if x >= 0.0 {
        tail
    } else {
        2.0 - tail
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erfc_matches_known_values() {
        // erfc(0) = 1, erfc(1) = 0.157299207050285, erfc(-0.5) = 1.520499877813047.
        assert!((erfc(0.0) - 1.0).abs() < 2e-7);
        assert!((erfc(1.0) - 0.157_299_207_050_285).abs() < 2e-7);
        assert!((erfc(-0.5) - 1.520_499_877_813_047).abs() < 2e-7);
    }

    #[test]
    fn normal_quantiles() {
        assert!((inverse_normal_cdf(0.975) - 1.959_963_984_540_054).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.001) + 3.090_232_306_167_814).abs() < 1e-8);
        assert!(inverse_normal_cdf(0.5).abs() < 1e-15);
        let t = normal_table();
        let mean: f64 = t.iter().map(|&x| x as f64).sum::<f64>() / t.len() as f64;
        assert!(mean.abs() < 1e-6);
    }
}
