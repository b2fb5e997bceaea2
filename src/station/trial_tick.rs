//! The trial's per-tick pipeline: camera -> estimator -> controller (continuification) ->
//! robot controller (tracking, CBF safety QP, wheel saturation, leash) -> robot links ->
//! virtual swarm -> recorder.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// A command counts as clamped by the safety layer when the QP moved it by more than this
/// (1 mm/s): the interior-point solver returns the nominal command only to about its
/// tolerance, so a tighter threshold would count solver noise as clamps.
const CLAMP_REPORT_M_S: f64 = 1e-3;

use actix::prelude::*;
use nalgebra::Vector2;
use swarmlab_protocol::Drive;
use tokio::sync::oneshot;

use super::camera::Capture;
use super::clock::{Tick, TickDone};
use super::controller::{Compute, ControlOutput};
use super::estimator::{Detections, RobotEstimate};
use super::faults;
use super::recorder::{CommandRow, RecordTick};
use super::robot_link::{SendDrive, SendStop};
use super::swarm::{Integrate, Leash};
use super::trial::{Trial, TrialState};
use crate::config::ClockMode;
use crate::robotics::{FilterOutcome, Pose, RobotCommand, RobotReference, StopReason};

/// Short name of a stop reason for the event log.
fn stop_detail(s: &StopReason) -> serde_json::Value {
    match s {
        StopReason::Inactive => serde_json::json!({"reason": "inactive"}),
        StopReason::TooClose { other, distance } => {
            serde_json::json!({"reason": "too_close", "other_slot": other, "distance_b_m": distance})
        }
        StopReason::OutsideArena { position } => {
            serde_json::json!({"reason": "outside_arena", "b_m": [position.x, position.y]})
        }
        StopReason::SolverFailed(f) => {
            serde_json::json!({"reason": "solver_failed", "failure": format!("{f:?}")})
        }
    }
}

impl Trial {
    /// Stage 2: the roster from this tick's estimates, then density and sample positions for
    /// the controller (the density uses the active robots' measured positions).
    fn plan_compute(&mut self, seq: u64, t: f64, estimates: Vec<RobotEstimate>) -> Compute {
        self.update_roster(seq, estimates);
        let mut density = self.positions[..2 * self.n_virtual].to_vec();
        for s in &self.slots {
            let r = s.ref_index;
            match s.estimate.filter(|_| s.active) {
                Some(e) => density.extend_from_slice(&self.arena.to_core([e.pose.x, e.pose.y])),
                None => density.extend_from_slice(&self.positions[2 * r..2 * r + 2]),
            }
        }
        Compute {
            seq,
            t,
            density_positions: density,
            sample_positions: self.positions.clone(),
        }
    }

    /// Stage 3: robot commands from `robotics::RobotController` (every configured robot; the
    /// inactive ones are stopped and stay obstacles at their last pose), then the swarm step's
    /// message with the active robots' references leashed to them.
    fn drive_robots(
        &mut self,
        seq: u64,
        fired_at: Instant,
        out: &ControlOutput,
    ) -> (Integrate, Vec<CommandRow>, f64) {
        let n = self.slots.len();
        let mut poses = Vec::with_capacity(n);
        let mut refs = Vec::with_capacity(n);
        let mut active = Vec::with_capacity(n);
        for s in &self.slots {
            let est = s.estimate.filter(|e| s.active && e.pose.is_finite());
            poses.push(est.map(|e| e.pose).unwrap_or(s.last_pose));
            // trial_api hook: a robot stopped by the operator is inactive (stopped, avoided)
            active.push(est.is_some() && self.links.contains_key(&s.id) && !self.api.held(s.id));
            let r = s.ref_index;
            let p = self
                .arena
                .to_m([self.positions[2 * r], self.positions[2 * r + 1]]);
            let u = [
                out.control.get(2 * r).copied().unwrap_or(0.0),
                out.control.get(2 * r + 1).copied().unwrap_or(0.0),
            ];
            let v = self.arena.vel_to_m_s(u, self.time_unit_s);
            let finite = |a: [f64; 2]| a.iter().all(|x| x.is_finite());
            refs.push(RobotReference {
                position: Vector2::new(p[0], p[1]),
                velocity: if finite(v) {
                    Vector2::new(v[0], v[1])
                } else {
                    Vector2::zeros()
                },
            });
        }
        let ids: Vec<u16> = self.slots.iter().map(|s| s.id).collect();
        let (commands, fallback): (Vec<RobotCommand>, Option<serde_json::Value>) =
            match self.robot_ctl.step(&poses, &mut refs, &active) {
                Ok(rep) => {
                    let fallback = (rep.outcome != FilterOutcome::Solved).then(|| {
                    let stopped: Vec<serde_json::Value> = rep
                        .commands
                        .iter()
                        .zip(&ids)
                        .filter_map(|(c, id)| match c.stop {
                            Some(StopReason::Inactive) | None => None,
                            Some(r) => {
                                Some(serde_json::json!({"robot": id, "why": stop_detail(&r)}))
                            }
                        })
                        .collect();
                    serde_json::json!({"outcome": format!("{:?}", rep.outcome), "stopped": stopped})
                });
                    (rep.commands.to_vec(), fallback)
                }
                Err(e) => {
                    // Inputs were unusable (non-finite); stop everyone this tick.
                    active.iter_mut().for_each(|a| *a = false);
                    let detail =
                        serde_json::json!({"outcome": "input_error", "error": e.to_string()});
                    (vec![RobotCommand::default(); n], Some(detail))
                }
            };
        if let Some(detail) = fallback {
            // QP fallback: robots stopped by the safety layer, logged with the tick.
            self.counters.qp_fallback_ticks += 1;
            self.event("safety_stop", detail, true);
        }
        // Metrics over the robots in the swarm, measured on the estimates.
        let in_swarm: Vec<Pose> = (0..n).filter(|&i| active[i]).map(|i| poses[i]).collect();
        for (i, p) in in_swarm.iter().enumerate() {
            if !self.arena.contains([p.x, p.y], 0.0) {
                self.counters.outside += 1;
            }
            for q in &in_swarm[i + 1..] {
                let d = (p.position() - q.position()).norm();
                self.counters.min_dist = self.counters.min_dist.min(d);
            }
        }
        let b = self.robot_ctl.config().tracking.b;
        let leash_m = self.robot_ctl.config().tracking.leash_distance;
        let core_per_m = std::f64::consts::FRAC_PI_2 / (self.arena.width_m / 2.0);
        let dseq = (seq + 1) as u32;
        let mut rows = Vec::new();
        let mut waiting = BTreeSet::new();
        let mut leash = Vec::new();
        for (i, c) in commands.iter().enumerate() {
            let s = &mut self.slots[i];
            if !active[i] {
                if let Some(l) = self.links.get(&s.id) {
                    l.addr.do_send(SendStop);
                }
                continue;
            }
            let Some(link) = self.links.get(&s.id) else {
                continue;
            };
            s.tracking_error_m = c.tracking_error;
            self.counters.track_err_sum += c.tracking_error;
            self.counters.track_err_n += 1;
            let stopped = c.stop.is_some();
            let clamped = stopped || (c.safe_u_b - c.nominal_u_b).norm() > CLAMP_REPORT_M_S;
            self.counters.safety_stops += u64::from(stopped);
            self.counters.safety_clamps += u64::from(clamped);
            let p_b = poses[i].position() + b * poses[i].heading();
            leash.push(Leash {
                index: s.ref_index,
                centre: self.arena.to_core([p_b.x, p_b.y]),
                radius: leash_m * core_per_m,
            });
            let wheels = [c.wheels.left, c.wheels.right];
            link.addr.do_send(SendDrive(Drive {
                seq: dseq,
                v_m_s: c.body.v as f32,
                omega_rad_s: c.body.omega as f32,
                wheel_rad_s: [wheels[0] as f32, wheels[1] as f32],
            }));
            waiting.insert(s.id);
            rows.push(CommandRow {
                robot_id: s.id,
                v: c.body.v,
                omega: c.body.omega,
                wheels,
                tracking_error_m: c.tracking_error,
                clamped,
            });
        }
        let latency = fired_at.elapsed().as_secs_f64() * 1e6;
        self.latencies.push(latency);
        if self.cfg.station.mode == ClockMode::Lockstep && !waiting.is_empty() {
            let (tx, rx) = oneshot::channel();
            self.ack_wait = Some((waiting, dseq, tx));
            self.pending_ack = Some(rx);
        }
        (
            Integrate {
                seq,
                control: out.control.clone(),
                leash,
            },
            rows,
            latency,
        )
    }
    /// Stage 4: the tick's metrics, positions and commands to the recorder.
    fn record(
        &mut self,
        seq: u64,
        t: f64,
        out: &ControlOutput,
        commands: Vec<CommandRow>,
        latency_us: f64,
        interval_us: f64,
    ) {
        let Some(rec) = &self.recorder else { return };
        let mut positions = Vec::with_capacity(self.positions.len() / 2 + 2 * self.slots.len());
        if seq % self.cfg.recording.positions_every as u64 == 0 {
            for (i, p) in self
                .positions
                .chunks_exact(2)
                .enumerate()
                .take(self.n_virtual)
            {
                let m = self.arena.to_m([p[0], p[1]]);
                positions.push(("agent", i as u32, m[0], m[1], None));
            }
            for s in &self.slots {
                let r = s.ref_index;
                let m = self
                    .arena
                    .to_m([self.positions[2 * r], self.positions[2 * r + 1]]);
                positions.push(("ref", u32::from(s.id), m[0], m[1], None));
                if let Some(e) = s.estimate {
                    let th = Some(e.pose.theta);
                    positions.push(("robot", u32::from(s.id), e.pose.x, e.pose.y, th));
                }
            }
        }
        let min_d = self.counters.min_dist;
        rec.do_send(RecordTick {
            seq,
            t,
            l2_error_sq: out.l2_error_sq,
            ebar_pct: out.ebar_pct,
            kl: out.kl,
            min_robot_distance_m: if min_d.is_finite() { min_d } else { -1.0 },
            positions,
            commands,
            compute_us: out.compute_us,
            latency_us,
            interval_us,
        });
    }
}

impl Trial {
    /// Wall time since the previous tick fired, microseconds (0 for the first); in real time,
    /// a tick more than half a period late counts the periods it missed.
    fn tick_interval(&mut self, fired_at: Instant) -> f64 {
        let Some(prev) = self.last_fired.replace(fired_at) else {
            return 0.0;
        };
        let gap = fired_at.saturating_duration_since(prev).as_secs_f64();
        if self.cfg.station.mode == ClockMode::Realtime {
            let periods = gap * self.cfg.station.tick_hz;
            if periods > 1.5 {
                self.counters.missed_ticks += (periods - 0.5).floor() as u64;
            }
        }
        gap * 1e6
    }
}

impl Handler<Tick> for Trial {
    type Result = ();
    fn handle(&mut self, tick: Tick, ctx: &mut Context<Self>) {
        if self.state != TrialState::Running {
            self.clock.do_send(TickDone { seq: tick.seq });
            return;
        }
        let Some(tick) = self.api_hold(tick) else {
            return; // trial_api hook: a paused trial holds its tick (the clock waits)
        };
        if self.in_flight.is_some() {
            self.counters.dropped_ticks += 1;
            return;
        }
        self.in_flight = Some(tick.seq);
        let interval_us = self.tick_interval(tick.fired_at);
        self.tick = tick.seq;
        self.t = tick.t;
        self.api_tick_boundary(tick.seq, tick.t); // trial_api hook: live changes apply here
        let (seq, t, fired_at) = (tick.seq, tick.t, tick.fired_at);
        let camera = self.camera.clone();
        let estimator = self.estimator.clone();
        let expect = if self.cfg.station.mode == ClockMode::Lockstep {
            self.expect.clone()
        } else {
            BTreeMap::new()
        };
        let observe = async move {
            let items = camera.send(Capture { seq, t, expect }).await?;
            estimator.send(Detections { seq, t, items }).await
        };
        let fut = observe
            .into_actor(self)
            .then(move |res, act, _| {
                let controller = act.controller.clone();
                let msg = match res {
                    Ok(est) => {
                        let mut m = act.plan_compute(seq, t, est);
                        act.apply_fault(&mut m); // tests only (faults::InjectFault)
                                                 // numeric guard: no NaN reaches the controller
                        faults::check_input(&m)
                            .map(|_| m)
                            .map_err(|e| e.to_string())
                    }
                    Err(_) => Err("camera or estimator unavailable".to_string()),
                };
                async move { controller.send(msg?).await.map_err(|e| e.to_string()) }
                    .into_actor(act)
            })
            .then(move |res, act, _| {
                let swarm = act.swarm.clone();
                let ack_timeout = Duration::from_millis(act.cfg.station.ack_timeout_ms);
                // numeric guard: a non-finite output fails the trial before any command is sent
                let planned = res.and_then(|out| {
                    faults::check_output(&out).map_err(|e| e.to_string())?;
                    let (integrate, rows, latency) = act.drive_robots(seq, fired_at, &out);
                    Ok((out, integrate, rows, latency))
                });
                let ack = act.pending_ack.take();
                async move {
                    let (out, integrate, rows, latency) = planned?;
                    let positions = swarm.send(integrate).await.map_err(|e| e.to_string())?;
                    let acked = match ack {
                        Some(rx) => tokio::time::timeout(ack_timeout, rx)
                            .await
                            .map(|r| r.is_ok())
                            .unwrap_or(false),
                        None => true,
                    };
                    Ok::<_, String>((out, positions, rows, latency, acked))
                }
                .into_actor(act)
            })
            .map(move |res, act, ctx| {
                act.in_flight = None;
                act.ack_wait = None;
                match res {
                    Ok((out, positions, rows, latency, acked)) => {
                        if !acked {
                            act.counters.ack_timeouts += 1;
                        }
                        act.positions = positions;
                        act.metrics.tick(latency, out.compute_us); // h1: /metrics
                        act.record(seq, t, &out, rows, latency, interval_us);
                        act.api_publish(seq, t, &out, ctx); // trial_api hook: the frame
                        act.last = out;
                        if seq + 1 >= act.max_ticks {
                            act.tick = seq + 1;
                            act.finish(TrialState::Stopped, ctx);
                        }
                        act.clock.do_send(TickDone { seq });
                    }
                    Err(e) => act.fail(e, ctx),
                }
            });
        ctx.spawn(fut);
    }
}
