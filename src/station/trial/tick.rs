//! The trial's per-tick wiring: camera -> estimator -> controller (continuification) ->
//! the pure stepper (tracking, CBF safety QP, wheel saturation, leash) -> robot links ->
//! virtual swarm -> recorder and the operator API's frame, after the commands are out.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use actix::prelude::*;
use tokio::sync::oneshot;

use super::stepper::{RobotIn, RobotOut};
use super::{Lifecycle, Trial};
use crate::config::ClockMode;
use crate::recording::schema::{kind, CommandRow, MetricsRow, PositionRow, TimingRow};
use crate::station::camera::Observe;
use crate::station::clock::{Tick, TickDone};
use crate::station::estimator::RobotEstimate;
use crate::station::faults;
use crate::station::recorder::RecordTick;
use crate::station::swarm::Integrate;

/// Why a tick could not complete; the trial fails with its message.
#[derive(Debug, thiserror::Error)]
pub enum TickError {
    #[error("camera unavailable")]
    Camera,
    #[error(transparent)]
    Numeric(#[from] faults::NumericFault),
    #[error(transparent)]
    Controller(#[from] crate::station::controller::ControllerError),
    #[error("virtual swarm unavailable")]
    Swarm,
    /// The trial ended while the tick was in flight (not a failure).
    #[error("the trial ended during the tick")]
    Ended,
}

impl Trial {
    /// Stage 2: the roster from this tick's estimates, then the controller's density and
    /// sample positions, written in place (the density uses the active robots' measured
    /// positions).
    fn plan_compute(&mut self, seq: u64, t: f64, estimates: Vec<RobotEstimate>) {
        self.update_roster(seq, estimates);
        let c = &mut self.compute;
        c.seq = seq;
        c.t = t;
        c.density_positions.clear();
        c.density_positions
            .extend_from_slice(&self.positions[..2 * self.n_virtual]);
        for s in &self.slots {
            let r = s.ref_index;
            match s.estimate.filter(|_| s.active) {
                Some(e) => c
                    .density_positions
                    .extend_from_slice(&self.arena.to_core([e.pose.x, e.pose.y])),
                None => c
                    .density_positions
                    .extend_from_slice(&self.positions[2 * r..2 * r + 2]),
            }
        }
        c.sample_positions.clear();
        c.sample_positions.extend_from_slice(&self.positions);
    }

    /// Stage 3: robot commands from the pure stepper (every configured robot; the inactive
    /// ones are stopped and stay obstacles at their last pose) handed to the links with a
    /// write receipt each, then the swarm step's message with the active robots' references
    /// leashed to them.
    fn drive_robots(&mut self, seq: u64, periods: u64) -> (Integrate, Vec<CommandRow>) {
        self.robot_inputs.clear();
        let hold = self.unobserved_holds(); // observed.rs: stop_and_pause for an unobserved robot
        for s in &self.slots {
            let est = s.estimate.filter(|e| s.active && e.pose.is_finite());
            self.robot_inputs.push(RobotIn {
                id: s.id,
                ref_index: s.ref_index,
                pose: est.map(|e| e.pose).unwrap_or(s.last_pose),
                // a robot stopped by the operator (or held) is inactive (stopped, avoided)
                active: est.is_some()
                    && self.links.contains_key(&s.id)
                    && !self.api.held(s.id)
                    && !hold,
            });
        }
        let step = self.stepper.step(
            &self.arena,
            self.time_unit_s,
            seq,
            &self.robot_inputs,
            &self.positions,
            &self.last.control,
        );
        let driven = step
            .robots
            .iter()
            .zip(&self.slots)
            .filter(|(r, s)| matches!(r, RobotOut::Drive(_)) && self.links.contains_key(&s.id))
            .count();
        self.writes.expect(seq, driven);
        // lockstep waits for every driven robot's acknowledgement; real time does not
        let lockstep = self.cfg.station.mode == ClockMode::Lockstep;
        let mut waiting = BTreeSet::new();
        for (i, r) in step.robots.iter().enumerate() {
            let s = &mut self.slots[i];
            let Some(link) = self.links.get(&s.id) else {
                continue;
            };
            match r {
                RobotOut::Stop => link.addr.stop(),
                RobotOut::Drive(d) => {
                    link.addr.drive(*d, Some(self.writes.receipt(seq)));
                    if lockstep {
                        waiting.insert(s.id);
                    }
                }
            }
            if let Some(e) = step.tracking_error_m[i] {
                s.tracking_error_m = e;
            }
        }
        let (st, safety_event) = (step.stats, step.safety_event.clone());
        let (leash, rows) = (step.leash.clone(), step.rows.clone());
        let c = &mut self.counters;
        c.safety_clamps += st.safety_clamps;
        c.safety_stops += st.safety_stops;
        c.outside += st.outside;
        c.min_dist = c.min_dist.min(st.min_dist);
        c.track_err_sum += st.track_err_sum;
        c.track_err_n += st.track_err_n;
        if let Some(detail) = safety_event {
            // QP fallback: robots stopped by the safety layer, logged with the tick
            self.counters.qp_fallback_ticks += 1;
            self.event("safety_stop", detail, true);
        }
        if !waiting.is_empty() {
            let (tx, rx) = oneshot::channel();
            self.ack_wait = Some((waiting, (seq + 1) as u32, tx));
            self.pending_ack = Some(rx);
        }
        (
            Integrate {
                seq,
                periods,
                control: self.last.control.clone(),
                leash,
            },
            rows,
        )
    }

    /// Stage 4: the tick's metrics, positions and commands to the recorder.
    fn record(&mut self, seq: u64, t: f64, commands: Vec<CommandRow>, timing: TimingRow) {
        let out = &self.last;
        let Some(rec) = &self.recorder else { return };
        let mut positions = Vec::new();
        if seq % self.cfg.recording.positions_every as u64 == 0 {
            positions.reserve(self.positions.len() / 2 + self.slots.len());
            let row = |kind, index, p: [f64; 2], theta_rad| PositionRow {
                tick: seq,
                t,
                kind,
                index,
                x_m: p[0],
                y_m: Some(p[1]),
                z_m: None,
                theta_rad,
            };
            for (i, p) in self
                .positions
                .chunks_exact(2)
                .enumerate()
                .take(self.n_virtual)
            {
                let m = self.arena.to_m([p[0], p[1]]);
                positions.push(row(kind::AGENT, i as u32, m, None));
            }
            for s in &self.slots {
                let r = s.ref_index;
                let m = self
                    .arena
                    .to_m([self.positions[2 * r], self.positions[2 * r + 1]]);
                positions.push(row(kind::REFERENCE, u32::from(s.id), m, None));
                if let Some(e) = s.estimate {
                    let p = [e.pose.x, e.pose.y];
                    positions.push(row(kind::ROBOT, u32::from(s.id), p, Some(e.pose.theta)));
                }
            }
        }
        let min_d = self.counters.min_dist;
        rec.do_send(RecordTick {
            metrics: MetricsRow {
                tick: seq,
                t,
                l2_error_sq: out.l2_error_sq,
                ebar_pct: out.ebar_pct,
                kl: out.kl,
                min_robot_distance_m: min_d.is_finite().then_some(min_d),
            },
            positions,
            commands,
            timing,
        });
    }
}

impl Trial {
    /// Wall time since the previous tick fired, microseconds (0 for the first); the periods
    /// skipped before this one count as missed.
    fn tick_interval(&mut self, tick: &Tick) -> f64 {
        self.counters.missed_ticks += tick.skipped();
        let Some(prev) = self.last_fired.replace(tick.fired_at) else {
            return 0.0;
        };
        tick.fired_at.saturating_duration_since(prev).as_secs_f64() * 1e6
    }
}

impl Handler<Tick> for Trial {
    type Result = ();
    fn handle(&mut self, tick: Tick, ctx: &mut Context<Self>) {
        if self.state != Lifecycle::Running {
            self.clock.do_send(TickDone { seq: tick.seq });
            return;
        }
        let Some(tick) = self.api_hold(tick) else {
            return; // a paused trial holds its tick (the clock waits)
        };
        let Some(tick) = self.hold_for_unobserved(tick, ctx) else {
            return; // stop_and_pause: held until the unobserved robots are seen (observed.rs)
        };
        if self.in_flight.is_some() {
            self.counters.dropped_ticks += 1;
            return;
        }
        self.in_flight = Some(tick.seq);
        let interval_us = self.tick_interval(&tick);
        self.tick = tick.seq;
        self.t = tick.t;
        self.api_tick_boundary(tick.seq, tick.t); // operator API: live changes apply here
        let (seq, t, deadline, periods) = (tick.seq, tick.t, tick.deadline, tick.periods);
        let (period, skipped) = (tick.period, tick.skipped());
        let camera = self.camera.clone();
        let expect = if self.cfg.station.mode == ClockMode::Lockstep {
            self.expect.clone()
        } else {
            BTreeMap::new()
        };
        let realtime = self.cfg.station.mode == ClockMode::Realtime;
        // commands not written by then count as not written (the latency ends there)
        let write_wait =
            Duration::from_secs_f64(0.5 / self.cfg.station.tick_hz).min(Duration::from_millis(20));
        let observe = async move { camera.send(Observe { seq, t, expect }).await };
        let fut = observe
            .into_actor(self)
            .then(move |res, act, _| {
                let submitted = match res {
                    Ok(items) => {
                        // the estimator is pure and fast: run inline, no actor round trip
                        let est = act.estimator.update(t, &items);
                        act.plan_compute(seq, t, est);
                        act.apply_fault(); // tests only (faults::InjectFault)
                                           // numeric guard: no NaN reaches the controller
                        faults::check_input(&act.compute).map_err(TickError::from)
                    }
                    Err(_) => Err(TickError::Camera),
                };
                let ready = submitted.map(|()| {
                    act.controller
                        .submit(&act.compute, realtime.then_some(deadline));
                    act.controller.control(seq)
                });
                async move { Ok::<(), TickError>(ready?.await?) }.into_actor(act)
            })
            .then(move |res, act, _| {
                // numeric guard: a non-finite input fails the trial before any command is sent
                let planned = res.and_then(|()| {
                    // stopped, failed or interrupted while the controller computed: the robots
                    // have had their `stop`, no drive may follow it
                    if act.state != Lifecycle::Running {
                        return Err(TickError::Ended);
                    }
                    act.controller.take_control(&mut act.last);
                    faults::check_output(&act.last)?;
                    Ok(act.drive_robots(seq, periods))
                });
                let written = act.writes.clone().settled(seq);
                async move {
                    let (integrate, rows) = planned?;
                    let last_write = tokio::time::timeout(write_wait, written).await;
                    Ok::<_, TickError>((integrate, rows, last_write.ok().flatten()))
                }
                .into_actor(act)
            })
            .then(move |res, act, _| {
                // the critical path ends here: from the period's deadline to the last command
                // written to its socket (no robot driven: to the hand-off)
                let res = res.map(|(integrate, rows, last_write)| {
                    let end = last_write.unwrap_or_else(Instant::now);
                    let latency = end.saturating_duration_since(deadline).as_secs_f64() * 1e6;
                    act.latencies.push(latency);
                    (integrate, rows, latency)
                });
                let swarm = act.swarm.clone();
                let metrics = act.controller.metrics(seq);
                let ack_timeout = Duration::from_millis(act.cfg.station.ack_timeout_ms);
                let ack = act.pending_ack.take();
                async move {
                    let (integrate, rows, latency) = res?;
                    let positions = swarm.send(integrate).await.map_err(|_| TickError::Swarm)?;
                    let acked = match ack {
                        Some(rx) => tokio::time::timeout(ack_timeout, rx)
                            .await
                            .map(|r| r.is_ok())
                            .unwrap_or(false),
                        None => true,
                    };
                    let m = metrics.await?;
                    Ok::<_, TickError>((positions, rows, latency, acked, m))
                }
                .into_actor(act)
            })
            .map(move |res, act, ctx| {
                act.in_flight = None;
                act.ack_wait = None;
                let res = res.and_then(|(positions, rows, latency, acked, m)| {
                    act.last.l2_error_sq = m.l2_error_sq;
                    act.last.ebar_pct = m.ebar_pct;
                    act.last.kl = m.kl;
                    faults::check_output(&act.last)?;
                    Ok((positions, rows, latency, acked))
                });
                match res {
                    Ok((positions, rows, latency, acked)) => {
                        if !acked {
                            act.counters.ack_timeouts += 1;
                        }
                        act.positions = positions;
                        let out = &act.last;
                        act.run.extremes.update(out.ebar_pct, out.kl);
                        act.run.compute_us.push(out.compute_us);
                        act.metrics.tick(latency, out.compute_us); // /metrics
                        let timing = TimingRow {
                            tick: seq,
                            compute_us: out.compute_us,
                            latency_us: Some(latency),
                            interval_us: (seq > 0).then_some(interval_us),
                            skipped_periods: Some(skipped),
                        };
                        act.record(seq, t, rows, timing);
                        act.api_publish(seq, t, ctx); // operator API: the frame
                                                      // the trial ends when its time is up (skipped periods count)
                        if period + 1 >= act.max_ticks {
                            act.tick = seq + 1;
                            act.t = (period + 1) as f64 * act.cfg.sim.dt;
                            act.run.completed = true;
                            act.finish(Lifecycle::Stopped, ctx);
                        }
                        act.clock.do_send(TickDone { seq });
                    }
                    Err(TickError::Ended) => {}
                    Err(e) => act.fail(e.to_string(), ctx),
                }
            });
        ctx.spawn(fut);
    }
}
