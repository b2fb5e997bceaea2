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
        Some(Command::Serve {
            bind,
            data,
            scenarios,
        }) => serve(bind, data, scenarios)?,
        Some(Command::Config {
            action: ConfigAction::Check { file },
        }) => {
            Config::load(Some(&file), &[])?;
            println!("{}: ok", file.display());
        }
    }
    Ok(())
}

async fn terminate_signal() {
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(t) => t,
                Err(_) => {
                    let _ = tokio::signal::ctrl_c().await;
                    return;
                }
            };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn serve(
    bind: std::net::SocketAddr,
    data: std::path::PathBuf,
    scenarios: std::path::PathBuf,
) -> anyhow::Result<()> {
    use std::sync::Arc;
    use swarmlab::api::{LocalOptions, LocalStation};
    std::fs::create_dir_all(&data)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let station = LocalStation::new(LocalOptions::new(data, scenarios));
        println!(
            "swarmlab: serving http://{}/ (API under /api/v1)",
            listener.local_addr()?
        );
        let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
        let shutdown = async move {
            let _ = stop_rx.wait_for(|v| *v).await;
        };
        let server = tokio::spawn(swarmlab::api::serve(
            listener,
            Arc::new(station.clone()),
            shutdown,
        ));
        terminate_signal().await;
        eprintln!("swarmlab: shutting down");
        let _ = stop_tx.send(true);
        // Open WebSockets would hold a graceful shutdown forever: give them a moment, then go.
        let _ = tokio::time::timeout(std::time::Duration::from_secs(2), server).await;
        station.shutdown().await;
        anyhow::Ok(())
    })
}
