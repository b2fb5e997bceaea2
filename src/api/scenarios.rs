//! Scenario presets: the ones built into the binary, those of the optional `--scenarios`
//! directory (a file there replaces the built-in preset of its name; a missing directory
//! is a warning at start, never an error), and those uploaded through the API (stored as
//! `<data_root>/scenarios/<name>.toml`, validated as `POST /trials` would take them).
//!
//! `GET /scenarios` lists them, `GET /scenarios/{name}` shows one's text and resolved
//! configuration, `POST /scenarios` uploads (TOML text or a JSON tree), `DELETE
//! /scenarios/{name}` removes an uploaded one.

pub use super::types::{ScenarioDetail, UploadScenario};
use std::path::{Path, PathBuf};

use axum::body::Bytes;
use axum::extract::{Path as UrlPath, State};
use axum::http::StatusCode;
use axum::Json;

use super::error::{ApiError, Problem};
use super::handle::{safe_name, InlineScenario, ScenarioInfo, StartTrial, StationError};
use super::state::{parse_object, AppState};
use crate::config::presets::PRESETS;
use crate::config::Config;

/// Longest scenario name.
pub(crate) const MAX_NAME: usize = 64;
/// Most uploaded scenarios kept.
pub(crate) const MAX_UPLOADED: usize = 256;

pub use crate::model::Source;

/// One scenario's text and where it is from.
#[derive(Debug, Clone)]
pub struct Entry {
    pub name: String,
    pub source: Source,
    pub text: String,
}

fn toml_files(dir: &Path) -> Vec<(String, PathBuf)> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<(String, PathBuf)> = rd
        .flatten()
        .filter_map(|e| {
            let path = e.path();
            let name = path
                .file_name()?
                .to_str()?
                .strip_suffix(".toml")?
                .to_string();
            (safe_name(&name) && path.is_file()).then_some((name, path))
        })
        .collect();
    out.sort();
    out
}

/// Every scenario: built-in ones, replaced by a directory file of the same name, then the
/// directory's others and the uploaded ones; sorted by name.
pub(crate) fn entries(dir: Option<&Path>, uploaded: &Path) -> Vec<Entry> {
    let mut out: Vec<Entry> = PRESETS
        .iter()
        .map(|(n, t)| Entry {
            name: n.to_string(),
            source: Source::Builtin,
            text: t.to_string(),
        })
        .collect();
    let mut add = |files: Vec<(String, PathBuf)>, source: Source| {
        for (name, path) in files {
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue;
            };
            match out.iter_mut().find(|e| e.name == name) {
                Some(e) if source == Source::Directory => {
                    *e = Entry { name, source, text };
                }
                Some(_) => {} // an upload never replaces another scenario
                None => out.push(Entry { name, source, text }),
            }
        }
    };
    if let Some(d) = dir {
        add(toml_files(d), Source::Directory);
    }
    add(toml_files(uploaded), Source::Uploaded);
    out.sort_by(|a, b| a.name.cmp(&b.name));
    out
}

fn first_comment(text: &str) -> String {
    text.lines()
        .find_map(|l| l.trim().strip_prefix('#').map(|c| c.trim().to_string()))
        .unwrap_or_default()
}

/// The list entry of a scenario, or `None` if it does not load.
pub fn info(e: &Entry) -> Option<ScenarioInfo> {
    let cfg = Config::from_layers(Some((&e.name, &e.text)), &[]).ok()?;
    Some(ScenarioInfo {
        name: e.name.clone(),
        description: first_comment(&e.text),
        agents: cfg.agents.count,
        dim: cfg.grid.dim,
        duration: cfg.sim.duration,
        source: Some(e.source),
    })
}

/// The TOML text of an upload (a JSON tree is converted), checked for size and syntax.
pub(crate) fn upload_text(req: &UploadScenario) -> Result<String, StationError> {
    if req.name.is_empty()
        || req.name.len() > MAX_NAME
        || !safe_name(&req.name)
        || req.name.contains('.')
    {
        return Err(StationError::invalid(
            "name",
            format!("1..={MAX_NAME} characters of [A-Za-z0-9_-]"),
        ));
    }
    match (&req.toml, &req.scenario) {
        (Some(t), None) => Ok(t.clone()),
        (None, Some(map)) => {
            let tree = toml::Value::try_from(map)
                .map_err(|e| StationError::invalid("scenario", e.to_string()))?;
            toml::to_string(&tree).map_err(|e| StationError::invalid("scenario", e.to_string()))
        }
        _ => Err(StationError::invalid(
            "toml",
            "give exactly one of `toml` (text) and `scenario` (a JSON object)",
        )),
    }
}

/// The request a trial of this upload would be started with (for the station's checks).
pub(crate) fn as_start(text: &str) -> StartTrial {
    StartTrial {
        scenario: None,
        inline: Some(InlineScenario::Toml(text.to_string())),
        overrides: Vec::new(),
    }
}

#[utoipa::path(get, path = "/api/v1/scenarios/{name}", params(("name" = String, Path)), responses(
    (status = 200, body = ScenarioDetail), (status = 404, body = Problem)))]
pub async fn scenario(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
) -> Result<Json<ScenarioDetail>, ApiError> {
    Ok(Json(s.station.scenario(&name).await?))
}

#[utoipa::path(post, path = "/api/v1/scenarios", request_body = UploadScenario, responses(
    (status = 201, body = ScenarioInfo), (status = 409, body = Problem, description = "a scenario of that name exists"),
    (status = 422, body = Problem)))]
pub(crate) async fn upload(
    State(s): State<AppState>,
    body: Bytes,
) -> Result<(StatusCode, Json<ScenarioInfo>), ApiError> {
    let req: UploadScenario = parse_object(&body)?;
    Ok((
        StatusCode::CREATED,
        Json(s.station.upload_scenario(req).await?),
    ))
}

#[utoipa::path(delete, path = "/api/v1/scenarios/{name}", params(("name" = String, Path)), responses(
    (status = 204, description = "deleted"), (status = 404, body = Problem),
    (status = 409, body = Problem, description = "a built-in or directory scenario")))]
pub async fn delete(
    State(s): State<AppState>,
    UrlPath(name): UrlPath<String>,
) -> Result<StatusCode, ApiError> {
    s.station.delete_scenario(&name).await?;
    Ok(StatusCode::NO_CONTENT)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_directory_replaces_builtins_and_uploads_add() {
        let dir = tempfile::tempdir().unwrap();
        let up = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("monomodal-tracking.toml"),
            "# mine\nname = \"monomodal-tracking\"\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("extra.toml"), "name = \"extra\"\n").unwrap();
        std::fs::write(up.path().join("extra.toml"), "name = \"shadow\"\n").unwrap();
        std::fs::write(up.path().join("mine.toml"), "name = \"mine\"\n").unwrap();
        std::fs::write(up.path().join(".hidden.toml"), "").unwrap();
        let e = entries(Some(dir.path()), up.path());
        let names: Vec<(&str, Source)> = e.iter().map(|e| (e.name.as_str(), e.source)).collect();
        assert_eq!(
            names,
            [
                ("extra", Source::Directory),
                ("mine", Source::Uploaded),
                ("monomodal-regulation", Source::Builtin),
                ("monomodal-tracking", Source::Directory),
                ("multimodal-regulation", Source::Builtin),
                ("multimodal-tracking", Source::Builtin),
            ]
        );
        let t = e.iter().find(|e| e.name == "monomodal-tracking").unwrap();
        assert_eq!(info(t).unwrap().description, "mine");
        // a missing directory only leaves the built-in ones
        let e = entries(
            Some(Path::new("/nonexistent/scenarios")),
            Path::new("/nonexistent/up"),
        );
        assert_eq!(e.len(), PRESETS.len());
    }

    #[test]
    fn upload_names_and_bodies_are_checked() {
        let up = |name: &str, toml: Option<&str>| UploadScenario {
            name: name.into(),
            toml: toml.map(str::to_string),
            scenario: None,
        };
        assert!(upload_text(&up("ok-1", Some("name = 'x'"))).is_ok());
        for bad in ["", "../x", "a.b", &"x".repeat(65)] {
            assert!(
                matches!(upload_text(&up(bad, Some(""))), Err(StationError::Invalid { field, .. }) if field == "name"),
                "{bad:?}"
            );
        }
        assert!(upload_text(&up("x", None)).is_err());
        let json = UploadScenario {
            name: "j".into(),
            toml: None,
            scenario: serde_json::from_str(r#"{"control": {"kp": 5.0}}"#).unwrap(),
        };
        assert!(upload_text(&json).unwrap().contains("kp = 5.0"));
    }
}
