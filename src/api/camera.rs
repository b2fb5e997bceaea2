//! The camera view over HTTP: `GET /api/v1/camera/frame.jpg` (the newest annotated frame,
//! `Cache-Control: no-store`) and `GET /api/v1/camera/stream` (MJPEG,
//! `multipart/x-mixed-replace`, each client at its own pace: it gets the newest frame and
//! skips the ones it was too slow for), plus the camera part of `GET /status`. Without the
//! `vision` feature or an image-producing camera both answer 404 problem JSON saying why.

use std::convert::Infallible;
use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

use super::error::{ApiError, Problem};
use super::state::AppState;
use crate::station::camera::view::{CameraView, ViewFrame};

/// MJPEG part boundary.
const BOUNDARY: &str = "swarmlab-frame";

pub use crate::model::CameraInfo;

impl CameraInfo {
    pub fn of(view: &CameraView, stalled: bool, stalls: u64) -> Self {
        let (view_fps, view_width) = view.rate_and_width();
        let c = view.counts();
        Self {
            view: view.available(),
            detail: view.unavailable_reason().map(str::to_string),
            view_fps,
            view_width,
            frames: c.published,
            dropped: c.dropped,
            stalled,
            stalls,
        }
    }
}

fn no_view(view: &CameraView) -> Option<ApiError> {
    view.unavailable_reason()
        .map(|r| ApiError::NotFound(format!("no camera view: {r}")))
}

#[utoipa::path(get, path = "/api/v1/camera/frame.jpg", responses(
    (status = 200, description = "the newest annotated camera frame (image/jpeg)"),
    (status = 404, body = Problem, description = "no camera view, and why"),
    (status = 503, body = Problem, description = "no frame yet")))]
pub(crate) async fn frame_jpg(State(s): State<AppState>) -> Result<Response, ApiError> {
    let view = s.station.camera_view();
    if let Some(e) = no_view(&view) {
        return Err(e);
    }
    let f = view.latest().ok_or_else(|| {
        ApiError::Unavailable("the camera has not produced a view frame yet".into())
    })?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/jpeg".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (
                header::HeaderName::from_static("x-frame-seq"),
                f.seq.to_string(),
            ),
        ],
        f.jpeg.clone(),
    )
        .into_response())
}

fn part(f: &ViewFrame) -> Bytes {
    let head = format!(
        "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\nX-Frame-Seq: {}\r\n\r\n",
        f.jpeg.len(),
        f.seq
    );
    let mut b = Vec::with_capacity(head.len() + f.jpeg.len() + 2);
    b.extend_from_slice(head.as_bytes());
    b.extend_from_slice(&f.jpeg);
    b.extend_from_slice(b"\r\n");
    Bytes::from(b)
}

#[utoipa::path(get, path = "/api/v1/camera/stream", operation_id = "camera_stream", responses(
    (status = 200, description = "MJPEG: multipart/x-mixed-replace of image/jpeg parts"),
    (status = 404, body = Problem, description = "no camera view, and why")))]
pub async fn stream(State(s): State<AppState>) -> Result<Response, ApiError> {
    let view = s.station.camera_view();
    if let Some(e) = no_view(&view) {
        return Err(e);
    }
    let rx = view.subscribe();
    // ends when the client goes (the body is dropped) or the view closes
    let parts =
        futures_util::stream::unfold((rx, view, true), |(mut rx, view, first)| async move {
            if !first {
                rx.changed().await.ok()?;
            }
            loop {
                if view.closed() {
                    return None;
                }
                let f: Option<Arc<ViewFrame>> = rx.borrow_and_update().clone();
                if let Some(f) = f {
                    return Some((Ok::<_, Infallible>(part(&f)), (rx, view, false)));
                }
                rx.changed().await.ok()?;
            }
        });
    Ok((
        [
            (
                header::CONTENT_TYPE,
                format!("multipart/x-mixed-replace; boundary={BOUNDARY}"),
            ),
            (header::CACHE_CONTROL, "no-store".to_string()),
        ],
        Body::from_stream(parts),
    )
        .into_response())
}

/// The camera routes (merged into the `/api/v1` router).
pub(crate) fn router() -> Router<AppState> {
    Router::new()
        .route("/camera/frame.jpg", get(frame_jpg))
        .route("/camera/stream", get(stream))
}
