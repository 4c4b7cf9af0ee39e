//! The API's own extractors: a JSON body whose refusals name the field ([`ValidJson`]) and a
//! list index from the path ([`Index`]). Who is asking is `caller.rs`'s [`super::caller::Caller`].

use axum::body::Bytes;
use axum::extract::{FromRequest, Path, Request};
use axum::http::StatusCode;
use serde::de::DeserializeOwned;
use serde_json::{json, Value};

use super::error::ApiError;

/// A JSON body whose errors name the field: `{"error": "bad_request", "field": "waypoints[2].x_um"}`.
pub struct ValidJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ValidJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let bytes = Bytes::from_request(req, state).await.map_err(|e| {
            if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::new(
                    StatusCode::PAYLOAD_TOO_LARGE,
                    "too_large",
                    "the request body is too large",
                )
            } else {
                ApiError::bad_request(format!("could not read the body: {e}"))
            }
        })?;
        let value: Value = serde_json::from_slice(&bytes)
            .map_err(|e| super::error::from_serde(".".into(), e.to_string()))?;
        // Every body is an object (serde would also read a struct from an array, by position).
        if !value.is_object() {
            return Err(ApiError::bad_request(
                "the body is not valid: expected a JSON object",
            ));
        }
        serde_path_to_error::deserialize(whole_numbers_as_integers(value))
            .map(ValidJson)
            .map_err(|e| super::error::from_serde(e.path().to_string(), e.into_inner().to_string()))
    }
}

/// JSON has one kind of number: `3.0` is the integer 3 (JSON Schema says so too, and the
/// OpenAPI document's `integer` fields allow it), but serde refuses a float for an integer
/// field. Every whole number that fits an `i64` or a `u64` becomes an integer before the body
/// is read; a float field takes an integer as well, so nothing else changes.
fn whole_numbers_as_integers(v: Value) -> Value {
    match v {
        Value::Number(n) if n.is_f64() => {
            let f = n.as_f64().unwrap_or(f64::NAN);
            // 2^63 and 2^64 are exact as f64; below them every whole f64 fits.
            if f.fract() == 0.0 && f >= -(2f64.powi(63)) && f < 2f64.powi(63) {
                json!(f as i64)
            } else if f.fract() == 0.0 && f >= 0.0 && f < 2f64.powi(64) {
                json!(f as u64)
            } else {
                Value::Number(n)
            }
        }
        Value::Array(items) => items.into_iter().map(whole_numbers_as_integers).collect(),
        Value::Object(map) => map
            .into_iter()
            .map(|(k, v)| (k, whole_numbers_as_integers(v)))
            .collect(),
        other => other,
    }
}

/// A list index from the path; a refusal (not a number) is a JSON 400 naming `index`.
pub struct Index(pub usize);

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for Index {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, ApiError> {
        Path::<usize>::from_request_parts(parts, state)
            .await
            .map(|Path(i)| Index(i))
            .map_err(|e| {
                ApiError::bad_request(format!("the index is not valid: {}", e.body_text()))
                    .with_field("index")
            })
    }
}
