//! [`InnovationMonitor`]: does the state estimator's model still describe the bead? (issue 26,
//! item 4.)
//!
//! A Kalman filter whose model is right sees innovations (measurement minus prediction) that
//! are white with the covariance `S` it computes itself, so each frame's normalised innovation
//! squared `NIS = r^T S^-1 r` is chi-square with 2 degrees of freedom (two axes), and the mean
//! of `N` of them is chi-square with `2N` degrees of freedom divided by `N` (Bar-Shalom, Li and
//! Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, section 5.4:
//! the NIS consistency test). A plant stronger or weaker than the model, a delay that is not
//! the one configured or a drift faster than assumed puts the mean above the band; a model
//! more pessimistic than the bead (its noise and force uncertainty overstated) puts it below.
//!
//! Only above the band is a mismatch: the bead does worse than the model allows, so the
//! estimate's error is larger than its covariance says and the controller and the outlier gate
//! trust it too much. Below the band the estimate is better than it claims (`pessimistic`, as
//! with `estimator.force_uncertainty`'s 20 % once the force gain is identified): safe, said in
//! the telemetry, not raised as a fault of the model.
//!
//! The band over the window's samples comes from the Wilson–Hilferty approximation of the
//! chi-square quantile, `chi2_k(z) ~ k (1 - 2/(9k) + z sqrt(2/(9k)))^3` (Wilson and Hilferty
//! 1931; 1.8 % below the exact quantile at k = 10, z = -2.33, closer as k grows, and a window
//! holds 2 x 30..300 degrees of freedom), `z` standard normal
//! deviations wide (`identification.mismatch_band_sigma`). A refused measurement (beyond the
//! outlier gate) counts at the gate, the least it was. The verdict needs the mean above the
//! band for `identification.mismatch_hold_s` without a break (and inside for as long to clear):
//! one odd frame never raises it.
//!
//! Pure: no clock (time is the frame's timestamp), no I/O.

use std::collections::VecDeque;

/// The monitor's settings (from `[identification]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonitorSettings {
    /// The mean is taken over the samples of the last this long [s].
    pub window_s: f64,
    /// The band's half-width in standard normal deviations.
    pub band_sigma: f64,
    /// Above (or back out of above) the band this long without a break changes the verdict [s].
    pub hold_s: f64,
    /// A window with fewer samples judges nothing (a lost bead, the first frames).
    pub min_samples: usize,
}

/// The monitor's view now.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MonitorState {
    /// Mean normalised innovation squared over the window (2 when the model is right).
    pub mean_nis: f64,
    /// The band the mean stays in with a right model, [low, high].
    pub band: [f64; 2],
    /// Samples in the window.
    pub samples: usize,
    /// Where the mean is now against the band: `consistent` (inside), `optimistic` (above: the
    /// bead does worse than the model allows) or `pessimistic` (below).
    pub verdict: &'static str,
    /// The mean has been above the band since this time [s].
    pub outside_since_s: Option<f64>,
    /// The verdict: the model does not describe the bead.
    pub mismatch: bool,
}

/// What a sample changed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Verdict {
    /// The verdict did not change.
    Same,
    /// The mean has been above the band for the hold time: the model is wrong.
    Mismatch { mean_nis: f64, band: [f64; 2] },
    /// The mean has been back in the band for the hold time.
    Matched,
}

/// Chi-square quantile at `z` standard deviations for `k` degrees of freedom (Wilson–Hilferty).
pub fn chi_square_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    (k * (1.0 - a + z * a.sqrt()).powi(3)).max(0.0)
}

/// The band of the mean of `n` two-axis NIS samples, `z` deviations wide.
pub fn mean_nis_band(n: usize, z: f64) -> [f64; 2] {
    let k = 2.0 * n as f64;
    let n = n as f64;
    [
        chi_square_quantile(k, -z) / n,
        chi_square_quantile(k, z) / n,
    ]
}

/// The running NIS consistency test.
#[derive(Clone, Debug)]
pub struct InnovationMonitor {
    settings: MonitorSettings,
    /// (timestamp [s], NIS) of each sample in the window.
    window: VecDeque<(f64, f64)>,
    sum: f64,
    outside_since_s: Option<f64>,
    inside_since_s: Option<f64>,
    mismatch: bool,
}

impl InnovationMonitor {
    pub fn new(settings: MonitorSettings) -> Self {
        InnovationMonitor {
            settings,
            window: VecDeque::new(),
            sum: 0.0,
            outside_since_s: None,
            inside_since_s: None,
            mismatch: false,
        }
    }

    /// The filter restarted: its earlier innovations say nothing of the new start. The
    /// verdict stays until the new samples judge it.
    pub fn restart(&mut self) {
        self.window.clear();
        self.sum = 0.0;
        self.outside_since_s = None;
        self.inside_since_s = None;
    }

    /// One frame's normalised innovation squared at `time_s` (a refused measurement: the
    /// gate's square).
    pub fn observe(&mut self, time_s: f64, nis: f64) -> Verdict {
        if !(time_s.is_finite() && nis.is_finite() && nis >= 0.0) {
            return Verdict::Same;
        }
        self.window.push_back((time_s, nis));
        self.sum += nis;
        while let Some(&(t, v)) = self.window.front() {
            if t > time_s - self.settings.window_s {
                break;
            }
            self.sum -= v;
            self.window.pop_front();
        }
        if self.window.is_empty() {
            self.sum = 0.0;
        }
        let Some(state) = self.state() else {
            return Verdict::Same;
        };
        if state.mean_nis > state.band[1] {
            self.inside_since_s = None;
            let since = *self.outside_since_s.get_or_insert(time_s);
            if !self.mismatch && time_s - since >= self.settings.hold_s {
                self.mismatch = true;
                return Verdict::Mismatch {
                    mean_nis: state.mean_nis,
                    band: state.band,
                };
            }
        } else {
            self.outside_since_s = None;
            let since = *self.inside_since_s.get_or_insert(time_s);
            if self.mismatch && time_s - since >= self.settings.hold_s {
                self.mismatch = false;
                return Verdict::Matched;
            }
        }
        Verdict::Same
    }

    /// The view now: the mean and band once the window holds enough samples, else `None`.
    pub fn state(&self) -> Option<MonitorState> {
        let n = self.window.len();
        if n < self.settings.min_samples.max(1) {
            return None;
        }
        let mean_nis = self.sum.max(0.0) / n as f64;
        let band = mean_nis_band(n, self.settings.band_sigma);
        Some(MonitorState {
            mean_nis,
            band,
            verdict: if mean_nis > band[1] {
                "optimistic"
            } else if mean_nis < band[0] {
                "pessimistic"
            } else {
                "consistent"
            },
            samples: n,
            outside_since_s: self.outside_since_s,
            mismatch: self.mismatch,
        })
    }

    /// The verdict (kept while the window refills after a restart).
    pub fn mismatch(&self) -> bool {
        self.mismatch
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift64*) and Box–Muller normals.
    struct Normals(u64);
    impl Normals {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn normal(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    fn settings() -> MonitorSettings {
        MonitorSettings {
            window_s: 3.0,
            band_sigma: 3.3,
            hold_s: 2.0,
            min_samples: 30,
        }
    }

    #[test]
    fn wilson_hilferty_matches_tabulated_chi_square_quantiles() {
        // Tabulated (e.g. NIST/SEMATECH e-Handbook, table 1.3.6.7.4): chi2(0.99; 10) = 23.209,
        // chi2(0.01; 10) = 2.558, chi2(0.975; 100) = 129.561, chi2(0.025; 100) = 74.222.
        for (k, z, want) in [
            (10.0, 2.326_348, 23.209),
            (10.0, -2.326_348, 2.558),
            (100.0, 1.959_964, 129.561),
            (100.0, -1.959_964, 74.222),
        ] {
            let got = chi_square_quantile(k, z);
            assert!(
                (got - want).abs() < 0.02 * want,
                "k {k} z {z}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn a_right_model_stays_in_the_band_and_a_wrong_one_leaves_it() {
        let dt = 1.0 / 30.0;
        for (scale, want_mismatch, verdict) in [
            (1.0, false, "consistent"),
            (2.0, true, "optimistic"),
            (0.3, false, "pessimistic"),
        ] {
            // Innovations of a filter whose covariance is `scale` times too small (or large).
            let mut monitor = InnovationMonitor::new(settings());
            let mut normals = Normals(0x9E37_79B9_7F4A_7C15);
            let mut raised = None;
            for k in 0..3000 {
                let (x, y) = (normals.normal(), normals.normal());
                let t = k as f64 * dt;
                if let Verdict::Mismatch { .. } = monitor.observe(t, scale * (x * x + y * y)) {
                    raised.get_or_insert(t);
                }
            }
            assert_eq!(raised.is_some(), want_mismatch, "scale {scale}: {raised:?}");
            if let Some(t) = raised {
                // The window fills (1 s for min_samples), then the hold: about 3 s.
                assert!(t < 6.0, "scale {scale}: raised at {t} s");
            }
            let state = monitor.state().unwrap();
            assert_eq!(state.verdict, verdict, "scale {scale}");
            assert!(
                (state.mean_nis - 2.0 * scale).abs() < 0.5 * scale,
                "{state:?}"
            );
        }
    }

    #[test]
    fn the_verdict_clears_once_the_model_is_right_again_and_survives_a_restart() {
        let dt = 1.0 / 30.0;
        let mut monitor = InnovationMonitor::new(settings());
        let mut normals = Normals(7);
        let mut t = 0.0;
        let mut sample = |monitor: &mut InnovationMonitor, scale: f64, t: &mut f64| {
            let (x, y) = (normals.normal(), normals.normal());
            *t += dt;
            monitor.observe(*t, scale * (x * x + y * y))
        };
        for _ in 0..300 {
            sample(&mut monitor, 3.0, &mut t);
        }
        assert!(monitor.mismatch());
        monitor.restart();
        assert!(
            monitor.mismatch(),
            "a restart does not clear the verdict by itself"
        );
        assert!(monitor.state().is_none());
        let mut cleared = false;
        for _ in 0..600 {
            cleared |= sample(&mut monitor, 1.0, &mut t) == Verdict::Matched;
        }
        assert!(cleared && !monitor.mismatch());
    }

    #[test]
    fn bad_samples_are_ignored() {
        let mut monitor = InnovationMonitor::new(settings());
        assert_eq!(monitor.observe(0.0, f64::NAN), Verdict::Same);
        assert_eq!(monitor.observe(f64::INFINITY, 1.0), Verdict::Same);
        assert_eq!(monitor.observe(0.0, -1.0), Verdict::Same);
        assert!(monitor.state().is_none());
    }
}
