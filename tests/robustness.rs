//! Robustness (property tests beside the cargo-fuzz targets in `fuzz/`, run by `scripts/fuzz.sh`):
//! arbitrary input to the station-side protocol decoder, the configuration parser and overrides,
//! and the snapshot parser never panics, and configuration errors always name a key.

use proptest::prelude::*;
use swarmlab::config::{Config, ConfigError};
use swarmlab_protocol::codec::std_json::from_line;
use swarmlab_protocol::codec::{CodecError, MAX_LINE};
use swarmlab_protocol::{decode, LineFramer, RobotToStation};

/// Type tags the robot may send, to steer generated JSON towards the decoder's branches.
const TAGS: &[&str] = &[
    "hello",
    "auth",
    "telemetry",
    "pong",
    "error",
    "calibration_report",
    "calibration_stored",
    "nope",
];

fn json_value() -> impl Strategy<Value = serde_json::Value> {
    let leaf = prop_oneof![
        Just(serde_json::Value::Null),
        any::<bool>().prop_map(serde_json::Value::from),
        any::<i64>().prop_map(serde_json::Value::from),
        any::<f64>().prop_map(serde_json::Value::from),
        "[a-z_0-9\\\\\"]{0,12}".prop_map(serde_json::Value::from),
    ];
    leaf.prop_recursive(4, 48, 6, |inner| {
        prop_oneof![
            proptest::collection::vec(inner.clone(), 0..6).prop_map(serde_json::Value::from),
            proptest::collection::btree_map("[a-z_]{1,10}", inner, 0..6)
                .prop_map(|m| serde_json::Value::Object(m.into_iter().collect())),
        ]
    })
}

fn names_a_key(e: &ConfigError) -> bool {
    match e {
        ConfigError::Invalid { key, .. } => !key.is_empty(),
        ConfigError::Syntax { path, .. } | ConfigError::Io { path, .. } => !path.is_empty(),
        // names the argument as given (which may itself be empty or lack a key)
        ConfigError::Override { .. } => true,
        ConfigError::Env { var, .. } => !var.is_empty(),
        ConfigError::Problems { problems, .. } => {
            !problems.is_empty() && problems.iter().all(names_a_key)
        }
    }
}

/// Keys of the configuration, to aim overrides at real fields.
const KEYS: &[&str] = &[
    "grid.dim",
    "grid.mesh",
    "density.bandwidth",
    "kernel.kind",
    "kernel.length",
    "control.kp",
    "control.law",
    "control.rho_floor",
    "sim.dt",
    "sim.duration",
    "agents.count",
    "station.listen",
    "station.tick_hz",
    "robots.ids",
    "robots.initial",
    "camera.alpha",
    "http.listen",
    "http.token",
    "link.fleet_secret",
    "link.max_connections",
    "desired.modes",
    "nosuch.key",
    "name",
];

fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("[]".to_string()),
        Just("[1, 2, 3]".to_string()),
        Just("[[0.0, 0.0, 0.0]]".to_string()),
        Just("{ a = 1 }".to_string()),
        "\"[ -~]{0,16}\"",
        "[ -~]{0,16}",
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, .. ProptestConfig::default() })]

    #[test]
    fn protocol_decoder_survives_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..1200)) {
        // each refusal names the right cause: too long only when it is, bad UTF-8 only when
        // it is; nothing is accepted that is not text
        let utf8 = std::str::from_utf8(&bytes).is_ok();
        match decode::<RobotToStation>(&bytes) {
            Ok(_) => prop_assert!(utf8, "accepted bytes that are not UTF-8"),
            Err(CodecError::LineTooLong) => prop_assert!(bytes.len() > MAX_LINE),
            Err(CodecError::InvalidUtf8) => prop_assert!(!utf8),
            Err(_) => {}
        }
        if let Ok(s) = std::str::from_utf8(&bytes) {
            if let Err(e) = from_line::<RobotToStation>(s) {
                prop_assert!(!e.to_string().is_empty());
            }
        }
        let mut framer: LineFramer = LineFramer::new();
        let mut lines = 0usize;
        framer.feed(&bytes, |ev| {
            if let Ok(line) = ev {
                lines += 1;
                assert!(!line.contains('\n'), "a framed line holds no newline");
                // a framed line the robot's decoder takes, the station's takes too
                if decode::<RobotToStation>(line.as_bytes()).is_ok() {
                    assert!(from_line::<RobotToStation>(line).is_ok(), "station refuses {line:?}");
                }
            }
        });
        // a complete line ends at a newline: never more lines than newlines
        prop_assert!(lines <= bytes.iter().filter(|&&b| b == b'\n').count());
    }

    #[test]
    fn protocol_decoder_survives_tagged_json(tag in proptest::sample::select(TAGS), body in json_value()) {
        let mut obj = match body {
            serde_json::Value::Object(m) => m,
            other => {
                let mut m = serde_json::Map::new();
                m.insert("robot_id".into(), other);
                m
            }
        };
        obj.insert("type".into(), serde_json::Value::from(tag));
        let line = serde_json::Value::Object(obj).to_string();
        // the robot's no_std decoder and the station's decoder agree on valid messages
        let std_ok = from_line::<RobotToStation>(&line).is_ok();
        let core = decode::<RobotToStation>(line.as_bytes());
        if let Ok(m) = core {
            prop_assert!(std_ok, "the no_std decoder accepted what the station refuses: {m:?}");
        }
    }

    #[test]
    fn config_parser_survives_arbitrary_text(text in "[ -~\\n]{0,300}") {
        match Config::from_layers(Some(("fuzz.toml", &text)), &[]) {
            Ok(c) => prop_assert!(c.validate().is_ok()),
            Err(e) => prop_assert!(names_a_key(&e), "{e:?}"),
        }
    }

    #[test]
    fn config_parser_survives_arbitrary_sections(
        section in proptest::sample::select(&["grid", "control", "station", "robots", "link", "http", "camera", "desired"][..]),
        key in "[a-z_]{1,12}",
        value in toml_value(),
    ) {
        let text = format!("[{section}]\n{key} = {value}\n");
        if let Err(e) = Config::from_layers(Some(("fuzz.toml", &text)), &[]) {
            prop_assert!(names_a_key(&e), "{e:?}");
        }
    }

    #[test]
    fn overrides_never_panic_and_errors_name_a_key(
        sets in proptest::collection::vec((proptest::sample::select(KEYS), toml_value()), 1..5),
        raw in "[ -~]{0,40}",
    ) {
        let mut args: Vec<String> = sets.iter().map(|(k, v)| format!("{k}={v}")).collect();
        args.push(raw);
        match Config::from_layers(None, &args) {
            Ok(c) => prop_assert!(c.validate().is_ok()),
            Err(e) => prop_assert!(names_a_key(&e), "{e:?}"),
        }
        // config check (every problem) on the same overrides
        let mut tree = Config::load_tree(None, &[]).unwrap();
        if args.iter().all(|a| swarmlab::config::apply_override(&mut tree, a).is_ok()) {
            if let Err(e) = Config::check_tree("fuzz", tree) {
                prop_assert!(names_a_key(&e), "{e:?}");
            }
        }
    }

    #[test]
    fn snapshot_parser_survives_arbitrary_json(v in json_value()) {
        if let Err(e) = swarmlab::snapshot::parse(&v.to_string()) {
            prop_assert!(names_a_key(&e), "{e:?}");
        }
    }

    #[test]
    fn snapshot_parser_survives_arbitrary_text(text in "[ -~]{0,200}") {
        if let Err(e) = swarmlab::snapshot::parse(&text) {
            prop_assert!(names_a_key(&e), "{e:?}");
        }
    }

    #[test]
    fn snapshot_parser_survives_mutated_fields(
        dim in 0usize..5,
        mesh in 0usize..2000,
        kp in any::<f64>(),
        bandwidth in any::<f64>(),
        positions in proptest::collection::vec(proptest::collection::vec(-10.0f64..10.0, 0..4), 0..4),
    ) {
        let doc = serde_json::json!({
            "dim": dim, "mesh": mesh, "kp": if kp.is_finite() { kp } else { 1.0 },
            "bandwidth": if bandwidth.is_finite() { bandwidth } else { 0.3 },
            "desired": {"modes": [{"mean": [0.0, 0.0], "kappa": [1.0, 1.0], "weight": 1.0}]},
            "positions": positions,
        });
        if let Err(e) = swarmlab::snapshot::parse(&doc.to_string()) {
            prop_assert!(names_a_key(&e), "{e:?}");
        }
    }
}
