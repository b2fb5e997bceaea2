//! `GET /api/v1/stream`: a WebSocket pushing the latest frame each tick as JSON.
//!
//! Each client has its own task reading a `watch` receiver, so it always gets the newest frame
//! and silently skips the ones it was too slow for; nothing it does can slow the loop or the
//! other clients. The density grid (every few ticks) is sent to a client once per refresh,
//! with the first frame after it, even if the frame that carried the refresh was skipped.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::response::Response;
use serde::Serialize;

use super::handle::{DensityGrid, Frame};
use super::routes::AppState;

/// A client that cannot take a frame within this long is dropped.
const SEND_TIMEOUT: Duration = Duration::from_secs(5);

/// The JSON of one frame on the wire: `{"type": "frame", ...Frame, "density": DensityGrid|null}`.
#[derive(Debug, Serialize)]
pub struct WireFrame<'a> {
    #[serde(rename = "type")]
    pub kind: &'static str,
    #[serde(flatten)]
    pub frame: &'a Frame,
    pub density: Option<&'a DensityGrid>,
}

/// Encodes `frame` for a client that last saw density refresh `last_seq`.
pub fn encode(frame: &Frame, last_seq: &mut u64) -> String {
    let density = frame.density.as_deref().filter(|d| d.seq != *last_seq);
    if let Some(d) = density {
        *last_seq = d.seq;
    }
    serde_json::to_string(&WireFrame {
        kind: "frame",
        frame,
        density,
    })
    .unwrap_or_default()
}

#[utoipa::path(get, path = "/api/v1/stream", responses(
    (status = 101, description = "WebSocket of per-tick JSON frames (see the Frame schema; plus `type: \"frame\"` and an optional `density` grid)")))]
pub async fn stream(State(s): State<AppState>, ws: WebSocketUpgrade) -> Response {
    ws.max_message_size(64 * 1024)
        .on_upgrade(move |socket| client(s, socket))
}

struct Count(Arc<std::sync::atomic::AtomicUsize>);

impl Drop for Count {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Frames between the one a client got last and the one it gets now, for the same trial.
fn skipped(prev: Option<(&Option<String>, u64)>, frame: &Frame) -> u64 {
    match prev {
        Some((trial, tick)) if *trial == frame.trial && frame.tick > tick => frame.tick - tick - 1,
        _ => 0,
    }
}

async fn client(s: AppState, mut socket: WebSocket) {
    let n = s.clients.fetch_add(1, Ordering::Relaxed) + 1;
    let _count = Count(s.clients.clone());
    s.metrics.ws_connects.inc();
    tracing::info!(clients = n, "stream client connected");
    let mut rx = s.station.subscribe();
    let mut last_seq = 0u64;
    // The current frame first, so a client sees the state at once.
    let first = rx.borrow_and_update().clone();
    let mut sent = (first.trial.clone(), first.tick);
    let mut why = "send failed or timed out";
    if send(&mut socket, encode(&first, &mut last_seq)).await {
        s.metrics.ws_frames_sent.inc();
        why = loop {
            tokio::select! {
                changed = rx.changed() => {
                    if changed.is_err() {
                        break "station stopped";
                    }
                    let frame: Arc<Frame> = rx.borrow_and_update().clone();
                    s.metrics.ws_frames_dropped.add(skipped(Some((&sent.0, sent.1)), &frame));
                    if !send(&mut socket, encode(&frame, &mut last_seq)).await {
                        break "send failed or timed out";
                    }
                    s.metrics.ws_frames_sent.inc();
                    sent = (frame.trial.clone(), frame.tick);
                }
                msg = socket.recv() => match msg {
                    Some(Ok(Message::Close(_))) | None => break "closed by the client",
                    Some(Err(_)) => break "connection error",
                    Some(Ok(_)) => {}
                },
            }
        };
    }
    tracing::info!(
        clients = s.clients.load(Ordering::Relaxed).saturating_sub(1),
        reason = why,
        "stream client disconnected"
    );
}

async fn send(socket: &mut WebSocket, text: String) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Text(text.into()))).await,
        Ok(Ok(()))
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skipped_frames_count_within_one_trial() {
        let f = |trial: Option<&str>, tick| Frame {
            trial: trial.map(str::to_string),
            tick,
            ..Frame::default()
        };
        let a = Some("a".to_string());
        assert_eq!(skipped(Some((&a, 10)), &f(Some("a"), 11)), 0);
        assert_eq!(skipped(Some((&a, 10)), &f(Some("a"), 14)), 3);
        assert_eq!(skipped(Some((&a, 10)), &f(Some("b"), 40)), 0);
        assert_eq!(skipped(Some((&a, 10)), &f(Some("a"), 10)), 0);
        assert_eq!(skipped(None, &f(Some("a"), 10)), 0);
    }
}
