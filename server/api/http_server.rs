//! Serving the router over TCP: [`serve`], used by `microsteer serve` and by the tests' real
//! listeners alike (issue 24 items 3 and 7).
//!
//! `axum::serve` sets no header-read timeout (a half-sent request stayed open for good) and no
//! idle timeout, and cannot be told to keep a reserve for the operator; so each connection from
//! the [`CappedListener`] is served here by hyper's HTTP/1 connection directly: the head must
//! arrive within `server.header_read_timeout_s` (hyper's timer: also the longest a keep-alive
//! connection waits for its next request), a body within the same again
//! (`tower_http`'s body timeout, in [`super::app`]), and the connection's own idle timeout
//! (`server.idle_timeout_s`, [`super::listener::Connection`]) does the rest. Upgrades
//! (the WebSocket) pass through.
//!
//! Shutdown: when `shutdown` turns true, the listener stops accepting, every connection is told
//! to finish its request and close, and after `drain` whatever is left is closed.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ConnectInfo;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::sync::watch;
use tokio::task::JoinSet;
use tower::ServiceExt;

use super::listener::{CappedListener, Connection, ListenerSettings};
use super::AppState;

/// How a serve ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ServeEnd {
    /// Every connection finished within the drain time.
    Drained,
    /// Some were still open after it, and were closed.
    DrainTimedOut,
}

/// Serve `state`'s router on `tcp` until `shutdown` turns true, then drain for at most `drain`.
pub async fn serve(
    tcp: tokio::net::TcpListener,
    state: AppState,
    shutdown: watch::Receiver<bool>,
    drain: Duration,
) -> ServeEnd {
    let router = super::app(state.clone());
    serve_router(tcp, &state, router, shutdown, drain).await
}

/// Serve `router` on `tcp` as [`serve`] serves the API: the same timeouts, and connections
/// counted in `state.connection_caps` with every other port of `state` (Foxglove live).
pub async fn serve_router(
    tcp: tokio::net::TcpListener,
    state: &AppState,
    router: axum::Router,
    mut shutdown: watch::Receiver<bool>,
    drain: Duration,
) -> ServeEnd {
    let settings = ListenerSettings::of(&state.config.server);
    let header_timeout = settings.header_read_timeout;
    let mut listener = CappedListener::sharing(
        tcp,
        settings,
        &state.connection_caps,
        state.token.clone(),
        state.auth_failures.clone(),
    );
    let (closing_tx, closing) = watch::channel(false);
    let mut connections = JoinSet::new();
    loop {
        tokio::select! {
            _ = shutdown.wait_for(|s| *s) => break,
            (conn, addr) = listener.accept() => {
                connections.spawn(serve_connection(
                    conn,
                    addr,
                    router.clone(),
                    header_timeout,
                    closing.clone(),
                ));
            }
            // Reap the finished ones as they go (else the set grows with every connection).
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
        }
    }
    drop(listener);
    let _ = closing_tx.send(true);
    let drained = tokio::time::timeout(drain, async {
        while connections.join_next().await.is_some() {}
    })
    .await;
    match drained {
        Ok(()) => ServeEnd::Drained,
        Err(_) => {
            connections.abort_all();
            ServeEnd::DrainTimedOut
        }
    }
}

/// While a handler runs, its connection is not idle.
struct InFlight(Arc<AtomicUsize>);

impl InFlight {
    fn enter(count: Arc<AtomicUsize>) -> InFlight {
        count.fetch_add(1, Ordering::Relaxed);
        InFlight(count)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn serve_connection(
    conn: Connection,
    addr: std::net::SocketAddr,
    router: axum::Router,
    header_timeout: Duration,
    mut closing: watch::Receiver<bool>,
) {
    let in_flight = conn.in_flight();
    let service = hyper::service::service_fn(move |mut req: hyper::Request<Incoming>| {
        let router = router.clone();
        let busy = InFlight::enter(in_flight.clone());
        req.extensions_mut().insert(ConnectInfo(addr));
        async move {
            let response = router.oneshot(req.map(axum::body::Body::new)).await;
            drop(busy);
            response
        }
    });
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(header_timeout)
        .keep_alive(true);
    let served = builder
        .serve_connection(TokioIo::new(conn), service)
        .with_upgrades();
    tokio::pin!(served);
    let closed = async move {
        let _ = closing.wait_for(|c| *c).await;
    };
    let result = tokio::select! {
        r = served.as_mut() => r,
        () = closed => {
            served.as_mut().graceful_shutdown();
            served.await
        }
    };
    if let Err(e) = result {
        // Timeouts, resets and clients that went away: worth a debug line, nothing more.
        tracing::debug!(%addr, error = %e, "connection ended");
    }
}
