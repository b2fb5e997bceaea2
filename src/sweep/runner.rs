//! Running a sweep's trials: the sweep directory's set-up (or its resume check), one trial in
//! its folder with its outcome in `sweep-trial.json`, and the local runner (N at a time, a
//! progress bar with an ETA, finished trials skipped, failed ones retried).

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::spec::{SweepRequest, SweepSpec, SCENARIO_FILE};
use super::SweepError;
use crate::headless::{run_headless, HeadlessOptions};

/// The outcome file in each trial's folder.
pub const OUTCOME_FILE: &str = "sweep-trial.json";

/// Where a trial stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Started and not finished: running now, or interrupted (re-run on resume).
    Running,
    Done,
    Failed,
}

/// `sweep-trial.json`: how a trial's last run went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    pub index: usize,
    pub status: RunStatus,
    pub error: Option<String>,
    /// Wall time of the run (also for station trials, whose summary lacks it).
    pub wall_time_s: f64,
    /// The machine that ran it (a cluster node's name on Slurm).
    pub host: String,
}

/// The status of a trial folder, `None` if it never started.
pub fn read_status(trial_dir: &Path) -> Option<TrialOutcome> {
    let text = std::fs::read_to_string(trial_dir.join(OUTCOME_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

fn write_status(trial_dir: &Path, s: &TrialOutcome) -> Result<(), SweepError> {
    // written whole and renamed, so `collect` never reads half a file
    let tmp = trial_dir.join(format!(".{OUTCOME_FILE}.tmp"));
    let json = serde_json::to_string_pretty(s).unwrap_or_default();
    std::fs::write(&tmp, json).map_err(SweepError::io(&tmp))?;
    std::fs::rename(&tmp, trial_dir.join(OUTCOME_FILE)).map_err(SweepError::io(trial_dir))
}

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_default()
}

/// Resolves the request and sets up `dir` (`sweep.json`, the scenario's copy); if `dir` already
/// holds a sweep, checks it is the same one and returns it (the resume path).
pub fn prepare(dir: &Path, req: &SweepRequest) -> Result<SweepSpec, SweepError> {
    let spec = SweepSpec::resolve(req)?;
    let text = std::fs::read_to_string(&req.scenario).map_err(SweepError::io(&req.scenario))?;
    if dir.join("sweep.json").exists() {
        let old = SweepSpec::read(dir)?;
        let mismatch = |what: &str| SweepError::Mismatch {
            dir: dir.to_path_buf(),
            what: what.to_string(),
        };
        if old.vary != spec.vary {
            return Err(mismatch("--vary"));
        }
        if old.seeds != spec.seeds {
            return Err(mismatch("the seeds"));
        }
        if old.set != spec.set {
            return Err(mismatch("--set"));
        }
        if old.robots != spec.robots {
            return Err(mismatch("--robots"));
        }
        let old_text = std::fs::read_to_string(dir.join(SCENARIO_FILE)).unwrap_or_default();
        if old_text != text {
            return Err(mismatch("the scenario file"));
        }
        return Ok(old);
    }
    std::fs::create_dir_all(dir).map_err(SweepError::io(dir))?;
    let scenario = dir.join(SCENARIO_FILE);
    std::fs::write(&scenario, text).map_err(SweepError::io(&scenario))?;
    let json = serde_json::to_string_pretty(&spec).unwrap_or_default();
    std::fs::write(dir.join("sweep.json"), json).map_err(SweepError::io(dir))?;
    Ok(spec)
}

/// Runs the trial's configuration in `tdir`; the error as text for `sweep-trial.json`.
fn execute(dir: &Path, spec: &SweepSpec, index: usize, tdir: &Path) -> Result<(), String> {
    let cfg = spec
        .config(&dir.join(SCENARIO_FILE), index)
        .map_err(|e| e.to_string())?;
    if spec.robots.is_some() {
        let station = crate::station::StationHandle::start(cfg).map_err(|e| e.to_string())?;
        let st = station.run_trial(Some(tdir.to_path_buf()));
        station.shutdown();
        let st = st.map_err(|e| e.to_string())?;
        match st.error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    } else {
        run_headless(&cfg, tdir, HeadlessOptions { progress: false })
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
}

/// Runs trial `index` of the sweep in `dir` into its folder, whatever its status, and records
/// the outcome; a failure of the trial itself is an outcome, not an error.
pub fn run_trial(dir: &Path, spec: &SweepSpec, index: usize) -> Result<TrialOutcome, SweepError> {
    let tdir = dir.join(&spec.trials[index].dir);
    std::fs::create_dir_all(&tdir).map_err(SweepError::io(&tdir))?;
    // a summary left by an earlier attempt must not pass for this run's
    let _ = std::fs::remove_file(tdir.join("summary.json"));
    let mut status = TrialOutcome {
        index,
        status: RunStatus::Running,
        error: None,
        wall_time_s: 0.0,
        host: hostname(),
    };
    write_status(&tdir, &status)?;
    let t0 = Instant::now();
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        execute(dir, spec, index, &tdir)
    }));
    status.wall_time_s = t0.elapsed().as_secs_f64();
    match result {
        Ok(Ok(())) => status.status = RunStatus::Done,
        Ok(Err(e)) => {
            status.status = RunStatus::Failed;
            status.error = Some(e);
        }
        Err(p) => {
            let what = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            status.status = RunStatus::Failed;
            status.error = Some(format!("the trial panicked: {what}"));
        }
    }
    write_status(&tdir, &status)?;
    Ok(status)
}

/// `sweep run-one DIR INDEX`: runs one trial unless it already finished (`None` then).
pub fn run_one(dir: &Path, index: usize) -> Result<Option<TrialOutcome>, SweepError> {
    let spec = SweepSpec::read(dir)?;
    if index >= spec.trials.len() {
        return Err(SweepError::Index {
            index,
            count: spec.trials.len(),
        });
    }
    let tdir = dir.join(&spec.trials[index].dir);
    if read_status(&tdir).is_some_and(|s| s.status == RunStatus::Done) {
        return Ok(None);
    }
    run_trial(dir, &spec, index).map(Some)
}

/// How the local runner runs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Trials at a time (at least 1).
    pub jobs: usize,
    /// Draw a progress bar with an ETA (on a terminal).
    pub progress: bool,
    /// Set to start no further trials (the running ones finish).
    pub stop: Arc<AtomicBool>,
}

/// What a local run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunReport {
    pub total: usize,
    /// Finished in an earlier run, not run again.
    pub skipped: usize,
    pub ran: usize,
    /// Failed in an earlier run and run again now.
    pub retried: usize,
    /// Trials that failed in this run: index and error.
    pub failed: Vec<(usize, String)>,
}

/// Runs every unfinished trial of the sweep in `dir`, `opts.jobs` at a time.
pub fn run_sweep(dir: &Path, spec: &SweepSpec, opts: &RunOptions) -> Result<RunReport, SweepError> {
    let mut report = RunReport {
        total: spec.trials.len(),
        ..RunReport::default()
    };
    let mut pending = Vec::new();
    for t in &spec.trials {
        match read_status(&dir.join(&t.dir)) {
            Some(s) if s.status == RunStatus::Done => report.skipped += 1,
            Some(s) if s.status == RunStatus::Failed => {
                eprintln!(
                    "sweep: retrying trial {} ({}), it failed before: {}",
                    t.index,
                    t.dir,
                    s.error.unwrap_or_default()
                );
                report.retried += 1;
                pending.push(t.index);
            }
            _ => pending.push(t.index),
        }
    }
    if report.skipped > 0 {
        eprintln!(
            "sweep: resuming, {} of {} trials finished before (skipped)",
            report.skipped, report.total
        );
    }
    let bar = if opts.progress {
        indicatif::ProgressBar::new(pending.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "sweep [{bar:40}] {pos}/{len} trials, {elapsed} elapsed, eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let next = AtomicUsize::new(0);
    let failed = Mutex::new(Vec::new());
    let ran = AtomicUsize::new(0);
    let first_error: Mutex<Option<SweepError>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.max(1).min(pending.len().max(1)) {
            s.spawn(|| loop {
                if opts.stop.load(Ordering::Relaxed) {
                    return;
                }
                let Some(&index) = pending.get(next.fetch_add(1, Ordering::Relaxed)) else {
                    return;
                };
                match run_trial(dir, spec, index) {
                    Ok(st) => {
                        ran.fetch_add(1, Ordering::Relaxed);
                        if let Some(e) = st.error {
                            bar.println(format!("sweep: trial {index} failed: {e}"));
                            failed
                                .lock()
                                .unwrap_or_else(|p| p.into_inner())
                                .push((index, e));
                        }
                    }
                    Err(e) => {
                        bar.println(format!("sweep: trial {index}: {e}"));
                        opts.stop.store(true, Ordering::Relaxed);
                        first_error
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .get_or_insert(e);
                    }
                }
                bar.inc(1);
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    report.ran = ran.into_inner();
    report.failed = failed.into_inner().unwrap_or_else(|p| p.into_inner());
    report.failed.sort_by_key(|f| f.0);
    Ok(report)
}
