//! Secrets out of what the recorder keeps (issue 24 item 1). Runs record the configuration they
//! ran with; versions before the operator token became a [`crate::secret::Secret`] wrote it in
//! clear into the catalog's snapshot of each run (`server.operator_token`) and into each MCAP
//! file's metadata. At start the recorder finds such values by the structure (a key named as a
//! secret, whatever its value: the token may have been a random one nobody knows now) and
//! rewrites them as `"<redacted>"`; the same redaction is applied to every snapshot and command
//! record before it is written, so no later path can put one back.

use std::collections::BTreeMap;

use serde_json::Value;

use crate::secret::REDACTED;

/// The configuration keys that hold secrets.
pub const SECRET_KEYS: &[&str] = &["operator_token"];

/// Whether `value` under `key` is a secret in clear (set, and not already redacted).
fn in_clear(key: &str, value: &Value) -> bool {
    SECRET_KEYS.contains(&key)
        && value
            .as_str()
            .is_some_and(|s| !s.is_empty() && s != REDACTED)
}

/// Replace every secret in clear anywhere in `v` by `"<redacted>"` (a secret's key holding
/// something other than a string is redacted too); how many were replaced.
pub fn redact(v: &mut Value) -> usize {
    match v {
        Value::Object(map) => map
            .iter_mut()
            .map(|(k, child)| {
                let secret = SECRET_KEYS.contains(&k.as_str())
                    && !matches!(child, Value::String(s) if s.is_empty() || s == REDACTED)
                    && !child.is_null();
                if secret {
                    *child = Value::String(REDACTED.into());
                    1
                } else {
                    redact(child)
                }
            })
            .sum(),
        Value::Array(items) => items.iter_mut().map(redact).sum(),
        _ => 0,
    }
}

/// The same for a run file's metadata: each value that is JSON (the configuration snapshot)
/// redacted inside, and a value stored under a secret's own name. True when something changed.
pub fn redact_metadata(metadata: &mut BTreeMap<String, String>) -> bool {
    let mut changed = false;
    for (key, value) in metadata.iter_mut() {
        if in_clear(key, &Value::String(value.clone())) {
            *value = REDACTED.into();
            changed = true;
            continue;
        }
        let looks_like_json = value.trim_start().starts_with(['{', '[']);
        if looks_like_json {
            if let Ok(mut json) = serde_json::from_str::<Value>(value) {
                if redact(&mut json) > 0 {
                    *value = json.to_string();
                    changed = true;
                }
            }
        }
    }
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_token_in_clear_is_found_by_its_key_wherever_it_is() {
        let mut v = json!({
            "server": {"operator_token": "whatever-it-was-0123", "bind": "127.0.0.1:8080"},
            "runs": [{"operator_token": "another"}],
            "unset": {"operator_token": ""},
            "done": {"operator_token": "<redacted>"},
        });
        assert_eq!(redact(&mut v), 2);
        assert_eq!(v["server"]["operator_token"], "<redacted>");
        assert_eq!(v["server"]["bind"], "127.0.0.1:8080");
        assert_eq!(v["runs"][0]["operator_token"], "<redacted>");
        assert_eq!(v["unset"]["operator_token"], "");
        assert_eq!(redact(&mut v), 0, "idempotent");
    }

    #[test]
    fn metadata_values_are_redacted_inside_their_json() {
        let mut m = BTreeMap::from([
            (
                "config".to_string(),
                json!({"server": {"operator_token": "s3cret-s3cret-s3cret"}}).to_string(),
            ),
            ("name".to_string(), "circle {not json".to_string()),
            ("operator_token".to_string(), "plain".to_string()),
        ]);
        assert!(redact_metadata(&mut m));
        assert!(!m["config"].contains("s3cret"));
        assert_eq!(m["operator_token"], "<redacted>");
        assert_eq!(m["name"], "circle {not json");
        assert!(!redact_metadata(&mut m));
    }
}
