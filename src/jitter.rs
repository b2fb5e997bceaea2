//! `swarmlab bench --host-jitter SECONDS`: how much real-time headroom the host gives a 20 Hz
//! loop, with no station code involved. Each period it sleeps to the next 50 ms deadline, then
//! runs a fixed arithmetic workload calibrated to `work_ms`; it reports how late the wake-ups
//! are and how long the fixed work takes. On a quiet bare-metal machine both stay within tens
//! of microseconds of their ideal; on a shared virtual machine the work's p99 shows the time
//! the hypervisor takes away, which bounds the station's own tick latency from below. It can
//! run under the station's real-time policy (`--realtime-priority`), re-synchronises after a
//! stall and reports the periods it missed.

use std::hint::black_box;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::config::station::RealtimeConfig;
use crate::recording::Percentiles;
use crate::station::clock::{Due, Schedule};
use crate::station::realtime::Role;

/// The tick period probed (the station's 20 Hz).
const PERIOD: Duration = Duration::from_millis(50);

/// What the probe measured.
#[derive(Debug, Serialize)]
pub struct JitterReport {
    pub seconds: f64,
    pub periods: usize,
    /// Calibrated duration of the fixed workload on its fastest run.
    pub work_ms: f64,
    /// Wake-up lateness after the deadline, microseconds.
    pub wake_late_us: Percentiles,
    /// Duration of the fixed workload each period, microseconds.
    pub work_us: Percentiles,
    pub wake_late_max_us: f64,
    pub work_max_us: f64,
    /// Periods where lateness plus work exceeded 5 ms (the station's p99 latency target).
    pub over_5ms: usize,
    /// Periods where lateness plus work exceeded the 50 ms period (the next tick is late).
    pub over_period: usize,
    /// Periods whose deadline passed entirely while the probe was stalled (no wake-up).
    pub periods_missed: u64,
    /// Parts of the real-time policy the OS refused.
    pub policy_refused: Vec<String>,
}

/// A fixed amount of floating-point work: `n` steps of a logistic-like recurrence that the
/// compiler cannot fold away.
fn work(n: u64) -> f64 {
    let mut x = 0.5f64;
    for i in 0..n {
        x = black_box(x * 0.999_999 + (i & 7) as f64 * 1e-9);
    }
    x
}

/// Steps of [`work`] that take about `ms` milliseconds on this host (fastest of several runs).
fn calibrate(ms: f64) -> u64 {
    let n = 100_000u64;
    let best = (0..20)
        .map(|_| {
            let t = Instant::now();
            black_box(work(n));
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
        .max(1e-9);
    ((ms * 1e-3 / best) * n as f64).max(1.0) as u64
}

/// Runs the probe for `seconds` with a workload of about `work_ms` per period, on the normal
/// scheduler.
pub fn run(seconds: f64, work_ms: f64) -> JitterReport {
    run_with(seconds, work_ms, &RealtimeConfig::default())
}

/// Runs the probe under the station's real-time policy `policy` (SCHED_FIFO priority, memory
/// locking; best effort, refusals reported in [`JitterReport::policy_refused`]). Deadlines
/// are a fixed 50 ms grid: after a stall the probe re-synchronises to the grid and counts the
/// periods that passed as missed, instead of counting one stall as several late periods.
pub fn run_with(seconds: f64, work_ms: f64, policy: &RealtimeConfig) -> JitterReport {
    let refused = crate::station::realtime::apply(policy, Role::Probe).0;
    let n = calibrate(work_ms);
    let t_work = {
        let t = Instant::now();
        black_box(work(n));
        t.elapsed().as_secs_f64() * 1e3
    };
    let periods = ((seconds / PERIOD.as_secs_f64()).ceil() as usize).max(1);
    let mut late = Vec::with_capacity(periods);
    let mut took = Vec::with_capacity(periods);
    let (mut over_5ms, mut over_period, mut missed) = (0, 0, 0u64);
    let mut schedule = Schedule::new(PERIOD, Instant::now() + PERIOD, Some(periods as u64));
    loop {
        // the same absolute sleep the station's deadline thread uses
        crate::station::realtime::sleep_until(schedule.deadline());
        let woke = Instant::now();
        let (due, deadline) = schedule.due(woke, false);
        let Due::Fire { periods: k, .. } = due else {
            break;
        };
        missed += k - 1;
        let l = woke.saturating_duration_since(deadline).as_secs_f64() * 1e6;
        black_box(work(n));
        let w = woke.elapsed().as_secs_f64() * 1e6;
        if l + w > 5_000.0 {
            over_5ms += 1;
        }
        if l + w > PERIOD.as_secs_f64() * 1e6 {
            over_period += 1;
        }
        late.push(l);
        took.push(w);
    }
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    JitterReport {
        wake_late_max_us: max(&late),
        work_max_us: max(&took),
        seconds,
        periods,
        work_ms: t_work,
        wake_late_us: Percentiles::of(&mut late),
        work_us: Percentiles::of(&mut took),
        over_5ms,
        over_period,
        periods_missed: missed,
        policy_refused: refused,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_reports_every_period() {
        let r = run(0.2, 0.2);
        assert_eq!(r.periods, 4);
        assert!(r.periods_missed <= 4 && r.policy_refused.is_empty());
        assert!(r.work_us.p50 > 0.0 && r.wake_late_us.p50 >= 0.0);
        assert!(r.over_period <= r.over_5ms && r.over_5ms <= r.periods);
    }
}
