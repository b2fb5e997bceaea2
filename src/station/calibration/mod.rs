//! Station side of the motor calibration routine, with its message [`CalibrateMotors`] to the
//! trial supervisor: for one connected robot while no trial runs, spin each wheel at a plan of
//! raw pulses on both sides of stop (`calibrate`, wait for `calibration_report`, settle),
//! watching the robot through the trial's camera and the same estimator code the trial uses;
//! turn the camera track into wheel travel ([`crate::robotics::wheel_odometry`]), fit trim and
//! gain ([`crate::robotics::motor_fit`]), send `store_calibration` and check
//! `calibration_stored`; save everything as JSON under
//! `<data_root>/calibration/robot-<id>-<stamp>.json`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use actix::prelude::*;
use serde::{Deserialize, Serialize};
use swarmlab_protocol::{Wheel, MAX_CALIBRATION_MS, PULSE_RANGE_US};

use super::estimator::Estimator;
use super::trial::safety::Motion;
use super::trial::{Lifecycle, Supervisor};
use crate::config::CameraConfig;
use crate::robotics::motor_fit::{FitError, MotorFit};
use crate::robotics::wheel_odometry::{OdometryError, TrackPoint};

mod session;
use session::{Sampler, Session};

/// What to spin: every pulse on each wheel (left first), each for `duration_ms`, then
/// `settle_ms` of rest. Unknown keys are refused (it is also the API's request body).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationPlan {
    /// Raw servo pulses, microseconds (1000..=2000), with some below and some above 1500.
    pub pulses_us: Vec<u16>,
    /// Length of each spin, ms (600..=10000).
    pub duration_ms: u32,
    /// Rest after each spin, ms (100..=5000).
    pub settle_ms: u32,
    /// Send the fit to the robot (`store_calibration`); false only measures.
    pub store: bool,
}

impl Default for CalibrationPlan {
    fn default() -> Self {
        Self {
            pulses_us: vec![1300, 1380, 1440, 1560, 1620, 1700],
            duration_ms: 1500,
            settle_ms: 300,
            store: true,
        }
    }
}

impl CalibrationPlan {
    /// Checks the plan; the error names the field.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        let bad = |field: &'static str, reason: String| CalibrationError::BadPlan { field, reason };
        if self.pulses_us.len() < 3 || self.pulses_us.len() > 20 {
            return Err(bad(
                "pulses_us",
                format!("needs 3 to 20 pulses, got {}", self.pulses_us.len()),
            ));
        }
        if let Some(p) = self.pulses_us.iter().find(|p| !PULSE_RANGE_US.contains(p)) {
            return Err(bad(
                "pulses_us",
                format!("{p} us is outside {PULSE_RANGE_US:?}"),
            ));
        }
        if !(self.pulses_us.iter().any(|p| *p < 1500) && self.pulses_us.iter().any(|p| *p > 1500)) {
            return Err(bad(
                "pulses_us",
                "needs pulses both below and above 1500 us".into(),
            ));
        }
        if !(600..=MAX_CALIBRATION_MS).contains(&self.duration_ms) {
            return Err(bad(
                "duration_ms",
                format!(
                    "must be in 600..={MAX_CALIBRATION_MS}, got {}",
                    self.duration_ms
                ),
            ));
        }
        if !(100..=5000).contains(&self.settle_ms) {
            return Err(bad(
                "settle_ms",
                format!("must be in 100..=5000, got {}", self.settle_ms),
            ));
        }
        Ok(())
    }
}

/// Calibrate robot `robot_id`'s motors (refused while a trial starts or runs).
#[derive(Debug, Clone, Message)]
#[rtype(result = "Result<MotorCalibration, CalibrationError>")]
pub struct CalibrateMotors {
    pub robot_id: u16,
    pub plan: CalibrationPlan,
}

/// Why a calibration did not complete.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("a trial is {0}: calibrate when no trial runs")]
    TrialRunning(&'static str),
    /// The safety latches refuse it (the e-stop is latched, or the robot is held).
    #[error("{0}")]
    Refused(String),
    #[error("robot {0} is not configured (robots.ids)")]
    UnknownRobot(u16),
    #[error("robot {0} is not connected")]
    NotConnected(u16),
    #[error("a calibration of robot {0} is already running")]
    Busy(u16),
    #[error("plan: {field}: {reason}")]
    BadPlan { field: &'static str, reason: String },
    #[error("robot {0} disconnected during the calibration")]
    Disconnected(u16),
    #[error("robot {robot}: no {what} within {after_ms} ms")]
    Timeout {
        robot: u16,
        what: &'static str,
        after_ms: u64,
    },
    #[error("robot {robot} refused: {detail}")]
    Robot { robot: u16, detail: String },
    #[error("robot {robot}: {detail}")]
    UnexpectedReply { robot: u16, detail: String },
    #[error("the camera does not see robot {0}")]
    NotSeen(u16),
    #[error("measurement: {0}")]
    Odometry(#[from] OdometryError),
    #[error("fit: {0}")]
    Fit(#[from] FitError),
    #[error("robot {robot} did not accept the calibration (kept trim/gain {left:?} / {right:?}); measurements in {file}")]
    NotStored {
        robot: u16,
        left: (f32, f32),
        right: (f32, f32),
        file: PathBuf,
    },
    #[error("cannot write {path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("station unavailable: {0}")]
    Mailbox(String),
}

/// One spin as run and measured.
#[derive(Debug, Clone, Serialize)]
pub struct SpinRecord {
    pub wheel: Wheel,
    pub pulse_us: u16,
    pub duration_ms: u32,
    /// Station time (s since the session started) the command went out and the report came.
    pub sent_s: f64,
    pub reported_s: f64,
    /// The window the speeds were measured over, seconds.
    pub window_s: [f64; 2],
    /// Mean speed of each wheel's contact point over the window, `[left, right]`, m/s.
    pub wheel_speed_m_s: [f64; 2],
    /// The spinning wheel's speed, rad/s.
    pub speed_rad_s: f64,
}

/// The robot's answer to `store_calibration`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct StoredAck {
    pub ok: bool,
    pub left: [f32; 2],
    pub right: [f32; 2],
}

/// A completed calibration (also the saved JSON).
#[derive(Debug, Clone, Serialize)]
pub struct MotorCalibration {
    pub robot_id: u16,
    pub unix_ms: u128,
    pub plan: CalibrationPlan,
    pub wheel_radius_m: f64,
    pub axle_length_m: f64,
    pub fit: MotorFit,
    pub spins: Vec<SpinRecord>,
    /// Camera frames in which the robot was tracked, and frames without it.
    pub frames: usize,
    pub frames_unseen: usize,
    /// `None` when the plan said not to store.
    pub stored: Option<StoredAck>,
    /// The camera track (s, pose) the speeds came from.
    pub track: Vec<TrackPoint>,
    pub file: PathBuf,
}

/// Ask whether robot `id`'s motors may be calibrated now (the same checks the calibration
/// itself makes first), so a request is refused before a job is started for it.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<(), CalibrationError>")]
pub struct MayCalibrate(pub u16);

impl Supervisor {
    /// Why robot `id` may not be calibrated now: a trial is live, the e-stop is latched or
    /// the robot is held, it is unknown, another calibration runs, or it is not connected.
    fn may_calibrate(&self, id: u16) -> Result<(), CalibrationError> {
        match self.run.state {
            Lifecycle::Starting => return Err(CalibrationError::TrialRunning("starting")),
            Lifecycle::Running => return Err(CalibrationError::TrialRunning("running")),
            _ => {}
        }
        if !self.slots.iter().any(|s| s.id == id) {
            return Err(CalibrationError::UnknownRobot(id));
        }
        self.latches
            .may_move(Motion::Calibrate(id))
            .map_err(|e| CalibrationError::Refused(e.to_string()))?;
        if let Some(busy) = self.calibrating {
            return Err(CalibrationError::Busy(busy));
        }
        if !self.links.contains_key(&id) {
            return Err(CalibrationError::NotConnected(id));
        }
        Ok(())
    }
}

impl Handler<MayCalibrate> for Supervisor {
    type Result = Result<(), CalibrationError>;
    fn handle(&mut self, m: MayCalibrate, _: &mut Context<Self>) -> Self::Result {
        self.may_calibrate(m.0)
    }
}

impl Handler<CalibrateMotors> for Supervisor {
    type Result = ResponseActFuture<Self, Result<MotorCalibration, CalibrationError>>;

    fn handle(&mut self, msg: CalibrateMotors, _: &mut Context<Self>) -> Self::Result {
        let id = msg.robot_id;
        let refuse = |e| Box::pin(fut::ready(Err(e))) as Self::Result;
        if let Err(e) = self.may_calibrate(id) {
            return refuse(e);
        }
        let Some(link) = self.links.get(&id).map(|l| l.addr.clone()) else {
            return refuse(CalibrationError::NotConnected(id));
        };
        if let Err(e) = msg.plan.validate() {
            return refuse(e);
        }
        let camera_cfg = CameraConfig {
            alpha: 1.0,
            beta: 0.0,
            ..self.cfg.camera.clone()
        };
        let session = Session {
            robot: id,
            link,
            plan: msg.plan,
            sampler: Sampler {
                robot: id,
                camera: self.camera.clone(),
                estimator: Estimator::new(camera_cfg, self.time_unit_s),
                time_unit_s: self.time_unit_s,
                origin: Instant::now(),
                period: Duration::from_secs_f64(1.0 / self.cfg.station.tick_hz),
                seq: 0,
                track: Vec::new(),
                unseen: 0,
            },
            wheel_radius_m: self.cfg.robots.wheel_radius_m,
            axle_length_m: self.cfg.robots.axle_length_m,
            dir: PathBuf::from(&self.cfg.station.data_root).join("calibration"),
        };
        self.calibrating = Some(id);
        tracing::info!(robot = id, "motor calibration started");
        Box::pin(session.run().into_actor(self).map(move |res, act, _| {
            act.calibrating = None;
            match &res {
                Ok(r) => tracing::info!(
                    robot = id,
                    left_trim_us = r.fit.left.trim_us,
                    left_gain = r.fit.left.gain,
                    right_trim_us = r.fit.right.trim_us,
                    right_gain = r.fit.right.gain,
                    "motor calibration done"
                ),
                Err(e) => tracing::warn!(robot = id, error = %e, "motor calibration failed"),
            }
            res
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_validation_names_the_field() {
        assert!(CalibrationPlan::default().validate().is_ok());
        let bad = |f: fn(&mut CalibrationPlan)| {
            let mut p = CalibrationPlan::default();
            f(&mut p);
            match p.validate() {
                Err(CalibrationError::BadPlan { field, .. }) => field,
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(bad(|p| p.pulses_us = vec![1400, 1600]), "pulses_us");
        assert_eq!(bad(|p| p.pulses_us = vec![1600, 1700, 1800]), "pulses_us");
        assert_eq!(bad(|p| p.pulses_us[0] = 999), "pulses_us");
        assert_eq!(bad(|p| p.duration_ms = 0), "duration_ms");
        assert_eq!(
            bad(|p| p.duration_ms = MAX_CALIBRATION_MS + 1),
            "duration_ms"
        );
        assert_eq!(bad(|p| p.settle_ms = 10), "settle_ms");
        let e: Result<CalibrationPlan, _> = serde_json::from_str(r#"{"pulse": [1500]}"#);
        assert!(e.unwrap_err().to_string().contains("unknown field"));
    }
}
