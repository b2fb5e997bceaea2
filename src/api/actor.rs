//! [`ActorStation`]: the [`StationApi`] of the actix station. Each method is a message to
//! the `Trial` supervisor (`src/station/trial_api.rs`) and an awaited reply; trial history
//! and downloads are read from the recordings under `station.data_root`; `subscribe` hands
//! out the `watch` channel the supervisor publishes one frame per tick into.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use actix::prelude::*;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use super::actor_checks::robot_infos;
pub(super) use super::actor_checks::{config_error, robot_id};
pub use super::actor_checks::{refuse_station_keys, validate_patch, STATION_SECTIONS};
use super::camera::CameraInfo;
use super::handle::*;
use super::scenarios;
use crate::config::Config;
use crate::continuum::DesiredSpec;
use crate::station::live_check;
use crate::station::metrics::GetMetrics;
use crate::station::trial::{StartTrial as StartRecording, Trial};
use crate::station::trial_api::{
    ApiDesired, ApiPatch, ApiPause, ApiSnapshot, ApiStatus, ApiStop, Estop, GetScratch,
    InstallFrames, PrepareTrial, ResumeRobot, StopRobot,
};
use crate::station::GetCameraView;

/// The largest swarm a live trial accepts.
pub const MAX_LIVE_AGENTS: usize = 100_000;
/// How long a message to the supervisor may take.
const REPLY_TIMEOUT: Duration = Duration::from_secs(10);

/// Metadata written as `trial.json` when a trial starts (marks a trial directory).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrialMeta {
    id: String,
    name: String,
    started_ms: u64,
}

/// The operator API's view of a running actix station; cheap to clone.
#[derive(Debug, Clone)]
pub struct ActorStation {
    pub(super) trial: Addr<Trial>,
    pub(super) base: Arc<Config>,
    pub(super) scenarios_dir: PathBuf,
    pub(super) data_root: PathBuf,
    frames: watch::Receiver<Arc<Frame>>,
    metrics: Arc<crate::obs::StationMetrics>,
    start_lock: Arc<tokio::sync::Mutex<()>>,
    /// Live changes one at a time: each is checked and applied before the next is checked.
    live_lock: Arc<tokio::sync::Mutex<()>>,
    /// The e-stop latch.
    pub(super) estop: Arc<std::sync::Mutex<EstopState>>,
    /// Motor calibrations running or done.
    pub(super) jobs: Arc<super::jobs::Jobs>,
    camera: crate::station::camera_view::CameraView,
}

pub(super) fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

pub(super) fn internal(e: impl std::fmt::Display) -> StationError {
    StationError::Internal(e.to_string())
}

impl ActorStation {
    /// Connects to the supervisor `trial` of a station started with `base`; trials are
    /// recorded under `base.station.data_root`, presets come from `scenarios_dir`.
    pub async fn connect(
        trial: Addr<Trial>,
        base: Config,
        scenarios_dir: impl Into<PathBuf>,
    ) -> Result<Self, StationError> {
        let (tx, frames) = watch::channel(Arc::new(Frame::default()));
        let metrics = match tokio::time::timeout(REPLY_TIMEOUT, trial.send(GetMetrics)).await {
            Ok(Ok(m)) => m,
            _ => {
                return Err(StationError::Unavailable(
                    "the station did not answer".into(),
                ))
            }
        };
        let camera = match tokio::time::timeout(REPLY_TIMEOUT, trial.send(GetCameraView)).await {
            Ok(Ok(v)) => v,
            _ => {
                return Err(StationError::Unavailable(
                    "the station did not answer".into(),
                ))
            }
        };
        let scenarios_dir: PathBuf = scenarios_dir.into();
        if !scenarios_dir.is_dir() {
            tracing::warn!(dir = %scenarios_dir.display(), "no scenario directory: only the built-in and uploaded scenarios are offered");
        }
        let me = Self {
            metrics,
            trial,
            data_root: PathBuf::from(&base.station.data_root),
            base: Arc::new(base),
            scenarios_dir,
            frames,
            start_lock: Arc::new(tokio::sync::Mutex::new(())),
            live_lock: Arc::new(tokio::sync::Mutex::new(())),
            estop: Default::default(),
            jobs: Default::default(),
            camera,
        };
        me.ask(InstallFrames(tx)).await?;
        Ok(me)
    }

    pub(super) fn estop_state(&self) -> EstopState {
        self.estop.lock().map(|e| e.clone()).unwrap_or_default()
    }

    /// Tries a live change on a scratch copy of the running controller (off the runtime),
    /// then hands it to the trial; one change at a time.
    async fn live_change<M>(
        &self,
        change: live_check::Change,
        msg: M,
    ) -> Result<Applied, StationError>
    where
        M: Message<Result = Result<Applied, StationError>> + Send + 'static,
        Trial: Handler<M>,
    {
        let _one = self.live_lock.lock().await;
        let scratch = self.ask::<GetScratch>(GetScratch).await??;
        tokio::task::spawn_blocking(move || live_check::check(&scratch, &change))
            .await
            .map_err(internal)??;
        self.ask(msg).await?
    }

    pub(super) async fn ask<M>(&self, msg: M) -> Result<M::Result, StationError>
    where
        M: Message + Send + 'static,
        M::Result: Send,
        Trial: Handler<M>,
    {
        match tokio::time::timeout(REPLY_TIMEOUT, self.trial.send(msg)).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => Err(StationError::Unavailable(format!("station: {e}"))),
            Err(_) => Err(StationError::Unavailable(
                "the station did not answer".into(),
            )),
        }
    }

    pub(super) async fn snapshot(&self) -> Result<ApiSnapshot, StationError> {
        self.ask(ApiStatus).await
    }

    /// The id of the live trial, if one is starting or running.
    pub(super) async fn running_id(&self) -> Option<String> {
        let s = self.snapshot().await.ok()?;
        let live = matches!(
            s.status.state,
            crate::station::trial::TrialState::Starting
                | crate::station::trial::TrialState::Running
        );
        s.id.filter(|_| live)
    }

    /// Layers a request's scenario over the defaults, keeping what the station fixes.
    pub(super) fn load_config(&self, req: &StartTrial) -> Result<Config, StationError> {
        refuse_station_keys(req)?;
        let cfg = match (&req.scenario, &req.inline) {
            (Some(name), None) => {
                let text = self.scenario_text(name)?;
                Config::from_layers(Some((name, &text)), &req.overrides).map_err(config_error)?
            }
            (None, Some(InlineScenario::Toml(text))) => {
                Config::from_layers(Some(("inline", text)), &req.overrides).map_err(config_error)?
            }
            (None, Some(InlineScenario::Json(map))) => {
                let tree = toml::Value::try_from(map)
                    .map_err(|e| StationError::invalid("inline", e.to_string()))?;
                let text = toml::to_string(&tree)
                    .map_err(|e| StationError::invalid("inline", e.to_string()))?;
                Config::from_layers(Some(("inline", &text)), &req.overrides)
                    .map_err(config_error)?
            }
            _ => {
                return Err(StationError::invalid(
                    "scenario",
                    "give exactly one of `scenario` (a preset name) and `inline`",
                ))
            }
        };
        self.fit(cfg)
    }

    /// Keeps the station's own sections (clock, robots, arena, camera, tracking, safety,
    /// recording) and checks what the station needs of the rest.
    pub(super) fn fit(&self, mut cfg: Config) -> Result<Config, StationError> {
        let b = &self.base;
        if (cfg.sim.dt - b.sim.dt).abs() > 1e-12 {
            return Err(StationError::invalid(
                "sim.dt",
                format!("the station ticks with dt = {}", b.sim.dt),
            ));
        }
        if cfg.agents.count > MAX_LIVE_AGENTS {
            return Err(StationError::invalid(
                "agents.count",
                format!("a live trial takes at most {MAX_LIVE_AGENTS} agents"),
            ));
        }
        cfg.station = b.station.clone();
        cfg.robots = b.robots.clone();
        cfg.arena = b.arena.clone();
        cfg.camera = b.camera.clone();
        cfg.tracking = b.tracking.clone();
        cfg.safety = b.safety.clone();
        cfg.recording = b.recording.clone();
        cfg.validate_for_station().map_err(config_error)?;
        Ok(cfg)
    }

    /// Starts a trial with a full configuration (the `serve` command's first trial).
    pub async fn start_config(&self, cfg: Config) -> Result<TrialStarted, StationError> {
        let cfg = self.fit(cfg)?;
        let _guard = self.start_lock.lock().await;
        if self.estop_state().latched {
            return Err(StationError::Conflict(
                "the emergency stop is latched: POST /api/v1/estop/reset first".into(),
            ));
        }
        if self.running_id().await.is_some() {
            return Err(StationError::Conflict("a trial is already running".into()));
        }
        let started_ms = now_ms();
        let base: String = cfg
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .take(64)
            .collect();
        let mut id = format!("{started_ms}-{base}");
        let mut k = 1;
        while self.data_root.join(&id).exists() {
            id = format!("{started_ms}-{base}-{k}");
            k += 1;
        }
        let dir = self.data_root.join(&id);
        let started = TrialStarted {
            id: id.clone(),
            name: cfg.name.clone(),
            ticks: cfg.ticks() as u64,
            dt: cfg.sim.dt,
            desired: cfg.desired.clone(),
        };
        let meta = TrialMeta {
            id: id.clone(),
            name: cfg.name.clone(),
            started_ms,
        };
        // the previous trial's last tick may still be in flight: retry for a moment
        let deadline = Instant::now() + Duration::from_secs(3);
        let cfg = Box::new(cfg);
        loop {
            let prep = PrepareTrial {
                id: id.clone(),
                cfg: cfg.clone(),
            };
            match self.ask(prep).await? {
                Err(StationError::Unavailable(_)) if Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                r => break r?,
            }
        }
        let json = serde_json::to_string(&meta).map_err(internal)?;
        let d = dir.clone();
        tokio::task::spawn_blocking(move || {
            std::fs::create_dir_all(&d)?;
            std::fs::write(d.join("trial.json"), json)
        })
        .await
        .map_err(internal)?
        .map_err(internal)?;
        self.ask(StartRecording { out_dir: Some(dir) })
            .await?
            .map_err(|e| StationError::Internal(e.to_string()))?;
        Ok(started)
    }

    pub(super) fn trial_dir(&self, id: &str) -> Result<PathBuf, StationError> {
        let dir = self.data_root.join(id);
        if safe_name(id) && dir.join("trial.json").is_file() {
            Ok(dir)
        } else {
            Err(StationError::NotFound {
                what: "trial",
                id: id.into(),
            })
        }
    }

    pub(super) fn info(dir: &Path, running: Option<&str>) -> Option<TrialInfo> {
        let meta: TrialMeta =
            serde_json::from_str(&std::fs::read_to_string(dir.join("trial.json")).ok()?).ok()?;
        let mut files: Vec<String> = std::fs::read_dir(dir)
            .ok()?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| downloadable(n))
            .collect();
        files.sort();
        let reason = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .map(|v| v["reason"].as_str().unwrap_or("").to_string());
        let note = super::recordings::Annotation::read(dir);
        Some(TrialInfo {
            note: note.note,
            tags: note.tags,
            state: if running == Some(meta.id.as_str()) {
                TrialState::Running
            } else {
                TrialState::from_reason(reason.as_deref())
            },
            id: meta.id,
            name: meta.name,
            started_ms: meta.started_ms,
            files,
        })
    }

    /// Ends the live trial (if any) so its recording is complete; for shutdown.
    pub async fn shutdown(&self) {
        if let Some(id) = self.running_id().await {
            let _ = self
                .ask(ApiStop {
                    id,
                    reason: "shutdown".into(),
                })
                .await;
        }
    }
}

#[async_trait::async_trait]
impl StationApi for ActorStation {
    async fn status(&self) -> StationStatus {
        use crate::station::trial::TrialState as S;
        match self.snapshot().await {
            Ok(s) => {
                let live = matches!(s.status.state, S::Starting | S::Running);
                StationStatus {
                    state: match (live, s.paused) {
                        (true, true) => "paused",
                        (true, false) => "running",
                        _ => "idle",
                    }
                    .into(),
                    trial: s.id.clone().filter(|_| live),
                    tick: s.status.tick,
                    t: s.status.t,
                    tick_rate_hz: s.tick_rate_hz,
                    target_rate_hz: s.target_rate_hz,
                    overruns: s.overruns,
                    robots: robot_infos(&s),
                    clients: 0,
                    auth_required: false,
                    camera: CameraInfo::of(
                        &self.camera,
                        s.status.camera_stalled,
                        s.status.camera_stalls,
                    ),
                    params: live.then_some(s.params),
                    desired: s.desired.filter(|_| live).map(|d| (*d).clone()),
                    estop: self.estop_state(),
                }
            }
            Err(_) => StationStatus {
                state: "unavailable".into(),
                trial: None,
                tick: 0,
                t: 0.0,
                tick_rate_hz: 0.0,
                target_rate_hz: self.base.station.tick_hz,
                overruns: 0,
                robots: Vec::new(),
                clients: 0,
                auth_required: false,
                camera: CameraInfo::of(&self.camera, false, 0),
                params: None,
                desired: None,
                estop: self.estop_state(),
            },
        }
    }

    async fn scenarios(&self) -> Result<Vec<ScenarioInfo>, StationError> {
        let me = self.clone();
        tokio::task::spawn_blocking(move || {
            Ok(me
                .scenario_entries()
                .iter()
                .filter_map(scenarios::info)
                .collect())
        })
        .await
        .map_err(internal)?
    }

    async fn scenario(&self, name: &str) -> Result<scenarios::ScenarioDetail, StationError> {
        let me = self.clone();
        let name = name.to_string();
        tokio::task::spawn_blocking(move || me.scenario_detail(&name))
            .await
            .map_err(internal)?
    }

    async fn upload_scenario(
        &self,
        req: scenarios::UploadScenario,
    ) -> Result<ScenarioInfo, StationError> {
        let me = self.clone();
        tokio::task::spawn_blocking(move || me.store_scenario(&req))
            .await
            .map_err(internal)?
    }

    async fn delete_scenario(&self, name: &str) -> Result<(), StationError> {
        let me = self.clone();
        let name = name.to_string();
        tokio::task::spawn_blocking(move || me.remove_scenario(&name))
            .await
            .map_err(internal)?
    }

    async fn start_trial(&self, req: StartTrial) -> Result<TrialStarted, StationError> {
        let me = self.clone();
        let cfg = tokio::task::spawn_blocking(move || me.load_config(&req))
            .await
            .map_err(internal)??;
        self.start_config(cfg).await
    }

    async fn stop_trial(&self, id: &str) -> Result<TrialStopped, StationError> {
        let running = self.running_id().await;
        if running.as_deref() != Some(id) {
            self.trial_dir(id)?;
            return Err(StationError::Conflict(format!("trial {id} is not running")));
        }
        self.ask(ApiStop {
            id: id.into(),
            reason: "operator".into(),
        })
        .await?
    }

    async fn patch_params(&self, patch: ParamsPatch) -> Result<Applied, StationError> {
        validate_patch(&patch)?;
        self.live_change(live_check::Change::Params(patch), ApiPatch(patch))
            .await
    }

    async fn put_desired(&self, spec: DesiredSpec) -> Result<Applied, StationError> {
        crate::config::params::check_desired(&spec).map_err(config_error)?;
        let change = live_check::Change::Desired(spec.clone());
        self.live_change(change, ApiDesired(spec)).await
    }

    async fn robots(&self) -> Vec<RobotInfo> {
        self.snapshot()
            .await
            .map(|s| robot_infos(&s))
            .unwrap_or_default()
    }

    async fn stop_robot(&self, id: &str) -> Result<RobotStopped, StationError> {
        self.ask(StopRobot(robot_id(id)?)).await??;
        Ok(RobotStopped { id: id.into() })
    }

    async fn calibrate_motors(
        &self,
        id: &str,
        plan: crate::station::calibration::CalibrationPlan,
    ) -> Result<serde_json::Value, StationError> {
        self.calibrate_now(id, plan).await
    }

    async fn start_calibration(
        &self,
        id: &str,
        plan: crate::station::calibration::CalibrationPlan,
    ) -> Result<super::jobs::Job, StationError> {
        self.calibration_job(id, plan).await
    }

    async fn job(&self, id: &str) -> Result<super::jobs::Job, StationError> {
        self.jobs.get(id).ok_or_else(|| StationError::NotFound {
            what: "job",
            id: id.into(),
        })
    }

    async fn jobs(&self) -> Vec<super::jobs::Job> {
        self.jobs.all()
    }

    async fn estop(&self, peer: Option<String>) -> Result<EstopReport, StationError> {
        // the latch first: no trial may start while the stop is on its way
        if let Ok(mut e) = self.estop.lock() {
            if !e.latched {
                *e = EstopState {
                    latched: true,
                    since_ms: Some(now_ms()),
                    peer: peer.clone(),
                };
            }
        }
        self.ask(Estop { peer }).await
    }

    async fn pause_trial(&self, id: &str, pause: bool) -> Result<TrialPaused, StationError> {
        let running = self.running_id().await;
        if running.as_deref() != Some(id) {
            self.trial_dir(id)?;
            return Err(StationError::Conflict(format!("trial {id} is not running")));
        }
        let tick = self.ask(ApiPause(pause)).await??;
        Ok(TrialPaused {
            id: id.into(),
            tick,
            paused: pause,
        })
    }

    async fn estop_reset(&self) -> Result<EstopState, StationError> {
        let mut e = self.estop.lock().map_err(internal)?;
        if !e.latched {
            return Err(StationError::Conflict(
                "the emergency stop is not latched".into(),
            ));
        }
        tracing::warn!(since_ms = ?e.since_ms, peer = ?e.peer, "emergency stop reset");
        *e = EstopState::default();
        Ok(e.clone())
    }

    async fn resume_robot(&self, id: &str) -> Result<RobotResumed, StationError> {
        if self.estop_state().latched {
            return Err(StationError::Conflict(
                "the emergency stop is latched: POST /api/v1/estop/reset first".into(),
            ));
        }
        self.ask(ResumeRobot(robot_id(id)?)).await??;
        Ok(RobotResumed {
            id: id.into(),
            held: false,
        })
    }

    async fn params(&self) -> Result<ParamsReport, StationError> {
        let snap = self.snapshot().await?;
        let live = matches!(
            snap.status.state,
            crate::station::trial::TrialState::Starting
                | crate::station::trial::TrialState::Running
        );
        let (values, mesh) = if live {
            (snap.params, snap.mesh)
        } else {
            let p = crate::config::params::LiveParams::of(&self.base);
            (p, self.base.grid.mesh)
        };
        Ok(super::params::report(
            snap.id.filter(|_| live),
            values,
            mesh,
        ))
    }

    async fn trial_params(&self, id: &str) -> Result<ParamHistory, StationError> {
        let dir = self.trial_dir(id)?;
        let id = id.to_string();
        tokio::task::spawn_blocking(move || super::params::history(&id, &dir))
            .await
            .map_err(internal)?
    }

    async fn trials(&self) -> Result<Vec<TrialInfo>, StationError> {
        let running = self.running_id().await;
        let root = self.data_root.clone();
        tokio::task::spawn_blocking(move || {
            let mut out: Vec<TrialInfo> = match std::fs::read_dir(&root) {
                Ok(rd) => rd
                    .flatten()
                    .filter_map(|e| Self::info(&e.path(), running.as_deref()))
                    .collect(),
                Err(_) => Vec::new(),
            };
            out.sort_by(|a, b| b.started_ms.cmp(&a.started_ms).then(b.id.cmp(&a.id)));
            Ok(out)
        })
        .await
        .map_err(internal)?
    }

    async fn trial(&self, id: &str) -> Result<TrialDetail, StationError> {
        let dir = self.trial_dir(id)?;
        let running = self.running_id().await;
        let id = id.to_string();
        tokio::task::spawn_blocking(move || {
            let info =
                Self::info(&dir, running.as_deref()).ok_or_else(|| StationError::NotFound {
                    what: "trial",
                    id: id.clone(),
                })?;
            let summary = std::fs::read_to_string(dir.join("summary.json"))
                .ok()
                .and_then(|s| serde_json::from_str(&s).ok());
            Ok(TrialDetail { info, summary })
        })
        .await
        .map_err(internal)?
    }

    async fn trial_file(&self, id: &str, name: &str) -> Result<PathBuf, StationError> {
        let path = self.trial_dir(id)?.join(name);
        if downloadable(name) && path.is_file() {
            Ok(path)
        } else {
            Err(StationError::NotFound {
                what: "file",
                id: name.into(),
            })
        }
    }

    async fn delete_trial(&self, id: &str) -> Result<(), StationError> {
        self.remove_trial(id).await
    }

    async fn annotate_trial(
        &self,
        id: &str,
        a: super::recordings::Annotation,
    ) -> Result<super::recordings::Annotation, StationError> {
        let dir = self.trial_dir(id)?;
        tokio::task::spawn_blocking(move || {
            let json = serde_json::to_string_pretty(&a).map_err(internal)?;
            std::fs::write(dir.join("annotation.json"), json).map_err(internal)?;
            Ok(a)
        })
        .await
        .map_err(internal)?
    }

    async fn trial_archive(&self, id: &str) -> Result<Vec<u8>, StationError> {
        let dir = self.trial_dir(id)?;
        let id = id.to_string();
        tokio::task::spawn_blocking(move || super::recordings::archive(&id, &dir))
            .await
            .map_err(internal)?
    }

    async fn compare(&self, ids: &[String]) -> Result<super::recordings::Comparison, StationError> {
        self.compare_trials(ids).await
    }

    fn subscribe(&self) -> watch::Receiver<Arc<Frame>> {
        self.frames.clone()
    }

    fn metrics(&self) -> Arc<crate::obs::StationMetrics> {
        self.metrics.clone()
    }

    fn camera_view(&self) -> crate::station::camera_view::CameraView {
        self.camera.clone()
    }

    fn data_root(&self) -> Option<PathBuf> {
        Some(self.data_root.clone())
    }
}
