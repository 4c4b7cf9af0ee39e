//! The physics anyone may ask for (`GET /fieldmap`, `GET /authority`), bounded (issue 24 item
//! 4): answers cached by their parameters, computed by a fixed number of worker threads of
//! their own (`server.compute_workers`, default 1), at a low CPU priority (nice +10), so a
//! flood of viewers can neither take the cores from the loop, the camera and the encoder nor
//! queue up work without end. When every worker is busy the request is answered 503 `busy`
//! with `Retry-After`; a request for an answer already being computed waits for that one.
//!
//! One 256x192 field map costs 0.8–2.5 s of CPU: uncached and unbounded, a web page's `<img>`
//! tags could keep every core busy.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use serde_json::Value;
use tokio::sync::OnceCell;

use super::error::ApiError;

/// Answers kept (the most recently used).
const CACHED: usize = 16;

/// The nice value of the workers: below the loop (real-time), the camera (-5) and the rest of
/// the server (0).
const WORKER_NICE: i32 = 10;

type Job = Box<dyn FnOnce() + Send>;

/// One answer: computed once, shared by every request for it.
type Answer = Arc<OnceCell<Arc<Value>>>;

/// The workers and the cache.
pub struct ComputePool {
    /// Jobs for the workers; never more waiting or running than there are `permits`.
    jobs: Mutex<std::sync::mpsc::Sender<Job>>,
    /// One per worker, held by a job from its submission to its end: "busy" counts the work
    /// in hand, not whether a worker thread has been scheduled back to its queue yet.
    permits: Arc<tokio::sync::Semaphore>,
    workers: usize,
    /// Computed answers, least recently used first.
    cache: Mutex<VecDeque<(String, Arc<Value>)>>,
    /// Answers being computed: a request for one of them waits for it. Kept apart from the
    /// cache, so a flood of refused questions evicts no answer.
    pending: Mutex<std::collections::HashMap<String, Answer>>,
}

impl ComputePool {
    /// `workers` threads (at least one) named `compute-<k>`.
    pub fn new(workers: usize) -> Arc<ComputePool> {
        let workers = workers.max(1);
        let (jobs, rx) = std::sync::mpsc::channel::<Job>();
        let rx = Arc::new(Mutex::new(rx));
        for k in 0..workers {
            let rx = rx.clone();
            let spawned = std::thread::Builder::new()
                .name(format!("compute-{k}"))
                .spawn(move || {
                    lower_priority();
                    loop {
                        let job = {
                            let rx = rx.lock().unwrap_or_else(|e| e.into_inner());
                            rx.recv()
                        };
                        match job {
                            Ok(job) => job(),
                            Err(_) => return,
                        }
                    }
                });
            if let Err(e) = spawned {
                tracing::error!(error = %e, "could not start a compute worker");
            }
        }
        Arc::new(ComputePool {
            jobs: Mutex::new(jobs),
            permits: Arc::new(tokio::sync::Semaphore::new(workers)),
            workers,
            cache: Mutex::new(VecDeque::new()),
            pending: Mutex::default(),
        })
    }

    pub fn workers(&self) -> usize {
        self.workers
    }

    /// The answer for `key`: from the cache, else from the one computing it, else computed by
    /// `compute` on a free worker; 503 `busy` when there is none.
    pub async fn get(
        &self,
        key: String,
        compute: impl FnOnce() -> Result<Value, ApiError> + Send + 'static,
    ) -> Result<Arc<Value>, ApiError> {
        if let Some(answer) = self.cached(&key) {
            return Ok(answer);
        }
        let cell = self
            .pending
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(key.clone())
            .or_default()
            .clone();
        let result = cell.get_or_try_init(|| self.run(compute)).await.cloned();
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        if let Ok(answer) = &result {
            if pending.remove(&key).is_some() {
                let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
                cache.push_back((key, answer.clone()));
                while cache.len() > CACHED {
                    cache.pop_front();
                }
            }
        } else if cell.get().is_none() && Arc::strong_count(&cell) <= 2 {
            // Refused, and nobody else waits on it: forget the question.
            pending.remove(&key);
        }
        result
    }

    /// A computed answer, made the most recently used.
    fn cached(&self, key: &str) -> Option<Arc<Value>> {
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        let at = cache.iter().position(|(k, _)| k == key)?;
        let entry = cache.remove(at)?;
        let answer = entry.1.clone();
        cache.push_back(entry);
        Some(answer)
    }

    async fn run(
        &self,
        compute: impl FnOnce() -> Result<Value, ApiError> + Send + 'static,
    ) -> Result<Arc<Value>, ApiError> {
        let busy = || {
            ApiError::busy(
                format!(
                    "every compute worker is busy ({} of server.compute_workers): try again shortly",
                    self.workers
                ),
                1,
            )
        };
        let permit = self
            .permits
            .clone()
            .try_acquire_owned()
            .map_err(|_| busy())?;
        let (tx, rx) = tokio::sync::oneshot::channel();
        let job: Job = Box::new(move || {
            let result = compute();
            drop(permit);
            let _ = tx.send(result);
        });
        let sent = self
            .jobs
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .send(job);
        if sent.is_err() {
            return Err(ApiError::internal("the compute workers are gone"));
        }
        match rx.await {
            Ok(result) => result.map(Arc::new),
            Err(_) => Err(ApiError::internal("a compute worker failed")),
        }
    }
}

/// Nice +10 for the calling thread (Linux threads have their own, and the threads it starts
/// inherit it), best effort.
pub(crate) fn lower_priority() {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid has no preconditions; setpriority only reads its integer arguments.
    unsafe {
        let tid = libc::gettid();
        libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, WORKER_NICE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[tokio::test(flavor = "multi_thread")]
    async fn answers_are_cached_and_a_busy_pool_says_so() {
        let pool = ComputePool::new(1);
        let first = pool.get("a".into(), || Ok(json!(1))).await.unwrap();
        assert_eq!(*first, json!(1));
        // Cached: the second compute is never run.
        let again = pool
            .get("a".into(), || panic!("computed twice"))
            .await
            .unwrap();
        assert_eq!(*again, json!(1));
        // Hold the only worker, then ask for another answer.
        let (release, held) = std::sync::mpsc::channel::<()>();
        let (started_tx, started) = tokio::sync::oneshot::channel();
        let busy = {
            let pool = pool.clone();
            tokio::spawn(async move {
                pool.get("slow".into(), move || {
                    let _ = started_tx.send(());
                    let _ = held.recv();
                    Ok(json!(2))
                })
                .await
            })
        };
        started.await.unwrap();
        let refused = pool.get("b".into(), || Ok(json!(3))).await.unwrap_err();
        assert_eq!(refused.error, "busy");
        assert_eq!(refused.retry_after_s, Some(1));
        release.send(()).unwrap();
        assert_eq!(*busy.await.unwrap().unwrap(), json!(2));
        assert_eq!(
            *pool.get("b".into(), || Ok(json!(3))).await.unwrap(),
            json!(3)
        );
    }
}
