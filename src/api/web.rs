//! The dashboard's static assets, embedded at compile time and served at `/`.

use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;

const INDEX: &str = include_str!("../../web/index.html");
const APP_JS: &str = include_str!("../../web/app.js");
const STYLE: &str = include_str!("../../web/style.css");
const REPLAY_JS: &str = include_str!("../../web/replay.js");
const CAMERA_JS: &str = include_str!("../../web/camera.js");
const SWEEPS_JS: &str = include_str!("../../web/sweeps.js");

fn asset(ctype: &'static str, body: &'static str) -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, ctype),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
}

/// `/`, `/app.js`, `/replay.js`, `/camera.js`, `/sweeps.js`, `/style.css`.
pub fn router<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route(
            "/",
            get(|| async { asset("text/html; charset=utf-8", INDEX) }),
        )
        .route(
            "/index.html",
            get(|| async { asset("text/html; charset=utf-8", INDEX) }),
        )
        .route(
            "/app.js",
            get(|| async { asset("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/replay.js",
            get(|| async { asset("text/javascript; charset=utf-8", REPLAY_JS) }),
        )
        .route(
            "/camera.js",
            get(|| async { asset("text/javascript; charset=utf-8", CAMERA_JS) }),
        )
        .route(
            "/sweeps.js",
            get(|| async { asset("text/javascript; charset=utf-8", SWEEPS_JS) }),
        )
        .route(
            "/style.css",
            get(|| async { asset("text/css; charset=utf-8", STYLE) }),
        )
}
