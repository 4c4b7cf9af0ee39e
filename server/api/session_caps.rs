//! Caps on what clients hold open (issue 11 item 5), per client address and in all: TCP
//! connections (`server.max_connections[_per_address]`, counted by [`CappedListener`]) and
//! WebSocket sessions (`server.max_ws_sessions[_per_address]`). Each holds a [`SessionSlot`]
//! for as long as it lives, so one machine opening sockets in a loop cannot take every place
//! the server has from the lab's other viewers.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};

use axum::http::StatusCode;

use super::error::ApiError;

pub struct SessionCaps {
    total: usize,
    per_address: usize,
    /// What is counted ("WebSocket sessions"), the refusals' error code, and the two settings.
    what: &'static str,
    code: &'static str,
    keys: (&'static str, &'static str),
    /// Open sessions per address (`None`: a connection without a peer address, in-process).
    open: Mutex<HashMap<Option<IpAddr>, usize>>,
}

/// One open session; dropping it frees its place.
pub struct SessionSlot {
    caps: Arc<SessionCaps>,
    address: Option<IpAddr>,
}

impl SessionCaps {
    /// WebSocket sessions: `server.max_ws_sessions` in all, `..._per_address` each.
    pub fn sessions(total: usize, per_address: usize) -> Arc<SessionCaps> {
        Self::new(
            total,
            per_address,
            "WebSocket sessions",
            "too_many_sessions",
            (
                "server.max_ws_sessions",
                "server.max_ws_sessions_per_address",
            ),
        )
    }

    /// TCP connections: `server.max_connections` in all, `..._per_address` each.
    pub fn connections(total: usize, per_address: usize) -> Arc<SessionCaps> {
        Self::new(
            total,
            per_address,
            "connections",
            "too_many_connections",
            (
                "server.max_connections",
                "server.max_connections_per_address",
            ),
        )
    }

    fn new(
        total: usize,
        per_address: usize,
        what: &'static str,
        code: &'static str,
        keys: (&'static str, &'static str),
    ) -> Arc<SessionCaps> {
        Arc::new(SessionCaps {
            total,
            per_address,
            what,
            code,
            keys,
            open: Mutex::new(HashMap::new()),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Option<IpAddr>, usize>> {
        self.open.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A place for a new session from `address`, or why not: 429 when that address has its
    /// share open, 503 when the server has every session it takes.
    pub fn admit(self: &Arc<Self>, address: Option<IpAddr>) -> Result<SessionSlot, ApiError> {
        let mut open = self.lock();
        let in_all: usize = open.values().sum();
        if in_all >= self.total {
            return Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                self.code,
                format!(
                    "the server has {in_all} {} open, its limit ({}): try again later",
                    self.what, self.keys.0
                ),
            ));
        }
        let mine = open.entry(address).or_insert(0);
        if *mine >= self.per_address {
            let from = address.map_or("this client".to_string(), |a| a.to_string());
            return Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                self.code,
                format!(
                    "{from} has {mine} {} open, the limit per address ({}): close one first",
                    self.what, self.keys.1
                ),
            ));
        }
        *mine += 1;
        Ok(SessionSlot {
            caps: self.clone(),
            address,
        })
    }

    /// Open now, in all.
    pub fn open(&self) -> usize {
        self.lock().values().sum()
    }
}

impl Drop for SessionSlot {
    fn drop(&mut self) {
        let mut open = self.caps.lock();
        if let Some(n) = open.get_mut(&self.address) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                open.remove(&self.address);
            }
        }
    }
}

/// A TCP listener that counts its open connections per address and in all: one over a cap is
/// answered with a JSON 429 or 503 and closed, before HTTP reads anything from it.
pub struct CappedListener {
    inner: tokio::net::TcpListener,
    caps: Arc<SessionCaps>,
}

impl CappedListener {
    /// `inner` with the caps `server` sets.
    pub fn new(
        inner: tokio::net::TcpListener,
        server: &crate::config::ServerConfig,
    ) -> CappedListener {
        CappedListener {
            inner,
            caps: SessionCaps::connections(
                server.max_connections,
                server.max_connections_per_address,
            ),
        }
    }
}

/// An accepted connection and its place under the caps (freed when it closes).
pub struct CountedStream {
    io: tokio::net::TcpStream,
    _slot: SessionSlot,
}

impl axum::serve::Listener for CappedListener {
    type Io = CountedStream;
    type Addr = std::net::SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            let (io, addr) = axum::serve::Listener::accept(&mut self.inner).await;
            match self.caps.admit(Some(addr.ip())) {
                Ok(slot) => return (CountedStream { io, _slot: slot }, addr),
                Err(refused) => {
                    tracing::warn!(%addr, message = %refused.message, "connection refused");
                    let body = serde_json::to_string(&refused).unwrap_or_default();
                    let reply = format!(
                        "HTTP/1.1 {} {}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                        refused.status.as_u16(),
                        refused.status.canonical_reason().unwrap_or(""),
                        body.len()
                    );
                    // Best effort, without waiting: the connection closes either way.
                    let _ = io.try_write(reply.as_bytes());
                }
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        self.inner.local_addr()
    }
}

impl tokio::io::AsyncRead for CountedStream {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for CountedStream {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_address_has_its_share_and_the_total_holds() {
        let caps = SessionCaps::sessions(3, 2);
        let a: Option<IpAddr> = Some("10.0.0.1".parse().unwrap());
        let b: Option<IpAddr> = Some("10.0.0.2".parse().unwrap());
        let a1 = caps.admit(a).unwrap();
        let _a2 = caps.admit(a).unwrap();
        assert_eq!(
            caps.admit(a).err().unwrap().status,
            StatusCode::TOO_MANY_REQUESTS
        );
        let _b1 = caps.admit(b).unwrap();
        let full = caps.admit(b).err().unwrap();
        assert_eq!(full.status, StatusCode::SERVICE_UNAVAILABLE);
        assert!(
            full.message.contains("server.max_ws_sessions"),
            "{}",
            full.message
        );
        drop(a1);
        assert_eq!(caps.open(), 2);
        caps.admit(a).unwrap();
    }
}
