//! Issue 26, item 2: the actuation delay identified on the twin from the bead's response to
//! the excitation. The truth is the twin's own timing settings (`sim.timing`: whole loop
//! periods plus the processing delay), never the estimator's; the loop is told a wrong delay
//! first and must find the right one.

use microsteer::config::Config;
use microsteer::experiments::suite::{experiments, twin_core, Setup, Twin};
use microsteer::runtime::Event;

fn step() -> microsteer::experiments::suite::Experiment {
    experiments().into_iter().find(|e| e.key == "step").unwrap()
}

#[test]
fn the_delay_is_identified_within_three_milliseconds_at_30_and_100_hz() {
    let mut found = Vec::new();
    for (rate, told) in [(30.0, 1.5), (100.0, 0.5)] {
        let twin = Twin {
            told_delay_factor: told,
            ..Twin::harder()
        };
        let truth = twin.delay_s(rate);
        let (mut core, _) =
            twin_core(&step(), &Setup::best_at(rate), 3, &Config::default(), &twin).unwrap();
        core.start_timing_identification().unwrap();
        // A second run cannot start beside it.
        assert!(core.start_timing_identification().is_err());
        let mut events = Vec::new();
        let limit = (20.0 * rate) as usize;
        for _ in 0..limit {
            let out = core.tick();
            events.extend(out.events);
            if !core.timing_running() {
                break;
            }
        }
        assert!(!core.timing_running(), "{rate} Hz: still running");
        let t = core.telemetry();
        let info = t.timing_identification.clone().unwrap();
        assert_eq!(info.state, "done", "{rate} Hz: {info:?}");
        let delay = info.delay_s.unwrap();
        eprintln!(
            "{rate} Hz: delay {:.2} ms (truth {:.2}, told {:.2}), interval {:?}, exposure {:?} ({:?}), residual {:.3} um (told {:.3}), {} frames, {} left out",
            delay * 1e3,
            truth * 1e3,
            told * truth * 1e3,
            info.delay_interval_s,
            info.exposure_s,
            info.exposure_refused,
            info.rms_residual_um.unwrap(),
            info.rms_residual_told_um.unwrap(),
            info.frames,
            info.left_out
        );
        found.push((rate, delay, truth));
        // It is what the loop uses now, and says so.
        assert_eq!(core.config().estimator.actuation_delay_s, delay);
        assert_eq!(t.calibration_status.timing, "identified");
        assert!(!t.calibration_status.uncalibrated.contains(&"timing"));
        assert!(events
            .iter()
            .any(|e| matches!(e, Event::TimingIdentified { delay_s, .. } if *delay_s == delay)));
        assert!(t.faults.is_empty(), "{:?}", t.faults);
    }
    for (rate, delay, truth) in found {
        assert!(
            (delay - truth).abs() <= 0.003,
            "{rate} Hz: identified {:.2} ms, truth {:.2} ms",
            delay * 1e3,
            truth * 1e3
        );
    }
}

#[test]
fn on_the_marker_plate_it_is_refused_by_name() {
    let twin = Twin::harder();
    let (mut core, _) =
        twin_core(&step(), &Setup::best_at(30.0), 1, &Config::default(), &twin).unwrap();
    core.start_calibration().unwrap();
    let e = core.start_timing_identification().unwrap_err();
    assert!(e.to_string().contains("marker plate"), "{e}");
}

/// A stop (or any request, a fault) during the excitation ends it at once: the run reports
/// failed naming what came first, the coils are at zero on the next tick and the loop stays
/// idle (it never resumes a driving mode by itself).
#[test]
fn a_stop_during_the_excitation_ends_it_and_the_coils_go_to_zero() {
    use microsteer::runtime::requests::ModeBody;
    use microsteer::runtime::{Mode, NoTickClock, Request};
    for stop in [
        Request::SetMode(ModeBody { mode: Mode::Idle }),
        Request::Hold,
        Request::CalibrationStart,
    ] {
        let (mut core, _) = twin_core(
            &step(),
            &Setup::best_at(30.0),
            2,
            &Config::default(),
            &Twin::harder(),
        )
        .unwrap();
        core.start_timing_identification().unwrap();
        // Into the doublets: the coils are driven.
        let mut driven = false;
        for _ in 0..40 {
            driven |= core.tick().telemetry.currents_a.iter().any(|i| *i != 0.0);
        }
        assert!(driven, "the excitation drives the coils");
        let name = stop.name();
        let _ = core.request(stop, &NoTickClock);
        assert!(!core.timing_running(), "{name}: still running");
        let t = core.tick().telemetry;
        let info = t.timing_identification.unwrap();
        assert_eq!(info.state, "failed", "{name}");
        assert!(info.message.unwrap().contains(name), "{name}");
        if name != "hold" {
            assert_eq!(t.currents_a, [0.0; 4], "{name}: coils at zero");
            assert_eq!(t.mode, Mode::Idle, "{name}");
        }
    }
}
