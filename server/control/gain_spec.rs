//! The controllers' gains and settings, described once: name, label, unit, range, default and
//! meaning of each, per controller.
//!
//! The parameter structs' `validate` checks against these tables, `GET /api/v1/controller/spec`
//! serves them (the page builds its gain form from that), and the OpenAPI schema of the
//! controller resource is generated from them, so the three cannot disagree. Defaults are read
//! from each struct's `Default`, never written here a second time.

use serde::Serialize;
use serde_json::{json, Value};

use super::controller::{check_param, ControllerKind, ParamError};
use super::line_tracker::{LineParams, SwitchRule};
use super::path_follower::FollowerParams;
use super::pi_controller::PiParams;
use super::pi_current_controller::PiCurrentParams;
use super::AllocatorKind;

/// What a setting holds, and for numbers the range `validate` allows (inclusive).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GainKind {
    Number {
        min: f64,
        max: f64,
    },
    Flag,
    /// One of these names (the serde names of the setting's enum).
    Choice(&'static [&'static str]),
}

/// One gain or setting of the parameter struct `P`.
pub struct GainSpec<P> {
    /// The key in the config file and the API (`control.<controller>.<name>`).
    pub name: &'static str,
    /// A short label for a form.
    pub label: &'static str,
    /// Unit, "" when dimensionless or not a number.
    pub unit: &'static str,
    pub kind: GainKind,
    pub description: &'static str,
    /// The setting's value in `P`, as it is on the wire.
    pub get: fn(&P) -> Value,
}

impl<P> GainSpec<P> {
    /// Check `p`'s value of this setting: numbers finite and within [min, max].
    pub fn check(&self, p: &P) -> Result<(), ParamError> {
        match self.kind {
            GainKind::Number { min, max } => {
                let v = (self.get)(p).as_f64().unwrap_or(f64::NAN);
                check_param(self.name, v, min, max)
            }
            GainKind::Flag | GainKind::Choice(_) => Ok(()),
        }
    }
}

/// Check every setting of `p` against `table`, in the table's order.
pub fn check_all<P>(table: &[GainSpec<P>], p: &P) -> Result<(), ParamError> {
    table.iter().try_for_each(|s| s.check(p))
}

const fn number<P>(
    name: &'static str,
    label: &'static str,
    unit: &'static str,
    min: f64,
    max: f64,
    description: &'static str,
    get: fn(&P) -> Value,
) -> GainSpec<P> {
    GainSpec {
        name,
        label,
        unit,
        kind: GainKind::Number { min, max },
        description,
        get,
    }
}

/// The path follower's settings ([`FollowerParams`]).
#[rustfmt::skip]
pub const FOLLOWER: &[GainSpec<FollowerParams>] = &[
    number("cruise_um_s", "Cruise speed", "um/s", 0.0, 1e5,
        "Largest speed asked for along a path; the coils set the real limit",
        |p| json!(p.cruise_um_s)),
    number("speed_margin", "Speed margin", "", 0.05, 1.0,
        "Share of the largest available speed that is planned for; the rest rejects disturbances",
        |p| json!(p.speed_margin)),
    number("cross_gain_per_s", "Cross-track gain", "1/s", 0.0, 1e4,
        "Cross-track feedback gain", |p| json!(p.cross_gain_per_s)),
    number("cross_ki_per_s2", "Cross-track integral", "1/s²", 0.0, 1e5,
        "Cross-track integral gain", |p| json!(p.cross_ki_per_s2)),
    number("cross_max_um_s", "Max cross correction", "um/s", 0.0, 1e5,
        "Largest cross-track correction speed", |p| json!(p.cross_max_um_s)),
    number("hold_gain_per_s", "Hold gain", "1/s", 0.0, 1e4,
        "Position gain when holding a point", |p| json!(p.hold_gain_per_s)),
    number("hold_ki_per_s2", "Hold integral", "1/s²", 0.0, 1e5,
        "Integral gain when holding a point", |p| json!(p.hold_ki_per_s2)),
    number("reaction_s", "Reaction time", "s", 1e-4, 10.0,
        "Reaction time at corners: loop period plus camera latency", |p| json!(p.reaction_s)),
    number("corner_overshoot_um", "Corner overshoot", "um", 0.01, 1e4,
        "Overshoot planned for at a corner", |p| json!(p.corner_overshoot_um)),
    number("arrive_um", "Arrival radius", "um", 0.01, 1e4,
        "A held point counts as reached within this distance", |p| json!(p.arrive_um)),
    number("delay_gain_factor", "Delay gain factor", "", 0.0, 10.0,
        "Position gains at most this over (actuation delay + half a frame); 0: no schedule",
        |p| json!(p.delay_gain_factor)),
    GainSpec {
        name: "drift_compensation",
        label: "Drift compensation",
        unit: "",
        kind: GainKind::Flag,
        description: "Subtract the estimated water drift",
        get: |p| json!(p.drift_compensation),
    },
];

/// The serde names of [`SwitchRule`].
pub const SWITCH_RULES: &[&str] = &["progress", "distance", "smooth"];

/// The line tracker's settings ([`LineParams`], thesis Part II eq. 1-5).
#[rustfmt::skip]
pub const LINE: &[GainSpec<LineParams>] = &[
    number("boundary_um", "Boundary b", "um", 0.1, 1e4,
        "Boundary b: beyond it all force returns the bead to the line (thesis: 40 px)",
        |p| json!(p.boundary_um)),
    number("exponent", "Exponent n", "", 0.05, 20.0,
        "Exponent n of the approach law (thesis: 2)", |p| json!(p.exponent)),
    number("ki_rad_per_um_s", "Integral gain Ki", "rad/(um s)", 0.0, 1.0,
        "Integral gain Ki on the cross-track error", |p| json!(p.ki_rad_per_um_s)),
    number("force_fraction", "Force fraction", "", 0.0, 1.0,
        "Share of the largest force used (thesis: all of it)", |p| json!(p.force_fraction)),
    GainSpec {
        name: "switching",
        label: "Waypoint switching",
        unit: "",
        kind: GainKind::Choice(SWITCH_RULES),
        description: "progress (s >= 1), distance (foot within b of W2) or smooth (thesis eq. 4-5)",
        get: |p| json!(switch_rule_name(p.switching)),
    },
];

fn switch_rule_name(r: SwitchRule) -> &'static str {
    match r {
        SwitchRule::Progress => "progress",
        SwitchRule::Distance => "distance",
        SwitchRule::Smooth => "smooth",
    }
}

/// The PI controller's settings ([`PiParams`], thesis Part I).
#[rustfmt::skip]
pub const PI: &[GainSpec<PiParams>] = &[
    number("kp_per_s", "Kp", "1/s", 0.0, 1e4, "Proportional gain", |p| json!(p.kp_per_s)),
    number("ki_per_s2", "Ki", "1/s²", 0.0, 1e4, "Integral gain", |p| json!(p.ki_per_s2)),
    number("switch_radius_um", "Switch radius", "um", 0.1, 1e4,
        "Distance at which the next waypoint is given (thesis: 10 px)",
        |p| json!(p.switch_radius_um)),
    GainSpec {
        name: "anti_windup",
        label: "Anti-windup",
        unit: "",
        kind: GainKind::Flag,
        description: "Stop integrating while the demand exceeds the saturation speed (thesis: off)",
        get: |p| json!(p.anti_windup),
    },
    number("saturation_um_s", "Saturation speed", "um/s", 0.0, 1e5,
        "Speed beyond which the integral freezes when anti-windup is on",
        |p| json!(p.saturation_um_s)),
];

/// The current-output PI's settings ([`PiCurrentParams`], thesis Part I as built).
#[rustfmt::skip]
pub const PI_CURRENT: &[GainSpec<PiCurrentParams>] = &[
    number("kp_counts_per_px", "Kp", "counts/px", 0.0, 1e4,
        "Proportional gain: DAC counts per pixel of error", |p| json!(p.kp_counts_per_px)),
    number("ki_counts_per_px", "Ki", "counts/px", 0.0, 1e4,
        "Integral gain: DAC counts per pixel of the sum of each frame's error",
        |p| json!(p.ki_counts_per_px)),
    number("um_per_px", "Pixel size", "um/px", 0.01, 100.0,
        "Pixel size the error is measured in", |p| json!(p.um_per_px)),
    number("full_scale_counts", "DAC full scale", "counts", 1.0, 65535.0,
        "The DAC's largest count (8 bits: 255)", |p| json!(p.full_scale_counts)),
    number("full_scale_a", "Full-scale current", "A", 0.0, 10.0,
        "Coil current at full scale (at most coils.max_current_a)", |p| json!(p.full_scale_a)),
    number("switch_radius_um", "Switch radius", "um", 0.1, 1e4,
        "Distance at which the next waypoint is given (thesis: 10 px)",
        |p| json!(p.switch_radius_um)),
    GainSpec {
        name: "clamp_integral",
        label: "Clamp the integral",
        unit: "",
        kind: GainKind::Flag,
        description: "Hold the integral term within the DAC's full scale",
        get: |p| json!(p.clamp_integral),
    },
];

/// One setting as served: the table entry with its default.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct GainInfo {
    pub name: &'static str,
    pub label: &'static str,
    pub unit: &'static str,
    /// `number`, `flag` or `choice`.
    pub kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub options: Option<&'static [&'static str]>,
    /// The struct's `Default` (a number, a flag or an option's name).
    #[schema(schema_with = any_json)]
    pub default: Value,
    pub description: &'static str,
}

impl GainInfo {
    fn of<P: Default>(table: &[GainSpec<P>]) -> Vec<GainInfo> {
        let defaults = P::default();
        table
            .iter()
            .map(|s| {
                let (kind, min, max, options) = match s.kind {
                    GainKind::Number { min, max } => ("number", Some(min), Some(max), None),
                    GainKind::Flag => ("flag", None, None, None),
                    GainKind::Choice(o) => ("choice", None, None, Some(o)),
                };
                GainInfo {
                    name: s.name,
                    label: s.label,
                    unit: s.unit,
                    kind,
                    min,
                    max,
                    options,
                    default: (s.get)(&defaults),
                    description: s.description,
                }
            })
            .collect()
    }
}

/// One controller and its settings.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ControllerSpec {
    /// The name in `control.controller` and the key of its settings.
    pub name: &'static str,
    pub label: &'static str,
    pub params: Vec<GainInfo>,
}

/// One allocator.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct AllocatorSpec {
    pub name: &'static str,
    pub label: &'static str,
}

/// Everything a client needs to build a controller form.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ControlSpec {
    pub controllers: Vec<ControllerSpec>,
    pub allocators: Vec<AllocatorSpec>,
}

/// The controllers in the order a form shows them.
pub const CONTROLLERS: [(ControllerKind, &str, &str); 4] = [
    (ControllerKind::Follower, "follower", "Path follower (ours)"),
    (
        ControllerKind::Line,
        "line",
        "Line tracking (thesis Part II)",
    ),
    (
        ControllerKind::PiCurrent,
        "pi_current",
        "PI per axis setting the coil current (thesis Part I)",
    ),
    (
        ControllerKind::Pi,
        "pi",
        "PI per axis, velocity output (thesis Part I's gains, an ablation)",
    ),
];

/// The allocators in the order a form shows them.
pub const ALLOCATORS: [(AllocatorKind, &str, &str); 3] = [
    (AllocatorKind::Optimal, "optimal", "Optimal (least current)"),
    (AllocatorKind::Axis, "axis", "Per axis (thesis Part I)"),
    (
        AllocatorKind::ThesisLm,
        "thesis-lm",
        "Levenberg–Marquardt (thesis Part II)",
    ),
];

/// The settings of one controller, with defaults.
pub fn params_of(kind: ControllerKind) -> Vec<GainInfo> {
    match kind {
        ControllerKind::Follower => GainInfo::of(FOLLOWER),
        ControllerKind::Line => GainInfo::of(LINE),
        ControllerKind::Pi => GainInfo::of(PI),
        ControllerKind::PiCurrent => GainInfo::of(PI_CURRENT),
    }
}

/// The whole description.
pub fn control_spec() -> ControlSpec {
    ControlSpec {
        controllers: CONTROLLERS
            .iter()
            .map(|&(kind, name, label)| ControllerSpec {
                name,
                label,
                params: params_of(kind),
            })
            .collect(),
        allocators: ALLOCATORS
            .iter()
            .map(|&(_, name, label)| AllocatorSpec { name, label })
            .collect(),
    }
}

/// The schema of a value of any JSON type.
fn any_json() -> utoipa::openapi::Object {
    utoipa::openapi::ObjectBuilder::new()
        .schema_type(utoipa::openapi::schema::SchemaType::AnyValue)
        .build()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every struct field is in its table and nothing else: the serialised defaults have
    /// exactly the table's keys, with the table's values.
    fn covers<P: Default + Serialize>(table: &[GainSpec<P>]) {
        let d = P::default();
        let v = serde_json::to_value(&d).unwrap();
        let keys: Vec<&String> = v.as_object().unwrap().keys().collect();
        let mut names: Vec<&str> = table.iter().map(|s| s.name).collect();
        let mut ks: Vec<&str> = keys.iter().map(|k| k.as_str()).collect();
        names.sort_unstable();
        ks.sort_unstable();
        assert_eq!(names, ks);
        for s in table {
            assert_eq!((s.get)(&d), v[s.name], "{}", s.name);
            assert!(s.check(&d).is_ok(), "default of {} is in range", s.name);
        }
    }

    #[test]
    fn tables_cover_every_field_and_defaults_are_valid() {
        covers(FOLLOWER);
        covers(LINE);
        covers(PI);
        covers(PI_CURRENT);
    }

    #[test]
    fn names_match_serde() {
        for &(kind, name, _) in &CONTROLLERS {
            assert_eq!(serde_json::to_value(kind).unwrap(), json!(name));
        }
        for &(kind, name, _) in &ALLOCATORS {
            assert_eq!(serde_json::to_value(kind).unwrap(), json!(name));
        }
        for &name in SWITCH_RULES {
            let rule: SwitchRule = serde_json::from_value(json!(name)).unwrap();
            assert_eq!(switch_rule_name(rule), name);
        }
    }

    #[test]
    fn range_ends_are_checked() {
        let mut p = PiParams {
            kp_per_s: 1e4,
            ..Default::default()
        };
        assert!(check_all(PI, &p).is_ok());
        p.kp_per_s = 1e4 + 1.0;
        let crate::params::ParamError { key, message } = check_all(PI, &p).unwrap_err();
        assert_eq!(key, "kp_per_s");
        assert!(message.contains("between 0 and 10000"), "{message}");
        p.kp_per_s = f64::NAN;
        assert!(check_all(PI, &p).is_err());
    }
}
