//! Station sections of the configuration: tick, arena, robots, camera, recording, and the
//! checks of every station section (the robot control sections' types are in
//! [`super::robot_control`]).

use serde::{Deserialize, Serialize};

use super::robot_control::controller_config;
use super::{positive, ConfigError};
use crate::robotics::ControllerConfig;

/// How the clock fires ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockMode {
    /// Ticks at `station.tick_hz` by the wall clock.
    Realtime,
    /// The next tick fires when the pipeline reports the previous one done.
    Lockstep,
}

/// `[station]`: the running system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    pub mode: ClockMode,
    /// Real-time tick rate (one nondimensional time unit is `1 / (sim.dt * tick_hz)` seconds).
    pub tick_hz: f64,
    /// TCP address robots connect to (`127.0.0.1:0` picks a free port).
    pub listen: String,
    /// Trial recordings go to `<data_root>/<stamp>-<name>` when started by `serve` or the API
    /// (`<stamp>`: Unix time in ms at the start), `<data_root>/<name>-<stamp>` otherwise.
    pub data_root: String,
    /// Spawn one in-process simulated robot (over loopback TCP) per `robots.ids` entry.
    pub spawn_sim_robots: bool,
    /// How long `StartTrial` waits for the configured robots to connect, seconds.
    pub connect_timeout_s: f64,
    /// Lockstep: how long a tick waits for every driven robot's telemetry, ms.
    pub ack_timeout_ms: u64,
    /// Capacity of each robot link's outgoing queue; commands beyond it are dropped and counted.
    pub(crate) link_queue: usize,
    /// `[station.realtime]`: scheduling policy of the station's threads (best effort).
    pub realtime: RealtimeConfig,
    /// `[station.external]`: how the station treats an external controller's answers.
    pub external: ExternalConfig,
}

/// `[station.external]`: an external controller (a user's law connected to the running
/// station) answers each tick within `deadline_ms` of the tick's state; a tick without a
/// usable answer is counted and handled by `policy`, never waited for beyond the deadline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalConfig {
    /// Real time: how long after the tick's state is sent its answer may come, ms.
    pub deadline_ms: f64,
    /// A tick without a usable answer: `hold` the last answer, the `builtin` law's inputs, or
    /// `stop` the robots and the agents.
    pub policy: crate::continuum::external::MissPolicy,
}

/// `[station.realtime]`: real-time options, best effort (what the OS refuses is warned about
/// once and the station runs on without it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority (1..=99) of the station's actor thread; the controller's thread
    /// runs one below. Unset: the normal scheduler.
    pub priority: Option<u8>,
    /// Lock the process's memory (mlockall) so that page faults do not stall a tick.
    pub lock_memory: bool,
    /// Pin the controller's thread to this CPU.
    pub controller_cpu: Option<usize>,
    /// Wake the controller this many microseconds before each real-time deadline and let it
    /// recompute the last tick until the deadline, so that the tick runs on warm caches at
    /// full speed (costs this much of a core per period; 0: off).
    pub warm_us: u64,
    /// Wake the clock this many microseconds before each real-time deadline and spin the
    /// rest on its thread, so that the tick fires at the deadline however late the host wakes
    /// a sleeping thread (costs up to this much of a core per period; 0: off, the tick fires
    /// when the wake-up comes).
    pub lead_us: u64,
}

impl RealtimeConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Some(p) = self.priority {
            if !(1..=99).contains(&p) {
                return Err(ConfigError::Invalid {
                    key: "station.realtime.priority".into(),
                    reason: format!("{p} is not a SCHED_FIFO priority (1..=99)"),
                });
            }
        }
        if self.lead_us > 5_000 {
            return Err(ConfigError::Invalid {
                key: "station.realtime.lead_us".into(),
                reason: format!("{} us is more than 5 ms", self.lead_us),
            });
        }
        if self.warm_us > 20_000 {
            return Err(ConfigError::Invalid {
                key: "station.realtime.warm_us".into(),
                reason: format!("{} us is more than 20 ms", self.warm_us),
            });
        }
        Ok(())
    }
}

/// `[arena]`: the rectangle the robots drive in, metres, centred at the origin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArenaConfig {
    pub width_m: f64,
    pub height_m: f64,
    /// Width of the band outside the arena over which the desired density is tapered to
    /// `floor`, as a fraction of the extension (0 < taper <= 1).
    pub(crate) taper: f64,
    /// Desired density in the extension, relative to the density at the arena's edge.
    pub floor: f64,
}

/// `[robots]`: the configured robot list and their geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotsConfig {
    /// Robot ids the station accepts; each one replaces a virtual agent.
    pub ids: Vec<u16>,
    pub wheel_radius_m: f64,
    pub axle_length_m: f64,
    pub max_wheel_speed_rad_s: f64,
    /// Initial poses `[x_m, y_m, theta]` of simulated robots; empty spreads them on a circle.
    pub initial: Vec<[f64; 3]>,
    /// Simulated robots: standard deviation of multiplicative wheel speed noise.
    pub(crate) sim_wheel_noise: f64,
    /// Simulated robots: command latency, ms (real-time mode only).
    pub(crate) sim_latency_ms: u64,
    /// Simulated robots: the servos' true imperfection per robot (in `ids` order; empty:
    /// nominal servos), `[left, right]` trim (us) and gain as the firmware defines them, for
    /// the motor calibration to recover.
    pub sim_trim_us: Vec<[f64; 2]>,
    pub sim_gain: Vec<[f64; 2]>,
}

/// `[camera]`: the (simulated) tracker and the estimator behind it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Position noise (standard deviation), metres.
    pub noise_m: f64,
    /// Heading noise (standard deviation), rad.
    pub(crate) noise_rad: f64,
    /// Frames arrive this many ticks late.
    pub(crate) latency_ticks: usize,
    /// Probability that a robot is missing from a frame.
    pub drop_prob: f64,
    /// Estimator: a robot unseen for this long (seconds) is reported lost.
    pub(crate) lost_timeout_s: f64,
    /// Estimator: weight of a new measurement in the position filter (0 < alpha <= 1).
    pub alpha: f64,
    /// Estimator: weight of a new measurement in the velocity filter (0 <= beta <= 1).
    pub beta: f64,
    /// Where observations come from (`synthetic`, `device`, `file`, `url` need the `vision`
    /// feature).
    pub source: CameraSource,
    /// Device index for `source = "device"`.
    pub device: i32,
    /// Video file path (`source = "file"`) or stream URL (`source = "url"`).
    pub path: Option<String>,
    /// A TOML file with the `vision::VisionConfig` fields (markers, corners, intrinsics file,
    /// quality gate); defaults derived from the arena and robot list when absent.
    pub vision_config: Option<std::path::PathBuf>,
    /// Frame size of the synthetic camera, pixels (width, height).
    pub synthetic_resolution: [u32; 2],
    /// Sensor noise of the synthetic camera (grey levels, standard deviation).
    pub(crate) synthetic_noise: f64,
    /// No frame for this long (milliseconds) is a camera stall.
    pub stall_timeout_ms: u64,
    /// What a stall does to the trial.
    pub stall_policy: StallPolicy,
    /// Annotated camera view (vision sources): frames per second drawn and JPEG-encoded
    /// (0 = off, at most 30).
    pub view_fps: f64,
    /// Width of the camera view, pixels (frames are never scaled up).
    pub view_width: u32,
    /// Where the station takes authenticated pose streams: `robot-sim`'s true pose for the
    /// simulated and synthetic cameras, a motion-capture bridge's poses for `source =
    /// "poses"` (see [`pose_listen`]). Unset: `station.listen`'s host with its port + 1.
    pub pose_listen: Option<String>,
}

/// `camera.source` (also `serve --camera`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum CameraSource {
    /// Noisy copies of the simulated robots' true poses (no OpenCV).
    #[default]
    Simulated,
    /// The simulated poses rendered by the synthetic camera and run through the vision pipeline.
    Synthetic,
    /// A camera device (`camera.device`).
    Device,
    /// A video file (`camera.path`).
    File,
    /// A stream URL (`camera.path`).
    Url,
    /// Authenticated pose streams on `camera.pose_listen` (motion capture, `robot-sim`): the
    /// poses received are the detections.
    Poses,
}

impl CameraSource {
    /// The configuration value.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Simulated => "simulated",
            Self::Synthetic => "synthetic",
            Self::Device => "device",
            Self::File => "file",
            Self::Url => "url",
            Self::Poses => "poses",
        }
    }

    /// A camera that looks at real robots (device, file, url): no pose stream with it.
    pub fn is_real(self) -> bool {
        matches!(self, Self::Device | Self::File | Self::Url)
    }
}

/// The port after `port` (`0`, a free port, stays `0`): where the pose stream listens by
/// default, next to the robot port, and where `robot-sim` publishes by default.
pub fn next_port(port: u16) -> Option<u16> {
    if port == 0 {
        Some(0)
    } else {
        port.checked_add(1)
    }
}

/// Where the station's pose stream listens: `camera.pose_listen`, else `station.listen`'s
/// host with its port + 1 (port 0: a free port of its own); `None` with a real camera, which
/// observes the robots itself and takes no pose streams.
pub fn pose_listen(c: &super::Config) -> Result<Option<String>, ConfigError> {
    if c.camera.source.is_real() {
        if c.camera.pose_listen.is_some() {
            return Err(ConfigError::invalid(
                "camera.pose_listen",
                format!(
                    "camera.source = \"{}\" observes real robots; the station takes no pose \
                     streams with a real camera (remove camera.pose_listen)",
                    c.camera.source.as_str()
                ),
            ));
        }
        return Ok(None);
    }
    if let Some(l) = &c.camera.pose_listen {
        return Ok(Some(l.clone()));
    }
    let bad = |reason: String| ConfigError::invalid("camera.pose_listen", reason);
    let (host, port) = c.station.listen.rsplit_once(':').ok_or_else(|| {
        bad(format!(
            "unset, and station.listen {:?} has no port to follow",
            c.station.listen
        ))
    })?;
    let port: u16 = port.parse().map_err(|_| {
        bad(format!(
            "unset, and station.listen {:?} has no port to follow",
            c.station.listen
        ))
    })?;
    let next = next_port(port).ok_or_else(|| {
        bad(format!(
            "unset, and station.listen's port {port} has no next port; set it"
        ))
    })?;
    Ok(Some(format!("{host}:{next}")))
}

/// `camera.stall_policy`: what happens while the camera delivers no frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StallPolicy {
    /// Park the tick until frames return: the robots are commanded to stop at once and the
    /// trial does not advance.
    #[default]
    StopAndPause,
    /// Carry on without observations: the robots are stopped and leave the swarm (their
    /// references go on as virtual agents) until frames return; the virtual agents continue.
    ContinueVirtual,
}

/// How a recording's tables are stored (`recording.format`, the station's recordings and
/// headless trials' alike).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordingFormat {
    /// One CSV file per table, appended and flushed as the trial runs.
    Csv,
    /// One Parquet file per table (zstd), written in row groups (`crate::recording`).
    Parquet,
}

/// `[recording]`: what the station writes, and how every recording stores its tables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    pub enabled: bool,
    /// Write positions every k-th tick (the station's; headless trials use
    /// `output.positions_every`).
    pub(crate) positions_every: usize,
    /// The tables as CSV or Parquet files: the station's recordings and headless trials'.
    pub format: RecordingFormat,
}

fn unit(key: &str, x: f64, lo_open: bool) -> Result<(), ConfigError> {
    let ok = x.is_finite() && x <= 1.0 && if lo_open { x > 0.0 } else { x >= 0.0 };
    if ok {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!(
                "must be in {}0, 1], got {x}",
                if lo_open { "(" } else { "[" }
            ),
        ))
    }
}

/// Checks the station sections; `agents` is `agents.count`, `dim` and `mesh` the grid's.
pub fn validate(c: &super::Config) -> Result<(), ConfigError> {
    positive("station.tick_hz", c.station.tick_hz)?;
    if c.station.tick_hz > 1000.0 {
        return Err(ConfigError::invalid("station.tick_hz", "must be <= 1000"));
    }
    if c.station.listen.parse::<std::net::SocketAddr>().is_err() {
        return Err(ConfigError::invalid(
            "station.listen",
            format!("not a socket address: {:?}", c.station.listen),
        ));
    }
    positive("station.connect_timeout_s", c.station.connect_timeout_s)?;
    c.station.realtime.validate()?;
    let period_ms = 1000.0 / c.station.tick_hz;
    let deadline = c.station.external.deadline_ms;
    if !(deadline.is_finite() && deadline > 0.0 && deadline <= period_ms / 2.0) {
        return Err(ConfigError::invalid(
            "station.external.deadline_ms",
            format!(
                "{deadline} ms: must be > 0 and at most half the tick period ({} ms)",
                period_ms / 2.0
            ),
        ));
    }
    if c.station.link_queue == 0 {
        return Err(ConfigError::invalid("station.link_queue", "must be >= 1"));
    }
    positive("arena.width_m", c.arena.width_m)?;
    positive("arena.height_m", c.arena.height_m)?;
    unit("arena.taper", c.arena.taper, true)?;
    unit("arena.floor", c.arena.floor, true)?;
    let ids = &c.robots.ids;
    let mut sorted = ids.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != ids.len() {
        return Err(ConfigError::invalid("robots.ids", "duplicate robot id"));
    }
    if ids.len() >= c.agents.count {
        return Err(ConfigError::invalid(
            "robots.ids",
            format!(
                "{} robots need agents.count > {} (robots replace virtual agents)",
                ids.len(),
                ids.len()
            ),
        ));
    }
    positive("robots.wheel_radius_m", c.robots.wheel_radius_m)?;
    positive("robots.axle_length_m", c.robots.axle_length_m)?;
    positive(
        "robots.max_wheel_speed_rad_s",
        c.robots.max_wheel_speed_rad_s,
    )?;
    if !c.robots.initial.is_empty() && c.robots.initial.len() != ids.len() {
        return Err(ConfigError::invalid(
            "robots.initial",
            "needs one pose per robot id (or none)",
        ));
    }
    for (i, p) in c.robots.initial.iter().enumerate() {
        if p.iter().any(|v| !v.is_finite())
            || p[0].abs() > c.arena.width_m / 2.0
            || p[1].abs() > c.arena.height_m / 2.0
        {
            return Err(ConfigError::invalid(
                format!("robots.initial[{i}]"),
                "must be finite and inside the arena",
            ));
        }
    }
    for (key, list, ok) in [
        (
            "robots.sim_trim_us",
            &c.robots.sim_trim_us,
            (|v: f64| v.abs() <= 200.0) as fn(f64) -> bool,
        ),
        ("robots.sim_gain", &c.robots.sim_gain, |v: f64| {
            (0.2..=5.0).contains(&v)
        }),
    ] {
        if !list.is_empty() && list.len() != ids.len() {
            return Err(ConfigError::invalid(
                key,
                "needs one [left, right] pair per robot id (or none)",
            ));
        }
        if let Some(i) = list
            .iter()
            .position(|p| p.iter().any(|v| !(v.is_finite() && ok(*v))))
        {
            return Err(ConfigError::invalid(
                format!("{key}[{i}]"),
                "trims must be within +-200 us, gains within [0.2, 5]",
            ));
        }
    }
    if !(c.robots.sim_wheel_noise.is_finite() && c.robots.sim_wheel_noise >= 0.0) {
        return Err(ConfigError::invalid(
            "robots.sim_wheel_noise",
            "must be finite and >= 0",
        ));
    }
    for (k, v) in [
        ("camera.noise_m", c.camera.noise_m),
        ("camera.noise_rad", c.camera.noise_rad),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(ConfigError::invalid(k, "must be finite and >= 0"));
        }
    }
    if !(c.camera.drop_prob.is_finite() && (0.0..1.0).contains(&c.camera.drop_prob)) {
        return Err(ConfigError::invalid(
            "camera.drop_prob",
            "must be in [0, 1)",
        ));
    }
    positive("camera.lost_timeout_s", c.camera.lost_timeout_s)?;
    unit("camera.alpha", c.camera.alpha, true)?;
    unit("camera.beta", c.camera.beta, false)?;
    if c.camera.stall_timeout_ms == 0 {
        return Err(ConfigError::invalid(
            "camera.stall_timeout_ms",
            "must be > 0",
        ));
    }
    if !(c.camera.view_fps.is_finite() && (0.0..=30.0).contains(&c.camera.view_fps)) {
        return Err(ConfigError::invalid(
            "camera.view_fps",
            "must be in [0, 30] (0 = no camera view)",
        ));
    }
    if !(64..=4096).contains(&c.camera.view_width) {
        return Err(ConfigError::invalid(
            "camera.view_width",
            "must be in 64..=4096 pixels",
        ));
    }
    let [w, h] = c.camera.synthetic_resolution;
    if w < 64 || h < 48 {
        return Err(ConfigError::invalid(
            "camera.synthetic_resolution",
            format!("must be at least [64, 48], got [{w}, {h}]"),
        ));
    }
    if !(c.camera.synthetic_noise.is_finite() && c.camera.synthetic_noise >= 0.0) {
        return Err(ConfigError::invalid(
            "camera.synthetic_noise",
            "must be >= 0",
        ));
    }
    pose_listen(c)?;
    if matches!(c.camera.source, CameraSource::File | CameraSource::Url) && c.camera.path.is_none()
    {
        return Err(ConfigError::invalid(
            "camera.path",
            "camera.source = \"file\" or \"url\" needs camera.path",
        ));
    }
    positive("tracking.b_m", c.tracking.b_m)?;
    positive("tracking.gain", c.tracking.gain)?;
    positive("tracking.leash_m", c.tracking.leash_m)?;
    positive("safety.min_distance_m", c.safety.min_distance_m)?;
    if !(c.safety.arena_margin_m.is_finite() && c.safety.arena_margin_m >= 0.0)
        || 2.0 * c.safety.arena_margin_m >= c.arena.width_m.min(c.arena.height_m)
    {
        return Err(ConfigError::invalid(
            "safety.arena_margin_m",
            "must be >= 0 and leave room inside the arena",
        ));
    }
    controller_config(c)?;
    positive(
        "tracking.reference_speed_m_s",
        c.tracking.reference_speed_m_s,
    )?;
    if c.tracking.reference_speed_m_s > c.safety.max_speed_m_s {
        return Err(ConfigError::invalid(
            "tracking.reference_speed_m_s",
            format!(
                "must be at most safety.max_speed_m_s ({}): a robot could not keep up with its reference",
                c.safety.max_speed_m_s
            ),
        ));
    }
    if !(c.tracking.reference_margin_m.is_finite() && c.tracking.reference_margin_m >= 0.0) {
        return Err(ConfigError::invalid(
            "tracking.reference_margin_m",
            "must be >= 0",
        ));
    }
    if c.recording.positions_every == 0 {
        return Err(ConfigError::invalid(
            "recording.positions_every",
            "must be >= 1",
        ));
    }
    Ok(())
}

impl super::Config {
    /// The one check a configuration passes before the station runs it (`serve`, a `trial`
    /// with robots, a sweep's station trials, a trial started from the API): every range check
    /// of [`Config::validate`](super::Config::validate), then what only the station needs (a
    /// 2-D grid, a mesh divisible by 4). Returns the robot controller's configuration built
    /// from the checked sections.
    pub(crate) fn validate_for_station(&self) -> Result<ControllerConfig, ConfigError> {
        self.validate()?;
        if self.grid.dim != 2 {
            return Err(ConfigError::invalid(
                "grid.dim",
                "the station needs dim = 2",
            ));
        }
        if !self.grid.mesh.is_multiple_of(4) {
            return Err(ConfigError::invalid(
                "grid.mesh",
                "the station needs a mesh divisible by 4",
            ));
        }
        controller_config(self)
    }
}
