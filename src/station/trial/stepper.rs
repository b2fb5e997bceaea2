//! The pure tick stepper: from the tick's robot states, the swarm's reference points and the
//! controller's output, the robots' references, the safety-filtered commands (tracking, CBF
//! QP, wheel saturation, leash) and the rows to record. No actors, no clock, no I/O: the
//! trial feeds it and sends what it yields; tests drive it directly.

use nalgebra::Vector2;
use swarmlab_protocol::Drive;

use super::super::swarm::Leash;
use crate::recording::events::{SafetyStop, StopWhy, StoppedRobot};
use crate::recording::schema::CommandRow;
use crate::robotics::{
    FilterOutcome, Pose, RobotCommand, RobotController, RobotReference, StopReason,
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
    /// Reference points to keep near their robots after the swarm's step.
    pub leash: Vec<Leash>,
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
    poses: Vec<Pose>,
    refs: Vec<RobotReference>,
    active: Vec<bool>,
    commands: Vec<RobotCommand>,
    out: StepOut,
}

impl Stepper {
    pub fn new(ctl: RobotController) -> Self {
        let n = ctl.robot_count();
        Self {
            ctl,
            poses: Vec::with_capacity(n),
            refs: Vec::with_capacity(n),
            active: Vec::with_capacity(n),
            commands: Vec::with_capacity(n),
            out: StepOut {
                robots: Vec::with_capacity(n),
                tracking_error_m: Vec::with_capacity(n),
                rows: Vec::with_capacity(n),
                leash: Vec::with_capacity(n),
                safety_event: None,
                stats: StepStats::default(),
            },
        }
    }

    /// The robot controller's configuration.
    pub fn config(&self) -> &crate::robotics::ControllerConfig {
        self.ctl.config()
    }

    /// One tick `seq`: `positions` are the swarm's agents (core units), `control` the
    /// controller's inputs at them (core units per time unit), `time_unit_s` seconds per time
    /// unit. Every robot in `robots` gets a command or a stop.
    pub fn step(
        &mut self,
        arena: &ArenaMap,
        time_unit_s: f64,
        seq: u64,
        robots: &[RobotIn],
        positions: &[f64],
        control: &[f64],
    ) -> &StepOut {
        self.load(arena, time_unit_s, robots, positions, control);
        self.filter(robots);
        self.swarm_figures(arena);
        self.emit(arena, seq, robots);
        &self.out
    }

    /// The robots' poses, whether each is in the swarm, and their references (position and
    /// velocity in metres) from the swarm's reference points and the controller's inputs.
    fn load(
        &mut self,
        arena: &ArenaMap,
        time_unit_s: f64,
        robots: &[RobotIn],
        positions: &[f64],
        control: &[f64],
    ) {
        self.poses.clear();
        self.refs.clear();
        self.active.clear();
        let finite = |a: [f64; 2]| a.iter().all(|x| x.is_finite());
        for r in robots {
            self.poses.push(r.pose);
            self.active.push(r.active && r.pose.is_finite());
            let i = r.ref_index;
            let at = |k: usize| positions.get(k).copied().unwrap_or(0.0);
            let p = arena.to_m([at(2 * i), at(2 * i + 1)]);
            let u = [
                control.get(2 * i).copied().unwrap_or(0.0),
                control.get(2 * i + 1).copied().unwrap_or(0.0),
            ];
            let v = arena.vel_to_m_s(u, time_unit_s);
            self.refs.push(RobotReference {
                position: Vector2::new(p[0], p[1]),
                velocity: if finite(v) {
                    Vector2::new(v[0], v[1])
                } else {
                    Vector2::zeros()
                },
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
        out.leash.clear();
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

    /// Each robot's drive command (or stop), its leash and its `commands.csv` row.
    fn emit(&mut self, arena: &ArenaMap, seq: u64, robots: &[RobotIn]) {
        let out = &mut self.out;
        let tc = self.ctl.config().tracking;
        let core_per_m = std::f64::consts::FRAC_PI_2 / (arena.width_m / 2.0);
        let dseq = (seq + 1) as u32;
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
            let pose = self.poses[i];
            let p_b = pose.position() + tc.b * pose.heading();
            out.leash.push(Leash {
                index: r.ref_index,
                centre: arena.to_core([p_b.x, p_b.y]),
                radius: tc.leash_distance * core_per_m,
            });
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
        (Stepper::new(ctl), ArenaMap::new(&cfg.arena))
    }

    /// Two robots side by side facing +x, references 1 cm ahead of their point B (`b` ahead
    /// of the axle) moving at +x.
    fn inputs(arena: &ArenaMap, b: f64) -> (Vec<RobotIn>, Vec<f64>, Vec<f64>) {
        let robots = vec![
            RobotIn {
                id: 3,
                ref_index: 1,
                pose: Pose::new(-0.5, 0.3, 0.0),
                active: true,
            },
            RobotIn {
                id: 7,
                ref_index: 2,
                pose: Pose::new(-0.5, -0.3, 0.0),
                active: true,
            },
        ];
        let mut positions = vec![0.0, 0.0];
        for p in [[-0.5 + b + 0.01, 0.3], [-0.5 + b + 0.01, -0.3]] {
            positions.extend_from_slice(&arena.to_core(p));
        }
        // +0.05 m/s along x at every agent
        let u = arena.to_core([0.05, 0.0])[0] * 1.0;
        let control = vec![u, 0.0, u, 0.0, u, 0.0];
        (robots, positions, control)
    }

    #[test]
    fn robots_following_references_ahead_drive_forward_unclamped() {
        let (mut s, arena) = stepper(2);
        let (robots, positions, control) = inputs(&arena, s.config().tracking.b);
        let out = s.step(&arena, 1.0, 41, &robots, &positions, &control);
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
        // the references are leashed to the robots' point B
        assert_eq!(
            out.leash.iter().map(|l| l.index).collect::<Vec<_>>(),
            [1, 2]
        );
    }

    #[test]
    fn an_inactive_robot_is_stopped_and_robots_too_close_are_clamped() {
        let (mut s, arena) = stepper(2);
        let (mut robots, positions, control) = inputs(&arena, s.config().tracking.b);
        robots[1].active = false;
        let out = s.step(&arena, 1.0, 0, &robots, &positions, &control);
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
        let out = s.step(&arena, 1.0, 5, &robots, &positions, &control);
        assert!(out.stats.safety_clamps >= 1, "{:?}", out.stats);
        assert!(out.rows.iter().any(|r| r.clamped == 1), "{:?}", out.rows);
    }

    #[test]
    fn a_non_finite_pose_stops_every_robot_this_tick() {
        let (mut s, arena) = stepper(2);
        let (mut robots, positions, control) = inputs(&arena, s.config().tracking.b);
        robots[0].pose.x = f64::NAN;
        let out = s.step(&arena, 1.0, 3, &robots, &positions, &control);
        assert_eq!(out.robots, [RobotOut::Stop, RobotOut::Stop]);
        assert!(out.rows.is_empty());
        let ev = out.safety_event.clone().unwrap();
        assert_eq!(ev.outcome, "input_error", "{ev:?}");
        assert!(out.stats.qp_fallback);
    }
}
