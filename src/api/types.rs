//! The operator API's own request and reply bodies (jobs, recordings' annotations and
//! comparisons, scenario uploads and views): shared by the handlers and the `StationApi`
//! seam (`handle.rs`), which imports them from here rather than from the handlers; nothing
//! here imports the seam.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::Problem;
use crate::model::ScenarioInfo;

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    Running,
    Done,
    Failed,
}

/// A job as reported.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Job {
    pub job: String,
    /// "calibration".
    pub kind: String,
    pub robot: String,
    pub state: JobState,
    /// 0..=1: the elapsed share of `expected_s` while running (at most 0.99), 1 when done.
    pub progress: f64,
    pub(crate) started_ms: u64,
    pub(crate) elapsed_s: f64,
    /// How long the plan should take.
    pub expected_s: f64,
    /// The outcome when done (for a calibration: the fit, the spins, the stored answer).
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// Why it failed, as the problem the synchronous call would have answered.
    pub error: Option<Problem>,
}

/// `PUT /trials/{id}/annotation`; also shown as `note` and `tags` in the history.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Annotation {
    #[serde(default)]
    pub note: String,
    #[serde(default)]
    pub tags: Vec<String>,
}

/// The summary figures of one trial in a comparison.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct CompareSummary {
    pub final_ebar_pct: f64,
    pub min_ebar_pct: f64,
    pub final_kl: f64,
    pub max_kl: f64,
    pub ticks: u64,
    pub sim_time: f64,
    /// From summary.json, when there is one.
    pub kp: Option<f64>,
    pub law: Option<String>,
    pub agents: Option<u64>,
    pub reason: Option<String>,
}

/// Downsampled series of one trial.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema, PartialEq)]
pub struct Series {
    pub t: Vec<f64>,
    pub ebar_pct: Vec<f64>,
    pub kl: Vec<f64>,
}

/// One trial of a comparison.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CompareEntry {
    pub id: String,
    pub name: String,
    pub summary: CompareSummary,
    pub series: Series,
}

/// `GET /compare`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Comparison {
    pub trials: Vec<CompareEntry>,
}

/// `GET /scenarios/{name}`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ScenarioDetail {
    #[serde(flatten)]
    pub info: ScenarioInfo,
    /// The scenario file as stored.
    pub toml: String,
    /// The configuration a trial of it runs with (defaults, the scenario, the station's own
    /// sections left out), as JSON.
    #[schema(value_type = Object)]
    pub config: serde_json::Value,
}

/// `POST /scenarios`: a name and exactly one of `toml` and `scenario`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UploadScenario {
    /// `[A-Za-z0-9_-]`, 1..=64 characters, not the name of an existing scenario.
    pub name: String,
    /// Scenario TOML text.
    #[serde(default)]
    pub toml: Option<String>,
    /// The same tree as a JSON object.
    #[serde(default)]
    #[schema(value_type = Option<Object>)]
    pub scenario: Option<serde_json::Map<String, serde_json::Value>>,
}
