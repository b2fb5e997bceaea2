//! The station's metrics registry: plain atomics shared by `Arc`, so the control path records
//! with a relaxed add (no lock, never blocking a tick) and `/metrics` reads a snapshot.
//!
//! Counters are process-wide and monotonic (they survive trials); what describes the current
//! state (robots connected, round-trip times, the running trial) is read from the station's
//! status when `/metrics` is scraped (`src/api/metrics.rs`).

use std::sync::atomic::{AtomicU64, Ordering};

use swarmlab_protocol::RejectReason;

use super::exposition::Exposition;

/// A monotonic counter.
#[derive(Debug, Default)]
pub struct Counter(AtomicU64);

impl Counter {
    pub fn inc(&self) {
        self.add(1);
    }

    pub fn add(&self, n: u64) {
        self.0.fetch_add(n, Ordering::Relaxed);
    }

    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// Upper bounds (seconds) of the tick histograms: 0.25 ms to 1 s.
pub const TICK_BUCKETS_S: [f64; 13] = [
    0.00025, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0,
];

/// A fixed-bucket histogram of durations.
#[derive(Debug)]
pub struct Histogram {
    bounds: &'static [f64],
    /// One count per bound, plus the overflow bucket.
    counts: Vec<AtomicU64>,
    sum_ns: AtomicU64,
}

impl Histogram {
    pub fn new(bounds: &'static [f64]) -> Self {
        Self {
            bounds,
            counts: (0..=bounds.len()).map(|_| AtomicU64::new(0)).collect(),
            sum_ns: AtomicU64::new(0),
        }
    }

    /// Records a duration in microseconds (negative or non-finite values are ignored).
    pub fn observe_us(&self, us: f64) {
        if !(us.is_finite() && us >= 0.0) {
            return;
        }
        let s = us * 1e-6;
        let i = self
            .bounds
            .iter()
            .position(|&b| s <= b)
            .unwrap_or(self.bounds.len());
        self.counts[i].fetch_add(1, Ordering::Relaxed);
        self.sum_ns
            .fetch_add((us * 1e3).round() as u64, Ordering::Relaxed);
    }

    /// Observations so far.
    pub fn count(&self) -> u64 {
        self.counts.iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }

    fn write(&self, e: &mut Exposition, name: &str, help: &str) {
        let counts: Vec<u64> = self
            .counts
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect();
        let sum = self.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        e.histogram(name, help, self.bounds, &counts, sum);
    }
}

/// Every protocol rejection reason, in label order.
const REJECT_REASONS: [(RejectReason, &str); 10] = [
    (RejectReason::UnknownRobot, "unknown_robot"),
    (RejectReason::ProtocolMismatch, "protocol_mismatch"),
    (RejectReason::AuthFailed, "auth_failed"),
    (RejectReason::Replaced, "replaced"),
    (RejectReason::Busy, "busy"),
    (RejectReason::ProtocolError, "protocol_error"),
    (RejectReason::Implausible, "implausible"),
    (RejectReason::Integrity, "integrity"),
    (RejectReason::Flood, "flood"),
    (RejectReason::Timeout, "timeout"),
];

/// Lines the robot link dropped, by reason, in label order.
pub const LINK_DROP_REASONS: [&str; 5] =
    ["bad_tag", "replay", "unsealed", "implausible", "tx_full"];

/// The station's counters and histograms.
#[derive(Debug)]
pub struct StationMetrics {
    /// Ticks the pipeline completed.
    pub ticks: Counter,
    /// Real-time ticks that fired late or while the previous was in flight (missed ticks).
    pub overruns: Counter,
    /// Clock tick to the last robot command of the tick (what `timings.csv` calls latency).
    pub tick_latency: Histogram,
    /// The controller's compute time per tick.
    pub tick_compute: Histogram,
    pub trials_started: Counter,
    pub trials_stopped: Counter,
    pub trials_failed: Counter,
    /// Robot handshakes completed.
    pub robot_connects: Counter,
    /// Robot connections that ended.
    pub robot_disconnects: Counter,
    /// Robot connections replaced by a newer one with the same id.
    pub robot_replaced: Counter,
    /// Robots that dropped out of the swarm during a trial (disconnected or lost by the camera).
    pub robots_lost: Counter,
    /// Lines from robots rejected (malformed, oversized, unexpected).
    pub bad_lines: Counter,
    rejected: [Counter; 10],
    /// Lines the robot link dropped, by [`LINK_DROP_REASONS`].
    link_dropped: [Counter; 5],
    /// HTTP requests refused for a missing or wrong bearer token.
    pub http_auth_failures: Counter,
    /// HTTP requests refused for a foreign `Origin`.
    pub http_origin_refused: Counter,
    /// WebSocket clients that connected.
    pub ws_connects: Counter,
    /// Frames sent to WebSocket clients.
    pub ws_frames_sent: Counter,
    /// Frames a slow WebSocket client skipped (latest wins).
    pub ws_frames_dropped: Counter,
}

impl Default for StationMetrics {
    fn default() -> Self {
        Self {
            ticks: Counter::default(),
            overruns: Counter::default(),
            tick_latency: Histogram::new(&TICK_BUCKETS_S),
            tick_compute: Histogram::new(&TICK_BUCKETS_S),
            trials_started: Counter::default(),
            trials_stopped: Counter::default(),
            trials_failed: Counter::default(),
            robot_connects: Counter::default(),
            robot_disconnects: Counter::default(),
            robot_replaced: Counter::default(),
            robots_lost: Counter::default(),
            bad_lines: Counter::default(),
            rejected: Default::default(),
            link_dropped: Default::default(),
            http_auth_failures: Counter::default(),
            http_origin_refused: Counter::default(),
            ws_connects: Counter::default(),
            ws_frames_sent: Counter::default(),
            ws_frames_dropped: Counter::default(),
        }
    }
}

impl StationMetrics {
    /// One completed tick with its latency and compute time (microseconds).
    pub fn tick(&self, latency_us: f64, compute_us: f64) {
        self.ticks.inc();
        self.tick_latency.observe_us(latency_us);
        self.tick_compute.observe_us(compute_us);
    }

    /// A refused robot connection or handshake.
    pub fn rejected(&self, reason: RejectReason) {
        if let Some(i) = REJECT_REASONS.iter().position(|(r, _)| *r == reason) {
            self.rejected[i].inc();
        }
    }

    /// A line the robot link dropped; `label` is one of [`LINK_DROP_REASONS`].
    pub fn link_dropped(&self, label: &str) {
        if let Some(i) = LINK_DROP_REASONS.iter().position(|l| *l == label) {
            self.link_dropped[i].inc();
        }
    }

    /// Lines dropped so far with `label`.
    pub fn link_dropped_count(&self, label: &str) -> u64 {
        LINK_DROP_REASONS
            .iter()
            .position(|l| *l == label)
            .map_or(0, |i| self.link_dropped[i].get())
    }

    /// Rejections so far with `reason`.
    pub fn rejected_count(&self, reason: RejectReason) -> u64 {
        REJECT_REASONS
            .iter()
            .position(|(r, _)| *r == reason)
            .map_or(0, |i| self.rejected[i].get())
    }

    /// Writes every counter and histogram (names prefixed `swarmlab_`).
    pub fn write(&self, e: &mut Exposition) {
        e.counter(
            "swarmlab_ticks_total",
            "Control ticks completed.",
            self.ticks.get(),
        );
        e.counter(
            "swarmlab_tick_overruns_total",
            "Real-time ticks that fired late or while the previous tick was still running (missed ticks).",
            self.overruns.get(),
        );
        self.tick_latency.write(
            e,
            "swarmlab_tick_latency_seconds",
            "Clock tick to the last robot command of the tick.",
        );
        self.tick_compute.write(
            e,
            "swarmlab_tick_compute_seconds",
            "Controller compute time per tick.",
        );
        e.counter_family(
            "swarmlab_trials_total",
            "Trials started, and ended by outcome.",
            &[
                (vec![("event", "started")], self.trials_started.get()),
                (vec![("event", "stopped")], self.trials_stopped.get()),
                (vec![("event", "failed")], self.trials_failed.get()),
            ],
        );
        e.counter(
            "swarmlab_robot_connects_total",
            "Robot handshakes completed.",
            self.robot_connects.get(),
        );
        e.counter(
            "swarmlab_robot_disconnects_total",
            "Robot connections that ended.",
            self.robot_disconnects.get(),
        );
        e.counter(
            "swarmlab_robot_replaced_total",
            "Robot connections replaced by a newer one with the same id.",
            self.robot_replaced.get(),
        );
        e.counter(
            "swarmlab_robots_lost_total",
            "Robots that dropped out of the swarm during a trial (link or camera).",
            self.robots_lost.get(),
        );
        e.counter(
            "swarmlab_protocol_bad_lines_total",
            "Lines from robots rejected (malformed, oversized, unexpected).",
            self.bad_lines.get(),
        );
        let rejected: Vec<(Vec<(&str, &str)>, u64)> = REJECT_REASONS
            .iter()
            .zip(&self.rejected)
            .map(|((_, label), c)| (vec![("reason", *label)], c.get()))
            .collect();
        e.counter_family(
            "swarmlab_protocol_rejected_total",
            "Robot connections refused, by reason (hello from an unknown id, wrong version, failed authentication, ...).",
            &rejected,
        );
        let dropped: Vec<(Vec<(&str, &str)>, u64)> = LINK_DROP_REASONS
            .iter()
            .zip(&self.link_dropped)
            .map(|(label, c)| (vec![("reason", *label)], c.get()))
            .collect();
        e.counter_family(
            "swarmlab_link_dropped_total",
            "Robot link lines dropped and counted, by reason (bad tag, replayed counter, unsealed, implausible telemetry, send queue full).",
            &dropped,
        );
        e.counter(
            "swarmlab_http_auth_failures_total",
            "HTTP requests refused for a missing or wrong bearer token.",
            self.http_auth_failures.get(),
        );
        e.counter(
            "swarmlab_http_origin_refused_total",
            "HTTP requests refused for a foreign Origin.",
            self.http_origin_refused.get(),
        );
        e.counter(
            "swarmlab_ws_connects_total",
            "WebSocket clients that connected.",
            self.ws_connects.get(),
        );
        e.counter(
            "swarmlab_ws_frames_sent_total",
            "Frames sent to WebSocket clients.",
            self.ws_frames_sent.get(),
        );
        e.counter(
            "swarmlab_ws_frames_dropped_total",
            "Frames WebSocket clients skipped because they were slower than the loop.",
            self.ws_frames_dropped.get(),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obs::exposition::parse;

    #[test]
    fn histogram_buckets_are_cumulative_in_seconds() {
        let m = StationMetrics::default();
        m.tick(300.0, 100.0); // 0.3 ms -> le 0.0005
        m.tick(4000.0, 100.0); // 4 ms -> le 0.005
        m.tick(5e6, 100.0); // 5 s -> +Inf
        m.tick(f64::NAN, -1.0); // a tick, but no observation
        m.rejected(RejectReason::AuthFailed);
        let mut e = Exposition::new();
        m.write(&mut e);
        let v = parse(&e.finish()).unwrap();
        assert_eq!(v["swarmlab_ticks_total"], 4.0);
        let b = |le: &str| v[&format!("swarmlab_tick_latency_seconds_bucket{{le=\"{le}\"}}")];
        assert_eq!(b("0.00025"), 0.0);
        assert_eq!(b("0.0005"), 1.0);
        assert_eq!(b("0.002"), 1.0);
        assert_eq!(b("0.005"), 2.0);
        assert_eq!(b("2"), 2.0);
        assert_eq!(b("+Inf"), 3.0);
        assert_eq!(v["swarmlab_tick_latency_seconds_count"], 3.0);
        assert!((v["swarmlab_tick_latency_seconds_sum"] - 5.0043).abs() < 1e-9);
        assert_eq!(v["swarmlab_tick_compute_seconds_count"], 3.0);
        assert_eq!(
            v["swarmlab_protocol_rejected_total{reason=\"auth_failed\"}"],
            1.0
        );
        assert_eq!(v["swarmlab_protocol_rejected_total{reason=\"busy\"}"], 0.0);
        assert_eq!(m.rejected_count(RejectReason::AuthFailed), 1);
    }
}
