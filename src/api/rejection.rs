//! The request limits and the HTTP layer's own refusals as problem details.
//!
//! [`request_limits`], in front of everything: a URI over [`MAX_URI`] bytes is 414, more than
//! [`MAX_HEADERS`] header fields or [`MAX_HEADER_BYTES`] of them is 431, an HTTP/1.1 request
//! without exactly one valid `Host` is 400.
//!
//! [`problems`], behind the guards: a body over [`BODY_LIMIT`] is 413 (before it is read, from
//! `Content-Length`, or while it is read), a body not complete within the body timeout is 408
//! (and the connection is closed), a non-empty body that is not JSON is 415, and every other
//! error response that is not already problem JSON (axum's plain-text rejections: 405, path
//! or WebSocket-upgrade refusals, its own 413) is rewritten into one, keeping its status and
//! headers such as `Allow`.

use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{header, HeaderMap, Method, Version};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;

use super::error::{shown, ApiError, PROBLEM_JSON};
use super::server::Limits;

/// Request bodies larger than this are refused with 413.
pub const BODY_LIMIT: usize = 64 * 1024;
/// Longest request URI (414 beyond).
pub const MAX_URI: usize = 8 * 1024;
/// Most header fields of a request, and most bytes of them (431 beyond).
pub const MAX_HEADERS: usize = 64;
pub const MAX_HEADER_BYTES: usize = 16 * 1024;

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

/// Why a request is refused before anything else looks at it: its URI, its headers, its Host.
fn over_limits(req: &Request) -> Option<ApiError> {
    let uri = req.uri();
    let uri_len = uri.path_and_query().map_or(0, |p| p.as_str().len())
        + uri.authority().map_or(0, |a| a.as_str().len());
    if uri_len > MAX_URI {
        return Some(ApiError::UriTooLong(MAX_URI));
    }
    let h = req.headers();
    let bytes: usize = h.iter().map(|(k, v)| k.as_str().len() + v.len() + 4).sum();
    if h.len() > MAX_HEADERS || bytes > MAX_HEADER_BYTES {
        return Some(ApiError::HeadersTooLarge(format!(
            "the request has {} header fields of {bytes} bytes; at most {MAX_HEADERS} fields of {MAX_HEADER_BYTES} bytes in all",
            h.len()
        )));
    }
    let hosts = h.get_all(header::HOST).iter().count();
    let needs_host = req.version() >= Version::HTTP_11 && uri.authority().is_none();
    if hosts > 1 || (hosts == 0 && needs_host) {
        return Some(ApiError::BadRequest(format!(
            "the request has {hosts} Host headers: HTTP/1.1 needs exactly one (RFC 9112, section 3.2)"
        )));
    }
    if h.get(header::HOST)
        .is_some_and(|v| v.is_empty() || v.to_str().is_err())
    {
        return Some(ApiError::BadRequest(
            "the Host header is not a host name (visible ASCII, not empty)".into(),
        ));
    }
    None
}

/// Middleware in front of the guards: URI and header limits, the `Host` header.
pub async fn request_limits(req: Request, next: Next) -> Response {
    match over_limits(&req) {
        Some(e) => e.into_response(),
        None => next.run(req).await,
    }
}

/// Reads a whole request body, at most [`BODY_LIMIT`] bytes, within `deadline`.
async fn read_body(body: Body, deadline: Duration) -> Result<Bytes, ApiError> {
    let mut data = body.into_data_stream();
    let read = async move {
        let mut buf = Vec::new();
        while let Some(chunk) = data.next().await {
            let chunk = chunk.map_err(|e| {
                ApiError::BadRequest(format!("the request body could not be read: {e}"))
            })?;
            if buf.len() + chunk.len() > BODY_LIMIT {
                return Err(ApiError::PayloadTooLarge(BODY_LIMIT));
            }
            buf.extend_from_slice(&chunk);
        }
        Ok(Bytes::from(buf))
    };
    tokio::time::timeout(deadline, read)
        .await
        .unwrap_or_else(|_| {
            Err(ApiError::Timeout(format!(
                "the request body did not arrive within {} s",
                deadline.as_secs_f64()
            )))
        })
}

/// Middleware: bounds, times and types request bodies, and turns error responses into
/// problems.
pub async fn problems(State(limits): State<Limits>, req: Request, next: Next) -> Response {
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
    let req = if has_body(req.headers()) {
        let (parts, body) = req.into_parts();
        match read_body(body, limits.body_timeout).await {
            Ok(bytes) => Request::from_parts(parts, Body::from(bytes)),
            Err(e) => return e.into_response(),
        }
    } else {
        req
    };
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
        404 => ApiError::NotFound(format!("no route {}", shown(&path))),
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
