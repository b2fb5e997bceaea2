//! Operator features over real HTTP and WebSocket on a random loopback port: live changes
//! checked before they apply, the live parameters in status / frames / `GET params`, the
//! parameter history, strict bodies, the e-stop latch and robot resume, pausing, and the
//! stream's flow control. Scenarios and recordings are in `api_library.rs`.

#[path = "common/api.rs"]
mod api_common;

use std::time::{Duration, Instant};

use api_common::Server;
use futures_util::StreamExt;
use reqwest::Method;
use serde_json::{json, Value};

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The next JSON text message of the stream (pings are answered by the client as it reads).
async fn next_frame(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("a frame within 10 s")
            .expect("the stream is open")
            .expect("a message");
        if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
            return serde_json::from_str(&t).unwrap();
        }
    }
}

/// The next frame on a station with a manual clock: one period advanced before each bounded
/// wait for it (a frame already on its way is read at once).
async fn advancing_frame(s: &Server, ws: &mut Ws) -> Value {
    let t0 = Instant::now();
    loop {
        s.clock.advance(s.period);
        let next = tokio::time::timeout(Duration::from_millis(500), ws.next()).await;
        match next {
            Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(t)))) => {
                return serde_json::from_str(&t).unwrap()
            }
            Ok(Some(Ok(_))) | Err(_) => {}
            Ok(other) => panic!("the stream ended: {other:?}"),
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no frame within 10 s"
        );
    }
}

#[tokio::test]
async fn live_changes_are_tried_before_they_apply_and_unsafe_ones_refused() {
    let s = Server::start().await;
    let id = s.start_small(&[]).await;
    s.wait_tick(3).await;
    let orbit = |speed: f64| {
        json!({ "modes": [{ "mean": [1.0, 0.0], "kappa": [2.0, 2.0],
            "trajectory": [{ "kind": "orbit", "center": [0.0, 0.0], "angular_speed": speed }] }] })
    };
    let refused = [
        (Method::PATCH, json!({ "kp": 1e308 }), "kp"),
        (Method::PATCH, json!({ "bandwidth": 0.001 }), "bandwidth"),
        (
            Method::PUT,
            json!({ "modes": [{ "mean": [0.0, 0.0], "kappa": [1e308, 1e308] }] }),
            "modes[0].kappa",
        ),
        (
            Method::PUT,
            orbit(1e308),
            "modes[0].trajectory[0].angular_speed",
        ),
        (
            Method::PUT,
            json!({ "modes": [{ "mean": [100.0, 0.0], "kappa": [2.0, 2.0] }] }),
            "modes[0].mean",
        ),
        (
            Method::PUT,
            json!({ "modes": [{ "mean": [0.0, 0.0], "kappa": [700.0, 700.0] }] }),
            "modes[0].kappa",
        ),
    ];
    for (m, body, field) in refused {
        let path = if m == Method::PATCH {
            "/trials/current/params"
        } else {
            "/trials/current/desired-density"
        };
        let before = s.status().await["tick"].as_u64().unwrap();
        let (code, p) = s.json(m.clone(), path, body.clone()).await;
        assert_eq!(code, 422, "{body} -> {p}");
        assert_eq!(p["field"], field, "{body} -> {p}");
        // the trial runs on, untouched
        s.wait_tick(before + 3).await;
        let st = s.status().await;
        assert_eq!(st["state"], "running", "{body}: {st}");
        assert_eq!(st["trial"], id.as_str());
        assert_eq!(st["params"]["kp"], 20.0, "{body}");
        assert_eq!(st["params"]["bandwidth"], 0.4, "{body}");
    }
    // valid changes are accepted and shown everywhere
    let mut last_ack = 0;
    for (m, path, body) in [
        (
            Method::PATCH,
            "/trials/current/params",
            json!({ "kp": 30.0, "law": "paper" }),
        ),
        (
            Method::PATCH,
            "/trials/current/params",
            json!({ "bandwidth": 0.5, "speed_limit": 3.0 }),
        ),
        (Method::PUT, "/trials/current/desired-density", orbit(0.5)),
    ] {
        let (code, ack) = s.json(m, path, body.clone()).await;
        assert_eq!(code, 200, "{body} -> {ack}");
        last_ack = ack["tick"].as_u64().unwrap();
    }
    let st = s.status().await;
    assert_eq!(
        st["params"],
        json!({ "kp": 30.0, "law": "paper", "bandwidth": 0.5, "speed_limit": 3.0 })
    );
    let traj = &st["desired"]["modes"][0]["trajectory"][0];
    assert_eq!(traj["kind"], "orbit", "{st}");
    assert_eq!(traj["angular_speed"], 0.5);
    let (mut ws, _) = tokio_tungstenite::connect_async(&s.ws).await.unwrap();
    // the frame of the tick the last change applied at, or a later one
    let f = loop {
        let f = next_frame(&mut ws).await;
        if f["tick"].as_u64().unwrap() >= last_ack {
            break f;
        }
    };
    assert_eq!(f["params"]["kp"], 30.0, "{f}");
    assert_eq!(f["params"]["law"], "paper");
    assert_eq!(f["desired"]["modes"][0]["trajectory"][0]["kind"], "orbit");
    assert_eq!(f["paused"], false);
    drop(ws);
    let p: Value = s.get("/params").await.json().await.unwrap();
    assert_eq!(p["trial"], id.as_str());
    let row = |name: &str| {
        p["params"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["name"] == name)
            .unwrap_or_else(|| panic!("no {name} in {p}"))
            .clone()
    };
    assert_eq!(row("kp")["value"], 30.0);
    assert_eq!(row("kp")["range"]["max"], 1000.0);
    assert_eq!(row("kp")["unit"], "1/time unit");
    assert!(row("kp")["description"].as_str().unwrap().len() > 10);
    assert_eq!(row("law")["range"]["values"], json!(["tracking", "paper"]));
    // one grid spacing of the running 64-node grid
    let min = row("bandwidth")["range"]["min"].as_f64().unwrap();
    assert!(
        (min - 4.0 * std::f64::consts::PI / 64.0).abs() < 1e-12,
        "{min}"
    );
    assert_eq!(row("modes[].kappa")["range"]["max"], 500.0);

    let (code, _) = s
        .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
        .await;
    assert_eq!(code, 200);
    // the parameter history: the start values, then each accepted change
    let h: Value = s
        .get(&format!("/trials/{id}/params"))
        .await
        .json()
        .await
        .unwrap();
    let events: Vec<&str> = h["changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["event"].as_str().unwrap())
        .collect();
    assert_eq!(
        events,
        ["start", "set_params", "set_params", "set_desired"],
        "{h}"
    );
    assert_eq!(h["changes"][0]["params"]["kp"], 20.0);
    assert_eq!(h["changes"][2]["params"]["bandwidth"], 0.5);
    assert_eq!(h["changes"][3]["params"]["kp"], 30.0);
    // nothing failed, and no server path is revealed
    let events = std::fs::read_to_string(s.data.path().join(&id).join("events.jsonl")).unwrap();
    assert!(!events.contains("\"failed\""), "{events}");
    let root = s.data.path().display().to_string();
    let summary = std::fs::read_to_string(s.data.path().join(&id).join("summary.json")).unwrap();
    assert!(!summary.contains(&root), "{summary}");
    let v: Value = serde_json::from_str(&summary).unwrap();
    assert_eq!(v["out_dir"], id.as_str());
    let detail = s.get(&format!("/trials/{id}")).await.text().await.unwrap();
    assert!(!detail.contains(&root), "{detail}");
    let list = s.get("/trials").await.text().await.unwrap();
    assert!(!list.contains(&root), "{list}");
}

#[tokio::test]
async fn bodies_are_strict_and_station_keys_refused() {
    let s = Server::start().await;
    for (body, field) in [
        (
            json!({ "scenario": "monomodal-regulation", "overrides": ["station.data_root=\"/tmp/x\""] }),
            "station.data_root",
        ),
        (
            json!({ "scenario": "monomodal-regulation", "overrides": ["safety.enabled=false"] }),
            "safety.enabled",
        ),
        (json!({ "inline": { "robots": { "ids": [1] } } }), "robots"),
        (
            json!({ "inline": "[http]\nlisten = \"0.0.0.0:1\"\n" }),
            "http",
        ),
        (json!(["monomodal-regulation"]), "body"),
    ] {
        let (code, p) = s.json(Method::POST, "/trials", body.clone()).await;
        assert_eq!(code, 422, "{body} -> {p}");
        assert_eq!(p["field"], field, "{body} -> {p}");
    }
    let _id = s.start_small(&[]).await;
    for (body, field) in [
        (json!([7, "paper", 0.3, null]), "body"),
        (json!({ "law": 5 }), "law"),
        (json!({ "kp": [1] }), "kp"),
        (json!(5), "body"),
    ] {
        let (code, p) = s
            .json(Method::PATCH, "/trials/current/params", body.clone())
            .await;
        assert_eq!(code, 422, "{body} -> {p}");
        assert_eq!(p["field"], field, "{body} -> {p}");
    }
    let (code, p) = s
        .json(
            Method::PUT,
            "/trials/current/desired-density",
            json!([[{ "mean": [0, 0], "kappa": [1, 1] }]]),
        )
        .await;
    assert_eq!((code, p["field"].as_str()), (422, Some("body")), "{p}");
    // the positional patch was not applied
    assert_eq!(s.status().await["params"]["kp"], 20.0);
}

#[tokio::test]
async fn estop_latches_until_reset_and_held_robots_resume() {
    let s = Server::start_with_robots(2).await;
    let _id = s.start_small(&[]).await;
    s.wait_tick(3).await;
    let held = api_common::held;
    let (code, _) = s.json(Method::POST, "/robots/1/stop", json!({})).await;
    assert_eq!(code, 200);
    let robots: Value = s.get("/robots").await.json().await.unwrap();
    assert!(held(&robots, "1") && !held(&robots, "2"), "{robots}");
    assert!(held(&s.status().await["robots"], "1"));
    let (code, v) = s.json(Method::POST, "/robots/1/resume", json!({})).await;
    assert_eq!((code, v["held"].as_bool()), (200, Some(false)), "{v}");
    assert!(!held(&s.get("/robots").await.json().await.unwrap(), "1"));
    let (code, _) = s.json(Method::POST, "/robots/1/resume", json!({})).await;
    assert_eq!(code, 409, "not held");
    let (code, _) = s.json(Method::POST, "/robots/9/resume", json!({})).await;
    assert_eq!(code, 404);

    let (code, e) = s.json(Method::POST, "/estop", json!({})).await;
    assert_eq!(code, 200, "{e}");
    assert_eq!(e["latched"], true);
    let st = s.status().await;
    assert_eq!(st["state"], "idle");
    assert_eq!(st["estop"]["latched"], true, "{st}");
    assert!(st["estop"]["since_ms"].as_u64().unwrap() > 0);
    assert!(st["estop"]["peer"]
        .as_str()
        .unwrap()
        .starts_with("127.0.0.1:"));
    // latched: no new trial, no robot resumes
    let r = s
        .post("/trials", json!({ "scenario": "monomodal-regulation" }))
        .await;
    assert_eq!(r.status().as_u16(), 409);
    let p: Value = r.json().await.unwrap();
    assert!(p["detail"].as_str().unwrap().contains("estop/reset"), "{p}");
    let (code, _) = s.json(Method::POST, "/robots/2/resume", json!({})).await;
    assert_eq!(code, 409);
    let (code, v) = s.json(Method::POST, "/estop/reset", json!({})).await;
    assert_eq!((code, v["latched"].as_bool()), (200, Some(false)), "{v}");
    let (code, _) = s.json(Method::POST, "/estop/reset", json!({})).await;
    assert_eq!(code, 409, "not latched");
    assert_eq!(s.status().await["estop"]["latched"], false);
    // the e-stop's holds outlive its reset and the next trial: each robot until its resume
    let _id2 = s.start_small(&[]).await;
    s.wait_tick(2).await;
    let robots: Value = s.get("/robots").await.json().await.unwrap();
    assert!(held(&robots, "1") && held(&robots, "2"), "{robots}");
    for id in ["1", "2"] {
        let (code, v) = s
            .json(Method::POST, &format!("/robots/{id}/resume"), json!({}))
            .await;
        assert_eq!((code, v["held"].as_bool()), (200, Some(false)), "{v}");
    }
    let robots: Value = s.get("/robots").await.json().await.unwrap();
    assert!(!held(&robots, "1") && !held(&robots, "2"), "{robots}");
}

#[tokio::test]
async fn a_stream_client_that_stops_reading_resumes_on_the_newest_frame() {
    let s = Server::start_manual(0).await;
    let _id = s.start_small(&[]).await;
    s.advance_to_tick(5).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(&s.ws).await.unwrap();
    next_frame(&mut ws).await;
    // stop reading for 160 ticks (8 s at 20 Hz)
    let now = s.tick().await + 160;
    s.advance_to_tick(now).await;
    let t0 = Instant::now();
    let mut old = 0;
    loop {
        let f = advancing_frame(&s, &mut ws).await;
        if f["tick"].as_u64().unwrap() + 5 >= now {
            break;
        }
        old += 1;
        assert!(t0.elapsed() < Duration::from_secs(10), "no fresh frame");
    }
    // at most the frames in flight when it stopped are stale
    assert!(old <= 9, "{old} stale frames before a fresh one");
    // thinning and density-only frames
    let (mut thin, _) = tokio_tungstenite::connect_async(format!("{}?every=4", s.ws))
        .await
        .unwrap();
    next_frame(&mut thin).await; // the current frame at once
    for _ in 0..4 {
        let f = advancing_frame(&s, &mut thin).await;
        assert_eq!(f["tick"].as_u64().unwrap() % 4, 0, "{}", f["tick"]);
    }
    let (mut dens, _) = tokio_tungstenite::connect_async(format!("{}?fields=density", s.ws))
        .await
        .unwrap();
    next_frame(&mut dens).await;
    let f = advancing_frame(&s, &mut dens).await;
    assert_eq!(f["type"], "density", "{f}");
    assert!(f.get("agents").is_none());
    assert_eq!(f["density"]["n"], 32);
    match tokio_tungstenite::connect_async(format!("{}?every=0", s.ws)).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status().as_u16(), 422),
        other => panic!("{:?}", other.map(|_| ())),
    }
}

#[tokio::test]
async fn a_paused_trial_holds_its_tick_and_resumes_where_it_was() {
    let s = Server::start_manual(1).await;
    let id = s.start_small(&[]).await;
    s.advance_to_tick(5).await;
    let (code, v) = s
        .json(Method::POST, "/trials/current/pause", json!({}))
        .await;
    assert_eq!((code, v["paused"].as_bool()), (200, Some(true)), "{v}");
    let held = v["tick"].as_u64().unwrap();
    let st = s.status().await;
    assert_eq!(st["state"], "paused", "{st}");
    // 600 ms of the station's clock pass, a period at a time, each read back through the
    // trial: no tick fires
    for _ in 0..12 {
        s.clock.advance(s.period);
        let st = s.status().await;
        assert_eq!(
            st["tick"].as_u64().unwrap(),
            held,
            "time stands still: {st}"
        );
        assert_eq!(st["tick_rate_hz"], 0.0);
    }
    let (code, _) = s
        .json(Method::POST, &format!("/trials/{id}/pause"), json!({}))
        .await;
    assert_eq!(code, 409, "already paused");
    // a change while paused applies at once, at the held tick
    let (code, ack) = s
        .json(
            Method::PATCH,
            "/trials/current/params",
            json!({ "kp": 12.0 }),
        )
        .await;
    assert_eq!((code, ack["tick"].as_u64()), (200, Some(held)), "{ack}");
    let (mut ws, _) = tokio_tungstenite::connect_async(&s.ws).await.unwrap();
    assert_eq!(next_frame(&mut ws).await["paused"], true);
    drop(ws);
    let (code, v) = s
        .json(Method::POST, &format!("/trials/{id}/resume"), json!({}))
        .await;
    assert_eq!((code, v["paused"].as_bool()), (200, Some(false)), "{v}");
    s.advance_to_tick(held + 5).await;
    let st = s.status().await;
    assert_eq!(st["state"], "running");
    assert_eq!(st["params"]["kp"], 12.0);
    let (code, _) = s
        .json(Method::POST, "/trials/current/resume", json!({}))
        .await;
    assert_eq!(code, 409, "not paused");
    // stopping a paused trial works too
    let (code, _) = s
        .json(Method::POST, "/trials/current/pause", json!({}))
        .await;
    assert_eq!(code, 200);
    let (code, v) = s
        .json(Method::POST, &format!("/trials/{id}/stop"), json!({}))
        .await;
    assert_eq!(code, 200, "{v}");
    let events = std::fs::read_to_string(s.data.path().join(&id).join("events.jsonl")).unwrap();
    let kinds: Vec<String> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .map(|e| e["event"].as_str().unwrap_or("").to_string())
        .collect();
    for k in ["pause", "resume", "stop"] {
        assert!(kinds.iter().any(|x| x == k), "{k} in {kinds:?}");
    }
    // the metrics rows stay contiguous across the pause
    let metrics = std::fs::read_to_string(s.data.path().join(&id).join("metrics.csv")).unwrap();
    let ticks: Vec<u64> = metrics
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .collect();
    assert!(ticks.windows(2).all(|w| w[1] == w[0] + 1), "{ticks:?}");
    let (code, _) = s.json(Method::POST, "/trials/nope/pause", json!({})).await;
    assert_eq!(code, 404);
}
