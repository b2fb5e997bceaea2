//! The pure tick stepper: from the tick's robot states and the swarm's reference points, the
//! robots' references, the safety-filtered commands (tracking, CBF QP, wheel saturation,
//! leash), what the swarm's step needs to shape the references (`robotics::references`) and
//! the rows to record. No actors, no clock, no I/O: the trial feeds it and sends what it
//! yields; tests drive it directly.
//!
//! A reference's velocity (the tracking law's feed-forward) is how far it moved since the
//! robot's previous driven tick over one period, capped at the references' speed: a reference
//! held at rest by the shaping gives a robot at rest, where the field's velocity at it would
//! keep pushing the robot into its neighbour's barrier.

use nalgebra::Vector2;
use swarmlab_protocol::Drive;

use super::super::swarm::ReferenceRobot;
use crate::recording::events::{SafetyStop, StopWhy, StoppedRobot};
use crate::recording::schema::CommandRow;
use crate::robotics::{
    point_b, FilterOutcome, Pose, ReferenceShape, RobotCommand, RobotController, RobotReference,
    StopReason,
};
use crate::units::ArenaMap;

/// A command counts as clamped by the safety layer when the QP moved it by more than this
/// (1 um/s). The active-set solver returns a feasible nominal exactly and moves others by at
/// least the violation, so only round-off lies below it.
const CLAMP_REPORT_M_S: f64 = 1e-6;

/// One configured robot at this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotIn {
    pub id: u16,
    /// Index of its reference point among the swarm's agents.
    pub ref_index: usize,
    /// Its measured pose (or the last known one, when not tracked).
    pub pose: Pose,
    /// In the swarm: tracked, connected and not held by the operator; the others are stopped
    /// and stay obstacles at `pose`.
    pub active: bool,
    /// Its reference (m) at its previous tick, when it was driven then.
    pub previous_reference_m: Option<[f64; 2]>,
}

/// What to do with one robot this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobotOut {
    Drive(Drive),
    Stop,
}

/// Safety and tracking figures of one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    pub safety_clamps: u64,
    pub safety_stops: u64,
    /// The QP fell back (or the inputs were unusable) and robots were stopped.
    pub qp_fallback: bool,
    /// Robots in the swarm outside the arena (measured).
    pub outside: u64,
    /// Closest pair of robots in the swarm this tick (infinity: fewer than two).
    pub min_dist: f64,
    pub track_err_sum: f64,
    pub track_err_n: u64,
}

/// What one tick yields.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepOut {
    /// One per robot, in the order given.
    pub robots: Vec<RobotOut>,
    /// Tracking error per robot (`None` for the stopped ones).
    pub tracking_error_m: Vec<Option<f64>>,
    /// Rows for `commands.csv`, one per driven robot.
    pub rows: Vec<CommandRow>,
    /// Every robot with a usable pose, for the shaping of the references after the swarm's
    /// step (the stopped ones are obstacles).
    pub references: Vec<ReferenceRobot>,
    /// Each robot's reference this tick (m) when it is driven (its next tick's
    /// `previous_reference_m`).
    pub reference_m: Vec<Option<[f64; 2]>>,
    /// Detail of the `safety_stop` event when the safety layer fell back.
    pub safety_event: Option<SafetyStop>,
    pub stats: StepStats,
}

/// A stop reason as the event log names it.
fn stop_why(s: &StopReason) -> StopWhy {
    match s {
        StopReason::Inactive => StopWhy::Inactive,
        StopReason::TooClose { other, distance } => StopWhy::TooClose {
            other_slot: *other,
            distance_b_m: *distance,
        },
        StopReason::OutsideArena { position } => StopWhy::OutsideArena {
            b_m: [position.x, position.y],
        },
        StopReason::SolverFailed(f) => StopWhy::SolverFailed {
            failure: format!("{f:?}"),
        },
    }
}

/// The stepper: the robot controller and its per-tick buffers, allocated once (a tick
/// allocates only when the safety layer falls back and its event is built).
#[derive(Debug)]
pub struct Stepper {
    ctl: RobotController,
    shape: ReferenceShape,
    poses: Vec<Pose>,
    refs: Vec<RobotReference>,
    active: Vec<bool>,
    commands: Vec<RobotCommand>,
    out: StepOut,
}

impl Stepper {
    pub fn new(ctl: RobotController, shape: ReferenceShape) -> Self {
        let n = ctl.robot_count();
        Self {
            ctl,
            shape,
            poses: Vec::with_capacity(n),
            refs: Vec::with_capacity(n),
            active: Vec::with_capacity(n),
            commands: Vec::with_capacity(n),
            out: StepOut {
                robots: Vec::with_capacity(n),
                tracking_error_m: Vec::with_capacity(n),
                rows: Vec::with_capacity(n),
                references: Vec::with_capacity(n),
                reference_m: Vec::with_capacity(n),
                safety_event: None,
                stats: StepStats::default(),
            },
        }
    }

    /// How the references are shaped.
    pub fn shape(&self) -> &ReferenceShape {
        &self.shape
    }

    /// The robot controller's configuration.
    pub fn config(&self) -> &crate::robotics::ControllerConfig {
        self.ctl.config()
    }

    /// One tick `seq`: `positions` are the swarm's agents (core units). Every robot in
    /// `robots` gets a command or a stop.
    pub fn step(
        &mut self,
        arena: &ArenaMap,
        seq: u64,
        robots: &[RobotIn],
        positions: &[f64],
    ) -> &StepOut {
        self.load(arena, robots, positions);
        self.filter(robots);
        self.swarm_figures(arena);
        self.emit(seq, robots);
        &self.out
    }

    /// The robots' poses, whether each is in the swarm, and their references: the position
    /// from the swarm's reference point, the velocity from its motion since the previous tick.
    fn load(&mut self, arena: &ArenaMap, robots: &[RobotIn], positions: &[f64]) {
        self.poses.clear();
        self.refs.clear();
        self.active.clear();
        self.out.reference_m.clear();
        let period_s = self.ctl.config().safety.dt;
        for r in robots {
            let active = r.active && r.pose.is_finite();
            self.poses.push(r.pose);
            self.active.push(active);
            let i = r.ref_index;
            let at = |k: usize| positions.get(k).copied().unwrap_or(0.0);
            let p = arena.to_m([at(2 * i), at(2 * i + 1)]);
            let p = Vector2::new(p[0], p[1]);
            let velocity = match r.previous_reference_m {
                Some(q) if active => {
                    let v = (p - Vector2::new(q[0], q[1])) / period_s;
                    let (n, cap) = (v.norm(), self.shape.max_speed);
                    if !n.is_finite() {
                        Vector2::zeros()
                    } else if n > cap {
                        v * (cap / n)
                    } else {
                        v
                    }
                }
                _ => Vector2::zeros(),
            };
            self.refs.push(RobotReference {
                position: p,
                velocity,
            });
        }
    }

    /// Tracking and the CBF safety QP for every robot; the `safety_stop` event's detail when
    /// the QP fell back (or the inputs were unusable and every robot is stopped).
    fn filter(&mut self, robots: &[RobotIn]) {
        let n = robots.len();
        let out = &mut self.out;
        out.robots.clear();
        out.tracking_error_m.clear();
        out.rows.clear();
        out.references.clear();
        out.safety_event = None;
        out.stats = StepStats {
            min_dist: f64::INFINITY,
            ..StepStats::default()
        };
        let ids = robots.iter().map(|r| r.id);
        self.commands.clear();
        match self.ctl.step(&self.poses, &mut self.refs, &self.active) {
            Ok(rep) => {
                if rep.outcome != FilterOutcome::Solved {
                    let stopped = rep
                        .commands
                        .iter()
                        .zip(ids)
                        .filter_map(|(c, robot)| match c.stop {
                            Some(StopReason::Inactive) | None => None,
                            Some(r) => Some(StoppedRobot {
                                robot,
                                why: stop_why(&r),
                            }),
                        })
                        .collect();
                    out.safety_event = Some(SafetyStop {
                        outcome: format!("{:?}", rep.outcome),
                        stopped: Some(stopped),
                        error: None,
                    });
                }
                self.commands.extend_from_slice(rep.commands);
            }
            Err(e) => {
                // inputs were unusable (non-finite): stop everyone this tick
                self.active.iter_mut().for_each(|a| *a = false);
                out.safety_event = Some(SafetyStop {
                    outcome: "input_error".into(),
                    stopped: None,
                    error: Some(e.to_string()),
                });
                self.commands.resize(n, RobotCommand::default());
            }
        }
    }

    /// Figures over the robots in the swarm, measured on the estimates: robots outside the
    /// arena, the closest pair.
    fn swarm_figures(&mut self, arena: &ArenaMap) {
        let n = self.poses.len();
        let out = &mut self.out;
        out.stats.qp_fallback = out.safety_event.is_some();
        // metrics over the robots in the swarm, measured on the estimates
        for i in (0..n).filter(|&i| self.active[i]) {
            let p = self.poses[i];
            if !arena.contains([p.x, p.y], 0.0) {
                out.stats.outside += 1;
            }
            for j in (i + 1..n).filter(|&j| self.active[j]) {
                let d = (p.position() - self.poses[j].position()).norm();
                out.stats.min_dist = out.stats.min_dist.min(d);
            }
        }
    }

    /// Each robot's drive command (or stop), its part in the references' shaping and its
    /// `commands.csv` row.
    fn emit(&mut self, seq: u64, robots: &[RobotIn]) {
        let out = &mut self.out;
        let b = self.ctl.config().tracking.b;
        let dseq = (seq + 1) as u32;
        out.reference_m.resize(self.commands.len(), None);
        out.reference_m.iter_mut().for_each(|r| *r = None);
        for (i, pose) in self.poses.iter().enumerate() {
            if pose.is_finite() {
                let p_b = point_b(pose, b);
                out.references.push(ReferenceRobot {
                    index: robots[i].ref_index,
                    point_b_m: [p_b.x, p_b.y],
                    driven: self.active[i],
                });
            }
        }
        for (i, c) in self.commands.iter().enumerate() {
            if !self.active[i] {
                out.robots.push(RobotOut::Stop);
                out.tracking_error_m.push(None);
                continue;
            }
            let r = &robots[i];
            out.tracking_error_m.push(Some(c.tracking_error));
            out.stats.track_err_sum += c.tracking_error;
            out.stats.track_err_n += 1;
            let stopped = c.stop.is_some();
            let clamped = stopped || (c.safe_u_b - c.nominal_u_b).norm() > CLAMP_REPORT_M_S;
            out.stats.safety_stops += u64::from(stopped);
            out.stats.safety_clamps += u64::from(clamped);
            out.reference_m[i] = Some([self.refs[i].position.x, self.refs[i].position.y]);
            let wheels = [c.wheels.left, c.wheels.right];
            out.robots.push(RobotOut::Drive(Drive {
                epoch: 0, // the link sets the epoch
                seq: dseq,
                v_m_s: c.body.v as f32,
                omega_rad_s: c.body.omega as f32,
                wheel_rad_s: [wheels[0] as f32, wheels[1] as f32],
            }));
            out.rows.push(CommandRow {
                tick: seq,
                robot: r.id,
                v_m_s: c.body.v,
                omega_rad_s: c.body.omega,
                wheel_l: wheels[0],
                wheel_r: wheels[1],
                tracking_error_m: c.tracking_error,
                clamped: u8::from(clamped),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stepper as the station builds it for the default configuration (the arena centred
    /// at the origin).
    fn stepper(n: usize) -> (Stepper, ArenaMap) {
        let cfg = crate::config::Config::from_layers(None, &[]).unwrap();
        let rc = crate::config::robot_control::controller_config(&cfg).unwrap();
        let ctl = RobotController::new(rc, n).unwrap();
        let shape = crate::config::robot_control::reference_shape(&cfg);
        (Stepper::new(ctl, shape), ArenaMap::new(&cfg.arena))
    }

    /// Two robots side by side facing +x, references 1 cm ahead of their point B (`b` ahead
    /// of the axle), each having moved 2.5 mm along +x since the previous tick (0.05 m/s at
    /// 20 Hz).
    fn inputs(arena: &ArenaMap, b: f64) -> (Vec<RobotIn>, Vec<f64>) {
        let refs = [[-0.5 + b + 0.01, 0.3], [-0.5 + b + 0.01, -0.3]];
        let robot = |id, ref_index, y, r: [f64; 2]| RobotIn {
            id,
            ref_index,
            pose: Pose::new(-0.5, y, 0.0),
            active: true,
            previous_reference_m: Some([r[0] - 0.0025, r[1]]),
        };
        let robots = vec![robot(3, 1, 0.3, refs[0]), robot(7, 2, -0.3, refs[1])];
        let mut positions = vec![0.0, 0.0];
        for p in refs {
            positions.extend_from_slice(&arena.to_core(p));
        }
        (robots, positions)
    }

    #[test]
    fn robots_following_references_ahead_drive_forward_unclamped() {
        let (mut s, arena) = stepper(2);
        let b = s.config().tracking.b;
        let (robots, positions) = inputs(&arena, b);
        let out = s.step(&arena, 41, &robots, &positions);
        assert_eq!(out.robots.len(), 2);
        for (o, row) in out.robots.iter().zip(&out.rows) {
            let RobotOut::Drive(d) = o else {
                panic!("{o:?}")
            };
            assert_eq!(d.seq, 42);
            assert!(d.v_m_s > 0.0, "{d:?}");
            assert!(d.omega_rad_s.abs() < 1.0, "{d:?}");
            assert!(d.wheel_rad_s.iter().all(|w| *w > 0.0));
            assert_eq!(row.tick, 41);
            assert_eq!(row.clamped, 0);
            assert!((row.v_m_s - f64::from(d.v_m_s)).abs() < 1e-6);
        }
        assert_eq!(out.rows.iter().map(|r| r.robot).collect::<Vec<_>>(), [3, 7]);
        assert_eq!(out.safety_event, None);
        assert!((out.stats.min_dist - 0.6).abs() < 1e-9);
        assert_eq!(out.stats.outside, 0);
        assert_eq!(out.stats.track_err_n, 2);
        // both references go to the shaping, driven, with their robots' point B
        assert_eq!(
            out.references
                .iter()
                .map(|r| (r.index, r.driven))
                .collect::<Vec<_>>(),
            [(1, true), (2, true)]
        );
        assert!((out.references[0].point_b_m[0] - (-0.5 + b)).abs() < 1e-12);
        let want = arena.to_m([positions[2], positions[3]]);
        assert_eq!(out.reference_m[0], Some(want));
    }

    #[test]
    fn a_reference_at_rest_gives_a_robot_at_rest_and_a_jump_is_capped() {
        let (mut s, arena) = stepper(2);
        let (mut robots, positions) = inputs(&arena, s.config().tracking.b);
        // references exactly at the robots' point B, not moving: nothing to do
        let b = s.config().tracking.b;
        let mut at_b = vec![0.0, 0.0];
        for r in &mut robots {
            let p = [r.pose.x + b, r.pose.y];
            r.previous_reference_m = Some(p);
            at_b.extend_from_slice(&arena.to_core(p));
        }
        let out = s.step(&arena, 1, &robots, &at_b);
        for o in &out.robots {
            let RobotOut::Drive(d) = o else {
                panic!("{o:?}")
            };
            assert!(d.v_m_s.abs() < 1e-9 && d.omega_rad_s.abs() < 1e-9, "{d:?}");
        }
        // a reference that jumped 1 m since the previous tick feeds forward at most the
        // references' speed: the command stays below it plus the feedback on 1 cm
        robots[0].previous_reference_m = Some([-1.5, 0.3]);
        let feedback = s.config().tracking.gains.k1 * 0.01;
        let cap = s.shape().max_speed + feedback + 1e-9;
        let out = s.step(&arena, 2, &robots, &positions);
        assert!(out.rows[0].v_m_s <= cap, "{:?}", out.rows[0]);
        // no previous reference (the robot's first driven tick): feedback only
        robots[0].previous_reference_m = None;
        let out = s.step(&arena, 3, &robots, &positions);
        let want = feedback;
        assert!((out.rows[0].v_m_s - want).abs() < 1e-9, "{:?}", out.rows[0]);
    }

    #[test]
    fn an_inactive_robot_is_stopped_and_robots_too_close_are_clamped() {
        let (mut s, arena) = stepper(2);
        let (mut robots, positions) = inputs(&arena, s.config().tracking.b);
        robots[1].active = false;
        let out = s.step(&arena, 0, &robots, &positions);
        assert!(matches!(out.robots[0], RobotOut::Drive(_)));
        assert_eq!(out.robots[1], RobotOut::Stop);
        assert_eq!(out.tracking_error_m[1], None);
        assert_eq!(out.rows.len(), 1);
        assert_eq!(out.stats.min_dist, f64::INFINITY);
        // two robots driving head-on, closer than the safety distance allows at speed
        let (mut s, arena) = stepper(2);
        robots[1].active = true;
        robots[0].pose = Pose::new(-0.1, 0.0, 0.0);
        robots[1].pose = Pose::new(0.1, 0.0, std::f64::consts::PI);
        let mut positions = vec![0.0, 0.0];
        positions.extend_from_slice(&arena.to_core([0.2, 0.0]));
        positions.extend_from_slice(&arena.to_core([-0.2, 0.0]));
        robots[0].previous_reference_m = Some([0.1, 0.0]);
        robots[1].previous_reference_m = Some([-0.1, 0.0]);
        let out = s.step(&arena, 5, &robots, &positions);
        assert!(out.stats.safety_clamps >= 1, "{:?}", out.stats);
        assert!(out.rows.iter().any(|r| r.clamped == 1), "{:?}", out.rows);
    }

    #[test]
    fn a_non_finite_pose_stops_every_robot_this_tick() {
        let (mut s, arena) = stepper(2);
        let (mut robots, positions) = inputs(&arena, s.config().tracking.b);
        robots[0].pose.x = f64::NAN;
        let out = s.step(&arena, 3, &robots, &positions);
        assert_eq!(out.robots, [RobotOut::Stop, RobotOut::Stop]);
        assert!(out.rows.is_empty());
        let ev = out.safety_event.clone().unwrap();
        assert_eq!(ev.outcome, "input_error", "{ev:?}");
        assert!(out.stats.qp_fallback);
    }
}
