//! The command line: subcommands and their arguments (clap); what each runs is in its own
//! file beside this one.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

#[derive(Debug, Parser)]
#[command(
    name = "swarmlab",
    version,
    about = "Mixed-reality swarm station with continuification control"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Log level filter on stderr, e.g. `info` or `swarmlab=debug,warn` (overrides RUST_LOG
    /// and log.level).
    #[arg(long, global = true, value_name = "FILTER")]
    pub log_level: Option<String>,
    /// Log format on stderr (overrides log.format).
    #[arg(long, global = true, value_enum)]
    pub log_format: Option<swarmlab::config::log::LogFormat>,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Trials: run a scenario headless.
    Trial {
        #[command(subcommand)]
        action: TrialAction,
    },
    /// Evaluate the controller once on a JSON snapshot and print JSON.
    Control {
        /// The snapshot file.
        #[arg(long)]
        snapshot: PathBuf,
    },
    /// Time control ticks for a swarm size.
    Bench(BenchCmd),
    /// Run the station (actors, robot links, the configured simulated robots) with the operator
    /// API and dashboard, and start the default trial; runs until ctrl-c / SIGTERM.
    Serve(ServeArgs),
    /// Camera calibration (needs `--features vision`).
    Calibrate {
        #[command(subcommand)]
        action: CalibrateAction,
    },
    /// A simulated robot out of the station's process: the firmware's robot core over TCP to
    /// the station's robot port, its true pose published on the station's pose port (see
    /// `robot-sim --help` and docs/deployment.md).
    RobotSim(RobotSimArgs),
    /// The robot link: the keys robots authenticate with.
    Link {
        #[command(subcommand)]
        action: LinkAction,
    },
    /// Parameter sweeps: the Cartesian product of --vary lists x seeds as headless trials,
    /// locally N at a time or as a Slurm array job (`sweep run-one`, `sweep collect`).
    Sweep(super::sweep::SweepCmd),
    /// Configuration files.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
}

#[derive(Debug, Subcommand)]
pub enum TrialAction {
    /// Run a scenario as fast as the machine allows and write its recording.
    Run {
        /// Scenario TOML, layered over config/default.toml.
        scenario: PathBuf,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Override a key: --set control.kp=10 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
        /// Run through the station with K simulated robots (loopback TCP): lockstep, unless
        /// --set station.mode="realtime".
        #[arg(long)]
        robots: Option<usize>,
    },
    /// Read a station trial recording back and check it (every file parses, ticks contiguous,
    /// latency and missed ticks, event counts); prints JSON, fails if ticks are missing.
    Check {
        /// The trial's recording directory.
        dir: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
pub enum LinkAction {
    /// Print robot N's key (derived from the station's master secret for that id alone, or its
    /// configured secret) for its flash or `robot-sim --key-file`; give it to that robot only.
    Key(LinkKeyArgs),
}

/// Arguments of `link key`.
#[derive(Debug, clap::Args)]
pub struct LinkKeyArgs {
    /// The robot id (one of robots.ids).
    #[arg(long)]
    pub id: u16,
    /// The station's configuration file (e.g. config/lab.toml), layered over the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override a key: --set station.data_root="/srv/swarmlab" (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Subcommand)]
pub enum ConfigAction {
    /// Validate a configuration file and print every problem with its key.
    Check { file: PathBuf },
}

#[derive(Debug, Subcommand)]
pub enum CalibrateAction {
    /// Camera intrinsics and distortion from a directory of board images, written as JSON.
    Intrinsics(IntrinsicsArgs),
    /// Motor trim and gain of one robot: starts the station (with its configured simulated
    /// robots), spins each wheel, measures it with the camera, stores the fit on the robot,
    /// saves it under `<data_root>/calibration/` and prints it as JSON.
    Motors(MotorsArgs),
}

/// Arguments of `calibrate motors`.
#[derive(Debug, clap::Args)]
pub struct MotorsArgs {
    /// The robot id (one of robots.ids).
    #[arg(long)]
    pub robot: u16,
    /// Override a key: --set robots.sim_trim_us=[[20,-10],...] (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Raw servo pulses to spin each wheel at, us (some below, some above 1500).
    #[arg(long, value_delimiter = ',', default_values_t = [1300u16, 1380, 1440, 1560, 1620, 1700])]
    pub pulses: Vec<u16>,
    /// Length of each spin, ms.
    #[arg(long, default_value_t = 1500)]
    pub duration_ms: u32,
    /// Rest after each spin, ms.
    #[arg(long, default_value_t = 300)]
    pub settle_ms: u32,
    /// Measure and fit only; do not send the fit to the robot.
    #[arg(long)]
    pub no_store: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BoardArg {
    Chessboard,
    Charuco,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SamplingArg {
    Auto,
    Cubic,
    Linear,
}

impl From<SamplingArg> for swarmlab::continuum::Sampling {
    fn from(a: SamplingArg) -> Self {
        match a {
            SamplingArg::Auto => Self::Auto,
            SamplingArg::Cubic => Self::Cubic,
            SamplingArg::Linear => Self::Linear,
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum InteractionArg {
    Auto,
    Pairwise,
    Mesh,
    None,
}

impl From<InteractionArg> for swarmlab::continuum::InteractionMethod {
    fn from(a: InteractionArg) -> Self {
        match a {
            InteractionArg::Auto => Self::Auto,
            InteractionArg::Pairwise => Self::Pairwise,
            InteractionArg::Mesh => Self::Mesh,
            InteractionArg::None => Self::None,
        }
    }
}

/// Arguments of `calibrate intrinsics`.
#[derive(Debug, clap::Args)]
pub struct IntrinsicsArgs {
    /// Directory of images (png, jpg, bmp, tif, pgm) of the board in varied poses.
    #[arg(long)]
    pub images: PathBuf,
    #[arg(long, value_enum)]
    pub board: BoardArg,
    /// Chessboard: inner corners per row; ChArUco: squares per row.
    #[arg(long, default_value_t = 9)]
    pub cols: i32,
    /// Chessboard: inner corners per column; ChArUco: squares per column.
    #[arg(long, default_value_t = 6)]
    pub rows: i32,
    /// Side of a board square, metres.
    #[arg(long, default_value_t = 0.025)]
    pub square_m: f64,
    /// ChArUco: side of a marker, metres.
    #[arg(long, default_value_t = 0.018)]
    pub marker_m: f64,
    /// ChArUco: ArUco dictionary.
    #[arg(long, default_value = "4x4_50")]
    pub dictionary: String,
    /// Output JSON (the vision config's intrinsics_file).
    #[arg(long)]
    pub out: PathBuf,
}

/// A finite, positive number of seconds or milliseconds.
fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 86_400.0 => Ok(v),
        _ => Err(format!("`{s}` is not a positive number up to 86400")),
    }
}

/// Arguments of `bench`.
#[derive(Debug, clap::Args)]
pub struct BenchCmd {
    #[arg(long, default_value_t = 2)]
    pub dim: usize,
    #[arg(long, default_value_t = 200)]
    pub mesh: usize,
    #[arg(long, default_value_t = 100)]
    pub agents: usize,
    #[arg(long, default_value_t = 200)]
    pub ticks: usize,
    #[arg(long, value_enum, default_value_t = InteractionArg::Auto)]
    pub interaction: InteractionArg,
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// KDE bandwidth sigma (default: `density.bandwidth` of config/default.toml, what a trial
    /// runs with).
    #[arg(long)]
    pub bandwidth: Option<f64>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Pace the ticks at this period, as the station's clock does (default: back to back).
    #[arg(long, value_name = "MS")]
    pub period_ms: Option<f64>,
    /// With --period-ms: recompute the last tick this many microseconds before each deadline
    /// and spin until it, as the station's controller does (`station.realtime.warm_us`).
    #[arg(long, value_name = "US", default_value_t = 0)]
    pub warm_us: u64,
    /// Instead of control ticks, probe the host's real-time jitter for this many seconds
    /// (a fixed workload every 50 ms; no station code involved).
    #[arg(long, value_name = "SECONDS", value_parser = positive_seconds)]
    pub host_jitter: Option<f64>,
    /// Milliseconds of fixed work per period for `--host-jitter`.
    #[arg(long, default_value_t = 2.0, value_parser = positive_seconds)]
    pub work_ms: f64,
    /// How U is sampled at the agents (`control.sampling`; `auto`, the default, picks linear or
    /// cubic for the grid and bandwidth, and the report names the one it picked).
    #[arg(long, value_enum, default_value_t = SamplingArg::Auto)]
    pub sampling: SamplingArg,
    /// Run `--host-jitter` under SCHED_FIFO at this priority (1..=99) with memory locked,
    /// as `[station.realtime]` runs the station (best effort: refusals are reported).
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(u8).range(1..=99))]
    pub realtime_priority: Option<u8>,
}

/// Arguments of `serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Scenario TOML of the first trial, layered over config/default.toml.
    pub scenario: Option<PathBuf>,
    /// Override a key: --set station.mode=lockstep (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// HTTP address of the API and dashboard (default 127.0.0.1:8080, or $SWARMLAB_BIND).
    #[arg(long)]
    pub bind: Option<std::net::SocketAddr>,
    /// The scenario presets offered by the API.
    #[arg(long, default_value = "config/scenarios")]
    pub scenarios: PathBuf,
    /// Do not start a trial; wait for one from the API.
    #[arg(long)]
    pub idle: bool,
    /// Camera source, overriding camera.source (all but `simulated` need `--features vision`).
    #[arg(long, value_enum)]
    pub camera: Option<swarmlab::config::CameraSource>,
}

/// Arguments of `robot-sim`.
#[derive(Debug, clap::Args)]
#[command(after_help = ROBOT_SIM_HELP)]
pub struct RobotSimArgs {
    /// The robot's id (one of the station's robots.ids).
    #[arg(long)]
    pub id: u16,
    /// The station's robot port, HOST:PORT (station.listen).
    #[arg(long)]
    pub station: String,
    /// The station's pose port, HOST:PORT, where the robot publishes its true pose so that
    /// the station's simulated or synthetic camera observes it (default: the --station host,
    /// its port + 1, the station's default camera.pose_listen).
    #[arg(long, value_name = "HOST:PORT", conflicts_with = "no_poses")]
    pub poses: Option<String>,
    /// Publish no pose: the station must observe the robot otherwise (a camera, motion capture).
    #[arg(long)]
    pub no_poses: bool,
    /// Initial pose, metres and radians (default: the robot's initial pose in the
    /// configuration, robots.initial or the circle, where the station's own simulated robot
    /// would start).
    #[arg(long, allow_negative_numbers = true)]
    pub x: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub y: Option<f64>,
    #[arg(long, allow_negative_numbers = true)]
    pub theta: Option<f64>,
    /// Integrate each drive for one tick (lockstep) instead of by the wall clock.
    #[arg(long)]
    pub lockstep: bool,
    /// Multiplicative wheel speed noise (standard deviation).
    #[arg(long, default_value_t = 0.0)]
    pub wheel_noise: f64,
    /// Command latency, ms (wall-clock physics).
    #[arg(long, default_value_t = 0)]
    pub latency_ms: u64,
    /// The simulated servos' true imperfection: trim (us, within +-200) and gain (0.2..=5)
    /// of the left and right wheel, as the firmware defines them (what `calibrate motors`
    /// should recover).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub left_trim_us: f64,
    #[arg(long, default_value_t = 1.0)]
    pub left_gain: f64,
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub right_trim_us: f64,
    #[arg(long, default_value_t = 1.0)]
    pub right_gain: f64,
    /// File holding this robot's key (`swarmlab link key --id N` on the station prints it);
    /// without it, $SWARMLAB_ROBOT_KEY, else a configured link.secrets.N or link.fleet_secret.
    #[arg(long, value_name = "FILE")]
    pub key_file: Option<PathBuf>,
}

/// The end of `robot-sim --help`.
const ROBOT_SIM_HELP: &str = "\
How it works: the robot runs the firmware's robot core (link state machine, command watchdog,
wheel mixing) against simulated servos and unicycle physics, and connects to the station's
robot port (--station) as a real robot does. A real robot is seen by the overhead camera; a
simulated one is not, so robot-sim also publishes its true pose on the station's pose port
(--poses, default the station's port + 1), authenticated with the robot's key. The station's
simulated or synthetic camera observes it there with the configured noise, latency and drops,
exactly as it observes the station's own simulated robots. With a real camera the station
takes no pose streams.

Key: the robot's link secret, from link.fleet_secret / link.secrets (SWARMLAB__LINK__*
environment variables) or the station's generated secret file (link.secret_file, default
<station.data_root>/fleet_secret) on the same machine.

Examples:
  swarmlab serve --set station.spawn_sim_robots=false     # the station, no robots of its own
  swarmlab robot-sim --id 1 --station 127.0.0.1:7400     # one robot (ids 1..4 by default)
  swarmlab robot-sim --id 2 --station 10.0.0.5:7400 --poses 10.0.0.5:7401

A connected robot the camera does not see is reported (observed: false, robot_unobserved) and,
after camera.stall_timeout_ms, handled by camera.stall_policy. See docs/deployment.md.";
