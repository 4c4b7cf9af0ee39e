//! Checks for settings structs: one error type that names the offending key, and the range
//! checks every module's `validate` uses. Each module owns its settings struct (units and
//! defaults in its doc comments) and checks it with these; `config` composes the sections and
//! prefixes the section's name to the key.
//!
//! Pure: no I/O.

/// A setting that is out of range or inconsistent: the key (relative to its section until
/// [`ParamError::within`] prefixes one) and what is wrong, with the value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{key}`: {message}")]
pub struct ParamError {
    pub key: String,
    pub message: String,
}

impl ParamError {
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        ParamError {
            key: key.into(),
            message: message.into(),
        }
    }

    /// The same error with `section.` in front of its key.
    pub fn within(self, section: &str) -> Self {
        ParamError {
            key: format!("{section}.{}", self.key),
            message: self.message,
        }
    }
}

pub type ParamResult = Result<(), ParamError>;

/// `Err` unless `v` is a finite number.
pub fn finite(key: &str, v: f64) -> ParamResult {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("must be a finite number, got {v}"),
        ))
    }
}

/// `Err` unless `v` is finite and above zero.
pub fn positive(key: &str, v: f64) -> ParamResult {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("must be a positive number, got {v}"),
        ))
    }
}

/// `Err` unless `v` is finite and not below zero.
pub fn non_negative(key: &str, v: f64) -> ParamResult {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("must be zero or positive, got {v}"),
        ))
    }
}

/// `Err` unless `v` is finite and within [lo, hi].
pub fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> ParamResult {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("must be between {lo} and {hi}, got {v}"),
        ))
    }
}

/// `Err` unless the count `v` is within [lo, hi].
pub fn count_in(key: &str, v: usize, lo: usize, hi: usize) -> ParamResult {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("must be between {lo} and {hi}, got {v}"),
        ))
    }
}
