//! Request bodies and the HTTP layer's own refusals as problem details: a body over
//! [`BODY_LIMIT`] is 413 (before it is read, from `Content-Length`, or while it is read), a
//! non-empty body that is not JSON is 415, and every other error response that is not
//! already problem JSON (axum's plain-text rejections: 405, path or WebSocket-upgrade
//! refusals, its own 413) is rewritten into one, keeping its status and headers such as
//! `Allow`.

use axum::extract::Request;
use axum::http::{header, HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::{ApiError, PROBLEM_JSON};

/// Request bodies larger than this are refused with 413.
pub const BODY_LIMIT: usize = 64 * 1024;

/// Longest plain-text rejection taken over as a problem's detail.
const MAX_DETAIL: usize = 512;

fn has_body(h: &HeaderMap) -> bool {
    h.contains_key(header::TRANSFER_ENCODING)
        || h.get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.trim() != "0")
}

fn declared_length(h: &HeaderMap) -> Option<u64> {
    h.get(header::CONTENT_LENGTH)?
        .to_str()
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// `application/json` or `application/<something>+json`, with any parameters.
pub(crate) fn is_json(h: &HeaderMap) -> bool {
    let Some(ct) = h.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()) else {
        return false;
    };
    let mime = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    mime == "application/json" || (mime.starts_with("application/") && mime.ends_with("+json"))
}

/// Middleware: bounds and types request bodies, and turns error responses into problems.
pub async fn problems(req: Request, next: Next) -> Response {
    let writes = matches!(*req.method(), Method::POST | Method::PUT | Method::PATCH);
    if declared_length(req.headers()).is_some_and(|n| n > BODY_LIMIT as u64) {
        return ApiError::PayloadTooLarge(BODY_LIMIT).into_response();
    }
    if writes && has_body(req.headers()) && !is_json(req.headers()) {
        return ApiError::UnsupportedMediaType(
            "the request body must be JSON (Content-Type: application/json)".into(),
        )
        .into_response();
    }
    let path = req.uri().path().to_string();
    let res = next.run(req).await;
    let status = res.status();
    let problem = res
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()));
    if !(status.is_client_error() || status.is_server_error()) || problem {
        return res;
    }
    let (parts, body) = res.into_parts();
    let text = axum::body::to_bytes(body, MAX_DETAIL * 4)
        .await
        .unwrap_or_default();
    let mut detail: String = String::from_utf8_lossy(&text)
        .trim()
        .chars()
        .take(MAX_DETAIL)
        .collect();
    if detail.is_empty() {
        detail = status
            .canonical_reason()
            .unwrap_or("refused")
            .to_lowercase();
    }
    let err = match status.as_u16() {
        400 => ApiError::BadRequest(detail),
        404 => ApiError::NotFound(format!("no route {path}")),
        413 => ApiError::PayloadTooLarge(BODY_LIMIT),
        415 => ApiError::UnsupportedMediaType(detail),
        s if s >= 500 => ApiError::Internal(detail),
        _ => ApiError::Http(status, detail),
    };
    let mut out = err.into_response();
    for (k, v) in &parts.headers {
        if k != header::CONTENT_TYPE && k != header::CONTENT_LENGTH {
            out.headers_mut().insert(k.clone(), v.clone());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_content_types() {
        let h = |ct: &str| {
            let mut h = HeaderMap::new();
            h.insert(header::CONTENT_TYPE, ct.parse().unwrap());
            h
        };
        assert!(is_json(&h("application/json")));
        assert!(is_json(&h("Application/JSON; charset=utf-8")));
        assert!(is_json(&h("application/merge-patch+json")));
        assert!(!is_json(&h("text/plain")));
        assert!(!is_json(&h("application/x-www-form-urlencoded")));
        assert!(!is_json(&HeaderMap::new()));
    }
}
