//! `GET /api/v1/trials/{id}/replay`: a recorded trial as compact, downsampled frames for the
//! dashboard's replay (parsed by [`crate::recording::replay`] off the async runtime).
//!
//! 404 for an unknown trial; 422 (field `id`) for a recording that cannot be replayed (no
//! positions, a corrupt row); a recording cut by a killed process replays up to its last
//! complete frame with `partial: true`.

use std::path::PathBuf;

use axum::extract::{Path, RawQuery, State};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::ApiError;
use super::handle::StationError;
use super::state::AppState;
use crate::recording::replay::{self, Replay, ReplayError, MAX_FRAMES};
use crate::recording::schema::{self, TableSpec};
use crate::recording::RecordingFormat;

/// The desired density in force from a tick on.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub(crate) struct DesiredAt {
    pub tick: u64,
    /// The specification (modes with their trajectories; a mode's mean is where it is at
    /// t = 0, the trajectory is evaluated at the trial's time).
    #[schema(value_type = Object)]
    pub desired: crate::continuum::DesiredSpec,
}

/// The replay of one trial.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub(crate) struct TrialReplay {
    pub id: String,
    pub name: String,
    /// The trial has finished (its summary.json exists).
    pub complete: bool,
    /// The desired density at the start, then after each live change, by tick.
    pub desired: Vec<DesiredAt>,
    #[serde(flatten)]
    pub replay: Replay,
}

/// The desired densities of the recording in `dir` (its config.toml, then `set_desired` events).
fn desired_of(id: &str, dir: &std::path::Path) -> Vec<DesiredAt> {
    super::params::history(id, dir)
        .map(|h| {
            h.changes
                .into_iter()
                .filter_map(|c| {
                    Some(DesiredAt {
                        tick: c.tick,
                        desired: c.desired?,
                    })
                })
                .collect()
        })
        .unwrap_or_default()
}

fn unreplayable(message: impl std::fmt::Display) -> ApiError {
    ApiError::Invalid {
        field: "id".into(),
        message: format!("the recording cannot be replayed: {message}"),
    }
}

/// `max_frames=N` (1..=MAX_FRAMES) is the only query parameter.
fn max_frames(query: Option<&str>) -> Result<usize, ApiError> {
    let mut n = MAX_FRAMES;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        if k != "max_frames" {
            return Err(ApiError::Invalid {
                field: k.chars().take(64).collect(),
                message: "unknown query parameter (only max_frames)".into(),
            });
        }
        n = v
            .parse()
            .ok()
            .filter(|n| (1..=MAX_FRAMES).contains(n))
            .ok_or_else(|| ApiError::Invalid {
                field: "max_frames".into(),
                message: format!("must be an integer in 1..={MAX_FRAMES}"),
            })?;
    }
    Ok(n)
}

/// A recorded file of the trial; a file the recording lacks is a 422.
async fn recorded(s: &AppState, id: &str, name: &str) -> Result<PathBuf, ApiError> {
    match s.station.trial_file(id, name).await {
        Ok(p) => Ok(p),
        Err(StationError::NotFound { what: "file", .. }) => {
            Err(unreplayable(format!("it has no {name}")))
        }
        Err(e) => Err(e.into()),
    }
}

/// A recorded table of the trial, its Parquet or its CSV file; a table the recording lacks is
/// a 422 naming the CSV file.
async fn recorded_table(s: &AppState, id: &str, table: &TableSpec) -> Result<PathBuf, ApiError> {
    match recorded(s, id, table.file(RecordingFormat::Parquet)).await {
        Err(ApiError::Invalid { .. }) => recorded(s, id, table.file(RecordingFormat::Csv)).await,
        found => found,
    }
}

fn load(
    positions: PathBuf,
    metrics: PathBuf,
    config: PathBuf,
    max_frames: usize,
) -> Result<Replay, ReplayError> {
    let text = std::fs::read_to_string(&config).map_err(|e| ReplayError::Unreadable {
        file: "config.toml",
        reason: e.kind().to_string(),
    })?;
    let setup = replay::setup_of(&text)?;
    replay::load(&positions, &metrics, &setup, max_frames)
}

#[utoipa::path(get, path = "/api/v1/trials/{id}/replay",
    params(("id" = String, Path), ("max_frames" = Option<usize>, Query, description = "at most this many frames (1..=600, default 600), plus the last")),
    responses((status = 200, body = TrialReplay), (status = 404, body = super::error::Problem),
        (status = 422, body = super::error::Problem)))]
pub(crate) async fn trial_replay(
    State(s): State<AppState>,
    Path(id): Path<String>,
    RawQuery(query): RawQuery,
) -> Result<Json<TrialReplay>, ApiError> {
    let n = max_frames(query.as_deref())?;
    let detail = s.station.trial(&id).await?;
    let positions = recorded_table(&s, &id, &schema::POSITIONS).await?;
    let metrics = recorded_table(&s, &id, &schema::METRICS).await?;
    let config = recorded(&s, &id, "config.toml").await?;
    let dir = config.parent().map(std::path::Path::to_path_buf);
    let trial = detail.info.id.clone();
    let (replay, desired) = tokio::task::spawn_blocking(move || {
        let desired = dir.map(|d| desired_of(&trial, &d)).unwrap_or_default();
        load(positions, metrics, config, n).map(|r| (r, desired))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?
    .map_err(unreplayable)?;
    Ok(Json(TrialReplay {
        id: detail.info.id,
        name: detail.info.name,
        complete: detail.summary.is_some(),
        desired,
        replay,
    }))
}

/// The replay route (merged into the `/api/v1` router).
pub(crate) fn router() -> Router<AppState> {
    Router::new().route("/trials/{id}/replay", get(trial_replay))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_frames_query_is_checked() {
        assert_eq!(max_frames(None).unwrap(), MAX_FRAMES);
        assert_eq!(max_frames(Some("max_frames=20")).unwrap(), 20);
        for bad in [
            "max_frames=0",
            "max_frames=601",
            "max_frames=x",
            "max_frames",
        ] {
            let e = max_frames(Some(bad)).unwrap_err();
            assert!(
                matches!(&e, ApiError::Invalid { field, .. } if field == "max_frames"),
                "{bad}: {e}"
            );
        }
        let e = max_frames(Some("frames=2")).unwrap_err();
        assert!(matches!(&e, ApiError::Invalid { field, .. } if field == "frames"));
    }
}
