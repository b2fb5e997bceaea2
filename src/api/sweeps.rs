//! `GET /api/v1/sweeps`, `/sweeps/{id}`, `/sweeps/{id}/files/{name}` and
//! `/sweeps/{id}/trials/{index}/files/{name}`: the parameter sweeps kept under the station's
//! data root (a folder holding `sweep.json`), their table read live from the trials' folders,
//! their files and plots. `POST /sweeps` starts one on the station (headless trials of a
//! scenario preset, N at a time, in a thread of its own), `POST /sweeps/{id}/stop` lets its
//! running trials finish and starts no more.
//!
//! Nothing here shows the server's paths: a sweep is named by its folder, its scenario by the
//! scenario file's name, `sweep.json` is served with the scenario so named, errors with paths
//! inside the data root relative to it and other paths by their last component, and the
//! Slurm script (which holds absolute paths) is not served.

use std::collections::HashMap;
use std::path::{Path as FsPath, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{shown, ApiError, Problem};
use super::handle::{downloadable, safe_name};
use super::state::{parse_object, AppState};
use crate::sweep::{table, Axis, Row, SweepError, SweepRequest, SweepSpec};

/// Most varied keys, seeds, common overrides, parallel trials and trials of a sweep started
/// through the API.
pub(crate) const MAX_AXES: usize = 4;
pub(crate) const MAX_SEEDS: usize = 16;
pub(crate) const MAX_SETS: usize = 32;
pub(crate) const MAX_JOBS: usize = 8;
pub(crate) const MAX_TRIALS: usize = 256;

/// The sweeps this server started and runs: their stop flags by id.
#[derive(Debug, Default)]
pub struct Running(Mutex<HashMap<String, Arc<AtomicBool>>>);

impl Running {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<AtomicBool>>> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// `POST /sweeps`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StartSweep {
    /// A scenario from `GET /scenarios`.
    pub scenario: String,
    /// `KEY=V1,V2,...` or `KEY=START:STOP:STEP`, one per varied key.
    pub vary: Vec<String>,
    /// Seeds per combination.
    #[serde(default = "one")]
    pub seeds: usize,
    /// `KEY=VALUE` overrides of every trial.
    #[serde(default)]
    pub set: Vec<String>,
    /// Trials at a time.
    #[serde(default = "one")]
    pub jobs: usize,
}

fn one() -> usize {
    1
}

/// A sweep in the list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepInfo {
    /// The sweep's folder under the data root.
    pub id: String,
    /// The scenario's name (its file's, without the folder and `.toml`).
    pub scenario: String,
    /// Started by this server and running now (`POST /sweeps/{id}/stop` stops it).
    pub active: bool,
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

/// The sweep-level files that may be downloaded (not the Slurm script: it holds the
/// server's paths).
fn sweep_file(name: &str) -> bool {
    safe_name(name)
        && (matches!(name, "sweep.csv" | "sweep.json" | "scenario.toml") || name.ends_with(".png"))
}

/// The name of a scenario file: its stem.
fn scenario_name(path: &str) -> String {
    FsPath::new(path)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("scenario")
        .to_string()
}

/// `text` without the server's paths: those under `root` relative to it, other absolute
/// paths as their last component.
pub(crate) fn scrub(text: &str, root: &FsPath) -> String {
    let mut out = text.to_string();
    for r in [std::fs::canonicalize(root).ok(), Some(root.to_path_buf())]
        .into_iter()
        .flatten()
    {
        let r = r.display().to_string();
        if r.len() > 1 {
            out = out.replace(&format!("{r}/"), "").replace(&r, ".");
        }
    }
    out.split(' ')
        .map(|word| {
            let start = word.find('/').filter(|i| {
                word[..*i].chars().all(|c| "\"'([{<:=".contains(c))
                    && word[*i..].matches('/').count() > 1
            });
            match start {
                Some(i) => {
                    let path = &word[i..];
                    let end = path
                        .find(|c: char| "\"')]}>,;".contains(c))
                        .unwrap_or(path.len());
                    let last = path[..end].rsplit('/').next().unwrap_or("");
                    format!("{}{last}{}", &word[..i], &path[end..])
                }
                None => word.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn modified_ms(p: &FsPath) -> u64 {
    std::fs::metadata(p)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

fn detail(id: &str, dir: &FsPath, root: &FsPath, active: bool) -> Option<SweepDetail> {
    let spec = SweepSpec::read(dir).ok()?;
    let mut rows = table::rows(dir, &spec);
    for r in &mut rows {
        r.error = r.error.as_deref().map(|e| scrub(e, root));
    }
    let count = |s: &str| rows.iter().filter(|r| r.status == s).count();
    let files = super::handle::files_in(dir, sweep_file)?;
    let info = SweepInfo {
        id: id.to_string(),
        scenario: scenario_name(&spec.scenario),
        active,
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
        set: spec.set.iter().map(|v| scrub(v, root)).collect(),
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
        Err(ApiError::NotFound(format!("no sweep {}", shown(id))))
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
    let running = s.sweeps.clone();
    let mut out = blocking(move || {
        std::fs::read_dir(&root)
            .map(|rd| {
                rd.flatten()
                    .filter_map(|e| {
                        let id = e.file_name().into_string().ok()?;
                        let dir = sweep_dir(&root, &id).ok()?;
                        let active = running.lock().contains_key(&id);
                        detail(&id, &dir, &root, active).map(|d| d.info)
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
    let root = root(&s)?;
    let dir = sweep_dir(&root, &id)?;
    let id2 = id.clone();
    let active = s.sweeps.lock().contains_key(&id);
    blocking(move || detail(&id2, &dir, &root, active))
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::NotFound(format!("no sweep {}", shown(&id))))
}

async fn send_file(path: PathBuf, name: &str) -> Result<Response, ApiError> {
    let bytes = tokio::fs::read(&path)
        .await
        .map_err(|_| ApiError::NotFound(format!("file {} not found", shown(name))))?;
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
        return Err(ApiError::NotFound(format!(
            "file {} not found",
            shown(&name)
        )));
    }
    if name == "sweep.json" {
        // the specification with its scenario by name, not by the server's path
        let mut spec = blocking(move || SweepSpec::read(&dir))
            .await?
            .map_err(|_| {
                ApiError::NotFound(format!("sweep {} has no readable sweep.json", shown(&id)))
            })?;
        spec.scenario = scenario_name(&spec.scenario);
        let body =
            serde_json::to_vec_pretty(&spec).map_err(|e| ApiError::Internal(e.to_string()))?;
        return Ok(([(header::CONTENT_TYPE, "application/json")], body).into_response());
    }
    send_file(dir.join(&name), &name).await
}

#[utoipa::path(get, path = "/api/v1/sweeps/{id}/trials/{index}/files/{name}", operation_id = "sweep_trial_file",
    params(("id" = String, Path), ("index" = usize, Path), ("name" = String, Path, description = "a trial file: summary.json, metrics.csv, config.toml, sweep-trial.json, a .png, ...")),
    responses((status = 200, description = "the file"), (status = 404, body = super::error::Problem)))]
pub(crate) async fn trial_file(
    State(s): State<AppState>,
    Path((id, index, name)): Path<(String, usize, String)>,
) -> Result<Response, ApiError> {
    let dir = sweep_dir(&root(&s)?, &id)?;
    if !(downloadable(&name) || name == crate::sweep::runner::OUTCOME_FILE) {
        return Err(ApiError::NotFound(format!(
            "file {} not found",
            shown(&name)
        )));
    }
    let spec = blocking(move || SweepSpec::read(&dir).map(|s| (s, dir)))
        .await?
        .map_err(|_| {
            ApiError::NotFound(format!("sweep {} has no readable sweep.json", shown(&id)))
        })?;
    let (spec, dir) = spec;
    let t = spec
        .trials
        .get(index)
        .ok_or_else(|| ApiError::NotFound(format!("sweep {} has no trial {index}", shown(&id))))?;
    send_file(dir.join(&t.dir).join(&name), &name).await
}

fn bad(field: &str, message: impl Into<String>) -> ApiError {
    ApiError::Invalid {
        field: field.into(),
        message: message.into(),
    }
}

/// `KEY=...` with a dotted key of `[A-Za-z0-9_]`.
fn key_value(s: &str) -> Option<(&str, &str)> {
    let (k, v) = s.split_once('=')?;
    let key_ok = !k.is_empty()
        && k.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.');
    key_ok.then_some((k, v))
}

/// The request's own limits (what the OpenAPI document states), before the sweep is planned.
fn check_start(r: &StartSweep) -> Result<(), ApiError> {
    if !safe_name(&r.scenario) {
        return Err(bad("scenario", "a scenario name from GET /scenarios"));
    }
    if r.vary.is_empty() || r.vary.len() > MAX_AXES {
        return Err(bad("vary", format!("give 1..={MAX_AXES} varied keys")));
    }
    for (i, v) in r.vary.iter().enumerate() {
        if !key_value(v).is_some_and(|(_, vals)| !vals.is_empty() && !vals.contains('=')) {
            return Err(bad(
                &format!("vary[{i}]"),
                "KEY=V1,V2,... or KEY=START:STOP:STEP",
            ));
        }
    }
    if !(1..=MAX_SEEDS).contains(&r.seeds) {
        return Err(bad("seeds", format!("must be in 1..={MAX_SEEDS}")));
    }
    if r.set.len() > MAX_SETS {
        return Err(bad("set", format!("at most {MAX_SETS} overrides")));
    }
    if let Some(i) = r.set.iter().position(|v| key_value(v).is_none()) {
        return Err(bad(&format!("set[{i}]"), "KEY=VALUE"));
    }
    if !(1..=MAX_JOBS).contains(&r.jobs) {
        return Err(bad("jobs", format!("must be in 1..={MAX_JOBS}")));
    }
    Ok(())
}

/// A planning failure as a refusal: bad input is 422 naming what is wrong (without paths);
/// a configuration error is the varied keys' when it names one of them, else the overrides'.
fn plan_error(e: SweepError, root: &FsPath, r: &StartSweep) -> ApiError {
    let text = scrub(&e.to_string(), root);
    let varied = r
        .vary
        .iter()
        .filter_map(|v| key_value(v).map(|(k, _)| k))
        .any(|k| text.contains(k));
    let field = match &e {
        SweepError::Vary { .. } => "vary",
        SweepError::Config { .. } if varied => "vary",
        SweepError::Config { .. } => "set",
        SweepError::Arg { arg, .. } if arg == "--seeds" => "seeds",
        SweepError::Arg { .. } => "vary",
        _ => return ApiError::Internal(e.to_string()),
    };
    bad(field, text)
}

/// Plans the sweep `id` of `text` (scenario `name`) in a new folder under `root`; the
/// folder is removed again if the plan is refused.
fn plan(
    root: &FsPath,
    id: &str,
    name: &str,
    text: &str,
    r: &StartSweep,
) -> Result<(PathBuf, SweepSpec), ApiError> {
    let dir = root.join(id);
    std::fs::create_dir_all(&dir).map_err(|e| ApiError::Internal(e.to_string()))?;
    let source = dir.join(format!("{name}.toml"));
    let planned = std::fs::write(&source, text)
        .map_err(|e| ApiError::Internal(e.to_string()))
        .and_then(|()| {
            let req = SweepRequest {
                scenario: source.clone(),
                vary: r.vary.clone(),
                seeds: r.seeds,
                set: r.set.clone(),
                robots: None,
            };
            let spec = SweepSpec::resolve(&req).map_err(|e| plan_error(e, root, r))?;
            if spec.trials.len() > MAX_TRIALS {
                return Err(bad(
                    "vary",
                    format!(
                        "{} trials; a sweep started here has at most {MAX_TRIALS} (run larger ones with `swarmlab sweep`)",
                        spec.trials.len()
                    ),
                ));
            }
            crate::sweep::runner::prepare(&dir, &req).map_err(|e| plan_error(e, root, r))
        });
    match planned {
        Ok(spec) => Ok((dir, spec)),
        Err(e) => {
            let _ = std::fs::remove_dir_all(&dir);
            Err(e)
        }
    }
}

/// Runs the planned sweep in its own thread, then writes its table and plots.
fn run(
    dir: PathBuf,
    spec: SweepSpec,
    jobs: usize,
    id: String,
    running: Arc<Running>,
    stop: Arc<AtomicBool>,
) {
    std::thread::spawn(move || {
        let opts = crate::sweep::RunOptions {
            jobs,
            progress: false,
            stop,
        };
        match crate::sweep::run_sweep(&dir, &spec, &opts) {
            Ok(r) => {
                tracing::info!(sweep = %id, ran = r.ran, failed = r.failed.len(), "sweep finished")
            }
            Err(e) => tracing::warn!(sweep = %id, error = %e, "sweep ended early"),
        }
        if let Err(e) = crate::sweep::collect(&dir) {
            tracing::warn!(sweep = %id, error = %e, "sweep: table and plots not written");
        }
        running.lock().remove(&id);
    });
}

#[utoipa::path(post, path = "/api/v1/sweeps", request_body = StartSweep,
    description = "Starts a parameter sweep on the station: headless trials of the scenario, `jobs` at a time, in the background; `GET /sweeps/{id}` follows its table. Refused with 409 while a trial runs (the sweep would take the CPU the real-time loop needs) or another sweep started here runs.",
    responses(
        (status = 202, body = SweepInfo, description = "planned and started (`Location: /api/v1/sweeps/<id>`)",
            headers(("location" = String, description = "the sweep's URL"))),
        (status = 404, body = Problem, description = "no such scenario"),
        (status = 409, body = Problem, description = "a trial or another sweep runs"),
        (status = 422, body = Problem)))]
pub(crate) async fn start(
    State(s): State<AppState>,
    body: Bytes,
) -> Result<
    (
        StatusCode,
        [(header::HeaderName, String); 1],
        Json<SweepInfo>,
    ),
    ApiError,
> {
    let req: StartSweep = parse_object(&body)?;
    check_start(&req)?;
    let root = root(&s)?;
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis())
        .unwrap_or(0);
    let id: String = format!("sweep-{stamp}-{}", req.scenario)
        .chars()
        .take(128)
        .collect();
    let stop = {
        let mut running = s.sweeps.lock();
        if !running.is_empty() {
            return Err(ApiError::Conflict(
                "a sweep started here is running: stop it or wait for it".into(),
            ));
        }
        let stop = Arc::new(AtomicBool::new(false));
        running.insert(id.clone(), stop.clone());
        stop
    };
    match launch(&s, &root, &id, &req, stop).await {
        Ok(info) => Ok((
            StatusCode::ACCEPTED,
            [(header::LOCATION, format!("/api/v1/sweeps/{id}"))],
            Json(info),
        )),
        Err(e) => {
            s.sweeps.lock().remove(&id);
            Err(e)
        }
    }
}

/// Checks that no trial runs, plans the sweep and starts it.
async fn launch(
    s: &AppState,
    root: &FsPath,
    id: &str,
    req: &StartSweep,
    stop: Arc<AtomicBool>,
) -> Result<SweepInfo, ApiError> {
    let st = s.station.status().await;
    if st.state != "idle" {
        return Err(ApiError::Conflict(format!(
            "a trial is {}: a sweep would take the CPU its real-time loop needs",
            st.state
        )));
    }
    let text = s.station.scenario(&req.scenario).await?.toml;
    let (root, id, r) = (root.to_path_buf(), id.to_string(), req.clone());
    let (dir, spec, info) = blocking(move || {
        let (dir, spec) = plan(&root, &id, &r.scenario, &text, &r)?;
        let info = detail(&id, &dir, &root, true)
            .ok_or_else(|| ApiError::Internal(format!("sweep {id} planned but unreadable")))?;
        Ok::<_, ApiError>((dir, spec, info.info))
    })
    .await??;
    run(dir, spec, req.jobs, info.id.clone(), s.sweeps.clone(), stop);
    Ok(info)
}

#[utoipa::path(post, path = "/api/v1/sweeps/{id}/stop", params(("id" = String, Path)),
    description = "Starts no further trial of a sweep started here; the running ones finish (their table rows show it).",
    responses((status = 200, body = SweepInfo), (status = 404, body = Problem),
        (status = 409, body = Problem, description = "the sweep is not running on this server")))]
pub(crate) async fn stop(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SweepInfo>, ApiError> {
    let root = root(&s)?;
    let dir = sweep_dir(&root, &id)?;
    match s.sweeps.lock().get(&id) {
        Some(flag) => flag.store(true, Ordering::Relaxed),
        None => {
            return Err(ApiError::Conflict(format!(
                "sweep {} is not running on this server",
                shown(&id)
            )))
        }
    }
    let id2 = id.clone();
    blocking(move || detail(&id2, &dir, &root, true))
        .await?
        .map(|d| Json(d.info))
        .ok_or_else(|| ApiError::NotFound(format!("no sweep {}", shown(&id))))
}

/// The sweep routes (merged into the `/api/v1` router).
pub(crate) fn router() -> Router<AppState> {
    Router::new()
        .route("/sweeps", get(sweeps).post(start))
        .route("/sweeps/{id}/stop", post(stop))
        .route("/sweeps/{id}", get(sweep))
        .route("/sweeps/{id}/files/{name}", get(sweep_file_get))
        .route("/sweeps/{id}/trials/{index}/files/{name}", get(trial_file))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_scrubbed() {
        let root = FsPath::new("/srv/data/trials");
        assert_eq!(
            scrub("/srv/data/trials/sweep-1/t0003/summary.json: gone", root),
            "sweep-1/t0003/summary.json: gone"
        );
        assert_eq!(
            scrub("reading \"/home/lab/config/x.toml\": denied", root),
            "reading \"x.toml\": denied"
        );
        assert_eq!(scrub("control.kp=1/2 a/b", root), "control.kp=1/2 a/b");
    }

    #[test]
    fn sweep_requests_are_checked() {
        let ok = StartSweep {
            scenario: "monomodal-regulation".into(),
            vary: vec!["control.kp=10,20".into()],
            seeds: 1,
            set: vec!["sim.duration=1".into()],
            jobs: 1,
        };
        check_start(&ok).unwrap();
        for (bad, field) in [
            (
                StartSweep {
                    vary: vec![],
                    ..ok.clone()
                },
                "vary",
            ),
            (
                StartSweep {
                    vary: vec!["kp".into()],
                    ..ok.clone()
                },
                "vary[0]",
            ),
            (
                StartSweep {
                    seeds: 0,
                    ..ok.clone()
                },
                "seeds",
            ),
            (
                StartSweep {
                    jobs: 99,
                    ..ok.clone()
                },
                "jobs",
            ),
            (
                StartSweep {
                    set: vec!["=1".into()],
                    ..ok.clone()
                },
                "set[0]",
            ),
            (
                StartSweep {
                    scenario: "../x".into(),
                    ..ok.clone()
                },
                "scenario",
            ),
        ] {
            match check_start(&bad) {
                Err(ApiError::Invalid { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }

    #[test]
    fn only_sweep_files_are_served() {
        assert!(!sweep_file("sweep.sbatch"), "the Slurm script holds paths");
        assert_eq!(scenario_name("/abs/config/scenarios/mono.toml"), "mono");
        for ok in ["sweep.csv", "sweep.json", "sweep-heatmap.png"] {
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
