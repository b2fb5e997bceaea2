//! The swarmlab binary: parses the command line and runs the chosen job.

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

use clap::Parser;
use swarmlab::cli::{CalibrateAction, Cli, Command, ConfigAction, TrialAction};

mod calibrate;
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

/// The HTTP address: `--bind`, else `$SWARMLAB_BIND`, else 127.0.0.1:8080.
fn bind_addr(bind: Option<std::net::SocketAddr>) -> anyhow::Result<std::net::SocketAddr> {
    if let Some(b) = bind {
        return Ok(b);
    }
    match std::env::var("SWARMLAB_BIND") {
        Ok(v) => v
            .parse()
            .map_err(|e| anyhow::anyhow!("SWARMLAB_BIND={v}: {e}")),
        Err(_) => Ok(std::net::SocketAddr::from(([127, 0, 0, 1], 8080))),
    }
}

/// Resolves on ctrl-c or SIGTERM.
async fn terminate_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// `serve` and the default path: the actor station (with its configured simulated robots),
/// the operator API and dashboard on `bind`, and, unless `idle`, a first trial of `cfg`;
/// runs until ctrl-c / SIGTERM, then ends the trial, the server and the station.
fn serve(
    cfg: Config,
    bind: Option<std::net::SocketAddr>,
    scenarios: std::path::PathBuf,
    idle: bool,
) -> anyhow::Result<()> {
    use std::sync::Arc;
    use std::time::Duration;
    use swarmlab::api::ActorStation;
    let bind = bind_addr(bind)?;
    std::fs::create_dir_all(&cfg.station.data_root)?;
    let station = swarmlab::station::StationHandle::start(cfg.clone())?;
    eprintln!("station: robots connect to {}", station.listen);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let trial = station.trial.clone();
    let res = rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let api = ActorStation::connect(trial, cfg.clone(), scenarios).await?;
        println!(
            "swarmlab: serving http://{}/ (API under /api/v1)",
            listener.local_addr()?
        );
        if !idle {
            let t = api.start_config(cfg).await?;
            println!("swarmlab: trial {} started ({} ticks)", t.id, t.ticks);
        }
        let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
        let shutdown = async move {
            let _ = stop_rx.wait_for(|v| *v).await;
        };
        let server = tokio::spawn(swarmlab::api::serve(
            listener,
            Arc::new(api.clone()),
            shutdown,
        ));
        terminate_signal().await;
        eprintln!("swarmlab: shutting down");
        let _ = stop_tx.send(true);
        api.shutdown().await;
        // open WebSockets would hold a graceful shutdown forever: give them a moment, then go
        let _ = tokio::time::timeout(Duration::from_millis(500), server).await;
        anyhow::Ok(())
    });
    rt.shutdown_timeout(Duration::from_millis(200));
    station.shutdown();
    res
}

/// `trial run --robots K`: one trial of the station to its end, no HTTP.
fn station_trial(cfg: Config, out: Option<std::path::PathBuf>) -> anyhow::Result<()> {
    let station = swarmlab::station::StationHandle::start(cfg)?;
    eprintln!("station listening on {}", station.listen);
    let st = station.run_trial(out)?;
    station.shutdown();
    println!(
        "{}: {:?} after {} ticks, final E {:.2} % (arena), mean tracking error {:.3} m, min robot distance {:.3} m, robot-ticks outside arena {}, safety clamps {}, rx errors {}, tick latency p99 {:.0} us",
        st.name, st.state, st.tick, st.ebar_pct, st.mean_tracking_error_m, st.min_robot_distance_m,
        st.robot_ticks_outside_arena, st.safety_clamps, st.rx_errors, st.tick_latency_p99_us
    );
    if let Some(d) = &st.out_dir {
        println!("recording: {}", d.display());
    }
    if let Some(e) = st.error {
        anyhow::bail!("trial failed: {e}");
    }
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let progress = std::io::stderr().is_terminal();
    match cli.command {
        None => {
            // the default path: the station with its simulated robots, the API and dashboard,
            // and the default trial
            let mut cfg = Config::defaults()?;
            if let Ok(listen) = std::env::var("SWARMLAB_ROBOT_LISTEN") {
                cfg.station.listen = listen;
            }
            serve(cfg, None, "config/scenarios".into(), false)?;
        }
        Some(Command::Trial {
            action:
                TrialAction::Run {
                    scenario,
                    out,
                    set,
                    quiet: _,
                    robots: Some(k),
                },
        }) => {
            let mut set = set;
            set.push("station.mode=\"lockstep\"".into());
            set.push("station.listen=\"127.0.0.1:0\"".into());
            set.push(format!(
                "robots.ids=[{}]",
                (1..=k).map(|i| i.to_string()).collect::<Vec<_>>().join(",")
            ));
            set.push("robots.initial=[]".into());
            let cfg = Config::load(Some(&scenario), &set)?;
            station_trial(cfg, Some(out))?;
        }
        Some(Command::Serve {
            scenario,
            set,
            bind,
            scenarios,
            idle,
            camera,
        }) => {
            let mut set = set;
            if let Some(c) = camera {
                set.push(format!("camera.source=\"{}\"", c.as_config()));
            }
            let cfg = Config::load(scenario.as_deref(), &set)?;
            serve(cfg, bind, scenarios, idle)?;
        }
        Some(Command::Calibrate {
            action: CalibrateAction::Intrinsics(args),
        }) => {
            calibrate::intrinsics(&args)?;
        }
        Some(Command::RobotSim {
            id,
            station,
            x,
            y,
            theta,
            lockstep,
            wheel_noise,
            latency_ms,
        }) => {
            let addr = std::net::ToSocketAddrs::to_socket_addrs(&station)?
                .next()
                .ok_or_else(|| anyhow::anyhow!("--station {station}: no address"))?;
            let cfg = Config::load(None, &[])?; // ops: SWARMLAB__* env (link secrets) applies
            let mut opts = swarmlab::robot_sim::SimOptions::from_config(
                &cfg,
                id,
                addr,
                swarmlab::robotics::Pose { x, y, theta },
                None,
            );
            opts.per_command = lockstep;
            opts.wheel_noise = wheel_noise;
            opts.latency_ms = latency_ms;
            let stop = std::sync::atomic::AtomicBool::new(false);
            swarmlab::robot_sim::run_sim_robot(opts, &stop);
        }
        Some(Command::Trial {
            action:
                TrialAction::Run {
                    scenario,
                    out,
                    set,
                    quiet,
                    robots: None,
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
            host_jitter,
            work_ms,
        }) => {
            if let Some(seconds) = host_jitter {
                let r = swarmlab::jitter::run(seconds, work_ms);
                println!("{}", serde_json::to_string_pretty(&r)?);
                return Ok(());
            }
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
            Config::check_file(&file)?; // ops: report every problem
            println!("{}: ok", file.display());
        }
    }
    Ok(())
}
