//! The station's clock for decisions by time: [`Clock`], a cheap handle the actors share.
//!
//! Two sources. [`Clock::system`] (the default, what `serve` and `run` use) reads
//! `Instant::now()` and sleeps on tokio's timer. [`Clock::manual`] is for tests: its time starts
//! at the instant it is made and moves only when [`Clock::advance`] moves it, which wakes every
//! sleeper whose deadline it passes, earliest first. A test advances it instead of sleeping and
//! then waits, with a bounded poll, for the effect.
//!
//! What goes through the clock: the tick clock's real-time deadlines and pause, the link's
//! handshake, challenge and silence timeouts and admission's probation window, the synthetic
//! camera's stall watchdog, the supervisor's lockstep acknowledgement timeout and its wait for
//! robots at a trial's start. What stays on the real `Instant::now()`: measurements (compute
//! time, tick latency and jitter figures, `timings.csv`, round trips), waits for real-world
//! work (bytes on a socket, a write that stalls, the line budget against floods, frames of a
//! live camera stamped by its capture thread) and the rate limit of log lines. An actor that
//! polls a deadline with `run_interval` polls in real time and compares against
//! [`Clock::now`], so an advance is seen within one poll.

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

/// The clock handle: clones share one time source.
#[derive(Debug, Clone, Default)]
pub struct Clock {
    manual: Option<Arc<Manual>>,
}

/// A [`Clock::timeout`] whose duration passed before the future finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("deadline passed")]
pub struct Elapsed;

#[derive(Debug)]
struct Manual {
    state: Mutex<ManualState>,
}

#[derive(Debug)]
struct ManualState {
    now: Instant,
    /// Sleepers by (deadline, registration order).
    sleepers: BTreeMap<(Instant, u64), oneshot::Sender<()>>,
    registered: u64,
}

impl Manual {
    fn lock(&self) -> MutexGuard<'_, ManualState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Clock {
    /// The system clock: `Instant::now()` and tokio's timer.
    pub fn system() -> Self {
        Self { manual: None }
    }

    /// A manual clock at the current instant; it moves only by [`Clock::advance`].
    pub fn manual() -> Self {
        let state = ManualState {
            now: Instant::now(),
            sleepers: BTreeMap::new(),
            registered: 0,
        };
        Self {
            manual: Some(Arc::new(Manual {
                state: Mutex::new(state),
            })),
        }
    }

    /// Whether this is a manual clock.
    pub fn is_manual(&self) -> bool {
        self.manual.is_some()
    }

    /// The current time of this clock.
    pub fn now(&self) -> Instant {
        match &self.manual {
            None => Instant::now(),
            Some(m) => m.lock().now,
        }
    }

    /// The real instant that corresponds to `at` of this clock (for measurements against
    /// `Instant::now()`): `at` itself on the system clock; on a manual clock, the real instant
    /// that lies as far from now as `at` lies from the clock's now.
    pub fn to_real(&self, at: Instant) -> Instant {
        if self.manual.is_none() {
            return at;
        }
        let (now, real) = (self.now(), Instant::now());
        if at <= now {
            real.checked_sub(now - at).unwrap_or(real)
        } else {
            real + (at - now)
        }
    }

    /// Moves a manual clock forward by `by` and wakes every sleeper whose deadline is now
    /// passed, earliest deadline first. The system clock ignores it.
    pub fn advance(&self, by: Duration) {
        let Some(m) = &self.manual else {
            return;
        };
        let due = {
            let mut st = m.lock();
            st.now += by;
            let now = st.now;
            let later = st.sleepers.split_off(&(now, u64::MAX));
            std::mem::replace(&mut st.sleepers, later)
        };
        for (_, tx) in due {
            let _ = tx.send(());
        }
    }

    /// Sleeps until this clock reaches `deadline` (at once if it has).
    pub fn sleep_until(&self, deadline: Instant) -> impl Future<Output = ()> + Send + 'static {
        let wait = match &self.manual {
            None => Err(deadline),
            Some(m) => Ok(Self::register(m, deadline)),
        };
        async move {
            match wait {
                Err(deadline) => tokio::time::sleep_until(deadline.into()).await,
                Ok(Some(rx)) => {
                    let _ = rx.await;
                }
                Ok(None) => {}
            }
        }
    }

    /// Sleeps for `d` of this clock.
    pub fn sleep(&self, d: Duration) -> impl Future<Output = ()> + Send + 'static {
        self.sleep_until(self.now() + d)
    }

    /// Runs `f` for at most `d` of this clock.
    pub async fn timeout<F: Future>(&self, d: Duration, f: F) -> Result<F::Output, Elapsed> {
        if self.manual.is_none() {
            return tokio::time::timeout(d, f).await.map_err(|_| Elapsed);
        }
        let sleep = self.sleep(d);
        tokio::select! {
            biased;
            out = f => Ok(out),
            () = sleep => Err(Elapsed),
        }
    }

    /// A waiter for `deadline` on a manual clock; none if it has passed.
    fn register(m: &Manual, deadline: Instant) -> Option<oneshot::Receiver<()>> {
        let mut st = m.lock();
        if deadline <= st.now {
            return None;
        }
        // sleepers whose futures were dropped (a timeout that finished first)
        st.sleepers.retain(|_, tx| !tx.is_closed());
        let (tx, rx) = oneshot::channel();
        st.registered += 1;
        let key = (deadline, st.registered);
        st.sleepers.insert(key, tx);
        Some(rx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    /// Spawns sleepers for `delays_ms` that record their delay when woken.
    fn sleepers(clock: &Clock, delays_ms: &[u64]) -> Arc<Mutex<Vec<u64>>> {
        let woke = Arc::new(Mutex::new(Vec::new()));
        for &d in delays_ms {
            let (clock, woke) = (clock.clone(), woke.clone());
            tokio::spawn(async move {
                clock.sleep(Duration::from_millis(d)).await;
                woke.lock().unwrap().push(d);
            });
        }
        woke
    }

    async fn settle() {
        for _ in 0..10 {
            tokio::task::yield_now().await;
        }
    }

    #[tokio::test(flavor = "current_thread")]
    async fn advance_wakes_exactly_the_due_sleepers_in_deadline_order() {
        let clock = Clock::manual();
        let woke = sleepers(&clock, &[30, 10, 20, 50]);
        settle().await;
        assert!(woke.lock().unwrap().is_empty(), "nothing before an advance");
        clock.advance(15 * MS);
        settle().await;
        assert_eq!(*woke.lock().unwrap(), vec![10]);
        clock.advance(15 * MS);
        settle().await;
        assert_eq!(
            *woke.lock().unwrap(),
            vec![10, 20, 30],
            "a deadline reached exactly wakes"
        );
        clock.advance(19 * MS);
        settle().await;
        assert_eq!(woke.lock().unwrap().len(), 3, "50 is 1 ms away");
        clock.advance(MS);
        settle().await;
        assert_eq!(*woke.lock().unwrap(), vec![10, 20, 30, 50]);
    }

    #[tokio::test(flavor = "current_thread")]
    async fn manual_now_is_monotonic_and_moves_only_by_advance() {
        let clock = Clock::manual();
        let t0 = clock.now();
        std::thread::sleep(2 * MS);
        assert_eq!(clock.now(), t0, "real time does not move it");
        let mut last = t0;
        for step in [0, 1, 7, 0, 100] {
            clock.advance(step * MS);
            let now = clock.now();
            assert!(now >= last);
            last = now;
        }
        assert_eq!(last - t0, 108 * MS);
        assert_eq!(clock.clone().now(), last, "clones share the time");
        // a deadline already reached does not wait
        clock.sleep_until(t0).await;
        clock.sleep(Duration::ZERO).await;
    }

    #[tokio::test(flavor = "current_thread")]
    async fn timeout_expires_only_when_the_clock_passes_it() {
        let clock = Clock::manual();
        let (tx, rx) = oneshot::channel::<u8>();
        let c = clock.clone();
        let waiting = tokio::spawn(async move { c.timeout(100 * MS, rx).await });
        settle().await;
        clock.advance(99 * MS);
        settle().await;
        assert!(!waiting.is_finished());
        clock.advance(MS);
        assert_eq!(waiting.await.unwrap(), Err(Elapsed));
        // finished in time: its output, and the dropped sleeper is pruned later
        let ok = clock.timeout(100 * MS, async { 7 }).await;
        assert_eq!(ok, Ok(7));
        drop(tx);
    }

    #[test]
    fn the_system_clock_reads_real_time() {
        let clock = Clock::system();
        let a = Instant::now();
        let b = clock.now();
        assert!(b >= a && !clock.is_manual());
        assert_eq!(clock.to_real(a), a);
        clock.advance(Duration::from_secs(5)); // no effect
        assert!(clock.now() < a + Duration::from_secs(5));
    }
}
