//! Issue 26, item 1: the online force-gain identification on the twin. The truth is computed
//! from the twin's settings alone (the plant's force over the model's and the bead's size),
//! never from the estimator: force ~ alpha (force factor included) x field^2 x volume, Stokes
//! drag ~ diameter, so the bead's speed over the model's is
//! `force_factor (1 + alpha_error) (1 + field_scale_error)^2 (1 + diameter_error)^2`.

use std::sync::Mutex;

use microsteer::config::Config;
use microsteer::experiments::suite::{experiments, run_with, RunRecorder, Setup, Twin};
use microsteer::runtime::Telemetry;

/// One tick's identified gain and its sigma (`None`: identification off).
type GainTick = (Option<f64>, Option<f64>);

/// Keeps each tick's identification telemetry.
#[derive(Default)]
struct Gains(Mutex<Vec<GainTick>>);

impl RunRecorder for Gains {
    fn begin(&self, _name: &str, _config: &Config) -> Result<(), String> {
        Ok(())
    }
    fn tick(&self, t: Telemetry, _frame: Option<std::sync::Arc<microsteer::frame::Frame>>) {
        let id = t.identification;
        self.0
            .lock()
            .unwrap()
            .push((id.map(|i| i.force_gain), id.map(|i| i.force_gain_sigma)));
    }
    fn end(&self, _fault: Option<&str>) -> Result<(), String> {
        Ok(())
    }
}

fn circle() -> microsteer::experiments::suite::Experiment {
    experiments()
        .into_iter()
        .find(|e| e.key == "circle")
        .unwrap()
}

/// The harder twin with its coils where the model has them (their offset makes the gain
/// depend on where the bead is, which a scalar cannot be checked against).
fn twin(force_factor: f64) -> Twin {
    Twin {
        coil_offset_um: 0.0,
        force_factor: Some(force_factor),
        ..Twin::harder()
    }
}

fn truth(t: &Twin) -> f64 {
    t.force_factor.unwrap_or(1.0)
        * (1.0 + t.alpha_error)
        * (1.0 + t.field_scale_error).powi(2)
        * (1.0 + t.diameter_error).powi(2)
}

#[test]
fn the_identified_force_gain_is_within_five_percent_of_the_twin_after_five_seconds_of_motion() {
    for (force_factor, seed) in [(0.6, 1), (1.4, 2)] {
        let twin = twin(force_factor);
        let want = truth(&twin);
        let gains = Gains::default();
        let r = run_with(
            &circle(),
            &Setup::best_at(30.0),
            5.0,
            seed,
            &Config::default(),
            &twin,
            Some(&gains),
        )
        .unwrap();
        assert!(r.fault.is_none(), "{:?}", r.fault);
        let ticks = gains.0.lock().unwrap();
        let (gain, sigma) = *ticks.last().unwrap();
        let (gain, sigma) = (gain.unwrap(), sigma.unwrap());
        eprintln!(
            "force factor {force_factor}: identified {gain:.4} +- {sigma:.4}, truth {want:.4}"
        );
        assert!(
            (gain - want).abs() <= 0.05 * want,
            "force factor {force_factor}: identified {gain:.4} (sigma {sigma:.4}), truth {want:.4}"
        );
        // It says how sure it is, and that is not far off.
        assert!(sigma < 0.05 * want, "sigma {sigma}");
        assert!(
            (gain - want).abs() < 4.0 * sigma + 0.01 * want,
            "{gain} {sigma} {want}"
        );
    }
}

#[test]
fn with_identification_off_the_telemetry_says_so() {
    let mut config = Config::default();
    config.identification.enabled = false;
    let gains = Gains::default();
    run_with(
        &circle(),
        &Setup::best_at(30.0),
        0.5,
        1,
        &config,
        &twin(1.0),
        Some(&gains),
    )
    .unwrap();
    assert!(gains.0.lock().unwrap().iter().all(|t| t.0.is_none()));
}
