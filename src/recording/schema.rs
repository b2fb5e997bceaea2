//! The recording schema: one row type per CSV file, shared by the station's recorder, headless
//! trials, `trial check` and the replay API. docs/recordings.md documents every column; the
//! header of each file is the field list of its row type (checked by the tests below).
//!
//! Numbers are rounded before they are written (times to 0.1 ms of virtual time, positions to
//! a micrometre, errors to 9 significant digits) so that files stay compact and lockstep runs
//! are byte-identical.

use serde::{Deserialize, Serialize};

/// `metrics.csv`, one row per tick.
pub(crate) const METRICS: &str = "metrics.csv";
/// `positions.csv`, one row per agent, robot and reference every `positions_every` ticks.
pub(crate) const POSITIONS: &str = "positions.csv";
/// `commands.csv` (station only), one row per driven robot and tick.
pub(crate) const COMMANDS: &str = "commands.csv";
/// `timings.csv`, one row per tick (wall-clock figures, not deterministic).
pub(crate) const TIMINGS: &str = "timings.csv";
/// `telemetry.csv` (station only), one row per telemetry line received.
pub(crate) const TELEMETRY: &str = "telemetry.csv";
/// `events.jsonl`: deterministic events (start, stop, live changes, safety stops, ...).
pub(crate) const EVENTS: &str = "events.jsonl";
/// `links.jsonl` (station only): connection events, wall-clock dependent.
pub(crate) const LINKS: &str = "links.jsonl";
/// `config.toml`: the resolved configuration of the trial.
pub(crate) const CONFIG: &str = "config.toml";
/// `summary.json`: written when the trial ends.
pub(crate) const SUMMARY: &str = "summary.json";

/// Header of [`MetricsRow`].
pub(crate) const METRICS_HEADER: [&str; 6] = [
    "tick",
    "t",
    "l2_error_sq",
    "ebar_pct",
    "kl",
    "min_robot_distance_m",
];
/// Header of [`PositionRow`].
pub(crate) const POSITIONS_HEADER: [&str; 8] = [
    "tick",
    "t",
    "kind",
    "index",
    "x_m",
    "y_m",
    "z_m",
    "theta_rad",
];
/// Header of [`CommandRow`].
pub(crate) const COMMANDS_HEADER: [&str; 8] = [
    "tick",
    "robot",
    "v_m_s",
    "omega_rad_s",
    "wheel_l",
    "wheel_r",
    "tracking_error_m",
    "clamped",
];
/// Header of [`TimingRow`].
pub(crate) const TIMINGS_HEADER: [&str; 5] = [
    "tick",
    "compute_us",
    "latency_us",
    "interval_us",
    "skipped_periods",
];
/// Header of [`TelemetryRow`].
pub(crate) const TELEMETRY_HEADER: [&str; 10] = [
    "tick",
    "robot",
    "ack_seq",
    "t_ms",
    "wheel_l",
    "wheel_r",
    "battery_v",
    "link_quality",
    "rx_errors",
    "rtt_us",
];

/// One tick's density-control metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    pub tick: u64,
    /// Virtual (nondimensional) time of the tick.
    pub t: f64,
    /// ||rho_d - rho||^2 (over the arena in the station, the whole domain headless).
    pub l2_error_sq: f64,
    /// E(t), percent of its running maximum.
    pub ebar_pct: f64,
    pub kl: f64,
    /// Closest pair of robots in the swarm so far (empty: fewer than two robots).
    #[serde(default)]
    pub min_robot_distance_m: Option<f64>,
}

impl MetricsRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            t: decimals(self.t, 4),
            l2_error_sq: significant(self.l2_error_sq, 9),
            ebar_pct: decimals(self.ebar_pct, 6),
            kl: significant(self.kl, 9),
            min_robot_distance_m: self.min_robot_distance_m.map(|d| decimals(d, 6)),
            ..self
        }
    }
}

/// What a position row is.
pub mod kind {
    /// A virtual agent (`index`: its number).
    pub(crate) const AGENT: &str = "agent";
    /// A robot as estimated (`index`: robot id; with its heading).
    pub(crate) const ROBOT: &str = "robot";
    /// A robot's reference point (`index`: robot id).
    pub(crate) const REFERENCE: &str = "ref";
}

/// One point at a tick, in metres in the arena frame (headless trials map their domain
/// `[-pi, pi)^d` onto the configured arena; `z_m` only in 3-D, `y_m` empty in 1-D).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionRow<K = String> {
    pub tick: u64,
    pub t: f64,
    /// [`kind::AGENT`], [`kind::ROBOT`] or [`kind::REFERENCE`].
    pub kind: K,
    pub index: u32,
    pub x_m: f64,
    #[serde(default)]
    pub y_m: Option<f64>,
    #[serde(default)]
    pub(crate) z_m: Option<f64>,
    /// Robots only: heading, rad (unwrapped).
    #[serde(default)]
    pub(crate) theta_rad: Option<f64>,
}

impl<K> PositionRow<K> {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            t: decimals(self.t, 4),
            x_m: decimals(self.x_m, 6),
            y_m: self.y_m.map(|v| decimals(v, 6)),
            z_m: self.z_m.map(|v| decimals(v, 6)),
            theta_rad: self.theta_rad.map(|v| decimals(v, 5)),
            ..self
        }
    }
}

/// One robot's command and tracking state at a tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandRow {
    pub tick: u64,
    pub robot: u16,
    pub v_m_s: f64,
    pub(crate) omega_rad_s: f64,
    /// Wheel speed set-points, rad/s.
    pub(crate) wheel_l: f64,
    pub(crate) wheel_r: f64,
    pub(crate) tracking_error_m: f64,
    /// 1 when the safety layer changed or replaced the nominal command.
    pub(crate) clamped: u8,
}

impl CommandRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            v_m_s: decimals(self.v_m_s, 6),
            omega_rad_s: decimals(self.omega_rad_s, 6),
            wheel_l: decimals(self.wheel_l, 6),
            wheel_r: decimals(self.wheel_r, 6),
            tracking_error_m: decimals(self.tracking_error_m, 6),
            ..self
        }
    }
}

/// One tick's wall-clock figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimingRow {
    pub tick: u64,
    /// Controller compute (headless: the whole closed-loop step), microseconds.
    pub(crate) compute_us: f64,
    /// Station: the tick's deadline to its last robot command handed to the links, us.
    #[serde(default)]
    pub(crate) latency_us: Option<f64>,
    /// Station: wall time since the previous tick's deadline (empty for the first), us.
    #[serde(default)]
    pub(crate) interval_us: Option<f64>,
    /// Station, real time: periods skipped just before this tick (its step covered them).
    #[serde(default)]
    pub(crate) skipped_periods: Option<u64>,
}

impl TimingRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            compute_us: decimals(self.compute_us, 1),
            latency_us: self.latency_us.map(|v| decimals(v, 1)),
            interval_us: self.interval_us.map(|v| decimals(v, 1)),
            ..self
        }
    }
}

/// One telemetry line from a robot, with the tick it arrived in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TelemetryRow {
    pub tick: u64,
    pub robot: u16,
    /// The last drive command the robot applied.
    pub ack_seq: u32,
    /// The robot's clock, ms.
    pub t_ms: u64,
    /// Measured wheel speeds, rad/s.
    pub(crate) wheel_l: f64,
    pub(crate) wheel_r: f64,
    pub battery_v: f64,
    pub link_quality: u8,
    pub rx_errors: u32,
    /// Round trip of the last drive command, us (empty until measured).
    #[serde(default)]
    pub(crate) rtt_us: Option<f64>,
}

impl TelemetryRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            wheel_l: decimals(self.wheel_l, 4),
            wheel_r: decimals(self.wheel_r, 4),
            battery_v: decimals(self.battery_v, 3),
            rtt_us: self.rtt_us.map(f64::round),
            ..self
        }
    }
}

/// `x` rounded to `n` decimals (the nearest f64, which prints with at most `n` decimals).
pub(crate) fn decimals(x: f64, n: i32) -> f64 {
    if !x.is_finite() {
        return x;
    }
    let s = 10f64.powi(n);
    let r = (x * s).round() / s;
    if r.is_finite() {
        r
    } else {
        x
    }
}

/// `x` rounded to `n` significant digits.
pub(crate) fn significant(x: f64, n: usize) -> f64 {
    if !x.is_finite() || x == 0.0 {
        return x;
    }
    format!("{x:.*e}", n.saturating_sub(1)).parse().unwrap_or(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header a serde writer derives from the row type.
    fn derived<T: Serialize>(row: &T) -> String {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(row).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        text.lines().next().unwrap().to_string()
    }

    #[test]
    fn headers_are_the_row_types_fields() {
        let m = MetricsRow {
            tick: 0,
            t: 0.0,
            l2_error_sq: 0.0,
            ebar_pct: 0.0,
            kl: 0.0,
            min_robot_distance_m: None,
        };
        assert_eq!(derived(&m), METRICS_HEADER.join(","));
        let p = PositionRow {
            tick: 0,
            t: 0.0,
            kind: "agent",
            index: 0,
            x_m: 0.0,
            y_m: None,
            z_m: None,
            theta_rad: None,
        };
        assert_eq!(derived(&p), POSITIONS_HEADER.join(","));
        let c = CommandRow {
            tick: 0,
            robot: 0,
            v_m_s: 0.0,
            omega_rad_s: 0.0,
            wheel_l: 0.0,
            wheel_r: 0.0,
            tracking_error_m: 0.0,
            clamped: 0,
        };
        assert_eq!(derived(&c), COMMANDS_HEADER.join(","));
        let t = TimingRow {
            tick: 0,
            compute_us: 0.0,
            latency_us: None,
            interval_us: None,
            skipped_periods: None,
        };
        assert_eq!(derived(&t), TIMINGS_HEADER.join(","));
        let tl = TelemetryRow {
            tick: 0,
            robot: 0,
            ack_seq: 0,
            t_ms: 0,
            wheel_l: 0.0,
            wheel_r: 0.0,
            battery_v: 0.0,
            link_quality: 0,
            rx_errors: 0,
            rtt_us: None,
        };
        assert_eq!(derived(&tl), TELEMETRY_HEADER.join(","));
    }

    #[test]
    fn rounding_prints_short() {
        assert_eq!(decimals(0.123_456_789, 6).to_string(), "0.123457");
        assert_eq!(decimals(-1.25e-7, 6), -0.0);
        assert_eq!(
            significant(1.234_567_890_123e-5, 9).to_string(),
            "0.0000123456789"
        );
        assert!(decimals(f64::NAN, 3).is_nan());
        assert_eq!(significant(0.0, 9), 0.0);
    }
}
