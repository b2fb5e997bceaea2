//! Clock actor: emits `Tick`s at `tick_hz` in real-time mode, or as soon as the pipeline
//! reports the previous tick done in lockstep mode; counts overruns (a tick that fires late or
//! while the previous is still running) and jitter.
//!
//! Time is honest in real time: periods follow the wall clock ([`Schedule`]), a period whose
//! deadline passes while the previous tick is still in flight (or while the process was
//! stalled) is skipped, and the next tick carries the periods it covers, so that virtual time
//! `t = period * dt` keeps pace with wall time and the swarm steps over the real elapsed time.
//! In lockstep every tick covers one period and `t = seq * dt`.
//!
//! Real-time deadlines and pauses are read from the station's [`time::Clock`]: on the system
//! clock the deadline thread wakes the actor; on a manual clock the actor sleeps on the clock
//! itself, so a test's advance fires the periods it passes.

use std::time::{Duration, Instant};

use actix::prelude::*;

use super::deadline::{DeadlinePassed, DeadlineTimer};
use super::time;
use crate::config::station::RealtimeConfig;
use crate::config::ClockMode;
use crate::obs::StationMetrics;

/// One tick of the station: tick `seq` (0, 1, 2, ... over the ticks that fired) serves period
/// `period` at virtual time `t = period * dt` and covers `periods` periods (1, or more after
/// skipped ones: the swarm steps `periods * dt`).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct Tick {
    pub seq: u64,
    pub period: u64,
    pub t: f64,
    /// Periods this tick covers: 1 + the periods skipped just before it.
    pub periods: u64,
    /// The period's deadline (lockstep: when the tick fired); latency is measured from it.
    pub deadline: Instant,
    /// Wall-clock instant the tick fired (intervals between ticks; never for dynamics).
    pub fired_at: Instant,
}

impl Tick {
    /// Periods skipped just before this tick.
    pub fn skipped(&self) -> u64 {
        self.periods.saturating_sub(1)
    }
}

/// What the real-time schedule does at a deadline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Due {
    /// Fire a tick for `period` covering `periods` periods.
    Fire { period: u64, periods: u64 },
    /// The previous tick is still in flight: this period is skipped.
    Skip,
    /// Every period of the trial has passed.
    Finished,
}

/// The real-time schedule, pure (no clock reads): periods on a fixed grid of deadlines from
/// the start; after a stall the deadlines re-synchronise to the grid (counting the periods
/// that passed as skipped) instead of bursting.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    period: Duration,
    /// Index of the period whose deadline is `deadline`.
    next_period: u64,
    deadline: Instant,
    /// Periods skipped since the last tick fired.
    pending_skipped: u64,
    /// Periods skipped since the start.
    skipped_total: u64,
    max_periods: Option<u64>,
}

impl Schedule {
    /// Period 0's deadline is `start`.
    pub fn new(period: Duration, start: Instant, max_periods: Option<u64>) -> Self {
        Self {
            period,
            next_period: 0,
            deadline: start,
            pending_skipped: 0,
            skipped_total: 0,
            max_periods,
        }
    }

    /// Periods skipped since the start (in flight or stalled).
    pub fn skipped(&self) -> u64 {
        self.skipped_total
    }

    /// Moves every future deadline later by `by` (a paused trial: the time it stood still is
    /// neither skipped nor counted towards the trial's periods).
    pub fn shift(&mut self, by: Duration) {
        self.deadline += by;
    }

    /// The next deadline to sleep to.
    pub fn deadline(&self) -> Instant {
        self.deadline
    }

    /// At `now` (at or after [`Schedule::deadline`]), with a tick `in_flight` or not: what to
    /// do, and the schedule moves on to the next deadline in the future.
    pub fn due(&mut self, now: Instant, in_flight: bool) -> (Due, Instant) {
        // periods whose deadlines passed entirely while we were away are skipped
        let behind = now.saturating_duration_since(self.deadline);
        let missed = (behind.as_nanos() / self.period.as_nanos().max(1)) as u64;
        if missed > 0 {
            self.next_period += missed;
            self.deadline += self.period * missed as u32;
            self.pending_skipped += missed;
            self.skipped_total += missed;
        }
        let deadline = self.deadline;
        let period = self.next_period;
        self.next_period += 1;
        self.deadline += self.period;
        if self.max_periods.is_some_and(|m| period >= m) {
            return (Due::Finished, deadline);
        }
        if in_flight {
            self.pending_skipped += 1;
            self.skipped_total += 1;
            return (Due::Skip, deadline);
        }
        let periods = 1 + std::mem::take(&mut self.pending_skipped);
        (Due::Fire { period, periods }, deadline)
    }
}

/// The pipeline finished tick `seq`.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct TickDone {
    pub seq: u64,
}

/// To the trial: the last period has passed without a tick that ended the trial (real time:
/// the final periods were skipped).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct TimeUp {
    /// Periods that passed since the start.
    pub periods: u64,
}

/// Start ticking from `seq = 0`; stop by itself after `max_ticks` periods if given (in real
/// time skipped periods count: the trial ends on time).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct StartClock {
    pub max_ticks: Option<u64>,
}

/// Stop ticking.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct StopClock;

/// Ask for the clock's statistics.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "ClockStats")]
pub struct GetClockStats;

/// Clock statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ClockStats {
    pub ticks: u64,
    /// Real-time ticks that fired more than half a period late or while the previous tick was
    /// still in flight (those are skipped: latest wins).
    pub overruns: u64,
    /// Periods skipped (the previous tick still in flight, or the process stalled).
    pub skipped: u64,
    pub mean_jitter_us: f64,
    pub max_jitter_us: f64,
    pub running: bool,
}

/// The clock.
#[derive(Debug)]
pub struct Clock {
    mode: ClockMode,
    period: Duration,
    dt: f64,
    target: Recipient<Tick>,
    time_up: Option<Recipient<TimeUp>>,
    running: bool,
    in_flight: Option<u64>,
    next_seq: u64,
    max_ticks: Option<u64>,
    schedule: Schedule,
    stats: ClockStats,
    jitter_sum: f64,
    /// Process-wide overrun counter (`/metrics`).
    metrics: Option<std::sync::Arc<StationMetrics>>,
    /// Real time: when the trial was paused (no deadlines fire until it resumes).
    paused_at: Option<Instant>,
    /// Generation of the pending deadline timer; a timer of an older one is ignored.
    timer: u64,
    /// Real time: the thread that wakes the clock at each deadline (absolute sleeps).
    deadlines: Option<DeadlineTimer>,
    realtime: RealtimeConfig,
    /// What real-time deadlines and pauses are read from.
    time: time::Clock,
}

impl Clock {
    /// A stopped clock sending ticks to `target`.
    pub fn new(mode: ClockMode, tick_hz: f64, dt: f64, target: Recipient<Tick>) -> Self {
        let period = Duration::from_secs_f64(1.0 / tick_hz);
        Self {
            mode,
            period,
            dt,
            target,
            time_up: None,
            running: false,
            in_flight: None,
            next_seq: 0,
            max_ticks: None,
            schedule: Schedule::new(period, Instant::now(), None),
            stats: ClockStats::default(),
            jitter_sum: 0.0,
            metrics: None,
            paused_at: None,
            timer: 0,
            deadlines: None,
            realtime: RealtimeConfig::default(),
            time: time::Clock::system(),
        }
    }

    /// Real-time deadlines and pauses on `time` (the system clock unless given).
    pub fn with_time(mut self, time: time::Clock) -> Self {
        self.time = time;
        self
    }

    /// The deadline thread runs under `rt`'s priority.
    pub fn with_realtime(mut self, rt: RealtimeConfig) -> Self {
        self.realtime = rt;
        self
    }

    /// Tells `trial` when the trial's time is up (real time).
    pub fn with_time_up(mut self, trial: Recipient<TimeUp>) -> Self {
        self.time_up = Some(trial);
        self
    }

    /// Also counts overruns into `metrics`.
    pub fn with_metrics(mut self, metrics: std::sync::Arc<StationMetrics>) -> Self {
        self.metrics = Some(metrics);
        self
    }

    fn overrun(&mut self, n: u64) {
        self.stats.overruns += n;
        if let Some(m) = &self.metrics {
            m.overruns.add(n);
        }
    }

    fn lockstep_finished(&self) -> bool {
        self.max_ticks.is_some_and(|m| self.next_seq >= m)
    }

    fn fire(&mut self, period: u64, periods: u64, deadline: Instant, now: Instant) {
        let seq = self.next_seq;
        self.next_seq += 1;
        self.in_flight = Some(seq);
        self.stats.ticks += 1;
        self.target.do_send(Tick {
            seq,
            period,
            t: period as f64 * self.dt,
            periods,
            deadline,
            fired_at: now,
        });
    }

    fn schedule_next(&mut self, ctx: &mut Context<Self>) {
        self.timer += 1;
        let timer = self.timer;
        if let Some(d) = &self.deadlines {
            // early by the lead: the handler spins the rest (see `Handler<DeadlinePassed>`)
            let at = self.schedule.deadline();
            let lead = Duration::from_micros(self.realtime.lead_us);
            d.arm(at.checked_sub(lead).unwrap_or(at), timer);
            return;
        }
        // a manual clock, or no deadline thread could be started: the clock's own sleep
        let wake = self.time.sleep_until(self.schedule.deadline());
        ctx.spawn(wake.into_actor(self).map(move |(), act, ctx| {
            if act.timer == timer {
                act.on_deadline(ctx);
            }
        }));
    }

    fn on_deadline(&mut self, ctx: &mut Context<Self>) {
        if !self.running || self.paused_at.is_some() {
            return;
        }
        let now = self.time.now();
        let (due, deadline) = self.schedule.due(now, self.in_flight.is_some());
        let late = now.saturating_duration_since(deadline).as_secs_f64();
        self.jitter_sum += late * 1e6;
        self.stats.max_jitter_us = self.stats.max_jitter_us.max(late * 1e6);
        if late > self.period.as_secs_f64() / 2.0 {
            self.overrun(1);
        }
        match due {
            Due::Finished => {
                if self.in_flight.is_none() {
                    self.running = false;
                    if let Some(t) = &self.time_up {
                        t.do_send(TimeUp {
                            periods: self.max_ticks.unwrap_or(0),
                        });
                    }
                }
            }
            Due::Skip => self.overrun(1),
            Due::Fire { period, periods } => {
                // the tick carries real instants: latency and intervals are measured on them
                let (deadline, now) = (self.time.to_real(deadline), self.time.to_real(now));
                self.fire(period, periods, deadline, now)
            }
        }
        self.stats.skipped = self.schedule.skipped();
        let n = (self.stats.ticks + self.stats.skipped).max(1) as f64;
        self.stats.mean_jitter_us = self.jitter_sum / n;
        if self.running {
            self.schedule_next(ctx);
        }
    }
}

impl Actor for Clock {
    type Context = Context<Self>;

    fn started(&mut self, ctx: &mut Context<Self>) {
        if self.mode == ClockMode::Realtime && !self.time.is_manual() {
            match DeadlineTimer::start(ctx.address().recipient(), self.realtime.clone()) {
                Ok(d) => self.deadlines = Some(d),
                Err(e) => {
                    tracing::warn!(error = %e, "clock: no deadline thread; using the runtime's timer")
                }
            }
        }
    }
}

impl Handler<DeadlinePassed> for Clock {
    type Result = ();
    /// The deadline thread wakes the clock `lead_us` before the deadline; the rest is spun
    /// here, on the actor's own thread, which is awake now: a sleeping thread would be woken
    /// late again. Only the deadline thread's clock (the system's) gets here.
    fn handle(&mut self, m: DeadlinePassed, ctx: &mut Context<Self>) {
        if m.0 == self.timer {
            let at = self.schedule.deadline();
            while self.time.now() < at {
                std::hint::spin_loop();
            }
            self.on_deadline(ctx);
        }
    }
}

impl Handler<StartClock> for Clock {
    type Result = ();
    fn handle(&mut self, msg: StartClock, ctx: &mut Context<Self>) {
        if self.running {
            return;
        }
        self.running = true;
        self.max_ticks = msg.max_ticks;
        self.next_seq = 0;
        self.in_flight = None;
        self.stats = ClockStats::default();
        self.jitter_sum = 0.0;
        self.paused_at = None;
        match self.mode {
            ClockMode::Lockstep => {
                if !self.lockstep_finished() {
                    let now = Instant::now();
                    self.fire(0, 1, now, now);
                }
            }
            ClockMode::Realtime => {
                self.schedule = Schedule::new(self.period, self.time.now(), msg.max_ticks);
                self.schedule_next(ctx);
            }
        }
    }
}

/// Pause (`true`) or resume (`false`) the real-time schedule: while paused no deadline fires
/// or counts as skipped, and on resume the grid moves later by the paused time. Lockstep
/// needs nothing: its next tick waits for the parked one anyway.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct PauseClock(pub bool);

impl Handler<PauseClock> for Clock {
    type Result = ();
    fn handle(&mut self, m: PauseClock, ctx: &mut Context<Self>) {
        if self.mode != ClockMode::Realtime || !self.running {
            return;
        }
        match (m.0, self.paused_at) {
            (true, None) => self.paused_at = Some(self.time.now()),
            (false, Some(at)) => {
                self.paused_at = None;
                self.schedule
                    .shift(self.time.now().saturating_duration_since(at));
                self.schedule_next(ctx);
            }
            _ => {}
        }
    }
}

impl Handler<StopClock> for Clock {
    type Result = ();
    fn handle(&mut self, _: StopClock, _: &mut Context<Self>) {
        self.running = false;
        if let Some(d) = &self.deadlines {
            d.disarm();
        }
    }
}

impl Handler<TickDone> for Clock {
    type Result = ();
    fn handle(&mut self, msg: TickDone, _: &mut Context<Self>) {
        if self.in_flight == Some(msg.seq) {
            self.in_flight = None;
        }
        if self.mode == ClockMode::Lockstep && self.running {
            if self.lockstep_finished() {
                self.running = false;
            } else {
                let now = Instant::now();
                self.fire(self.next_seq, 1, now, now);
            }
        }
    }
}

impl Handler<GetClockStats> for Clock {
    type Result = MessageResult<GetClockStats>;
    fn handle(&mut self, _: GetClockStats, _: &mut Context<Self>) -> Self::Result {
        let mut s = self.stats;
        s.running = self.running;
        MessageResult(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(50);

    #[test]
    fn a_skipped_period_makes_the_next_tick_cover_two() {
        let t0 = Instant::now();
        let mut s = Schedule::new(P, t0, Some(10));
        assert_eq!(
            s.due(t0, false).0,
            Due::Fire {
                period: 0,
                periods: 1
            }
        );
        // the tick of period 0 is still running at period 1's deadline
        assert_eq!(s.due(t0 + P, true).0, Due::Skip);
        let (due, deadline) = s.due(t0 + 2 * P + Duration::from_millis(1), false);
        assert_eq!(
            due,
            Due::Fire {
                period: 2,
                periods: 2
            }
        );
        assert_eq!(deadline, t0 + 2 * P, "latency counts from the deadline");
        let dt = 0.01;
        let Due::Fire { period, periods } = due else {
            unreachable!()
        };
        // virtual time advanced by 2 dt since the previous tick, and the step covers both
        assert!((period as f64 * dt - 2.0 * dt).abs() < 1e-15);
        assert_eq!(periods as f64 * dt, 2.0 * dt);
        assert_eq!(s.deadline(), t0 + 3 * P);
    }

    #[test]
    fn after_a_stall_the_schedule_resynchronises_and_counts_what_passed() {
        let t0 = Instant::now();
        let mut s = Schedule::new(P, t0, None);
        s.due(t0, false);
        // woke 3.4 periods after period 1's deadline: periods 1..=3 passed, period 4 is served
        let (due, deadline) = s.due(t0 + P + P * 3 + Duration::from_millis(20), false);
        assert_eq!(
            due,
            Due::Fire {
                period: 4,
                periods: 4
            }
        );
        assert_eq!(deadline, t0 + 4 * P);
        assert_eq!(s.deadline(), t0 + 5 * P, "back on the grid, no burst");
        assert_eq!(s.skipped(), 3);
        assert_eq!(
            s.due(t0 + 5 * P, false).0,
            Due::Fire {
                period: 5,
                periods: 1
            }
        );
    }

    #[test]
    fn the_trial_ends_on_time_even_with_skips() {
        let t0 = Instant::now();
        let mut s = Schedule::new(P, t0, Some(3));
        s.due(t0, false);
        s.due(t0 + P, true);
        assert!(matches!(
            s.due(t0 + 2 * P, false).0,
            Due::Fire { period: 2, .. }
        ));
        assert_eq!(s.due(t0 + 3 * P, false).0, Due::Finished);
    }

    struct TickProbe(tokio::sync::mpsc::UnboundedSender<Tick>);
    impl Actor for TickProbe {
        type Context = Context<Self>;
    }
    impl Handler<Tick> for TickProbe {
        type Result = ();
        fn handle(&mut self, t: Tick, _: &mut Context<Self>) {
            let _ = self.0.send(t);
        }
    }

    /// Woken `lead_us` early by the deadline thread, the clock still fires each tick at its
    /// deadline, never before it.
    #[actix_rt::test]
    async fn a_lead_wakes_the_clock_early_but_fires_at_the_deadline() {
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let probe = TickProbe(tx).start();
        let rt = RealtimeConfig {
            lead_us: 3000,
            ..RealtimeConfig::default()
        };
        let clock = Clock::new(ClockMode::Realtime, 100.0, 0.01, probe.recipient())
            .with_realtime(rt)
            .start();
        clock.do_send(StartClock { max_ticks: Some(6) });
        for seq in 0..6 {
            let t = tokio::time::timeout(Duration::from_secs(5), rx.recv())
                .await
                .expect("a tick")
                .expect("the clock runs");
            assert_eq!(t.seq, seq);
            assert!(
                t.fired_at >= t.deadline,
                "tick {seq} fired before its deadline"
            );
            clock.do_send(TickDone { seq });
        }
    }
}
