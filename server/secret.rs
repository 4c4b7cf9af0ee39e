//! A secret (the operator token, and any later one) that cannot leave the process by accident.
//!
//! [`Secret`] serialises as `"<redacted>"` (an unset secret as `""`: there is nothing to hide,
//! and the default configuration round-trips), prints as `Secret(<redacted>)` in `Debug`, and
//! has no `Display`: the only way to its text is [`Secret::expose`], which a reader can grep for.
//! So a configuration snapshot in a recorded run, an MCAP file's metadata, an export, a log line
//! or a `GET` answer carries the redacted form whatever path it took (issue 24 item 1).

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// What a set secret serialises as.
pub const REDACTED: &str = "<redacted>";

/// A secret string. Compare it with [`crate::api::auth::token_matches`] (constant time), never
/// with `==` on its text where timing matters.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    pub fn new(text: impl Into<String>) -> Secret {
        Secret(text.into())
    }

    /// The secret's text: only where it must be used (authentication, the operator URL printed
    /// for a token `serve` generated itself).
    pub fn expose(&self) -> &str {
        &self.0
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// True for the placeholder a redacted snapshot carries: a configuration read back from a
    /// recording has lost its secrets, and must be given them again.
    pub fn is_redacted_placeholder(&self) -> bool {
        self.0 == REDACTED
    }
}

impl From<&str> for Secret {
    fn from(text: &str) -> Secret {
        Secret(text.to_string())
    }
}

impl From<String> for Secret {
    fn from(text: String) -> Secret {
        Secret(text)
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_empty() {
            f.write_str("Secret(\"\")")
        } else {
            write!(f, "Secret({REDACTED})")
        }
    }
}

impl Serialize for Secret {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(if self.0.is_empty() { "" } else { REDACTED })
    }
}

impl<'de> Deserialize<'de> for Secret {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Secret, D::Error> {
        String::deserialize(d).map(Secret)
    }
}

impl utoipa::PartialSchema for Secret {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::Schema> {
        utoipa::openapi::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::String)
            .description(Some(
                "A secret: always \"<redacted>\" (or \"\" when unset) in every answer",
            ))
            .into()
    }
}

impl utoipa::ToSchema for Secret {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_set_secret_never_serialises_or_prints_its_text() {
        let s = Secret::new("0123456789abcdef-secret");
        assert_eq!(serde_json::to_string(&s).unwrap(), "\"<redacted>\"");
        assert_eq!(format!("{s:?}"), "Secret(<redacted>)");
        assert!(!format!("{s:#?}").contains("0123456789"));
        assert_eq!(s.expose(), "0123456789abcdef-secret");
        let back: Secret = serde_json::from_str("\"abc\"").unwrap();
        assert_eq!(back.expose(), "abc");
    }

    #[test]
    fn an_unset_secret_serialises_as_empty_and_a_placeholder_is_known() {
        assert_eq!(serde_json::to_string(&Secret::default()).unwrap(), "\"\"");
        let s: Secret = serde_json::from_str("\"<redacted>\"").unwrap();
        assert!(s.is_redacted_placeholder());
    }
}
