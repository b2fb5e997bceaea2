//! The request schemas of the OpenAPI document with their limits, and the truthful types the
//! derive cannot state: the live parameters and the desired density from the one range table
//! (`config::params`: minimum or exclusive minimum, maximum, enum, item counts), the
//! annotation, scenario, trial, calibration and sweep bodies with the limits their handlers
//! check, the parameters' path and query patterns, and `ParamValue.value` (a number, a
//! string or null). Each limit stated here is one the server refuses with 4xx, and the server
//! refuses nothing the schema allows except for what the descriptions name (the running
//! trial's grid, cross-field speeds, what a scenario's TOML holds).

use serde_json::{json, Value};

use crate::config::params::{table, widest_range, Range, MAX_MODES, MAX_SEGMENTS, MODE_SPEED_MAX};

/// A trial id, scenario name, sweep id or file name (`handle::safe_name`).
pub(crate) const SAFE_NAME: &str = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$";
/// An uploaded scenario's name.
pub(crate) const UPLOAD_NAME: &str = "^[A-Za-z0-9_-]{1,64}$";
/// A `KEY=VALUE` override (the key dotted, the value read as TOML).
pub(crate) const OVERRIDE: &str = "^[A-Za-z0-9_.]+=.*$";
/// A printable tag (no control characters).
const PRINTABLE: &str = "^[^\\u0000-\\u001f\\u007f-\\u009f]*$";

/// The JSON schema of a table range.
fn range(r: &Range) -> Value {
    match r {
        Range::Number {
            min,
            max,
            min_exclusive,
            max_exclusive,
        } => {
            let lo = if *min_exclusive {
                "exclusiveMinimum"
            } else {
                "minimum"
            };
            let hi = if *max_exclusive {
                "exclusiveMaximum"
            } else {
                "maximum"
            };
            json!({"type": "number", lo: min, hi: max})
        }
        Range::Values { values } => json!({"type": "string", "enum": values}),
    }
}

/// The schema of table row `name` over every grid, with its unit and description.
fn row(name: &str) -> Value {
    let Some(r) = widest_range(name) else {
        return json!({"type": "number"});
    };
    let mut v = range(&r);
    if let Some(spec) = table(crate::config::params::finest_mesh())
        .into_iter()
        .find(|s| s.name == name)
    {
        let unit = if spec.unit.is_empty() {
            String::new()
        } else {
            format!(" ({})", spec.unit)
        };
        v["description"] = json!(format!("{}{unit}", spec.description));
    }
    v
}

fn nullable(mut v: Value) -> Value {
    if let Some(t) = v.get("type").cloned() {
        v["type"] = json!([t, "null"]);
    }
    v
}

fn pair(items: Value) -> Value {
    json!({"type": "array", "minItems": 2, "maxItems": 2, "items": items})
}

fn params_patch() -> Value {
    let mut bw = row("bandwidth");
    bw["description"] = json!("KDE bandwidth sigma (scenario length); at least one grid spacing of the running trial, 4 pi / grid.mesh (the minimum here is the finest grid's; a coarser trial refuses a smaller value with 422, and `GET /params` has the running bound)");
    let mut speed = nullable(row("speed_limit"));
    speed["description"] =
        json!("bound on each agent's speed (scenario length/time unit); null removes the limit");
    json!({
        "type": "object",
        "additionalProperties": false,
        "minProperties": 1,
        "description": "Any non-empty subset of the live parameters; each is checked against its range and then tried on a scratch copy of the controller (a value that would make the density, the field or the commands non-finite is refused with 422 naming the field, and the trial runs on unchanged).",
        "properties": {
            "kp": row("kp"),
            "law": row("law"),
            "bandwidth": bw,
            "speed_limit": speed,
        }
    })
}

fn segment() -> Value {
    let t = "modes[].trajectory[].";
    let f = |n: &str| row(&format!("{t}{n}"));
    json!({"oneOf": [
        {"type": "object", "additionalProperties": false, "required": ["kind", "duration"],
         "properties": {"kind": {"const": "hold"}, "duration": f("duration")}},
        {"type": "object", "additionalProperties": false, "required": ["kind", "to", "duration"],
         "properties": {"kind": {"const": "line"}, "to": pair(f("to")), "duration": f("duration")}},
        {"type": "object", "additionalProperties": false, "required": ["kind", "center", "angular_speed"],
         "properties": {"kind": {"const": "orbit"}, "center": pair(f("center")),
            "angular_speed": f("angular_speed"), "radius": nullable(f("radius")),
            "phase": nullable(f("phase")), "duration": nullable(f("duration"))}},
    ]})
}

fn mode() -> Value {
    let mut weight = row("modes[].weight");
    weight["default"] = json!(1.0);
    json!({
        "type": "object",
        "additionalProperties": false,
        "required": ["mean", "kappa"],
        "properties": {
            "mean": pair(row("modes[].mean")),
            "kappa": pair(row("modes[].kappa")),
            "weight": weight,
            "trajectory": {"type": "array", "maxItems": MAX_SEGMENTS,
                "items": {"$ref": "#/components/schemas/Segment"}},
        }
    })
}

fn desired() -> Value {
    json!({
        "type": "object",
        "additionalProperties": false,
        "required": ["modes"],
        "description": format!("The desired density: 1 to {MAX_MODES} von Mises modes (2-D). A line's or an orbit's speed (length over duration, radius times angular speed) must be at most {MODE_SPEED_MAX} (checked across fields, 422 naming the segment)."),
        "properties": {"modes": {"type": "array", "minItems": 1, "maxItems": MAX_MODES,
            "items": {"$ref": "#/components/schemas/Mode"}}}
    })
}

fn annotation() -> Value {
    use super::recordings::{MAX_NOTE, MAX_TAG, MAX_TAGS};
    json!({
        "type": "object",
        "additionalProperties": false,
        "properties": {
            "note": {"type": "string", "maxLength": MAX_NOTE},
            "tags": {"type": "array", "maxItems": MAX_TAGS, "items": {"type": "string",
                "minLength": 1, "maxLength": MAX_TAG, "pattern": PRINTABLE}},
        }
    })
}

fn upload_scenario() -> Value {
    json!({
        "type": "object",
        "additionalProperties": false,
        "required": ["name"],
        "description": "A name and exactly one of `toml` (scenario TOML text) and `scenario` (the same tree as a JSON object), validated as `POST /trials` would take it (422 naming the key).",
        "properties": {
            "name": {"type": "string", "pattern": UPLOAD_NAME},
            "toml": {"type": ["string", "null"]},
            "scenario": {"type": ["object", "null"]},
        },
        "oneOf": [
            {"required": ["toml"], "properties": {"toml": {"type": "string"}, "scenario": {"type": "null"}}},
            {"required": ["scenario"], "properties": {"scenario": {"type": "object"}, "toml": {"type": "null"}}},
        ]
    })
}

fn start_trial() -> Value {
    json!({
        "type": "object",
        "additionalProperties": false,
        "description": "Exactly one of `scenario` (a name from `GET /scenarios`) and `inline` (scenario TOML text, or the same tree as a JSON object), plus `KEY=VALUE` overrides; a key of a section the station fixes (station, robots, arena, camera, tracking, safety, recording, http, link, log) or a value out of range is refused with 422 naming the key.",
        "properties": {
            "scenario": {"type": ["string", "null"], "pattern": SAFE_NAME},
            "inline": {"type": ["string", "object", "null"]},
            "overrides": {"type": "array", "items": {"type": "string", "pattern": OVERRIDE}},
        },
        "oneOf": [
            {"required": ["scenario"], "properties": {"scenario": {"type": "string"}, "inline": {"type": "null"}}},
            {"required": ["inline"], "properties": {"inline": {"type": ["string", "object"]}, "scenario": {"type": "null"}}},
        ]
    })
}

fn calibration_plan() -> Value {
    let (lo, hi) = (
        *swarmlab_protocol::PULSE_RANGE_US.start(),
        *swarmlab_protocol::PULSE_RANGE_US.end(),
    );
    json!({
        "type": "object",
        "additionalProperties": false,
        "description": "Every pulse on each wheel (left first), each for `duration_ms`, then `settle_ms` of rest; some pulses below 1500 and some above (422 otherwise). Omitted fields take the defaults.",
        "properties": {
            "pulses_us": {"type": "array", "minItems": 3, "maxItems": 20,
                "items": {"type": "integer", "minimum": lo, "maximum": hi}},
            "duration_ms": {"type": "integer", "minimum": 600,
                "maximum": swarmlab_protocol::MAX_CALIBRATION_MS},
            "settle_ms": {"type": "integer", "minimum": 100, "maximum": 5000},
            "store": {"type": "boolean"},
        }
    })
}

fn start_sweep() -> Value {
    use super::sweeps::{MAX_AXES, MAX_JOBS, MAX_SEEDS, MAX_SETS, MAX_TRIALS};
    json!({
        "type": "object",
        "additionalProperties": false,
        "required": ["scenario", "vary"],
        "description": format!("A parameter sweep of a scenario from `GET /scenarios`, run on the station as headless trials under the data root: every combination of the varied values times the seeds, at most {MAX_TRIALS} trials (422 beyond); each trial's configuration is checked before anything runs (422 naming the key)."),
        "properties": {
            "scenario": {"type": "string", "pattern": SAFE_NAME},
            "vary": {"type": "array", "minItems": 1, "maxItems": MAX_AXES,
                "items": {"type": "string", "pattern": "^[A-Za-z0-9_.]+=[^=]+$",
                    "description": "`control.kp=10,20,40` (a list) or `control.kp=5:40:5` (start:stop:step)"}},
            "seeds": {"type": "integer", "minimum": 1, "maximum": MAX_SEEDS, "default": 1},
            "set": {"type": "array", "maxItems": MAX_SETS,
                "items": {"type": "string", "pattern": OVERRIDE}},
            "jobs": {"type": "integer", "minimum": 1, "maximum": MAX_JOBS, "default": 1},
        }
    })
}

/// Sets property `name` of the object schema `schema` (or of the part of its `allOf` that has it).
fn set_property(schema: &mut Value, name: &str, v: Value) {
    if schema.pointer(&format!("/properties/{name}")).is_some() {
        schema["properties"][name] = v;
        return;
    }
    if let Some(parts) = schema.get_mut("allOf").and_then(Value::as_array_mut) {
        for p in parts {
            if p.pointer(&format!("/properties/{name}")).is_some() {
                p["properties"][name] = v;
                return;
            }
        }
    }
}

/// The schema of a path or query parameter of operation `path`.
fn parameter(path: &str, place: &str, name: &str) -> Option<Value> {
    Some(match (place, name) {
        ("path", "id")
            if path.starts_with("/api/v1/trials/") || path.starts_with("/api/v1/sweeps/") =>
        {
            json!({"type": "string", "pattern": SAFE_NAME})
        }
        ("path", "name") => json!({"type": "string", "pattern": SAFE_NAME}),
        ("path", "index") => json!({"type": "integer", "minimum": 0}),
        ("query", "every") => {
            json!({"type": "integer", "minimum": 1, "maximum": super::stream::MAX_EVERY})
        }
        ("query", "fields") => json!({"type": "string", "enum": ["all", "density"]}),
        ("query", "max_frames") => json!({"type": "integer", "minimum": 1,
            "maximum": crate::recording::replay::MAX_FRAMES}),
        ("query", "ids") => json!({"type": "string", "pattern": format!(
            "^[A-Za-z0-9_-][A-Za-z0-9._-]{{0,127}}(,[A-Za-z0-9_-][A-Za-z0-9._-]{{0,127}}){{0,{}}}$",
            super::recordings::MAX_COMPARE - 1)}),
        _ => return None,
    })
}

fn complete_parameters(doc: &mut Value) {
    let Some(paths) = doc.get_mut("paths").and_then(Value::as_object_mut) else {
        return;
    };
    for (path, item) in paths.iter_mut() {
        let Some(item) = item.as_object_mut() else {
            continue;
        };
        for op in item.values_mut() {
            if let Some(params) = op.get_mut("parameters").and_then(Value::as_array_mut) {
                for p in params {
                    let (place, name) = (
                        p["in"].as_str().unwrap_or_default().to_string(),
                        p["name"].as_str().unwrap_or_default().to_string(),
                    );
                    if let Some(s) = parameter(path, &place, &name) {
                        p["schema"] = s;
                    }
                }
            }
        }
    }
}

/// The headers of a WebSocket upgrade (RFC 6455, section 4.1), which `GET /stream` needs.
fn upgrade_headers() -> Value {
    let h = |name: &str, schema: Value, d: &str| json!({"name": name, "in": "header", "required": true, "schema": schema, "description": d});
    json!([
        h(
            "Connection",
            json!({"type": "string", "enum": ["Upgrade", "upgrade"]}),
            "a token list holding `upgrade`"
        ),
        h(
            "Upgrade",
            json!({"type": "string", "enum": ["websocket"]}),
            "the protocol: `websocket`"
        ),
        h(
            "Sec-WebSocket-Version",
            json!({"type": "string", "enum": ["13"]}),
            "the WebSocket version: 13"
        ),
        h(
            "Sec-WebSocket-Key",
            json!({"type": "string"}),
            "the client's nonce (base64 of 16 bytes)"
        ),
    ])
}

/// Puts the schemas above into `doc`.
pub(crate) fn complete(doc: &mut Value) {
    if let Some(params) = doc
        .pointer_mut("/paths/~1api~1v1~1stream/get/parameters")
        .and_then(Value::as_array_mut)
    {
        if let Some(headers) = upgrade_headers().as_array() {
            params.extend(headers.iter().cloned());
        }
    }
    if let Some(schemas) = doc
        .pointer_mut("/components/schemas")
        .and_then(Value::as_object_mut)
    {
        for (name, s) in [
            ("ParamsPatch", params_patch()),
            ("DesiredDensityBody", desired()),
            ("Mode", mode()),
            ("Segment", segment()),
            ("Annotation", annotation()),
            ("UploadScenario", upload_scenario()),
            ("StartTrial", start_trial()),
            ("CalibrationPlan", calibration_plan()),
            ("StartSweep", start_sweep()),
        ] {
            schemas.insert(name.into(), s);
        }
        if let Some(v) = schemas.get_mut("ParamValue") {
            set_property(
                v,
                "value",
                json!({"type": ["number", "string", "null"],
                    "description": "the running value (the station's default when idle): a number, a law's name, or null (no speed limit; the per-mode rows)"}),
            );
        }
    }
    if let Some(body) =
        doc.pointer_mut("/paths/~1api~1v1~1robots~1{id}~1calibrate/post/requestBody")
    {
        body["required"] = json!(false);
    }
    complete_parameters(doc);
}
