//! One tick as named stages over one [`TickCtx`]: admit (live changes at the boundary) ->
//! observe (camera) -> compute (estimator, controller) -> drive (the pure stepper: tracking,
//! CBF safety QP, wheel saturation, leash; commands written to the robot links) -> settle
//! (latency, virtual swarm, acknowledgements, metrics) -> conclude (recorder, the operator
//! API's frame, the trial's end), each a method the tick handler chains.

use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::time::{Duration, Instant};

use actix::prelude::*;
use tokio::sync::oneshot;

use super::stepper::{RobotIn, RobotOut};
use super::{Lifecycle, Supervisor};
use crate::config::ClockMode;
use crate::continuum::external::RobotState;
use crate::recording::schema::{kind, CommandRow, MetricsRow, PositionRow, TimingRow};
use crate::recording::Event;
use crate::station::camera::{Detection, Observe};
use crate::station::clock::{Tick, TickDone};
use crate::station::controller::TickMetrics;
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

impl Supervisor {
    /// Part of compute: the roster from this tick's estimates, then the controller's density and
    /// sample positions, written in place (the density uses the active robots' measured
    /// positions).
    fn plan_compute(&mut self, seq: u64, t: f64, estimates: Vec<RobotEstimate>) {
        self.update_roster(seq, estimates);
        let c = &mut self.run.compute;
        c.seq = seq;
        c.t = t;
        c.density_positions.clear();
        c.density_positions
            .extend_from_slice(&self.run.positions[..2 * self.run.n_virtual]);
        for s in &self.slots {
            let r = s.ref_index;
            match s.estimate.filter(|_| s.active) {
                Some(e) => c
                    .density_positions
                    .extend_from_slice(&self.arena.to_core([e.pose.x, e.pose.y])),
                None => c
                    .density_positions
                    .extend_from_slice(&self.run.positions[2 * r..2 * r + 2]),
            }
        }
        c.sample_positions.clear();
        c.sample_positions.extend_from_slice(&self.run.positions);
        c.virtual_agents = self.run.n_virtual;
        // the robots as an external controller sees them (their poses in core units)
        self.load_robot_inputs(false);
        let c = &mut self.run.compute;
        c.robots.clear();
        for r in &self.robot_inputs {
            c.robots.push(RobotState {
                id: r.id,
                agent: r.ref_index,
                position: self.arena.to_core([r.pose.x, r.pose.y]),
                theta: r.pose.theta,
                active: r.active,
            });
        }
    }

    /// Every configured robot's pose and whether it is driven: a robot held by the operator,
    /// untracked, disconnected, stopped for an unobserved one, or stopped by the external
    /// controller's policy is inactive (stopped, avoided).
    fn load_robot_inputs(&mut self, policy_stop: bool) {
        self.robot_inputs.clear();
        let paused = self.pauses_for_unobserved(); // observed.rs: stop_and_pause for an unobserved robot
        for s in &self.slots {
            let est = s.estimate.filter(|e| s.active && e.pose.is_finite());
            self.robot_inputs.push(RobotIn {
                id: s.id,
                ref_index: s.ref_index,
                pose: est.map(|e| e.pose).unwrap_or(s.last_pose),
                active: est.is_some()
                    && self.links.contains_key(&s.id)
                    && !self.latches.held(s.id)
                    && !paused
                    && !policy_stop,
                previous_reference_m: s.reference_m,
            });
        }
    }

    /// Part of drive: robot commands from the pure stepper (every configured robot; the inactive
    /// ones are stopped and stay obstacles at their last pose) handed to the links with a
    /// write receipt each, then the swarm step's message with the robots for the shaping of
    /// the references.
    fn drive_robots(&mut self, seq: u64, periods: u64) -> (Integrate, Vec<CommandRow>) {
        self.load_robot_inputs(self.run.last.stop_robots);
        let step = self
            .stepper
            .step(&self.arena, seq, &self.robot_inputs, &self.run.positions);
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
                s.tracking_error_m = Some(e);
            }
            s.reference_m = step.reference_m[i];
        }
        for row in &step.rows {
            let r = self.robot_inputs.iter().find(|r| r.id == row.robot);
            let s = self.slots.iter_mut().find(|s| s.id == row.robot);
            if let (Some(r), Some(s)) = (r, s) {
                let p = [r.pose.x, r.pose.y];
                s.figures
                    .record(self.run.t, p, row.tracking_error_m, row.clamped == 1);
            }
        }
        let (st, safety_event) = (step.stats, step.safety_event.clone());
        let (references, rows) = (step.references.clone(), step.rows.clone());
        let c = &mut self.run.counters;
        c.safety_clamps += st.safety_clamps;
        c.safety_stops += st.safety_stops;
        c.outside += st.outside;
        c.min_dist = c.min_dist.min(st.min_dist);
        c.track_err_sum += st.track_err_sum;
        c.track_err_n += st.track_err_n;
        if let Some(detail) = safety_event {
            // QP fallback: robots stopped by the safety layer, logged with the tick
            self.run.counters.qp_fallback_ticks += 1;
            self.event(Event::SafetyStop(detail));
        }
        if !waiting.is_empty() {
            let (tx, rx) = oneshot::channel();
            self.run.ack_wait = Some((waiting, (seq + 1) as u32, tx));
            self.run.pending_ack = Some(rx);
        }
        (
            Integrate {
                seq,
                periods,
                control: self.run.last.control.clone(),
                references,
            },
            rows,
        )
    }

    /// Part of conclude: the tick's metrics, positions and commands to the recorder.
    fn record(&mut self, seq: u64, t: f64, commands: Vec<CommandRow>, timing: TimingRow) {
        let out = &self.run.last;
        let Some(rec) = &self.run.recorder else {
            return;
        };
        let mut positions = Vec::new();
        if seq.is_multiple_of(self.cfg.recording.positions_every as u64) {
            positions.reserve(self.run.positions.len() / 2 + self.slots.len());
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
                .run
                .positions
                .chunks_exact(2)
                .enumerate()
                .take(self.run.n_virtual)
            {
                let m = self.arena.to_m([p[0], p[1]]);
                positions.push(row(kind::AGENT, i as u32, m, None));
            }
            for s in &self.slots {
                let r = s.ref_index;
                let m = self
                    .arena
                    .to_m([self.run.positions[2 * r], self.run.positions[2 * r + 1]]);
                positions.push(row(kind::REFERENCE, u32::from(s.id), m, None));
                if let Some(e) = s.estimate {
                    let p = [e.pose.x, e.pose.y];
                    positions.push(row(kind::ROBOT, u32::from(s.id), p, Some(e.pose.theta)));
                }
            }
        }
        let min_d = self.run.counters.min_dist;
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

/// What every stage of one tick knows about it.
#[derive(Debug, Clone, Copy)]
struct TickCtx {
    seq: u64,
    t: f64,
    period: u64,
    periods: u64,
    deadline: Instant,
    /// Wall time since the previous tick fired, us (0 for the first).
    interval_us: f64,
    realtime: bool,
    /// Commands not written by then count as not written (the latency ends there).
    write_wait: Duration,
}

/// The drive stage's result: the swarm's step, the command rows, when the last command was
/// written (`None`: not within the write wait, or no robot driven).
type Driven = (Integrate, Vec<CommandRow>, Option<Instant>);

/// The settle stage's result: the swarm's new positions, the command rows, the tick's
/// latency (us), whether every lockstep acknowledgement came, the field metrics.
type Settled = (Vec<f64>, Vec<CommandRow>, f64, bool, TickMetrics);

impl Supervisor {
    /// Admits a tick: `None` when it is not run now (no running trial: answered at once; a
    /// paused trial parks it; one in flight: dropped and counted). Otherwise it is in flight,
    /// its live changes are applied at this boundary, and its context is returned.
    fn admit(&mut self, tick: Tick, ctx: &mut Context<Self>) -> Option<TickCtx> {
        if self.run.state != Lifecycle::Running {
            self.clock.do_send(TickDone { seq: tick.seq });
            return None;
        }
        // a paused trial parks its tick (the clock waits)
        let tick = self.park_if_paused(tick)?;
        // stop_and_pause: parked until the unobserved robots are seen (observed.rs)
        let tick = self.park_for_unobserved(tick, ctx)?;
        if self.run.in_flight.is_some() {
            self.run.counters.dropped_ticks += 1;
            return None;
        }
        self.run.in_flight = Some(tick.seq);
        self.run.stages = super::run::StageMarks {
            fired: Some(tick.fired_at),
            ..Default::default()
        };
        self.run.counters.missed_ticks += tick.skipped();
        let interval_us = match self.run.last_fired.replace(tick.fired_at) {
            Some(prev) => tick.fired_at.saturating_duration_since(prev).as_secs_f64() * 1e6,
            None => 0.0,
        };
        self.run.tick = tick.seq;
        self.run.t = tick.t;
        self.api_tick_boundary(tick.seq, tick.t); // operator API: live changes apply here
        let tick_hz = self.cfg.station.tick_hz;
        Some(TickCtx {
            seq: tick.seq,
            t: tick.t,
            period: tick.period,
            periods: tick.periods,
            deadline: tick.deadline,
            interval_us,
            realtime: self.cfg.station.mode == ClockMode::Realtime,
            write_wait: Duration::from_secs_f64(0.5 / tick_hz).min(Duration::from_millis(20)),
        })
    }

    /// Stage 1, observe: the camera's detections of this tick (lockstep: after the robots
    /// applied their last acknowledged commands).
    fn observe(&self, c: TickCtx) -> impl Future<Output = Result<Vec<Detection>, TickError>> {
        let expect = if self.cfg.station.mode == ClockMode::Lockstep {
            self.run.expect.clone()
        } else {
            BTreeMap::new()
        };
        let camera = self.camera.clone();
        let (seq, t) = (c.seq, c.t);
        async move {
            camera
                .send(Observe { seq, t, expect })
                .await
                .map_err(|_| TickError::Camera)
        }
    }

    /// Stage 2, compute: the estimator (pure, inline), the controller's inputs checked and
    /// handed to its thread; resolves when the controller published this tick's inputs.
    fn compute(
        &mut self,
        c: TickCtx,
        seen: Result<Vec<Detection>, TickError>,
    ) -> impl Future<Output = Result<(), TickError>> {
        self.run.stages.observed = Some(Instant::now());
        let submitted = seen.and_then(|items| {
            let est = self.estimator.update(c.t, &items);
            self.plan_compute(c.seq, c.t, est);
            #[cfg(feature = "fault-injection")]
            self.apply_fault(); // tests only (faults::InjectFault)
                                // numeric guard: no NaN reaches the controller
            faults::check_input(&self.run.compute).map_err(TickError::from)
        });
        let ready = submitted.map(|()| {
            let ctl = &self.run.controller;
            ctl.submit(&self.run.compute, c.realtime.then_some(c.deadline));
            ctl.control(c.seq)
        });
        async move { Ok(ready?.await?) }
    }

    /// Stage 3, drive: the controller's inputs checked, the pure stepper's commands written to
    /// the robots' links; resolves when the last command is written (or the write wait ends).
    fn drive(
        &mut self,
        c: TickCtx,
        computed: Result<(), TickError>,
    ) -> impl Future<Output = Result<Driven, TickError>> {
        self.run.stages.computed = Some(Instant::now());
        // numeric guard: a non-finite input fails the trial before any command is sent
        let planned = computed.and_then(|()| {
            // stopped, failed or interrupted while the controller computed: the robots have
            // had their `stop`, no drive may follow it
            if self.run.state != Lifecycle::Running {
                return Err(TickError::Ended);
            }
            self.run.controller.take_control(&mut self.run.last);
            faults::check_output(&self.run.last)?;
            let driven = self.drive_robots(c.seq, c.periods);
            self.run.stages.queued = Some(Instant::now());
            Ok(driven)
        });
        let written = self.writes.clone().settled(c.seq);
        let wait = c.write_wait;
        async move {
            let (integrate, rows) = planned?;
            let last_write = tokio::time::timeout(wait, written).await;
            Ok((integrate, rows, last_write.ok().flatten()))
        }
    }

    /// Stage 4, settle: the critical path's latency (the period's deadline to the last
    /// command written; no robot driven: to the hand-off), then the virtual swarm's step,
    /// the lockstep acknowledgements and the controller's field metrics.
    fn settle(
        &mut self,
        c: TickCtx,
        driven: Result<Driven, TickError>,
    ) -> impl Future<Output = Result<Settled, TickError>> {
        let driven = driven.map(|(integrate, rows, last_write)| {
            let end = last_write.unwrap_or_else(Instant::now);
            let latency = end.saturating_duration_since(c.deadline).as_secs_f64() * 1e6;
            self.run.latencies.push(latency);
            self.trace_stages(c, latency);
            (integrate, rows, latency)
        });
        let swarm = self.run.swarm.clone();
        let metrics = self.run.controller.metrics(c.seq);
        let ack_timeout = Duration::from_millis(self.cfg.station.ack_timeout_ms);
        let ack = self.run.pending_ack.take();
        let time = self.time.clone();
        async move {
            let (integrate, rows, latency) = driven?;
            let positions = swarm.send(integrate).await.map_err(|_| TickError::Swarm)?;
            let acked = match ack {
                Some(rx) => time.timeout(ack_timeout, rx).await.is_ok_and(|r| r.is_ok()),
                None => true,
            };
            let m = metrics.await?;
            Ok((positions, rows, latency, acked, m))
        }
    }

    /// Stage 5, conclude: the metrics checked, the tick recorded and published, the trial
    /// completed when its time is up, the clock told the tick is done.
    fn conclude(
        &mut self,
        c: TickCtx,
        settled: Result<Settled, TickError>,
        ctx: &mut Context<Self>,
    ) {
        self.run.in_flight = None;
        self.run.ack_wait = None;
        let settled = settled.and_then(|(positions, rows, latency, acked, m)| {
            let last = &mut self.run.last;
            (last.l2_error_sq, last.ebar_pct, last.kl) = (m.l2_error_sq, m.ebar_pct, m.kl);
            faults::check_output(last)?;
            Ok((positions, rows, latency, acked))
        });
        let (positions, rows, latency, acked) = match settled {
            Ok(s) => s,
            Err(TickError::Ended) => return,
            Err(e) => return self.fail(e.to_string(), ctx),
        };
        let run = &mut self.run;
        run.counters.ack_timeouts += u64::from(!acked);
        run.positions = positions;
        run.figures.extremes.update(run.last.ebar_pct, run.last.kl);
        run.figures.compute_us.push(run.last.compute_us);
        self.metrics.tick(latency, run.last.compute_us); // /metrics
        let timing = TimingRow {
            tick: c.seq,
            compute_us: run.last.compute_us,
            latency_us: Some(latency),
            interval_us: (c.seq > 0).then_some(c.interval_us),
            skipped_periods: Some(c.periods.saturating_sub(1)),
        };
        self.record(c.seq, c.t, rows, timing);
        self.api_publish(c.seq, c.t, ctx); // operator API: the frame
                                           // the trial ends when its time is up (skipped periods count)
        if c.period + 1 >= self.run.max_ticks {
            self.run.tick = c.seq + 1;
            self.run.t = (c.period + 1) as f64 * self.cfg.sim.dt;
            self.finish(Lifecycle::Completed, ctx);
        }
        self.clock.do_send(TickDone { seq: c.seq });
    }
}

impl Supervisor {
    /// The tick's stages as offsets from its deadline, us (`swarmlab::latency`, trace level).
    fn trace_stages(&self, c: TickCtx, latency_us: f64) {
        if !tracing::enabled!(target: "swarmlab::latency", tracing::Level::TRACE) {
            return;
        }
        let us = |at: Option<Instant>| {
            at.map(|a| a.saturating_duration_since(c.deadline).as_secs_f64() * 1e6)
        };
        let s = self.run.stages;
        tracing::trace!(
            target: "swarmlab::latency",
            tick = c.seq,
            fired_us = us(s.fired),
            observed_us = us(s.observed),
            computed_us = us(s.computed),
            queued_us = us(s.queued),
            written_us = latency_us,
            compute_us = self.run.last.compute_us,
            "tick stages"
        );
    }
}

impl Handler<Tick> for Supervisor {
    type Result = ();
    /// One tick as its named stages: observe -> compute -> drive -> settle -> conclude.
    fn handle(&mut self, tick: Tick, ctx: &mut Context<Self>) {
        let Some(c) = self.admit(tick, ctx) else {
            return;
        };
        let fut = self
            .observe(c)
            .into_actor(self)
            .then(move |seen, act, _| act.compute(c, seen).into_actor(act))
            .then(move |computed, act, _| act.drive(c, computed).into_actor(act))
            .then(move |driven, act, _| act.settle(c, driven).into_actor(act))
            .map(move |settled, act, ctx| act.conclude(c, settled, ctx));
        ctx.spawn(fut);
    }
}
