//! `LocalStation`: a [`StationHandle`] that runs a fully virtual swarm's `ClosedLoop` on its
//! own thread at a fixed rate (20 Hz), records each trial under a data root, and reports no
//! robots (those come with the actix station).
//!
//! The async side never blocks: commands go to the loop thread over a bounded channel
//! (`try_send`; a full channel answers 503), and replies come back on oneshot channels. The
//! loop drains commands at each tick boundary, applies them before computing that tick, and
//! acknowledges with the tick's number; every change is appended to `events.jsonl`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};

use super::handle::*;
use crate::config::{validate_bandwidth, Config, ConfigError};
use crate::continuum::desired::Desired;
use crate::continuum::{ClosedLoop, DesiredSpec};
use crate::trial::headless::Percentiles;
use crate::trial::record::Recording;
use crate::trial::{plots, setup_from_config, Summary};

/// The largest swarm a live trial accepts.
pub const MAX_LIVE_AGENTS: usize = 100_000;
/// Side of the downsampled density grid in frames.
pub const DENSITY_SIDE: usize = 50;
/// A density grid goes out every this many ticks.
pub const DENSITY_EVERY: u64 = 10;
const REPLY_TIMEOUT: Duration = Duration::from_secs(10);

/// Options of a [`LocalStation`].
#[derive(Debug, Clone)]
pub struct LocalOptions {
    /// Trials are recorded in `data_root/<id>/`.
    pub data_root: PathBuf,
    /// Where the scenario presets live.
    pub scenarios_dir: PathBuf,
    /// Loop rate in Hz.
    pub rate_hz: f64,
}

impl LocalOptions {
    pub fn new(data_root: impl Into<PathBuf>, scenarios_dir: impl Into<PathBuf>) -> Self {
        Self {
            data_root: data_root.into(),
            scenarios_dir: scenarios_dir.into(),
            rate_hz: 20.0,
        }
    }
}

enum Cmd {
    Params(ParamsPatch, oneshot::Sender<Result<Applied, StationError>>),
    Desired(DesiredSpec, oneshot::Sender<Result<Applied, StationError>>),
    Stop(String, oneshot::Sender<TrialStopped>),
}

#[derive(Debug)]
struct Running {
    id: String,
    dim: usize,
    agents: usize,
    cmds: SyncSender<Cmd>,
}

#[derive(Debug, Default, Clone, Copy)]
struct Stats {
    tick: u64,
    t: f64,
    rate_hz: f64,
    overruns: u64,
}

#[derive(Debug)]
struct Shared {
    opts: LocalOptions,
    frames: watch::Sender<Arc<Frame>>,
    current: Mutex<Option<Running>>,
    starting: AtomicBool,
    stats: Mutex<Stats>,
}

impl Shared {
    fn current(&self) -> MutexGuard<'_, Option<Running>> {
        self.current.lock().unwrap_or_else(|e| e.into_inner())
    }
    fn stats(&self) -> MutexGuard<'_, Stats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Metadata written as `trial.json` when a trial starts.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrialMeta {
    id: String,
    name: String,
    started_ms: u64,
}

/// A virtual-only station; cheap to clone.
#[derive(Debug, Clone)]
pub struct LocalStation {
    shared: Arc<Shared>,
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
        ConfigError::Io { .. } => StationError::Internal(e.to_string()),
    }
}

fn positive(field: &str, x: f64) -> Result<(), StationError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(StationError::invalid(
            field,
            format!("must be a finite number > 0, got {x}"),
        ))
    }
}

/// Checks a parameter patch on its own (Kp and speed limit finite and > 0, bandwidth in (0, pi]).
pub fn validate_patch(p: &ParamsPatch) -> Result<(), StationError> {
    if let Some(kp) = p.kp {
        positive("kp", kp)?;
    }
    if let Some(s) = p.speed_limit {
        positive("speed_limit", s)?;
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

fn downsample(mesh: usize, field: &[f64], n: usize) -> Vec<f32> {
    let mut out = vec![0f32; n * n];
    let mut count = vec![0u32; n * n];
    for i in 0..mesh {
        let a = i * n / mesh;
        for j in 0..mesh {
            let b = j * n / mesh;
            out[a * n + b] += field[i * mesh + j] as f32;
            count[a * n + b] += 1;
        }
    }
    for (o, c) in out.iter_mut().zip(count) {
        if c > 0 {
            *o /= c as f32;
        }
    }
    out
}

impl LocalStation {
    pub fn new(opts: LocalOptions) -> Self {
        let (frames, _) = watch::channel(Arc::new(Frame::default()));
        Self {
            shared: Arc::new(Shared {
                opts,
                frames,
                current: Mutex::new(None),
                starting: AtomicBool::new(false),
                stats: Mutex::new(Stats::default()),
            }),
        }
    }

    /// Stops the running trial, if any, and waits until its recording is written.
    pub async fn shutdown(&self) {
        let id = self.shared.current().as_ref().map(|r| r.id.clone());
        if let Some(id) = id {
            let _ = self.stop_with(&id, "shutdown").await;
        }
    }

    fn sender(&self) -> Result<(SyncSender<Cmd>, usize, usize), StationError> {
        self.shared
            .current()
            .as_ref()
            .map(|r| (r.cmds.clone(), r.dim, r.agents))
            .ok_or_else(|| StationError::Conflict("no trial is running".into()))
    }

    fn send(tx: &SyncSender<Cmd>, cmd: Cmd) -> Result<(), StationError> {
        tx.try_send(cmd).map_err(|e| match e {
            TrySendError::Full(_) => {
                StationError::Unavailable("the control loop is busy; try again".into())
            }
            TrySendError::Disconnected(_) => StationError::Conflict("the trial has ended".into()),
        })
    }

    async fn reply<T>(rx: oneshot::Receiver<T>) -> Result<T, StationError> {
        match tokio::time::timeout(REPLY_TIMEOUT, rx).await {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(_)) => Err(StationError::Conflict("the trial has ended".into())),
            Err(_) => Err(StationError::Unavailable(
                "the control loop did not answer".into(),
            )),
        }
    }

    async fn stop_with(&self, id: &str, reason: &str) -> Result<TrialStopped, StationError> {
        let tx = {
            let cur = self.shared.current();
            match cur.as_ref() {
                Some(r) if r.id == id => r.cmds.clone(),
                _ => {
                    drop(cur);
                    return if self
                        .shared
                        .opts
                        .data_root
                        .join(id)
                        .join("trial.json")
                        .is_file()
                        && safe_name(id)
                    {
                        Err(StationError::Conflict(format!("trial {id} is not running")))
                    } else {
                        Err(StationError::NotFound {
                            what: "trial",
                            id: id.into(),
                        })
                    };
                }
            }
        };
        let (otx, orx) = oneshot::channel();
        // A stop must get through even when the queue is full: block on a helper thread.
        let cmd = Cmd::Stop(reason.to_string(), otx);
        if let Err(TrySendError::Full(cmd)) = tx.try_send(cmd) {
            let _ = tokio::task::spawn_blocking(move || tx.send(cmd)).await;
        }
        Self::reply(orx).await
    }

    fn load_config(&self, req: &StartTrial) -> Result<Config, StationError> {
        let cfg = match (&req.scenario, &req.inline) {
            (Some(name), None) => {
                let path = self.shared.opts.scenarios_dir.join(format!("{name}.toml"));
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
        if cfg.agents.count > MAX_LIVE_AGENTS {
            return Err(StationError::invalid(
                "agents.count",
                format!("a live trial takes at most {MAX_LIVE_AGENTS} agents"),
            ));
        }
        Ok(cfg)
    }

    fn start_blocking(&self, req: StartTrial) -> Result<TrialStarted, StationError> {
        if self.shared.current().is_some()
            || self
                .shared
                .starting
                .compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst)
                .is_err()
        {
            return Err(StationError::Conflict("a trial is already running".into()));
        }
        if self.shared.current().is_some() {
            self.shared.starting.store(false, Ordering::SeqCst);
            return Err(StationError::Conflict("a trial is already running".into()));
        }
        let r = self.start_inner(req);
        self.shared.starting.store(false, Ordering::SeqCst);
        r
    }

    fn start_inner(&self, req: StartTrial) -> Result<TrialStarted, StationError> {
        let cfg = self.load_config(&req)?;
        let lp = ClosedLoop::new(setup_from_config(&cfg))
            .map_err(|e| StationError::invalid(e.field, e.message))?;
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
        let root = &self.shared.opts.data_root;
        let mut id = format!("{started_ms}-{base}");
        let mut k = 1;
        while root.join(&id).exists() {
            id = format!("{started_ms}-{base}-{k}");
            k += 1;
        }
        let dir = root.join(&id);
        std::fs::create_dir_all(&dir).map_err(internal)?;
        std::fs::write(dir.join("config.toml"), cfg.to_toml()).map_err(internal)?;
        let meta = TrialMeta {
            id: id.clone(),
            name: cfg.name.clone(),
            started_ms,
        };
        std::fs::write(
            dir.join("trial.json"),
            serde_json::to_string(&meta).map_err(internal)?,
        )
        .map_err(internal)?;
        let rec =
            Recording::create(&dir, cfg.grid.dim, cfg.output.positions_every).map_err(internal)?;
        let events = BufWriter::new(File::create(dir.join("events.jsonl")).map_err(internal)?);
        let (tx, rx) = mpsc::sync_channel(64);
        let started = TrialStarted {
            id: id.clone(),
            name: cfg.name.clone(),
            ticks: cfg.ticks() as u64,
            dt: cfg.sim.dt,
            desired: cfg.desired.clone(),
        };
        *self.shared.stats() = Stats {
            rate_hz: self.shared.opts.rate_hz,
            ..Stats::default()
        };
        let mut cur = self.shared.current();
        *cur = Some(Running {
            id: id.clone(),
            dim: cfg.grid.dim,
            agents: cfg.agents.count,
            cmds: tx,
        });
        let shared = self.shared.clone();
        let mut job = Job {
            shared,
            id,
            cfg,
            dir,
            lp,
            rec,
            events,
            rx,
        };
        std::thread::Builder::new()
            .name("local-trial".into())
            .spawn(move || job.run())
            .map_err(|e| {
                *cur = None;
                internal(e)
            })?;
        Ok(started)
    }

    fn trial_dir(&self, id: &str) -> Result<PathBuf, StationError> {
        let dir = self.shared.opts.data_root.join(id);
        if safe_name(id) && dir.join("trial.json").is_file() {
            Ok(dir)
        } else {
            Err(StationError::NotFound {
                what: "trial",
                id: id.into(),
            })
        }
    }

    fn info(&self, dir: &Path) -> Option<TrialInfo> {
        let meta: TrialMeta =
            serde_json::from_str(&std::fs::read_to_string(dir.join("trial.json")).ok()?).ok()?;
        let running = self
            .shared
            .current()
            .as_ref()
            .is_some_and(|r| r.id == meta.id);
        let mut files: Vec<String> = std::fs::read_dir(dir)
            .ok()?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| downloadable(n))
            .collect();
        files.sort();
        Some(TrialInfo {
            id: meta.id,
            name: meta.name,
            state: if running {
                TrialState::Running
            } else {
                TrialState::Finished
            },
            started_ms: meta.started_ms,
            files,
        })
    }
}

#[async_trait::async_trait]
impl StationHandle for LocalStation {
    async fn status(&self) -> StationStatus {
        let trial = self.shared.current().as_ref().map(|r| r.id.clone());
        let s = *self.shared.stats();
        StationStatus {
            state: if trial.is_some() { "running" } else { "idle" }.into(),
            trial,
            tick: s.tick,
            t: s.t,
            tick_rate_hz: s.rate_hz,
            target_rate_hz: self.shared.opts.rate_hz,
            overruns: s.overruns,
            robots: Vec::new(),
            clients: 0,
        }
    }

    async fn scenarios(&self) -> Result<Vec<ScenarioInfo>, StationError> {
        let dir = self.shared.opts.scenarios_dir.clone();
        tokio::task::spawn_blocking(move || {
            let mut out = Vec::new();
            let entries = std::fs::read_dir(&dir).map_err(internal)?;
            for e in entries.flatten() {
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
        tokio::task::spawn_blocking(move || me.start_blocking(req))
            .await
            .map_err(internal)?
    }

    async fn stop_trial(&self, id: &str) -> Result<TrialStopped, StationError> {
        self.stop_with(id, "operator").await
    }

    async fn patch_params(&self, patch: ParamsPatch) -> Result<Applied, StationError> {
        validate_patch(&patch)?;
        let (tx, _, _) = self.sender()?;
        let (otx, orx) = oneshot::channel();
        Self::send(&tx, Cmd::Params(patch, otx))?;
        Self::reply(orx).await?
    }

    async fn put_desired(&self, spec: DesiredSpec) -> Result<Applied, StationError> {
        let (tx, dim, agents) = self.sender()?;
        if spec.modes.len() > 64 {
            return Err(StationError::invalid("modes", "at most 64 modes"));
        }
        if spec.modes.is_empty() {
            return Err(StationError::invalid("modes", "needs at least one mode"));
        }
        Desired::new(&spec, dim, agents as f64).map_err(|e| {
            let field = e
                .field
                .strip_prefix("desired.")
                .unwrap_or(&e.field)
                .to_string();
            StationError::invalid(field, e.message)
        })?;
        let (otx, orx) = oneshot::channel();
        Self::send(&tx, Cmd::Desired(spec, otx))?;
        Self::reply(orx).await?
    }

    async fn robots(&self) -> Vec<RobotInfo> {
        Vec::new()
    }

    async fn stop_robot(&self, id: &str) -> Result<RobotStopped, StationError> {
        Err(StationError::NotFound {
            what: "robot",
            id: id.into(),
        })
    }

    async fn estop(&self) -> Result<EstopReport, StationError> {
        let id = self.shared.current().as_ref().map(|r| r.id.clone());
        let trial_stopped = match id {
            Some(id) => match self.stop_with(&id, "estop").await {
                Ok(s) => Some(s.id),
                // It ended by itself meanwhile: nothing left to stop.
                Err(StationError::Conflict(_)) | Err(StationError::NotFound { .. }) => None,
                Err(e) => return Err(e),
            },
            None => None,
        };
        Ok(EstopReport {
            robots_stopped: 0,
            trial_stopped,
        })
    }

    async fn trials(&self) -> Result<Vec<TrialInfo>, StationError> {
        let me = self.clone();
        tokio::task::spawn_blocking(move || {
            let root = &me.shared.opts.data_root;
            let mut out: Vec<TrialInfo> = match std::fs::read_dir(root) {
                Ok(rd) => rd.flatten().filter_map(|e| me.info(&e.path())).collect(),
                Err(_) => Vec::new(),
            };
            out.sort_by(|a, b| b.started_ms.cmp(&a.started_ms).then(b.id.cmp(&a.id)));
            Ok(out)
        })
        .await
        .map_err(internal)?
    }

    async fn trial(&self, id: &str) -> Result<TrialDetail, StationError> {
        let me = self.clone();
        let id = id.to_string();
        tokio::task::spawn_blocking(move || {
            let dir = me.trial_dir(&id)?;
            let info = me.info(&dir).ok_or_else(|| StationError::NotFound {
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
        let dir = self.trial_dir(id)?;
        let path = dir.join(name);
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
        self.shared.frames.subscribe()
    }
}

/// The loop thread's state for one trial.
struct Job {
    shared: Arc<Shared>,
    id: String,
    cfg: Config,
    dir: PathBuf,
    lp: ClosedLoop,
    rec: Recording,
    events: BufWriter<File>,
    rx: Receiver<Cmd>,
}

impl Job {
    fn event(&mut self, kind: &str, extra: serde_json::Value) {
        let mut obj = serde_json::json!({
            "tick": self.lp.tick(),
            "t": self.lp.time(),
            "event": kind,
            "wall_ms": now_ms(),
        });
        if let (Some(o), serde_json::Value::Object(e)) = (obj.as_object_mut(), extra) {
            o.extend(e);
        }
        let _ = writeln!(self.events, "{obj}");
        let _ = self.events.flush();
    }

    fn applied(&self) -> Applied {
        Applied {
            tick: self.lp.tick(),
            t: self.lp.time(),
        }
    }

    fn run(&mut self) {
        let period = Duration::from_secs_f64(1.0 / self.shared.opts.rate_hz.max(0.1));
        let ticks = self.cfg.ticks() as u64;
        let scenario = self.cfg.name.clone();
        let kp = self.cfg.control.kp;
        self.event(
            "started",
            serde_json::json!({ "scenario": scenario, "ticks": ticks, "kp": kp }),
        );
        let mut stop: Option<(String, Option<oneshot::Sender<TrialStopped>>)> = None;
        let mut next = Instant::now();
        let mut last = Instant::now();
        let mut density_seq = 0u64;
        let mut density: Option<Arc<DensityGrid>> = None;
        let (mut ts, mut es, mut kls, mut tick_us) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut min_e, mut max_kl) = (f64::INFINITY, 0f64);
        let mut last_metrics = Default::default();
        let mut before = self.lp.positions().to_vec();
        loop {
            while stop.is_none() {
                match self.rx.try_recv() {
                    Ok(Cmd::Params(p, reply)) => {
                        let _ = reply.send(Ok(self.apply_params(p)));
                    }
                    Ok(Cmd::Desired(spec, reply)) => {
                        let r = match self.lp.set_desired(&spec) {
                            Ok(()) => {
                                self.event("desired", serde_json::json!({ "desired": spec }));
                                Ok(self.applied())
                            }
                            Err(e) => Err(StationError::invalid(e.field, e.message)),
                        };
                        let _ = reply.send(r);
                    }
                    Ok(Cmd::Stop(reason, reply)) => stop = Some((reason, Some(reply))),
                    Err(mpsc::TryRecvError::Empty) => break,
                    Err(mpsc::TryRecvError::Disconnected) => {
                        stop = Some(("dropped".into(), None));
                    }
                }
            }
            if stop.is_some() {
                break;
            }
            if self.lp.tick() >= ticks {
                stop = Some(("completed".into(), None));
                break;
            }
            before.copy_from_slice(self.lp.positions());
            let t0 = Instant::now();
            let r = self.lp.step();
            let us = t0.elapsed().as_secs_f64() * 1e6;
            tick_us.push(us);
            let _ = self.rec.tick(&r, us, &before);
            ts.push(r.t);
            es.push(r.metrics.ebar_pct);
            kls.push(r.metrics.kl);
            min_e = min_e.min(r.metrics.ebar_pct);
            max_kl = max_kl.max(r.metrics.kl);
            last_metrics = r.metrics;
            let grid = self.lp.grid();
            if grid.dim() == 2 && r.tick % DENSITY_EVERY == 0 {
                density_seq += 1;
                let n = DENSITY_SIDE.min(grid.mesh());
                density = Some(Arc::new(DensityGrid {
                    seq: density_seq,
                    tick: r.tick,
                    n,
                    desired: downsample(grid.mesh(), self.lp.controller().rho_d(), n),
                    estimated: downsample(grid.mesh(), self.lp.controller().rho(), n),
                }));
            }
            let now = Instant::now();
            let dt_wall = (now - last).as_secs_f64();
            last = now;
            let rate = {
                let mut s = self.shared.stats();
                s.tick = self.lp.tick();
                s.t = self.lp.time();
                if dt_wall > 0.0 && r.tick > 0 {
                    s.rate_hz = 0.9 * s.rate_hz + 0.1 / dt_wall;
                }
                s.rate_hz
            };
            let d = grid.dim();
            let frame = Frame {
                trial: Some(self.id.clone()),
                tick: r.tick,
                t: r.t,
                dim: d,
                agents: self
                    .lp
                    .positions()
                    .chunks_exact(d)
                    .map(<[f64]>::to_vec)
                    .collect(),
                robots: Vec::new(),
                references: Vec::new(),
                metrics: FrameMetrics {
                    l2_error_sq: r.metrics.l2_error_sq,
                    ebar_pct: r.metrics.ebar_pct,
                    kl: r.metrics.kl,
                },
                modes: self
                    .lp
                    .desired_means()
                    .iter()
                    .map(|(m, _)| m[..d].to_vec())
                    .collect(),
                kp: self.lp.controller().params().kp,
                tick_rate_hz: rate,
                density: density.clone(),
            };
            self.shared.frames.send_replace(Arc::new(frame));
            next += period;
            let now = Instant::now();
            if now > next {
                self.shared.stats().overruns += 1;
                next = now;
            } else {
                std::thread::sleep(next - now);
            }
        }
        let (reason, reply) = stop.unwrap_or_else(|| ("completed".into(), None));
        self.event("stopped", serde_json::json!({ "reason": reason }));
        let _ = self
            .rec
            .positions_row(self.lp.tick(), self.lp.time(), self.lp.positions());
        let _ = self.rec.flush();
        let summary = Summary {
            name: self.cfg.name.clone(),
            final_ebar_pct: last_metrics.ebar_pct,
            min_ebar_pct: if min_e.is_finite() { min_e } else { 0.0 },
            final_l2_error_sq: last_metrics.l2_error_sq,
            final_kl: last_metrics.kl,
            max_kl,
            ticks: self.lp.tick(),
            sim_time: self.lp.time(),
            wall_time_s: 0.0,
            tick_compute_us: Percentiles::of(&mut tick_us),
            agents: self.cfg.agents.count,
            interaction: format!("{:?}", self.lp.interaction_method()).to_lowercase(),
            law: self.lp.controller().params().law.to_string(),
            kp: self.lp.controller().params().kp,
        };
        let mut json = serde_json::to_value(&summary).unwrap_or_default();
        if let Some(o) = json.as_object_mut() {
            o.insert("id".into(), self.id.clone().into());
            o.insert("reason".into(), reason.clone().into());
            o.insert("overruns".into(), self.shared.stats().overruns.into());
        }
        let _ = std::fs::write(
            self.dir.join("summary.json"),
            serde_json::to_string_pretty(&json).unwrap_or_default(),
        );
        if self.cfg.output.plots {
            let dir = &self.dir;
            let _ = plots::series(
                &dir.join("ebar.png"),
                "percentage error E(t)",
                "E (%)",
                &ts,
                &es,
            );
            let _ = plots::series(&dir.join("kl.png"), "KL divergence", "D_KL", &ts, &kls);
            if self.lp.grid().dim() == 2 {
                let _ = plots::positions_over_density(
                    &dir.join("positions.png"),
                    &self.lp.grid(),
                    self.lp.controller().rho_d(),
                    self.lp.positions(),
                );
            }
        }
        let tick = self.lp.tick();
        {
            let mut cur = self.shared.current();
            if cur.as_ref().is_some_and(|r| r.id == self.id) {
                *cur = None;
            }
        }
        // Answer anything that raced with the stop.
        while let Ok(cmd) = self.rx.try_recv() {
            match cmd {
                Cmd::Params(_, r) | Cmd::Desired(_, r) => {
                    let _ = r.send(Err(StationError::Conflict("the trial has ended".into())));
                }
                Cmd::Stop(_, r) => {
                    let _ = r.send(TrialStopped {
                        id: self.id.clone(),
                        tick,
                        reason: reason.clone(),
                    });
                }
            }
        }
        if let Some(r) = reply {
            let _ = r.send(TrialStopped {
                id: self.id.clone(),
                tick,
                reason,
            });
        }
    }

    fn apply_params(&mut self, p: ParamsPatch) -> Applied {
        let mut params = *self.lp.controller().params();
        if let Some(kp) = p.kp {
            params.kp = kp;
        }
        if let Some(law) = p.law {
            params.law = law;
        }
        if let Some(s) = p.speed_limit {
            params.speed_limit = Some(s);
        }
        self.lp.set_params(params);
        if let Some(b) = p.bandwidth {
            self.lp.set_bandwidth(b);
        }
        self.event(
            "params",
            serde_json::json!({
                "patch": p,
                "kp": params.kp,
                "law": params.law,
                "speed_limit": params.speed_limit,
            }),
        );
        self.applied()
    }
}
