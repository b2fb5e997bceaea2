//! `swarmlab bench --host-jitter SECONDS`: how much real-time headroom the host gives a 20 Hz
//! loop, with no station code involved. Each period it sleeps to the next 50 ms deadline, then
//! runs a fixed arithmetic workload calibrated to `work_ms`; it reports how late the wake-ups
//! are and how long the fixed work takes. On a quiet bare-metal machine both stay within tens
//! of microseconds of their ideal; on a shared virtual machine the work's p99 shows the time
//! the hypervisor takes away, which bounds the station's own tick latency from below.

use std::hint::black_box;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::trial::headless::Percentiles;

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
    /// Periods where lateness plus work exceeded the 50 ms period (a missed tick).
    pub over_period: usize,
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

/// Runs the probe for `seconds` with a workload of about `work_ms` per period.
pub fn run(seconds: f64, work_ms: f64) -> JitterReport {
    let n = calibrate(work_ms);
    let t_work = {
        let t = Instant::now();
        black_box(work(n));
        t.elapsed().as_secs_f64() * 1e3
    };
    let periods = ((seconds / PERIOD.as_secs_f64()).ceil() as usize).max(1);
    let mut late = Vec::with_capacity(periods);
    let mut took = Vec::with_capacity(periods);
    let (mut over_5ms, mut over_period) = (0, 0);
    let mut deadline = Instant::now() + PERIOD;
    for _ in 0..periods {
        if let Some(d) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let woke = Instant::now();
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
        deadline += PERIOD;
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
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_reports_every_period() {
        let r = run(0.2, 0.2);
        assert_eq!(r.periods, 4);
        assert!(r.work_us.p50 > 0.0 && r.wake_late_us.p50 >= 0.0);
        assert!(r.over_period <= r.over_5ms && r.over_5ms <= r.periods);
    }
}
