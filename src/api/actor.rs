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

use super::camera::CameraInfo;
use super::handle::*;
use crate::config::{positive, validate_bandwidth, Config, ConfigError};
use crate::continuum::DesiredSpec;
use crate::station::estimator::TrackStatus;
use crate::station::metrics::GetMetrics;
use crate::station::trial::{StartTrial as StartRecording, Trial};
use crate::station::trial_api::{
    ApiDesired, ApiPatch, ApiSnapshot, ApiStatus, ApiStop, Estop, InstallFrames, PrepareTrial,
    StopRobot,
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
    trial: Addr<Trial>,
    base: Arc<Config>,
    scenarios_dir: PathBuf,
    data_root: PathBuf,
    frames: watch::Receiver<Arc<Frame>>,
    metrics: Arc<crate::obs::StationMetrics>,
    start_lock: Arc<tokio::sync::Mutex<()>>,
    camera: crate::station::camera_view::CameraView,
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

fn internal(e: impl std::fmt::Display) -> StationError {
    StationError::Internal(e.to_string())
}

fn config_error(e: ConfigError) -> StationError {
    match e {
        ConfigError::Invalid { key, reason } => StationError::invalid(key, reason),
        ConfigError::Syntax { reason, .. } => StationError::invalid("inline", reason),
        ConfigError::Override { arg, reason } => {
            StationError::invalid("overrides", format!("{arg}: {reason}"))
        }
        ConfigError::Problems { mut problems, .. } if !problems.is_empty() => {
            config_error(problems.remove(0))
        }
        ConfigError::Io { .. } | ConfigError::Env { .. } | ConfigError::Problems { .. } => {
            StationError::Internal(e.to_string())
        }
    }
}

/// Checks a parameter patch on its own (Kp and speed limit finite and > 0, bandwidth in (0, pi]).
pub fn validate_patch(p: &ParamsPatch) -> Result<(), StationError> {
    if let Some(kp) = p.kp {
        positive("kp", kp).map_err(config_error)?;
    }
    if let Some(Some(s)) = p.speed_limit {
        positive("speed_limit", s).map_err(config_error)?;
    }
    if let Some(b) = p.bandwidth {
        validate_bandwidth("bandwidth", b).map_err(config_error)?;
    }
    if *p == ParamsPatch::default() {
        return Err(StationError::invalid("params", "nothing to change"));
    }
    Ok(())
}

fn first_comment(text: &str) -> String {
    text.lines()
        .find_map(|l| l.trim().strip_prefix('#').map(|c| c.trim().to_string()))
        .unwrap_or_default()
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
        let me = Self {
            metrics,
            trial,
            data_root: PathBuf::from(&base.station.data_root),
            base: Arc::new(base),
            scenarios_dir: scenarios_dir.into(),
            frames,
            start_lock: Arc::new(tokio::sync::Mutex::new(())),
            camera,
        };
        me.ask(InstallFrames(tx)).await?;
        Ok(me)
    }

    async fn ask<M>(&self, msg: M) -> Result<M::Result, StationError>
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

    async fn snapshot(&self) -> Result<ApiSnapshot, StationError> {
        self.ask(ApiStatus).await
    }

    /// The id of the live trial, if one is starting or running.
    async fn running_id(&self) -> Option<String> {
        let s = self.snapshot().await.ok()?;
        let live = matches!(
            s.status.state,
            crate::station::trial::TrialState::Starting
                | crate::station::trial::TrialState::Running
        );
        s.id.filter(|_| live)
    }

    /// Layers a request's scenario over the defaults, keeping what the station fixes.
    fn load_config(&self, req: &StartTrial) -> Result<Config, StationError> {
        let cfg = match (&req.scenario, &req.inline) {
            (Some(name), None) => {
                let path = self.scenarios_dir.join(format!("{name}.toml"));
                if !safe_name(name) || !path.is_file() {
                    return Err(StationError::NotFound {
                        what: "scenario",
                        id: name.clone(),
                    });
                }
                let text = std::fs::read_to_string(&path).map_err(internal)?;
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
    fn fit(&self, mut cfg: Config) -> Result<Config, StationError> {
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
        crate::config::station::validate_for_station(&cfg).map_err(config_error)?;
        Ok(cfg)
    }

    /// Starts a trial with a full configuration (the `serve` command's first trial).
    pub async fn start_config(&self, cfg: Config) -> Result<TrialStarted, StationError> {
        let cfg = self.fit(cfg)?;
        let _guard = self.start_lock.lock().await;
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

    fn trial_dir(&self, id: &str) -> Result<PathBuf, StationError> {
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

    fn info(dir: &Path, running: Option<&str>) -> Option<TrialInfo> {
        let meta: TrialMeta =
            serde_json::from_str(&std::fs::read_to_string(dir.join("trial.json")).ok()?).ok()?;
        let mut files: Vec<String> = std::fs::read_dir(dir)
            .ok()?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| downloadable(n))
            .collect();
        files.sort();
        Some(TrialInfo {
            state: if running == Some(meta.id.as_str()) {
                TrialState::Running
            } else {
                TrialState::Finished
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

fn robot_id(id: &str) -> Result<u16, StationError> {
    id.parse().map_err(|_| StationError::NotFound {
        what: "robot",
        id: id.into(),
    })
}

fn robot_infos(s: &ApiSnapshot) -> Vec<RobotInfo> {
    s.status
        .robots
        .iter()
        .map(|r| RobotInfo {
            id: r.robot_id.to_string(),
            connected: r.connected,
            rtt_ms: r.rtt_us.map(|us| us / 1000.0),
            battery: s.battery.get(&r.robot_id).copied(),
            tracking_error: r.pose.map(|_| r.tracking_error_m),
            found: r.track.is_some_and(|t| t != TrackStatus::Lost),
        })
        .collect()
}

#[async_trait::async_trait]
impl StationApi for ActorStation {
    async fn status(&self) -> StationStatus {
        use crate::station::trial::TrialState as S;
        match self.snapshot().await {
            Ok(s) => {
                let live = matches!(s.status.state, S::Starting | S::Running);
                StationStatus {
                    state: if live { "running" } else { "idle" }.into(),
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
            },
        }
    }

    async fn scenarios(&self) -> Result<Vec<ScenarioInfo>, StationError> {
        let dir = self.scenarios_dir.clone();
        tokio::task::spawn_blocking(move || {
            let mut out = Vec::new();
            for e in std::fs::read_dir(&dir).map_err(internal)?.flatten() {
                let path = e.path();
                let Some(name) = path
                    .file_name()
                    .and_then(|n| n.to_str())
                    .and_then(|n| n.strip_suffix(".toml"))
                    .map(str::to_string)
                else {
                    continue;
                };
                let Ok(text) = std::fs::read_to_string(&path) else {
                    continue;
                };
                let Ok(cfg) = Config::from_layers(Some((&name, &text)), &[]) else {
                    continue;
                };
                out.push(ScenarioInfo {
                    name,
                    description: first_comment(&text),
                    agents: cfg.agents.count,
                    dim: cfg.grid.dim,
                    duration: cfg.sim.duration,
                });
            }
            out.sort_by(|a, b| a.name.cmp(&b.name));
            Ok(out)
        })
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
        self.ask(ApiPatch(patch)).await?
    }

    async fn put_desired(&self, spec: DesiredSpec) -> Result<Applied, StationError> {
        if spec.modes.len() > 64 {
            return Err(StationError::invalid("modes", "at most 64 modes"));
        }
        if spec.modes.is_empty() {
            return Err(StationError::invalid("modes", "needs at least one mode"));
        }
        self.ask(ApiDesired(spec)).await?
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
        let robot_id = robot_id(id)?;
        // no reply timeout: the routine takes as long as its plan
        let msg = crate::station::calibration::CalibrateMotors { robot_id, plan };
        let r = self
            .trial
            .send(msg)
            .await
            .map_err(|e| StationError::Unavailable(format!("station: {e}")))?
            .map_err(super::calibration::calibration_error)?;
        serde_json::to_value(&r).map_err(|e| StationError::Internal(e.to_string()))
    }

    async fn estop(&self) -> Result<EstopReport, StationError> {
        self.ask(Estop).await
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
