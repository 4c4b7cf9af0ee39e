//! The generated OpenAPI document and WebSocket schema: the router's routes and the document's
//! operations are the same set (both ways), every operation documents its answers with schemas,
//! real REST answers and real WebSocket messages validate against the schemas, the gain spec is
//! the one validation uses, and the preset endpoint gives `control::path::presets`' shapes.

use std::collections::BTreeSet;
use std::time::Duration;

use axum::http::StatusCode;
use futures_util::{SinkExt, StreamExt};
use microsteer::api::api_router;
use microsteer::api::openapi::{document, PREFIX};
use microsteer::control::path::presets;
use nalgebra::Vector2;
use serde_json::{json, Value};

use super::api::{call, start, test_config, Who};

const METHODS: [&str; 8] = [
    "get", "put", "post", "delete", "patch", "options", "trace", "connect",
];

/// (METHOD, path) of every operation in an OpenAPI document's `paths`.
fn operations(doc: &Value) -> BTreeSet<(String, String)> {
    let mut out = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for m in METHODS {
            if item.get(m).is_some() {
                out.insert((m.to_uppercase(), path.clone()));
            }
        }
    }
    out
}

/// (METHOD, path) of every route of an axum router, read from its `Debug` output (axum has no
/// other way to list routes): `routes: {RouteId(n): MethodRouter(MethodRouter { get: ..,
/// head: .., ..})}` and `node: Node { paths: {RouteId(n): "/path"} }`.
fn routes<S>(router: &axum::Router<S>) -> BTreeSet<(String, String)> {
    let text = format!("{router:?}");
    let mut methods_of = std::collections::HashMap::new();
    let mut paths_of = std::collections::HashMap::new();
    let mut rest = text.as_str();
    while let Some(i) = rest.find("RouteId(") {
        rest = &rest[i + "RouteId(".len()..];
        let close = rest.find(')').expect("RouteId(n)");
        let id: usize = rest[..close].parse().expect("a route id");
        let after = rest[close + 1..].trim_start_matches(": ");
        if let Some(body) = after.strip_prefix("MethodRouter(MethodRouter {") {
            let end = body.find("fallback:").expect("a MethodRouter's fields");
            let fields = &body[..end];
            let set: Vec<String> = fields
                .split(", ")
                .filter_map(|f| f.trim().split_once(": "))
                .filter(|(name, value)| *name != "head" && *value != "None")
                .map(|(name, _)| name.to_uppercase())
                .collect();
            // The first listing of an id is the router's own; axum's internal fallback
            // router numbers its routes from 0 again, later in the text.
            methods_of.entry(id).or_insert(set);
        } else if let Some(quoted) = after.strip_prefix('"') {
            paths_of
                .entry(id)
                .or_insert_with(|| quoted[..quoted.find('"').unwrap()].to_string());
        }
    }
    assert!(
        !paths_of.is_empty() && paths_of.len() == methods_of.len(),
        "could not read the routes from the router's Debug output (axum changed it?): {text}"
    );
    let mut out = BTreeSet::new();
    for (id, path) in paths_of {
        for m in &methods_of[&id] {
            out.insert((m.clone(), format!("{PREFIX}{path}")));
        }
    }
    out
}

/// Both directions: what is routed but undocumented, and what is documented but not routed.
fn differences(
    routed: &BTreeSet<(String, String)>,
    documented: &BTreeSet<(String, String)>,
) -> Result<(), String> {
    let undocumented: Vec<_> = routed.difference(documented).collect();
    let unrouted: Vec<_> = documented.difference(routed).collect();
    if undocumented.is_empty() && unrouted.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "routed but not in the document: {undocumented:?}; in the document but not routed: {unrouted:?}"
        ))
    }
}

#[test]
fn the_routes_and_the_documented_operations_are_the_same_set() {
    let (router, _) = api_router();
    let routed = routes(&router);
    let documented = operations(&document());
    assert!(routed.len() > 40, "{routed:?}");
    differences(&routed, &documented).unwrap();

    // The check sees both kinds of drift: a route added beside the annotations...
    let extra = router.route("/extra", axum::routing::get(|| async { "x" }));
    let err = differences(&routes(&extra), &documented).unwrap_err();
    assert!(
        err.contains("/api/v1/extra") && err.starts_with("routed but not in the document: [("),
        "{err}"
    );
    // ...and an operation with no route.
    let mut doc = (*document()).clone();
    doc["paths"]["/api/v1/ghost"] = json!({"delete": {"responses": {}}});
    let err = differences(&routed, &operations(&doc)).unwrap_err();
    assert!(
        err.contains("in the document but not routed: [(\"DELETE\", \"/api/v1/ghost\")]"),
        "{err}"
    );
}

#[test]
fn every_operation_documents_its_answers_and_refusals_with_schemas() {
    let doc = document();
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    for name in [
        "ApiError",
        "Telemetry",
        "ControlConfig",
        "ServerMessage",
        "ClientMessage",
    ] {
        assert!(schemas.contains_key(name), "schema {name}");
    }
    let mut count = 0;
    for (method, path) in operations(&doc) {
        count += 1;
        let op = &doc["paths"][&path][method.to_lowercase()];
        let what = format!("{method} {path}");
        let responses = op["responses"]
            .as_object()
            .unwrap_or_else(|| panic!("{what}"));
        assert!(!responses.is_empty(), "{what} has responses");
        for (status, r) in responses {
            let content = r["content"]
                .as_object()
                .unwrap_or_else(|| panic!("{what} {status} has content"));
            for (media, c) in content {
                assert!(
                    c["schema"].is_object(),
                    "{what} {status} {media} has a schema"
                );
            }
            if status.starts_with('4') {
                assert_eq!(
                    content["application/json"]["schema"]["$ref"], "#/components/schemas/ApiError",
                    "{what} {status} is an ApiError"
                );
            }
        }
        let success: Vec<&String> = responses
            .keys()
            .filter(|s| s.starts_with('2') || *s == "101")
            .collect();
        assert_eq!(success.len(), 1, "{what}: one success status");
        let role = op["x-role"].as_str().unwrap();
        if role == "operator" {
            for s in ["401", "403"] {
                assert!(responses.contains_key(s), "{what} documents {s}");
            }
            if op["requestBody"].is_object() {
                assert!(
                    op["requestBody"]["content"]["application/json"]["schema"].is_object(),
                    "{what} body schema"
                );
            }
        }
    }
    assert!(count > 40);
    // The additions answer 201, everything else keeps its status.
    for path in ["/api/v1/waypoints", "/api/v1/obstacles"] {
        assert!(
            doc["paths"][path]["post"]["responses"]["201"].is_object(),
            "{path}"
        );
    }
    assert_eq!(
        doc["paths"]["/api/v1/target"]["put"]["x-websocket-action"],
        "set_target"
    );
    assert_eq!(
        doc["components"]["securitySchemes"]["operator"]["scheme"],
        "bearer"
    );
    // A command carries the lease id beside the token (the document said the token alone).
    let lease = &doc["components"]["securitySchemes"]["lease"];
    assert_eq!(lease["in"], "header");
    assert_eq!(lease["name"], "X-Microsteer-Lease");
    let both = json!([{"operator": [], "lease": []}]);
    assert_eq!(doc["paths"]["/api/v1/target"]["put"]["security"], both);
    assert_eq!(doc["paths"]["/api/v1/go"]["post"]["security"], both);
    for (path, method) in [("/api/v1/estop", "post"), ("/api/v1/lease", "post")] {
        assert_eq!(
            doc["paths"][path][method]["security"],
            json!([{"operator": []}]),
            "{method} {path} needs the token alone"
        );
    }
}

/// A validator for `schema`, whose `$ref`s point into `root` (`#/components/...` or `#/$defs/...`).
fn validator(root: &Value, schema: &Value) -> jsonschema::Validator {
    let mut whole = root.clone();
    whole["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    whole["allOf"] = json!([schema]);
    jsonschema::validator_for(&whole).unwrap_or_else(|e| panic!("schema {schema}: {e}"))
}

fn check_answer(method: &str, path: &str, status: StatusCode, body: &Value) {
    let doc = document();
    let template = path
        .split('?')
        .next()
        .unwrap()
        .replace("/0", "/{index}")
        .replace("/1", "/{index}");
    let op = &doc["paths"][&template][method.to_lowercase()];
    assert!(op.is_object(), "{method} {template} is documented");
    let r = &op["responses"][status.as_str()];
    assert!(
        r.is_object(),
        "{method} {path} answered {status}, which is not documented: {body}"
    );
    let schema = &r["content"]["application/json"]["schema"];
    let v = validator(&json!({"components": doc["components"]}), schema);
    let errors: Vec<String> = v
        .iter_errors(body)
        .map(|e| format!("{e} at {}", e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{method} {path} {status} does not match its schema: {errors:?}\n{body}"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn real_answers_match_the_documented_schemas() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    let cases: Vec<(&str, &str, Option<Value>, bool)> = vec![
        ("GET", "/api/v1/status", None, false),
        ("GET", "/api/v1/particles", None, false),
        ("GET", "/api/v1/target", None, false),
        (
            "PUT",
            "/api/v1/target",
            Some(json!({"x_um": 100, "y_um": 50})),
            true,
        ),
        ("GET", "/api/v1/target", None, false),
        (
            "PUT",
            "/api/v1/waypoints",
            Some(
                json!({"waypoints": [{"x_um": 0, "y_um": 0}, {"x_um": 100, "y_um": 0}], "closed": false}),
            ),
            true,
        ),
        (
            "POST",
            "/api/v1/waypoints",
            Some(json!({"x_um": 50, "y_um": 50})),
            true,
        ),
        (
            "PUT",
            "/api/v1/waypoints/0",
            Some(json!({"x_um": 10, "y_um": 0})),
            true,
        ),
        ("DELETE", "/api/v1/waypoints/1", None, true),
        ("GET", "/api/v1/waypoints", None, false),
        (
            "POST",
            "/api/v1/waypoints/preset",
            Some(json!({"name": "circle", "size_um": 200})),
            true,
        ),
        (
            "POST",
            "/api/v1/obstacles",
            Some(json!({"x_um": 200, "y_um": 200, "radius_um": 30, "boundary_um": 20})),
            true,
        ),
        (
            "PUT",
            "/api/v1/obstacles/0",
            Some(
                json!({"x_um": 210, "y_um": 200, "radius_um": 30, "boundary_um": 20, "motion": {"linear": {"vx_um_s": 1, "vy_um_s": 0}}}),
            ),
            true,
        ),
        ("GET", "/api/v1/obstacles", None, false),
        ("GET", "/api/v1/costmap", None, false),
        (
            "POST",
            "/api/v1/plan",
            Some(json!({"planner": "potential"})),
            true,
        ),
        ("DELETE", "/api/v1/obstacles/0", None, true),
        ("GET", "/api/v1/controller", None, false),
        ("GET", "/api/v1/controller/spec", None, false),
        (
            "PUT",
            "/api/v1/controller",
            Some(json!({"follower": {"hold_gain_per_s": 12}})),
            true,
        ),
        (
            "PUT",
            "/api/v1/controller",
            Some(json!({"pi": {"kp_per_s": 1e9}})),
            true,
        ),
        ("GET", "/api/v1/mode", None, false),
        ("PUT", "/api/v1/mode", Some(json!({"mode": "hold"})), true),
        ("POST", "/api/v1/hold", None, true),
        (
            "PUT",
            "/api/v1/jog",
            Some(json!({"vx_um_s": 20, "vy_um_s": 0})),
            true,
        ),
        (
            "PUT",
            "/api/v1/jog",
            Some(json!({"vx_um_s": 1e4, "vy_um_s": 0})),
            true,
        ),
        ("PUT", "/api/v1/mode", Some(json!({"mode": "launch"})), true),
        (
            "GET",
            "/api/v1/field?x_um=0&y_um=0&currents=1,0,0,0",
            None,
            false,
        ),
        (
            "GET",
            "/api/v1/field?x_um=0&y_um=0&currents=99,0,0,0",
            None,
            false,
        ),
        ("GET", "/api/v1/authority?x_um=-900&y_um=-600", None, false),
        ("GET", "/api/v1/authority?x_um=9000&y_um=0", None, false),
        ("GET", "/api/v1/calibration", None, false),
        ("GET", "/api/v1/lease", None, false),
        ("POST", "/api/v1/lease/heartbeat", None, true),
        ("GET", "/api/v1/audit", None, true),
        ("GET", "/api/v1/sim/truth", None, false),
        (
            "POST",
            "/api/v1/estop",
            Some(json!({"reason": "schema test"})),
            true,
        ),
        ("PUT", "/api/v1/target", Some(json!({"x_um": 1})), true),
        ("POST", "/api/v1/reset", None, true),
        ("POST", "/api/v1/calibration/start", None, true),
        ("POST", "/api/v1/calibration/cancel", None, true),
        ("POST", "/api/v1/calibration/accept", None, true),
        (
            "POST",
            "/api/v1/sim/faults",
            Some(json!({"camera": null})),
            true,
        ),
        ("DELETE", "/api/v1/target", None, true),
        ("DELETE", "/api/v1/waypoints", None, true),
        ("DELETE", "/api/v1/obstacles", None, true),
        ("DELETE", "/api/v1/lease", None, true),
        ("POST", "/api/v1/lease", None, true),
        (
            "PUT",
            "/api/v1/target",
            Some(json!({"x_um": 1, "y_um": 1})),
            false,
        ),
        (
            "PUT",
            "/api/v1/target",
            Some(json!({"x_um": 1, "y_um": 1})),
            true,
        ),
    ];
    let mut seen = BTreeSet::new();
    for (method, path, body, as_operator) in cases {
        let who = if as_operator { op() } else { Who::Viewer };
        let (status, answer) = call(&s, method, path, who, body).await;
        check_answer(method, path, status, &answer);
        seen.insert(status.as_u16());
    }
    // A wrong token, an unknown index, another operator holding the lease.
    let (status, answer) = call(&s, "GET", "/api/v1/status", Who::WrongToken, None).await;
    check_answer("GET", "/api/v1/status", status, &answer);
    let (status, answer) = call(&s, "DELETE", "/api/v1/waypoints/1", op(), None).await;
    check_answer("DELETE", "/api/v1/waypoints/1", status, &answer);
    let (status, answer) = call(&s, "DELETE", "/api/v1/target", Who::Operator("bob"), None).await;
    check_answer("DELETE", "/api/v1/target", status, &answer);
    seen.insert(status.as_u16());
    assert!(
        seen.is_superset(&BTreeSet::from([200, 201, 400, 401, 409, 422])),
        "{seen:?}"
    );
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn the_preset_endpoint_sets_the_rust_presets_in_view() {
    let s = start(test_config()).await;
    let op = || Who::Operator("alice");
    // Shapes and order as control::path::presets, around the given centre.
    for (name, want) in [
        ("square", presets::square(Vector2::new(100.0, -50.0), 300.0)),
        (
            "circle",
            presets::circle(Vector2::new(100.0, -50.0), 150.0, 24),
        ),
        (
            "figure-eight",
            presets::figure_eight(Vector2::new(100.0, -50.0), 300.0, 300.0, 32),
        ),
    ] {
        let (status, r) = call(
            &s,
            "POST",
            "/api/v1/waypoints/preset",
            op(),
            Some(json!({"name": name, "size_um": 300, "centre_um": [100, -50]})),
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{name}: {r}");
        let centre = r["centre_um"].as_array().expect("centre_um");
        let (cx, cy) = (centre[0].as_f64().unwrap(), centre[1].as_f64().unwrap());
        assert!(
            (cx - 100.0).abs() < 1e-6 && (cy + 50.0).abs() < 1e-6,
            "{name} fits in view, so it stays where it was asked: {r}"
        );
        let t = s.handle.telemetry();
        let got: Vec<[f64; 2]> = t.waypoints_um.clone();
        let want: Vec<[f64; 2]> = want.waypoints_um.iter().map(|p| [p.x, p.y]).collect();
        assert_eq!(got.len(), want.len(), "{name}");
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g[0] - w[0]).abs() < 1e-9 && (g[1] - w[1]).abs() < 1e-9,
                "{name}: {g:?} {w:?}"
            );
        }
        assert!(t.waypoints_closed);
        assert_eq!(r["count"], want.len());
    }
    // Beyond the edge of the view (inside the reservoir), the shape moves inside it (40 px
    // margin); a centre outside the reservoir is refused, as the document says.
    let (status, r) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        op(),
        Some(json!({"name": "square", "size_um": 400, "centre_um": [100000, 0]})),
    )
    .await;
    assert_eq!(
        (status, r["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("centre_um")),
        "{r}"
    );
    let (status, r) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        op(),
        Some(json!({"name": "square", "size_um": 400, "centre_um": [4500, 0]})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{r}");
    let t = s.handle.telemetry();
    let (w, h) = (
        s.state.config.camera.width_px as f64,
        s.state.config.camera.height_px as f64,
    );
    for p in &t.waypoints_um {
        let q = t.calibration.transform.rig_to_px(Vector2::new(p[0], p[1]));
        assert!(
            q.x >= 40.0 - 1e-6
                && q.x <= w - 40.0 + 1e-6
                && q.y >= 40.0 - 1e-6
                && q.y <= h - 40.0 + 1e-6,
            "{q:?} in view"
        );
    }
    // Refusals: unknown shape, bad size, viewers.
    for (body, status_want, field) in [
        (
            json!({"name": "hexagon", "size_um": 100}),
            StatusCode::BAD_REQUEST,
            "name",
        ),
        (
            json!({"name": "circle", "size_um": -1}),
            StatusCode::UNPROCESSABLE_ENTITY,
            "size_um",
        ),
        (
            json!({"name": "circle", "size_um": 100, "centre_um": [1, 2], "spin": 1}),
            StatusCode::BAD_REQUEST,
            "spin",
        ),
    ] {
        let (status, r) = call(
            &s,
            "POST",
            "/api/v1/waypoints/preset",
            op(),
            Some(body.clone()),
        )
        .await;
        assert_eq!(
            (status, r["field"].as_str()),
            (status_want, Some(field)),
            "{body}: {r}"
        );
    }
    let (status, _) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        Who::Viewer,
        Some(json!({"name": "circle", "size_um": 100})),
    )
    .await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn the_gain_spec_is_what_validation_checks() {
    let s = start(test_config()).await;
    let (status, spec) = call(&s, "GET", "/api/v1/controller/spec", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::OK);
    let (_, current) = call(&s, "GET", "/api/v1/controller", Who::Viewer, None).await;
    for c in spec["controllers"].as_array().unwrap() {
        let name = c["name"].as_str().unwrap();
        let params = c["params"].as_array().unwrap();
        // Every key of the controller resource is in the spec, and nothing else.
        let mut keys: Vec<&str> = current[name]
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        let mut names: Vec<&str> = params.iter().map(|p| p["name"].as_str().unwrap()).collect();
        keys.sort_unstable();
        names.sort_unstable();
        assert_eq!(keys, names, "{name}");
        for p in params.iter().filter(|p| p["kind"] == "number") {
            let key = p["name"].as_str().unwrap();
            let (min, max) = (p["min"].as_f64().unwrap(), p["max"].as_f64().unwrap());
            // The ends pass, just beyond them is refused, naming the key.
            for (v, ok) in [
                (min, true),
                (max, true),
                (max + max.abs() * 0.01 + 1e-3, false),
                (min - min.abs() * 0.01 - 1e-3, false),
            ] {
                let mut c = microsteer::config::Config::default();
                let mut gains = serde_json::to_value(&c.control).unwrap();
                gains[name][key] = json!(v);
                c.control = serde_json::from_value(gains).unwrap();
                let r = c.control.validate();
                assert_eq!(r.is_ok(), ok, "{name}.{key} = {v}: {r:?}");
                if let Err(e) = r {
                    assert_eq!(e.key, format!("{name}.{key}"));
                }
            }
        }
    }
    // The OpenAPI schema of the controller carries the same ranges.
    let doc = document();
    let kp = &doc["components"]["schemas"]["ControlConfig"]["properties"]["pi"]["properties"]
        ["kp_per_s"];
    assert_eq!(
        (kp["minimum"].as_f64(), kp["maximum"].as_f64()),
        (Some(0.0), Some(1e4))
    );
    s.handle.shutdown().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn websocket_messages_match_their_schema() {
    let s = start(test_config()).await;
    let addr = crate::api::listen(&s).await;

    // The schema is served, and every message type is in it.
    let (status, schema) = call(&s, "GET", "/api/v1/ws/schema.json", Who::Viewer, None).await;
    assert_eq!(status, StatusCode::OK);
    let text = schema.to_string();
    for t in [
        "hello",
        "telemetry",
        "event",
        "heartbeat",
        "reply",
        "command",
    ] {
        assert!(
            text.contains(&format!("\"{t}\"")),
            "message type {t} in the schema"
        );
    }
    let server_msg = validator(&schema, &json!({"$ref": "#/$defs/ServerMessage"}));
    let client_msg = validator(&schema, &json!({"$ref": "#/$defs/ClientMessage"}));
    for m in [
        json!({"type": "heartbeat"}),
        json!({"type": "command", "id": 7, "action": "set_target", "body": {"x_um": 1, "y_um": 2}}),
        json!({"type": "command", "id": "a", "action": "reset"}),
        json!({"type": "command", "id": 8, "action": "waypoint_preset", "body": {"name": "square", "size_um": 100}}),
        json!({"type": "command", "id": 9, "action": "jog", "body": {"vx_um_s": 10, "vy_um_s": -5}}),
    ] {
        assert!(client_msg.is_valid(&m), "{m}");
    }
    for m in [
        json!({"type": "command", "id": 7, "action": "launch"}),
        json!({"type": "shout"}),
        json!({"type": "command", "id": 9, "action": "jog", "body": {"vx_um_s": 10}}),
    ] {
        assert!(!client_msg.is_valid(&m), "{m} is refused");
    }

    use tokio_tungstenite::tungstenite::Message;
    let mut ws = crate::api::open_ws(addr, true).await;
    // Short telemetry (changes only) is checked as well as whole.
    ws.send(Message::Text(
        json!({"type": "subscribe", "telemetry": {"changes_only": true}})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    ws.send(Message::Text(
        json!({"type": "command", "id": 1, "action": "set_target", "body": {"x_um": 50, "y_um": 0}}).to_string().into(),
    ))
    .await
    .unwrap();
    ws.send(Message::Text(
        json!({"type": "command", "id": 2, "action": "set_mode", "body": {"mode": "launch"}})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    let mut types = BTreeSet::new();
    let mut short_telemetry = 0;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while (types.len() < 6 || short_telemetry == 0) && tokio::time::Instant::now() < deadline {
        let Ok(Some(Ok(msg))) = tokio::time::timeout(Duration::from_secs(2), ws.next()).await
        else {
            continue;
        };
        if let Message::Text(t) = msg {
            let v: Value = serde_json::from_str(&t).unwrap();
            let errors: Vec<String> = server_msg
                .iter_errors(&v)
                .map(|e| format!("{e} at {}", e.instance_path()))
                .collect();
            assert!(
                errors.is_empty(),
                "{} message does not match: {errors:?}\n{v}",
                v["type"]
            );
            short_telemetry += v.get("unchanged").is_some() as usize;
            types.insert(v["type"].as_str().unwrap().to_string());
        }
    }
    assert_eq!(
        types,
        BTreeSet::from(
            [
                "event",
                "heartbeat",
                "hello",
                "reply",
                "subscribed",
                "telemetry"
            ]
            .map(String::from)
        )
    );
    assert!(short_telemetry > 0, "a short telemetry message was checked");
    s.handle.shutdown().await;
}

/// One request through the router with exactly these headers (no lease taken on the side).
async fn raw(
    s: &super::api::Server,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> (StatusCode, Value) {
    use tower::ServiceExt;
    let mut req = axum::http::Request::builder().method(method).uri(path);
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let req = req.body(axum::body::Body::from(body.to_string())).unwrap();
    let res = microsteer::api::app(s.state.clone())
        .oneshot(req)
        .await
        .unwrap();
    let status = res.status();
    let bytes = axum::body::to_bytes(res.into_body(), 16 << 20)
        .await
        .unwrap();
    (
        status,
        serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    )
}

const BEARER: &str = "Bearer test-operator-token";

#[test]
fn every_input_range_is_stated_in_the_document() {
    use microsteer::api::input_spec::{missing, InputSpec};
    use microsteer::config::Config;
    let doc = document();
    let spec = InputSpec::of(&Config::default());
    assert_eq!(missing(&doc, &spec), Vec::<String>::new());
    let schemas = &doc["components"]["schemas"];
    let x = &schemas["PointBody"]["properties"]["x_um"];
    assert_eq!(
        (x["minimum"].as_f64(), x["maximum"].as_f64()),
        (Some(-5000.0), Some(5000.0))
    );
    assert_eq!(
        schemas["Obstacle"]["properties"]["radius_um"]["exclusiveMinimum"],
        json!(0.0)
    );
    assert_eq!(
        schemas["WaypointsBody"]["properties"]["waypoints"]["maxItems"],
        json!(500)
    );
    let camera = &schemas["SimFaultsBody"]["properties"]["camera"]["oneOf"][1]["enum"];
    assert!(
        !camera.as_array().unwrap().contains(&json!("panic")),
        "{camera}"
    );
    // Every command needs the lease but the e-stop, taking the lease, and the catalog's edits.
    let security = |path: &str, method: &str| doc["paths"][path][method]["security"].clone();
    let both = json!([{"operator": [], "lease": []}]);
    assert_eq!(security("/api/v1/target", "put"), both);
    assert_eq!(security("/api/v1/lease", "delete"), both);
    assert_eq!(security("/api/v1/lease/heartbeat", "post"), both);
    for (path, method) in [
        ("/api/v1/estop", "post"),
        ("/api/v1/lease", "post"),
        ("/api/v1/runs/{id}", "patch"),
        ("/api/v1/runs/{id}", "delete"),
    ] {
        assert_eq!(
            security(path, method),
            json!([{"operator": []}]),
            "{method} {path}"
        );
    }
    // What the edge may answer is on every operation.
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            for status in ["403", "429", "503"] {
                assert!(
                    op["responses"].get(status).is_some(),
                    "{method} {path} {status}"
                );
            }
            let params = op["parameters"].as_array().map_or(0, Vec::len);
            if params > 0 {
                assert!(op["responses"].get("400").is_some(), "{method} {path} 400");
            }
        }
    }
    // The e-stop admits any body.
    let estop = &doc["paths"]["/api/v1/estop"]["post"]["requestBody"];
    assert_eq!(estop["content"]["*/*"]["schema"], json!({}));
    assert_eq!(estop["content"]["application/json"]["schema"], json!({}));
}

/// The document a server serves states its own configuration's ranges, and the server refuses
/// exactly past them: the bound is accepted, a step beyond refused with 422 naming the field.
#[tokio::test(flavor = "multi_thread")]
async fn the_served_ranges_are_the_ones_the_server_checks() {
    let mut config = test_config();
    config.rig.reservoir_width_um = 8000.0;
    config.coils.max_current_a = 1.5;
    config.server.max_event_wait_s = 0.05;
    let s = start(config).await;
    let (status, doc) = raw(&s, "GET", "/api/v1/openapi.json", &[], "").await;
    assert_eq!(status, StatusCode::OK);
    let x = &doc["components"]["schemas"]["PointBody"]["properties"]["x_um"];
    assert_eq!(x["maximum"].as_f64(), Some(4000.0));
    let params = |path: &str| doc["paths"][path]["get"]["parameters"].clone();
    let named = |path: &str, name: &str| {
        params(path)
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .cloned()
            .unwrap()
    };
    let currents = named("/api/v1/field", "currents");
    assert_eq!(currents["schema"]["items"]["maximum"].as_f64(), Some(1.5));
    assert_eq!(
        (currents["style"].as_str(), currents["explode"].as_bool()),
        (Some("form"), Some(false))
    );
    assert_eq!(
        named("/api/v1/events", "wait_s")["schema"]["maximum"].as_f64(),
        Some(0.05)
    );

    let (status, lease) = raw(
        &s,
        "POST",
        "/api/v1/lease",
        &[("authorization", BEARER)],
        "",
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let id = lease["lease_id"].as_str().unwrap().to_string();
    let op = [
        ("authorization", BEARER),
        ("x-microsteer-lease", id.as_str()),
        ("content-type", "application/json"),
    ];
    let target = |x: f64| json!({"x_um": x, "y_um": -4000.0}).to_string();
    assert_eq!(
        raw(&s, "PUT", "/api/v1/target", &op, &target(4000.0))
            .await
            .0,
        StatusCode::OK
    );
    let (status, refused) = raw(&s, "PUT", "/api/v1/target", &op, &target(4000.5)).await;
    assert_eq!(
        (status, refused["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("target"))
    );
    let obstacle =
        |r: f64| json!({"x_um": 0, "y_um": 0, "radius_um": r, "boundary_um": 0}).to_string();
    assert_eq!(
        raw(&s, "POST", "/api/v1/obstacles", &op, &obstacle(8000.0))
            .await
            .0,
        StatusCode::CREATED
    );
    assert_eq!(
        raw(&s, "POST", "/api/v1/obstacles", &op, &obstacle(8000.5))
            .await
            .0,
        StatusCode::UNPROCESSABLE_ENTITY
    );
    let field = |i: &str| format!("/api/v1/field?x_um=4000&y_um=0&currents={i},0,0,-1.5");
    assert_eq!(
        raw(&s, "GET", &field("1.5"), &[], "").await.0,
        StatusCode::OK
    );
    let (status, refused) = raw(&s, "GET", &field("1.51"), &[], "").await;
    assert_eq!(
        (status, refused["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("currents"))
    );
    let (status, _) = raw(
        &s,
        "GET",
        "/api/v1/events?wait_s=0.05&after=999999",
        &[],
        "",
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let (status, refused) = raw(&s, "GET", "/api/v1/events?wait_s=0.06", &[], "").await;
    assert_eq!(
        (status, refused["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("wait_s"))
    );
    s.handle.shutdown().await;
}

/// What the fuzzer found the server refusing although the document allowed it, or accepting
/// although the document forbade it.
#[tokio::test(flavor = "multi_thread")]
async fn bodies_are_read_as_the_document_states_them() {
    let s = start(test_config()).await;
    // A JSON null body is no body: it takes the lease (the schema allows null).
    let (status, lease) = raw(
        &s,
        "POST",
        "/api/v1/lease",
        &[
            ("authorization", BEARER),
            ("content-type", "application/json"),
        ],
        "null",
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{lease}");
    let id = lease["lease_id"].as_str().unwrap().to_string();
    let op = [
        ("authorization", BEARER),
        ("x-microsteer-lease", id.as_str()),
        ("content-type", "application/json"),
    ];
    // 1.0 is the integer 1 (JSON Schema's integer, and JSON's one kind of number).
    let (status, body) = raw(
        &s,
        "POST",
        "/api/v1/waypoints",
        &op,
        r#"{"x_um": 0, "y_um": 0, "index": 0.0}"#,
    )
    .await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
    // A body is an object, not the struct's fields by position.
    let (status, body) = raw(&s, "POST", "/api/v1/sim/faults", &op, "[null, null]").await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    // The e-stop takes any body, of any type.
    for (kind, body) in [
        ("application/json", r#"{"reason": {}}"#),
        ("text/plain", "stop!"),
        ("application/octet-stream", "\u{1}\u{2}"),
    ] {
        let (status, answer) = raw(
            &s,
            "POST",
            "/api/v1/estop",
            &[("authorization", BEARER), ("content-type", kind)],
            body,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{kind}: {answer}");
    }
    // A frame number is digits, with or without .jpg: nothing else (no sign).
    let (status, body) = raw(&s, "GET", "/api/v1/runs/1/frames/+0.jpg", &[], "").await;
    assert_eq!(
        (status, body["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("n"))
    );
    s.handle.shutdown().await;
}

/// The lease id is a credential: a command without it is 401 `lease_required` (as one without
/// the token is 401), one with an id that is not the lease held now is 409.
#[tokio::test(flavor = "multi_thread")]
async fn a_missing_lease_id_is_a_missing_credential() {
    let s = start(test_config()).await;
    let token = [
        ("authorization", BEARER),
        ("content-type", "application/json"),
    ];
    let target = r#"{"x_um": 0, "y_um": 0}"#;
    for (method, path, body) in [
        ("PUT", "/api/v1/target", target),
        ("POST", "/api/v1/lease/heartbeat", ""),
        ("DELETE", "/api/v1/lease", ""),
    ] {
        let (status, answer) = raw(&s, method, path, &token, body).await;
        assert_eq!(
            (status, answer["error"].as_str()),
            (StatusCode::UNAUTHORIZED, Some("lease_required")),
            "{method} {path}: {answer}"
        );
    }
    let (_, lease) = raw(&s, "POST", "/api/v1/lease", &token, "").await;
    let id = lease["lease_id"].as_str().unwrap().to_string();
    let op = [token[0], token[1], ("x-microsteer-lease", id.as_str())];
    assert_eq!(
        raw(&s, "PUT", "/api/v1/target", &op, target).await.0,
        StatusCode::OK
    );
    assert_eq!(
        raw(&s, "DELETE", "/api/v1/lease", &op, "").await.0,
        StatusCode::OK
    );
    let (status, answer) = raw(&s, "PUT", "/api/v1/target", &op, target).await;
    assert_eq!(
        (status, answer["error"].as_str()),
        (StatusCode::CONFLICT, Some("lease_required")),
        "a released id: {answer}"
    );
    s.handle.shutdown().await;
}

/// A preset within its documented ranges that, moved into the camera's view, would leave the
/// reservoir: that depends on where the view is (the calibration), not on the values, so it is
/// a 409 `does_not_fit`, and nothing changes. Here the view (1024 px x 2.34 um/px, +-1198 um)
/// is wider than a 2000 um reservoir: a 400 um square centred at x = 900 um stays where it is
/// (inside the view) and reaches x = 1100 um.
#[tokio::test(flavor = "multi_thread")]
async fn a_preset_that_cannot_fit_is_a_conflict() {
    let mut config = test_config();
    config.rig.reservoir_width_um = 2000.0;
    config.sim.start_x_um = 0.0;
    config.sim.start_y_um = 0.0;
    config.sim.extra_particles = 0;
    let s = start(config).await;
    let op = || Who::Operator("alice");
    let before = s.handle.telemetry().revisions.waypoints;
    let (status, r) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        op(),
        Some(json!({"name": "square", "size_um": 400, "centre_um": [900, 0]})),
    )
    .await;
    assert_eq!(
        (status, r["error"].as_str()),
        (StatusCode::CONFLICT, Some("does_not_fit")),
        "{r}"
    );
    assert_eq!(s.handle.telemetry().revisions.waypoints, before);
    let (status, r) = call(
        &s,
        "POST",
        "/api/v1/waypoints/preset",
        op(),
        Some(json!({"name": "square", "size_um": 400, "centre_um": [700, 0]})),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{r}");
    s.handle.shutdown().await;
}

/// What the long fuzz run (`make fuzz-api`) found: a lease body that is a JSON array was read
/// as the struct's fields by position (accepted although the schema says object or null); a
/// u64 query parameter documented as `format: int64` refused nothing past 2^63 - 1 (the format
/// is now the one that holds the range, or none); one more obstacle on a full list is a
/// conflict with the list (409), a whole list too long the invalid value (422).
#[tokio::test(flavor = "multi_thread")]
async fn what_the_long_fuzz_run_found() {
    let mut config = test_config();
    config.planning.max_obstacles = 2;
    config.server.max_event_wait_s = 0.05;
    let s = start(config).await;
    let token = [
        ("authorization", BEARER),
        ("content-type", "application/json"),
    ];
    let (status, answer) = raw(&s, "POST", "/api/v1/lease", &token, "[]").await;
    assert_eq!(
        (status, answer["error"].as_str()),
        (StatusCode::BAD_REQUEST, Some("bad_request")),
        "{answer}"
    );
    let (status, answer) = raw(&s, "POST", "/api/v1/lease", &token, "[true]").await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{answer}");

    let (_, doc) = raw(&s, "GET", "/api/v1/openapi.json", &[], "").await;
    let param = |path: &str, name: &str| {
        doc["paths"][path]["get"]["parameters"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap()["schema"]
            .clone()
    };
    let after = param("/api/v1/events", "after");
    assert_eq!(after.get("format"), None, "{after}");
    assert_eq!(after["maximum"], json!(u64::MAX), "{after}");
    let limit = param("/api/v1/runs", "limit");
    assert_eq!(limit["format"], "int64", "{limit}");
    assert_eq!(limit["maximum"], json!(u32::MAX), "{limit}");
    let (status, answer) = raw(
        &s,
        "GET",
        "/api/v1/events?wait_s=0&after=9223372036854775808",
        &[],
        "",
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{answer}");

    let (_, lease) = raw(&s, "POST", "/api/v1/lease", &token, "").await;
    let id = lease["lease_id"].as_str().unwrap().to_string();
    let op = [token[0], token[1], ("x-microsteer-lease", id.as_str())];
    let obstacle = |x: f64| json!({"x_um": x, "y_um": 0, "radius_um": 10, "boundary_um": 0});
    for x in [0.0, 100.0] {
        let (status, answer) = raw(
            &s,
            "POST",
            "/api/v1/obstacles",
            &op,
            &obstacle(x).to_string(),
        )
        .await;
        assert_eq!(status, StatusCode::CREATED, "{answer}");
    }
    let before = s.handle.telemetry().revisions.obstacles;
    let (status, answer) = raw(
        &s,
        "POST",
        "/api/v1/obstacles",
        &op,
        &obstacle(200.0).to_string(),
    )
    .await;
    assert_eq!(
        (status, answer["error"].as_str()),
        (StatusCode::CONFLICT, Some("conflict")),
        "{answer}"
    );
    let three = json!({"obstacles": [obstacle(0.0), obstacle(100.0), obstacle(200.0)]});
    let (status, answer) = raw(&s, "PUT", "/api/v1/obstacles", &op, &three.to_string()).await;
    assert_eq!(
        (status, answer["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("obstacles")),
        "{answer}"
    );
    assert_eq!(s.handle.telemetry().revisions.obstacles, before);
    assert_eq!(
        doc["components"]["schemas"]["ObstaclesBody"]["properties"]["obstacles"]["maxItems"],
        json!(2)
    );
    s.handle.shutdown().await;
}
