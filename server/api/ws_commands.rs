//! A WebSocket session's commands, run one at a time and in order *beside* the session, not in
//! it: while a slow command runs (a time plan waits for the force-authority map, computed on first
//! use), the session keeps sending frames, telemetry and heartbeats and keeps reading the client's
//! heartbeats (so its lease does not lapse) and e-stops (which never wait in this queue).

use std::collections::VecDeque;

use futures_util::future::BoxFuture;
use futures_util::FutureExt;
use serde_json::{json, Value};

use super::actions::{perform, Action};
use super::auth::Actor;
use super::error::ApiError;
use super::ws::ReplyMessage;
use super::AppState;

/// Commands a session may have waiting behind the running one; more are refused by name.
pub const MAX_WAITING: usize = 32;

/// The running command and those waiting behind it.
#[derive(Default)]
pub struct CommandQueue {
    waiting: VecDeque<(Value, Value)>,
    /// Resolves to the reply and the actor as the command left it (a command may take the
    /// lease, which the session then keeps).
    running: Option<BoxFuture<'static, (ReplyMessage, Actor)>>,
}

impl CommandQueue {
    /// Queue `{"id", "action"}`; it starts at once when nothing runs. The refusal to send at
    /// once when the queue is full.
    pub fn push(
        &mut self,
        state: &AppState,
        actor: &Actor,
        id: Value,
        action: Value,
    ) -> Option<ReplyMessage> {
        if self.running.is_none() {
            self.running = Some(run(state.clone(), actor.clone(), id, action));
            return None;
        }
        if self.waiting.len() >= MAX_WAITING {
            let err = ApiError::bad_request(format!(
                "too many commands in flight: {MAX_WAITING} wait behind the running one; wait for their replies"
            ));
            return Some(ReplyMessage::refusal(id, err));
        }
        self.waiting.push_back((id, action));
        None
    }

    /// The running command's reply and actor (pending while none runs); cancel-safe, so it can
    /// sit in a `select!`. Hand the result to [`done`](Self::done).
    pub async fn finished(&mut self) -> (ReplyMessage, Actor) {
        let out = match &mut self.running {
            Some(f) => f.await,
            None => std::future::pending().await,
        };
        self.running = None;
        out
    }

    /// The running command's reply and actor if it has finished by now, without waiting. The
    /// session sends it before telemetry, so a reply comes before the telemetry that shows its
    /// effect (as when commands ran inline): a client that reads telemetry once it has the
    /// reply, subscribed to changes only, does not miss the one whole message.
    pub fn finished_now(&mut self) -> Option<(ReplyMessage, Actor)> {
        let out = self.running.as_mut()?.now_or_never()?;
        self.running = None;
        Some(out)
    }

    /// A finished command: the session keeps the lease it took, the next waiting command starts
    /// (with that actor), and the reply to send is returned.
    pub fn done(
        &mut self,
        state: &AppState,
        actor: &mut Actor,
        finished: (ReplyMessage, Actor),
    ) -> ReplyMessage {
        let (reply, after) = finished;
        actor.lease_id = after.lease_id;
        self.start_next(state, actor);
        reply
    }

    /// Start the next waiting command, with the session's actor as the last one left it.
    fn start_next(&mut self, state: &AppState, actor: &Actor) {
        if self.running.is_none() {
            if let Some((id, action)) = self.waiting.pop_front() {
                self.running = Some(run(state.clone(), actor.clone(), id, action));
            }
        }
    }
}

/// Parse and perform one command; the reply message.
pub(crate) fn run(
    state: AppState,
    mut actor: Actor,
    id: Value,
    mut action: Value,
) -> BoxFuture<'static, (ReplyMessage, Actor)> {
    Box::pin(async move {
        let mut parsed = Action::parse(action.clone());
        if parsed.is_err() && action.get("body").is_none() {
            // Actions whose fields all have defaults may leave the body out.
            action["body"] = json!({});
            if let Ok(a) = Action::parse(action) {
                parsed = Ok(a);
            }
        }
        let result = match parsed {
            Ok(action) => perform(&state, &mut actor, action).await,
            Err(e) => Err(e),
        };
        (ReplyMessage::answer(id, result), actor)
    })
}
