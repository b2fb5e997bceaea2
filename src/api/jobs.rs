//! Long operations as jobs: `POST /robots/{id}/calibrate` answers 202 with a job at once
//! and the motor calibration runs on; `GET /jobs/{id}` reports its state, its progress (the
//! elapsed share of the plan's expected duration, 1 when done) and its result or error;
//! `GET /jobs` lists the recent ones (the last [`KEEP`]).

pub use super::types::{Job, JobState};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use axum::extract::{Path, State};
use axum::Json;

use super::error::{ApiError, Problem};
use super::handle::StationError;
use super::state::AppState;

/// Jobs kept for `GET /jobs`.
pub(crate) const KEEP: usize = 32;

#[derive(Debug)]
struct JobEntry {
    job: Job,
    t0: Instant,
}

/// The station's jobs.
#[derive(Debug, Default)]
pub(crate) struct Jobs {
    next: AtomicU64,
    list: Mutex<VecDeque<JobEntry>>,
}

impl Jobs {
    /// Registers a running job and returns its id.
    pub fn start(&self, kind: &str, robot: &str, expected_s: f64, started_ms: u64) -> Job {
        let n = self.next.fetch_add(1, Ordering::Relaxed) + 1;
        let job = Job {
            job: format!("{kind}-{n}"),
            kind: kind.into(),
            robot: robot.into(),
            state: JobState::Running,
            progress: 0.0,
            started_ms,
            elapsed_s: 0.0,
            expected_s,
            result: None,
            error: None,
        };
        if let Ok(mut l) = self.list.lock() {
            l.push_front(JobEntry {
                job: job.clone(),
                t0: Instant::now(),
            });
            while l.len() > KEEP {
                // drop the oldest finished one first; a running one only if all run
                match l.iter().rposition(|e| e.job.state != JobState::Running) {
                    Some(i) => {
                        l.remove(i);
                    }
                    None => {
                        l.pop_back();
                    }
                }
            }
        }
        job
    }

    /// Records the outcome of job `id`.
    pub fn finish(&self, id: &str, outcome: Result<serde_json::Value, StationError>) {
        let Ok(mut l) = self.list.lock() else { return };
        let Some(e) = l.iter_mut().find(|e| e.job.job == id) else {
            return;
        };
        e.job.elapsed_s = e.t0.elapsed().as_secs_f64();
        match outcome {
            Ok(v) => {
                e.job.state = JobState::Done;
                e.job.progress = 1.0;
                e.job.result = Some(v);
            }
            Err(err) => {
                e.job.state = JobState::Failed;
                e.job.error = Some(ApiError::from(err).problem());
            }
        }
    }

    fn view(e: &JobEntry) -> Job {
        let mut j = e.job.clone();
        if j.state == JobState::Running {
            j.elapsed_s = e.t0.elapsed().as_secs_f64();
            j.progress = if j.expected_s > 0.0 {
                (j.elapsed_s / j.expected_s).min(0.99)
            } else {
                0.0
            };
        }
        j
    }

    pub fn get(&self, id: &str) -> Option<Job> {
        let l = self.list.lock().ok()?;
        l.iter().find(|e| e.job.job == id).map(Self::view)
    }

    /// Newest first.
    pub fn all(&self) -> Vec<Job> {
        self.list
            .lock()
            .map(|l| l.iter().map(Self::view).collect())
            .unwrap_or_default()
    }

    /// Whether a job of `kind` runs.
    pub fn running(&self, kind: &str) -> Option<Job> {
        let l = self.list.lock().ok()?;
        l.iter()
            .find(|e| e.job.kind == kind && e.job.state == JobState::Running)
            .map(Self::view)
    }
}

#[utoipa::path(get, path = "/api/v1/jobs/{id}", params(("id" = String, Path)), responses(
    (status = 200, body = Job), (status = 404, body = Problem)))]
pub async fn job(State(s): State<AppState>, Path(id): Path<String>) -> Result<Json<Job>, ApiError> {
    Ok(Json(s.station.job(&id).await?))
}

#[utoipa::path(get, path = "/api/v1/jobs", responses((status = 200, body = [Job])))]
pub async fn jobs(State(s): State<AppState>) -> Json<Vec<Job>> {
    Json(s.station.jobs().await)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_report_progress_and_outcomes() {
        let j = Jobs::default();
        let a = j.start("calibration", "1", 100.0, 5);
        assert_eq!(a.state, JobState::Running);
        assert!(j.running("calibration").is_some());
        let b = j.start("calibration", "2", 0.0, 6);
        j.finish(&a.job, Ok(serde_json::json!({"ok": true})));
        j.finish(
            &b.job,
            Err(StationError::Failed("robot 2 timed out".into())),
        );
        let a = j.get(&a.job).unwrap();
        assert_eq!((a.state, a.progress), (JobState::Done, 1.0));
        assert_eq!(a.result.unwrap()["ok"], true);
        let b = j.get(&b.job).unwrap();
        assert_eq!(b.state, JobState::Failed);
        assert_eq!(b.error.unwrap().status, 502);
        assert!(j.running("calibration").is_none());
        assert_eq!(j.all().len(), 2);
        for i in 0..(KEEP + 5) {
            let x = j.start("calibration", "3", 1.0, i as u64);
            j.finish(&x.job, Ok(serde_json::Value::Null));
        }
        assert_eq!(j.all().len(), KEEP);
        assert!(j.get("nope").is_none());
    }
}
