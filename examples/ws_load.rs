//! WebSocket load tool: connects K clients to a running station's `/api/v1/stream`, reads for
//! S seconds and prints JSON: frames per client (min / median / max), bytes, disconnects and
//! connection failures. Used by `scripts/ws-load.sh`; loopback targets only.
//!
//! `cargo run --release --example ws_load -- --url ws://127.0.0.1:8080/api/v1/stream --clients 50 --seconds 60`

use std::time::{Duration, Instant};

use clap::Parser;
use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

#[derive(Debug, Parser)]
struct Args {
    /// The stream URL, e.g. ws://127.0.0.1:8080/api/v1/stream.
    #[arg(long)]
    url: String,
    #[arg(long, default_value_t = 50)]
    clients: usize,
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Bearer token, if the station protects the stream.
    #[arg(long)]
    token: Option<String>,
}

#[derive(Debug, Default, Clone, serde::Serialize)]
struct ClientResult {
    frames: u64,
    bytes: u64,
    /// The stream ended (or failed) before the time was up.
    disconnected: bool,
    /// The connection could not be opened.
    failed: Option<String>,
    /// Ticks between consecutive frames beyond 1 (frames this client skipped).
    skipped_ticks: u64,
}

async fn client(url: String, token: Option<String>, until: Instant) -> ClientResult {
    let mut r = ClientResult::default();
    let mut req = match url.into_client_request() {
        Ok(q) => q,
        Err(e) => {
            r.failed = Some(e.to_string());
            return r;
        }
    };
    if let Some(t) = token {
        if let Ok(v) = format!("Bearer {t}").parse() {
            req.headers_mut().insert("authorization", v);
        }
    }
    let mut socket = match tokio_tungstenite::connect_async(req).await {
        Ok((s, _)) => s,
        Err(e) => {
            r.failed = Some(e.to_string());
            return r;
        }
    };
    let mut last_tick: Option<(Option<String>, u64)> = None;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break;
        }
        match tokio::time::timeout(left, socket.next()).await {
            Err(_) => break, // time is up
            Ok(Some(Ok(Message::Text(t)))) => {
                r.frames += 1;
                r.bytes += t.len() as u64;
                if let Ok(v) = serde_json::from_str::<serde_json::Value>(&t) {
                    let trial = v["trial"].as_str().map(str::to_string);
                    let tick = v["tick"].as_u64().unwrap_or(0);
                    if let Some((lt, lk)) = &last_tick {
                        if *lt == trial && tick > lk + 1 {
                            r.skipped_ticks += tick - lk - 1;
                        }
                    }
                    last_tick = Some((trial, tick));
                }
            }
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(_))) | Ok(None) => {
                r.disconnected = true;
                break;
            }
        }
    }
    let _ = socket.close(None).await;
    r
}

fn stats(mut v: Vec<u64>) -> serde_json::Value {
    v.sort_unstable();
    let n = v.len();
    if n == 0 {
        return serde_json::json!({"min": 0, "median": 0, "max": 0});
    }
    serde_json::json!({"min": v[0], "median": v[n / 2], "max": v[n - 1]})
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let args = Args::parse();
    if !(args.seconds.is_finite() && args.seconds > 0.0) || args.clients == 0 {
        eprintln!("error: --clients must be >= 1 and --seconds a finite number > 0");
        std::process::exit(2);
    }
    let until = Instant::now() + Duration::from_secs_f64(args.seconds);
    let tasks: Vec<_> = (0..args.clients)
        .map(|_| tokio::spawn(client(args.url.clone(), args.token.clone(), until)))
        .collect();
    let mut results = Vec::new();
    for t in tasks {
        results.push(t.await.unwrap_or_else(|e| ClientResult {
            failed: Some(e.to_string()),
            ..ClientResult::default()
        }));
    }
    let connected: Vec<&ClientResult> = results.iter().filter(|r| r.failed.is_none()).collect();
    let frames: Vec<u64> = connected.iter().map(|r| r.frames).collect();
    let frames_total: u64 = frames.iter().sum();
    let bytes_total: u64 = connected.iter().map(|r| r.bytes).sum();
    let per_client = stats(frames);
    let median_rate = per_client["median"].as_f64().unwrap_or(0.0) / args.seconds;
    let out = serde_json::json!({
        "clients": args.clients,
        "seconds": args.seconds,
        "connected": connected.len(),
        "connect_failures": results.len() - connected.len(),
        "first_failure": results.iter().find_map(|r| r.failed.clone()),
        "disconnects": connected.iter().filter(|r| r.disconnected).count(),
        "frames_per_client": per_client,
        "frames_total": frames_total,
        "frame_rate_hz_median": median_rate,
        "skipped_ticks_per_client": stats(connected.iter().map(|r| r.skipped_ticks).collect()),
        "bytes_total": bytes_total,
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
}
