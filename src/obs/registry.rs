//! The station's metrics registry, kept by the `prometheus` crate: counters and histograms
//! are atomics shared by `Arc`, so the control path records with a relaxed add (no lock, never
//! blocking a tick) and `/metrics` gathers a snapshot.
//!
//! Counters are process-wide and monotonic (they survive trials); what describes the current
//! state (robots connected, round-trip times, the running trial) is read from the station's
//! status when `/metrics` is scraped (`src/api/metrics.rs`).

use prometheus::core::Collector;
use prometheus::proto::MetricFamily;
use prometheus::{HistogramOpts, IntCounter, IntCounterVec, Opts, Registry};

use swarmlab_protocol::RejectReason;

/// A monotonic counter.
#[derive(Debug, Clone)]
pub struct Counter(IntCounter);

impl Counter {
    pub(crate) fn inc(&self) {
        self.0.inc();
    }

    pub(crate) fn add(&self, n: u64) {
        self.0.inc_by(n);
    }

    pub fn get(&self) -> u64 {
        self.0.get()
    }
}

/// Upper bounds (seconds) of the tick histograms: 0.25 ms to 2 s.
pub(crate) const TICK_BUCKETS_S: [f64; 13] = [
    0.00025, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0,
];

/// A fixed-bucket histogram of durations, observed in microseconds and exposed in seconds.
#[derive(Debug, Clone)]
pub struct Histogram(prometheus::Histogram);

impl Histogram {
    /// Records a duration in microseconds (negative or non-finite values are ignored).
    pub(crate) fn observe_us(&self, us: f64) {
        if us.is_finite() && us >= 0.0 {
            self.0.observe(us * 1e-6);
        }
    }

    /// Observations so far.
    pub fn count(&self) -> u64 {
        self.0.get_sample_count()
    }
}

/// Every protocol rejection reason with its label, in label order.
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
pub(crate) const LINK_DROP_REASONS: [&str; 5] =
    ["bad_tag", "replay", "unsealed", "implausible", "tx_full"];

/// How a trial can end: the `event` labels of `swarmlab_trials_total` beside `started`, the
/// same words as the trial's end state in its status, summary and history.
pub const TRIAL_END_STATES: [&str; 5] =
    ["completed", "stopped", "estopped", "failed", "interrupted"];

/// The station's counters and histograms (names prefixed `swarmlab_`).
#[derive(Debug)]
pub struct StationMetrics {
    registry: Registry,
    /// Ticks the pipeline completed.
    pub ticks: Counter,
    /// Real-time ticks that fired late or while the previous was in flight (missed ticks).
    pub(crate) overruns: Counter,
    /// Clock tick to the last robot command of the tick (what `timings.csv` calls latency).
    pub(crate) tick_latency: Histogram,
    /// The controller's compute time per tick.
    pub(crate) tick_compute: Histogram,
    pub(crate) trials_started: Counter,
    /// Trials ended, one child per end state (`TRIAL_END_STATES`).
    trials_ended: Vec<(&'static str, Counter)>,
    /// Robot handshakes completed.
    pub(crate) robot_connects: Counter,
    /// Robot connections that ended.
    pub(crate) robot_disconnects: Counter,
    /// Robot connections replaced by a newer one with the same id.
    pub robot_replaced: Counter,
    /// Robots that dropped out of the swarm during a trial (disconnected or lost by the camera).
    pub(crate) robots_lost: Counter,
    /// Connected robots the camera did not observe for `camera.stall_timeout_ms`
    /// (`robot_unobserved` events).
    pub robots_unobserved: Counter,
    /// Lines from robots rejected (malformed, oversized, unexpected).
    pub(crate) bad_lines: Counter,
    /// One child of `swarmlab_protocol_rejected_total` per reason, resolved once.
    rejected: Vec<(RejectReason, Counter)>,
    /// One child of `swarmlab_link_dropped_total` per [`LINK_DROP_REASONS`] label.
    link_dropped: Vec<(&'static str, Counter)>,
    /// HTTP requests refused for a missing or wrong bearer token.
    pub(crate) http_auth_failures: Counter,
    /// HTTP requests refused for a foreign `Origin`.
    pub(crate) http_origin_refused: Counter,
    /// WebSocket clients that connected.
    pub(crate) ws_connects: Counter,
    /// Frames sent to WebSocket clients.
    pub(crate) ws_frames_sent: Counter,
    /// Frames a slow WebSocket client skipped (latest wins).
    pub(crate) ws_frames_dropped: Counter,
}

/// Registers `c` in `r`. The names are fixed and distinct, so registration cannot fail.
fn register<C: Collector + Clone + 'static>(r: &Registry, c: C) -> C {
    r.register(Box::new(c.clone()))
        .expect("metric names are fixed and distinct");
    c
}

fn counter(r: &Registry, name: &str, help: &str) -> Counter {
    Counter(register(
        r,
        IntCounter::new(name, help).expect("valid metric name"),
    ))
}

fn family(r: &Registry, name: &str, help: &str, label: &str) -> IntCounterVec {
    register(
        r,
        IntCounterVec::new(Opts::new(name, help), &[label]).expect("valid metric name"),
    )
}

fn histogram(r: &Registry, name: &str, help: &str) -> Histogram {
    let opts = HistogramOpts::new(name, help).buckets(TICK_BUCKETS_S.to_vec());
    Histogram(register(
        r,
        prometheus::Histogram::with_opts(opts).expect("valid histogram"),
    ))
}

impl Default for StationMetrics {
    fn default() -> Self {
        let r = Registry::new();
        let trials = family(
            &r,
            "swarmlab_trials_total",
            "Trials started, and ended by outcome.",
            "event",
        );
        let rejected = family(
            &r,
            "swarmlab_protocol_rejected_total",
            "Robot connections refused, by reason (hello from an unknown id, wrong version, failed authentication, ...).",
            "reason",
        );
        let dropped = family(
            &r,
            "swarmlab_link_dropped_total",
            "Robot link lines dropped and counted, by reason (bad tag, replayed counter, unsealed, implausible telemetry, send queue full).",
            "reason",
        );
        Self {
            ticks: counter(&r, "swarmlab_ticks_total", "Control ticks completed."),
            overruns: counter(
                &r,
                "swarmlab_tick_overruns_total",
                "Real-time ticks that fired late or while the previous tick was still running (missed ticks).",
            ),
            tick_latency: histogram(
                &r,
                "swarmlab_tick_latency_seconds",
                "Clock tick to the last robot command of the tick.",
            ),
            tick_compute: histogram(
                &r,
                "swarmlab_tick_compute_seconds",
                "Controller compute time per tick.",
            ),
            trials_started: Counter(trials.with_label_values(&["started"])),
            trials_ended: TRIAL_END_STATES
                .iter()
                .map(|s| (*s, Counter(trials.with_label_values(&[s]))))
                .collect(),
            robot_connects: counter(
                &r,
                "swarmlab_robot_connects_total",
                "Robot handshakes completed.",
            ),
            robot_disconnects: counter(
                &r,
                "swarmlab_robot_disconnects_total",
                "Robot connections that ended.",
            ),
            robot_replaced: counter(
                &r,
                "swarmlab_robot_replaced_total",
                "Robot connections replaced by a newer one with the same id.",
            ),
            robots_lost: counter(
                &r,
                "swarmlab_robots_lost_total",
                "Robots that dropped out of the swarm during a trial (link or camera).",
            ),
            robots_unobserved: counter(
                &r,
                "swarmlab_robot_unobserved_total",
                "Connected robots the camera did not observe for camera.stall_timeout_ms (robot_unobserved events).",
            ),
            bad_lines: counter(
                &r,
                "swarmlab_protocol_bad_lines_total",
                "Lines from robots rejected (malformed, oversized, unexpected).",
            ),
            rejected: REJECT_REASONS
                .iter()
                .map(|(reason, label)| (*reason, Counter(rejected.with_label_values(&[label]))))
                .collect(),
            link_dropped: LINK_DROP_REASONS
                .iter()
                .map(|label| (*label, Counter(dropped.with_label_values(&[label]))))
                .collect(),
            http_auth_failures: counter(
                &r,
                "swarmlab_http_auth_failures_total",
                "HTTP requests refused for a missing or wrong bearer token.",
            ),
            http_origin_refused: counter(
                &r,
                "swarmlab_http_origin_refused_total",
                "HTTP requests refused for a foreign Origin.",
            ),
            ws_connects: counter(
                &r,
                "swarmlab_ws_connects_total",
                "WebSocket clients that connected.",
            ),
            ws_frames_sent: counter(
                &r,
                "swarmlab_ws_frames_sent_total",
                "Frames sent to WebSocket clients.",
            ),
            ws_frames_dropped: counter(
                &r,
                "swarmlab_ws_frames_dropped_total",
                "Frames WebSocket clients skipped because they were slower than the loop.",
            ),
            registry: r,
        }
    }
}

impl StationMetrics {
    /// One trial ended in `state` (one of [`TRIAL_END_STATES`]; any other word is ignored).
    pub(crate) fn trial_ended(&self, state: &str) {
        if let Some((_, c)) = self.trials_ended.iter().find(|(s, _)| *s == state) {
            c.inc();
        }
    }

    /// One completed tick with its latency and compute time (microseconds).
    pub fn tick(&self, latency_us: f64, compute_us: f64) {
        self.ticks.inc();
        self.tick_latency.observe_us(latency_us);
        self.tick_compute.observe_us(compute_us);
    }

    /// A refused robot connection or handshake.
    pub fn rejected(&self, reason: RejectReason) {
        if let Some((_, c)) = self.rejected.iter().find(|(r, _)| *r == reason) {
            c.inc();
        }
    }

    /// A line the robot link dropped; `label` is one of [`LINK_DROP_REASONS`].
    pub(crate) fn link_dropped(&self, label: &str) {
        if let Some((_, c)) = self.link_dropped.iter().find(|(l, _)| *l == label) {
            c.inc();
        }
    }

    /// Lines dropped so far with `label`.
    pub fn link_dropped_count(&self, label: &str) -> u64 {
        self.link_dropped
            .iter()
            .find(|(l, _)| *l == label)
            .map_or(0, |(_, c)| c.get())
    }

    /// Rejections so far with `reason`.
    pub fn rejected_count(&self, reason: RejectReason) -> u64 {
        self.rejected
            .iter()
            .find(|(r, _)| *r == reason)
            .map_or(0, |(_, c)| c.get())
    }

    /// A snapshot of every counter and histogram, for the text encoder.
    pub fn gather(&self) -> Vec<MetricFamily> {
        self.registry.gather()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample<'a>(fams: &'a [MetricFamily], name: &str) -> &'a MetricFamily {
        fams.iter().find(|f| f.name() == name).unwrap()
    }

    #[test]
    fn histogram_buckets_are_cumulative_in_seconds() {
        let m = StationMetrics::default();
        m.tick(300.0, 100.0); // 0.3 ms -> le 0.0005
        m.tick(4000.0, 100.0); // 4 ms -> le 0.005
        m.tick(5e6, 100.0); // 5 s -> +Inf
        m.tick(f64::NAN, -1.0); // a tick, but no observation
        m.rejected(RejectReason::AuthFailed);
        let fams = m.gather();
        let ticks = sample(&fams, "swarmlab_ticks_total");
        assert_eq!(ticks.get_metric()[0].get_counter().get_value(), 4.0);
        let h = sample(&fams, "swarmlab_tick_latency_seconds").get_metric()[0].get_histogram();
        let b: Vec<(f64, u64)> = h
            .get_bucket()
            .iter()
            .map(|b| (b.upper_bound(), b.cumulative_count()))
            .collect();
        let at = |le: f64| b.iter().find(|(u, _)| *u == le).unwrap().1;
        assert_eq!(at(0.00025), 0);
        assert_eq!(at(0.0005), 1);
        assert_eq!(at(0.002), 1);
        assert_eq!(at(0.005), 2);
        assert_eq!(at(2.0), 2);
        assert_eq!(h.get_sample_count(), 3);
        assert!((h.get_sample_sum() - 5.0043).abs() < 1e-9);
        assert_eq!(m.tick_compute.count(), 3);
        assert_eq!(m.rejected_count(RejectReason::AuthFailed), 1);
        assert_eq!(m.rejected_count(RejectReason::Busy), 0);
        // every reason is exposed, at zero until it happens
        let rej = sample(&fams, "swarmlab_protocol_rejected_total");
        assert_eq!(rej.get_metric().len(), REJECT_REASONS.len());
    }
}
