//! The clock's deadline thread: wakes the clock at each armed deadline with an absolute
//! monotonic sleep instead of the async runtime's timer (whose wheel rounds every wait up to
//! the next millisecond). It waits on a condition variable until shortly before the deadline,
//! so that re-arming or stopping takes effect at once, then sleeps the rest absolutely.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use actix::prelude::*;

use crate::config::station::RealtimeConfig;

/// The last stretch before a deadline is slept absolutely (not interruptible).
const ABSOLUTE_TAIL: Duration = Duration::from_millis(2);

/// Deadline `0` (the generation it was armed with) has passed.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct DeadlinePassed(pub u64);

#[derive(Debug, Default)]
struct State {
    armed: Option<(Instant, u64)>,
    stop: bool,
}

/// The handle; dropping it ends the thread (within [`ABSOLUTE_TAIL`]).
#[derive(Debug)]
pub struct DeadlineTimer {
    shared: Arc<(Mutex<State>, Condvar)>,
}

impl DeadlineTimer {
    /// Starts the thread (under `rt`'s priority) reporting to `target`.
    pub fn start(target: Recipient<DeadlinePassed>, rt: RealtimeConfig) -> std::io::Result<Self> {
        let shared: Arc<(Mutex<State>, Condvar)> = Arc::default();
        let s = shared.clone();
        std::thread::Builder::new()
            .name("swarmlab-clock".into())
            .spawn(move || {
                super::realtime::apply(&rt, super::realtime::Role::Station);
                run(&s, &target);
            })?;
        Ok(Self { shared })
    }

    /// Fires `generation` at `at`, replacing any deadline armed before.
    pub fn arm(&self, at: Instant, generation: u64) {
        let (m, cv) = &*self.shared;
        m.lock().unwrap_or_else(|p| p.into_inner()).armed = Some((at, generation));
        cv.notify_one();
    }

    /// Forgets the armed deadline.
    pub fn disarm(&self) {
        let (m, cv) = &*self.shared;
        m.lock().unwrap_or_else(|p| p.into_inner()).armed = None;
        cv.notify_one();
    }
}

impl Drop for DeadlineTimer {
    fn drop(&mut self) {
        let (m, cv) = &*self.shared;
        m.lock().unwrap_or_else(|p| p.into_inner()).stop = true;
        cv.notify_one();
    }
}

fn run(shared: &(Mutex<State>, Condvar), target: &Recipient<DeadlinePassed>) {
    let (m, cv) = shared;
    let mut st = m.lock().unwrap_or_else(|p| p.into_inner());
    loop {
        if st.stop {
            return;
        }
        let Some((at, generation)) = st.armed else {
            st = cv.wait(st).unwrap_or_else(|p| p.into_inner());
            continue;
        };
        let now = Instant::now();
        if at.saturating_duration_since(now) > ABSOLUTE_TAIL {
            let wait = at - now - ABSOLUTE_TAIL;
            st = cv
                .wait_timeout(st, wait)
                .map(|r| r.0)
                .unwrap_or_else(|p| p.into_inner().0);
            continue;
        }
        drop(st);
        super::realtime::sleep_until(at);
        st = m.lock().unwrap_or_else(|p| p.into_inner());
        if st.armed == Some((at, generation)) {
            st.armed = None;
            target.do_send(DeadlinePassed(generation));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Probe(std::sync::mpsc::Sender<(u64, Instant)>);
    impl Actor for Probe {
        type Context = Context<Self>;
    }
    impl Handler<DeadlinePassed> for Probe {
        type Result = ();
        fn handle(&mut self, m: DeadlinePassed, _: &mut Context<Self>) {
            let _ = self.0.send((m.0, Instant::now()));
        }
    }

    #[actix_rt::test]
    async fn fires_the_last_armed_deadline_once_and_not_early() {
        let (tx, rx) = std::sync::mpsc::channel();
        let probe = Probe(tx).start();
        let timer = DeadlineTimer::start(probe.recipient(), RealtimeConfig::default()).unwrap();
        let start = Instant::now();
        timer.arm(start + Duration::from_millis(200), 1);
        // re-armed earlier before the first fired: only the new one fires
        timer.arm(start + Duration::from_millis(30), 2);
        tokio::time::sleep(Duration::from_millis(300)).await;
        let fired: Vec<_> = rx.try_iter().collect();
        assert_eq!(fired.len(), 1, "{fired:?}");
        assert_eq!(fired[0].0, 2);
        assert!(fired[0].1 >= start + Duration::from_millis(30));
        // disarmed: nothing fires
        timer.arm(Instant::now() + Duration::from_millis(20), 3);
        timer.disarm();
        tokio::time::sleep(Duration::from_millis(60)).await;
        assert!(rx.try_iter().next().is_none());
    }
}
