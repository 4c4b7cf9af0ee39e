//! The OpenAPI 3.1 document at `/api/v1/openapi.json`, generated from the handlers'
//! `#[utoipa::path]` annotations and the types' `ToSchema` derives, and the docs page at
//! `/api/v1/docs` (Swagger UI from npm's `swagger-ui-dist`, served under `/vendor`: nothing is
//! downloaded at build or run time).
//!
//! The router and the document come from the same annotations ([`super::api_router`] through
//! `utoipa-axum`'s `routes!`); `tests/openapi.rs` checks that the router's routes and the
//! document's operations are the same set, both ways, and that real answers match the schemas.

use std::sync::{Arc, Mutex};

use axum::extract::State;
use axum::http::header;
use axum::response::{Html, IntoResponse};
use serde_json::{json, Value};
use utoipa::openapi::security::{ApiKey, ApiKeyValue, HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{RefOr, Schema};
use utoipa::{Modify, OpenApi, PartialSchema, ToSchema};

use crate::config::{Config, ControlConfig};
use crate::control::gain_spec::{self, ALLOCATORS, CONTROLLERS};
use crate::control::ControllerKind;

/// Where the API lives; the document's paths carry it.
pub const PREFIX: &str = "/api/v1";

const DESCRIPTION: &str = "Image-based magnetic steering of microparticles. Units are in every \
field name (`x_um`, `currents_a`); coil order is always `[+x, -x, +y, -y]`. A refusal is a 4xx \
status with `{\"error\", \"message\", \"field\"}` (schema `ApiError`), and nothing changes.

**Roles.** Anonymous clients are *viewers*: they read everything. *Operators* send \
`Authorization: Bearer <token>` (printed at start, or `--operator-token` / \
`MICROSTEER_OPERATOR_TOKEN`; enter it under **Authorize** to try the commands here) and may name \
themselves with `X-Microsteer-Client`. One operator holds the control lease at a time: a command \
from an operator takes a free lease; another operator's commands get `409 lease_held` until it is \
released or taken over (`POST /api/v1/lease {\"take_over\": true}`); a command without the lease \
id is `401 lease_required`, one with an id that lapsed or was released `409 lease_required`. A \
lease lapses after \
`server.lease_timeout_s` without requests or heartbeats; if the rig was driving, that latches an \
`operator_lost` fault. Any operator may emergency-stop, lease or not. `x-role` on each operation \
says who may call it; `x-websocket-action` names the WebSocket command with the same effect.

**WebSocket** `/api/v1/ws`: subprotocols `microsteer.v1`, and `bearer.<token>` for an operator. \
The server speaks first (`hello`), then sends telemetry (the fields of `GET /api/v1/status`, \
newest wins), events and a heartbeat every second; frames are binary \
`[opcode u8 = 1][channel u32 LE = 1][timestamp_ns u64 LE][JPEG]`. The client sends \
`{\"type\": \"heartbeat\"}` while it holds the lease, and commands \
`{\"type\": \"command\", \"id\": 7, \"action\": \"set_target\", \"body\": {...}}` answered by a \
`reply`. Every message's JSON Schema is at [/api/v1/ws/schema.json](/api/v1/ws/schema.json); \
the schemas `ServerMessage` and `ClientMessage` below are the same.";

/// The document's fixed parts; the paths are added by the router (see [`super::api_router`]).
#[derive(OpenApi)]
#[openapi(
    info(title = "microsteer", description = DESCRIPTION),
    modifiers(&Security),
    components(schemas(super::ws::ServerMessage, super::ws::ClientMessage)),
    tags(
        (name = "status", description = "The whole state at once"),
        (name = "waypoints", description = "The path the bead follows"),
        (name = "controller", description = "Controller, allocator and gains"),
        (name = "safety", description = "Emergency stop and reset"),
        (name = "lease", description = "Who may command"),
        (name = "sim", description = "The digital twin only"),
        (name = "identification", description = "Finding what the model cannot know: the delay and exposure (issue 26)"),
        (name = "runs", description = "Recorded runs (MCAP files and their catalog) and the events scripts wait for"),
        (name = "docs", description = "This document, its page and the WebSocket"),
    )
)]
pub struct ApiDoc;

struct Security;

impl Modify for Security {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "operator",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("The operator token"))
                    .build(),
            ),
        );
        components.add_security_scheme(
            "lease",
            SecurityScheme::ApiKey(ApiKey::Header(ApiKeyValue::with_description(
                "X-Microsteer-Lease",
                "The lease id POST /lease answered (lease_id): with the token on every command and heartbeat but the e-stop",
            ))),
        );
    }
}

/// The controller resource's schema, from the gain tables that `validate` checks
/// ([`crate::control::gain_spec`]): every key optional, so it is also the `PUT /controller`
/// patch.
impl PartialSchema for ControlConfig {
    fn schema() -> RefOr<Schema> {
        let params = |kind: ControllerKind| {
            let mut properties = serde_json::Map::new();
            for g in gain_spec::params_of(kind) {
                let unit = if g.unit.is_empty() {
                    String::new()
                } else {
                    format!(" [{}]", g.unit)
                };
                let mut p = match (g.min, g.max, g.options) {
                    (Some(min), Some(max), _) => {
                        json!({"type": "number", "minimum": min, "maximum": max})
                    }
                    (_, _, Some(options)) => json!({"type": "string", "enum": options}),
                    _ => json!({"type": "boolean"}),
                };
                p["default"] = g.default.clone();
                p["description"] = json!(format!("{}{unit}", g.description));
                properties.insert(g.name.to_string(), p);
            }
            json!({"type": "object", "additionalProperties": false, "properties": properties})
        };
        let defaults = ControlConfig::default();
        let mut properties = serde_json::Map::new();
        properties.insert(
            "controller".into(),
            json!({"type": "string", "enum": CONTROLLERS.map(|c| c.1),
                "default": defaults.controller, "description": "Which controller drives"}),
        );
        properties.insert(
            "allocator".into(),
            json!({"type": "string", "enum": ALLOCATORS.map(|a| a.1),
                "default": defaults.allocator,
                "description": "Which allocator turns the force request into currents"}),
        );
        for (kind, name, label) in CONTROLLERS {
            let mut p = params(kind);
            p["description"] = json!(format!("Settings of the {label}"));
            properties.insert(name.to_string(), p);
        }
        // No `additionalProperties: false` at this level: the GET answer adds `revision` to it
        // (allOf), which that would forbid. A PUT with an unknown key is still refused (400).
        let v = json!({
            "type": "object",
            "description": "Which controller and allocator drive, and every controller's gains \
                (config/sim.toml [control]); ranges and defaults as GET /api/v1/controller/spec; \
                unknown keys are refused",
            "properties": properties,
        });
        // The JSON above is a plain object schema: it always parses.
        RefOr::T(serde_json::from_value(v).unwrap_or_default())
    }
}

impl ToSchema for ControlConfig {}

/// Operations that need the operator token but not the lease id: taking the lease (a free one
/// needs no id), the e-stop (any operator, lease or not), and the catalog's edits (notes, tags,
/// deleting a run command nothing on the rig). Every other operator operation but the reads
/// needs both.
const TOKEN_ONLY: [(&str, &str); 4] = [
    ("post", "/lease"),
    ("post", "/estop"),
    ("patch", "/runs/{id}"),
    ("delete", "/runs/{id}"),
];

/// What any request may be answered before (or beside) its handler, by status: the guard
/// (`api::guard`: Host, Origin and cross-site refusals, the failed-token lockout), the
/// connection caps (`session_caps`), the router's refusal of a path or query parameter that
/// is not of its type, and the body limit. Added to every operation that does not document
/// the status itself (and to its description when it does).
fn edge_refusals(op: &Value) -> Vec<(&'static str, &'static str)> {
    let mut out = vec![
        (
            "403",
            "Refused at the edge: a Host that is not this server's (host_refused), an Origin that may not use it (origin_refused), a cross-site request (Sec-Fetch-Site: cross-site, cross_site), or a wrong operator token (forbidden)",
        ),
        (
            "429",
            "Too many wrong operator tokens from this address (too_many_failed_auth), or too many connections open from it (too_many_connections); Retry-After says when to try again",
        ),
        (
            "503",
            "The server has every connection it takes open (too_many_connections): try again later",
        ),
    ];
    let has_params = op["parameters"]
        .as_array()
        .is_some_and(|p| p.iter().any(|p| p["in"] == "path" || p["in"] == "query"));
    if has_params {
        out.push((
            "400",
            "A path or query parameter is missing or not of its type (bad_request)",
        ));
    }
    if op.get("requestBody").is_some() {
        out.push((
            "413",
            "The body is larger than server.max_body_bytes (too_large)",
        ));
    }
    out
}

/// Add the prefix to every path, `x-role` to every operation (operator where it needs the
/// token), the lease to the security of every command, the edge's refusals to every
/// operation, and the inputs' ranges ([`super::input_spec::constrain`]).
fn finish(doc: utoipa::openapi::OpenApi, spec: &super::input_spec::InputSpec) -> Value {
    let mut v = serde_json::to_value(doc).unwrap_or(Value::Null);
    v["info"]["version"] = json!(env!("CARGO_PKG_VERSION"));
    if let Some(paths) = v.get_mut("paths").and_then(Value::as_object_mut) {
        let taken = std::mem::take(paths);
        for (path, mut item) in taken {
            if let Some(ops) = item.as_object_mut() {
                for (method, op) in ops.iter_mut().filter(|(_, o)| o.is_object()) {
                    let operator = op.get("security").is_some();
                    op["x-role"] = json!(if operator { "operator" } else { "viewer" });
                    // A command needs the lease id beside the token.
                    let token_only =
                        method == "get" || TOKEN_ONLY.contains(&(method.as_str(), path.as_str()));
                    if operator && !token_only {
                        op["security"] = json!([{"operator": [], "lease": []}]);
                    }
                    for (status, why) in edge_refusals(op) {
                        let responses = &mut op["responses"];
                        match responses.get_mut(status) {
                            Some(r) => {
                                let text = r["description"].as_str().unwrap_or("").to_string();
                                r["description"] = json!(format!("{text}; or: {why}"));
                            }
                            None => {
                                responses[status] = json!({
                                    "description": why,
                                    "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ApiError"}}},
                                });
                            }
                        }
                    }
                }
            }
            paths.insert(format!("{PREFIX}{path}"), item);
        }
    }
    super::input_spec::constrain(&mut v, spec);
    v
}

/// The OpenAPI document for the default configuration (`config/sim.toml`'s values).
pub fn document() -> Arc<Value> {
    document_for(&Config::default())
}

/// The OpenAPI document for a server with `config`: the inputs' ranges (the reservoir, the
/// current limit, the list caps) are the ones this configuration checks. Built once per set
/// of ranges.
pub fn document_for(config: &Config) -> Arc<Value> {
    static DOCS: Mutex<Vec<(super::input_spec::InputSpec, Arc<Value>)>> = Mutex::new(Vec::new());
    let spec = super::input_spec::InputSpec::of(config);
    let mut docs = DOCS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, doc)) = docs.iter().find(|(s, _)| *s == spec) {
        return doc.clone();
    }
    let doc = Arc::new(finish(super::api_router().1, &spec));
    docs.push((spec, doc.clone()));
    doc
}

#[utoipa::path(
    get,
    path = "/openapi.json",
    tag = "docs",
    summary = "This document",
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object))
)]
pub async fn spec_handler(State(s): State<super::AppState>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "application/json")],
        document_for(&s.config).to_string(),
    )
}

#[utoipa::path(
    get,
    path = "/docs",
    tag = "docs",
    summary = "The docs page: this document in Swagger UI, where calls can be tried with a token",
    responses((status = 200, description = "HTML", body = String, content_type = "text/html"))
)]
pub async fn docs_handler() -> Html<&'static str> {
    Html(include_str!("../../web/api-docs.html"))
}
