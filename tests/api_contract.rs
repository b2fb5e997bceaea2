//! The API's HTTP contract over real TCP: half-sent requests closed after the header and body
//! timeouts, every refusal problem JSON (hyper's own 400, 414 and 431 included, a missing
//! Host, long ids not echoed), the stream's latest-wins for a slow reader, the metrics' names,
//! the token check, and sweeps started through the API without the server's paths.

#[path = "common/api.rs"]
mod api_common;

use std::time::{Duration, Instant};

use api_common::Server;
use futures_util::StreamExt;
use serde_json::{json, Value};
use swarmlab::api::server::Limits;
use swarmlab::api::ApiOptions;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

fn addr(s: &Server) -> String {
    s.base
        .trim_start_matches("http://")
        .trim_end_matches("/api/v1")
        .to_string()
}

async fn quick() -> Server {
    Server::start_with(
        0,
        ApiOptions {
            limits: Limits {
                header_timeout: Duration::from_secs(1),
                body_timeout: Duration::from_secs(1),
            },
            ..ApiOptions::default()
        },
        &[],
    )
    .await
}

/// Sends `bytes` and reads until the server closes, at most `wait`: what it answered and
/// after how long it closed (`None`: still open).
async fn exchange(addr: &str, bytes: &[u8], wait: Duration) -> (String, Option<Duration>) {
    let mut c = TcpStream::connect(addr).await.unwrap();
    let t0 = Instant::now();
    c.write_all(bytes).await.unwrap();
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match tokio::time::timeout_at((t0 + wait).into(), c.read(&mut buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => {
                return (String::from_utf8_lossy(&out).into(), Some(t0.elapsed()))
            }
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
            Err(_) => return (String::from_utf8_lossy(&out).into(), None),
        }
    }
}

/// The status and problem JSON of a raw answer.
fn problem(answer: &str) -> (u16, Value) {
    let (head, body) = answer.split_once("\r\n\r\n").unwrap_or((answer, ""));
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: application/problem+json"),
        "not problem JSON: {head}"
    );
    let v: Value = serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body:?}"));
    assert_eq!(v["status"].as_u64(), Some(u64::from(status)), "{v}");
    (status, v)
}

#[tokio::test]
async fn half_sent_requests_are_closed_after_the_timeouts() {
    let s = quick().await;
    let a = addr(&s);
    let heads = [
        &b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n"[..],
        b"GET /api/v1/hea",
        b"",
    ];
    let runs = heads.map(|h| exchange(&a, h, Duration::from_secs(8)));
    for (i, (answer, closed)) in futures_util::future::join_all(runs)
        .await
        .into_iter()
        .enumerate()
    {
        let t = closed.unwrap_or_else(|| panic!("half-sent head {i} still open after 8 s"));
        assert!(
            t >= Duration::from_millis(900),
            "head {i} closed early: {t:?}"
        );
        assert!(answer.is_empty(), "head {i}: {answer}");
    }
    // a body that stops short: 408 problem JSON, and the connection ends
    let body = b"POST /api/v1/trials HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"scen";
    let (answer, closed) = exchange(&a, body, Duration::from_secs(8)).await;
    let t = closed.expect("a half-sent body is closed");
    assert!(t >= Duration::from_millis(900), "{t:?}");
    let (code, p) = problem(&answer);
    assert_eq!(code, 408, "{p}");
    assert!(
        p["detail"].as_str().unwrap().contains("did not arrive"),
        "{p}"
    );
    // a complete request on a kept-alive connection still works
    let r = s.get("/health").await;
    assert_eq!(r.status().as_u16(), 200);
}

#[tokio::test]
async fn every_refusal_of_the_http_layer_is_problem_json() {
    let s = quick().await;
    let a = addr(&s);
    let wait = Duration::from_secs(10);
    let get = |target: String, headers: String| {
        format!("GET {target} HTTP/1.1\r\n{headers}Connection: close\r\n\r\n").into_bytes()
    };
    let host = "Host: 127.0.0.1\r\n".to_string();
    // the Host header and `n` more fields
    let fields = |n: usize| {
        let more: String = (0..n).map(|i| format!("X-H{i}: 1\r\n")).collect();
        format!("{host}{more}")
    };
    let cases: Vec<(Vec<u8>, u16, &str)> = vec![
        // the middleware's limits
        (
            get(format!("/api/v1/{}", "x".repeat(9000)), host.clone()),
            414,
            "URI",
        ),
        (
            get("/api/v1/health".into(), fields(70)),
            431,
            "header fields",
        ),
        (get("/api/v1/health".into(), String::new()), 400, "Host"),
        (
            get("/api/v1/health".into(), format!("{host}{host}")),
            400,
            "Host",
        ),
        // hyper's own refusals, before any handler
        (
            get(format!("/api/v1/{}", "x".repeat(70_000)), host.clone()),
            414,
            "URI",
        ),
        (get("/api/v1/health".into(), fields(150)), 431, ""),
        (
            b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\nBad Header\r\n\r\n".to_vec(),
            400,
            "HTTP/1.1",
        ),
        (b"NOT A REQUEST\r\n\r\n".to_vec(), 400, ""),
    ];
    for (req, want, word) in cases {
        let (answer, _) = exchange(&a, &req, wait).await;
        let (code, p) = problem(&answer);
        assert_eq!(code, want, "{p}");
        assert!(p["detail"].as_str().unwrap().contains(word), "{want}: {p}");
    }
    // an unknown id is named, not echoed whole
    let id = "t".repeat(5000);
    let r = s.get(&format!("/trials/{id}")).await;
    assert_eq!(r.status().as_u16(), 404);
    let p: Value = r.json().await.unwrap();
    let d = p["detail"].as_str().unwrap();
    assert!(d.len() < 200 && d.contains("more characters"), "{d}");
    // a path parameter of the wrong type: 400 saying so, not "malformed request body"
    let r = s.get("/sweeps/x/trials/minus-one/files/summary.json").await;
    assert_eq!(r.status().as_u16(), 400);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let p: Value = r.json().await.unwrap();
    assert!(!p["detail"].as_str().unwrap().contains("body"), "{p}");
    // the stream without an upgrade: 400 naming the header, a bad query first 422
    let r = s.get("/stream").await;
    assert_eq!(r.status().as_u16(), 400);
    let r = s.get("/stream?every=0").await;
    assert_eq!(r.status().as_u16(), 422);
}

#[tokio::test]
async fn a_slow_stream_reader_gets_fresh_frames_not_a_backlog() {
    let s = Server::start().await;
    s.start_small(&[]).await;
    s.wait_tick(5).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(&s.ws).await.unwrap();
    let delay = Duration::from_secs(1);
    let period_ticks = 1; // one frame period at 20 Hz
    let delay_ticks = 20; // the reading delay at 20 Hz
    let mut last = 0;
    for round in 0..5 {
        tokio::time::sleep(delay).await;
        let frame = loop {
            let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
                .await
                .expect("a frame within 10 s")
                .expect("stream open")
                .unwrap();
            if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                break serde_json::from_str::<Value>(&t).unwrap();
            }
        };
        let tick = frame["tick"].as_u64().unwrap();
        let now = s.status().await["tick"].as_u64().unwrap();
        let stale = now.saturating_sub(tick);
        // the status read itself takes a moment: two ticks of slack
        assert!(
            stale <= delay_ticks + period_ticks + 2,
            "round {round}: the frame read is {stale} ticks old (tick {tick}, now {now})"
        );
        assert!(
            round == 0 || tick > last,
            "round {round}: no newer frame ({tick} after {last})"
        );
        last = tick;
    }
}

#[tokio::test]
async fn metrics_use_base_unit_names_and_count_trial_ends_by_state() {
    let s = Server::start().await;
    let body = s
        .client
        .get(s.base.replace("/api/v1", "/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(body.contains("swarmlab_tick_rate_hertz"), "{body}");
    assert!(body.contains("swarmlab_tick_target_rate_hertz"));
    assert!(!body.contains("_hz "), "an abbreviated unit: {body}");
    for end in ["completed", "stopped", "estopped", "failed", "interrupted"] {
        assert!(
            body.contains(&format!("swarmlab_trials_total{{event=\"{end}\"}}")),
            "{end}"
        );
    }
}

#[tokio::test]
async fn the_token_check_changes_nothing_and_says_whether_a_token_holds() {
    let token = "check-token-0123456789";
    let s = Server::start_with(
        0,
        ApiOptions {
            token: Some(token.into()),
            ..ApiOptions::default()
        },
        &[],
    )
    .await;
    let r = s.client.post(s.url("/token/check")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 401);
    let r = s
        .client
        .post(s.url("/token/check"))
        .bearer_auth("wrong")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);
    let r = s
        .client
        .post(s.url("/token/check"))
        .bearer_auth(token)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    // the document of a token station states the bearer scheme; an open one does not
    let doc: Value = s.get("/openapi.json").await.json().await.unwrap();
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());
    let open = Server::start().await;
    let doc: Value = open.get("/openapi.json").await.json().await.unwrap();
    assert!(
        doc["components"].get("securitySchemes").is_none(),
        "{}",
        doc["components"]
    );
    let r = open
        .client
        .post(open.url("/token/check"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
}

/// Waits until sweep `id` has `n` done trials.
async fn wait_done(s: &Server, id: &str, n: u64) -> Value {
    let t0 = Instant::now();
    loop {
        let v: Value = s.get(&format!("/sweeps/{id}")).await.json().await.unwrap();
        if v["done"].as_u64() == Some(n) && v["active"] == false {
            return v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "sweep not done: {v}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test]
async fn a_sweep_started_through_the_api_runs_and_shows_no_server_paths() {
    let s = Server::start().await;
    let root = s.data.path().display().to_string();
    let small = ["sim.duration=0.3", "grid.mesh=32", "agents.count=30"];
    let req =
        json!({"scenario": "monomodal-regulation", "vary": ["control.kp=10,20"], "set": small});
    // refused while a trial runs
    s.start_small(&[]).await;
    let (code, p) = s.json(reqwest::Method::POST, "/sweeps", req.clone()).await;
    assert_eq!(code, 409, "{p}");
    let (code, _) = s
        .json(reqwest::Method::POST, "/trials/current/stop", json!({}))
        .await;
    assert_eq!(code, 200);
    let (code, v) = s.json(reqwest::Method::POST, "/sweeps", req.clone()).await;
    assert_eq!(code, 202, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    assert_eq!(v["scenario"], "monomodal-regulation");
    let d = wait_done(&s, &id, 2).await;
    assert_eq!(d["trials"], 2);
    let list = s.get("/sweeps").await.text().await.unwrap();
    let spec = s
        .get(&format!("/sweeps/{id}/files/sweep.json"))
        .await
        .text()
        .await
        .unwrap();
    for text in [d.to_string(), list, spec] {
        assert!(!text.contains(&root), "a server path in {text}");
    }
    assert!(
        s.get(&format!("/sweeps/{id}/files/sweep.sbatch"))
            .await
            .status()
            .as_u16()
            == 404
    );
    // bad requests are named
    for (body, field) in [
        (
            json!({"scenario": "monomodal-regulation", "vary": []}),
            "vary",
        ),
        (
            json!({"scenario": "monomodal-regulation", "vary": ["control.kp"]}),
            "vary[0]",
        ),
        (
            json!({"scenario": "monomodal-regulation", "vary": ["control.nope=1,2"]}),
            "vary",
        ),
        (
            json!({"scenario": "monomodal-regulation", "vary": ["control.kp=1:1000:1"]}),
            "vary",
        ),
    ] {
        let (code, p) = s.json(reqwest::Method::POST, "/sweeps", body).await;
        assert_eq!((code, p["field"].as_str()), (422, Some(field)), "{p}");
    }
    let (code, _) = s
        .json(
            reqwest::Method::POST,
            "/sweeps",
            json!({"scenario": "nope", "vary": ["control.kp=1,2"]}),
        )
        .await;
    assert_eq!(code, 404);
    let (code, _) = s
        .json(
            reqwest::Method::POST,
            &format!("/sweeps/{id}/stop"),
            json!({}),
        )
        .await;
    assert_eq!(code, 409, "not running any more");
}
