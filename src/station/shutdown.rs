//! ops: graceful shutdown of `serve` on SIGINT/SIGTERM: the trial is stopped (robots commanded
//! to stop, recording closed), the interruption is recorded as an `interrupted` event, and a
//! watchdog exits the process if that takes longer than [`EXIT_WITHIN`].
//!
//! Hook in `serve` (src/main.rs), after `StationHandle::start` and after `station.shutdown()`:
//! `let sd = swarmlab::station::shutdown::Shutdown::install(&station)?;` ...
//! `sd.record(&st);`

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actix::Addr;

use super::trial::{StopTrial, Trial, TrialStatus};
use super::StationHandle;

/// The process exits at most this long after the first signal.
pub const EXIT_WITHIN: Duration = Duration::from_secs(2);

/// Shutdown errors.
#[derive(Debug, thiserror::Error)]
pub enum ShutdownError {
    #[error("cannot install signal handlers: {0}")]
    Install(String),
    #[error("cannot record the interruption in {path}: {reason}")]
    Record { path: String, reason: String },
}

/// What happened: which signal arrived, when.
#[derive(Debug, Clone)]
struct Fired {
    signal: &'static str,
    at: Instant,
}

/// The installed handler; dropping it does not uninstall the signal handlers.
#[derive(Debug, Clone)]
pub struct Shutdown {
    trial: Addr<Trial>,
    fired: Arc<Mutex<Option<Fired>>>,
    requested: Arc<AtomicBool>,
    watchdog: Option<Duration>,
}

impl Shutdown {
    /// Handles SIGINT and SIGTERM for `station`, with the [`EXIT_WITHIN`] watchdog.
    pub fn install(station: &StationHandle) -> Result<Self, ShutdownError> {
        Self::install_with(station, Some(EXIT_WITHIN))
    }

    /// As [`Shutdown::install`]; `watchdog: None` never exits the process (tests).
    pub fn install_with(
        station: &StationHandle,
        watchdog: Option<Duration>,
    ) -> Result<Self, ShutdownError> {
        let sd = Self::manual(station, watchdog);
        let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let me = sd.clone();
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = tx.send(Err(e.to_string()));
                        return;
                    }
                };
                rt.block_on(async move {
                    use tokio::signal::unix::{signal, SignalKind};
                    let (mut int, mut term) = match (
                        signal(SignalKind::interrupt()),
                        signal(SignalKind::terminate()),
                    ) {
                        (Ok(i), Ok(t)) => (i, t),
                        (Err(e), _) | (_, Err(e)) => {
                            let _ = tx.send(Err(e.to_string()));
                            return;
                        }
                    };
                    let _ = tx.send(Ok(()));
                    loop {
                        let name = tokio::select! {
                            _ = int.recv() => "SIGINT",
                            _ = term.recv() => "SIGTERM",
                        };
                        if me.trigger(name) {
                            // a second signal: leave now
                            std::process::exit(130);
                        }
                    }
                });
            })
            .map_err(|e| ShutdownError::Install(e.to_string()))?;
        rx.recv()
            .map_err(|e| ShutdownError::Install(e.to_string()))?
            .map_err(ShutdownError::Install)?;
        Ok(sd)
    }

    /// A handler without signal handlers: [`Shutdown::trigger`] does what a signal would.
    pub fn manual(station: &StationHandle, watchdog: Option<Duration>) -> Self {
        Self {
            trial: station.trial.clone(),
            fired: Arc::new(Mutex::new(None)),
            requested: Arc::new(AtomicBool::new(false)),
            watchdog,
        }
    }

    /// Stops the trial as if `signal` had arrived; true if a shutdown was already under way.
    pub fn trigger(&self, signal: &'static str) -> bool {
        if self.requested.swap(true, Ordering::SeqCst) {
            return true;
        }
        eprintln!("{signal}: stopping the trial (exit within {EXIT_WITHIN:?})");
        if let Ok(mut f) = self.fired.lock() {
            *f = Some(Fired {
                signal,
                at: Instant::now(),
            });
        }
        // StopTrial: the clock stops, every robot link gets `stop`, the recording is closed.
        self.trial.do_send(StopTrial);
        if let Some(limit) = self.watchdog {
            let _ = std::thread::Builder::new()
                .name("shutdown-watchdog".into())
                .spawn(move || {
                    std::thread::sleep(limit);
                    eprintln!("shutdown took longer than {limit:?}: exiting");
                    std::process::exit(if signal == "SIGINT" { 130 } else { 143 });
                });
        }
        false
    }

    /// Whether a signal (or [`Shutdown::trigger`]) asked for shutdown.
    pub fn requested(&self) -> bool {
        self.requested.load(Ordering::SeqCst)
    }

    /// After `StationHandle::shutdown` (recorder closed): appends the `interrupted` event to the
    /// trial's `events.jsonl` if a signal stopped it. Returns whether it did.
    pub fn record(&self, st: &TrialStatus) -> Result<bool, ShutdownError> {
        let fired = self.fired.lock().ok().and_then(|f| f.clone());
        let (Some(fired), Some(dir)) = (fired, &st.out_dir) else {
            return Ok(false);
        };
        let path = dir.join("events.jsonl");
        let line = serde_json::json!({
            "tick": st.tick,
            "event": "interrupted",
            "detail": {
                "signal": fired.signal,
                "shutdown_ms": fired.at.elapsed().as_secs_f64() * 1e3,
            },
        });
        let err = |e: std::io::Error| ShutdownError::Record {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(&path)
            .map_err(err)?;
        writeln!(f, "{line}").map_err(err)?;
        f.sync_all().map_err(err)?;
        Ok(true)
    }
}
