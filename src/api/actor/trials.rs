//! The trials of [`ActorStation`]: a request layered over the defaults and fitted to the
//! station, a trial started (its id, `trial.json`, the recording directory), and the trial
//! directories under `station.data_root` read back for the history.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::checks::{config_error, refuse_station_keys};
use super::{internal, now_ms, ActorStation};
use crate::api::handle::*;
use crate::config::Config;
use crate::station::trial::api::PrepareTrial;
use crate::station::trial::BeginTrial;

/// The largest swarm a live trial accepts.
pub(crate) const MAX_LIVE_AGENTS: usize = 100_000;

/// Metadata written as `trial.json` when a trial starts (marks a trial directory).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrialMeta {
    id: String,
    name: String,
    started_ms: u64,
}

impl ActorStation {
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
    /// recording, http, link, log: the `STATION_SECTIONS` a request may not set) and checks
    /// what the station needs of the rest.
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
        // the robots' secrets and the listeners were fixed when the station started (a
        // secret from a file or the environment is only in the station's own tree)
        cfg.http = b.http.clone();
        cfg.link = b.link.clone();
        cfg.log = b.log.clone();
        cfg.validate_for_station().map_err(config_error)?;
        Ok(cfg)
    }

    /// Starts a trial with a full configuration (the `serve` command's first trial).
    pub async fn start_config(&self, cfg: Config) -> Result<TrialStarted, StationError> {
        let cfg = self.fit(cfg)?;
        let _guard = self.start_lock.lock().await;
        // the station refuses a start while the e-stop is latched or a calibration runs
        // (PrepareTrial); nothing is written before it accepted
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
        let begun = self
            .ask(BeginTrial {
                out_dir: Some(dir.clone()),
            })
            .await
            .and_then(|r| r.map_err(begin_error));
        if let Err(e) = begun {
            // a refused start leaves nothing on disk and nothing in the history
            let _ = tokio::task::spawn_blocking(move || std::fs::remove_dir_all(dir)).await;
            return Err(e);
        }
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
        let files = files_in(dir, downloadable)?;
        let reason = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .map(|v| v["reason"].as_str().unwrap_or("").to_string());
        let note = crate::api::recordings::Annotation::read(dir);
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
}

/// A refused `BeginTrial` as the API answers it (the station's state: a conflict).
fn begin_error(e: crate::station::LifecycleError) -> StationError {
    use crate::station::LifecycleError as L;
    match e {
        L::State(m) => StationError::Conflict(m),
        L::Mailbox(m) => StationError::Unavailable(m),
        other => StationError::Internal(other.to_string()),
    }
}
