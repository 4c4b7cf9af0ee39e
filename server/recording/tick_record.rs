//! What a run records each tick, flat (one CSV row per tick), and the `/scene` message written
//! when the waypoints, the planned path or the obstacles change. Units are in every name.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::runtime::Telemetry;

/// One tick on the `/tick` channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    pub tick: u64,
    /// Loop time (the frame's timestamp) [s].
    pub time_s: f64,
    /// Wall clock the frame reached the loop, Unix epoch [ms].
    pub unix_ms: f64,
    pub mode: String,
    /// `searching`, `tracking`, `lost` or `calibrating`.
    pub tracking: String,
    /// The tracker's detection [px].
    pub measured_x_px: Option<f64>,
    pub measured_y_px: Option<f64>,
    /// The estimator's state [um], [um/s].
    pub estimate_x_um: Option<f64>,
    pub estimate_y_um: Option<f64>,
    pub estimate_vx_um_s: Option<f64>,
    pub estimate_vy_um_s: Option<f64>,
    pub estimate_sigma_um: Option<f64>,
    /// The twin's truth of the first bead (simulated only) [um].
    pub truth_x_um: Option<f64>,
    pub truth_y_um: Option<f64>,
    pub target_x_um: Option<f64>,
    pub target_y_um: Option<f64>,
    /// The point the controller steers to now [um].
    pub setpoint_x_um: Option<f64>,
    pub setpoint_y_um: Option<f64>,
    /// The path segment (or waypoint) being followed.
    pub segment: Option<usize>,
    pub cross_track_um: Option<f64>,
    pub finished: bool,
    pub waypoint_count: usize,
    pub force_request_x_n: f64,
    pub force_request_y_n: f64,
    pub force_x_n: f64,
    pub force_y_n: f64,
    pub saturated: bool,
    /// Coil currents applied [A], +x, -x, +y, -y.
    pub current_px_a: f64,
    pub current_mx_a: f64,
    pub current_py_a: f64,
    pub current_my_a: f64,
    /// The tick's processing time and the period before it [ms].
    pub processing_ms: f64,
    pub period_ms: f64,
    /// Latched faults, `kind: message`.
    pub faults: Vec<String>,
    /// The estimator's model did not describe the bead (the telemetry's `model_mismatch`);
    /// false in runs recorded before it existed.
    #[serde(default)]
    pub model_mismatch: bool,
}

fn name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => String::new(),
    }
}

impl TickRecord {
    pub fn from_telemetry(t: &Telemetry) -> TickRecord {
        let e = t.estimate;
        let truth = t.truth.as_ref().and_then(|b| b.first());
        TickRecord {
            tick: t.tick,
            time_s: t.time_s,
            unix_ms: t.frame.captured_unix_ms,
            mode: name(&t.mode),
            tracking: name(&t.tracking.state),
            measured_x_px: t.tracking.x_px,
            measured_y_px: t.tracking.y_px,
            estimate_x_um: e.map(|e| e.x_um),
            estimate_y_um: e.map(|e| e.y_um),
            estimate_vx_um_s: e.map(|e| e.vx_um_s),
            estimate_vy_um_s: e.map(|e| e.vy_um_s),
            estimate_sigma_um: e.map(|e| e.sigma_um),
            truth_x_um: truth.map(|b| b.x_um),
            truth_y_um: truth.map(|b| b.y_um),
            target_x_um: t.target_um.map(|p| p[0]),
            target_y_um: t.target_um.map(|p| p[1]),
            setpoint_x_um: t.setpoint_um.map(|p| p[0]),
            setpoint_y_um: t.setpoint_um.map(|p| p[1]),
            segment: t.segment,
            cross_track_um: t.cross_track_um,
            finished: t.finished,
            waypoint_count: t.waypoints_um.len(),
            force_request_x_n: t.force_request_n[0],
            force_request_y_n: t.force_request_n[1],
            force_x_n: t.force_n[0],
            force_y_n: t.force_n[1],
            saturated: t.saturated,
            current_px_a: t.currents_a[0],
            current_mx_a: t.currents_a[1],
            current_py_a: t.currents_a[2],
            current_my_a: t.currents_a[3],
            processing_ms: t.timing.processing_ms,
            period_ms: t.timing.period_ms,
            faults: t
                .faults
                .iter()
                .map(|f| format!("{}: {}", name(&f.kind), f.message))
                .collect(),
            model_mismatch: t.model_mismatch,
        }
    }
}

/// Every column: the record's key, its unit (`1` a count, `-` a name or flag) and its JSON
/// Schema type. The CSV header is `key [unit]`; the `/tick` channel's schema comes from it.
pub const COLUMNS: &[(&str, &str, &str)] = &[
    ("tick", "1", "integer"),
    ("time_s", "s", "number"),
    ("unix_ms", "ms", "number"),
    ("mode", "-", "string"),
    ("tracking", "-", "string"),
    ("measured_x_px", "px", "number"),
    ("measured_y_px", "px", "number"),
    ("estimate_x_um", "um", "number"),
    ("estimate_y_um", "um", "number"),
    ("estimate_vx_um_s", "um/s", "number"),
    ("estimate_vy_um_s", "um/s", "number"),
    ("estimate_sigma_um", "um", "number"),
    ("truth_x_um", "um", "number"),
    ("truth_y_um", "um", "number"),
    ("target_x_um", "um", "number"),
    ("target_y_um", "um", "number"),
    ("setpoint_x_um", "um", "number"),
    ("setpoint_y_um", "um", "number"),
    ("segment", "1", "integer"),
    ("cross_track_um", "um", "number"),
    ("finished", "-", "boolean"),
    ("waypoint_count", "1", "integer"),
    ("force_request_x_n", "N", "number"),
    ("force_request_y_n", "N", "number"),
    ("force_x_n", "N", "number"),
    ("force_y_n", "N", "number"),
    ("saturated", "-", "boolean"),
    ("current_px_a", "A", "number"),
    ("current_mx_a", "A", "number"),
    ("current_py_a", "A", "number"),
    ("current_my_a", "A", "number"),
    ("processing_ms", "ms", "number"),
    ("period_ms", "ms", "number"),
    ("faults", "-", "array"),
    ("model_mismatch", "-", "boolean"),
];

/// The `/tick` channel's JSON Schema.
pub fn tick_schema() -> Value {
    let mut props = serde_json::Map::new();
    for (key, unit, ty) in COLUMNS {
        let schema = if *ty == "array" {
            json!({"type": "array", "items": {"type": "string"}})
        } else if matches!(*key, "tick" | "time_s" | "unix_ms" | "mode" | "tracking")
            || *ty == "boolean"
            || key.starts_with("force")
            || key.starts_with("current")
            || *key == "waypoint_count"
            || key.ends_with("_ms")
        {
            json!({"type": ty})
        } else {
            json!({"type": [ty, "null"]})
        };
        let mut schema = schema;
        schema["description"] = json!(format!("unit: {unit}"));
        props.insert(key.to_string(), schema);
    }
    json!({
        "title": "microsteer.Tick",
        "description": "One control-loop tick",
        "type": "object",
        "properties": props,
    })
}

/// The CSV header line (no newline).
pub fn csv_header() -> String {
    COLUMNS
        .iter()
        .map(|(k, u, _)| format!("{k} [{u}]"))
        .collect::<Vec<_>>()
        .join(",")
}

/// One CSV row (no newline) from a `/tick` message's JSON.
pub fn csv_row(v: &Value) -> String {
    let mut out = String::new();
    for (k, (key, _, _)) in COLUMNS.iter().enumerate() {
        if k > 0 {
            out.push(',');
        }
        match &v[*key] {
            Value::Null => {}
            Value::String(s) => out.push_str(&csv_text(s)),
            Value::Array(a) => {
                let joined = a
                    .iter()
                    .map(|x| x.as_str().map_or_else(|| x.to_string(), str::to_string))
                    .collect::<Vec<_>>()
                    .join("; ");
                out.push_str(&csv_text(&joined));
            }
            other => out.push_str(&other.to_string()),
        }
    }
    out
}

fn csv_text(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The scene on the `/scene` channel: written at the start and whenever it changes.
pub fn scene(t: &Telemetry) -> Value {
    json!({
        "time_s": t.time_s,
        "waypoints_um": t.waypoints_um,
        "waypoints_closed": t.waypoints_closed,
        "planned_path_um": t.planned_path_um,
        "obstacles": t.obstacles,
        "calibration_transform": t.calibration.transform,
    })
}

/// The `/scene` channel's JSON Schema.
pub fn scene_schema() -> Value {
    let points = json!({"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2}});
    json!({
        "title": "microsteer.Scene",
        "description": "Waypoints, planned path [um] and obstacles, when they change",
        "type": "object",
        "properties": {
            "time_s": {"type": "number"},
            "waypoints_um": points,
            "waypoints_closed": {"type": "boolean"},
            "planned_path_um": points,
            "obstacles": {"type": "array", "items": {"type": "object"}},
            "calibration_transform": {
                "description": "The rig <-> pixel map in use: origin_px [px], rotation_rad [rad], um_per_px [um/px]",
                "type": "object",
            },
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_column_is_a_field_and_csv_quotes_text() {
        let t = crate::runtime::LoopCore::new(
            crate::config::Config::default(),
            crate::rig::build_twin(
                &crate::config::Config::default(),
                Box::new(crate::rig::clock::VirtualClock::new()),
            )
            .unwrap()
            .0,
        )
        .unwrap()
        .telemetry();
        let v = serde_json::to_value(TickRecord::from_telemetry(&t)).unwrap();
        let keys: Vec<&String> = v.as_object().unwrap().keys().collect();
        assert_eq!(keys.len(), COLUMNS.len());
        for (k, _, _) in COLUMNS {
            assert!(v.get(*k).is_some(), "{k} is not a field");
        }
        assert_eq!(
            csv_row(&json!({"mode": "a,b", "faults": ["x: \"y\""]}))
                .split(',')
                .count(),
            COLUMNS.len() + 1
        );
        assert!(csv_header().starts_with("tick [1],time_s [s],"));
    }
}
