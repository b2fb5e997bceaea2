//! Request guards in front of the API: the same-origin rule (a mutating request or a
//! WebSocket upgrade carrying an `Origin` other than `http://<Host>` is refused with 403, so
//! a page elsewhere cannot drive the station or read its stream: cross-site request forgery
//! and WebSocket hijacking) and the bearer token (with `http.token` set, every mutating
//! `/api/v1` request and, with `http.protect_stream`, the stream need
//! `Authorization: Bearer <token>`; browsers cannot set headers on a WebSocket, so the stream
//! also takes `?token=<token>`). Tokens are compared in constant time, as SHA-256 digests.
//!
//! No CORS headers are ever sent: the dashboard is served from the station's own origin.

use std::collections::HashMap;
use std::sync::Arc;

use axum::extract::{Query, Request, State};
use axum::http::{header, HeaderMap, Method, Uri};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::error::ApiError;
use crate::obs::StationMetrics;

/// The API prefix the guards apply to.
const API: &str = "/api/v1/";

/// What the guards enforce.
#[derive(Clone)]
pub struct Guard {
    token: Option<[u8; 32]>,
    protect_stream: bool,
    metrics: Arc<StationMetrics>,
}

impl std::fmt::Debug for Guard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Guard")
            .field("token", &self.token.map(|_| "<set>"))
            .field("protect_stream", &self.protect_stream)
            .finish()
    }
}

fn digest(s: &[u8]) -> [u8; 32] {
    Sha256::digest(s).into()
}

impl Guard {
    /// `token`: the bearer token, if the API requires one (an empty one counts as none).
    pub fn new(token: Option<&str>, protect_stream: bool, metrics: Arc<StationMetrics>) -> Self {
        Self {
            token: token
                .filter(|t| !t.is_empty())
                .map(|t| digest(t.as_bytes())),
            protect_stream,
            metrics,
        }
    }

    /// Whether requests need a token (reported as `auth_required` in `/status`).
    pub fn auth_required(&self) -> bool {
        self.token.is_some()
    }

    fn matches(&self, given: &str) -> bool {
        match &self.token {
            Some(t) => bool::from(digest(given.as_bytes()).ct_eq(t)),
            None => true,
        }
    }
}

fn mutating(m: &Method) -> bool {
    matches!(
        *m,
        Method::POST | Method::PUT | Method::PATCH | Method::DELETE
    )
}

/// The token of `Authorization: Bearer <token>`, if that header is given.
fn bearer(headers: &HeaderMap) -> Option<&str> {
    let v = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = v.trim().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
}

fn query_token(uri: &Uri) -> Option<String> {
    Query::<HashMap<String, String>>::try_from_uri(uri)
        .ok()
        .and_then(|Query(mut q)| q.remove("token"))
}

/// Whether the request's `Origin` (if any) is the station's own: `http://<Host>`.
pub fn same_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return true; // not from a browser page
    };
    let (Ok(origin), Some(Ok(host))) = (
        origin.to_str(),
        headers.get(header::HOST).map(|h| h.to_str()),
    ) else {
        return false;
    };
    origin
        .strip_prefix("http://")
        .is_some_and(|o| o.eq_ignore_ascii_case(host))
}

/// The middleware (`axum::middleware::from_fn_with_state(guard, guard::check)`).
pub async fn check(State(g): State<Guard>, req: Request, next: Next) -> Response {
    let path = req.uri().path();
    let api = path.starts_with(API);
    let stream = path == "/api/v1/stream";
    let write = api && mutating(req.method());
    if (write || stream) && !same_origin(req.headers()) {
        g.metrics.http_origin_refused.inc();
        tracing::warn!(method = %req.method(), path, origin = ?req.headers().get(header::ORIGIN), "refused a cross-origin request");
        return ApiError::Forbidden(
            "cross-origin request refused: the Origin is not this station".into(),
        )
        .into_response();
    }
    if g.token.is_some() && (write || (stream && g.protect_stream)) {
        let ok = match bearer(req.headers()) {
            Some(t) => g.matches(t),
            None if stream => query_token(req.uri()).is_some_and(|t| g.matches(&t)),
            None => false,
        };
        if !ok {
            g.metrics.http_auth_failures.inc();
            tracing::warn!(method = %req.method(), path, "refused a request without a valid bearer token");
            let what = if stream {
                "give `Authorization: Bearer <token>` or `?token=<token>`"
            } else {
                "give `Authorization: Bearer <token>`"
            };
            return ApiError::Unauthorized(format!("a valid bearer token is required: {what}"))
                .into_response();
        }
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, v.parse().unwrap());
        }
        h
    }

    #[test]
    fn origin_must_be_the_host_over_http() {
        assert!(same_origin(&headers(&[("host", "127.0.0.1:8080")])));
        assert!(same_origin(&headers(&[
            ("host", "127.0.0.1:8080"),
            ("origin", "http://127.0.0.1:8080")
        ])));
        for o in [
            "http://evil.example",
            "https://127.0.0.1:8080",
            "http://127.0.0.1:8081",
            "null",
        ] {
            assert!(
                !same_origin(&headers(&[("host", "127.0.0.1:8080"), ("origin", o)])),
                "{o}"
            );
        }
        assert!(!same_origin(&headers(&[("origin", "http://x")])));
    }

    #[test]
    fn bearer_tokens_compare_exactly() {
        let g = Guard::new(Some("0123456789abcdef"), true, Default::default());
        assert!(g.auth_required());
        assert!(g.matches("0123456789abcdef"));
        assert!(!g.matches("0123456789abcde"));
        assert!(!g.matches("0123456789abcdeF"));
        assert!(!g.matches(""));
        assert_eq!(
            bearer(&headers(&[("authorization", "bearer  abc ")])),
            Some("abc")
        );
        assert_eq!(bearer(&headers(&[("authorization", "Basic abc")])), None);
        let uri: Uri = "/api/v1/stream?x=1&token=a%2Bb".parse().unwrap();
        assert_eq!(query_token(&uri).as_deref(), Some("a+b"));
        assert!(!Guard::new(Some(""), true, Default::default()).auth_required());
        assert!(!format!("{g:?}").contains("0123"));
    }
}
