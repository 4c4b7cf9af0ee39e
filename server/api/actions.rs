//! Everything a client may ask the rig to do, in one place: REST handlers and WebSocket
//! commands both build an [`Action`] and call [`perform`], so both get the same checks (role,
//! lease, values) and the same answers. An action is either one of the loop's requests
//! ([`Request`], carried to the loop as data and applied there) or one the server carries out
//! itself ([`ServerAction`]: the e-stop, the lease, saving a calibration, the twin's faults, the
//! runs).

use serde::Deserialize;
use serde_json::{json, Value};

use super::auth::{Actor, Role};
use super::error::ApiError;
use super::replies::{InjectedReply, LeaseReleasedReply, LeaseTakenReply, Reply, StoppedReply};
use super::AppState;
use crate::rig::sim::SimFaults;
use crate::rig::RigError;
use crate::runtime::requests::{LoopReply, RevisionReply, Written};
use crate::runtime::{Command, CommandError, PlannerChoice, Request, Resource};

pub use crate::control::path::presets::VIEW_MARGIN_PX as PRESET_MARGIN_PX;
pub use crate::runtime::requests::{
    ClicksBody, ControllerPatch, InsertWaypointBody, JogBody, ModeBody, ObstaclesBody, PixelBody,
    PlanBody, PointBody, PresetBody, SelectBody, WaypointsBody,
};

/// A fault to inject into the twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum InjectedFault {
    Timeout,
    Disconnected,
    Protocol,
    /// Coils only: the driver panics on its next write (a bug in the loop thread), to show
    /// that a crashed loop zeroes the coils, answers 503 and stops the server.
    Panic,
}

impl InjectedFault {
    /// The faults a camera may be given, by their wire names: all but `panic`, which is for
    /// the coils only (`perform` refuses it for the camera; the document states this list).
    pub const CAMERA: [&'static str; 3] = ["timeout", "disconnected", "protocol"];
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SimFaultsBody {
    #[serde(default)]
    pub camera: Option<InjectedFault>,
    #[serde(default)]
    pub coils: Option<InjectedFault>,
    /// The camera hangs this long from its next frame [ms], at most 600000 (a camera that
    /// stops answering; the loop's frame deadline turns it into a camera fault).
    #[serde(default)]
    pub camera_stall_ms: Option<u64>,
    /// A job on the server's blocking pool hangs this long [ms], at most 600000 (a stuck file
    /// read or computation): a stop signal must not wait for it.
    #[serde(default)]
    pub blocking_stall_ms: Option<u64>,
}

impl SimFaultsBody {
    fn faults(self) -> SimFaults {
        let make = |f: Option<InjectedFault>, device: &str| {
            f.map(|f| match f {
                InjectedFault::Timeout => RigError::Timeout {
                    device: device.into(),
                    waited_ms: 1000,
                },
                InjectedFault::Disconnected => RigError::Disconnected {
                    device: device.into(),
                    reason: "injected".into(),
                },
                InjectedFault::Protocol | InjectedFault::Panic => RigError::Protocol {
                    device: device.into(),
                    message: "injected".into(),
                },
            })
        };
        let coils_panic = self.coils == Some(InjectedFault::Panic);
        SimFaults {
            camera: make(self.camera, "sim camera"),
            coils: make(
                self.coils.filter(|f| *f != InjectedFault::Panic),
                "sim coils",
            ),
            camera_stall_ms: self.camera_stall_ms,
            coils_panic,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct EstopBody {
    #[serde(default)]
    pub reason: String,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseBody {
    #[serde(default)]
    pub take_over: bool,
}

/// What the server carries out itself (as the socket names it, beside the loop's [`Request`]s).
#[derive(
    Clone,
    Debug,
    PartialEq,
    Deserialize,
    utoipa::ToSchema,
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(
    tag = "action",
    content = "body",
    rename_all = "snake_case",
    deny_unknown_fields
)]
#[strum(serialize_all = "snake_case")]
pub enum ServerAction {
    Estop(EstopBody),
    /// Save the pending calibration, then have the loop use it.
    CalibrationAccept,
    LeaseAcquire(LeaseBody),
    LeaseRelease,
    SimFaults(SimFaultsBody),
    /// Start recording a run (`POST /runs`).
    StartRun(super::runs::StartRunBody),
    /// Stop the run `id`, or the one recording (`POST /runs/{id}/stop`).
    StopRun {
        #[serde(default)]
        id: Option<i64>,
    },
}

/// Every command, as sent over the WebSocket: `{"type": "command", "id": 1, "action":
/// "set_target", "body": {"x_um": 100, "y_um": 0}}`. Each has a REST twin (see the docs page).
#[derive(Clone, PartialEq)]
pub enum Action {
    /// Applied by the loop.
    Loop(Request),
    /// Carried out by the server.
    Server(ServerAction),
}

/// As the inner request or action (the run recording's `detail`).
impl std::fmt::Debug for Action {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Action::Loop(r) => r.fmt(f),
            Action::Server(a) => a.fmt(f),
        }
    }
}

impl From<Request> for Action {
    fn from(r: Request) -> Action {
        Action::Loop(r)
    }
}

impl From<ServerAction> for Action {
    fn from(a: ServerAction) -> Action {
        Action::Server(a)
    }
}

impl Action {
    /// The action of a command message's `{"action", "body"}`, by its name: the loop's requests
    /// and the server's own actions are one namespace (the socket's). A refusal names the field.
    pub fn parse(value: Value) -> Result<Action, ApiError> {
        use strum::VariantNames;
        let name = value
            .get("action")
            .and_then(Value::as_str)
            .map(str::to_owned);
        let refused = |e: serde_path_to_error::Error<serde_json::Error>| {
            let path = e.path().to_string();
            let message = e.into_inner().to_string();
            match &name {
                // An unknown name: say every name there is, not one enum's.
                Some(n) if message.starts_with("unknown variant") => {
                    let all: Vec<String> = Request::VARIANTS
                        .iter()
                        .chain(ServerAction::VARIANTS)
                        .map(|v| format!("`{v}`"))
                        .collect();
                    super::error::from_serde(
                        path,
                        format!("unknown variant `{n}`, expected one of {}", all.join(", ")),
                    )
                }
                _ => super::error::from_serde(path, message),
            }
        };
        if name
            .as_deref()
            .is_some_and(|n| ServerAction::VARIANTS.contains(&n))
        {
            serde_path_to_error::deserialize(value)
                .map(Action::Server)
                .map_err(refused)
        } else {
            serde_path_to_error::deserialize(value)
                .map(Action::Loop)
                .map_err(refused)
        }
    }

    /// The stops: never rate-limited (issue 24 item 2). The e-stop, hold, idle and the lease
    /// release are never queued behind another command either (the WebSocket reader starts them,
    /// the loop takes them first).
    ///
    /// A zero jog (the stick released) is a stop in spirit: it is never rate-limited, so a
    /// release is never refused with 429 while the demand before it holds for up to
    /// `loop.jog_timeout_s`; it only ever takes force away, so exempting it gives a lease holder
    /// nothing `hold` does not. But it keeps its place among the session's commands and the
    /// loop's queue (it is no [`crate::runtime::Command::is_safety`]): started beside them, a release could
    /// overtake the non-zero jog sent before it, and that demand would then push for another
    /// `loop.jog_timeout_s`. A non-zero jog drives the coils and is charged like any command.
    pub fn never_limited(&self) -> bool {
        match self {
            Action::Loop(Request::Jog(j)) => j.is_release(),
            Action::Loop(r) => r.is_stop(),
            Action::Server(ServerAction::Estop(_) | ServerAction::LeaseRelease) => true,
            Action::Server(_) => false,
        }
    }

    /// The name the socket uses (derived from the enums), for the audit log.
    pub fn name(&self) -> &'static str {
        match self {
            Action::Loop(r) => r.name(),
            Action::Server(a) => a.into(),
        }
    }
}

impl<'de> Deserialize<'de> for Action {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Action::parse(Value::deserialize(d)?).map_err(|e| {
            let field = e.field.map(|f| format!("{f}: ")).unwrap_or_default();
            serde::de::Error::custom(format!("{field}{}", e.message))
        })
    }
}

/// One schema for both halves: a command's action is a loop request or a server action.
impl utoipa::PartialSchema for Action {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        use utoipa::openapi::schema::{OneOfBuilder, Ref};
        OneOfBuilder::new()
            .item(Ref::from_schema_name("Request"))
            .item(Ref::from_schema_name("ServerAction"))
            .into()
    }
}

impl utoipa::ToSchema for Action {
    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        use utoipa::PartialSchema;
        schemas.push(("Request".into(), Request::schema()));
        <Request as utoipa::ToSchema>::schemas(schemas);
        schemas.push(("ServerAction".into(), ServerAction::schema()));
        <ServerAction as utoipa::ToSchema>::schemas(schemas);
    }
}

/// Check the actor's right to `action`, charge its budget, apply it, and answer with its result
/// once the published state carries what it wrote (read-your-writes).
pub async fn perform(
    state: &AppState,
    actor: &mut Actor,
    action: Action,
) -> Result<Reply, ApiError> {
    let name = action.name();
    let detail = state.recorder.as_ref().map(|_| format!("{action:?}"));
    // Identify and authorise first, then charge: a refused request spends no budget, and the
    // budget is the authorised caller's own (issue 24 item 2).
    let outcome =
        match authorize(state, actor, &action).and_then(|()| charge(state, actor, &action)) {
            Ok(()) => perform_inner(state, actor, action).await,
            Err(e) => Err(e),
        };
    let (result, written) = match outcome {
        Ok((reply, written)) => (Ok(reply), written),
        Err(e) => (Err(e), None),
    };
    // Viewers' refused attempts and rate-limited floods are logged, not kept: nobody may push
    // the operators' actions out of the audit log.
    let flood = result.as_ref().is_err_and(|e| e.error == "rate_limited");
    let viewer_refused = actor.role == Role::Viewer && result.is_err();
    // A gamepad refreshes its jog ten times a second: the audit log keeps the jogs that
    // started mode jog or were refused, not every refresh (the run recording keeps them all).
    let jog_refresh = matches!(&result, Ok(Reply::Loop(LoopReply::Jog(j))) if !j.started);
    if viewer_refused || flood {
        tracing::debug!(target: "audit", client = %actor.client, action = name, "refused, not audited");
    } else {
        if !jog_refresh {
            state.audit.record(actor, name, &result);
        }
        if let (Some(recorder), Some(detail)) = (&state.recorder, detail) {
            recorder.command(json!({
                "client": actor.client,
                "role": actor.role,
                "action": name,
                "detail": detail,
                "ok": result.is_ok(),
                "error": result.as_ref().err().map(|e| e.error),
                "message": result.as_ref().err().map(|e| e.message.clone()),
            }));
        }
    }
    // Read-your-writes: answer once the published state carries the change.
    if let Some(w) = written {
        state
            .loop_handle
            .telemetry_where(std::time::Duration::from_secs(1), |t| {
                t.revisions.of(w.resource) >= w.revision
            })
            .await;
    }
    result
}

/// May `actor` ask for `action` at all: the role, and for anything but the stops and the lease
/// itself, the lease (by its id).
fn authorize(state: &AppState, actor: &mut Actor, action: &Action) -> Result<(), ApiError> {
    match action {
        // Any operator may stop the rig, lease or not: safety comes first. Viewers only when
        // `server.viewer_estop` says so.
        Action::Server(ServerAction::Estop(_)) => {
            if actor.role != Role::Operator && !state.config.server.viewer_estop {
                return Err(ApiError::unauthorized());
            }
            Ok(())
        }
        Action::Server(ServerAction::LeaseAcquire(_) | ServerAction::LeaseRelease) => {
            if actor.role != Role::Operator {
                return Err(ApiError::unauthorized());
            }
            Ok(())
        }
        _ => state.lease.authorize(actor),
    }
}

/// Spend one command from the authorised caller's budget ([`Actor::budget`]); the stops never
/// spend any.
fn charge(state: &AppState, actor: &Actor, action: &Action) -> Result<(), ApiError> {
    if action.never_limited() {
        return Ok(());
    }
    let budget = actor.budget();
    if state.rate_limit.allow(&budget) {
        return Ok(());
    }
    Err(ApiError::new(
        axum::http::StatusCode::TOO_MANY_REQUESTS,
        "rate_limited",
        format!(
            "{budget} sent more than {} commands a second (server.command_rate_per_s): slow down (stops are never limited)",
            state.rate_limit.rate_per_s()
        ),
    ))
}

async fn perform_inner(
    state: &AppState,
    actor: &mut Actor,
    action: Action,
) -> Result<(Reply, Option<Written>), ApiError> {
    let handle = &state.loop_handle;
    let request = match action {
        Action::Loop(request) => request,
        Action::Server(a) => return server_action(state, actor, a).await,
    };
    if let Request::Plan(PlanBody { planner, objective }) = &request {
        let objective = objective.unwrap_or(state.config.planning.objective);
        if objective == crate::planning::Objective::Time && *planner == PlannerChoice::Astar {
            // The time objective needs the force-authority map: computed once, off the loop,
            // and handed over before the plan (commands arrive in order).
            let map = state
                .authority_maps
                .get_for_request(&state.config, super::authority_cache::REQUEST_WAIT)
                .await?;
            let _ = handle.notify(Command::SpeedMap { map });
        }
    }
    let answer = handle
        .request(|reply| Command::Request { request, reply })
        .await?;
    Ok((Reply::Loop(answer.reply), answer.written))
}

/// What the server carries out itself.
async fn server_action(
    state: &AppState,
    actor: &mut Actor,
    action: ServerAction,
) -> Result<(Reply, Option<Written>), ApiError> {
    let handle = &state.loop_handle;
    match action {
        ServerAction::Estop(EstopBody { reason }) => {
            estop(state, actor, &reason).map(|r| (Reply::Stopped(r), None))
        }
        ServerAction::CalibrationAccept => {
            // Saved here, off the loop thread, before the loop uses it: a calibration that
            // could not be saved is not applied.
            let calibration = handle
                .request(|reply| Command::PendingCalibration { reply })
                .await?;
            let path = crate::config::calibration_file::calibration_path(&state.config);
            let saved_path = path.clone();
            tokio::task::spawn_blocking(move || {
                crate::config::calibration_file::save(&saved_path, &calibration)
            })
            .await
            .map_err(|e| CommandError::Unavailable {
                message: format!("could not save the calibration: {e}"),
            })?
            .map_err(|e| CommandError::Unavailable {
                message: format!("could not save the calibration: {e}"),
            })?;
            let revision = handle
                .request(|reply| Command::ApplyCalibration {
                    calibration,
                    saved_to: Some(path),
                    reply,
                })
                .await?;
            Ok((
                Reply::Loop(LoopReply::Revision(RevisionReply { revision })),
                Some(Written {
                    resource: Resource::Calibration,
                    revision,
                }),
            ))
        }
        ServerAction::LeaseAcquire(LeaseBody { take_over }) => {
            let (previous, lease_id) = state.lease.acquire(actor, take_over)?;
            if let Some(p) = &previous {
                tracing::info!(from = %p, to = %actor.client, "control lease taken over");
            }
            let reply = LeaseTakenReply {
                lease: state.lease.info(),
                taken_from: previous,
                lease_id,
            };
            Ok((Reply::LeaseTaken(reply), None))
        }
        ServerAction::LeaseRelease => {
            let released = state.lease.release(actor)?;
            actor.lease_id = None;
            // Nobody is at the controls any more: if the loop was driving, it stops (coils
            // zero, mode idle) before this answers.
            let stopped = if released {
                let who = actor.client.clone();
                handle
                    .request(|reply| Command::LeaseReleased { who, reply })
                    .await?
            } else {
                false
            };
            let reply = LeaseReleasedReply {
                lease: state.lease.info(),
                stopped,
            };
            Ok((Reply::LeaseReleased(reply), None))
        }
        ServerAction::SimFaults(body) => {
            if body.camera == Some(InjectedFault::Panic) {
                return Err(ApiError::invalid("camera", "panic is for the coils only"));
            }
            let stall = super::input_spec::CAMERA_STALL_MS;
            for (field, ms) in [
                ("camera_stall_ms", body.camera_stall_ms),
                ("blocking_stall_ms", body.blocking_stall_ms),
            ] {
                if ms.is_some_and(|ms| !stall.contains(ms.into())) {
                    return Err(ApiError::invalid(
                        field,
                        format!("at most {} ms (10 min)", stall.max),
                    ));
                }
            }
            let stall = body.blocking_stall_ms;
            let faults = body.faults();
            handle
                .request(|reply| Command::SimFaults { faults, reply })
                .await?;
            // The twin took the faults (a real rig refuses them above): now the stuck job.
            if let Some(ms) = stall.filter(|ms| *ms > 0) {
                tokio::task::spawn_blocking(move || {
                    std::thread::sleep(std::time::Duration::from_millis(ms))
                });
            }
            Ok((Reply::Injected(InjectedReply { injected: true }), None))
        }
        ServerAction::StartRun(body) => super::runs::start(state, actor, body)
            .await
            .map(|run| (Reply::Run(run), None)),
        ServerAction::StopRun { id } => super::runs::stop(state, id)
            .await
            .map(|run| (Reply::Run(run), None)),
    }
}

/// Trip the safety gate from this thread (the coils are zero when it returns, whatever the loop
/// is doing), then tell the loop to latch the fault and go idle. A driver that does not confirm
/// zero is an alarm: a 500 naming the reason, an event to every client, the audit log.
fn estop(state: &AppState, actor: &Actor, reason: &str) -> Result<StoppedReply, ApiError> {
    let reason = if reason.trim().is_empty() {
        format!("emergency stop by {}", actor.client)
    } else {
        format!(
            "{} (by {})",
            reason.chars().take(200).collect::<String>(),
            actor.client
        )
    };
    let handle = &state.loop_handle;
    let report = handle.gate().trip(&reason);
    let (reply, _) = tokio::sync::oneshot::channel();
    // Best effort: a loop that is busy or gone latches it from the gate at its next write.
    let _ = handle.notify(Command::EmergencyStop {
        reason: reason.clone(),
        reply,
    });
    match report.error {
        None => Ok(StoppedReply {
            stopped: true,
            coils_zero: report.coils_zero,
            latency_ms: report.latency_ms,
        }),
        Some(e) => {
            let message = format!("emergency stop: the coil driver did not confirm zero: {e}");
            handle.publish_event(crate::runtime::Event::Fault {
                fault: crate::runtime::Fault {
                    kind: crate::runtime::FaultKind::CoilDriverFailed,
                    message: message.clone(),
                    time_s: handle.telemetry().time_s,
                },
            });
            Err(ApiError::new(
                axum::http::StatusCode::INTERNAL_SERVER_ERROR,
                "coils_not_zero",
                message,
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::requests::ModeBody;
    use crate::runtime::Mode;

    #[test]
    fn websocket_commands_parse_into_actions() {
        let a = Action::parse(json!({"action": "set_target", "body": {"x_um": 1.0, "y_um": 2.0}}))
            .unwrap();
        assert_eq!(
            a,
            Action::Loop(Request::SetTarget(PointBody {
                x_um: 1.0,
                y_um: 2.0
            }))
        );
        assert_eq!(a.name(), "set_target");
        let a = Action::parse(json!({"action": "reset"})).unwrap();
        assert_eq!(a, Action::Loop(Request::Reset));
        let a = Action::parse(json!({"action": "set_mode", "body": {"mode": "follow"}})).unwrap();
        assert_eq!(
            a,
            Action::Loop(Request::SetMode(ModeBody { mode: Mode::Follow }))
        );
        let a =
            Action::parse(json!({"action": "lease_acquire", "body": {"take_over": true}})).unwrap();
        assert_eq!(
            a,
            Action::Server(ServerAction::LeaseAcquire(LeaseBody { take_over: true }))
        );
        assert_eq!(a.name(), "lease_acquire");
        let unknown = Action::parse(json!({"action": "launch"})).unwrap_err();
        assert!(
            unknown.message.contains("`set_target`") && unknown.message.contains("`lease_acquire`"),
            "{}",
            unknown.message
        );
        let missing =
            Action::parse(json!({"action": "set_target", "body": {"x_um": 1.0}})).unwrap_err();
        assert!(missing.message.contains("y_um"), "{}", missing.message);
        // Through serde as well (a test may build one from JSON).
        let a: Action = serde_json::from_value(json!({"action": "stop_run", "body": {}})).unwrap();
        assert_eq!(a, Action::Server(ServerAction::StopRun { id: None }));
    }
}
