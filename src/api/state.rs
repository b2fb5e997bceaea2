//! What every handler shares: the [`AppState`] and strict parsing of JSON bodies.

use std::sync::atomic::AtomicUsize;
use std::sync::Arc;

use serde::de::DeserializeOwned;

use super::error::ApiError;
use super::handle::StationApi;

/// What every handler shares.
#[derive(Debug, Clone)]
pub struct AppState {
    pub station: Arc<dyn StationApi>,
    /// Connected WebSocket clients.
    pub clients: Arc<AtomicUsize>,
    /// The station's metrics registry.
    pub metrics: Arc<crate::obs::StationMetrics>,
    /// Whether requests need a bearer token.
    pub auth_required: bool,
    /// The OpenAPI document of this server (its security follows the token options).
    pub doc: Arc<serde_json::Value>,
    /// The parameter sweeps this server started and runs.
    pub sweeps: Arc<super::sweeps::Running>,
}

/// Parses a JSON body strictly, naming the field at fault.
pub fn parse_json<T: DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let v = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        // serde_json calls a wrong type for an enum (`{"law": 5}`) a syntax error; in a body
        // that is valid JSON it is a wrong value, named by its path
        if serde_json::from_slice::<serde::de::IgnoredAny>(body).is_ok() {
            ApiError::Invalid {
                field: crate::config::path_key(e.path(), "body"),
                message: e.into_inner().to_string(),
            }
        } else {
            ApiError::from_json(e)
        }
    })?;
    de.end()
        .map_err(|e| ApiError::BadRequest(format!("the request body is not valid JSON: {e}")))?;
    Ok(v)
}

/// As [`parse_json`] for a body that must be a JSON object (serde would otherwise take a
/// struct from a positional array).
pub fn parse_object<T: DeserializeOwned>(body: &[u8]) -> Result<T, ApiError> {
    let first = body.iter().find(|b| !b.is_ascii_whitespace());
    if first.is_some_and(|b| *b != b'{') {
        // still a 400 for what is not JSON at all
        serde_json::from_slice::<serde::de::IgnoredAny>(body).map_err(|e| {
            ApiError::BadRequest(format!("the request body is not valid JSON: {e}"))
        })?;
        return Err(ApiError::Invalid {
            field: "body".into(),
            message: "must be a JSON object".into(),
        });
    }
    parse_json(body)
}
