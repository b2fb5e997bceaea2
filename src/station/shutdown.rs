//! The one shutdown path of `serve`: a broadcast that tells every long-lived task to stop and a
//! completion guard that tells the caller when they all have (every task holds a sender of one
//! channel; the caller's receive ends when the last is dropped).
//!
//! SIGINT or SIGTERM ([`on_signals`]) or [`Trigger::fire`] sends the cause to every
//! [`ShutdownListener`]. The trial task ([`Shutdown::interrupt_trial`]) then interrupts the trial: an
//! `interrupted` event with the signal, every robot commanded to stop, the trial stopped with
//! reason `shutdown` (summary `interrupted`), its recording flushed and closed. Each task holds
//! a [`DoneGuard`] (a listener holds one) and drops it when done; [`Shutdown::complete`] waits for
//! every guard, at most the time given ([`EXIT_WITHIN`] in `serve`). A second signal exits at
//! once.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use actix::prelude::*;
use tokio::sync::{broadcast, mpsc};

use super::trial::{Lifecycle, Supervisor, TrialStatus};
use crate::recording::Event;

/// The process exits at most this long after the first signal.
pub const EXIT_WITHIN: Duration = Duration::from_secs(2);

/// Shutdown errors.
#[derive(Debug, thiserror::Error)]
pub enum ShutdownError {
    #[error("cannot install signal handlers: {0}")]
    Install(String),
    #[error("{0} task(s) still running after {1:?}")]
    Timeout(usize, Duration),
}

/// Fires the shutdown; cheap to clone.
#[derive(Debug, Clone)]
pub struct Trigger {
    notify: broadcast::Sender<&'static str>,
    cause: Arc<Mutex<Option<&'static str>>>,
}

impl Trigger {
    /// Starts the shutdown with `cause` (a signal name); false if it had already started.
    pub(crate) fn fire(&self, cause: &'static str) -> bool {
        {
            let Ok(mut c) = self.cause.lock() else {
                return false;
            };
            if c.is_some() {
                return false;
            }
            *c = Some(cause);
        }
        // no receiver left is fine: nobody needs telling
        let _ = self.notify.send(cause);
        true
    }

    /// The cause, once fired.
    pub fn cause(&self) -> Option<&'static str> {
        self.cause.lock().ok().and_then(|c| *c)
    }
}

/// Held by a task until it has finished shutting down.
#[derive(Debug, Clone)]
pub struct DoneGuard(#[allow(dead_code)] mpsc::Sender<()>);

/// A task's end of the broadcast, with its completion guard.
#[derive(Debug)]
pub struct ShutdownListener {
    rx: broadcast::Receiver<&'static str>,
    trigger: Trigger,
    _guard: DoneGuard,
}

impl ShutdownListener {
    /// Resolves with the cause once the shutdown has started (at once if it already had).
    pub async fn recv(&mut self) -> &'static str {
        loop {
            if let Some(c) = self.trigger.cause() {
                return c;
            }
            match self.rx.recv().await {
                Ok(c) => return c,
                // lagged: the cause is set before the send, look again; closed: never fires
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => std::future::pending().await,
            }
        }
    }
}

/// The coordinator, owned by whoever waits for the shutdown to complete.
#[derive(Debug)]
pub struct Shutdown {
    trigger: Trigger,
    done_tx: mpsc::Sender<()>,
    done_rx: mpsc::Receiver<()>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    pub fn new() -> Self {
        let (notify, _) = broadcast::channel(4);
        let (done_tx, done_rx) = mpsc::channel(1);
        Self {
            trigger: Trigger {
                notify,
                cause: Arc::new(Mutex::new(None)),
            },
            done_tx,
            done_rx,
        }
    }

    /// A handle that fires the shutdown.
    pub fn trigger(&self) -> Trigger {
        self.trigger.clone()
    }

    /// A new listener (holding a completion guard).
    pub fn listener(&self) -> ShutdownListener {
        ShutdownListener {
            rx: self.trigger.notify.subscribe(),
            trigger: self.trigger.clone(),
            _guard: self.guard(),
        }
    }

    /// A completion guard for a task that learns of the shutdown another way.
    pub fn guard(&self) -> DoneGuard {
        DoneGuard(self.done_tx.clone())
    }

    /// Resolves with the cause once the shutdown has started.
    pub async fn triggered(&self) -> &'static str {
        let mut rx = self.trigger.notify.subscribe();
        loop {
            if let Some(c) = self.trigger.cause() {
                return c;
            }
            if let Ok(c) = rx.recv().await {
                return c;
            }
        }
    }

    /// On shutdown, interrupts `trial` (see the module docs) and resolves with its final
    /// status once its recording is closed; its guard is held until then.
    pub fn interrupt_trial(
        &self,
        trial: Addr<Supervisor>,
    ) -> tokio::task::JoinHandle<Result<TrialStatus, MailboxError>> {
        let mut l = self.listener();
        tokio::spawn(async move {
            let signal = l.recv().await;
            let st = trial.send(Interrupt { signal }).await;
            drop(l);
            st
        })
    }

    /// Waits until every guard is dropped, at most `within`.
    pub async fn complete(self, within: Duration) -> Result<(), ShutdownError> {
        let Shutdown {
            done_tx,
            mut done_rx,
            ..
        } = self;
        let weak = done_tx.downgrade();
        drop(done_tx);
        match tokio::time::timeout(within, done_rx.recv()).await {
            Ok(_) => Ok(()),
            Err(_) => Err(ShutdownError::Timeout(weak.strong_count(), within)),
        }
    }
}

/// Fires `trigger` on the first SIGINT or SIGTERM; a second one exits the process at once.
/// Call inside a tokio runtime (the handlers are installed before this returns).
pub fn on_signals(trigger: Trigger) -> Result<tokio::task::JoinHandle<()>, ShutdownError> {
    use tokio::signal::unix::{signal, SignalKind};
    let install = |k| signal(k).map_err(|e| ShutdownError::Install(e.to_string()));
    let mut int = install(SignalKind::interrupt())?;
    let mut term = install(SignalKind::terminate())?;
    Ok(tokio::spawn(async move {
        loop {
            let (name, code) = tokio::select! {
                _ = int.recv() => ("SIGINT", 130),
                _ = term.recv() => ("SIGTERM", 143),
            };
            if !trigger.fire(name) {
                tracing::warn!(signal = name, "second signal: exiting now");
                std::process::exit(code);
            }
        }
    }))
}

/// Exits the process (status 1) if it is still running `limit` from now: the last resort when
/// a task ignores the shutdown.
pub fn exit_after(limit: Duration) {
    let _ = std::thread::Builder::new()
        .name("shutdown-watchdog".into())
        .spawn(move || {
            std::thread::sleep(limit);
            tracing::error!(?limit, "shutdown took too long: exiting");
            std::process::exit(1);
        });
}

/// Interrupt the trial because of `signal` (see the module docs); answered with its final
/// status once its recording is closed. A trial that is not running is left as it is.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "TrialStatus")]
pub(crate) struct Interrupt {
    pub signal: &'static str,
}

impl Handler<Interrupt> for Supervisor {
    type Result = ResponseFuture<TrialStatus>;
    fn handle(&mut self, m: Interrupt, ctx: &mut Context<Self>) -> Self::Result {
        if !self.run.live() {
            let st = self.status();
            return Box::pin(async move { st });
        }
        self.run.interrupted = Some(m.signal.to_string());
        self.event(Event::Interrupted {
            signal: m.signal.into(),
        });
        let links: Vec<_> = self.links.values().map(|l| l.addr.stop_queued()).collect();
        // finish: the clock stops, every link is sent `stop`, the recorder closes
        let closed = self.api_stop(Lifecycle::Interrupted, "shutdown", ctx);
        let st = self.status();
        Box::pin(async move {
            // a barrier per link: its `stop` is queued to the socket before we answer
            for l in links {
                l.await;
            }
            closed.await;
            st
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    #[test]
    fn every_listener_hears_the_first_cause_and_completion_waits_for_guards() {
        rt().block_on(async {
            let sd = Shutdown::new();
            let early = sd.listener();
            let trigger = sd.trigger();
            let task = tokio::spawn(async move {
                let mut l = early;
                let c = l.recv().await;
                tokio::time::sleep(Duration::from_millis(50)).await;
                c // the guard drops with `l` here
            });
            assert!(trigger.fire("SIGTERM"));
            assert!(!trigger.fire("SIGINT"), "only the first cause counts");
            let mut late = sd.listener();
            assert_eq!(late.recv().await, "SIGTERM");
            drop(late);
            assert_eq!(sd.triggered().await, "SIGTERM");
            sd.complete(Duration::from_secs(5)).await.unwrap();
            assert!(task.is_finished());
            assert_eq!(task.await.unwrap(), "SIGTERM");
        });
    }

    #[test]
    fn completion_times_out_on_a_held_guard() {
        rt().block_on(async {
            let sd = Shutdown::new();
            let _held = sd.guard();
            sd.trigger().fire("SIGINT");
            let e = sd.complete(Duration::from_millis(20)).await.unwrap_err();
            assert!(matches!(e, ShutdownError::Timeout(1, _)), "{e}");
        });
    }
}
