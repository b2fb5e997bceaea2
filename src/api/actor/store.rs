//! What [`ActorStation`] does on disk beyond starting trials: the scenarios (built-in, the
//! `--scenarios` directory, uploads under `<data_root>/scenarios`) and the recordings
//! (delete, compare).

use std::path::PathBuf;

use super::checks::{config_error, refuse_station_keys, STATION_SECTIONS};
use super::{internal, ActorStation};
use crate::api::handle::{ScenarioInfo, StationError};
use crate::api::recordings::{self, CompareEntry, Comparison};
use crate::api::scenarios::{self, Entry, ScenarioDetail, Source, UploadScenario};
use crate::config::Config;

fn not_found(name: &str) -> StationError {
    StationError::NotFound {
        what: "scenario",
        id: name.into(),
    }
}

impl ActorStation {
    /// Where uploaded scenarios are stored.
    pub(super) fn uploads_dir(&self) -> PathBuf {
        self.data_root.join("scenarios")
    }

    pub(super) fn scenario_entries(&self) -> Vec<Entry> {
        scenarios::entries(Some(&self.scenarios_dir), &self.uploads_dir())
    }

    fn entry(&self, name: &str) -> Result<Entry, StationError> {
        if !crate::api::handle::safe_name(name) {
            return Err(not_found(name));
        }
        self.scenario_entries()
            .into_iter()
            .find(|e| e.name == name)
            .ok_or_else(|| not_found(name))
    }

    /// The text of scenario `name`.
    pub(super) fn scenario_text(&self, name: &str) -> Result<String, StationError> {
        Ok(self.entry(name)?.text)
    }

    pub(super) fn scenario_detail(&self, name: &str) -> Result<ScenarioDetail, StationError> {
        let e = self.entry(name)?;
        let info = scenarios::info(&e).ok_or_else(|| {
            StationError::invalid("name", format!("scenario {name:?} does not load"))
        })?;
        let cfg = Config::from_layers(Some((&e.name, &e.text)), &[]).map_err(config_error)?;
        let mut config = serde_json::to_value(&cfg).map_err(internal)?;
        if let Some(o) = config.as_object_mut() {
            for k in STATION_SECTIONS {
                o.remove(k);
            }
        }
        Ok(ScenarioDetail {
            info,
            toml: e.text,
            config,
        })
    }

    pub(super) fn store_scenario(
        &self,
        req: &UploadScenario,
    ) -> Result<ScenarioInfo, StationError> {
        let text = scenarios::upload_text(req)?;
        let start = scenarios::as_start(&text);
        refuse_station_keys(&start)?;
        // validated exactly as a trial of it would be
        self.load_config(&start)?;
        if self.scenario_entries().iter().any(|e| e.name == req.name) {
            return Err(StationError::Conflict(format!(
                "a scenario named {:?} exists",
                req.name
            )));
        }
        let dir = self.uploads_dir();
        let count = std::fs::read_dir(&dir).map(|d| d.count()).unwrap_or(0);
        if count >= scenarios::MAX_UPLOADED {
            return Err(StationError::Conflict(format!(
                "at most {} uploaded scenarios; delete some first",
                scenarios::MAX_UPLOADED
            )));
        }
        std::fs::create_dir_all(&dir).map_err(internal)?;
        let tmp = dir.join(format!(".{}.tmp", req.name));
        std::fs::write(&tmp, &text).map_err(internal)?;
        std::fs::rename(&tmp, dir.join(format!("{}.toml", req.name))).map_err(internal)?;
        let e = Entry {
            name: req.name.clone(),
            source: Source::Uploaded,
            text,
        };
        scenarios::info(&e)
            .ok_or_else(|| StationError::Internal("stored scenario does not load".into()))
    }

    pub(super) fn remove_scenario(&self, name: &str) -> Result<(), StationError> {
        let e = self.entry(name)?;
        if e.source != Source::Uploaded {
            return Err(StationError::Conflict(format!(
                "scenario {name:?} is {}: only uploaded scenarios can be deleted",
                match e.source {
                    Source::Builtin => "built in",
                    _ => "from the scenario directory",
                }
            )));
        }
        std::fs::remove_file(self.uploads_dir().join(format!("{name}.toml"))).map_err(internal)
    }

    pub(super) async fn remove_trial(&self, id: &str) -> Result<(), StationError> {
        let dir = self.trial_dir(id)?;
        if self.running_id().await.as_deref() == Some(id) {
            return Err(StationError::Conflict(format!(
                "trial {id} is running; stop it first"
            )));
        }
        tokio::task::spawn_blocking(move || std::fs::remove_dir_all(dir).map_err(internal))
            .await
            .map_err(internal)??;
        tracing::info!(trial = id, "recording deleted");
        Ok(())
    }

    pub(super) async fn compare_trials(&self, ids: &[String]) -> Result<Comparison, StationError> {
        let mut dirs = Vec::new();
        for id in ids {
            dirs.push((id.clone(), self.trial_dir(id)?));
        }
        tokio::task::spawn_blocking(move || {
            let mut trials = Vec::new();
            for (id, dir) in dirs {
                let (series, mut summary) = recordings::series_in(&dir)
                    .map_err(|m| StationError::invalid("ids", format!("trial {id}: {m}")))?;
                let info = ActorStation::info(&dir, None);
                let js: serde_json::Value = std::fs::read_to_string(dir.join("summary.json"))
                    .ok()
                    .and_then(|t| serde_json::from_str(&t).ok())
                    .unwrap_or_default();
                summary.kp = js["kp"].as_f64();
                summary.law = js["law"].as_str().map(str::to_string);
                summary.agents = js["agents"].as_u64();
                summary.reason = js["reason"].as_str().map(str::to_string);
                trials.push(CompareEntry {
                    name: info.map(|i| i.name).unwrap_or_default(),
                    id,
                    summary,
                    series,
                });
            }
            Ok(Comparison { trials })
        })
        .await
        .map_err(internal)?
    }
}
