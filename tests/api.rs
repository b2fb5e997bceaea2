//! Operator API integration tests over real HTTP and WebSocket on a random loopback port.

#[path = "common/api.rs"]
mod api_common;

use std::time::Duration;

use api_common::Server;
use futures_util::StreamExt;
use reqwest::Method;
use serde_json::{json, Value};

fn events(server: &Server, id: &str) -> Vec<Value> {
    let text = std::fs::read_to_string(server.data.path().join(id).join("events.jsonl")).unwrap();
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[tokio::test]
async fn health_status_scenarios_and_openapi() {
    let s = Server::start().await;
    let v: Value = s.get("/health").await.json().await.unwrap();
    assert_eq!(v["status"], "ok");
    let v: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(v["state"], "idle");
    assert_eq!(v["robots"], json!([]));
    let v: Value = s.get("/scenarios").await.json().await.unwrap();
    let names: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["name"].as_str())
        .collect();
    assert!(names.contains(&"monomodal-regulation"), "{names:?}");
    assert_eq!(names.len(), 4);
    let v: Value = s.get("/openapi.json").await.json().await.unwrap();
    assert!(v["openapi"].as_str().unwrap().starts_with('3'));
    for p in [
        "/api/v1/trials",
        "/api/v1/trials/current/params",
        "/api/v1/estop",
        "/api/v1/stream",
    ] {
        assert!(v["paths"].get(p).is_some(), "missing {p}");
    }
    assert!(v["components"]["schemas"].get("Problem").is_some());
    // the guards are documented as this server enforces them: no token here, so no bearer
    // scheme and no 401; every other refusal a mutating request can meet
    assert!(v["components"].get("securitySchemes").is_none());
    let patch = &v["paths"]["/api/v1/trials/current/params"]["patch"];
    for code in ["400", "403", "408", "413", "414", "415", "422", "431"] {
        assert!(
            patch["responses"].get(code).is_some(),
            "PATCH params lacks {code}"
        );
    }
    assert!(patch["responses"].get("401").is_none());
    assert!(patch.get("security").is_none());
    // with the ranges of the one parameter table in the body's schema
    let kp = &v["components"]["schemas"]["ParamsPatch"]["properties"]["kp"];
    assert_eq!(
        (kp["exclusiveMinimum"].as_f64(), kp["maximum"].as_f64()),
        (Some(0.0), Some(1000.0)),
        "{kp}"
    );
    let estop = &v["paths"]["/api/v1/estop"]["post"];
    assert!(
        estop["responses"].get("401").is_none(),
        "the e-stop needs no token"
    );
    assert!(estop["responses"].get("403").is_some());
    assert!(v["paths"]["/api/v1/status"]["get"]["responses"]
        .get("403")
        .is_some());
}

#[tokio::test]
async fn trial_lifecycle_live_changes_and_downloads() {
    let s = Server::start().await;
    let id = s.start_small(&[]).await;
    // A second start while one runs is a conflict.
    let r = s
        .post("/trials", json!({ "scenario": "monomodal-regulation" }))
        .await;
    assert_eq!(r.status().as_u16(), 409);
    let p: Value = r.json().await.unwrap();
    assert_eq!(p["status"], 409);
    assert_eq!(p["type"], "/problems/conflict");

    s.wait_tick(3).await;
    let (code, ack) = s
        .json(
            Method::PATCH,
            "/trials/current/params",
            json!({ "kp": 5.5 }),
        )
        .await;
    assert_eq!(code, 200, "{ack}");
    let kp_tick = ack["tick"].as_u64().unwrap();
    assert!(kp_tick >= 3);

    let (code, ack2) = s
        .json(
            Method::PUT,
            "/trials/current/desired-density",
            json!({ "modes": [{ "mean": [1.0, -1.0], "kappa": [2.0, 2.0] }, { "mean": [-2.0, 2.0], "kappa": [3.0, 3.0], "weight": 0.5 }] }),
        )
        .await;
    assert_eq!(code, 200, "{ack2}");
    let desired_tick = ack2["tick"].as_u64().unwrap();
    assert!(desired_tick >= kp_tick);

    // The frame after the change carries the new Kp and the two modes.
    s.wait_tick(desired_tick + 2).await;

    let (code, stopped) = s
        .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
        .await;
    assert_eq!(code, 200, "{stopped}");
    assert_eq!(stopped["id"], id.as_str());
    let v: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(v["state"], "idle");

    let ev = events(&s, &id);
    let kinds: Vec<&str> = ev.iter().filter_map(|e| e["event"].as_str()).collect();
    assert_eq!(kinds.first(), Some(&"start"));
    assert_eq!(kinds.last(), Some(&"stop"));
    let params = ev
        .iter()
        .find(|e| e["event"] == "set_params")
        .expect("a set_params event");
    assert_eq!(params["tick"].as_u64(), Some(kp_tick));
    assert_eq!(params["detail"]["kp"].as_f64(), Some(5.5));
    let desired = ev
        .iter()
        .find(|e| e["event"] == "set_desired")
        .expect("a set_desired event");
    assert_eq!(desired["tick"].as_u64(), Some(desired_tick));
    assert_eq!(
        desired["detail"]["desired"]["modes"]
            .as_array()
            .unwrap()
            .len(),
        2
    );

    // The metrics of the ticks after the change were computed with it (summary has the new Kp).
    let detail: Value = s.get(&format!("/trials/{id}")).await.json().await.unwrap();
    assert_eq!(detail["state"], "stopped");
    assert_eq!(detail["summary"]["kp"].as_f64(), Some(5.5));
    assert!(detail["summary"]["ticks"].as_u64().unwrap() > desired_tick);

    let list: Value = s.get("/trials").await.json().await.unwrap();
    assert_eq!(list[0]["id"], id.as_str());

    let r = s.get(&format!("/trials/{id}/files/metrics.csv")).await;
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/csv"));
    let text = r.text().await.unwrap();
    assert!(text.starts_with("tick,t,l2_error_sq,ebar_pct,kl"));
    assert!(text.lines().count() > 3);
    let r = s.get(&format!("/trials/{id}/files/positions.csv")).await;
    assert_eq!(r.status().as_u16(), 200);
    let r = s.get(&format!("/trials/{id}/files/summary.json")).await;
    let v: Value = r.json().await.unwrap();
    assert_eq!(
        (&v["reason"], &v["state"]),
        (&json!("stopped"), &json!("stopped")),
        "{v}"
    );
    let r = s.get(&format!("/trials/{id}/files/ebar.png")).await;
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(&r.bytes().await.unwrap()[1..4], b"PNG");

    // Path traversal and unknown files are refused.
    for bad in [
        "..%2Fconfig.toml",
        "..%2F..%2FCargo.toml",
        "%2Fetc%2Fpasswd",
        "trial.json",
        "nope.csv",
    ] {
        let r = s.get(&format!("/trials/{id}/files/{bad}")).await;
        assert_eq!(r.status().as_u16(), 404, "{bad}");
    }
    let r = s.get("/trials/..%2F..%2Fetc/files/passwd.png").await;
    assert_eq!(r.status().as_u16(), 404);

    // Stopping it again is a conflict; changes without a trial too.
    let (code, _) = s
        .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
        .await;
    assert_eq!(code, 409);
    let (code, _) = s
        .json(
            Method::PATCH,
            "/trials/current/params",
            json!({ "kp": 3.0 }),
        )
        .await;
    assert_eq!(code, 409);
}

#[tokio::test]
async fn bad_input_is_422_with_the_field() {
    let s = Server::start().await;
    // Bad scenarios are refused before anything runs.
    let (code, p) = s
        .json(
            Method::POST,
            "/trials",
            json!({ "scenario": "monomodal-regulation", "overrides": ["control.kp=-1"] }),
        )
        .await;
    assert_eq!(code, 422, "{p}");
    assert_eq!(p["field"], "control.kp");
    let (code, p) = s
        .json(Method::POST, "/trials", json!({ "inline": "name = 3" }))
        .await;
    assert_eq!(code, 422, "{p}");
    let (code, p) = s
        .json(
            Method::POST,
            "/trials",
            json!({ "scenario": "x", "inline": "name = 'a'" }),
        )
        .await;
    assert_eq!(code, 422, "{p}");
    let (code, p) = s.json(Method::POST, "/trials", json!({ "bogus": 1 })).await;
    assert_eq!(code, 422, "{p}");
    // live changes with no trial running: out of range is 422 naming kp, a valid one 409
    for (kp, want) in [(-2.0, (422, Some("kp"))), (20.0, (409, None))] {
        let body = json!({ "kp": kp });
        let (code, p) = s.json(Method::PATCH, "/trials/current/params", body).await;
        assert_eq!((code, p["field"].as_str()), want, "kp {kp}: {p}");
    }

    let _id = s.start_small(&[]).await;
    for (body, field) in [
        (json!({ "kp": 0.0 }), "kp"),
        (json!({ "kp": -2.0 }), "kp"),
        (json!({ "kp": "fast" }), "kp"),
        (json!({ "law": "magic" }), "law"),
        (json!({ "bandwidth": 10.0 }), "bandwidth"),
        (json!({ "speed_limit": 0.0 }), "speed_limit"),
        (json!({ "gain": 1.0 }), "gain"),
        (json!({}), "params"),
    ] {
        let (code, p) = s
            .json(Method::PATCH, "/trials/current/params", body.clone())
            .await;
        assert_eq!(code, 422, "{body} -> {p}");
        assert_eq!(p["field"], field, "{body} -> {p}");
        assert_eq!(p["type"], "/problems/invalid");
    }
    for (body, field) in [
        (
            json!({ "modes": [{ "mean": [0.0], "kappa": [1.0, 1.0] }] }),
            "modes[0].mean",
        ),
        (
            json!({ "modes": [{ "mean": [0.0, 0.0], "kappa": [-1.0, 1.0] }] }),
            "modes[0].kappa",
        ),
        (json!({ "modes": [] }), "modes"),
    ] {
        let (code, p) = s
            .json(Method::PUT, "/trials/current/desired-density", body.clone())
            .await;
        assert_eq!(code, 422, "{body} -> {p}");
        assert!(
            p["field"].as_str().unwrap().starts_with(field),
            "{body} -> {p}"
        );
    }
    // Malformed JSON is a 400, an oversized body 413.
    let r = s
        .client
        .patch(s.url("/trials/current/params"))
        .header("content-type", "application/json")
        .body("{\"kp\": ")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    let big = format!("{{\"inline\": \"{}\"}}", "a".repeat(200_000));
    let r = s
        .client
        .post(s.url("/trials"))
        .body(big)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 413);
    // Still running and still taking good changes.
    let (code, _) = s
        .json(
            Method::PATCH,
            "/trials/current/params",
            json!({ "kp": 8.0, "law": "paper" }),
        )
        .await;
    assert_eq!(code, 200);
}

#[tokio::test]
async fn unknown_ids_are_404() {
    let s = Server::start().await;
    for path in [
        "/trials/nope",
        "/trials/nope/files/metrics.csv",
        "/no/such/route",
    ] {
        let r = s.get(path).await;
        assert_eq!(r.status().as_u16(), 404, "{path}");
        let p: Value = r.json().await.unwrap();
        assert_eq!(p["type"], "/problems/not-found");
    }
    for path in ["/trials/nope/stop", "/robots/r1/stop"] {
        let (code, _) = s.json(Method::POST, path, json!({})).await;
        assert_eq!(code, 404, "{path}");
    }
    let (code, _) = s
        .json(
            Method::POST,
            "/trials",
            json!({ "scenario": "no-such-scenario" }),
        )
        .await;
    assert_eq!(code, 404);
    let (code, _) = s
        .json(Method::POST, "/trials", json!({ "scenario": "../default" }))
        .await;
    assert_eq!(code, 404);
}

#[tokio::test]
async fn estop_ends_the_trial() {
    let s = Server::start().await;
    let v: Value = s.post("/estop", json!({})).await.json().await.unwrap();
    assert_eq!(v["trial_stopped"], Value::Null);
    // the e-stop latches until it is reset
    assert_eq!(
        s.post("/estop/reset", json!({})).await.status().as_u16(),
        200
    );
    let id = s.start_small(&[]).await;
    s.wait_tick(2).await;
    let r = s.post("/estop", json!({})).await;
    assert_eq!(r.status().as_u16(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["trial_stopped"], id.as_str());
    assert_eq!(v["robots_stopped"], 0);
    let st: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(st["state"], "idle");
    let ev = events(&s, &id);
    assert_eq!(ev.last().unwrap()["event"], "stop");
    assert!(ev.iter().any(|e| e["event"] == "estop"));
    let v: Value = s
        .get(&format!("/trials/{id}/files/summary.json"))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(
        (&v["reason"], &v["state"]),
        (&json!("estopped"), &json!("estopped")),
        "{v}"
    );
    let d: Value = s.get(&format!("/trials/{id}")).await.json().await.unwrap();
    assert_eq!(d["state"], "estopped");
    let robots: Value = s.get("/robots").await.json().await.unwrap();
    assert_eq!(robots, json!([]));
}

#[tokio::test]
async fn simulated_robots_are_listed_stopped_and_estopped() {
    let s = Server::start_with_robots(2).await;
    let _id = s.start_small(&[]).await;
    s.wait_tick(10).await;
    let t0 = std::time::Instant::now();
    let robots = loop {
        let v: Value = s.get("/robots").await.json().await.unwrap();
        let all = v
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["connected"] == true && r["found"] == true && r["rtt_ms"].is_number());
        if all || t0.elapsed() > Duration::from_secs(10) {
            break v;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let list = robots.as_array().unwrap();
    assert_eq!(list.len(), 2, "{robots}");
    for r in list {
        assert_eq!(r["connected"], true, "{robots}");
        assert_eq!(r["found"], true, "{robots}");
        assert!(r["battery"].as_f64().unwrap() > 0.0, "{robots}");
        assert!(r["tracking_error"].is_number(), "{robots}");
    }
    // The frames carry both robots and their references.
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws.as_str())
        .await
        .unwrap();
    loop {
        let Some(Ok(tokio_tungstenite::tungstenite::Message::Text(text))) = ws.next().await else {
            continue;
        };
        let f: Value = serde_json::from_str(text.as_str()).unwrap();
        if f["robots"].as_array().is_some_and(|r| r.len() == 2) {
            assert_eq!(f["references"].as_array().unwrap().len(), 2);
            assert_eq!(f["agents"].as_array().unwrap().len(), 48);
            break;
        }
    }
    let (code, v) = s.json(Method::POST, "/robots/1/stop", json!({})).await;
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["id"], "1");
    let (code, _) = s.json(Method::POST, "/robots/9/stop", json!({})).await;
    assert_eq!(code, 404);
    let v: Value = s.post("/estop", json!({})).await.json().await.unwrap();
    assert_eq!(v["robots_stopped"], 2, "{v}");
    assert!(v["trial_stopped"].is_string(), "{v}");
}

#[tokio::test]
async fn websocket_frames_arrive() {
    let s = Server::start().await;
    let _id = s.start_small(&[]).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(s.ws.as_str())
        .await
        .unwrap();
    // A second, never-reading client must not hold anything up.
    let (_lazy, _) = tokio_tungstenite::connect_async(s.ws.as_str())
        .await
        .unwrap();
    let mut last_tick = None;
    let mut frames = 0;
    let mut density = false;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while frames < 25 || !density {
        let msg = tokio::time::timeout_at(deadline, ws.next())
            .await
            .expect("frames in time")
            .unwrap()
            .unwrap();
        let tokio_tungstenite::tungstenite::Message::Text(text) = msg else {
            continue;
        };
        let f: Value = serde_json::from_str(text.as_str()).unwrap();
        assert_eq!(f["type"], "frame");
        if f["trial"].is_null() {
            continue;
        }
        let tick = f["tick"].as_u64().unwrap();
        if let Some(prev) = last_tick {
            assert!(tick > prev, "ticks go up: {prev} then {tick}");
        }
        last_tick = Some(tick);
        assert_eq!(f["agents"].as_array().unwrap().len(), 50);
        assert_eq!(f["agents"][0].as_array().unwrap().len(), 2);
        assert!(f["metrics"]["ebar_pct"].is_number());
        assert!(f["metrics"]["kl"].is_number());
        assert!(f["metrics"]["l2_error_sq"].is_number());
        assert!(f["robots"].is_array() && f["references"].is_array());
        if let Some(d) = f["density"].as_object() {
            let n = d["n"].as_u64().unwrap() as usize;
            assert_eq!(d["desired"].as_array().unwrap().len(), n * n);
            assert_eq!(d["estimated"].as_array().unwrap().len(), n * n);
            density = true;
        }
        frames += 1;
    }
    let st: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(st["clients"], 2);
    assert!(st["tick_rate_hz"].as_f64().unwrap() > 10.0, "{st}");
}

/// A trial requested over the API runs with the station's own link section: a station that
/// listens beyond loopback with its fleet secret given at start (as from a secret file in a
/// container) starts trials, although the request's tree (defaults + scenario) has no secret.
#[tokio::test]
async fn a_trial_keeps_the_stations_link_secret() {
    let s = Server::start_with(
        1,
        swarmlab::api::ApiOptions::default(),
        &[
            "station.listen=\"0.0.0.0:0\"",
            "link.fleet_secret=\"a-fleet-secret-for-this-test\"",
        ],
    )
    .await;
    let id = s.start_small(&[]).await;
    assert!(!id.is_empty());
    let (code, _) = s
        .json(Method::POST, "/trials/current/stop", json!({}))
        .await;
    assert!(code < 300, "stop: {code}");
}
