//! The TCP side of the server (issue 11 item 5, issue 24 item 3): connections counted per
//! client network ([`ClientKey`]) and in all, each with an idle timeout, and a reserve that only
//! the operator token opens, so that no number of idle sockets keeps an operator's e-stop out.
//!
//! A connection within the caps (`server.max_connections`, `..._per_address`) is served at once.
//! One over a cap is not refused at once: it goes on **probation** — its first request head is
//! read (within `server.header_read_timeout_s`, at most [`PROBATION_MAX`]) and, if it carries the
//! right operator token (`Authorization: Bearer` or the WebSocket subprotocol `bearer.`), it is
//! served from the reserve (`server.operator_connections`), its head replayed to HTTP as if
//! nothing had happened; anything else is answered 429/503 (JSON, naming the cap) and closed.
//! A head already in the socket when the connection is accepted (an operator's client sends
//! its request with the connection) is read and judged at once, without probation's task.
//! Probation holds at most [`PROBATION_SLOTS`] connections; a new one pushes out the oldest if
//! that has had [`PROBATION_MIN_AGE`] to send its head, else the new one is refused, so an
//! attacker holding probation open with half-sent heads must out-connect an operator's client
//! that sends its head at once. Wrong tokens on probation count against the peer's network as
//! they do in a request (`server.max_failed_auth_per_min`).
//!
//! Every connection closes after `server.idle_timeout_s` without a byte either way while no
//! request of it is being handled (a keep-alive connection left open, a WebSocket whose peer
//! went silent — sessions send a heartbeat every second —, a client that stops reading).

use std::collections::VecDeque;
use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use bytes::{Buf, Bytes, BytesMut};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio::time::{Instant, Sleep};

use super::auth::{presented_token, token_matches};
use super::client_key::ClientKey;
use super::error::ApiError;
use super::session_caps::{SessionCaps, SessionSlot};
use crate::secret::Secret;

/// Connections on probation at once, in all.
pub const PROBATION_SLOTS: usize = 64;
/// The longest a connection over the caps may take to send its first request head.
pub const PROBATION_MAX: Duration = Duration::from_secs(2);
/// A connection on probation is not pushed out by a newer one before it had this long.
pub const PROBATION_MIN_AGE: Duration = Duration::from_millis(100);
/// The largest first request head read on probation [bytes].
const PROBATION_HEAD_BYTES: usize = 16 << 10;

/// The settings of the listener, from `[server]`.
#[derive(Clone, Debug)]
pub struct ListenerSettings {
    pub max_connections: usize,
    pub max_connections_per_address: usize,
    pub operator_connections: usize,
    pub header_read_timeout: Duration,
    pub idle_timeout: Duration,
}

impl ListenerSettings {
    pub fn of(server: &crate::config::ServerConfig) -> ListenerSettings {
        ListenerSettings {
            max_connections: server.max_connections,
            max_connections_per_address: server.max_connections_per_address,
            operator_connections: server.operator_connections,
            header_read_timeout: Duration::from_secs_f64(server.header_read_timeout_s),
            idle_timeout: Duration::from_secs_f64(server.idle_timeout_s),
        }
    }
}

/// The connection counts of one or more listeners: within `server.max_connections[_per_address]`
/// and from the operators' reserve (`server.operator_connections`).
#[derive(Clone)]
pub struct ConnectionCaps {
    within: Arc<SessionCaps>,
    reserve: Arc<SessionCaps>,
}

impl ConnectionCaps {
    pub fn of(settings: &ListenerSettings) -> ConnectionCaps {
        ConnectionCaps {
            within: SessionCaps::connections(
                settings.max_connections,
                settings.max_connections_per_address,
            ),
            reserve: SessionCaps::operator_connections(settings.operator_connections),
        }
    }
}

/// A TCP listener that counts its connections, keeps a reserve for the operator, and gives
/// each connection its idle timeout.
pub struct CappedListener {
    inner: tokio::net::TcpListener,
    caps: Arc<SessionCaps>,
    reserve: Arc<SessionCaps>,
    token: Secret,
    auth_failures: Arc<super::auth_failures::AuthFailures>,
    settings: ListenerSettings,
    probation: Arc<Probation>,
    admitted_tx: mpsc::Sender<(Connection, std::net::SocketAddr)>,
    admitted_rx: mpsc::Receiver<(Connection, std::net::SocketAddr)>,
}

/// Connections waiting for their first head, oldest first.
#[derive(Default)]
struct Probation {
    waiting: Mutex<VecDeque<(u64, std::time::Instant, tokio::task::AbortHandle)>>,
    next_id: std::sync::atomic::AtomicU64,
}

impl Probation {
    /// Make room for one more, pushing out the oldest when full and it has had its chance;
    /// false when there is no room.
    fn enter(&self, id: u64, task: tokio::task::AbortHandle) -> bool {
        let mut waiting = self.waiting.lock().unwrap_or_else(|e| e.into_inner());
        if waiting.len() >= PROBATION_SLOTS {
            match waiting.front() {
                Some((_, since, _)) if since.elapsed() >= PROBATION_MIN_AGE => {
                    if let Some((_, _, oldest)) = waiting.pop_front() {
                        oldest.abort();
                    }
                }
                _ => return false,
            }
        }
        waiting.push_back((id, std::time::Instant::now(), task));
        true
    }

    fn leave(&self, id: u64) {
        let mut waiting = self.waiting.lock().unwrap_or_else(|e| e.into_inner());
        waiting.retain(|(k, _, _)| *k != id);
    }

    pub fn len(&self) -> usize {
        self.waiting.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

impl CappedListener {
    /// `inner` with the caps and timeouts of `settings`; `token` opens the reserve.
    pub fn new(
        inner: tokio::net::TcpListener,
        settings: ListenerSettings,
        token: Secret,
        auth_failures: Arc<super::auth_failures::AuthFailures>,
    ) -> CappedListener {
        let caps = ConnectionCaps::of(&settings);
        CappedListener::sharing(inner, settings, &caps, token, auth_failures)
    }

    /// As [`new`](Self::new), counting its connections in `caps`, which other listeners may
    /// share: the caps are then on the connections of all of them together (the server's
    /// Foxglove port shares the HTTP port's, so one open-file budget covers both).
    pub fn sharing(
        inner: tokio::net::TcpListener,
        settings: ListenerSettings,
        caps: &ConnectionCaps,
        token: Secret,
        auth_failures: Arc<super::auth_failures::AuthFailures>,
    ) -> CappedListener {
        let (admitted_tx, admitted_rx) = mpsc::channel(PROBATION_SLOTS);
        CappedListener {
            inner,
            caps: caps.within.clone(),
            reserve: caps.reserve.clone(),
            token,
            auth_failures,
            settings,
            probation: Arc::default(),
            admitted_tx,
            admitted_rx,
        }
    }

    pub fn local_addr(&self) -> io::Result<std::net::SocketAddr> {
        self.inner.local_addr()
    }

    /// Connections open now: (within the caps, from the reserve, on probation).
    pub fn open(&self) -> (usize, usize, usize) {
        (self.caps.open(), self.reserve.open(), self.probation.len())
    }

    /// The next connection to serve: one within the caps, or one the reserve let in.
    pub async fn accept(&mut self) -> (Connection, std::net::SocketAddr) {
        loop {
            tokio::select! {
                biased;
                Some(admitted) = self.admitted_rx.recv() => return admitted,
                accepted = self.inner.accept() => {
                    let (io, addr) = match accepted {
                        Ok(a) => a,
                        Err(e) => {
                            // Out of file descriptors and the like: wait a little, as hyper's
                            // own accept loops do, instead of spinning.
                            tracing::warn!(error = %e, "accept failed");
                            tokio::time::sleep(Duration::from_millis(50)).await;
                            continue;
                        }
                    };
                    let _ = io.set_nodelay(true);
                    let key = ClientKey::of(Some(addr.ip()));
                    match self.caps.admit(key) {
                        Ok(slot) => {
                            let c = Connection::new(io, Bytes::new(), slot, self.settings.idle_timeout);
                            return (c, addr);
                        }
                        Err(refused) => {
                            if let Some(admitted) = self.judge_at_once(io, addr, refused) {
                                return admitted;
                            }
                        }
                    }
                }
            }
        }
    }

    /// A connection over the caps whose head is already in the socket: judged now (let in
    /// from the reserve, or refused); else it goes on probation. `Some` when let in.
    fn judge_at_once(
        &self,
        io: TcpStream,
        addr: std::net::SocketAddr,
        refused: ApiError,
    ) -> Option<(Connection, std::net::SocketAddr)> {
        let mut buf = vec![0u8; PROBATION_HEAD_BYTES];
        let n = io.try_read(&mut buf).unwrap_or(0);
        buf.truncate(n);
        if !buf.windows(4).any(|w| w == b"\r\n\r\n") {
            self.on_probation(io, addr, Bytes::from(buf), refused);
            return None;
        }
        let key = ClientKey::of(Some(addr.ip()));
        match self.verdict(&buf, key, refused) {
            Ok(slot) => {
                tracing::info!(%addr, "connection over the caps let in from the operator reserve");
                Some((
                    Connection::new(io, Bytes::from(buf), slot, self.settings.idle_timeout),
                    addr,
                ))
            }
            Err(refused) => {
                tokio::spawn(refuse(io, addr, refused));
                None
            }
        }
    }

    /// A whole first head over the caps: a place from the reserve when it carries the right
    /// token, else the refusal (a wrong token is counted, and refused as such once the network
    /// has used up its failures).
    fn verdict(
        &self,
        head: &[u8],
        key: ClientKey,
        refused: ApiError,
    ) -> Result<SessionSlot, ApiError> {
        judge(
            head,
            key,
            &self.token,
            &self.reserve,
            &self.auth_failures,
            refused,
        )
    }

    /// Read the first head of a connection over the caps; let it in from the reserve when it
    /// carries the operator token, else answer `refused` and close it.
    fn on_probation(
        &self,
        mut io: TcpStream,
        addr: std::net::SocketAddr,
        read: Bytes,
        refused: ApiError,
    ) {
        let (token, reserve, admitted, failures) = (
            self.token.clone(),
            self.reserve.clone(),
            self.admitted_tx.clone(),
            self.auth_failures.clone(),
        );
        let probation = self.probation.clone();
        let id = probation.next_id.fetch_add(1, Ordering::Relaxed);
        let wait = self.settings.header_read_timeout.min(PROBATION_MAX);
        let idle = self.settings.idle_timeout;
        let (registered_tx, registered) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn({
            let probation = probation.clone();
            async move {
                // Not before it is on the list (else a quick end would leave its entry behind).
                if registered.await.is_err() {
                    return refuse(io, addr, refused).await;
                }
                let head = tokio::time::timeout(wait, read_head(&mut io, read)).await;
                probation.leave(id);
                let head = match head {
                    Ok(Ok(head)) => head,
                    _ => return,
                };
                let key = ClientKey::of(Some(addr.ip()));
                match judge(&head, key, &token, &reserve, &failures, refused) {
                    Ok(slot) => {
                        tracing::info!(%addr, "connection over the caps let in from the operator reserve");
                        let c = Connection::new(io, head, slot, idle);
                        let _ = admitted.send((c, addr)).await;
                    }
                    Err(refused) => refuse(io, addr, refused).await,
                }
            }
        });
        if probation.enter(id, task.abort_handle()) {
            let _ = registered_tx.send(());
        }
        // Else dropping `registered_tx` makes the task refuse the connection at once.
    }
}

/// See [`CappedListener::verdict`].
fn judge(
    head: &[u8],
    key: ClientKey,
    token: &Secret,
    reserve: &Arc<SessionCaps>,
    failures: &super::auth_failures::AuthFailures,
    refused: ApiError,
) -> Result<SessionSlot, ApiError> {
    match presented(head) {
        Some(t) if !token.is_empty() && token_matches(&t, token.expose()) => reserve.admit(key),
        Some(_) => {
            failures.record(key);
            Err(refused)
        }
        None => Err(refused),
    }
}

/// Answer `refused` as JSON and close (best effort, never waiting long).
async fn refuse(mut io: TcpStream, addr: std::net::SocketAddr, refused: ApiError) {
    tracing::warn!(%addr, message = %refused.message, "connection refused");
    let body = serde_json::to_string(&refused).unwrap_or_default();
    let reply = format!(
        "HTTP/1.1 {} {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        refused.status.as_u16(),
        refused.status.canonical_reason().unwrap_or(""),
        body.len()
    );
    let _ = tokio::time::timeout(Duration::from_millis(500), io.write_all(reply.as_bytes())).await;
}

/// Read until the end of the first request head (`\r\n\r\n`), at most
/// [`PROBATION_HEAD_BYTES`], after the bytes `read` already; all the bytes read (they are
/// replayed to HTTP).
async fn read_head(io: &mut TcpStream, read: Bytes) -> io::Result<Bytes> {
    let mut buf = BytesMut::with_capacity(2048);
    buf.extend_from_slice(&read);
    loop {
        if buf.windows(4).any(|w| w == b"\r\n\r\n") {
            return Ok(buf.freeze());
        }
        if buf.len() >= PROBATION_HEAD_BYTES {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "head too long"));
        }
        if io.read_buf(&mut buf).await? == 0 {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
    }
}

/// The token a request head presents, if any.
fn presented(head: &[u8]) -> Option<String> {
    let mut headers = [httparse::EMPTY_HEADER; 64];
    let mut request = httparse::Request::new(&mut headers);
    if !matches!(request.parse(head), Ok(httparse::Status::Complete(_))) {
        return None;
    }
    let mut map = axum::http::HeaderMap::new();
    for h in request.headers.iter() {
        if let (Ok(name), Ok(value)) = (
            axum::http::HeaderName::from_bytes(h.name.as_bytes()),
            axum::http::HeaderValue::from_bytes(h.value),
        ) {
            map.append(name, value);
        }
    }
    presented_token(&map)
}

/// Whether a request head presents the operator token.
#[cfg(test)]
fn carries_token(head: &[u8], token: &Secret) -> bool {
    presented(head).is_some_and(|t| !token.is_empty() && token_matches(&t, token.expose()))
}

/// One accepted connection: its place under the caps (freed when it closes), the bytes read on
/// probation (replayed first), and its idle deadline.
pub struct Connection {
    io: TcpStream,
    prefix: Bytes,
    _slot: SessionSlot,
    idle: Duration,
    deadline: Pin<Box<Sleep>>,
    /// Requests of this connection being handled now: no idle timeout while there are any.
    in_flight: Arc<AtomicUsize>,
}

impl Connection {
    fn new(io: TcpStream, prefix: Bytes, slot: SessionSlot, idle: Duration) -> Connection {
        Connection {
            io,
            prefix,
            _slot: slot,
            idle,
            deadline: Box::pin(tokio::time::sleep(idle)),
            in_flight: Arc::default(),
        }
    }

    /// The count of this connection's requests being handled (the server raises it while a
    /// handler runs: a long-poll is not idleness).
    pub fn in_flight(&self) -> Arc<AtomicUsize> {
        self.in_flight.clone()
    }

    fn touch(&mut self) {
        self.deadline.as_mut().reset(Instant::now() + self.idle);
    }

    /// After a `Pending` from the socket: an error once idle for too long.
    fn idle_expired(&mut self, cx: &mut Context<'_>) -> bool {
        if self.in_flight.load(Ordering::Relaxed) > 0 {
            self.touch();
            return false;
        }
        if self.deadline.as_mut().poll(cx).is_ready() {
            return true;
        }
        false
    }
}

impl Connection {
    /// A write's outcome: bytes out keep the connection alive; a socket that takes none for
    /// the idle time is an error (the same rule for plain and vectored writes).
    fn after_write(
        &mut self,
        cx: &mut Context<'_>,
        written: Poll<io::Result<usize>>,
    ) -> Poll<io::Result<usize>> {
        match written {
            Poll::Ready(Ok(n)) => {
                if n > 0 {
                    self.touch();
                }
                Poll::Ready(Ok(n))
            }
            Poll::Ready(e) => Poll::Ready(e),
            Poll::Pending if self.idle_expired(cx) => Poll::Ready(Err(idle_error())),
            Poll::Pending => Poll::Pending,
        }
    }
}

fn idle_error() -> io::Error {
    io::Error::new(io::ErrorKind::TimedOut, "idle timeout")
}

impl AsyncRead for Connection {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if !self.prefix.is_empty() {
            let n = self.prefix.len().min(buf.remaining());
            buf.put_slice(&self.prefix[..n]);
            self.prefix.advance(n);
            return Poll::Ready(Ok(()));
        }
        let before = buf.filled().len();
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    self.touch();
                }
                Poll::Ready(r)
            }
            Poll::Pending if self.idle_expired(cx) => Poll::Ready(Err(idle_error())),
            Poll::Pending => Poll::Pending,
        }
    }
}

impl AsyncWrite for Connection {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        let written = Pin::new(&mut self.io).poll_write(cx, data);
        self.after_write(cx, written)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let written = Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        self.after_write(cx, written)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_head_carries_the_token_in_the_authorization_or_the_subprotocol() {
        let token = Secret::new("right-token-0123456789");
        let bearer = b"POST /api/v1/estop HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer right-token-0123456789\r\n\r\n";
        assert!(carries_token(bearer, &token));
        let ws = b"GET /api/v1/ws HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: microsteer.v1, bearer.right-token-0123456789\r\n\r\n";
        assert!(carries_token(ws, &token));
        let wrong =
            b"POST /api/v1/estop HTTP/1.1\r\nAuthorization: Bearer wrong-token-0123456789\r\n\r\n";
        assert!(!carries_token(wrong, &token));
        assert!(!carries_token(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", &token));
        assert!(!carries_token(b"garbage\r\n\r\n", &token));
        assert!(!carries_token(bearer, &Secret::default()));
    }

    /// A connected pair over loopback: the server's side wrapped as a [`Connection`].
    async fn pair(idle: Duration) -> (Connection, TcpStream, Arc<SessionCaps>) {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let client = TcpStream::connect(listener.local_addr().unwrap())
            .await
            .unwrap();
        let (io, _) = listener.accept().await.unwrap();
        let caps = SessionCaps::connections(4, 4);
        let slot = caps.admit(ClientKey::InProcess).unwrap();
        (Connection::new(io, Bytes::new(), slot, idle), client, caps)
    }

    /// The idle timer (idle time 200 ms; nothing here fails if the machine is slow, only
    /// if the timer is wrong): silence past the idle time is an error and frees the place; a
    /// request in flight (a long-poll) is not idleness, however long.
    #[tokio::test]
    async fn a_silent_connection_times_out_and_a_busy_one_does_not() {
        let idle = Duration::from_millis(200);
        let mut buf = [0u8; 16];

        let (mut conn, _client, caps) = pair(idle).await;
        assert_eq!(caps.open(), 1);
        let err = conn.read(&mut buf).await.unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::TimedOut);
        drop(conn);
        assert_eq!(caps.open(), 0, "the place is freed with the connection");

        let (mut conn, _client, _caps) = pair(idle).await;
        conn.in_flight().fetch_add(1, Ordering::Relaxed);
        let waiting = tokio::time::timeout(10 * idle, conn.read(&mut buf)).await;
        assert!(waiting.is_err(), "a long request was cut: {waiting:?}");
    }
}
