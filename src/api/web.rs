//! The dashboard's static assets (`web/`, with uPlot vendored under `web/vendor/` and its
//! licence), embedded at compile time and served at `/`.

use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

const HTML: &str = "text/html; charset=utf-8";
const JS: &str = "text/javascript; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";
const SVG: &str = "image/svg+xml";
const TEXT: &str = "text/plain; charset=utf-8";

/// Every asset: its path under `/`, content type and bytes.
pub(crate) const ASSETS: &[(&str, &str, &str)] = &[
    ("index.html", HTML, include_str!("../../web/index.html")),
    ("app.js", JS, include_str!("../../web/app.js")),
    ("arena.js", JS, include_str!("../../web/arena.js")),
    ("plots.js", JS, include_str!("../../web/plots.js")),
    ("controls.js", JS, include_str!("../../web/controls.js")),
    ("trials.js", JS, include_str!("../../web/trials.js")),
    ("ops.js", JS, include_str!("../../web/ops.js")),
    ("replay.js", JS, include_str!("../../web/replay.js")),
    ("sweeps.js", JS, include_str!("../../web/sweeps.js")),
    ("camera.js", JS, include_str!("../../web/camera.js")),
    ("style.css", CSS, include_str!("../../web/style.css")),
    ("favicon.svg", SVG, include_str!("../../web/favicon.svg")),
    // browsers that ignore <link rel=icon> ask for /favicon.ico; they take an SVG
    ("favicon.ico", SVG, include_str!("../../web/favicon.svg")),
    (
        "vendor/uPlot.iife.min.js",
        JS,
        include_str!("../../web/vendor/uPlot.iife.min.js"),
    ),
    (
        "vendor/uPlot.min.css",
        CSS,
        include_str!("../../web/vendor/uPlot.min.css"),
    ),
    (
        "vendor/uPlot.LICENSE",
        TEXT,
        include_str!("../../web/vendor/uPlot.LICENSE"),
    ),
];

/// The asset at `path` (without the leading `/`; empty is the page), if there is one.
pub(crate) fn asset(path: &str) -> Option<(&'static str, &'static str)> {
    let path = if path.is_empty() { "index.html" } else { path };
    ASSETS
        .iter()
        .find(|(p, _, _)| *p == path)
        .map(|(_, ctype, body)| (*ctype, *body))
}

fn serve(path: &str) -> Response {
    match asset(path) {
        Some((ctype, body)) => (
            [
                (header::CONTENT_TYPE, ctype),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            body,
        )
            .into_response(),
        None => (StatusCode::NOT_FOUND, "not found").into_response(),
    }
}

/// `/` and every asset of [`ASSETS`].
pub(crate) fn router<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route("/", get(|| async { serve("") }))
        .route(
            "/{file}",
            get(|Path(f): Path<String>| async move { serve(&f) }),
        )
        .route(
            "/vendor/{file}",
            get(|Path(f): Path<String>| async move { serve(&format!("vendor/{f}")) }),
        )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_script_and_style_the_page_names_is_embedded() {
        let (_, page) = asset("").unwrap();
        let mut named = 0;
        for attr in ["src=\"/", "href=\"/"] {
            for part in page.split(attr).skip(1) {
                let name = part.split('"').next().unwrap();
                assert!(
                    asset(name).is_some(),
                    "{name} is named by index.html but not embedded"
                );
                named += 1;
            }
        }
        assert!(named >= 12, "{named} assets named");
        assert!(asset("vendor/uPlot.LICENSE").unwrap().1.contains("MIT"));
        assert!(asset("../Cargo.toml").is_none());
        assert!(asset("nope.js").is_none());
    }
}
