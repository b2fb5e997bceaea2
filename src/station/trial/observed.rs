//! Whether the camera observes each configured robot, and what the trial does with a robot
//! that is connected but not observed: a robot whose link is up while no frame shows it (a
//! `robot-sim` that publishes no pose, a marker the camera cannot see) is commanded but not
//! steered, so it is reported and handled like a camera stall of its own.
//!
//! A robot is *observed* while a frame detected it within `camera.stall_timeout_ms` of trial
//! time (`observed` in the status, `GET robots` and each stream frame). A connected robot not
//! detected for that long (since its last detection, its connection or the trial's start) is
//! *unobserved*: a `robot_unobserved` event (`robot_observed` when a frame shows it again),
//! `swarmlab_robot_unobserved_total`, and `camera.stall_policy` applies to it —
//! `continue_virtual` takes it out of the swarm (stopped, its reference goes on as a virtual
//! agent) until it is seen, `stop_and_pause` stops every robot (not driven, as robots an
//! operator holds, and not lost) and parks the trial's tick while the camera is asked again
//! each period, until every unobserved robot is seen or has disconnected. While the camera itself is stalled its own policy applies instead. Times are
//! trial time, so lockstep recordings stay deterministic.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use actix::prelude::*;

use super::{Lifecycle, Supervisor};
use crate::config::{Config, StallPolicy};
use crate::recording::Event;
use crate::station::camera::Observe;
use crate::station::clock::{Tick, TickDone};
use crate::station::estimator::{RobotEstimate, TrackStatus};

/// Slack of the trial-time comparisons (ticks are sums of floating-point periods).
const EPS_S: f64 = 1e-9;

/// One robot's sightings.
#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    /// Trial time (s) of the last frame that detected it.
    last_s: Option<f64>,
    /// Unseen since then at the latest (the trial's start, or its connection).
    since_s: f64,
    /// It connected since the last frame: its timeout restarts at the next one.
    connected: bool,
    /// Unobserved since this trial time (a `robot_unobserved` was reported, no sighting since).
    unobserved_s: Option<f64>,
}

/// What changed for one robot in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Sighting {
    /// Connected and not detected for `unseen_s`, at least the timeout.
    Unobserved { id: u16, unseen_s: f64 },
    /// Detected again after `unobserved_s` unobserved.
    Observed { id: u16, unobserved_s: f64 },
}

/// The configured robots' sightings over one trial (pure).
#[derive(Debug, Clone, Default)]
pub(super) struct Sightings {
    timeout_s: f64,
    now_s: f64,
    robots: BTreeMap<u16, Seen>,
}

impl Sightings {
    pub(super) fn new(timeout_ms: u64, ids: &[u16]) -> Self {
        Self {
            timeout_s: timeout_ms as f64 / 1000.0,
            now_s: 0.0,
            robots: ids.iter().map(|id| (*id, Seen::default())).collect(),
        }
    }

    /// Robot `id` connected: if it is not seen, its timeout runs from the next frame.
    pub(super) fn connected(&mut self, id: u16) {
        if let Some(s) = self.robots.get_mut(&id) {
            s.connected = true;
        }
    }

    /// A frame at trial time `now_s` that detected the robots of `seen`; `linked` tells which
    /// robots are connected. While `camera_stalled` no robot becomes unobserved (the camera's
    /// own stall policy applies) and the timeouts restart.
    pub(super) fn frame(
        &mut self,
        now_s: f64,
        seen: impl Fn(u16) -> bool,
        linked: impl Fn(u16) -> bool,
        camera_stalled: bool,
    ) -> Vec<Sighting> {
        self.now_s = now_s;
        let mut changes = Vec::new();
        for (id, s) in &mut self.robots {
            if std::mem::take(&mut s.connected) || camera_stalled {
                s.since_s = now_s;
            }
            if seen(*id) {
                s.last_s = Some(now_s);
                if let Some(t0) = s.unobserved_s.take() {
                    let unobserved_s = now_s - t0;
                    changes.push(Sighting::Observed {
                        id: *id,
                        unobserved_s,
                    });
                }
                continue;
            }
            if !linked(*id) {
                s.unobserved_s = None; // its disconnect is reported on its own
                continue;
            }
            let from = s.last_s.map_or(s.since_s, |l| l.max(s.since_s));
            if s.unobserved_s.is_none() && now_s - from >= self.timeout_s - EPS_S {
                s.unobserved_s = Some(now_s);
                let unseen_s = now_s - from;
                changes.push(Sighting::Unobserved { id: *id, unseen_s });
            }
        }
        changes
    }

    /// Robot `id` was detected within the timeout of the last frame.
    pub(super) fn observed(&self, id: u16) -> bool {
        self.robots
            .get(&id)
            .and_then(|s| s.last_s)
            .is_some_and(|l| self.now_s - l <= self.timeout_s + EPS_S)
    }

    /// Robot `id` is unobserved (the stall policy applies to it).
    pub(super) fn unobserved(&self, id: u16) -> bool {
        self.robots
            .get(&id)
            .is_some_and(|s| s.unobserved_s.is_some())
    }

    /// The unobserved robots.
    fn unobserved_ids(&self) -> impl Iterator<Item = u16> + '_ {
        self.robots
            .iter()
            .filter(|(_, s)| s.unobserved_s.is_some())
            .map(|(id, _)| *id)
    }
}

/// The trial's part: the sightings, and the tick parked for unobserved robots.
#[derive(Debug, Default)]
pub(in crate::station) struct Watch {
    sightings: Sightings,
    policy: StallPolicy,
    /// `stop_and_pause`: the tick parked until the unobserved robots are seen or gone.
    parked: Option<Tick>,
}

impl Watch {
    /// A trial's watch of the configured robots of `cfg`.
    pub(in crate::station) fn new(cfg: &Config) -> Self {
        Self {
            sightings: Sightings::new(cfg.camera.stall_timeout_ms, &cfg.robots.ids),
            policy: cfg.camera.stall_policy,
            parked: None,
        }
    }

    /// Robot `id` is observed (for the status and the frames).
    pub(in crate::station) fn observed(&self, id: u16) -> bool {
        self.sightings.observed(id)
    }

    /// Robot `id` connected.
    pub(in crate::station) fn connected(&mut self, id: u16) {
        self.sightings.connected(id);
    }
}

impl Supervisor {
    /// The trial's clock in seconds.
    fn trial_s(&self) -> f64 {
        self.run.t * self.time_unit_s
    }

    /// `stop_and_pause` with a connected robot unobserved: the trial pauses (drive hook: no
    /// robot is driven, as for robots an operator holds; tick hook: the tick is parked).
    pub(super) fn pauses_for_unobserved(&self) -> bool {
        self.run.observed.policy == StallPolicy::StopAndPause
            && self
                .run
                .observed
                .sightings
                .unobserved_ids()
                .any(|id| self.links.contains_key(&id))
    }

    /// Roster hook: `continue_virtual` takes an unobserved robot out of the swarm (stopped,
    /// its reference virtual) until it is seen.
    pub(super) fn unobserved_excluded(&self, id: u16) -> bool {
        self.run.observed.policy == StallPolicy::ContinueVirtual
            && self.run.observed.sightings.unobserved(id)
    }

    /// Roster hook, before the roster: this frame's sightings, their events and the policy.
    pub(super) fn observe_robots(&mut self, estimates: &BTreeMap<u16, RobotEstimate>) {
        let now = self.trial_s();
        let tracked = |id: u16| {
            estimates
                .get(&id)
                .is_some_and(|e| e.status == TrackStatus::Tracked)
        };
        let changes = self.run.observed.sightings.frame(
            now,
            tracked,
            |id| self.links.contains_key(&id),
            self.camera_stalled,
        );
        self.report(&changes);
    }

    /// The events, logs and metrics of `changes`; stops the robots the policy stops.
    fn report(&mut self, changes: &[Sighting]) {
        for c in changes {
            match *c {
                Sighting::Unobserved { id, unseen_s } => {
                    let stopped: Vec<u16> = match self.run.observed.policy {
                        StallPolicy::StopAndPause => self.links.keys().copied().collect(),
                        StallPolicy::ContinueVirtual => vec![id],
                    };
                    for r in &stopped {
                        if let Some(l) = self.links.get(r) {
                            l.addr.stop();
                        }
                    }
                    self.metrics.robots_unobserved.inc();
                    tracing::warn!(
                        robot = id,
                        tick = self.run.tick,
                        policy = ?self.run.observed.policy,
                        "robot connected but not observed by the camera"
                    );
                    self.event(Event::RobotUnobserved {
                        robot: id,
                        unseen_ms: (unseen_s * 1e4).round() / 10.0,
                        timeout_ms: self.cfg.camera.stall_timeout_ms,
                        policy: self.run.observed.policy,
                        robots_stopped: stopped,
                    });
                }
                Sighting::Observed { id, unobserved_s } => {
                    tracing::info!(robot = id, tick = self.run.tick, "robot observed again");
                    let ms = (unobserved_s * 1e4).round() / 10.0;
                    self.event(Event::RobotObserved {
                        robot: id,
                        unobserved_ms: ms,
                    });
                }
            }
        }
    }

    /// Tick hook: under `stop_and_pause` a connected unobserved robot parks the tick (the
    /// clock waits) while the camera is asked again every period.
    pub(super) fn park_for_unobserved(
        &mut self,
        tick: Tick,
        ctx: &mut Context<Self>,
    ) -> Option<Tick> {
        if self.run.in_flight.is_some() || !self.pauses_for_unobserved() {
            return Some(tick);
        }
        if self.run.observed.parked.replace(tick).is_none() {
            self.poll_unobserved(ctx);
        }
        None
    }

    /// One look of the camera for the parked tick, one period from now.
    fn poll_unobserved(&mut self, ctx: &mut Context<Self>) {
        let period = Duration::from_secs_f64(1.0 / self.cfg.station.tick_hz);
        ctx.run_later(period, |act, ctx| {
            let Some((seq, t)) = act.run.observed.parked.as_ref().map(|h| (h.seq, h.t)) else {
                return;
            };
            if act.run.state != Lifecycle::Running {
                if let Some(h) = act.run.observed.parked.take() {
                    act.clock.do_send(TickDone { seq: h.seq });
                }
                return;
            }
            let expect = BTreeMap::new();
            let look = act.camera.send(Observe { seq, t, expect });
            ctx.spawn(look.into_actor(act).map(|res, act, ctx| {
                let seen: BTreeSet<u16> = res
                    .map(|d| d.iter().map(|d| d.robot_id).collect())
                    .unwrap_or_default();
                act.unobserved_looked(&seen, ctx);
            }));
        });
    }

    /// The parked tick's camera look saw `seen`: releases the tick once no connected robot is
    /// unobserved, else looks again.
    fn unobserved_looked(&mut self, seen: &BTreeSet<u16>, ctx: &mut Context<Self>) {
        let now = self.trial_s();
        let unobserved: Vec<u16> = self.run.observed.sightings.unobserved_ids().collect();
        let changes = self.run.observed.sightings.frame(
            now,
            |id| unobserved.contains(&id) && seen.contains(&id),
            |id| self.links.contains_key(&id),
            self.camera_stalled,
        );
        self.report(&changes);
        if self.pauses_for_unobserved() {
            self.poll_unobserved(ctx);
        } else if let Some(tick) = self.run.observed.parked.take() {
            ctx.notify(tick); // the parked tick runs now
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.05;

    #[test]
    fn a_connected_robot_unseen_for_the_timeout_is_unobserved_until_seen() {
        let mut s = Sightings::new(250, &[1, 2]);
        let mut changes = Vec::new();
        // robot 1 seen at every frame, robot 2 connected and never seen
        for k in 0..=5 {
            changes.extend(s.frame(k as f64 * DT, |id| id == 1, |_| true, false));
            assert!(s.observed(1));
            assert!(!s.observed(2));
        }
        assert_eq!(changes.len(), 1, "{changes:?}");
        let Sighting::Unobserved { id: 2, unseen_s } = changes[0] else {
            panic!("{changes:?}")
        };
        assert!((unseen_s - 0.25).abs() < 1e-9);
        assert!(s.unobserved(2) && !s.unobserved(1));
        // once: not reported again
        assert!(s.frame(0.3, |id| id == 1, |_| true, false).is_empty());
        let back = s.frame(0.35, |_| true, |_| true, false);
        let [Sighting::Observed {
            id: 2,
            unobserved_s,
        }] = back[..]
        else {
            panic!("{back:?}")
        };
        assert!((unobserved_s - 0.1).abs() < 1e-9);
        assert!(s.observed(2) && !s.unobserved(2));
    }

    #[test]
    fn not_before_the_timeout_and_not_while_disconnected_or_the_camera_stalls() {
        let mut s = Sightings::new(250, &[1]);
        assert!(s.frame(0.0, |_| true, |_| true, false).is_empty());
        for k in 1..=4 {
            assert!(s
                .frame(k as f64 * DT, |_| false, |_| true, false)
                .is_empty());
        }
        // 0.2 s unseen: observed still (seen within the timeout), not yet unobserved
        assert!(s.observed(1));
        // disconnected: never unobserved
        assert!(s.frame(0.5, |_| false, |_| false, false).is_empty());
        // reconnected: the timeout runs from the connection
        s.connected(1);
        assert!(s.frame(0.6, |_| false, |_| true, false).is_empty());
        assert!(s.frame(0.8, |_| false, |_| true, false).is_empty());
        // a camera stall restarts it
        assert!(s.frame(0.85, |_| false, |_| true, true).is_empty());
        assert!(s.frame(1.05, |_| false, |_| true, false).is_empty());
        assert_eq!(s.frame(1.1, |_| false, |_| true, false).len(), 1);
        assert!(!s.observed(1) && s.unobserved(1));
        // it disconnects while unobserved: the state ends without an event
        assert!(s.frame(1.15, |_| false, |_| false, false).is_empty());
        assert!(!s.unobserved(1));
    }
}
