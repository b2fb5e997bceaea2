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

async fn client(s: AppState, mut socket: WebSocket) {
    s.clients.fetch_add(1, Ordering::Relaxed);
    let _count = Count(s.clients.clone());
    let mut rx = s.station.subscribe();
    let mut last_seq = 0u64;
    // The current frame first, so a client sees the state at once.
    let first = rx.borrow_and_update().clone();
    if !send(&mut socket, encode(&first, &mut last_seq)).await {
        return;
    }
    loop {
        tokio::select! {
            changed = rx.changed() => {
                if changed.is_err() {
                    break;
                }
                let frame: Arc<Frame> = rx.borrow_and_update().clone();
                if !send(&mut socket, encode(&frame, &mut last_seq)).await {
                    break;
                }
            }
            msg = socket.recv() => match msg {
                Some(Ok(Message::Close(_))) | Some(Err(_)) | None => break,
                Some(Ok(_)) => {}
            },
        }
    }
}

async fn send(socket: &mut WebSocket, text: String) -> bool {
    matches!(
        tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Text(text.into()))).await,
        Ok(Ok(()))
    )
}
