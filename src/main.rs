//! The swarmlab binary: parses the command line and runs the chosen job.

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

use clap::Parser;
use swarmlab::cli::{Cli, Command, ConfigAction, TrialAction};
use swarmlab::config::{Config, ConfigError};
use swarmlab::trial::{run_headless, HeadlessOptions, Summary};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            if e.downcast_ref::<ConfigError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn print_summary(s: &Summary, out: &Path) {
    println!(
        "{}: final E {:.2} % (min {:.2} %), final KL {:.4}, {} ticks in {:.2} s (tick p50 {:.0} us, p99 {:.0} us)\nrecording: {}",
        s.name,
        s.final_ebar_pct,
        s.min_ebar_pct,
        s.final_kl,
        s.ticks,
        s.wall_time_s,
        s.tick_compute_us.p50,
        s.tick_compute_us.p99,
        out.display()
    );
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let progress = std::io::stderr().is_terminal();
    match cli.command {
        None => {
            let cfg = Config::defaults()?;
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            let out = Path::new("data/trials").join(format!("{}-{stamp}", cfg.name));
            let s = run_headless(&cfg, &out, HeadlessOptions { progress })?;
            print_summary(&s, &out);
        }
        Some(Command::Trial {
            action:
                TrialAction::Run {
                    scenario,
                    out,
                    set,
                    quiet,
                },
        }) => {
            let cfg = Config::load(Some(&scenario), &set)?;
            let s = run_headless(
                &cfg,
                &out,
                HeadlessOptions {
                    progress: progress && !quiet,
                },
            )?;
            print_summary(&s, &out);
        }
        Some(Command::Control { snapshot }) => {
            let text = std::fs::read_to_string(&snapshot).map_err(|e| ConfigError::Io {
                path: snapshot.display().to_string(),
                reason: e.to_string(),
            })?;
            let input = swarmlab::snapshot::parse(&text)?;
            let out = swarmlab::snapshot::evaluate(&input);
            println!("{}", serde_json::to_string(&out)?);
        }
        Some(Command::Bench {
            dim,
            mesh,
            agents,
            ticks,
            interaction,
            threads,
            bandwidth,
            json,
        }) => {
            let args = swarmlab::bench::BenchArgs {
                dim,
                mesh,
                agents,
                ticks,
                interaction: interaction.into(),
                threads,
                bandwidth,
            };
            let r = swarmlab::bench::run(&args)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "dim {} mesh {} agents {} threads {} ({}): tick p50 {:.0} us p99 {:.0} us; control p50 {:.0} us",
                    r.dim, r.mesh, r.agents, r.threads, r.interaction, r.tick_us.p50, r.tick_us.p99, r.control_us.p50
                );
            }
        }
        Some(Command::Config {
            action: ConfigAction::Check { file },
        }) => {
            Config::load(Some(&file), &[])?;
            println!("{}: ok", file.display());
        }
    }
    Ok(())
}
