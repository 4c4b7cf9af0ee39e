//! The OpenAPI 3.1 document at `/api/v1/openapi.json` and a self-contained docs page at
//! `/api/v1/docs` (nothing downloaded at build or run time).
//!
//! The document is built from [`ENDPOINTS`]; a test checks that every entry is routed, so the
//! table and the router cannot drift apart silently.

use axum::extract::State;
use axum::response::Html;
use axum::Json;
use serde_json::{json, Map, Value};

use super::AppState;

/// One REST endpoint.
pub struct Endpoint {
    pub method: &'static str,
    pub path: &'static str,
    pub summary: &'static str,
    /// `viewer` (anyone) or `operator` (token and lease; `estop` needs the token only).
    pub role: &'static str,
    /// Name of the request body schema in [`schemas`], if any.
    pub body: Option<&'static str>,
    /// The WebSocket command with the same effect.
    pub ws_action: Option<&'static str>,
}

const fn ep(
    method: &'static str,
    path: &'static str,
    summary: &'static str,
    role: &'static str,
    body: Option<&'static str>,
    ws_action: Option<&'static str>,
) -> Endpoint {
    Endpoint {
        method,
        path,
        summary,
        role,
        body,
        ws_action,
    }
}

pub const ENDPOINTS: &[Endpoint] = &[
    ep("get", "/status", "Everything at once: mode, bead and estimate, target, path and segment, currents_a (+x, -x, +y, -y), faults, lease, loop timing, revisions", "viewer", None, None),
    ep("get", "/particles", "Every tracked bead with its stable id; which one is steered", "viewer", None, None),
    ep("put", "/particles/selected", "Steer the bead with this id", "operator", Some("Select"), Some("select_particle")),
    ep("get", "/target", "The target [um]", "viewer", None, None),
    ep("put", "/target", "Set the target [um]", "operator", Some("Point"), Some("set_target")),
    ep("delete", "/target", "Clear the target", "operator", None, Some("clear_target")),
    ep("get", "/waypoints", "The waypoints [um] and whether the path is closed", "viewer", None, None),
    ep("put", "/waypoints", "Replace all waypoints", "operator", Some("Waypoints"), Some("set_waypoints")),
    ep("post", "/waypoints", "Append (or insert before index) one waypoint; 201", "operator", Some("InsertWaypoint"), Some("add_waypoint")),
    ep("delete", "/waypoints", "Clear the waypoints", "operator", None, Some("clear_waypoints")),
    ep("put", "/waypoints/{index}", "Move one waypoint", "operator", Some("Point"), Some("move_waypoint")),
    ep("delete", "/waypoints/{index}", "Remove one waypoint", "operator", None, Some("delete_waypoint")),
    ep("get", "/obstacles", "The virtual obstacles, where they are now", "viewer", None, None),
    ep("put", "/obstacles", "Replace all obstacles", "operator", Some("Obstacles"), Some("set_obstacles")),
    ep("post", "/obstacles", "Add one obstacle; 201", "operator", Some("Obstacle"), Some("add_obstacle")),
    ep("delete", "/obstacles", "Clear the obstacles", "operator", None, Some("clear_obstacles")),
    ep("put", "/obstacles/{index}", "Replace one obstacle", "operator", Some("Obstacle"), Some("move_obstacle")),
    ep("delete", "/obstacles/{index}", "Remove one obstacle", "operator", None, Some("delete_obstacle")),
    ep("post", "/plan", "Run a planner from the bead to the target and return its path (A* also replaces the waypoints)", "operator", Some("Plan"), Some("plan")),
    ep("get", "/costmap", "The A* weight map (Algorithm 1) for the obstacles where they are now: weights row by row from y_min, -1 inside an obstacle", "viewer", None, None),
    ep("get", "/controller", "Controller kind, allocator and every gain", "viewer", None, None),
    ep("put", "/controller", "Change any subset of controller, allocator and gains", "operator", Some("Controller"), Some("set_controller")),
    ep("get", "/mode", "The mode", "viewer", None, None),
    ep("put", "/mode", "Set the mode: idle, hold, follow, potential, combined", "operator", Some("Mode"), Some("set_mode")),
    ep("post", "/hold", "Stop moving: hold the bead where it is now (mode hold; target, waypoints and obstacles stay)", "operator", None, Some("hold")),
    ep("post", "/estop", "Emergency stop: currents to zero now, latched until reset (any operator, lease or not)", "operator", Some("Estop"), Some("estop")),
    ep("post", "/reset", "Clear latched faults (mode idle)", "operator", None, Some("reset")),
    ep("get", "/field", "Field, grad(B^2), force and velocity at a point: ?x_um=&y_um=&currents=I1,I2,I3,I4[&diameter_um=]", "viewer", None, None),
    ep("get", "/calibration", "The camera-to-rig transform in use, and a pending result", "viewer", None, None),
    ep("post", "/calibration/start", "Show the marker plate (the twin switches scenes); coils off", "operator", None, Some("calibration_start")),
    ep("post", "/calibration/clicks", "Submit the clicks on the centre dot and the dot to its right [px]", "operator", Some("Clicks"), Some("calibration_clicks")),
    ep("post", "/calibration/accept", "Accept the result: saved, and used everywhere pixels meet micrometres", "operator", None, Some("calibration_accept")),
    ep("post", "/calibration/cancel", "Leave the calibration without changing it", "operator", None, Some("calibration_cancel")),
    ep("get", "/lease", "Who holds the control lease", "viewer", None, None),
    ep("post", "/lease", "Take the control lease (take_over: true to take it from another operator)", "operator", Some("Lease"), Some("lease_acquire")),
    ep("delete", "/lease", "Release the control lease", "operator", None, Some("lease_release")),
    ep("post", "/lease/heartbeat", "Keep the lease alive (any operator request does too)", "operator", None, None),
    ep("get", "/frame.jpg", "The newest camera frame as JPEG", "viewer", None, None),
    ep("get", "/audit", "The audit log: who did what, when, with what outcome", "operator", None, None),
    ep("post", "/sim/faults", "Twin only: inject camera or coil faults (timeout, disconnected, protocol; null clears)", "operator", Some("SimFaults"), Some("sim_faults")),
    ep("get", "/sim/truth", "Twin only: the simulated beads' true positions", "viewer", None, None),
    ep("get", "/openapi.json", "This document", "viewer", None, None),
    ep("get", "/docs", "The docs page", "viewer", None, None),
];

fn number(description: &str) -> Value {
    json!({"type": "number", "description": description})
}

/// Request body schemas.
pub fn schemas() -> Value {
    let point = json!({"type": "object", "required": ["x_um", "y_um"], "additionalProperties": false,
        "properties": {"x_um": number("rig frame x [um], |x| <= reservoir half width"), "y_um": number("rig frame y [um]")}});
    let pixel = json!({"type": "object", "required": ["x_px", "y_px"], "additionalProperties": false,
        "properties": {"x_px": number("pixel frame x [px], centre of pixel (0,0) is 0.5"), "y_px": number("pixel frame y [px], down")}});
    json!({
        "Point": point,
        "Select": {"type": "object", "required": ["id"], "additionalProperties": false,
            "properties": {"id": {"type": "integer", "minimum": 0}}},
        "Waypoints": {"type": "object", "required": ["waypoints"], "additionalProperties": false, "properties": {
            "waypoints": {"type": "array", "items": {"$ref": "#/components/schemas/Point"}, "description": "at most server.max_waypoints"},
            "closed": {"type": "boolean", "default": false}}},
        "InsertWaypoint": {"type": "object", "required": ["x_um", "y_um"], "additionalProperties": false, "properties": {
            "x_um": number("[um]"), "y_um": number("[um]"), "index": {"type": "integer", "minimum": 0, "description": "insert before; append when absent"}}},
        "Obstacle": {"type": "object", "required": ["x_um", "y_um", "radius_um", "boundary_um"], "additionalProperties": false, "properties": {
            "x_um": number("centre at t = 0 [um]"), "y_um": number("[um]"),
            "radius_um": number("O_r [um], > 0"), "boundary_um": number("O_b, influence ring width [um], >= 0"),
            "motion": {"description": "\"static\" (default), {\"sinusoidal\": {amplitude_x_um, amplitude_y_um, period_s, phase_rad}} or {\"linear\": {vx_um_s, vy_um_s}}"}}},
        "Obstacles": {"type": "object", "required": ["obstacles"], "additionalProperties": false,
            "properties": {"obstacles": {"type": "array", "items": {"$ref": "#/components/schemas/Obstacle"}}}},
        "Plan": {"type": "object", "required": ["planner"], "additionalProperties": false,
            "properties": {"planner": {"enum": ["astar", "potential", "combined"]}}},
        "Controller": {"type": "object", "additionalProperties": false, "description": "any subset; see GET /controller and config/sim.toml [control]", "properties": {
            "controller": {"enum": ["follower", "line", "pi"]},
            "allocator": {"enum": ["optimal", "axis", "thesis-lm"]},
            "pi": {"type": "object"}, "line": {"type": "object"}, "follower": {"type": "object"}}},
        "Mode": {"type": "object", "required": ["mode"], "additionalProperties": false,
            "properties": {"mode": {"enum": ["idle", "hold", "follow", "potential", "combined"]}}},
        "Estop": {"type": "object", "additionalProperties": false, "properties": {"reason": {"type": "string"}}},
        "Clicks": {"type": "object", "required": ["centre_px", "right_px"], "additionalProperties": false,
            "properties": {"centre_px": pixel, "right_px": pixel}},
        "Lease": {"type": "object", "additionalProperties": false, "properties": {"take_over": {"type": "boolean", "default": false}}},
        "SimFaults": {"type": "object", "additionalProperties": false, "properties": {
            "camera": {"enum": ["timeout", "disconnected", "protocol", null]},
            "coils": {"enum": ["timeout", "disconnected", "protocol", null]}}},
        "Error": {"type": "object", "required": ["error", "message"], "properties": {
            "error": {"type": "string", "description": "machine-readable code"},
            "message": {"type": "string"}, "field": {"type": "string", "description": "the offending field"}}},
    })
}

/// The OpenAPI document.
pub fn spec() -> Value {
    let mut paths = Map::new();
    for e in ENDPOINTS {
        let entry = paths
            .entry(format!("/api/v1{}", e.path))
            .or_insert_with(|| json!({}));
        let mut op = json!({
            "summary": e.summary,
            "responses": {
                "200": {"description": "OK", "content": {"application/json": {}}},
                "4XX": {"description": "refused; nothing changed", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}},
            },
            "x-role": e.role,
        });
        if let Some(action) = e.ws_action {
            op["x-websocket-action"] = json!(action);
        }
        if e.role == "operator" {
            op["security"] = json!([{"operator": []}]);
        }
        if e.path.contains("{index}") {
            op["parameters"] = json!([{"name": "index", "in": "path", "required": true, "schema": {"type": "integer", "minimum": 0}}]);
        }
        if let Some(body) = e.body {
            op["requestBody"] = json!({"required": body != "Estop" && body != "Lease",
                "content": {"application/json": {"schema": {"$ref": format!("#/components/schemas/{body}")}}}});
        }
        entry[e.method] = op;
    }
    json!({
        "openapi": "3.1.0",
        "info": {
            "title": "microsteer",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Image-based magnetic steering of microparticles. Units are in every field name; coil order is always +x, -x, +y, -y. Anonymous clients are viewers; operators send Authorization: Bearer <token>. The WebSocket protocol is described at /api/v1/docs.",
        },
        "paths": paths,
        "components": {
            "schemas": schemas(),
            "securitySchemes": {"operator": {"type": "http", "scheme": "bearer"}},
        },
    })
}

pub async fn spec_handler() -> Json<Value> {
    Json(spec())
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

pub async fn docs_handler(State(_state): State<AppState>) -> Html<String> {
    let mut rows = String::new();
    for e in ENDPOINTS {
        rows.push_str(&format!(
            "<tr><td><code>{}</code></td><td><code>/api/v1{}</code></td><td>{}</td><td>{}</td><td>{}</td><td><code>{}</code></td></tr>\n",
            e.method.to_uppercase(),
            escape(e.path),
            escape(e.summary),
            e.role,
            e.body.map_or(String::new(), |b| format!("<a href=\"#schema-{b}\">{b}</a>")),
            e.ws_action.unwrap_or(""),
        ));
    }
    let mut schema_html = String::new();
    if let Value::Object(m) = schemas() {
        for (name, s) in m {
            schema_html.push_str(&format!(
                "<h3 id=\"schema-{name}\">{name}</h3><pre>{}</pre>\n",
                escape(&serde_json::to_string_pretty(&s).unwrap_or_default())
            ));
        }
    }
    Html(format!(
        r#"<!doctype html><html lang="en"><head><meta charset="utf-8"><title>microsteer API</title>
<meta name="color-scheme" content="light dark">
<style>body{{font:14px/1.45 system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}}
table{{border-collapse:collapse;width:100%}}td,th{{border-bottom:1px solid #8884;padding:4px 6px;text-align:left;vertical-align:top}}
pre{{background:#8881;padding:8px;overflow:auto}}</style></head><body>
<h1>microsteer API v1</h1>
<p>The machine-readable spec is <a href="/api/v1/openapi.json">/api/v1/openapi.json</a>. Units are in every field name
(<code>x_um</code>, <code>currents_a</code>); coil order is always <code>[+x, -x, +y, -y]</code>. Errors are
<code>{{"error", "message", "field"}}</code> with a 4xx status, and nothing changes.</p>
<h2>Roles</h2><p>Anonymous clients are <b>viewers</b>: they read everything. <b>Operators</b> send
<code>Authorization: Bearer &lt;token&gt;</code> (printed at start, or <code>--operator-token</code> /
<code>MICROSTEER_OPERATOR_TOKEN</code>) and may name themselves with <code>X-Microsteer-Client</code>. One operator
holds the control lease at a time: a command from an operator takes a free lease; another operator's commands get
<code>409 lease_held</code> until it is released or taken over (<code>POST /api/v1/lease {{"take_over": true}}</code>).
A lease lapses after <code>server.lease_timeout_s</code> without requests or heartbeats; if the rig was driving, that
latches an <code>operator_lost</code> fault. Any operator may emergency-stop, lease or not.</p>
<h2>REST</h2><table><tr><th>method</th><th>path</th><th>what</th><th>role</th><th>body</th><th>WebSocket action</th></tr>
{rows}</table>
<h2>WebSocket <code>/api/v1/ws</code></h2>
<ul>
<li>Subprotocols: <code>microsteer.v1</code>, and <code>bearer.&lt;token&gt;</code> for an operator; the server answers <code>microsteer.v1</code>.</li>
<li>The server speaks first: <code>{{"type":"hello","protocol":1,"session","role","capabilities","rig","calibration","simulated","lease"}}</code>.</li>
<li>Frames: binary <code>[opcode u8 = 1][channel u32 LE = 1][timestamp_ns u64 LE][JPEG]</code>, newest wins.</li>
<li>Telemetry: <code>{{"type":"telemetry", ...}}</code> with the fields of <code>GET /api/v1/status</code>, newest wins; events
<code>{{"type":"event","event":"fault"|"mode_changed"|"track_lost"|"changed"|...}}</code>; <code>{{"type":"heartbeat","time_s","lease"}}</code> every second.</li>
<li>Client to server: <code>{{"type":"heartbeat"}}</code> (at least every few seconds while holding the lease) and commands
<code>{{"type":"command","id":7,"action":"set_target","body":{{"x_um":100,"y_um":0}}}}</code>, answered by
<code>{{"type":"reply","id":7,"ok":true,"result":{{...}}}}</code> or <code>"ok":false,"error":{{...}}</code>. The actions are the
last column above; bodies are the REST bodies (index-addressed actions add <code>"index"</code>; <code>move_obstacle</code> takes
<code>{{"index","obstacle"}}</code>).</li>
</ul>
<h2>Schemas</h2>{schema_html}
</body></html>"#
    ))
}
