//! The `/api/v1` handlers of trials, robots, parameters and the e-stop: thin functions that
//! parse and bound the request, call the [`StationApi`], and answer JSON (errors as problem
//! details). They are mounted in `app.rs`.

use std::sync::atomic::Ordering;

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, Problem};
use super::handle::*;
use super::state::{parse_object, AppState};
use crate::continuum::DesiredSpec;

type ApiResult<T> = Result<Json<T>, ApiError>;

/// `GET /health`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Health {
    pub status: String,
    pub version: String,
}

/// `PUT /trials/current/desired-density` (a `DesiredSpec`; documented shape only).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub(crate) struct DesiredDensityBody {
    /// `[{mean: [x, y], kappa: [kx, ky], weight: 1, trajectory: [{kind: "hold"|"line"|"orbit", ..}]}]`
    #[schema(value_type = Vec<Object>)]
    pub modes: Vec<serde_json::Value>,
}

#[utoipa::path(get, path = "/api/v1/health", responses((status = 200, body = Health)))]
pub async fn health() -> Json<Health> {
    Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

#[utoipa::path(get, path = "/api/v1/status", responses((status = 200, body = StationStatus)))]
pub async fn status(State(s): State<AppState>) -> Json<StationStatus> {
    let mut st = s.station.status().await;
    st.clients = s.clients.load(Ordering::Relaxed);
    st.auth_required = s.auth_required;
    Json(st)
}

#[utoipa::path(get, path = "/api/v1/scenarios", responses((status = 200, body = [ScenarioInfo])))]
pub async fn scenarios(State(s): State<AppState>) -> ApiResult<Vec<ScenarioInfo>> {
    Ok(Json(s.station.scenarios().await?))
}

#[utoipa::path(post, path = "/api/v1/trials", request_body = StartTrial, responses(
    (status = 201, body = TrialStarted), (status = 404, body = Problem),
    (status = 409, body = Problem), (status = 422, body = Problem)))]
pub(crate) async fn start_trial(
    State(s): State<AppState>,
    body: Bytes,
) -> Result<(StatusCode, Json<TrialStarted>), ApiError> {
    let req: StartTrial = parse_object(&body)?;
    Ok((StatusCode::CREATED, Json(s.station.start_trial(req).await?)))
}

#[utoipa::path(post, path = "/api/v1/trials/{id}/stop", params(("id" = String, Path)), responses(
    (status = 200, body = TrialStopped), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub(crate) async fn stop_trial(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<TrialStopped> {
    let id = if id == "current" {
        s.station
            .status()
            .await
            .trial
            .ok_or_else(|| ApiError::Conflict("no trial is running".into()))?
    } else {
        id
    };
    Ok(Json(s.station.stop_trial(&id).await?))
}

/// The trial id of a path, with `current` for the running trial.
async fn resolve(s: &AppState, id: String) -> Result<String, ApiError> {
    if id != "current" {
        return Ok(id);
    }
    s.station
        .status()
        .await
        .trial
        .ok_or_else(|| ApiError::Conflict("no trial is running".into()))
}

#[utoipa::path(post, path = "/api/v1/trials/{id}/pause", params(("id" = String, Path, description = "a trial id or `current`")),
    description = "Holds the running trial: robots are stopped, the swarm and time stand still, nothing is recorded; live changes apply at once. `status.state` is `paused`.",
    responses((status = 200, body = TrialPaused), (status = 404, body = Problem),
        (status = 409, body = Problem, description = "not running, or already paused")))]
pub(crate) async fn pause_trial(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<TrialPaused> {
    let id = resolve(&s, id).await?;
    Ok(Json(s.station.pause_trial(&id, true).await?))
}

#[utoipa::path(post, path = "/api/v1/trials/{id}/resume", params(("id" = String, Path, description = "a trial id or `current`")),
    responses((status = 200, body = TrialPaused), (status = 404, body = Problem),
        (status = 409, body = Problem, description = "not running, or not paused")))]
pub(crate) async fn resume_trial(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<TrialPaused> {
    let id = resolve(&s, id).await?;
    Ok(Json(s.station.pause_trial(&id, false).await?))
}

#[utoipa::path(get, path = "/api/v1/trials", responses((status = 200, body = [TrialInfo])))]
pub async fn trials(State(s): State<AppState>) -> ApiResult<Vec<TrialInfo>> {
    Ok(Json(s.station.trials().await?))
}

#[utoipa::path(get, path = "/api/v1/trials/{id}", params(("id" = String, Path)), responses(
    (status = 200, body = TrialDetail), (status = 404, body = Problem)))]
pub async fn trial(State(s): State<AppState>, Path(id): Path<String>) -> ApiResult<TrialDetail> {
    Ok(Json(s.station.trial(&id).await?))
}

#[utoipa::path(get, path = "/api/v1/trials/{id}/files/{name}",
    params(("id" = String, Path), ("name" = String, Path, description = "a table (metrics, positions, commands, timings, telemetry) as .csv or .parquet, summary.json, events.jsonl, links.jsonl, config.toml, annotation.json or a .png")),
    responses((status = 200, description = "the file"), (status = 404, body = Problem)))]
pub(crate) async fn trial_file(
    State(s): State<AppState>,
    Path((id, name)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    if !downloadable(&name) {
        return Err(ApiError::NotFound(format!("file {name:?} not found")));
    }
    let path = s.station.trial_file(&id, &name).await?;
    let bytes = tokio::fs::read(&path)
        .await
        .map_err(|_| ApiError::NotFound(format!("file {name:?} not found")))?;
    let ctype = file_type(&name).unwrap_or("application/octet-stream");
    let disposition = format!("attachment; filename=\"{id}-{name}\"");
    Ok((
        [
            (header::CONTENT_TYPE, ctype.to_string()),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        bytes,
    )
        .into_response())
}

fn invalid(e: crate::config::ConfigError) -> ApiError {
    match e {
        crate::config::ConfigError::Invalid { key, reason } => ApiError::Invalid {
            field: key,
            message: reason,
        },
        other => ApiError::Invalid {
            field: "body".into(),
            message: other.to_string(),
        },
    }
}

/// Checks a patch against the widest ranges of the table, before the station checks it
/// against the running trial's: what the OpenAPI document states is refused whether or not
/// a trial runs. Only `speed_limit` takes `null` (no limit), and a patch changes something.
pub(crate) fn check_patch(body: &[u8], p: &ParamsPatch) -> Result<(), ApiError> {
    if let Ok(serde_json::Value::Object(m)) = serde_json::from_slice::<serde_json::Value>(body) {
        for key in ["kp", "law", "bandwidth"] {
            if m.get(key).is_some_and(serde_json::Value::is_null) {
                return Err(ApiError::Invalid {
                    field: key.into(),
                    message: "must not be null (only speed_limit takes null: no limit)".into(),
                });
            }
        }
    }
    use crate::config::params::check_widest;
    for (name, v) in [("kp", p.kp), ("bandwidth", p.bandwidth)] {
        if let Some(x) = v {
            check_widest(name, name, x).map_err(invalid)?;
        }
    }
    if let Some(Some(x)) = p.speed_limit {
        check_widest("speed_limit", "speed_limit", x).map_err(invalid)?;
    }
    if *p == ParamsPatch::default() {
        return Err(ApiError::Invalid {
            field: "params".into(),
            message: "nothing to change: give kp, law, bandwidth or speed_limit".into(),
        });
    }
    Ok(())
}

#[utoipa::path(patch, path = "/api/v1/trials/current/params", request_body = ParamsPatch, responses(
    (status = 200, body = Applied), (status = 409, body = Problem, description = "no trial is running"),
    (status = 422, body = Problem)))]
pub(crate) async fn patch_params(State(s): State<AppState>, body: Bytes) -> ApiResult<Applied> {
    let p: ParamsPatch = parse_object(&body)?;
    check_patch(&body, &p)?;
    Ok(Json(s.station.patch_params(p).await?))
}

#[utoipa::path(put, path = "/api/v1/trials/current/desired-density",
    request_body = DesiredDensityBody,
    responses((status = 200, body = Applied), (status = 409, body = Problem, description = "no trial is running"),
        (status = 422, body = Problem)))]
pub(crate) async fn put_desired(State(s): State<AppState>, body: Bytes) -> ApiResult<Applied> {
    let spec: DesiredSpec = parse_object(&body)?;
    crate::config::params::check_desired(&spec).map_err(invalid)?;
    Ok(Json(s.station.put_desired(spec).await?))
}

#[utoipa::path(post, path = "/api/v1/token/check",
    description = "Changes nothing: answers 204 when the request's bearer token is accepted (or the station needs none) and 401 when it is missing or wrong, so a client can check its token before it acts.",
    responses((status = 204, description = "the token is accepted, or none is needed")))]
pub(crate) async fn token_check() -> StatusCode {
    StatusCode::NO_CONTENT
}

#[utoipa::path(get, path = "/api/v1/robots", responses((status = 200, body = [RobotInfo])))]
pub async fn robots(State(s): State<AppState>) -> Json<Vec<RobotInfo>> {
    Json(s.station.robots().await)
}

#[utoipa::path(post, path = "/api/v1/robots/{id}/stop", params(("id" = String, Path)), responses(
    (status = 200, body = RobotStopped), (status = 404, body = Problem)))]
pub(crate) async fn stop_robot(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<RobotStopped> {
    Ok(Json(s.station.stop_robot(&id).await?))
}

#[utoipa::path(post, path = "/api/v1/robots/{id}/resume", params(("id" = String, Path)), responses(
    (status = 200, body = RobotResumed), (status = 404, body = Problem),
    (status = 409, body = Problem, description = "the robot is not held, or the e-stop is latched")))]
pub(crate) async fn resume_robot(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> ApiResult<RobotResumed> {
    Ok(Json(s.station.resume_robot(&id).await?))
}

#[utoipa::path(post, path = "/api/v1/estop", security((), ("bearer" = [])),
    description = "Stops every robot at once, ends the running trial and latches (no trial starts, no robot resumes until `POST /estop/reset`). Needs no token (it only makes things safer); the Host and Origin checks still apply and the peer is logged.",
    responses((status = 200, body = EstopReport)))]
pub async fn estop(
    State(s): State<AppState>,
    req: axum::extract::Request,
) -> ApiResult<EstopReport> {
    let peer = req
        .extensions()
        .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
        .map(|c| c.0.to_string());
    Ok(Json(s.station.estop(peer).await?))
}

#[utoipa::path(post, path = "/api/v1/estop/reset", responses(
    (status = 200, body = EstopState), (status = 409, body = Problem, description = "not latched")))]
pub(crate) async fn estop_reset(State(s): State<AppState>) -> ApiResult<EstopState> {
    Ok(Json(s.station.estop_reset().await?))
}

/// The content type of a recording's or a sweep's file, by its extension.
pub(crate) fn file_type(name: &str) -> Option<&'static str> {
    match name.rsplit('.').next()? {
        "csv" => Some("text/csv; charset=utf-8"),
        "parquet" => Some("application/vnd.apache.parquet"),
        "json" => Some("application/json"),
        "jsonl" => Some("application/x-ndjson"),
        "toml" => Some("text/plain; charset=utf-8"),
        "png" => Some("image/png"),
        _ => None,
    }
}
