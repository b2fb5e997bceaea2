//! The trial's status (`GetStatus`, the operator API's snapshot) and its `summary.json`: the
//! figures every trial reports, then the station's own fields.

use super::{Lifecycle, Trial};
use crate::robotics::Pose;
use crate::station::estimator::TrackStatus;
use std::path::PathBuf;

/// Per-robot status.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RobotStatus {
    pub robot_id: u16,
    pub connected: bool,
    pub conn_id: Option<u64>,
    /// Firmware version from the robot's `hello`, while connected.
    pub firmware: Option<String>,
    pub track: Option<TrackStatus>,
    /// The camera detected it within `camera.stall_timeout_ms` (trial time).
    pub observed: bool,
    pub pose: Option<Pose>,
    pub tracking_error_m: f64,
    pub rtt_us: Option<f64>,
    pub telemetry: u64,
    pub last_ack: u32,
    pub connects: u32,
    /// Times the robot left the swarm (disconnected or lost; its reference went virtual).
    pub losses: u32,
}

/// Status of the trial (also its summary when it finished).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrialStatus {
    pub name: String,
    pub state: Lifecycle,
    pub tick: u64,
    pub t: f64,
    pub ebar_pct: f64,
    pub l2_error_sq: f64,
    pub kl: f64,
    pub robots: Vec<RobotStatus>,
    /// Lines from robots rejected (malformed, oversized, out of order).
    pub rx_errors: u64,
    pub rejected_unknown: u64,
    pub rejected_other: u64,
    pub replaced: u64,
    /// Ticks the pipeline skipped because the previous one was still in flight.
    pub dropped_ticks: u64,
    /// Drive commands changed by the safety QP.
    pub safety_clamps: u64,
    /// Drive commands replaced by a stop because the safety QP fell back (infeasible/failed).
    pub safety_stops: u64,
    /// Ticks on which the safety QP fell back to stopping robots.
    pub qp_fallback_ticks: u64,
    pub min_robot_distance_m: f64,
    pub robot_ticks_outside_arena: u64,
    pub mean_tracking_error_m: f64,
    pub lockstep_ack_timeouts: u64,
    /// Camera stalls during the trial, and whether one is going on.
    pub camera_stalls: u64,
    pub camera_stalled: bool,
    pub tick_latency_p99_us: f64,
    /// Real time: periods without a tick (a tick fired over half a period late or skipped).
    pub missed_ticks: u64,
    pub out_dir: Option<PathBuf>,
    pub error: Option<String>,
    /// The first recording write that failed (the trial went on without a recording).
    pub recording_error: Option<String>,
    /// The signal that interrupted the trial (SIGINT, SIGTERM), if one did.
    pub interrupted: Option<String>,
}

impl Trial {
    pub(in crate::station) fn status(&self) -> TrialStatus {
        let mut lat = self.latencies.clone();
        lat.sort_by(f64::total_cmp);
        let p99 = if lat.is_empty() {
            0.0
        } else {
            lat[((lat.len() - 1) as f64 * 0.99).round() as usize]
        };
        TrialStatus {
            name: self.cfg.name.clone(),
            state: self.state,
            tick: self.tick,
            t: self.t,
            ebar_pct: self.last.ebar_pct,
            l2_error_sq: self.last.l2_error_sq,
            kl: self.last.kl,
            robots: self
                .slots
                .iter()
                .map(|s| {
                    let l = self.links.get(&s.id);
                    RobotStatus {
                        robot_id: s.id,
                        connected: l.is_some(),
                        conn_id: l.map(|l| l.conn_id),
                        firmware: l.map(|l| l.hello.firmware.as_str().to_string()),
                        track: s.estimate.map(|e| e.status),
                        observed: self.observed.observed(s.id),
                        pose: s.estimate.map(|e| e.pose),
                        tracking_error_m: s.tracking_error_m,
                        rtt_us: l.and_then(|l| l.rtt_us),
                        telemetry: l.map(|l| l.telemetry).unwrap_or(0),
                        last_ack: l.map(|l| l.last_ack).unwrap_or(0),
                        connects: s.connects,
                        losses: s.losses,
                    }
                })
                .collect(),
            rx_errors: self.counters.rx_errors,
            rejected_unknown: self.counters.rejected_unknown,
            rejected_other: self.counters.rejected_other,
            replaced: self.counters.replaced,
            dropped_ticks: self.counters.dropped_ticks,
            safety_clamps: self.counters.safety_clamps,
            safety_stops: self.counters.safety_stops,
            qp_fallback_ticks: self.counters.qp_fallback_ticks,
            min_robot_distance_m: if self.counters.min_dist.is_finite() {
                self.counters.min_dist
            } else {
                0.0
            },
            robot_ticks_outside_arena: self.counters.outside,
            mean_tracking_error_m: if self.counters.track_err_n > 0 {
                self.counters.track_err_sum / self.counters.track_err_n as f64
            } else {
                0.0
            },
            lockstep_ack_timeouts: self.counters.ack_timeouts,
            camera_stalls: self.counters.camera_stalls,
            camera_stalled: self.camera_stalled,
            tick_latency_p99_us: p99,
            missed_ticks: self.counters.missed_ticks,
            out_dir: self.out_dir.clone(),
            error: self.error.clone(),
            recording_error: self.recording_error.clone(),
            interrupted: self.interrupted.clone(),
        }
    }

    /// `summary.json`: the figures every trial reports, then the station's status.
    pub(in crate::station) fn summary_json(&self) -> serde_json::Value {
        let reason = match (self.state, &self.interrupted) {
            (Lifecycle::Failed, _) => "failed",
            (_, Some(_)) => "shutdown",
            _ if self.run.completed => "completed",
            _ => "stopped",
        };
        let c = &self.cfg;
        let summary = crate::recording::Summary {
            name: c.name.clone(),
            id: None,
            reason: reason.into(),
            final_ebar_pct: self.last.ebar_pct,
            min_ebar_pct: self.run.extremes.min_ebar(),
            final_l2_error_sq: self.last.l2_error_sq,
            final_kl: self.last.kl,
            max_kl: self.run.extremes.max_kl,
            ticks: self.tick,
            sim_time: self.t,
            wall_time_s: self
                .run
                .started
                .map(|s| s.elapsed().as_secs_f64())
                .unwrap_or(0.0),
            tick_compute_us: crate::recording::Percentiles::of(&mut self.run.compute_us.clone()),
            agents: c.agents.count,
            interaction: format!("{:?}", c.sim.interaction).to_lowercase(),
            law: c.control.law.to_string(),
            kp: c.control.kp,
            bandwidth: c.density.bandwidth,
            speed_limit: c.control.speed_limit,
        };
        summary.to_json(serde_json::to_value(self.status()).ok())
    }
}
