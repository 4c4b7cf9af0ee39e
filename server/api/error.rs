//! API errors: a status code and a JSON body `{error, message, field?}`. Internals are logged,
//! not sent.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use crate::runtime::CommandError;

#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ApiError {
    #[serde(skip)]
    pub status: StatusCode,
    /// Machine-readable code.
    pub error: &'static str,
    pub message: String,
    /// The offending field, when one is to blame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// When to try again [s], sent as `Retry-After` (a busy server's 503).
    #[serde(skip)]
    pub retry_after_s: Option<u64>,
}

impl ApiError {
    pub fn new(status: StatusCode, error: &'static str, message: impl Into<String>) -> Self {
        ApiError {
            status,
            error,
            message: message.into(),
            field: None,
            retry_after_s: None,
        }
    }

    /// Busy now (every worker or reader is taken): 503 `busy`, `Retry-After: retry_after_s`.
    pub fn busy(message: impl Into<String>, retry_after_s: u64) -> Self {
        ApiError {
            retry_after_s: Some(retry_after_s),
            ..ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "busy", message)
        }
    }

    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError {
            field: Some(field.into()),
            ..ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", message)
        }
    }

    pub fn bad_request(message: impl Into<String>) -> Self {
        ApiError::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    /// A failure of the server's own (a computation that failed, a task that died): 500.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        ApiError::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    pub fn unauthorized() -> Self {
        ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this needs the operator token (Authorization: Bearer <token>); anonymous clients may only watch",
        )
    }

    /// A wrong operator token (only that: the guard counts these per address).
    pub fn forbidden(message: impl Into<String>) -> Self {
        ApiError::new(StatusCode::FORBIDDEN, "forbidden", message)
    }

    pub fn conflict(error: &'static str, message: impl Into<String>) -> Self {
        ApiError::new(StatusCode::CONFLICT, error, message)
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }
}

/// A serde error as a 400 that names the field: the path where it failed, or the field a
/// "missing field `x`" / "unknown field `x`" message names.
pub fn from_serde(path: String, message: String) -> ApiError {
    let named = ["missing field `", "unknown field `"].iter().find_map(|p| {
        let start = message.find(p)? + p.len();
        let end = message[start..].find('`')? + start;
        Some(message[start..end].to_string())
    });
    let field = match (path.as_str(), named) {
        (".", None) => None,
        (".", Some(n)) => Some(n),
        // An unknown field's path already ends with the field itself.
        (p, Some(n)) if p == n || p.ends_with(&format!(".{n}")) => Some(p.to_string()),
        (p, Some(n)) if message.starts_with("missing") || message.starts_with("unknown") => {
            Some(format!("{p}.{n}"))
        }
        (p, _) => Some(p.to_string()),
    };
    let err = ApiError::bad_request(format!("the body is not valid: {message}"));
    match field {
        Some(f) => err.with_field(f),
        None => err,
    }
}

impl From<CommandError> for ApiError {
    fn from(e: CommandError) -> Self {
        let message = e.to_string();
        match e {
            CommandError::Invalid { field, message } => ApiError::invalid(field, message),
            CommandError::Conflict { .. } => ApiError::conflict("conflict", message),
            CommandError::DoesNotFit { .. } => ApiError::conflict("does_not_fit", message),
            CommandError::NotFound { .. } => ApiError::not_found(message),
            CommandError::Unavailable { .. } => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "unavailable", message)
            }
            CommandError::Stopped => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "loop_stopped", message)
            }
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!(error = self.error, message = %self.message, "request failed");
        }
        let wrong_token = self.error == "forbidden";
        let retry_after = self.retry_after_s;
        let mut res = (self.status, Json(self)).into_response();
        if let Some(s) = retry_after {
            res.headers_mut()
                .insert(axum::http::header::RETRY_AFTER, s.into());
        }
        if wrong_token {
            res.extensions_mut()
                .insert(super::auth_failures::AuthFailed);
        }
        res
    }
}
