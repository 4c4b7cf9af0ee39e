//! `GET /authoritymap`: the force-authority map over the camera view (issue 14 item 5), for the
//! page's overlay. The map depends only on the rig (coils, bead, water, current limit), never
//! on the scene, so it is computed once, when first asked for, and every client then gets the
//! same map; clients asking while it is computed wait for that one.
//!
//! The computation is one detached job on a thread of its own, at the server's priority (not
//! nice +10 as the viewers' field maps: the one map per start must finish; at nice +10 on a busy
//! machine it took over a minute; on a rig the loop runs real-time above it), not part of any
//! request: a client that gives up does not cancel it, so a
//! flood of abandoned requests cannot start one map each (issue 24 review: twelve abandoned
//! requests had left 23 threads computing); one that failed is tried again by the next request.

use std::sync::{Arc, Mutex};

use tokio::sync::watch;

use super::error::ApiError;
use crate::authority::AuthorityMap;
use crate::config::Config;

type Outcome = Option<Result<Arc<AuthorityMap>, ApiError>>;

#[derive(Default)]
pub struct AuthorityMapCache {
    /// The computation's outcome, once started (`None` inside while it runs).
    job: Mutex<Option<watch::Receiver<Outcome>>>,
}

impl AuthorityMapCache {
    /// The map of the server's configuration (`config::authority_map`, the one provider),
    /// computed on first use.
    pub async fn get(&self, config: &Arc<Config>) -> Result<Arc<AuthorityMap>, ApiError> {
        let mut outcome = {
            let mut job = self.job.lock().unwrap_or_else(|e| e.into_inner());
            // Failed, or its thread died without an answer: start again.
            let failed = job.as_ref().is_some_and(|rx| match &*rx.borrow() {
                Some(Err(_)) => true,
                None => rx.has_changed().is_err(),
                Some(Ok(_)) => false,
            });
            if job.is_none() || failed {
                *job = Some(start(config.clone()));
            }
            job.as_ref().map(watch::Receiver::clone)
        }
        .ok_or_else(|| ApiError::internal("the authority map was not started"))?;
        let done = outcome
            .wait_for(Option::is_some)
            .await
            .map_err(|_| ApiError::internal("the authority map's computation ended"))?;
        done.clone()
            .unwrap_or_else(|| Err(ApiError::internal("no authority map")))
    }

    /// The map for a request: [`get`](Self::get), waiting at most `wait`; while it is still
    /// being computed then, 503 `busy` with `Retry-After` (the computation goes on), so no
    /// request hangs on it (on a busy machine the first map takes tens of seconds).
    pub async fn get_for_request(
        &self,
        config: &Arc<Config>,
        wait: std::time::Duration,
    ) -> Result<Arc<AuthorityMap>, ApiError> {
        tokio::time::timeout(wait, self.get(config))
            .await
            .unwrap_or_else(|_| {
                Err(ApiError::busy(
                    "the force-authority map is still being computed (once per start, off the loop): try again after Retry-After",
                    RETRY_AFTER_S,
                ))
            })
    }
}

/// How long a command (a plan with the time objective) waits for a map being computed before
/// it is answered `busy`: under a client's usual 10 s read timeout.
pub const REQUEST_WAIT: std::time::Duration = std::time::Duration::from_secs(8);
/// How long `GET /authoritymap` waits: the page asks for the map when the overlay is switched
/// on and waits for it (a browser logs every 503 as an error); waiters share the one
/// computation and cost nothing more.
pub const MAP_WAIT: std::time::Duration = std::time::Duration::from_secs(60);
/// The `Retry-After` of that answer [s].
const RETRY_AFTER_S: u64 = 5;

/// Start the map's computation on a thread of its own; its outcome arrives on the receiver.
fn start(config: Arc<Config>) -> watch::Receiver<Outcome> {
    let (tx, rx) = watch::channel(None);
    let spawned = std::thread::Builder::new()
        .name("authority-map".into())
        .spawn(move || {
            let map = crate::config::authority_map(&config)
                .map_err(|e| ApiError::internal(e.to_string()));
            let _ = tx.send(Some(map));
        });
    if let Err(e) = spawned {
        let (tx, rx) = watch::channel(Some(Err(ApiError::internal(format!(
            "could not start the authority map's thread: {e}"
        )))));
        drop(tx);
        return rx;
    }
    rx
}
