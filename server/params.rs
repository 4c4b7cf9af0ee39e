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

/// The values a number may take: `[min, max]`, or `(min, max]` when `min_exclusive`. One
/// value of this type is both the check (`check`) and, for an API input, the JSON Schema
/// keywords the OpenAPI document states (`schema`), so the two cannot disagree: a value the
/// document allows is never refused, and one it forbids is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
    pub min_exclusive: bool,
}

impl Range {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_exclusive: false,
        }
    }

    /// `(min, max]`: above `min`, at most `max`.
    pub const fn above(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_exclusive: true,
        }
    }

    /// Finite and within the range.
    pub fn contains(&self, v: f64) -> bool {
        let low = if self.min_exclusive {
            v > self.min
        } else {
            v >= self.min
        };
        v.is_finite() && low && v <= self.max
    }

    /// `Err` naming `key` unless `v` is within the range.
    pub fn check(&self, key: &str, v: f64) -> ParamResult {
        if self.contains(v) {
            Ok(())
        } else {
            Err(ParamError::new(
                key,
                format!("must be {}, got {v}", self.describe()),
            ))
        }
    }

    /// The range in words: "between -5000 and 5000", "above 0 and at most 10000".
    pub fn describe(&self) -> String {
        if self.min_exclusive {
            format!("above {} and at most {}", self.min, self.max)
        } else {
            format!("between {} and {}", self.min, self.max)
        }
    }

    /// The JSON Schema of a number in the range (`type`, `minimum` or `exclusiveMinimum`,
    /// `maximum`).
    pub fn schema(&self) -> serde_json::Value {
        let low = if self.min_exclusive {
            "exclusiveMinimum"
        } else {
            "minimum"
        };
        serde_json::json!({"type": "number", low: self.min, "maximum": self.max})
    }
}

/// The values an integer may take, `[min, max]` (wide enough for every `i64` and `u64`): the
/// check and the JSON Schema keywords, as [`Range`] for numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IntRange {
    pub min: i128,
    pub max: i128,
}

impl IntRange {
    pub const fn new(min: i128, max: i128) -> IntRange {
        IntRange { min, max }
    }

    /// Every value of an unsigned or signed Rust integer type (what its parse accepts).
    pub const U32: IntRange = IntRange::new(0, u32::MAX as i128);
    pub const U64: IntRange = IntRange::new(0, u64::MAX as i128);
    pub const I64: IntRange = IntRange::new(i64::MIN as i128, i64::MAX as i128);

    pub fn contains(&self, v: i128) -> bool {
        (self.min..=self.max).contains(&v)
    }

    /// `Err` naming `key` unless `v` is within the range.
    pub fn check(&self, key: &str, v: i128) -> ParamResult {
        if self.contains(v) {
            Ok(())
        } else {
            Err(ParamError::new(
                key,
                format!("must be between {} and {}, got {v}", self.min, self.max),
            ))
        }
    }

    /// The JSON Schema of an integer in the range, with the OpenAPI `format` (int32, int64)
    /// that holds it, if one does (validators check a format's range too).
    pub fn schema(&self) -> serde_json::Value {
        let mut v = serde_json::json!({"type": "integer", "minimum": json_int(self.min), "maximum": json_int(self.max)});
        let within = |lo: i128, hi: i128| lo <= self.min && self.max <= hi;
        if within(i32::MIN.into(), i32::MAX.into()) {
            v["format"] = "int32".into();
        } else if within(i64::MIN.into(), i64::MAX.into()) {
            v["format"] = "int64".into();
        }
        v
    }
}

/// An integer as a JSON number (every bound of [`IntRange`]'s constants fits an i64 or a u64).
fn json_int(v: i128) -> serde_json::Value {
    match (i64::try_from(v), u64::try_from(v)) {
        (Ok(i), _) => i.into(),
        (_, Ok(u)) => u.into(),
        _ => serde_json::Value::from(v as f64),
    }
}

#[cfg(test)]
mod range_tests {
    use super::*;

    #[test]
    fn ranges_check_what_their_schema_states() {
        let r = Range::above(0.0, 10.0);
        assert!(!r.contains(0.0) && r.contains(1e-300) && r.contains(10.0) && !r.contains(10.1));
        assert!(
            !r.contains(f64::NAN) && !Range::closed(f64::MIN, f64::MAX).contains(f64::INFINITY)
        );
        assert_eq!(
            r.schema(),
            serde_json::json!({"type": "number", "exclusiveMinimum": 0.0, "maximum": 10.0})
        );
        let e = Range::closed(-1.0, 1.0).check("x_um", 2.0).unwrap_err();
        assert_eq!(e.key, "x_um");
        assert!(e.message.contains("between -1 and 1"), "{}", e.message);
        assert_eq!(
            IntRange::U64.schema()["maximum"],
            serde_json::json!(u64::MAX)
        );
        assert_eq!(
            IntRange::I64.schema()["minimum"],
            serde_json::json!(i64::MIN)
        );
        assert!(IntRange::new(1, 3).check("n", 4).is_err());
        // A u32 is no int32; a u64 fits no OpenAPI format.
        assert_eq!(IntRange::U32.schema()["format"], "int64");
        assert!(IntRange::U64.schema().get("format").is_none());
    }
}
