//! Issue 26, item 4: the model-mismatch monitor on the twin. The twin's settings alone say
//! whether the estimator's model is right (the easy twin is the model; a plant 1.4 times as
//! strong with the identification off, or a delay the loop is told wrong, is not); the
//! monitor must tell them apart from the innovations, and say so in the telemetry and as an
//! event.

use std::sync::Mutex;

use microsteer::config::Config;
use microsteer::experiments::suite::{experiments, run_with, RunRecorder, Setup, Twin};
use microsteer::runtime::Telemetry;

/// Each tick's (time, mean NIS, model_mismatch).
#[derive(Default)]
struct Watch(Mutex<Vec<(f64, Option<f64>, bool)>>);

impl RunRecorder for Watch {
    fn begin(&self, _name: &str, _config: &Config) -> Result<(), String> {
        Ok(())
    }
    fn tick(&self, t: Telemetry, _frame: Option<std::sync::Arc<microsteer::frame::Frame>>) {
        let mean = t.innovations.and_then(|i| i.mean_nis);
        self.0
            .lock()
            .unwrap()
            .push((t.time_s, mean, t.model_mismatch));
    }
    fn end(&self, _fault: Option<&str>) -> Result<(), String> {
        Ok(())
    }
}

fn experiment(key: &str) -> microsteer::experiments::suite::Experiment {
    experiments().into_iter().find(|e| e.key == key).unwrap()
}

/// The circle at 30 Hz for `duration_s` on `twin` with `config`: (median mean NIS, fraction
/// of ticks with model_mismatch, first time it was raised).
fn watch(twin: &Twin, config: &Config, seed: u64, duration_s: f64) -> (f64, f64, Option<f64>) {
    let w = Watch::default();
    let r = run_with(
        &experiment("circle"),
        &Setup::best_at(30.0),
        duration_s,
        seed,
        config,
        twin,
        Some(&w),
    )
    .unwrap();
    assert!(r.fault.is_none(), "{:?}", r.fault);
    let ticks = w.0.lock().unwrap();
    let mut means: Vec<f64> = ticks.iter().filter_map(|t| t.1).collect();
    means.sort_by(f64::total_cmp);
    let median = means.get(means.len() / 2).copied().unwrap_or(f64::NAN);
    let raised = ticks.iter().filter(|t| t.2).count() as f64 / ticks.len() as f64;
    let first = ticks.iter().find(|t| t.2).map(|t| t.0);
    (median, raised, first)
}

/// A filter that claims a 2 % force model, with the identification off.
fn sure_of_its_model() -> Config {
    let mut c = Config::default();
    c.identification.enabled = false;
    c.estimator.force_uncertainty = 0.02;
    c
}

#[test]
fn the_monitor_raises_model_mismatch_when_the_bead_does_worse_than_the_model_allows() {
    let stronger = Twin {
        force_factor: Some(1.4),
        coil_offset_um: 0.0,
        ..Twin::harder()
    };
    let cases: [(&str, Twin, Config, bool); 5] = [
        ("easy, defaults", Twin::easy(), Config::default(), false),
        ("harder, defaults", Twin::harder(), Config::default(), false),
        (
            "easy, 2 % claimed",
            Twin::easy(),
            sure_of_its_model(),
            false,
        ),
        (
            "1.4 x stronger, 2 % claimed",
            stronger.clone(),
            sure_of_its_model(),
            true,
        ),
        (
            "1.4 x stronger and told 1.5 x the delay, 2 % claimed",
            Twin {
                told_delay_factor: 1.5,
                ..stronger.clone()
            },
            sure_of_its_model(),
            true,
        ),
    ];
    let mut wrong = Vec::new();
    for (name, twin, config, want) in cases {
        let (median, raised, first) = watch(&twin, &config, 1, 10.0);
        eprintln!("{name}: median mean NIS {median:.2}, model_mismatch {raised:.2} of ticks, first at {first:?}");
        if (raised > 0.0) != want {
            wrong.push(format!(
                "{name}: model_mismatch {raised:.2} of ticks (median mean NIS {median:.2})"
            ));
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}
