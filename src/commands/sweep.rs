//! `swarmlab sweep`: its arguments and what each form does (run locally, write or submit the
//! Slurm array job, `run-one`, `collect`).

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Subcommand;

use swarmlab::obs::logging::LogOptions;
use swarmlab::sweep::runner::{self, RunOptions, RunStatus};
use swarmlab::sweep::{slurm, SweepError, SweepRequest};

/// `swarmlab sweep SCENARIO --vary ... --out DIR`, `sweep run-one`, `sweep collect`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepCmd {
    #[command(subcommand)]
    pub action: Option<SweepAction>,
    #[command(flatten)]
    pub run: SweepArgs,
}

/// Arguments of a sweep run.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Scenario TOML, layered over config/default.toml.
    #[arg(required = true)]
    pub scenario: Option<PathBuf>,
    /// A varied key: control.kp=10,20,40 or control.kp=5:40:5 (START:STOP:STEP); values are
    /// read like --set. Repeat for a Cartesian product.
    #[arg(long = "vary", value_name = "KEY=VALUES")]
    pub vary: Vec<String>,
    /// Seeds per combination: seed, seed+1, ... (seed from the scenario or --set seed=S).
    #[arg(long, default_value_t = 1)]
    pub seeds: usize,
    /// Override a key in every trial: --set sim.duration=2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Run each trial through the station in lockstep with K simulated robots.
    #[arg(long)]
    pub robots: Option<usize>,
    /// The sweep directory: sweep.json, sweep.csv, plots, one folder per trial.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Trials at a time (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Write a Slurm array job (DIR/sweep.sbatch) instead of running.
    #[arg(long)]
    pub slurm: bool,
    /// A resource line for the array job: --slurm-opt=--time=00:10:00 (repeatable).
    #[arg(long = "slurm-opt", value_name = "OPTION", allow_hyphen_values = true)]
    pub slurm_opt: Vec<String>,
    /// Submit the array job with sbatch.
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Subcommand)]
pub enum SweepAction {
    /// Run trial INDEX of the sweep in DIR (what each Slurm array task does); a finished
    /// trial is skipped.
    RunOne { dir: PathBuf, index: usize },
    /// Build DIR/sweep.csv and the plots from whatever trials have finished.
    Collect { dir: PathBuf },
}

fn print_collected(dir: &std::path::Path, c: &swarmlab::sweep::Collected) {
    println!(
        "{}: {} trials ({} done, {} failed, {} running or interrupted, {} pending){}",
        dir.join("sweep.csv").display(),
        c.rows.len(),
        c.done,
        c.failed,
        c.running,
        c.pending,
        if c.plots.is_empty() {
            String::new()
        } else {
            format!("; plots: {}", c.plots.join(", "))
        }
    );
}

/// Runs one `sweep` command.
pub fn run(cmd: SweepCmd, log: &LogOptions) -> anyhow::Result<()> {
    super::logging::init_from_env(log)?;
    let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
    sweep(cmd, progress).map_err(anyhow::Error::from)
}

/// The command's work; `progress`: stderr is a terminal.
fn sweep(cmd: SweepCmd, progress: bool) -> Result<(), SweepError> {
    match cmd.action {
        Some(SweepAction::RunOne { dir, index }) => match runner::run_one(&dir, index)? {
            None => println!("trial {index}: finished before, skipped"),
            Some(o) if o.status == RunStatus::Done => {
                println!(
                    "trial {index}: done in {:.2} s on {}",
                    o.wall_time_s, o.host
                )
            }
            Some(o) => {
                eprintln!("trial {index}: failed: {}", o.error.unwrap_or_default());
                return Err(SweepError::TrialsFailed {
                    failed: 1,
                    total: 1,
                });
            }
        },
        Some(SweepAction::Collect { dir }) => {
            let c = swarmlab::sweep::collect(&dir)?;
            print_collected(&dir, &c);
        }
        None => {
            let a = cmd.run;
            let (Some(scenario), Some(dir)) = (a.scenario, a.out) else {
                return Err(SweepError::Arg {
                    arg: "sweep".into(),
                    reason: "needs a SCENARIO and --out DIR".into(),
                });
            };
            if a.jobs == Some(0) {
                return Err(SweepError::at_least_one("--jobs"));
            }
            if !a.slurm && !a.slurm_opt.is_empty() {
                return Err(SweepError::SlurmOpt(format!(
                    "{} (needs --slurm)",
                    a.slurm_opt.join(" ")
                )));
            }
            for o in &a.slurm_opt {
                slurm::option_line(o)?;
            }
            let req = SweepRequest {
                scenario,
                vary: a.vary,
                seeds: a.seeds,
                set: a.set,
                robots: a.robots,
            };
            let spec = runner::prepare(&dir, &req)?;
            let n = spec.trials.len();
            if a.slurm {
                let script = slurm::write(&dir, &spec, &a.slurm_opt)?;
                println!("{}: array job of {n} trials", script.display());
                if a.submit {
                    let id = slurm::submit(&script)?;
                    std::fs::write(dir.join("slurm").join("job-id"), format!("{id}\n"))
                        .map_err(SweepError::io(dir.join("slurm")))?;
                    println!(
                        "submitted array job {id}; when it is done: swarmlab sweep collect {}",
                        dir.display()
                    );
                }
                return Ok(());
            }
            let jobs = a.jobs.unwrap_or_else(|| {
                std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(1)
            });
            let opts = RunOptions {
                jobs,
                progress: progress && !a.quiet,
                stop: Arc::new(AtomicBool::new(false)),
            };
            eprintln!(
                "sweep: {n} trials ({} combinations x {} seeds), {jobs} at a time, in {}",
                n / spec.seeds.len().max(1),
                spec.seeds.len(),
                dir.display()
            );
            let report = runner::run_sweep(&dir, &spec, &opts)?;
            let c = swarmlab::sweep::collect(&dir)?;
            print_collected(&dir, &c);
            if !report.failed.is_empty() {
                for (i, e) in &report.failed {
                    eprintln!("sweep: trial {i} failed: {e}");
                }
                return Err(SweepError::TrialsFailed {
                    failed: report.failed.len(),
                    total: n,
                });
            }
        }
    }
    Ok(())
}
