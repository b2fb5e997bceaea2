//! The checks [`super::ActorStation`] makes before it asks the station: a trial request that
//! would change the station's own sections, robot ids; and the mapping of configuration
//! errors and status snapshots to the API's types. Live changes are checked on their own path
//! (`station::live_check`).

use crate::api::handle::*;
use crate::config::ConfigError;
use crate::station::estimator::TrackStatus;
use crate::station::trial::api::ApiSnapshot;

pub(super) fn config_error(e: ConfigError) -> StationError {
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

/// The sections a trial cannot change: they describe the station (its robots, arena,
/// camera, clock, safety, recording and operations), fixed when it started.
pub(crate) const STATION_SECTIONS: [&str; 10] = [
    "station",
    "robots",
    "arena",
    "camera",
    "tracking",
    "safety",
    "recording",
    "http",
    "link",
    "log",
];

/// Refuses an override or inline key of a section the station fixes, naming the key.
pub(crate) fn refuse_station_keys(req: &StartTrial) -> Result<(), StationError> {
    let refuse = |key: &str| {
        StationError::invalid(
            key,
            "a station setting: fixed when the station started, a trial cannot change it",
        )
    };
    for o in &req.overrides {
        let key = o.split('=').next().unwrap_or("").trim();
        let section = key.split('.').next().unwrap_or("");
        if STATION_SECTIONS.contains(&section) {
            return Err(refuse(key));
        }
    }
    let keys: Vec<String> = match &req.inline {
        Some(InlineScenario::Toml(text)) => text
            .parse::<toml::Table>()
            .map(|t| t.keys().cloned().collect())
            .unwrap_or_default(), // a syntax error is reported by the config loader
        Some(InlineScenario::Json(map)) => map.keys().cloned().collect(),
        None => Vec::new(),
    };
    match keys.iter().find(|k| STATION_SECTIONS.contains(&k.as_str())) {
        Some(k) => Err(refuse(k)),
        None => Ok(()),
    }
}

pub(super) fn robot_id(id: &str) -> Result<u16, StationError> {
    id.parse().map_err(|_| StationError::NotFound {
        what: "robot",
        id: id.into(),
    })
}

pub(super) fn robot_infos(s: &ApiSnapshot) -> Vec<RobotInfo> {
    s.status
        .robots
        .iter()
        .map(|r| RobotInfo {
            held: s.held.contains(&r.robot_id),
            id: r.robot_id.to_string(),
            connected: r.connected,
            rtt_ms: r.rtt_us.map(|us| us / 1000.0),
            battery: s.battery.get(&r.robot_id).copied(),
            tracking_error: r.tracking_error_m.filter(|_| r.pose.is_some()),
            found: r.track.is_some_and(|t| t != TrackStatus::Lost),
            observed: r.observed,
            figures: r.figures,
        })
        .collect()
}
