//! The API's one error type: JSON problem details (RFC 9457 style) with the field at fault;
//! internal failures are logged and answered without their details.

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::model::StationError;

/// The `Content-Type` of every error body.
pub(crate) const PROBLEM_JSON: &str = "application/problem+json";

/// A problem details body.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    /// A URI-like identifier of the kind of problem, e.g. `/problems/invalid`.
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    /// The request field at fault, when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Everything an API handler can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// A request the server cannot take as sent (400): a malformed URL, header, query or
    /// JSON body; the message says which.
    #[error("{0}")]
    BadRequest(String),
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    Unavailable(String),
    /// A missing or wrong bearer token (401, with `WWW-Authenticate: Bearer`).
    #[error("{0}")]
    Unauthorized(String),
    /// A request from a foreign origin (403).
    #[error("{0}")]
    Forbidden(String),
    /// A request body over the limit (413).
    #[error("request body larger than {0} bytes")]
    PayloadTooLarge(usize),
    /// A body that is not JSON (415).
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// A request body that did not arrive in time (408).
    #[error("{0}")]
    Timeout(String),
    /// A request URI over the limit (414).
    #[error("the request URI is longer than {0} bytes")]
    UriTooLong(usize),
    /// Request header fields over the limit (431).
    #[error("{0}")]
    HeadersTooLarge(String),
    /// Any other refusal of the HTTP layer (405, 426, ...), with its status.
    #[error("{1}")]
    Http(StatusCode, String),
    #[error("internal error: {0}")]
    Internal(String),
}

/// Longest piece of a request (an id, a file name, a path) quoted back in a problem.
pub(crate) const MAX_SHOWN: usize = 64;

/// `s` quoted for a problem's detail: its first [`MAX_SHOWN`] characters, then how many more
/// there were.
pub(crate) fn shown(s: &str) -> String {
    let n = s.chars().count();
    if n <= MAX_SHOWN {
        format!("{s:?}")
    } else {
        let head: String = s.chars().take(MAX_SHOWN).collect();
        format!("{head:?}... ({} more characters)", n - MAX_SHOWN)
    }
}

impl From<StationError> for ApiError {
    fn from(e: StationError) -> Self {
        match e {
            StationError::NotFound { what, id } => {
                Self::NotFound(format!("{what} {} not found", shown(&id)))
            }
            StationError::Conflict(m) => Self::Conflict(m),
            StationError::Invalid { field, message } => Self::Invalid { field, message },
            StationError::Unavailable(m) => Self::Unavailable(m),
            StationError::Internal(m) => Self::Internal(m),
            StationError::Failed(m) => Self::Http(StatusCode::BAD_GATEWAY, m),
        }
    }
}

impl ApiError {
    pub fn status(&self) -> StatusCode {
        match self {
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::Invalid { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Timeout(_) => StatusCode::REQUEST_TIMEOUT,
            Self::UriTooLong(_) => StatusCode::URI_TOO_LONG,
            Self::HeadersTooLarge(_) => StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            Self::Http(s, _) => *s,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The problem details for this error; internal errors get a generic detail.
    pub fn problem(&self) -> Problem {
        let status = self.status();
        let (kind, title) = match self {
            Self::BadRequest(_) => ("bad-request", "Bad request"),
            Self::Invalid { .. } => ("invalid", "Invalid value"),
            Self::NotFound(_) => ("not-found", "Not found"),
            Self::Conflict(_) => ("conflict", "Conflict with the station's state"),
            Self::Unavailable(_) => ("unavailable", "Station unavailable"),
            Self::Unauthorized(_) => ("unauthorized", "Authentication required"),
            Self::Forbidden(_) => ("forbidden", "Forbidden"),
            Self::PayloadTooLarge(_) => ("payload-too-large", "Request body too large"),
            Self::UnsupportedMediaType(_) => ("unsupported-media-type", "Unsupported media type"),
            Self::Timeout(_) => ("request-timeout", "Request timeout"),
            Self::UriTooLong(_) => ("uri-too-long", "URI too long"),
            Self::HeadersTooLarge(_) => ("headers-too-large", "Request header fields too large"),
            Self::Http(s, _) => ("http", s.canonical_reason().unwrap_or("HTTP error")),
            Self::Internal(_) => ("internal", "Internal error"),
        };
        let (detail, field) = match self {
            Self::Invalid { field, message } => {
                (format!("{field}: {message}"), Some(field.clone()))
            }
            Self::Internal(_) => (
                "the station failed to carry out the request".to_string(),
                None,
            ),
            other => (other.to_string(), None),
        };
        Problem {
            kind: format!("/problems/{kind}"),
            title: title.into(),
            status: status.as_u16(),
            detail,
            field,
        }
    }

    /// Maps a JSON body error: syntax is 400, a wrong value is 422 naming its path.
    pub(crate) fn from_json(e: serde_path_to_error::Error<serde_json::Error>) -> Self {
        let field = crate::config::path_key(e.path(), "body");
        let inner = e.into_inner();
        match inner.classify() {
            serde_json::error::Category::Data => Self::Invalid {
                field,
                message: inner.to_string(),
            },
            _ => Self::BadRequest(format!("the request body is not valid JSON: {inner}")),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let Self::Internal(m) = &self {
            tracing::error!(error = %m, "api: internal error");
        }
        let p = self.problem();
        let body = serde_json::to_string(&p).unwrap_or_default();
        let mut r = (self.status(), [(header::CONTENT_TYPE, PROBLEM_JSON)], body).into_response();
        if matches!(self, Self::Timeout(_) | Self::PayloadTooLarge(_)) {
            // the rest of the body is not read: the connection ends with this answer
            r.headers_mut().insert(
                header::CONNECTION,
                header::HeaderValue::from_static("close"),
            );
        }
        if matches!(self, Self::Unauthorized(_)) {
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer realm=\"swarmlab\""),
            );
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_ids_are_not_echoed_whole() {
        let id = "x".repeat(5000);
        let e = ApiError::from(StationError::NotFound {
            what: "trial",
            id: id.clone(),
        });
        let d = e.problem().detail;
        assert!(d.len() < 200, "{d}");
        assert!(d.contains("4936 more characters"), "{d}");
        assert_eq!(shown("abc"), "\"abc\"");
    }

    #[test]
    fn an_empty_key_is_named_as_the_body() {
        #[derive(Debug, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Body {
            kp: f64,
        }
        for body in [&b"{\"\": 1}"[..], b"{\"kp\": 1, \"\": 2}"] {
            match crate::api::state::parse_json::<Body>(body) {
                Err(ApiError::Invalid { field, .. }) => assert_eq!(field, "body"),
                other => panic!("{other:?}"),
            }
        }
    }
}
