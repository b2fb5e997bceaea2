//! API hardening over real HTTP and WebSocket on a port-0 loopback server: the bearer token
//! (mutating endpoints and the stream), the same-origin rule, no CORS headers, bodies and the
//! HTTP layer's refusals as problem JSON, clearing the speed limit, and `/metrics`.

#[path = "common/api.rs"]
mod api_common;
#[path = "common/prometheus.rs"]
mod prometheus_text;

use std::time::{Duration, Instant};

use api_common::Server;
use futures_util::StreamExt;
use reqwest::Method;
use serde_json::{json, Value};
use swarmlab::api::ApiOptions;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const TOKEN: &str = "s3cret-token-0123456789";

async fn with_token() -> Server {
    Server::start_with(
        0,
        ApiOptions {
            token: Some(TOKEN.into()),
            protect_stream: true,
            ..ApiOptions::default()
        },
        &[],
    )
    .await
}

/// A problem-details answer: its status, `type` and `detail`.
async fn problem(r: reqwest::Response) -> (u16, Value) {
    let code = r.status().as_u16();
    let ct = r.headers()["content-type"].to_str().unwrap().to_string();
    assert_eq!(ct, "application/problem+json", "status {code}");
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["status"].as_u64(), Some(u64::from(code)), "{v}");
    assert!(v["type"].as_str().unwrap().starts_with("/problems/"), "{v}");
    assert!(!v["detail"].as_str().unwrap().is_empty(), "{v}");
    (code, v)
}

/// Connects to the stream; `Err(status)` when the upgrade is refused.
async fn ws(url: &str, headers: &[(&'static str, &str)]) -> Result<(), u16> {
    let mut req = url.into_client_request().unwrap();
    for (k, v) in headers {
        req.headers_mut().insert(*k, v.parse().unwrap());
    }
    match tokio_tungstenite::connect_async(req).await {
        Ok((mut socket, _)) => {
            let first = tokio::time::timeout(Duration::from_secs(10), socket.next())
                .await
                .expect("a first frame");
            assert!(matches!(first, Some(Ok(_))), "{first:?}");
            Ok(())
        }
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => Err(r.status().as_u16()),
        Err(e) => panic!("websocket: {e}"),
    }
}

/// A POST with a chunked body over a raw socket; the whole answer as text.
async fn chunked_post(s: &Server, path: &str, body: &[u8]) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let host = s
        .base
        .trim_start_matches("http://")
        .trim_end_matches("/api/v1");
    let mut c = tokio::net::TcpStream::connect(host).await.unwrap();
    let head = format!("POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n");
    c.write_all(head.as_bytes()).await.unwrap();
    for chunk in body.chunks(8192) {
        // the server may answer and close before the whole body is sent
        if c.write_all(format!("{:x}\r\n", chunk.len()).as_bytes())
            .await
            .is_err()
            || c.write_all(chunk).await.is_err()
            || c.write_all(b"\r\n").await.is_err()
        {
            break;
        }
    }
    let _ = c.write_all(b"0\r\n\r\n").await;
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), c.read_to_end(&mut out)).await;
    String::from_utf8_lossy(&out).into_owned()
}

async fn metrics(s: &Server) -> std::collections::BTreeMap<String, f64> {
    let url = s.base.replace("/api/v1", "/metrics");
    let r = s.client.get(url).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/plain; version=0.0.4"));
    prometheus_text::parse(&r.text().await.unwrap()).unwrap()
}

#[tokio::test]
async fn token_guards_mutating_endpoints_and_the_stream() {
    let s = with_token().await;
    let start = json!({ "scenario": "monomodal-regulation", "overrides": ["grid.mesh=64", "agents.count=50", "sim.duration=1000"] });
    // no token, a wrong one, another scheme: 401 with WWW-Authenticate
    for auth in [
        None,
        Some("Bearer wrong-token-0123456789"),
        Some("Basic czNjcmV0"),
    ] {
        let mut req = s.client.post(s.url("/trials")).json(&start);
        if let Some(a) = auth {
            req = req.header("authorization", a);
        }
        let r = req.send().await.unwrap();
        assert!(
            r.headers()["www-authenticate"]
                .to_str()
                .unwrap()
                .starts_with("Bearer"),
            "{auth:?}"
        );
        let (code, p) = problem(r).await;
        assert_eq!(code, 401, "{auth:?}");
        assert_eq!(p["type"], "/problems/unauthorized");
        assert!(!p["detail"].as_str().unwrap().contains(TOKEN));
    }
    for (m, path) in [
        (Method::POST, "/estop/reset"),
        (Method::PATCH, "/trials/current/params"),
        (Method::PUT, "/trials/current/desired-density"),
        (Method::POST, "/robots/1/stop"),
        (Method::DELETE, "/trials"),
    ] {
        let r = s
            .client
            .request(m.clone(), s.url(path))
            .json(&json!({}))
            .send()
            .await
            .unwrap();
        assert_eq!(problem(r).await.0, 401, "{m} {path}");
    }
    // GET endpoints stay open and say that a token is needed
    for path in [
        "/health",
        "/status",
        "/trials",
        "/robots",
        "/scenarios",
        "/openapi.json",
    ] {
        assert_eq!(s.get(path).await.status().as_u16(), 200, "{path}");
    }
    let st: Value = s.get("/status").await.json().await.unwrap();
    assert_eq!(st["auth_required"], true);
    // the right token works
    let r = s
        .client
        .post(s.url("/trials"))
        .bearer_auth(TOKEN)
        .json(&start)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    // the stream: refused without (or with a wrong) token, open with the header or ?token=
    assert_eq!(ws(&s.ws, &[]).await, Err(401));
    assert_eq!(ws(&format!("{}?token=nope", s.ws), &[]).await, Err(401));
    ws(&format!("{}?token={TOKEN}", s.ws), &[]).await.unwrap();
    let bearer = format!("Bearer {TOKEN}");
    ws(&s.ws, &[("authorization", bearer.as_str())])
        .await
        .unwrap();
    let m = metrics(&s).await;
    assert!(m["swarmlab_http_auth_failures_total"] >= 10.0, "{m:?}");
    assert!(m["swarmlab_ws_connects_total"] >= 2.0, "{m:?}");
    let r = s
        .client
        .post(s.url("/estop"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
}

#[tokio::test]
async fn stream_can_stay_open_with_a_token() {
    let s = Server::start_with(
        0,
        ApiOptions {
            token: Some(TOKEN.into()),
            protect_stream: false,
            ..ApiOptions::default()
        },
        &[],
    )
    .await;
    ws(&s.ws, &[]).await.unwrap();
    // an e-stop only makes things safer: no token needed, and it latches
    let r = s.client.post(s.url("/estop")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["latched"], true);
    // but the reset needs the token
    let r = s.client.post(s.url("/estop/reset")).send().await.unwrap();
    assert_eq!(problem(r).await.0, 401);
    let r = s
        .client
        .post(s.url("/estop/reset"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    // a foreign origin is still refused, token or not
    let r = s
        .client
        .post(s.url("/estop"))
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(problem(r).await.0, 403);
}

#[tokio::test]
async fn hosts_outside_the_allow_list_are_refused() {
    let s = Server::start_with(
        0,
        ApiOptions {
            allowed_hosts: vec!["lab-pc.example".into()],
            ..ApiOptions::default()
        },
        &[],
    )
    .await;
    let port = s
        .base
        .rsplit(':')
        .next()
        .unwrap()
        .split('/')
        .next()
        .unwrap()
        .to_string();
    // DNS rebinding: a page on evil.example whose name now resolves to the station is
    // same-origin with itself, so only the Host tells
    let evil = format!("evil.example:{port}");
    for (m, path) in [
        (Method::PATCH, "/trials/current/params"),
        (Method::GET, "/status"),
        (Method::POST, "/estop"),
        (Method::GET, "/trials"),
    ] {
        let r = s
            .client
            .request(m.clone(), s.url(path))
            .header("host", &evil)
            .header("origin", format!("http://{evil}"))
            .json(&json!({"kp": 3.0}))
            .send()
            .await
            .unwrap();
        let (code, p) = problem(r).await;
        assert_eq!(code, 403, "{m} {path}");
        assert!(
            p["detail"].as_str().unwrap().contains("allowed_hosts"),
            "{p}"
        );
    }
    let r = s
        .client
        .get(s.url("/"))
        .header("host", &evil)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 403, "the dashboard too");
    // the loopback names and the configured host are answered
    for host in [
        format!("localhost:{port}"),
        format!("127.0.0.1:{port}"),
        format!("LAB-PC.example:{port}"),
    ] {
        let r = s
            .client
            .get(s.url("/status"))
            .header("host", &host)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 200, "{host}");
    }
    assert_eq!(
        ws(&s.ws, &[("host", evil.as_str())]).await,
        Err(403),
        "the stream"
    );
}

#[tokio::test]
async fn foreign_origins_are_refused_and_no_cors_headers_are_sent() {
    let s = Server::start().await;
    let host = s
        .base
        .trim_start_matches("http://")
        .trim_end_matches("/api/v1")
        .to_string();
    let own = format!("http://{host}");
    for origin in [
        "http://evil.example",
        "null",
        "https://evil.example",
        &format!("https://{host}"),
    ] {
        let r = s
            .client
            .post(s.url("/estop"))
            .header("origin", origin)
            .send()
            .await
            .unwrap();
        assert!(r.headers().get("access-control-allow-origin").is_none());
        let (code, p) = problem(r).await;
        assert_eq!(code, 403, "{origin}");
        assert_eq!(p["type"], "/problems/forbidden");
        // cross-site WebSocket hijacking
        assert_eq!(ws(&s.ws, &[("origin", origin)]).await, Err(403), "{origin}");
    }
    // the station's own origin, and no Origin at all (not a browser), are fine
    let r = s
        .client
        .post(s.url("/estop"))
        .header("origin", &own)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    ws(&s.ws, &[("origin", own.as_str())]).await.unwrap();
    ws(&s.ws, &[]).await.unwrap();
    // a GET from elsewhere is answered, but without CORS headers a browser will not hand it
    // to the foreign page; a preflight gets no permission either
    let r = s
        .client
        .get(s.url("/status"))
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers().get("access-control-allow-origin").is_none());
    let r = s
        .client
        .request(Method::OPTIONS, s.url("/trials"))
        .header("origin", "http://evil.example")
        .header("access-control-request-method", "POST")
        .send()
        .await
        .unwrap();
    assert!(!r.status().is_success());
    assert!(r.headers().get("access-control-allow-origin").is_none());
    assert!(r.headers().get("access-control-allow-methods").is_none());
    let m = metrics(&s).await;
    assert!(m["swarmlab_http_origin_refused_total"] >= 8.0, "{m:?}");
}

#[tokio::test]
async fn body_and_protocol_errors_are_problem_json() {
    let s = Server::start().await;
    // oversized, declared and chunked
    let big = format!("{{\"inline\": \"{}\"}}", "a".repeat(200_000));
    let r = s
        .client
        .post(s.url("/trials"))
        .header("content-type", "application/json")
        .body(big.clone())
        .send()
        .await
        .unwrap();
    let (code, p) = problem(r).await;
    assert_eq!(code, 413);
    assert_eq!(p["type"], "/problems/payload-too-large");
    // chunked, no Content-Length: refused while it is read
    let raw = chunked_post(&s, "/api/v1/trials", big.as_bytes()).await;
    assert!(raw.starts_with("HTTP/1.1 413"), "{raw}");
    assert!(raw.contains("application/problem+json"), "{raw}");
    assert!(raw.contains("/problems/payload-too-large"), "{raw}");
    // not JSON
    for ct in ["text/plain", "application/x-www-form-urlencoded"] {
        let r = s
            .client
            .post(s.url("/trials"))
            .header("content-type", ct)
            .body("{\"scenario\": \"monomodal-regulation\"}")
            .send()
            .await
            .unwrap();
        let (code, p) = problem(r).await;
        assert_eq!(code, 415, "{ct}");
        assert_eq!(p["type"], "/problems/unsupported-media-type");
    }
    // JSON syntax, a wrong method, a stream GET without the upgrade, an unknown page
    let r = s
        .client
        .post(s.url("/trials"))
        .header("content-type", "application/json")
        .body("{\"scenario\": ")
        .send()
        .await
        .unwrap();
    assert_eq!(problem(r).await.0, 400);
    let r = s.client.delete(s.url("/trials")).send().await.unwrap();
    assert!(r.headers()["allow"].to_str().unwrap().contains("POST"));
    assert_eq!(problem(r).await.0, 405);
    let (code, _) = problem(s.get("/stream").await).await;
    assert!((400..500).contains(&code), "{code}");
    let r = s
        .client
        .get(s.base.replace("/api/v1", "/no-such-page"))
        .send()
        .await
        .unwrap();
    assert_eq!(problem(r).await.0, 404);
}

#[tokio::test]
async fn speed_limit_is_set_kept_and_cleared() {
    let s = Server::start().await;
    let id = s.start_small(&[]).await;
    s.wait_tick(2).await;
    let patch = |body: Value| {
        let s = &s;
        async move {
            let (code, ack) = s
                .json(Method::PATCH, "/trials/current/params", body.clone())
                .await;
            assert_eq!(code, 200, "{body} -> {ack}");
            ack["tick"].as_u64().unwrap()
        }
    };
    let t1 = patch(json!({ "speed_limit": 0.5 })).await;
    let t2 = patch(json!({ "kp": 7.0 })).await;
    let t3 = patch(json!({ "speed_limit": null })).await;
    for bad in [
        json!({ "speed_limit": -1.0 }),
        json!({ "speed_limit": "fast" }),
        json!({}),
    ] {
        let (code, p) = s
            .json(Method::PATCH, "/trials/current/params", bad.clone())
            .await;
        assert_eq!(code, 422, "{bad} -> {p}");
    }
    let (code, _) = s
        .json(Method::POST, "/trials/current/stop", json!({}))
        .await;
    assert_eq!(code, 200);
    let text = std::fs::read_to_string(s.data.path().join(&id).join("events.jsonl")).unwrap();
    let sets: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|e| e["event"] == "set_params")
        .collect();
    assert_eq!(sets.len(), 3, "{text}");
    let at = |e: &Value| {
        (
            e["tick"].as_u64().unwrap(),
            e["detail"]["speed_limit"].clone(),
        )
    };
    assert_eq!(at(&sets[0]), (t1, json!(0.5)));
    assert_eq!(at(&sets[1]), (t2, json!(0.5)), "absent leaves it");
    assert_eq!(sets[1]["detail"]["kp"], json!(7.0));
    assert_eq!(at(&sets[2]), (t3, Value::Null), "null clears it");
    assert_eq!(sets[2]["detail"]["patch"]["speed_limit"], Value::Null);
    assert!(sets[1]["detail"]["patch"].get("speed_limit").is_none());
}

#[tokio::test]
async fn metrics_after_a_short_trial_with_four_robots() {
    let s = Server::start_with_robots(4).await;
    let (mut socket, _) = tokio_tungstenite::connect_async(s.ws.as_str())
        .await
        .unwrap();
    s.start_small(&[]).await;
    s.wait_tick(30).await;
    // frames keep coming to the open client (each after it read the one before: its pings
    // are answered as it reads)
    let mut texts = 0;
    while texts < 3 {
        let f = tokio::time::timeout(Duration::from_secs(10), socket.next())
            .await
            .unwrap();
        match f {
            Some(Ok(tokio_tungstenite::tungstenite::Message::Text(_))) => texts += 1,
            Some(Ok(_)) => {}
            other => panic!("{other:?}"),
        }
    }
    let t0 = Instant::now();
    let m = loop {
        let m = metrics(&s).await;
        let rtts = m
            .keys()
            .filter(|k| k.starts_with("swarmlab_robot_rtt_seconds{"))
            .count();
        if rtts == 4 || t0.elapsed() > Duration::from_secs(15) {
            break m;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let g = |k: &str| *m.get(k).unwrap_or_else(|| panic!("{k} missing: {m:?}"));
    assert!(g("swarmlab_ticks_total") >= 30.0);
    assert_eq!(g("swarmlab_trial_running"), 1.0);
    assert!(g("swarmlab_trial_tick") >= 30.0);
    assert_eq!(g("swarmlab_robots_configured"), 4.0);
    assert_eq!(g("swarmlab_robots_connected"), 4.0);
    assert!(g("swarmlab_robot_connects_total") >= 4.0);
    assert_eq!(g("swarmlab_ws_clients"), 1.0);
    assert!(g("swarmlab_ws_frames_sent_total") >= 3.0);
    assert!(g("swarmlab_ws_frames_dropped_total") >= 0.0);
    assert_eq!(g("swarmlab_trials_total{event=\"started\"}"), 1.0);
    assert!(g("swarmlab_tick_overruns_total") >= 0.0);
    assert_eq!(g("swarmlab_protocol_bad_lines_total"), 0.0);
    assert_eq!(
        g("swarmlab_protocol_rejected_total{reason=\"auth_failed\"}"),
        0.0
    );
    // histograms: every completed tick observed, buckets cumulative, latencies plausible
    let n = g("swarmlab_tick_latency_seconds_count");
    assert!(n >= 30.0 && n <= g("swarmlab_ticks_total"), "{n}");
    assert_eq!(g("swarmlab_tick_latency_seconds_bucket{le=\"+Inf\"}"), n);
    assert!(g("swarmlab_tick_latency_seconds_sum") > 0.0);
    assert!(g("swarmlab_tick_latency_seconds_sum") / n < 1.0);
    assert!(g("swarmlab_tick_compute_seconds_count") >= 30.0);
    assert!(
        g("swarmlab_tick_latency_seconds_bucket{le=\"0.001\"}")
            <= g("swarmlab_tick_latency_seconds_bucket{le=\"0.01\"}")
    );
    for id in 1..=4 {
        let rtt = g(&format!("swarmlab_robot_rtt_seconds{{robot=\"{id}\"}}"));
        assert!(rtt > 0.0 && rtt < 1.0, "robot {id}: {rtt}");
    }
}
