//! `swarmlab serve` and the default `cargo run` path: the actor station (with its configured
//! simulated robots), the operator API and dashboard, and, unless idle, a first trial; runs
//! until SIGINT / SIGTERM and shuts down through `station::shutdown`, the one path.

use swarmlab::config::{Config, ConfigError};
use swarmlab::obs::logging::LogOptions;

use super::cli::ServeArgs;

/// The default path of `cargo run`: the embedded configuration (with `SWARMLAB__*`
/// environment overrides), its simulated robots, the API and dashboard, the default trial.
pub fn default(log: &LogOptions) -> anyhow::Result<()> {
    let mut cfg = Config::load(None, &[])?;
    super::logging::init(log, &cfg.log)?;
    if let Ok(listen) = std::env::var("SWARMLAB_ROBOT_LISTEN") {
        cfg.station.listen = listen;
    }
    serve(cfg, None, "config/scenarios".into(), false)
}

/// `swarmlab serve [SCENARIO] ...`.
pub fn run(a: &ServeArgs, log: &LogOptions) -> anyhow::Result<()> {
    let mut set = a.set.clone();
    if let Some(c) = a.camera {
        set.push(format!("camera.source=\"{}\"", c.as_str()));
    }
    let cfg = Config::load(a.scenario.as_deref(), &set)?;
    super::logging::init(log, &cfg.log)?;
    serve(cfg, a.bind, a.scenarios.clone(), a.idle)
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
    if !addr.ip().is_loopback() && http.token.as_deref().is_none_or(str::is_empty) {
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
pub fn serve(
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
    if let Some(p) = &station.poses {
        tracing::info!(listen = %p.addr(), "station: robot-sim publishes robot poses here");
    }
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
        // the task drops its guard just before it returns: `complete` may resolve a moment
        // before the task has; it has answered unless it is still waiting on the trial
        let answer = tokio::time::timeout(Duration::from_millis(150), interrupted).await;
        match answer {
            Ok(Ok(Ok(st))) => tracing::info!(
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
