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
    #[error("malformed request body: {0}")]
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
    /// Any other refusal of the HTTP layer (405, 426, ...), with its status.
    #[error("{1}")]
    Http(StatusCode, String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<StationError> for ApiError {
    fn from(e: StationError) -> Self {
        match e {
            StationError::NotFound { .. } => Self::NotFound(e.to_string()),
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
            Self::Http(s, _) => *s,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The problem details for this error; internal errors get a generic detail.
    pub fn problem(&self) -> Problem {
        let status = self.status();
        let (kind, title) = match self {
            Self::BadRequest(_) => ("bad-request", "Malformed request"),
            Self::Invalid { .. } => ("invalid", "Invalid value"),
            Self::NotFound(_) => ("not-found", "Not found"),
            Self::Conflict(_) => ("conflict", "Conflict with the station's state"),
            Self::Unavailable(_) => ("unavailable", "Station unavailable"),
            Self::Unauthorized(_) => ("unauthorized", "Authentication required"),
            Self::Forbidden(_) => ("forbidden", "Forbidden"),
            Self::PayloadTooLarge(_) => ("payload-too-large", "Request body too large"),
            Self::UnsupportedMediaType(_) => ("unsupported-media-type", "Unsupported media type"),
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
        let path = e.path().to_string();
        let inner = e.into_inner();
        match inner.classify() {
            serde_json::error::Category::Data => Self::Invalid {
                field: if path == "." { "body".into() } else { path },
                message: inner.to_string(),
            },
            _ => Self::BadRequest(inner.to_string()),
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
        if matches!(self, Self::Unauthorized(_)) {
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer realm=\"swarmlab\""),
            );
        }
        r
    }
}
