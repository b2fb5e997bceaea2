//! Robot bookkeeping of the trial: the roster of configured robots (slots), their links, and
//! the handover of a robot's reference between robot and virtual agent when it is lost or
//! disconnected and comes back (with the events the trial records).

use std::collections::BTreeMap;

use actix::prelude::*;
use swarmlab_protocol::{Hello, RejectReason};

use super::figures::FigureTally;
use super::{Lifecycle, Supervisor};
use crate::recording::Event;
use crate::robotics::Pose;
use crate::station::estimator::{RobotEstimate, TrackStatus};
use crate::station::link::{
    LinkAddr, LinkRejected, LinkRxError, RobotConnected, RobotDisconnected, RobotTelemetry,
};
use crate::station::recorder::RecordTelemetry;

/// One live robot connection.
#[derive(Debug)]
pub(in crate::station) struct LinkEntry {
    pub(in crate::station) conn_id: u64,
    pub(in crate::station) addr: LinkAddr,
    pub(in crate::station) hello: Hello,
    pub(in crate::station) rtt_us: Option<f64>,
    pub(in crate::station) telemetry: u64,
    pub(in crate::station) last_ack: u32,
}

/// One configured robot (sorted by id; slot `i` is robot `i` of the robot controller).
#[derive(Debug, Clone)]
pub(in crate::station) struct RobotSlot {
    pub(in crate::station) id: u16,
    /// Index of its reference point among the swarm's agents.
    pub(in crate::station) ref_index: usize,
    pub(in crate::station) estimate: Option<RobotEstimate>,
    /// Distance from point B to the reference at its last tracked tick (`None` until then).
    pub(in crate::station) tracking_error_m: Option<f64>,
    /// Robot is part of the swarm (connected and tracked); false: its reference is virtual
    /// and the robot is stopped, kept as an obstacle at `last_pose`.
    pub(in crate::station) active: bool,
    pub(in crate::station) connects: u32,
    /// Times it left the swarm (`robot_lost` events).
    pub(in crate::station) losses: u32,
    /// Last pose the estimator reported (the configured initial pose before that).
    pub(in crate::station) last_pose: Pose,
    /// Its reference (m) at its last tick when it was driven that tick (the stepper's
    /// reference velocity); `None` otherwise.
    pub(in crate::station) reference_m: Option<[f64; 2]>,
    /// Its settling, tracking and clamp figures in this trial.
    pub(in crate::station) figures: FigureTally,
}

impl RobotSlot {
    /// Robot `id`, not yet seen, its last pose its configured initial pose.
    pub(in crate::station) fn new(id: u16, initial: Pose) -> Self {
        RobotSlot {
            id,
            ref_index: 0,
            estimate: None,
            tracking_error_m: None,
            active: false,
            connects: 0,
            losses: 0,
            last_pose: initial,
            reference_m: None,
            figures: FigureTally::new(1.0),
        }
    }
}

impl Supervisor {
    /// Takes this tick's estimates: marks each robot active (connected and tracked) or not,
    /// records the handover events (`robot_lost`: its reference continues as a virtual agent;
    /// `robot_found`: the robot takes its reference back, the leash pulls it to the robot).
    pub(in crate::station) fn update_roster(&mut self, seq: u64, estimates: Vec<RobotEstimate>) {
        let by_id: BTreeMap<u16, RobotEstimate> =
            estimates.into_iter().map(|e| (e.robot_id, e)).collect();
        self.observe_robots(&by_id); // observed.rs: connected but unobserved robots
        for i in 0..self.slots.len() {
            let id = self.slots[i].id;
            let est = by_id.get(&id).copied();
            let was = self.slots[i].active;
            let connected = self.links.contains_key(&id);
            // a continue-virtual camera stall takes the robots out of the swarm
            let active = connected
                && !self.camera_excludes_robots()
                && !self.unobserved_excluded(id)
                && est.is_some_and(|e| e.status != TrackStatus::Lost);
            let slot = &mut self.slots[i];
            slot.estimate = est;
            slot.active = active;
            if let Some(e) = est.filter(|e| e.pose.is_finite()) {
                slot.last_pose = e.pose;
            }
            if was != active && self.run.state == Lifecycle::Running && seq > 0 {
                slot.losses += u32::from(!active);
                if active {
                    tracing::info!(robot = id, tick = seq, "robot back in the swarm");
                } else {
                    self.metrics.robots_lost.inc();
                    tracing::warn!(
                        robot = id,
                        tick = seq,
                        connected,
                        "robot lost: its reference goes on as a virtual agent"
                    );
                }
                let robot = id;
                self.event(if active {
                    Event::RobotFound { robot, connected }
                } else {
                    Event::RobotLost { robot, connected }
                });
            }
        }
    }
}

impl Handler<RobotConnected> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: RobotConnected, _: &mut Context<Self>) {
        if let Some(old) = self.links.remove(&m.robot_id) {
            old.addr.replaced();
            self.run.counters.replaced += 1;
            self.metrics.robot_replaced.inc();
            tracing::warn!(
                robot = m.robot_id,
                conn = m.conn_id,
                old_conn = old.conn_id,
                "robot reconnected: the new connection replaces the old one"
            );
            self.event(Event::RobotReplaced {
                robot: m.robot_id,
                old: old.conn_id,
                new: m.conn_id,
            });
        }
        if let Some(s) = self.slots.iter_mut().find(|s| s.id == m.robot_id) {
            s.connects += 1;
        }
        self.run.observed.connected(m.robot_id);
        self.metrics.robot_connects.inc();
        tracing::info!(
            robot = m.robot_id,
            conn = m.conn_id,
            firmware = m.hello.firmware.as_str(),
            "robot connected"
        );
        self.event(Event::RobotConnected {
            robot: m.robot_id,
            conn: m.conn_id,
            firmware: m.hello.firmware.as_str().into(),
        });
        let d = self.stepper.config().tracking.drive;
        let h = &m.hello;
        let differs = |a: f32, b: f64| (f64::from(a) - b).abs() > 1e-3 * b.abs().max(1e-9);
        if differs(h.wheel_radius_m, d.wheel_radius)
            || differs(h.axle_length_m, d.axle_length)
            || f64::from(h.max_wheel_speed_rad_s) < d.max_wheel_speed
        {
            // Commands use the configured geometry ([robots]); a robot reporting another one
            // (or a lower wheel limit) is driven anyway, and the mismatch is logged.
            self.event(Event::RobotGeometryMismatch {
                robot: m.robot_id,
                wheel_radius_m: h.wheel_radius_m,
                axle_length_m: h.axle_length_m,
                max_wheel_speed_rad_s: h.max_wheel_speed_rad_s,
            });
        }
        self.links.insert(
            m.robot_id,
            LinkEntry {
                conn_id: m.conn_id,
                addr: m.link,
                hello: m.hello,
                rtt_us: None,
                telemetry: 0,
                last_ack: 0,
            },
        );
    }
}

impl Handler<RobotDisconnected> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: RobotDisconnected, _: &mut Context<Self>) {
        if self
            .links
            .get(&m.robot_id)
            .is_some_and(|l| l.conn_id == m.conn_id)
        {
            self.links.remove(&m.robot_id);
            self.run.expect.remove(&m.robot_id);
            self.metrics.robot_disconnects.inc();
            tracing::warn!(robot = m.robot_id, conn = m.conn_id, reason = %m.reason, "robot disconnected");
            if let Some((set, _, _)) = self.run.ack_wait.as_mut() {
                set.remove(&m.robot_id);
                if set.is_empty() {
                    if let Some((_, _, tx)) = self.run.ack_wait.take() {
                        let _ = tx.send(());
                    }
                }
            }
            self.event(Event::RobotDisconnected {
                robot: m.robot_id,
                conn: m.conn_id,
                reason: m.reason,
            });
        }
    }
}

impl Handler<RobotTelemetry> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: RobotTelemetry, _: &mut Context<Self>) {
        let Some(l) = self
            .links
            .get_mut(&m.robot_id)
            .filter(|l| l.conn_id == m.conn_id)
        else {
            return;
        };
        l.telemetry += 1;
        l.last_ack = m.telemetry.ack_seq;
        l.rtt_us = m.rtt_us;
        // for the operator API
        self.battery
            .insert(m.robot_id, f64::from(m.telemetry.battery_v));
        if let Some(r) = &self.run.recorder {
            r.do_send(RecordTelemetry {
                tick: self.run.tick,
                robot_id: m.robot_id,
                telemetry: m.telemetry,
                rtt_us: m.rtt_us,
            });
        }
        let done = match self.run.ack_wait.as_mut() {
            Some((set, seq, _)) if m.telemetry.ack_seq >= *seq && set.contains(&m.robot_id) => {
                set.remove(&m.robot_id);
                self.run.expect.insert(m.robot_id, *seq);
                set.is_empty()
            }
            _ => false,
        };
        if done {
            if let Some((_, _, tx)) = self.run.ack_wait.take() {
                let _ = tx.send(());
            }
        }
    }
}

impl Handler<LinkRejected> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: LinkRejected, _: &mut Context<Self>) {
        match m.reason {
            RejectReason::UnknownRobot => self.run.counters.rejected_unknown += 1,
            _ => self.run.counters.rejected_other += 1,
        }
        // counted (and logged, rate-limited) by the link
        self.event(Event::RobotRejected {
            robot: m.robot_id,
            reason: format!("{:?}", m.reason),
        });
    }
}

impl Handler<LinkRxError> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: LinkRxError, _: &mut Context<Self>) {
        // swarmlab_protocol_bad_lines_total is counted once, by the link that read the line
        self.run.counters.rx_errors += 1;
        if self.run.counters.rx_errors <= 20 {
            tracing::warn!(robot = ?m.robot_id, error = %m.error, "protocol error: line rejected");
        } else {
            tracing::debug!(robot = ?m.robot_id, error = %m.error, "protocol error: line rejected");
        }
        if self.run.counters.rx_errors <= 20 {
            self.event(Event::RxError {
                robot: m.robot_id,
                error: m.error,
            });
        }
    }
}
