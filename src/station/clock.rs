//! Clock actor: the only reader of the wall clock. Emits `Tick { seq, t }` at `tick_hz` in
//! real-time mode, or as soon as the pipeline reports the previous tick done in lockstep mode;
//! counts overruns (a tick that fires late or while the previous is still running) and jitter.

use std::time::{Duration, Instant};

use actix::prelude::*;

use crate::config::ClockMode;
use crate::obs::StationMetrics;

/// One tick of the station. `t = seq * dt` in nondimensional time.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct Tick {
    pub seq: u64,
    pub t: f64,
    /// Wall-clock instant the tick fired (for latency measurements only, never for dynamics).
    pub fired_at: Instant,
}

/// The pipeline finished tick `seq`.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct TickDone {
    pub seq: u64,
}

/// Start ticking from `seq = 0`; stop by itself after `max_ticks` if given.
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
    /// Ticks skipped because the previous one was still in flight.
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
    running: bool,
    in_flight: Option<u64>,
    next_seq: u64,
    max_ticks: Option<u64>,
    deadline: Instant,
    stats: ClockStats,
    jitter_sum: f64,
    /// h1: process-wide overrun counter (`/metrics`).
    metrics: Option<std::sync::Arc<StationMetrics>>,
}

impl Clock {
    /// A stopped clock sending ticks to `target`.
    pub fn new(mode: ClockMode, tick_hz: f64, dt: f64, target: Recipient<Tick>) -> Self {
        Self {
            mode,
            period: Duration::from_secs_f64(1.0 / tick_hz),
            dt,
            target,
            running: false,
            in_flight: None,
            next_seq: 0,
            max_ticks: None,
            deadline: Instant::now(),
            stats: ClockStats::default(),
            jitter_sum: 0.0,
            metrics: None,
        }
    }

    /// Also counts overruns into `metrics`.
    pub fn with_metrics(mut self, metrics: std::sync::Arc<StationMetrics>) -> Self {
        self.metrics = Some(metrics);
        self
    }

    fn overrun(&mut self) {
        self.stats.overruns += 1;
        if let Some(m) = &self.metrics {
            m.overruns.inc();
        }
    }

    fn finished(&self) -> bool {
        self.max_ticks.is_some_and(|m| self.next_seq >= m)
    }

    fn fire(&mut self, now: Instant) {
        let seq = self.next_seq;
        self.next_seq += 1;
        self.in_flight = Some(seq);
        self.stats.ticks += 1;
        self.target.do_send(Tick {
            seq,
            t: seq as f64 * self.dt,
            fired_at: now,
        });
    }

    fn schedule(&mut self, ctx: &mut Context<Self>) {
        let now = Instant::now();
        let wait = self.deadline.saturating_duration_since(now);
        ctx.run_later(wait, |act, ctx| act.on_deadline(ctx));
    }

    fn on_deadline(&mut self, ctx: &mut Context<Self>) {
        if !self.running {
            return;
        }
        let now = Instant::now();
        let late = now.saturating_duration_since(self.deadline).as_secs_f64();
        self.jitter_sum += late * 1e6;
        self.stats.max_jitter_us = self.stats.max_jitter_us.max(late * 1e6);
        if late > self.period.as_secs_f64() / 2.0 {
            self.overrun();
        }
        if self.finished() {
            if self.in_flight.is_none() {
                self.running = false;
            }
        } else if self.in_flight.is_some() {
            self.overrun();
            self.stats.skipped += 1;
        } else {
            self.fire(now);
        }
        let n = (self.stats.ticks + self.stats.skipped).max(1) as f64;
        self.stats.mean_jitter_us = self.jitter_sum / n;
        self.deadline += self.period;
        if self.deadline < now {
            // far behind: resynchronise instead of bursting
            self.deadline = now + self.period;
        }
        if self.running {
            self.schedule(ctx);
        }
    }
}

impl Actor for Clock {
    type Context = Context<Self>;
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
        match self.mode {
            ClockMode::Lockstep => {
                if !self.finished() {
                    self.fire(Instant::now());
                }
            }
            ClockMode::Realtime => {
                self.deadline = Instant::now();
                self.schedule(ctx);
            }
        }
    }
}

impl Handler<StopClock> for Clock {
    type Result = ();
    fn handle(&mut self, _: StopClock, _: &mut Context<Self>) {
        self.running = false;
    }
}

impl Handler<TickDone> for Clock {
    type Result = ();
    fn handle(&mut self, msg: TickDone, _: &mut Context<Self>) {
        if self.in_flight == Some(msg.seq) {
            self.in_flight = None;
        }
        if self.mode == ClockMode::Lockstep && self.running {
            if self.finished() {
                self.running = false;
            } else {
                self.fire(Instant::now());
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
