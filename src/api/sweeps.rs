//! `GET /api/v1/sweeps`, `/sweeps/{id}`, `/sweeps/{id}/files/{name}` and
//! `/sweeps/{id}/trials/{index}/files/{name}`: the parameter sweeps kept under the station's
//! data root (a folder holding `sweep.json`), their table read live from the trials' folders,
//! their files and plots.

use std::path::{Path as FsPath, PathBuf};

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::ApiError;
use super::handle::{downloadable, safe_name};
use super::state::AppState;
use crate::sweep::{table, Axis, Row, SweepSpec};

/// A sweep in the list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepInfo {
    /// The sweep's folder under the data root.
    pub id: String,
    pub scenario: String,
    /// The varied keys (the table's columns).
    pub keys: Vec<String>,
    pub seeds: usize,
    pub robots: Option<usize>,
    pub trials: usize,
    pub done: usize,
    pub failed: usize,
    /// Running now or interrupted.
    pub running: usize,
    pub pending: usize,
    /// Its files: sweep.csv, sweep.json, plots.
    pub files: Vec<String>,
    /// Last change of sweep.json or sweep.csv, ms since the epoch.
    pub(crate) modified_ms: u64,
}

/// One sweep with its specification and its table.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepDetail {
    #[serde(flatten)]
    pub info: SweepInfo,
    pub vary: Vec<Axis>,
    pub set: Vec<String>,
    pub rows: Vec<Row>,
}

/// The sweep-level files that may be downloaded.
fn sweep_file(name: &str) -> bool {
    safe_name(name)
        && (matches!(
            name,
            "sweep.csv" | "sweep.json" | "scenario.toml" | "sweep.sbatch"
        ) || name.ends_with(".png"))
}

fn modified_ms(p: &FsPath) -> u64 {
    std::fs::metadata(p)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

fn detail(id: &str, dir: &FsPath) -> Option<SweepDetail> {
    let spec = SweepSpec::read(dir).ok()?;
    let rows = table::rows(dir, &spec);
    let count = |s: &str| rows.iter().filter(|r| r.status == s).count();
    let files = super::handle::files_in(dir, sweep_file)?;
    let info = SweepInfo {
        id: id.to_string(),
        scenario: spec.scenario.clone(),
        keys: spec.vary.iter().map(|a| a.key.clone()).collect(),
        seeds: spec.seeds.len(),
        robots: spec.robots,
        trials: rows.len(),
        done: count("done"),
        failed: count("failed"),
        running: count("running"),
        pending: count("pending"),
        files,
        modified_ms: modified_ms(&dir.join("sweep.json")).max(modified_ms(&dir.join("sweep.csv"))),
    };
    Some(SweepDetail {
        info,
        vary: spec.vary,
        set: spec.set,
        rows,
    })
}

fn root(s: &AppState) -> Result<PathBuf, ApiError> {
    s.station
        .data_root()
        .ok_or_else(|| ApiError::NotFound("this station keeps no recordings".into()))
}

/// The folder of sweep `id`, or 404.
fn sweep_dir(root: &FsPath, id: &str) -> Result<PathBuf, ApiError> {
    let dir = root.join(id);
    if safe_name(id) && dir.join("sweep.json").is_file() {
        Ok(dir)
    } else {
        Err(ApiError::NotFound(format!("no sweep {id:?}")))
    }
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))
}

#[utoipa::path(get, path = "/api/v1/sweeps", responses((status = 200, body = [SweepInfo])))]
pub async fn sweeps(State(s): State<AppState>) -> Result<Json<Vec<SweepInfo>>, ApiError> {
    let root = root(&s)?;
    let mut out = blocking(move || {
        std::fs::read_dir(&root)
            .map(|rd| {
                rd.flatten()
                    .filter_map(|e| {
                        let id = e.file_name().into_string().ok()?;
                        let dir = sweep_dir(&root, &id).ok()?;
                        detail(&id, &dir).map(|d| d.info)
                    })
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default()
    })
    .await?;
    out.sort_by(|a, b| b.modified_ms.cmp(&a.modified_ms).then(a.id.cmp(&b.id)));
    Ok(Json(out))
}

#[utoipa::path(get, path = "/api/v1/sweeps/{id}", params(("id" = String, Path)), responses(
    (status = 200, body = SweepDetail), (status = 404, body = super::error::Problem)))]
pub async fn sweep(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SweepDetail>, ApiError> {
    let dir = sweep_dir(&root(&s)?, &id)?;
    let id2 = id.clone();
    blocking(move || detail(&id2, &dir))
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::NotFound(format!("no sweep {id:?}")))
}

async fn send_file(path: PathBuf, name: &str) -> Result<Response, ApiError> {
    let bytes = tokio::fs::read(&path)
        .await
        .map_err(|_| ApiError::NotFound(format!("file {name:?} not found")))?;
    let ctype = super::routes::file_type(name).unwrap_or("text/plain; charset=utf-8");
    Ok(([(header::CONTENT_TYPE, ctype)], bytes).into_response())
}

#[utoipa::path(get, path = "/api/v1/sweeps/{id}/files/{name}",
    params(("id" = String, Path), ("name" = String, Path, description = "sweep.csv, sweep.json, scenario.toml, sweep.sbatch or a .png")),
    responses((status = 200, description = "the file"), (status = 404, body = super::error::Problem)))]
pub(crate) async fn sweep_file_get(
    State(s): State<AppState>,
    Path((id, name)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let dir = sweep_dir(&root(&s)?, &id)?;
    if !sweep_file(&name) {
        return Err(ApiError::NotFound(format!("file {name:?} not found")));
    }
    send_file(dir.join(&name), &name).await
}

#[utoipa::path(get, path = "/api/v1/sweeps/{id}/trials/{index}/files/{name}",
    params(("id" = String, Path), ("index" = usize, Path), ("name" = String, Path, description = "a trial file: summary.json, metrics.csv, config.toml, sweep-trial.json, a .png, ...")),
    responses((status = 200, description = "the file"), (status = 404, body = super::error::Problem)))]
pub(crate) async fn trial_file(
    State(s): State<AppState>,
    Path((id, index, name)): Path<(String, usize, String)>,
) -> Result<Response, ApiError> {
    let dir = sweep_dir(&root(&s)?, &id)?;
    if !(downloadable(&name) || name == crate::sweep::runner::OUTCOME_FILE) {
        return Err(ApiError::NotFound(format!("file {name:?} not found")));
    }
    let spec = blocking(move || SweepSpec::read(&dir).map(|s| (s, dir)))
        .await?
        .map_err(|e| ApiError::NotFound(e.to_string()))?;
    let (spec, dir) = spec;
    let t = spec
        .trials
        .get(index)
        .ok_or_else(|| ApiError::NotFound(format!("sweep {id:?} has no trial {index}")))?;
    send_file(dir.join(&t.dir).join(&name), &name).await
}

/// The sweep routes (merged into the `/api/v1` router).
pub(crate) fn router() -> Router<AppState> {
    Router::new()
        .route("/sweeps", get(sweeps))
        .route("/sweeps/{id}", get(sweep))
        .route("/sweeps/{id}/files/{name}", get(sweep_file_get))
        .route("/sweeps/{id}/trials/{index}/files/{name}", get(trial_file))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_sweep_files_are_served() {
        for ok in [
            "sweep.csv",
            "sweep.json",
            "sweep-heatmap.png",
            "sweep.sbatch",
        ] {
            assert!(sweep_file(ok), "{ok}");
        }
        for bad in [
            "../sweep.csv",
            ".hidden.png",
            "notes.txt",
            "scenario.toml/x",
        ] {
            assert!(!sweep_file(bad), "{bad}");
        }
    }
}
