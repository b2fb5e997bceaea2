//! The swarmlab binary: parses the command line and runs the chosen job.

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

use clap::Parser;
use swarmlab::cli::{CalibrateAction, Cli, Command, ConfigAction, TrialAction};

mod calibrate;
mod calibrate_motors;
use swarmlab::config::log::LogConfig;
use swarmlab::config::{Config, ConfigError};
use swarmlab::obs::logging::{self, LogOptions};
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

/// Starts tracing on stderr: `--log-level` > `RUST_LOG` > `log.level`, `--log-format` >
/// `log.format`; a bad filter is a configuration error (exit 2).
fn init_logging(cli: &LogOptions, cfg: &LogConfig) -> anyhow::Result<()> {
    let rust_log = std::env::var("RUST_LOG").ok();
    let r = logging::resolve(cli, rust_log.as_deref(), cfg);
    logging::init(&r).map_err(|e| match e {
        logging::LogError::Filter {
            source_name,
            reason,
        } => ConfigError::Invalid {
            key: source_name,
            reason,
        }
        .into(),
    })
}

/// `[log]` of the defaults with `SWARMLAB__LOG__*` applied, for commands without a config.
fn env_log_config() -> LogConfig {
    Config::load(None, &[]).map(|c| c.log).unwrap_or_default()
}

/// The HTTP address: `--bind`, else `$SWARMLAB_BIND`, else `http.listen`. Anything but
/// loopback needs `http.token` (a configuration error otherwise).
fn bind_addr(
    bind: Option<std::net::SocketAddr>,
    http: &swarmlab::config::HttpConfig,
) -> anyhow::Result<std::net::SocketAddr> {
    let addr = match (bind, std::env::var("SWARMLAB_BIND")) {
        (Some(b), _) => b,
        (None, Ok(v)) => v
            .parse()
            .map_err(|e| anyhow::anyhow!("SWARMLAB_BIND={v}: {e}"))?,
        (None, Err(_)) => http.listen.parse().map_err(|e| ConfigError::Invalid {
            key: "http.listen".into(),
            reason: format!("{e}"),
        })?,
    };
    if !addr.ip().is_loopback() && http.token.as_deref().map_or(true, str::is_empty) {
        return Err(ConfigError::Invalid {
            key: "http.token".into(),
            reason: format!(
                "required when the API binds to {addr} (not loopback); set SWARMLAB__HTTP__TOKEN"
            ),
        }
        .into());
    }
    Ok(addr)
}

/// `serve` and the default path: the actor station (with its configured simulated robots),
/// the operator API and dashboard on `bind`, and, unless `idle`, a first trial of `cfg`;
/// runs until SIGINT / SIGTERM, then shuts down through `station::shutdown` (the one path):
/// the trial is interrupted (robots stopped, recording closed), the server ends, the station
/// stops, all within `EXIT_WITHIN`.
fn serve(
    cfg: Config,
    bind: Option<std::net::SocketAddr>,
    scenarios: std::path::PathBuf,
    idle: bool,
) -> anyhow::Result<()> {
    use std::sync::Arc;
    use std::time::{Duration, Instant};
    use swarmlab::api::ActorStation;
    use swarmlab::station::shutdown::{exit_after, on_signals, Shutdown, EXIT_WITHIN};
    let bind = bind_addr(bind, &cfg.http)?;
    let options = swarmlab::api::ApiOptions::from_config(&cfg.http);
    std::fs::create_dir_all(&cfg.station.data_root)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let sd = Shutdown::new();
    // the handlers go in first: a signal during start-up takes the same path
    rt.block_on(async { on_signals(sd.trigger()) })?;
    let station = swarmlab::station::StationHandle::start(cfg.clone())?;
    tracing::info!(listen = %station.listen, "station: robots connect here");
    let trial = station.trial.clone();
    let res = rt.block_on(async move {
        let interrupted = sd.interrupt_trial(trial.clone());
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let api = ActorStation::connect(trial, cfg.clone(), scenarios).await?;
        println!(
            "swarmlab: serving http://{}/ (API under /api/v1)",
            listener.local_addr()?
        );
        if !idle && sd.trigger().cause().is_none() {
            let t = api.start_config(cfg).await?;
            println!("swarmlab: trial {} started ({} ticks)", t.id, t.ticks);
        }
        let mut stop = sd.listener();
        let guard = sd.guard();
        tracing::info!(
            auth_required = options.token.is_some(),
            protect_stream = options.token.is_some() && options.protect_stream,
            "api: serving"
        );
        let server = tokio::spawn(async move {
            let r = swarmlab::api::serve_with(listener, Arc::new(api), options, async move {
                stop.recv().await;
            })
            .await;
            drop(guard);
            r
        });
        let cause = sd.triggered().await;
        let t0 = Instant::now();
        exit_after(EXIT_WITHIN);
        tracing::info!(%cause, "swarmlab: shutting down");
        // open WebSockets can hold the server's graceful end: leave time for the station
        let left = EXIT_WITHIN.saturating_sub(Duration::from_millis(400));
        if let Err(e) = sd.complete(left).await {
            tracing::warn!(error = %e, "swarmlab: shutdown incomplete, leaving anyway");
        }
        if server.is_finished() {
            if let Ok(Err(e)) = server.await {
                tracing::error!(error = %e, "swarmlab: server failed");
            }
        }
        // finished unless `complete` timed out (it waits for this task's guard)
        let answer = if interrupted.is_finished() {
            interrupted.await.ok()
        } else {
            None
        };
        match answer {
            Some(Ok(st)) => tracing::info!(
                state = ?st.state,
                tick = st.tick,
                ms = t0.elapsed().as_secs_f64() * 1e3,
                %cause,
                "swarmlab: trial ended by the shutdown"
            ),
            _ => tracing::warn!("swarmlab: the trial did not answer the shutdown"),
        }
        anyhow::Ok(())
    });
    rt.shutdown_timeout(Duration::from_millis(200));
    station.shutdown();
    res
}

/// `trial run --robots K`: one trial of the station to its end, no HTTP.
fn station_trial(cfg: Config, out: Option<std::path::PathBuf>) -> anyhow::Result<()> {
    let station = swarmlab::station::StationHandle::start(cfg)?;
    tracing::info!(listen = %station.listen, "station: robots connect here");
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
    let log = LogOptions {
        level: cli.log_level.clone(),
        format: cli.log_format,
    };
    match cli.command {
        None => {
            // the default path: the station with its simulated robots, the API and dashboard,
            // and the default trial (SWARMLAB__* environment overrides apply)
            let mut cfg = Config::load(None, &[])?;
            init_logging(&log, &cfg.log)?;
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
            init_logging(&log, &cfg.log)?;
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
                set.push(format!("camera.source=\"{}\"", c.as_str()));
            }
            let cfg = Config::load(scenario.as_deref(), &set)?;
            init_logging(&log, &cfg.log)?;
            serve(cfg, bind, scenarios, idle)?;
        }
        Some(Command::Calibrate {
            action: CalibrateAction::Intrinsics(args),
        }) => {
            init_logging(&log, &env_log_config())?;
            calibrate::intrinsics(&args)?;
        }
        Some(Command::Calibrate {
            action: CalibrateAction::Motors(args),
        }) => {
            let cfg = Config::load(None, &args.set)?;
            init_logging(&log, &cfg.log)?;
            calibrate_motors::run(cfg, &args)?;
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
            left_trim_us,
            left_gain,
            right_trim_us,
            right_gain,
        }) => {
            let truth = swarmlab::robot_sim::servo_truth_from_args(
                [left_trim_us, right_trim_us],
                [left_gain, right_gain],
            )?;
            let addr = std::net::ToSocketAddrs::to_socket_addrs(&station)?
                .next()
                .ok_or_else(|| anyhow::anyhow!("--station {station}: no address"))?;
            let cfg = Config::load(None, &[])?; // ops: SWARMLAB__* env (link secrets) applies
            init_logging(&log, &cfg.log)?;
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
            opts.servo_truth = truth;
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
            init_logging(&log, &cfg.log)?;
            let s = run_headless(
                &cfg,
                &out,
                HeadlessOptions {
                    progress: progress && !quiet,
                },
            )?;
            print_summary(&s, &out);
        }
        Some(Command::Trial {
            action: TrialAction::Check { dir },
        }) => {
            let c = swarmlab::station::recording::check(&dir)?;
            println!("{}", serde_json::to_string(&c)?); // one line: for scripts and jq
            if !c.contiguous() {
                anyhow::bail!("{}: ticks missing from the recording", dir.display());
            }
        }
        Some(Command::Control { snapshot }) => {
            init_logging(&log, &env_log_config())?;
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
            sampling,
            json,
            host_jitter,
            work_ms,
        }) => {
            init_logging(&log, &env_log_config())?;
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
                sampling: sampling.into(),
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
            init_logging(&log, &env_log_config())?;
            Config::check_file(&file)?; // ops: report every problem
            println!("{}: ok", file.display());
        }
    }
    Ok(())
}
