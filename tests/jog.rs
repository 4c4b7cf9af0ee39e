//! Mode jog (issue 29 item 4): the bead driven by hand at a velocity through the water that
//! expires unless refreshed, bounded by `loop.jog_max_speed_um_s` and by what the coils can give
//! (refused by name, never clipped), ended by the e-stop, hold and idle; through REST and the
//! WebSocket with the lease as any command. Simulated (the twin); the loop tests call `tick`
//! themselves, so time moves one tick per call whatever the machine's speed.

use futures_util::{SinkExt, StreamExt};
use microsteer::config::Config;
use microsteer::control::Demand;
use microsteer::runtime::{CommandError, FaultKind, Mode};
use nalgebra::Vector2;
use serde_json::{json, Value};

use super::api::{call, listen, open_ws, start, test_config, wait_for, Server, Who};
use super::runtime::{core, run, truth};

/// One bead in still water without thermal motion: its velocity over ground is then the
/// velocity through the water, F / drag (PHYSICS.md), which is what a jog asks for.
fn still_water() -> Config {
    let mut c = Config::default();
    c.sim.extra_particles = 0;
    c.sim.disturbances.drift_sigma_um_s = 0.0;
    c.sim.disturbances.brownian = false;
    c.control_loop.rate_hz = 60.0;
    c
}

fn invalid_field(e: &CommandError) -> (&str, &str) {
    match e {
        CommandError::Invalid { field, message } => (field.as_str(), message.as_str()),
        other => panic!("expected a refusal naming a field, got {other:?}"),
    }
}

#[test]
fn a_jog_moves_the_bead_at_its_velocity_and_stops_pushing_when_not_refreshed() {
    let (mut core, sim) = core(still_water());
    run(&mut core, 5);
    let v = Vector2::new(60.0, -30.0);
    let answer = core.jog(v).unwrap();
    assert!(answer.started);
    assert_eq!(core.mode(), Mode::Jog);
    assert_eq!(answer.expires_in_s, 0.5);
    // Refreshed every 0.1 s (six ticks at 60 Hz) for 2 s of loop time.
    run(&mut core, 1);
    let (start, t0) = (truth(&sim), core.telemetry().time_s);
    for _ in 0..20 {
        run(&mut core, 6);
        assert!(!core.jog(v).unwrap().started);
    }
    let (moved, elapsed) = (truth(&sim) - start, core.telemetry().time_s - t0);
    // The twin's own physics against the closed form: displacement = velocity x time.
    let expected = v * elapsed;
    assert!(
        (moved - expected).norm() < 0.05 * expected.norm() + 2.0,
        "moved {moved:?} in {elapsed} s, expected {expected:?}"
    );
    let t = core.telemetry();
    assert_eq!(t.jog.velocity_um_s, Some([60.0, -30.0]));
    assert!(t.currents_a.iter().any(|i| *i != 0.0));
    // No refresh: within loop.jog_timeout_s (0.5 s = 30 ticks) it still pushes...
    run(&mut core, 20);
    assert!(core.telemetry().currents_a.iter().any(|i| *i != 0.0));
    // ...after it, the demand is zero and so are the coils, and the bead stays put.
    run(&mut core, 15);
    let t = core.telemetry();
    assert_eq!(t.mode, Mode::Jog, "the jog stays armed");
    assert_eq!(t.demand, Demand::Off);
    assert_eq!(t.currents_a, [0.0; 4]);
    assert_eq!(t.jog.velocity_um_s, Some([0.0, 0.0]));
    assert_eq!(t.jog.expires_in_s, Some(0.0));
    let here = truth(&sim);
    run(&mut core, 30);
    assert!((truth(&sim) - here).norm() < 1.0, "the bead stopped");
    // Released (zero): off at once, not after the timeout.
    core.jog(v).unwrap();
    run(&mut core, 3);
    assert!(core.telemetry().currents_a.iter().any(|i| *i != 0.0));
    assert!(!core.jog(Vector2::zeros()).unwrap().started);
    run(&mut core, 1);
    assert_eq!(core.telemetry().currents_a, [0.0; 4]);
    assert!(core.telemetry().jog.expires_in_s.is_none());
}

#[test]
fn a_jog_beyond_its_bounds_is_refused_by_name_and_changes_nothing() {
    let mut config = still_water();
    config.control_loop.jog_max_speed_um_s = 5000.0;
    let (mut core, _sim) = core(config.clone());
    // Before the first frame the bead is not tracked: nothing to drive.
    let e = core.jog(Vector2::new(10.0, 0.0)).unwrap_err();
    assert!(matches!(e, CommandError::Conflict { .. }), "{e:?}");
    run(&mut core, 5);
    let e = core.jog(Vector2::new(f64::NAN, 0.0)).unwrap_err();
    assert_eq!(invalid_field(&e).0, "velocity_um_s");
    let e = core.jog(Vector2::new(6000.0, 0.0)).unwrap_err();
    let (field, message) = invalid_field(&e);
    assert_eq!(field, "velocity_um_s");
    assert!(message.contains("loop.jog_max_speed_um_s"), "{message}");
    // Components within the setting, the vector longer than it: a conflict naming the field.
    let e = core.jog(Vector2::new(4000.0, 4000.0)).unwrap_err();
    let CommandError::Conflict { message } = &e else {
        panic!("{e:?}")
    };
    assert!(
        message.starts_with("velocity_um_s") && message.contains("loop.jog_max_speed_um_s"),
        "{message}"
    );
    // Within the setting but beyond the coils' reach in that direction at the bead: it depends
    // on where the bead is, a conflict naming the field.
    let e = core.jog(Vector2::new(0.0, 3000.0)).unwrap_err();
    let CommandError::Conflict { message } = &e else {
        panic!("{e:?}")
    };
    assert!(
        message.starts_with("velocity_um_s") && message.contains("force-authority"),
        "{message}"
    );
    assert_eq!(core.mode(), Mode::Idle, "a refused jog changes nothing");
    assert_eq!(core.telemetry().jog.velocity_um_s, None);
    // The reach a jog is checked against is the force-authority map's value at the bead,
    // computed here independently by the authority module (72 directions, +x first).
    let at = core.position_um().unwrap();
    let model = microsteer::physics::ForceModel::new(
        microsteer::config::compose::field_model(&config).unwrap(),
        &config.particle,
        &config.water,
    );
    let speeds = microsteer::authority::speeds_at(
        &model,
        at,
        config.coils.max_current_a,
        72,
        &microsteer::authority::CpuAuthority,
    )
    .unwrap();
    let answer = core.jog(Vector2::new(20.0, 0.0)).unwrap();
    let reach = answer.reach_um_s.unwrap();
    assert!(
        (reach - speeds[0]).abs() < 1e-6 * speeds[0],
        "{reach} vs {}",
        speeds[0]
    );
    // Just above the reach along +x is refused, just below accepted.
    assert!(core.jog(Vector2::new(reach * 1.01, 0.0)).is_err());
    assert!(core.jog(Vector2::new(reach * 0.99, 0.0)).is_ok());
}

#[test]
fn the_estop_hold_and_idle_end_a_jog_and_a_fault_refuses_one() {
    let (mut core, sim) = core(still_water());
    run(&mut core, 5);
    let v = Vector2::new(0.0, 50.0);
    // A zero jog in another mode changes nothing.
    assert!(!core.jog(Vector2::zeros()).unwrap().started);
    assert_eq!(core.mode(), Mode::Idle);

    core.jog(v).unwrap();
    run(&mut core, 3);
    core.hold_here().unwrap();
    assert_eq!(core.mode(), Mode::Hold);
    assert!(core.telemetry().jog.velocity_um_s.is_none());

    core.jog(v).unwrap();
    run(&mut core, 3);
    core.set_mode(Mode::Idle).unwrap();
    run(&mut core, 1);
    assert_eq!(core.telemetry().currents_a, [0.0; 4]);

    core.jog(v).unwrap();
    run(&mut core, 3);
    assert!(sim.with_world(|w| w.commanded_currents()).max_abs() > 0.0);
    core.emergency_stop("test");
    assert_eq!(sim.with_world(|w| w.commanded_currents()).max_abs(), 0.0);
    assert_eq!(core.mode(), Mode::Idle);
    let e = core.jog(v).unwrap_err();
    assert!(matches!(e, CommandError::Conflict { .. }), "{e:?}");
    assert_eq!(core.telemetry().faults[0].kind, FaultKind::EmergencyStop);
    core.reset();

    // Mode jog set by hand waits for a demand with the coils at zero, even after an earlier
    // jog whose demand had not expired yet.
    core.jog(v).unwrap();
    core.set_mode(Mode::Idle).unwrap();
    core.set_mode(Mode::Jog).unwrap();
    run(&mut core, 3);
    assert_eq!(core.telemetry().currents_a, [0.0; 4]);
    assert_eq!(core.telemetry().demand, Demand::Off);
}

/// `PUT /api/v1/jog` with `body` as `who`.
async fn put_jog(s: &Server, who: Who, body: Value) -> (u16, Value) {
    let (status, answer) = call(s, "PUT", "/api/v1/jog", who, Some(body)).await;
    (status.as_u16(), answer)
}

#[tokio::test(flavor = "multi_thread")]
async fn jog_over_rest_takes_the_lease_and_refusals_name_the_field() {
    let s = start(test_config()).await;
    let body = json!({"vx_um_s": 40.0, "vy_um_s": 0.0});
    assert_eq!(put_jog(&s, Who::Viewer, body.clone()).await.0, 401);
    let (status, answer) = put_jog(&s, Who::Operator("alice"), body.clone()).await;
    assert_eq!(status, 200, "{answer}");
    assert_eq!(answer["started"], true);
    assert_eq!(s.handle.telemetry().mode, Mode::Jog);
    // Another operator is refused while alice holds the lease: bob could not take it, so his
    // jog carries no lease id (401 lease_required, as any command without one).
    let (status, answer) = put_jog(&s, Who::Operator("bob"), body.clone()).await;
    assert_eq!(
        (status, &answer["error"]),
        (401, &json!("lease_required")),
        "{answer}"
    );
    for _ in 0..5 {
        let (status, answer) = put_jog(&s, Who::Operator("alice"), body.clone()).await;
        assert_eq!((status, &answer["started"]), (200, &json!(false)));
    }
    // The audit log keeps the jog that started (and bob's refused ones: the tests' client, as
    // a script would, tries once more after lease_required), not every refresh.
    let (_, audit) = call(&s, "GET", "/api/v1/audit", Who::Operator("alice"), None).await;
    let jogs = |client: &str, ok: bool| {
        audit["entries"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["action"] == "jog" && e["client"] == client && e["ok"] == ok)
            .count()
    };
    assert_eq!((jogs("alice", true), jogs("bob", false)), (1, 2), "{audit}");
    let too_fast = json!({"vx_um_s": 1e4, "vy_um_s": 0.0});
    let (status, answer) = put_jog(&s, Who::Operator("alice"), too_fast).await;
    assert_eq!(
        (status, answer["field"].as_str()),
        (422, Some("velocity_um_s"))
    );
    let half = json!({"vx_um_s": 1.0});
    assert_eq!(put_jog(&s, Who::Operator("alice"), half).await.0, 400);
    // The e-stop ends it.
    let (status, _) = call(&s, "POST", "/api/v1/estop", Who::Operator("alice"), None).await;
    assert_eq!(status, 200);
    wait_for(&s.handle, |t| {
        t.mode == Mode::Idle && t.currents_a == [0.0; 4]
    })
    .await;
    let (status, answer) = put_jog(&s, Who::Operator("alice"), body).await;
    assert_eq!(status, 409, "{answer}");
    s.handle.shutdown().await;
}

/// A jog drives the coils and spends the caller's command budget like any command
/// (`server.command_rate_per_s`: 429 past it); a zero jog, the stick released, only takes force
/// away and is never refused for the rate, as the stops are not (`Action::never_limited`).
#[tokio::test(flavor = "multi_thread")]
async fn a_release_is_never_rate_limited_and_a_jog_is() {
    let mut config = test_config();
    config.server.command_rate_per_s = 1.0;
    let s = start(config).await;
    let push = json!({"vx_um_s": 40.0, "vy_um_s": 0.0});
    // At one command a second (bursts of two) a quick run of jogs meets the limit.
    let mut limited = None;
    for _ in 0..50 {
        let (status, answer) = put_jog(&s, Who::Operator("alice"), push.clone()).await;
        if status == 429 {
            limited = Some(answer);
            break;
        }
        assert_eq!(status, 200, "{answer}");
    }
    let limited = limited.expect("50 jogs in a row within one command a second");
    assert_eq!(limited["error"], "rate_limited", "{limited}");
    assert_eq!(s.handle.telemetry().mode, Mode::Jog);
    // The releases right behind it pass, every one.
    let release = json!({"vx_um_s": 0.0, "vy_um_s": -0.0});
    for _ in 0..5 {
        let (status, answer) = put_jog(&s, Who::Operator("alice"), release.clone()).await;
        assert_eq!(status, 200, "{answer}");
        assert_eq!(answer["velocity_um_s"], json!([0.0, 0.0]), "{answer}");
    }
    wait_for(&s.handle, |t| {
        t.mode == Mode::Jog && t.jog.velocity_um_s == Some([0.0, 0.0]) && t.currents_a == [0.0; 4]
    })
    .await;
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_jog_over_the_websocket_expires_when_the_page_goes_silent() {
    let s = start(test_config()).await;
    let addr = listen(&s).await;
    let mut ws = open_ws(addr, true).await;
    let command = json!({"type": "command", "id": 1, "action": "jog", "body": {"vx_um_s": -50.0, "vy_um_s": 20.0}});
    ws.send(tokio_tungstenite::tungstenite::Message::Text(
        command.to_string().into(),
    ))
    .await
    .unwrap();
    let reply = loop {
        let m = ws.next().await.expect("a message").unwrap();
        if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["type"] == "reply" {
                break v;
            }
        }
    };
    assert_eq!(reply["ok"], true, "{reply}");
    assert_eq!(reply["result"]["started"], true);
    wait_for(&s.handle, |t| {
        t.mode == Mode::Jog && t.currents_a.iter().any(|i| *i != 0.0)
    })
    .await;
    // The page sends nothing more (the socket stays open): the demand lapses on its own.
    wait_for(&s.handle, |t| {
        t.mode == Mode::Jog && t.currents_a == [0.0; 4] && t.jog.velocity_um_s == Some([0.0, 0.0])
    })
    .await;
    drop(ws);
    s.handle.shutdown().await;
}
