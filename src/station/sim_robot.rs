//! `swarmlab robot-sim`: a simulated differential-drive robot running the firmware core
//! (`swarmlab_robot_core::Robot`) over a real TCP socket, with unicycle physics, wheel
//! saturation (in the core), optional wheel noise and command latency.
//!
//! Physics modes: `wall` integrates the applied wheel speeds with the wall clock; `per_command`
//! (lockstep) integrates each accepted drive for exactly one tick, so the motion depends only
//! on the commands and the seed (deterministic recordings).
//!
//! The servos are simulated from the pulses the core outputs: each wheel's true speed is that
//! of a servo with the true trim and gain of [`SimOptions::servo_truth`] (nominal by default,
//! then identical to the core's own belief), so the station's motor calibration can recover
//! them. Calibration spins are integrated by the wall clock in both physics modes.
//!
//! A robot simulated in the station's process writes its true pose into the station's
//! [`SimWorld`]; one in another process (`robot-sim`) publishes it on the station's pose
//! stream ([`SimOptions::pose_stream`]), so the station's camera observes both alike.
//!
//! Every simulated robot publishes a [`SimProbe`] (applied wheel speeds, robot-side state, link
//! state, when the wheels last started or stopped) so tests can measure what the robot did.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use swarmlab_protocol::RobotState;
use swarmlab_protocol::WheelTrim;
use swarmlab_robot_core::hal::{FixedBattery, NoLed, NoStore};
use swarmlab_robot_core::link::LinkState;
use swarmlab_robot_core::mock::MockPwm;
use swarmlab_robot_core::std_net::TcpByteStream;
use swarmlab_robot_core::{
    Calibration, Geometry, Hardware, Robot, RobotConfig, ServoModel, WheelCalibration,
};

use super::camera::pose_stream::publisher::PosePublisher;
use super::camera::{SimWorld, TruePose};
use crate::config::{ClockMode, Config};
use crate::robotics::Pose;

/// Options of one simulated robot.
#[derive(Debug, Clone)]
pub struct SimOptions {
    pub id: u16,
    pub station: SocketAddr,
    pub initial: Pose,
    pub per_command: bool,
    pub tick_hz: f64,
    pub wheel_noise: f64,
    pub latency_ms: u64,
    pub seed: u64,
    pub geometry: Geometry,
    /// The servos' true `[left, right]` trim and gain (the firmware's meaning).
    pub servo_truth: [WheelTrim; 2],
    pub world: Option<SimWorld>,
    /// The station's pose port: the robot publishes its true pose there (a robot simulated
    /// outside the station's process; see [`crate::station::camera::pose_stream`]).
    pub pose_stream: Option<SocketAddr>,
    /// This robot's own key (derived by the station for this id alone, or a configured
    /// secret); never the station's master secret.
    pub secret: Option<String>,
    /// Where the robot publishes what it is doing (set by [`spawn_sim_robot`]).
    pub probe: Option<Arc<Mutex<SimProbe>>>,
}

/// What a simulated robot is doing, updated on every poll of its core.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimProbe {
    /// Wheel speeds physically applied now, rad/s.
    pub wheels: [f32; 2],
    /// The robot core's own state (the watchdog, `stop`, running).
    pub state: RobotState,
    /// The core's link is in its running state (handshake done).
    pub link_running: bool,
    /// When the wheels last went from turning to stopped or back.
    pub since: Instant,
    /// The poll at which the core last accepted a new drive command.
    pub last_drive: Option<Instant>,
    /// Time between the poll at `since` and the poll before it (how late the robot's thread
    /// could have seen a change).
    pub since_gap: Duration,
    polled: Instant,
    last_seq: Option<(u32, u32)>,
}

impl SimProbe {
    fn new() -> Self {
        Self {
            wheels: [0.0; 2],
            state: RobotState::Idle,
            link_running: false,
            since: Instant::now(),
            last_drive: None,
            since_gap: Duration::ZERO,
            polled: Instant::now(),
            last_seq: None,
        }
    }

    /// Both wheels at rest.
    pub fn stopped(&self) -> bool {
        self.wheels == [0.0; 2]
    }

    fn update(&mut self, now: Instant, out: Polled) {
        let Polled {
            wheels,
            state,
            link_running,
            seq,
        } = out;
        if seq.is_some() && seq != self.last_seq {
            self.last_drive = Some(now);
        }
        self.last_seq = seq;
        if (wheels == [0.0; 2]) != self.stopped() {
            self.since = now;
            self.since_gap = now.saturating_duration_since(self.polled);
        }
        self.polled = now;
        self.wheels = wheels;
        self.state = state;
        self.link_running = link_running;
    }
}

impl SimOptions {
    /// A robot inside the station's process: it gets its own key from the station's
    /// configuration (derived from the master secret, which stays with the station).
    pub fn from_config(
        cfg: &Config,
        id: u16,
        station: SocketAddr,
        initial: Pose,
        world: Option<SimWorld>,
    ) -> Self {
        let key = crate::station::link::secret::for_robot(cfg, id);
        if key.is_none() {
            tracing::warn!(
                robot = id,
                file = %crate::station::link::secret::secret_path(cfg).display(),
                "no robot key configured and no station master secret file: the station will refuse this robot"
            );
        }
        Self::with_key(cfg, id, key, station, initial, world)
    }

    /// A robot holding `key` (its own; `robot-sim --key-file`).
    pub fn with_key(
        cfg: &Config,
        id: u16,
        key: Option<String>,
        station: SocketAddr,
        initial: Pose,
        world: Option<SimWorld>,
    ) -> Self {
        Self {
            id,
            station,
            initial,
            per_command: cfg.station.mode == ClockMode::Lockstep,
            tick_hz: cfg.station.tick_hz,
            wheel_noise: cfg.robots.sim_wheel_noise,
            latency_ms: cfg.robots.sim_latency_ms,
            seed: cfg.seed ^ u64::from(id).wrapping_mul(0x9e37_79b9),
            geometry: Geometry {
                wheel_radius_m: cfg.robots.wheel_radius_m as f32,
                axle_length_m: cfg.robots.axle_length_m as f32,
                max_wheel_speed_rad_s: cfg.robots.max_wheel_speed_rad_s as f32,
            },
            servo_truth: servo_truth(cfg, id),
            world,
            pose_stream: None,
            secret: key,
            probe: None,
        }
    }
}

/// The configured true servo imperfection of robot `id` (`robots.sim_trim_us`, `sim_gain`).
fn servo_truth(cfg: &Config, id: u16) -> [WheelTrim; 2] {
    let i = cfg.robots.ids.iter().position(|x| *x == id);
    let trim = i.and_then(|i| cfg.robots.sim_trim_us.get(i)).copied();
    let gain = i.and_then(|i| cfg.robots.sim_gain.get(i)).copied();
    [0, 1].map(|w| WheelTrim {
        trim_us: trim.map_or(0.0, |t| t[w] as f32),
        gain: gain.map_or(1.0, |g| g[w] as f32),
    })
}

/// `robot-sim --left-trim-us ... --right-gain ...` checked: trims within the firmware's
/// +-200 us, gains within its [0.2, 5], each error naming its flag.
pub fn servo_truth_from_args(
    trim_us: [f64; 2],
    gain: [f64; 2],
) -> Result<[WheelTrim; 2], crate::config::ConfigError> {
    use swarmlab_robot_core::wheels::{GAIN_RANGE, TRIM_RANGE_US};
    let bad = |key: &str, reason: String| crate::config::ConfigError::Invalid {
        key: key.into(),
        reason,
    };
    let mut out = [WheelTrim::default(); 2];
    for (w, side) in ["left", "right"].into_iter().enumerate() {
        let t = trim_us[w];
        if !(t.is_finite() && t.abs() <= f64::from(TRIM_RANGE_US)) {
            return Err(bad(
                &format!("--{side}-trim-us"),
                format!("must be within +-{TRIM_RANGE_US} us, got {t}"),
            ));
        }
        let g = gain[w];
        if !(g.is_finite() && g >= f64::from(GAIN_RANGE.0) && g <= f64::from(GAIN_RANGE.1)) {
            return Err(bad(
                &format!("--{side}-gain"),
                format!("must be in [{}, {}], got {g}", GAIN_RANGE.0, GAIN_RANGE.1),
            ));
        }
        out[w] = WheelTrim {
            trim_us: t as f32,
            gain: g as f32,
        };
    }
    Ok(out)
}

/// The true wheel speeds `[left, right]` of servos with calibration `truth` driven by `pulses`.
fn true_wheel_speeds(
    servo: &ServoModel,
    truth: &[WheelCalibration; 2],
    pulses: [u16; 2],
) -> [f32; 2] {
    [
        servo.speed_for_pulse(pulses[0], &truth[0]),
        servo.speed_for_pulse(pulses[1], &truth[1]),
    ]
}

/// One poll's outputs, for the probe.
#[derive(Debug, Clone, Copy)]
struct Polled {
    wheels: [f32; 2],
    state: RobotState,
    link_running: bool,
    seq: Option<(u32, u32)>,
}

/// A simulated robot thread.
#[derive(Debug)]
pub struct SimRobotHandle {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Pose>>,
    probe: Arc<Mutex<SimProbe>>,
}

impl SimRobotHandle {
    /// What the robot is doing now.
    pub fn probe(&self) -> SimProbe {
        match self.probe.lock() {
            Ok(p) => *p,
            Err(p) => *p.into_inner(),
        }
    }

    /// Stops the robot (closing its socket) and waits for its thread.
    pub fn kill(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs a simulated robot on its own thread.
pub fn spawn_sim_robot(mut opts: SimOptions) -> SimRobotHandle {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let probe = opts
        .probe
        .get_or_insert_with(|| Arc::new(Mutex::new(SimProbe::new())))
        .clone();
    let thread = std::thread::Builder::new()
        .name(format!("robot-sim-{}", opts.id))
        .spawn(move || run_sim_robot(opts, &s))
        .ok();
    SimRobotHandle {
        stop,
        thread,
        probe,
    }
}

/// The robot's pose stream to the station, if it publishes one (and has a key to).
fn pose_publisher(opts: &SimOptions) -> Option<PosePublisher> {
    let addr = opts.pose_stream?;
    let Some(key) = opts.secret.as_deref() else {
        tracing::warn!(
            robot = opts.id,
            %addr,
            "no robot secret: the robot cannot publish its pose, the station will not observe it"
        );
        return None;
    };
    Some(PosePublisher::start(addr, opts.id, key))
}

/// The firmware core of a simulated robot, on simulated hardware.
type SimCore = Robot<TcpByteStream, MockPwm, MockPwm, FixedBattery, NoLed, NoStore>;

/// The robot core for `opts`, and the true servo calibration its wheels turn by.
fn sim_core(opts: &SimOptions) -> (SimCore, [WheelCalibration; 2]) {
    let mut cfg = RobotConfig::new(opts.id);
    cfg.geometry = opts.geometry;
    cfg.secret = opts
        .secret
        .as_deref()
        .and_then(|s| swarmlab_robot_core::Secret::new(s.as_bytes()));
    rand::Rng::fill(&mut rand::thread_rng(), &mut cfg.nonce_seed[..]);
    let mounting = Calibration::default().wheels;
    let truth = [0, 1].map(|w| WheelCalibration {
        deadband_us: 0.0,
        ..mounting[w].with_trim(opts.servo_truth[w])
    });
    let robot = Robot::new(
        cfg,
        Hardware {
            stream: TcpByteStream::new(opts.station),
            left: MockPwm::new(20_000),
            right: MockPwm::new(20_000),
            battery: FixedBattery(5.0),
            led: NoLed,
            store: NoStore,
        },
    );
    (robot, truth)
}

/// The simulated body: its pose, exact unicycle physics with optional wheel noise, and the
/// commands on their way to the wheels (wall-clock latency).
struct Body {
    pose: Pose,
    geometry: Geometry,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
    /// Wheel speeds waiting out the latency, with when they reach the wheels.
    delayed: VecDeque<(Instant, [f32; 2])>,
    /// Wheel speeds applied now (wall-clock physics).
    current: [f32; 2],
    /// Lockstep: the drive whose motion the pose includes.
    applied_drive: Option<(u32, u32)>,
    last: Instant,
}

impl Body {
    fn new(opts: &SimOptions, now: Instant) -> Self {
        Self {
            pose: opts.initial,
            geometry: opts.geometry,
            noise: Normal::new(0.0, opts.wheel_noise.max(1e-300))
                .ok()
                .filter(|_| opts.wheel_noise > 0.0),
            rng: ChaCha8Rng::seed_from_u64(opts.seed),
            delayed: VecDeque::new(),
            current: [0.0; 2],
            applied_drive: None,
            last: now,
        }
    }

    /// Moves the pose by wheel speeds `wheels` held for `dt` seconds.
    fn integrate(&mut self, wheels: [f32; 2], dt: f64) {
        let mut w = [f64::from(wheels[0]), f64::from(wheels[1])];
        if let Some(n) = self.noise {
            w.iter_mut()
                .for_each(|x| *x *= 1.0 + n.sample(&mut self.rng));
        }
        let (v, om) = self.geometry.wheels_to_twist([w[0] as f32, w[1] as f32]);
        let (v, om) = (f64::from(v), f64::from(om));
        let pose = &mut self.pose;
        // exact unicycle step for constant (v, omega)
        if om.abs() < 1e-9 {
            pose.x += v * pose.theta.cos() * dt;
            pose.y += v * pose.theta.sin() * dt;
        } else {
            let th2 = pose.theta + om * dt;
            pose.x += v / om * (th2.sin() - pose.theta.sin());
            pose.y -= v / om * (th2.cos() - pose.theta.cos());
            pose.theta = th2;
        }
    }

    /// Seconds since the previous call.
    fn elapsed(&mut self, now: Instant) -> f64 {
        let dt = now.duration_since(self.last).as_secs_f64();
        self.last = now;
        dt
    }

    /// Lockstep physics: each new drive moves the robot for exactly one tick; a calibration
    /// spin (no drive commands) by the wall clock. The drive seq when the pose moved.
    fn lockstep(&mut self, now: Instant, p: &Polled, tick_hz: f64) -> Option<u32> {
        let dt = self.elapsed(now);
        if p.state == RobotState::Calibrating {
            self.integrate(p.wheels, dt);
            return Some(self.applied_drive.map_or(0, |(_, seq)| seq));
        }
        // a new drive (a new trial restarts seq in a new epoch)
        let drive = p.seq.filter(|d| self.applied_drive != Some(*d))?;
        self.integrate(p.wheels, 1.0 / tick_hz);
        self.applied_drive = Some(drive);
        Some(drive.1)
    }

    /// Wall-clock physics: the wheel speeds reach the wheels after `latency`; the pose moves
    /// by the speeds applied. Returns the speeds applied now.
    fn wall(&mut self, now: Instant, wheels: [f32; 2], latency: Duration) -> [f32; 2] {
        self.delayed.push_back((now + latency, wheels));
        while self.delayed.front().is_some_and(|(t, _)| *t <= now) {
            if let Some((_, w)) = self.delayed.pop_front() {
                self.current = w;
            }
        }
        let dt = self.elapsed(now);
        self.integrate(self.current, dt);
        self.current
    }
}

/// Where a simulated robot's true pose goes: the station's world (in process) or its pose
/// stream (another process), and what it did to its probe.
struct Outputs<'a> {
    opts: &'a SimOptions,
    publisher: Option<PosePublisher>,
}

impl Outputs<'_> {
    fn publish(&self, pose: Pose, applied_seq: u32) {
        let p = TruePose { pose, applied_seq };
        if let Some(w) = &self.opts.world {
            w.set(self.opts.id, p);
        }
        if let Some(s) = &self.publisher {
            s.publish(p);
        }
    }

    fn probe(&self, now: Instant, out: Polled) {
        if let Some(p) = &self.opts.probe {
            if let Ok(mut p) = p.lock() {
                p.update(now, out);
            }
        }
    }
}

/// Runs a simulated robot until `stop` is set; returns its final pose.
pub fn run_sim_robot(opts: SimOptions, stop: &AtomicBool) -> Pose {
    let (mut robot, truth) = sim_core(&opts);
    let servo = robot.config().servo;
    let out = Outputs {
        opts: &opts,
        publisher: pose_publisher(&opts),
    };
    let start = Instant::now();
    let mut body = Body::new(&opts, start);
    out.publish(body.pose, 0);
    let latency = Duration::from_millis(opts.latency_ms);
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        let now_ms = now.duration_since(start).as_millis() as u64;
        let pulses = robot.poll(now_ms).pulse_us;
        let mut polled = Polled {
            wheels: true_wheel_speeds(&servo, &truth, pulses),
            state: robot.robot_state(now_ms),
            link_running: robot.link_state() == LinkState::Running,
            seq: robot.last_drive(),
        };
        if opts.per_command {
            out.probe(now, polled);
            if let Some(applied) = body.lockstep(now, &polled, opts.tick_hz) {
                out.publish(body.pose, applied);
            }
            std::thread::sleep(Duration::from_micros(300));
        } else {
            polled.wheels = body.wall(now, polled.wheels, latency);
            out.probe(now, polled);
            out.publish(body.pose, robot.last_seq().unwrap_or(0));
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    body.pose
}
