//! [`Caller`]: who sent a REST request, identified before anything else is read (issue 24 item
//! 2): the operator token checked, the lease id and label taken from their headers, and the
//! peer's network from the connection (never from a header), so that every limit after it is
//! charged to the right one.

use axum::extract::{ConnectInfo, FromRequestParts};
use axum::http::request::Parts;

use super::auth::{actor_of, Actor};
use super::client_key::ClientKey;
use super::error::ApiError;
use super::AppState;

/// The authenticated caller of a REST request (a wrong token is refused here, 403); no token is
/// a viewer.
pub struct Caller(pub Actor);

impl Caller {
    /// The peer's network of a request (in-process requests have none).
    pub fn peer_of(parts: &Parts) -> ClientKey {
        ClientKey::of(
            parts
                .extensions
                .get::<ConnectInfo<std::net::SocketAddr>>()
                .map(|c| c.0.ip()),
        )
    }
}

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        actor_of(&parts.headers, Caller::peer_of(parts), &state.token).map(Caller)
    }
}
