//! `GET /api/v1/params` (every live parameter with its running value, range, unit and
//! description, from the one table in `config::params`) and `GET /api/v1/trials/{id}/params`
//! (a trial's parameter history: its start values from the recorded `config.toml`, then each
//! `set_params` / `set_desired` event of `events.jsonl`).

use std::path::Path;

use axum::extract::{Path as UrlPath, State};
use axum::Json;

use super::error::{ApiError, Problem};
use super::handle::{ParamChange, ParamHistory, ParamValue, ParamsReport, StationError};
use super::state::AppState;
use crate::config::params::{table, LiveParams};
use crate::continuum::DesiredSpec;
use crate::recording::{read_events, Event};

/// The table with the running `values` of a trial on a `mesh`-node grid.
pub fn report(trial: Option<String>, values: LiveParams, mesh: usize) -> ParamsReport {
    let v = serde_json::to_value(values).unwrap_or_default();
    let params = table(mesh)
        .into_iter()
        .map(|spec| {
            let live = !spec.name.starts_with("modes[]");
            let value = v
                .get(&spec.name)
                .cloned()
                .unwrap_or(serde_json::Value::Null);
            ParamValue { spec, value, live }
        })
        .collect();
    ParamsReport { trial, params }
}

fn start_values(dir: &Path) -> Option<(LiveParams, DesiredSpec)> {
    let text = std::fs::read_to_string(dir.join("config.toml")).ok()?;
    let tree: toml::Value = toml::from_str(&text).ok()?;
    let get = |a: &str, b: &str| tree.get(a).and_then(|t| t.get(b)).cloned();
    let kp = get("control", "kp")?.as_float()?;
    let law = get("control", "law")
        .and_then(|l| l.try_into().ok())
        .unwrap_or_default();
    let speed_limit = get("control", "speed_limit").and_then(|v| v.as_float());
    let bandwidth = get("density", "bandwidth")?.as_float()?;
    let desired: DesiredSpec = tree.get("desired")?.clone().try_into().ok()?;
    Some((
        LiveParams {
            kp,
            law,
            bandwidth,
            speed_limit,
        },
        desired,
    ))
}

/// Reads the history of the recording in `dir` (a torn last event line is skipped).
pub fn history(id: &str, dir: &Path) -> Result<ParamHistory, StationError> {
    let mut changes = Vec::new();
    let mut params = None;
    if let Some((p, d)) = start_values(dir) {
        params = Some(p);
        changes.push(ParamChange {
            tick: 0,
            event: "start".into(),
            params,
            desired: Some(d),
        });
    }
    // a log that cannot be read has no changes to list
    let (lines, _) = read_events(&dir.join("events.jsonl")).unwrap_or_default();
    for l in lines {
        match l.event {
            Event::SetParams {
                kp,
                law,
                bandwidth,
                speed_limit,
                ..
            } => {
                params = Some(LiveParams {
                    kp,
                    law,
                    bandwidth,
                    speed_limit,
                });
                changes.push(ParamChange {
                    tick: l.tick,
                    event: "set_params".into(),
                    params,
                    desired: None,
                });
            }
            Event::SetDesired { desired } => changes.push(ParamChange {
                tick: l.tick,
                event: "set_desired".into(),
                params,
                desired: Some(desired),
            }),
            _ => {}
        }
    }
    Ok(ParamHistory {
        id: id.into(),
        changes,
    })
}

#[utoipa::path(get, path = "/api/v1/params", responses(
    (status = 200, body = ParamsReport, description = "every live parameter: its running value (the defaults when idle), range, unit and description")))]
pub async fn params(State(s): State<AppState>) -> Result<Json<ParamsReport>, ApiError> {
    Ok(Json(s.station.params().await?))
}

#[utoipa::path(get, path = "/api/v1/trials/{id}/params", params(("id" = String, Path)), responses(
    (status = 200, body = ParamHistory, description = "the start values and every live change, with its tick"),
    (status = 404, body = Problem)))]
pub(crate) async fn trial_params(
    State(s): State<AppState>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<ParamHistory>, ApiError> {
    Ok(Json(s.station.trial_params(&id).await?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn history_reads_the_start_and_each_change() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = crate::config::Config::defaults().unwrap();
        std::fs::write(
            dir.path().join("config.toml"),
            toml::to_string(&cfg).unwrap(),
        )
        .unwrap();
        let events = [
            r#"{"tick":0,"event":"start","detail":{}}"#,
            r#"{"tick":7,"event":"set_params","detail":{"kp":5.5,"law":"paper","bandwidth":0.3,"speed_limit":null}}"#,
            r#"{"tick":9,"event":"set_desired","detail":{"desired":{"modes":[{"mean":[1.0,0.0],"kappa":[2.0,2.0]}]}}}"#,
            r#"{"tick":12,"event":"set_par"#,
        ];
        std::fs::write(dir.path().join("events.jsonl"), events.join("\n")).unwrap();
        let h = history("x", dir.path()).unwrap();
        let ticks: Vec<u64> = h.changes.iter().map(|c| c.tick).collect();
        assert_eq!(ticks, [0, 7, 9]);
        assert_eq!(h.changes[0].params.unwrap().kp, cfg.control.kp);
        assert_eq!(h.changes[1].params.unwrap().kp, 5.5);
        assert_eq!(
            h.changes[2].params.unwrap().law,
            crate::continuum::Law::Paper
        );
        assert_eq!(
            h.changes[2].desired.as_ref().unwrap().modes[0].mean,
            [1.0, 0.0]
        );
    }

    #[test]
    fn the_report_has_the_running_values() {
        let p = LiveParams {
            kp: 7.0,
            law: crate::continuum::Law::Tracking,
            bandwidth: 0.4,
            speed_limit: None,
        };
        let r = report(Some("t".into()), p, 64);
        let kp = r.params.iter().find(|v| v.spec.name == "kp").unwrap();
        assert_eq!(kp.value, 7.0);
        assert!(kp.live);
        let bw = r
            .params
            .iter()
            .find(|v| v.spec.name == "bandwidth")
            .unwrap();
        assert!(
            matches!(bw.spec.range, crate::config::params::Range::Number { min, .. } if (min - 4.0 * std::f64::consts::PI / 64.0).abs() < 1e-12)
        );
    }
}
