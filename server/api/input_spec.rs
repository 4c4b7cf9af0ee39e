//! The API's inputs described once: the range, list length, choice or shape of every value a
//! request carries, as values that the validation uses **and** that the OpenAPI document states
//! ([`constrain`]). A request the document allows is then never refused for its values (422),
//! and one it forbids is refused: the contract Schemathesis checks (`tests/fuzz/`).
//!
//! Some bounds come from the configuration (the reservoir's width, the coils' current limit,
//! the list caps), so the document is built for the server's configuration
//! ([`super::openapi::document_for`]). Refusals that depend on the rig's state (no target yet,
//! a preset that does not fit where the view is, a full list) are 409, not 422: no schema can
//! state them.
//!
//! The query strings' values are parsed and checked by the Core types the CLI uses too
//! (`physics::FieldQuery`, `FromStr for Currents`, `planning::parse_cells`); here they are
//! mapped to the API's answers, beside the ranges the document states.

use serde_json::{json, Value};

use super::error::ApiError;
use crate::config::Config;
use crate::params::{IntRange, Range};
use crate::physics::Currents;
use crate::planning::ObstacleLimits;

/// The configuration-dependent bounds of the API's inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputSpec {
    /// One coordinate of a point inside the reservoir [um] (`rig.reservoir_width_um`).
    pub coordinate_um: Range,
    /// Obstacles: the ranges of their numbers and `planning.max_obstacles`.
    pub obstacles: ObstacleLimits,
    /// `server.max_waypoints`.
    pub max_waypoints: usize,
    /// A waypoint preset's size [um]: positive, at most the reservoir's width.
    pub preset_size_um: Range,
    /// One coil's current [A] in a field query (`coils.max_current_a`).
    pub current_a: Range,
    /// A bead's diameter in a field query [um] (`physics::FieldQueryLimits::bead_diameter_um`).
    pub bead_diameter_um: Range,
    /// `GET /events?wait_s=`: how long a long-poll may wait [s] (`server.max_event_wait_s`).
    pub event_wait_s: Range,
    /// One component of a jog's velocity [um/s] (`loop.jog_max_speed_um_s`).
    pub jog_component_um_s: Range,
}

impl InputSpec {
    pub fn of(config: &Config) -> InputSpec {
        let width_um = config.rig.reservoir_width_um;
        InputSpec {
            coordinate_um: crate::geometry::reservoir_axis_um(width_um),
            obstacles: crate::planning::obstacle_limits(&config.planning, &config.rig),
            max_waypoints: config.server.max_waypoints,
            preset_size_um: preset_size_um(width_um),
            current_a: Currents::range_a(config.coils.max_current_a),
            bead_diameter_um: crate::config::field_query_limits(config).bead_diameter_um(),
            event_wait_s: Range::closed(0.0, config.server.max_event_wait_s),
            jog_component_um_s: Range::closed(
                -config.control_loop.jog_max_speed_um_s,
                config.control_loop.jog_max_speed_um_s,
            ),
        }
    }
}

/// A waypoint preset's size [um]: the circle's diameter, the figure-eight's width and height,
/// the square's side; positive, at most the reservoir's width.
pub fn preset_size_um(reservoir_width_um: f64) -> Range {
    crate::control::path::presets::size_range_um(reservoir_width_um)
}

/// A position in a list (`/waypoints/{index}`, `/obstacles/{index}`, an insert's `index`):
/// what a `usize` holds; one past the list's end names nothing (404).
pub const INDEX: IntRange = IntRange::new(0, usize::MAX as i128);

/// `GET /fieldmap?grid=W,H`: cells across and down the camera view, from the fewest a grid
/// has (`GridSpec::MIN_SIDE_CELLS`) to the display grid of issue 14.
pub const FIELDMAP_CELLS: (IntRange, IntRange) = {
    let min = crate::planning::GridSpec::MIN_SIDE_CELLS as i128;
    (IntRange::new(min, 256), IntRange::new(min, 192))
};

/// `GET /fieldmap` without `grid`.
pub const FIELDMAP_DEFAULT_CELLS: (u32, u32) = (64, 48);

/// `GET /runs/{id}/timeline?every=`: keep every Nth tick.
pub const TIMELINE_EVERY: IntRange = IntRange::new(1, u64::MAX as i128);

/// `POST /sim/faults`' `camera_stall_ms` and `blocking_stall_ms` [ms]: at most 10 min.
pub const CAMERA_STALL_MS: IntRange = IntRange::new(0, 600_000);

/// `GET /runs/{id}/frames/{n}`: the frame number, at most 19 digits (every such number fits a
/// u64), with or without `.jpg`.
pub const FRAME_NAME_PATTERN: &str = "^[0-9]{1,19}(\\.jpg)?$";

/// The frame number of a `/runs/{id}/frames/{n}` path segment (`12.jpg` or `12`), exactly as
/// [`FRAME_NAME_PATTERN`] states it (no sign, no spaces).
pub fn parse_frame_name(n: &str) -> Result<u64, ApiError> {
    let digits = n.strip_suffix(".jpg").unwrap_or(n);
    let refused = || ApiError::invalid("n", format!("`{n}` is not a frame number like 0.jpg"));
    if digits.is_empty() || digits.len() > 19 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(refused());
    }
    digits.parse().map_err(|_| refused())
}

/// `GET /authoritymap?directions=`: the divisors of the map's directions (72), every one a
/// whole number of its directions apart.
pub fn authority_directions() -> Vec<usize> {
    let all = crate::authority::DEFAULT_DIRECTIONS;
    (1..=all).filter(|d| all % d == 0).collect()
}

/// Refuse a `directions` that is not one of [`authority_directions`].
pub fn check_directions(directions: usize) -> Result<(), ApiError> {
    if authority_directions().contains(&directions) {
        Ok(())
    } else {
        Err(ApiError::invalid(
            "directions",
            format!(
                "{directions} does not divide the map's {} directions",
                crate::authority::DEFAULT_DIRECTIONS
            ),
        ))
    }
}

/// Refuse a query point that is not finite or lies outside the reservoir; the field names the
/// axis (`geometry::check_in_reservoir`, the range [`InputSpec::coordinate_um`]).
pub fn check_point(config: &Config, x_um: f64, y_um: f64) -> Result<(), ApiError> {
    let width_um = config.rig.reservoir_width_um;
    crate::geometry::check_in_reservoir("point", x_um, y_um, width_um)
        .map_err(|e| ApiError::invalid(e.axis(width_um), e.to_string()))
}

/// A field query's refusal as the API answers it: 422 naming the value.
pub fn field_query_error(config: &Config, e: crate::physics::FieldQueryError) -> ApiError {
    ApiError::invalid(e.field(config.rig.reservoir_width_um), e.message())
}

/// Four currents "I1,I2,I3,I4" [A] (+x, -x, +y, -y), each finite (`FromStr for Currents`) and
/// within the coils' limit (`FieldQueryLimits::check_currents`); a refusal names `currents`
/// (never clipped). For `GET /fieldmap` (`GET /field` checks them in its `FieldQuery`).
pub fn parse_currents(config: &Config, text: &str) -> Result<Currents, ApiError> {
    let currents: Currents = text
        .parse()
        .map_err(|e: crate::physics::CurrentsSyntaxError| {
            ApiError::invalid("currents", e.to_string())
        })?;
    crate::config::field_query_limits(config)
        .check_currents(&currents)
        .map_err(|e| ApiError::invalid("currents", e.to_string()))?;
    Ok(currents)
}

/// `W,H` cells (`planning::parse_cells`) within [`FIELDMAP_CELLS`]; [`FIELDMAP_DEFAULT_CELLS`]
/// when left out.
pub fn parse_grid(text: Option<&str>) -> Result<(u32, u32), ApiError> {
    let Some(text) = text else {
        return Ok(FIELDMAP_DEFAULT_CELLS);
    };
    let (across, down) = FIELDMAP_CELLS;
    match crate::planning::parse_cells(text) {
        Ok((w, h)) if across.contains(w.into()) && down.contains(h.into()) => Ok((w, h)),
        _ => Err(ApiError::invalid(
            "grid",
            format!(
                "`{text}` is not W,H with {} <= W <= {} and {} <= H <= {}",
                across.min, across.max, down.min, down.max
            ),
        )),
    }
}

/// What the e-stop's request body may be: anything. Stopping never fails on a formality.
const ESTOP_BODY: &str = "Any body or none, of any type: a JSON object `{\"reason\": \"...\"}` \
    gives the reason kept in the audit log and the fault; anything else (empty, malformed, another \
    shape, another media type) still stops";

/// State the ranges of [`InputSpec`] and the constants above in the document `doc` (paths
/// already carrying the `/api/v1` prefix). Every place named must exist: `tests/openapi.rs`
/// checks that [`missing`] finds none.
pub fn constrain(doc: &mut Value, spec: &InputSpec) {
    for (pointer, keywords) in keyword_table(spec) {
        if let Some(target) = locate(doc, &pointer) {
            merge(target, keywords);
        }
    }
}

/// The places of [`constrain`]'s table that the document does not have (a renamed type or
/// parameter): empty when every constraint was stated.
pub fn missing(doc: &Value, spec: &InputSpec) -> Vec<String> {
    let mut doc = doc.clone();
    keyword_table(spec)
        .into_iter()
        .filter(|(pointer, _)| locate(&mut doc, pointer).is_none())
        .map(|(pointer, _)| pointer)
        .collect()
}

/// Where each constraint goes, and what it says. A place is a JSON pointer into the document,
/// or `PARAM <path> <method> <name>` for an operation's parameter (its `schema` for the
/// keywords, except `style`/`explode`, which go on the parameter itself).
fn keyword_table(spec: &InputSpec) -> Vec<(String, Value)> {
    let schema =
        |name: &str, property: &str| format!("/components/schemas/{name}/properties/{property}");
    let coordinate = spec.coordinate_um.schema();
    let obstacles = &spec.obstacles;
    let four_currents = json!({
        "type": "array", "items": spec.current_a.schema(), "minItems": 4, "maxItems": 4,
        "style": "form", "explode": false,
    });
    let (across, down) = FIELDMAP_CELLS;
    let mut table = vec![
        (schema("PointBody", "x_um"), coordinate.clone()),
        (schema("PointBody", "y_um"), coordinate.clone()),
        (schema("InsertWaypointBody", "x_um"), coordinate.clone()),
        (schema("InsertWaypointBody", "y_um"), coordinate.clone()),
        (schema("InsertWaypointBody", "index"), INDEX.schema()),
        (
            schema("WaypointsBody", "waypoints"),
            json!({"maxItems": spec.max_waypoints}),
        ),
        (
            schema("ObstaclesBody", "obstacles"),
            json!({"maxItems": obstacles.max_count}),
        ),
        (
            schema("Obstacle", "x_um"),
            obstacles.centre_axis_um().schema(),
        ),
        (
            schema("Obstacle", "y_um"),
            obstacles.centre_axis_um().schema(),
        ),
        (
            schema("Obstacle", "radius_um"),
            obstacles.radius_um().schema(),
        ),
        (
            schema("Obstacle", "boundary_um"),
            obstacles.boundary_um().schema(),
        ),
        // serde's externally tagged variants: an object with exactly the variant's key.
        (
            "/components/schemas/ObstacleMotion/oneOf/1".into(),
            json!({"additionalProperties": false}),
        ),
        (
            "/components/schemas/ObstacleMotion/oneOf/1/properties/sinusoidal".into(),
            json!({"additionalProperties": false}),
        ),
        (
            "/components/schemas/ObstacleMotion/oneOf/1/properties/sinusoidal/properties/period_s"
                .into(),
            ObstacleLimits::PERIOD_S.schema(),
        ),
        (
            "/components/schemas/ObstacleMotion/oneOf/2".into(),
            json!({"additionalProperties": false}),
        ),
        (
            "/components/schemas/ObstacleMotion/oneOf/2/properties/linear".into(),
            json!({"additionalProperties": false}),
        ),
        (
            schema("PresetBody", "size_um"),
            spec.preset_size_um.schema(),
        ),
        (
            schema("PresetBody", "centre_um"),
            json!({"items": coordinate.clone(), "minItems": 2, "maxItems": 2}),
        ),
        (schema("SelectBody", "id"), IntRange::U32.schema()),
        (
            schema("SimFaultsBody", "camera_stall_ms"),
            CAMERA_STALL_MS.schema(),
        ),
        (
            schema("JogBody", "vx_um_s"),
            spec.jog_component_um_s.schema(),
        ),
        (
            schema("JogBody", "vy_um_s"),
            spec.jog_component_um_s.schema(),
        ),
        (
            schema("SimFaultsBody", "blocking_stall_ms"),
            CAMERA_STALL_MS.schema(),
        ),
        (
            schema("SimFaultsBody", "camera"),
            json!({"oneOf": [{"type": "null"}, {"type": "string", "enum": super::actions::InjectedFault::CAMERA}],
                "description": "A camera fault (panic is for the coils only); null clears"}),
        ),
        (
            schema("StartRunBody", "frame_decimation"),
            IntRange::U32.schema(),
        ),
        // A patch names only the resource's keys (unknown keys are refused).
        (
            "/components/schemas/ControllerPatch".into(),
            json!({"additionalProperties": false}),
        ),
        // The time objective plans with A* only.
        (
            "/components/schemas/PlanBody".into(),
            json!({"not": {"required": ["planner", "objective"], "properties": {
                "planner": {"enum": ["potential", "combined"]}, "objective": {"const": "time"}}}}),
        ),
        (
            "/paths/~1api~1v1~1estop/post/requestBody".into(),
            json!({"required": false, "description": ESTOP_BODY,
                "content": {"application/json": {"schema": {}}, "*/*": {"schema": {}}}}),
        ),
    ];
    let param =
        |path: &str, method: &str, name: &str| format!("PARAM /api/v1{path} {method} {name}");
    table.extend([
        (param("/waypoints/{index}", "put", "index"), INDEX.schema()),
        (param("/waypoints/{index}", "delete", "index"), INDEX.schema()),
        (param("/obstacles/{index}", "put", "index"), INDEX.schema()),
        (param("/obstacles/{index}", "delete", "index"), INDEX.schema()),
        (param("/field", "get", "x_um"), coordinate.clone()),
        (param("/field", "get", "y_um"), coordinate.clone()),
        (param("/field", "get", "currents"), four_currents.clone()),
        (param("/field", "get", "diameter_um"), spec.bead_diameter_um.schema()),
        (param("/fieldmap", "get", "currents"), four_currents),
        (
            param("/fieldmap", "get", "grid"),
            json!({"type": "array", "prefixItems": [across.schema(), down.schema()],
                "items": false, "minItems": 2, "maxItems": 2, "style": "form", "explode": false}),
        ),
        (param("/authority", "get", "x_um"), coordinate.clone()),
        (param("/authority", "get", "y_um"), coordinate),
        (
            param("/authoritymap", "get", "directions"),
            json!({"type": "integer", "enum": authority_directions()}),
        ),
        (param("/events", "get", "after"), IntRange::U64.schema()),
        (param("/events", "get", "wait_s"), spec.event_wait_s.schema()),
        (
            param("/events", "get", "types"),
            json!({"type": "array", "items": {"type": "string", "enum": crate::recording::event_log::KINDS},
                "style": "form", "explode": false}),
        ),
        (param("/runs", "get", "limit"), IntRange::U32.schema()),
        (param("/runs/{id}/timeline", "get", "every"), TIMELINE_EVERY.schema()),
        (param("/runs/{id}/frames/{n}", "get", "n"), json!({"type": "string", "pattern": FRAME_NAME_PATTERN})),
    ]);
    for (path, methods) in [
        ("/runs/{id}", &["get", "patch", "delete"][..]),
        ("/runs/{id}/stop", &["post"]),
        ("/runs/{id}/samples.csv", &["get"]),
        ("/runs/{id}/recording.mcap", &["get"]),
        ("/runs/{id}/timeline", &["get"]),
        ("/runs/{id}/frames/{n}", &["get"]),
    ] {
        for method in methods {
            table.push((param(path, method, "id"), IntRange::I64.schema()));
        }
    }
    table
}

/// The JSON value a place of [`keyword_table`] names.
fn locate<'a>(doc: &'a mut Value, place: &str) -> Option<&'a mut Value> {
    let Some(rest) = place.strip_prefix("PARAM ") else {
        return doc.pointer_mut(place);
    };
    let mut words = rest.split(' ');
    let (path, method, name) = (words.next()?, words.next()?, words.next()?);
    doc.get_mut("paths")?
        .get_mut(path)?
        .get_mut(method)?
        .get_mut("parameters")?
        .as_array_mut()?
        .iter_mut()
        .find(|p| p["name"] == name)
}

/// Add `keywords` to a schema (or, for a parameter, to its schema; `style` and `explode` to
/// the parameter). A `type` already there stays (a nullable field keeps its `null`), except
/// where the constraint changes the kind of value (a string becoming an array).
fn merge(target: &mut Value, keywords: Value) {
    let Value::Object(keywords) = keywords else {
        return;
    };
    let is_parameter = target.get("in").is_some();
    // An integer range brings the format that holds it (or none): utoipa's (int32 for a u32,
    // int64 for a u64) would forbid values the range allows.
    if keywords.get("type") == Some(&json!("integer")) {
        let schema = if is_parameter {
            target.get_mut("schema")
        } else {
            Some(&mut *target)
        };
        if let Some(Value::Object(schema)) = schema {
            schema.remove("format");
        }
    }
    for (k, v) in keywords {
        let schema = if is_parameter && k != "style" && k != "explode" {
            target
                .as_object_mut()
                .map(|p| p.entry("schema").or_insert_with(|| json!({})))
        } else {
            Some(&mut *target)
        };
        let Some(Value::Object(schema)) = schema else {
            continue;
        };
        if k == "type" && schema.contains_key("type") {
            let old = &schema["type"];
            let keeps_null = old.as_array().is_some_and(|t| t.contains(&json!("null")));
            let same_kind = old == &v || keeps_null;
            if same_kind {
                continue;
            }
            // A string (the parse of the text) stated as the array it is.
            schema.remove("format");
        }
        schema.insert(k, v);
    }
}
