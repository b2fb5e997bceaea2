//! Property test of the HTTP API against its own OpenAPI document: every documented path and
//! method gets generated bad input (path parameters, JSON bodies built from the schemas' own
//! field names, raw bytes) over real HTTP; no answer may be a 5xx, and every refusal is problem
//! JSON. Seeded, so a failure replays.

#[path = "common/api.rs"]
mod api_common;

use api_common::Server;
use proptest::prelude::*;
use proptest::test_runner::{Config as PropConfig, TestRunner};
use serde_json::Value;

/// Path parameter values: plausible ids, the special `current`, and hostile strings.
fn path_param() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("current".to_string()),
        Just("0".to_string()),
        Just("1".to_string()),
        Just("99999999999999999999".to_string()),
        Just("-1".to_string()),
        Just("..%2F..%2Fetc%2Fpasswd".to_string()),
        Just("%00".to_string()),
        "[a-zA-Z0-9_.-]{1,40}",
    ]
}

/// JSON values whose object keys come from the API's schemas, so bodies reach past the
/// first "unknown field" check into the validation of real fields.
fn json_value(keys: Vec<String>) -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        any::<f64>().prop_map(Value::from),
        prop_oneof![Just(1e308), Just(-0.0), Just(1e-320), Just(0.5)].prop_map(Value::from),
        "[a-z_]{0,12}".prop_map(Value::from),
    ];
    let keys = proptest::sample::select(keys);
    leaf.prop_recursive(3, 32, 6, move |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..5).prop_map(Value::from),
            proptest::collection::btree_map(keys.clone(), inner, 0..5)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// A request body: JSON text, raw bytes, or nothing.
#[derive(Debug, Clone)]
enum Body {
    Json(Value),
    Raw(Vec<u8>),
    Empty,
}

fn body(keys: Vec<String>) -> impl Strategy<Value = Body> {
    prop_oneof![
        6 => json_value(keys).prop_map(Body::Json),
        2 => proptest::collection::vec(any::<u8>(), 0..200).prop_map(Body::Raw),
        1 => Just(Body::Empty),
    ]
}

/// Every (method, path template) of the document, and every property name of its schemas.
fn operations(doc: &Value) -> (Vec<(String, String)>, Vec<String>) {
    let mut ops = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in ["get", "post", "put", "patch", "delete"] {
            if item.get(method).is_some() {
                ops.push((method.to_uppercase(), path.clone()));
            }
        }
    }
    let mut keys = vec!["modes".to_string(), "mean".to_string(), "kappa".to_string()];
    fn collect(v: &Value, keys: &mut Vec<String>) {
        match v {
            Value::Object(m) => {
                if let Some(Value::Object(props)) = m.get("properties") {
                    keys.extend(props.keys().cloned());
                }
                m.values().for_each(|x| collect(x, keys));
            }
            Value::Array(a) => a.iter().for_each(|x| collect(x, keys)),
            _ => {}
        }
    }
    collect(&doc["components"], &mut keys);
    keys.sort();
    keys.dedup();
    (ops, keys)
}

/// Replaces each `{name}` of a path template with the next generated value.
fn fill(template: &str, params: &[String]) -> String {
    let mut out = String::new();
    let mut rest = template;
    let mut i = 0;
    while let Some(a) = rest.find('{') {
        let b = rest[a..].find('}').map_or(rest.len(), |b| a + b + 1);
        out.push_str(&rest[..a]);
        out.push_str(&params[i % params.len()]);
        i += 1;
        rest = &rest[b..];
    }
    out.push_str(rest);
    out
}

#[test]
fn no_documented_endpoint_answers_bad_input_with_a_5xx() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let server = rt.block_on(Server::start());
    let doc: Value = rt.block_on(async { server.get("/openapi.json").await.json().await.unwrap() });
    let (ops, keys) = operations(&doc);
    assert!(
        ops.len() >= 15,
        "the document lists {} operations",
        ops.len()
    );
    let origin = server.base.trim_end_matches("/api/v1").to_string();
    let mut runner = TestRunner::new_with_rng(
        PropConfig {
            cases: 12,
            failure_persistence: None,
            ..PropConfig::default()
        },
        proptest::test_runner::TestRng::deterministic_rng(
            proptest::test_runner::RngAlgorithm::ChaCha,
        ),
    );
    let mut sent = 0usize;
    for (method, template) in &ops {
        // the stream upgrades to a WebSocket: a plain request must be refused cleanly too
        let strategy = (
            proptest::collection::vec(path_param(), 1..3),
            body(keys.clone()),
        );
        let result = runner.run(&strategy, |(params, body)| {
            let url = format!("{origin}{}", fill(template, &params));
            let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
            let (status, text) = rt.block_on(async {
                let mut req = server.client.request(method, &url);
                req = match &body {
                    Body::Json(v) => req
                        .header("content-type", "application/json")
                        .body(v.to_string()),
                    Body::Raw(b) => req
                        .header("content-type", "application/json")
                        .body(b.clone()),
                    Body::Empty => req,
                };
                let r = req.send().await.expect("the server answers");
                let status = r.status();
                (status, r.text().await.unwrap_or_default())
            });
            prop_assert!(
                status.as_u16() < 500,
                "{url} with {body:?}: {status} {text}"
            );
            if status.is_client_error() {
                let v: Value = serde_json::from_str(&text).map_err(|e| {
                    TestCaseError::fail(format!("{url}: {status} is not JSON ({e}): {text}"))
                })?;
                prop_assert!(v["title"].is_string(), "{url}: {status} {text}");
            }
            Ok(())
        });
        if let Err(e) = result {
            panic!("{method} {template}: {e}");
        }
        sent += 12;
    }
    assert!(sent >= 12 * 15);
    // the station is still serving after all of it
    let health = rt.block_on(async { server.get("/health").await.status() });
    assert!(health.is_success());
}
