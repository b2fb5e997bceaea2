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
use swarmlab_protocol::{
    Calibrate, CalibrationStored, StationToRobot, StoreCalibration, Wheel, MAX_CALIBRATION_MS,
    PULSE_RANGE_US,
};
use tokio::sync::mpsc;

use super::camera::Capture;
use super::estimator::{Estimator, TrackStatus};
use super::link::{CalibrationReply, LinkAddr, SendCalibration};
use super::trial::{Trial, TrialState};
use crate::config::CameraConfig;
use crate::robotics::motor_fit::{fit_motors, FitError, FitSettings, MotorFit, SpinSample};
use crate::robotics::wheel_odometry::{wheel_travel, window_speed, OdometryError, TrackPoint};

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

/// Frames skipped at each end of a spin (servo start-up, link latency, frame timing), seconds.
const EDGE_S: f64 = 0.1;
/// Time allowed beyond a spin's duration for its report, and for `calibration_stored`.
const REPLY_GRACE: Duration = Duration::from_secs(2);
/// Longest time at the start for the camera to find the robot.
const FIND_TIMEOUT: Duration = Duration::from_secs(2);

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

/// Captures frames from the trial's camera and follows one robot through an estimator of
/// its own (the trial's estimator code, its state kept apart from the trial's; no position
/// smoothing, so the track does not lag).
struct Sampler {
    robot: u16,
    camera: Recipient<Capture>,
    estimator: Estimator,
    time_unit_s: f64,
    origin: Instant,
    period: Duration,
    seq: u64,
    track: Vec<TrackPoint>,
    unseen: usize,
}

impl Sampler {
    fn now_s(&self) -> f64 {
        self.origin.elapsed().as_secs_f64()
    }

    async fn frame(&mut self) -> Result<(), CalibrationError> {
        self.seq += 1;
        let t_s = self.now_s();
        let t = t_s / self.time_unit_s;
        let items = self
            .camera
            .send(Capture {
                seq: self.seq,
                t,
                expect: Default::default(),
            })
            .await
            .map_err(|e| CalibrationError::Mailbox(e.to_string()))?;
        let capture_s = items
            .iter()
            .find(|d| d.robot_id == self.robot)
            .map(|d| d.t_capture * self.time_unit_s);
        let est = self.estimator.update(t, &items);
        match (est.iter().find(|e| e.robot_id == self.robot), capture_s) {
            (Some(e), Some(ts)) if e.status == TrackStatus::Tracked && e.pose.is_finite() => {
                self.track.push(TrackPoint {
                    t_s: ts,
                    pose: e.pose,
                });
            }
            (Some(e), _) if e.status == TrackStatus::Lost => {
                return Err(CalibrationError::NotSeen(self.robot))
            }
            _ => self.unseen += 1,
        }
        Ok(())
    }

    /// Samples for `d`.
    async fn run_for(&mut self, d: Duration) -> Result<(), CalibrationError> {
        let end = Instant::now() + d;
        let mut tick = tokio::time::interval(self.period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        while Instant::now() < end {
            tick.tick().await;
            self.frame().await?;
        }
        Ok(())
    }

    /// Samples until the robot replies (or `timeout`).
    async fn until_reply(
        &mut self,
        rx: &mut mpsc::Receiver<CalibrationReply>,
        timeout: Duration,
        what: &'static str,
    ) -> Result<CalibrationReply, CalibrationError> {
        let end = Instant::now() + timeout;
        let mut tick = tokio::time::interval(self.period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                r = rx.recv() => return r.ok_or(CalibrationError::Disconnected(self.robot)),
                _ = tick.tick() => {
                    if Instant::now() >= end {
                        return Err(CalibrationError::Timeout {
                            robot: self.robot,
                            what,
                            after_ms: timeout.as_millis() as u64,
                        });
                    }
                    self.frame().await?;
                }
            }
        }
    }
}

/// Everything a session needs, taken from the trial.
struct Session {
    robot: u16,
    link: LinkAddr,
    plan: CalibrationPlan,
    sampler: Sampler,
    wheel_radius_m: f64,
    axle_length_m: f64,
    dir: PathBuf,
}

fn wheel_name(w: Wheel) -> &'static str {
    match w {
        Wheel::Left => "left",
        Wheel::Right => "right",
    }
}

impl Session {
    fn refused(&self, r: CalibrationReply) -> CalibrationError {
        match r {
            CalibrationReply::Disconnected => CalibrationError::Disconnected(self.robot),
            CalibrationReply::Error(e) => CalibrationError::Robot {
                robot: self.robot,
                detail: e.detail.as_str().to_string(),
            },
            other => CalibrationError::UnexpectedReply {
                robot: self.robot,
                detail: format!("unexpected {other:?}"),
            },
        }
    }

    async fn run(mut self) -> Result<MotorCalibration, CalibrationError> {
        let (tx, mut rx) = mpsc::channel(16);
        let robot = self.robot;
        // find the robot first
        let found = Instant::now() + FIND_TIMEOUT;
        while self.sampler.track.len() < 3 {
            if Instant::now() >= found {
                return Err(CalibrationError::NotSeen(robot));
            }
            self.sampler.run_for(self.sampler.period).await?;
        }
        let settle = Duration::from_millis(u64::from(self.plan.settle_ms));
        let spin = Duration::from_millis(u64::from(self.plan.duration_ms));
        let mut runs = Vec::new();
        for wheel in [Wheel::Left, Wheel::Right] {
            for &pulse_us in &self.plan.pulses_us.clone() {
                let cmd = Calibrate {
                    wheel,
                    pulse_us,
                    duration_ms: self.plan.duration_ms,
                };
                let sent_s = self.sampler.now_s();
                self.link.calibration(SendCalibration {
                    msg: StationToRobot::Calibrate(cmd),
                    replies: tx.clone(),
                });
                let r = self
                    .sampler
                    .until_reply(&mut rx, spin + REPLY_GRACE, "calibration_report")
                    .await?;
                let reported_s = self.sampler.now_s();
                match r {
                    CalibrationReply::Report(rep)
                        if rep.wheel == wheel && rep.pulse_us == pulse_us && !rep.aborted =>
                    {
                        runs.push((wheel, pulse_us, rep.duration_ms, sent_s, reported_s));
                    }
                    CalibrationReply::Report(rep) => {
                        return Err(CalibrationError::UnexpectedReply {
                            robot,
                            detail: format!(
                                "spin of the {} wheel at {pulse_us} us reported as {} wheel at {} us{}",
                                wheel_name(wheel),
                                wheel_name(rep.wheel),
                                rep.pulse_us,
                                if rep.aborted { ", aborted" } else { "" }
                            ),
                        })
                    }
                    other => return Err(self.refused(other)),
                }
                self.sampler.run_for(settle).await?;
            }
        }
        let track = std::mem::take(&mut self.sampler.track);
        let travel = wheel_travel(&track, self.axle_length_m)?;
        let mut spins = Vec::new();
        let mut samples = Vec::new();
        for (wheel, pulse_us, duration_ms, sent_s, reported_s) in runs {
            let d = f64::from(duration_ms) / 1000.0;
            // the spin began between sending and (report - duration): skip that slack
            let slack = (reported_s - sent_s - d).max(0.0);
            let window_s = [sent_s + slack + EDGE_S, sent_s + d - EDGE_S];
            let v = window_speed(&track, &travel, window_s[0], window_s[1])?;
            let len = window_s[1] - window_s[0];
            let w = wheel.index();
            samples.push(SpinSample {
                wheel,
                pulse_us,
                duration_s: len,
                travel_m: v[w] * len,
            });
            spins.push(SpinRecord {
                wheel,
                pulse_us,
                duration_ms,
                sent_s,
                reported_s,
                window_s,
                wheel_speed_m_s: v,
                speed_rad_s: v[w] / self.wheel_radius_m,
            });
        }
        let fit = fit_motors(
            &samples,
            &FitSettings::firmware_defaults(self.wheel_radius_m),
        )?;
        let stored = if self.plan.store {
            self.link.calibration(SendCalibration {
                msg: StationToRobot::StoreCalibration(StoreCalibration {
                    left: fit.left.trim(),
                    right: fit.right.trim(),
                }),
                replies: tx.clone(),
            });
            match self
                .sampler
                .until_reply(&mut rx, REPLY_GRACE, "calibration_stored")
                .await?
            {
                CalibrationReply::Stored(CalibrationStored { ok, left, right }) => {
                    Some(StoredAck {
                        ok,
                        left: [left.trim_us, left.gain],
                        right: [right.trim_us, right.gain],
                    })
                }
                // the robot answers a refused store with an error line, then calibration_stored
                CalibrationReply::Error(_) => match self
                    .sampler
                    .until_reply(&mut rx, REPLY_GRACE, "calibration_stored")
                    .await?
                {
                    CalibrationReply::Stored(s) => Some(StoredAck {
                        ok: false,
                        left: [s.left.trim_us, s.left.gain],
                        right: [s.right.trim_us, s.right.gain],
                    }),
                    other => return Err(self.refused(other)),
                },
                other => return Err(self.refused(other)),
            }
        } else {
            None
        };
        let unix_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let file = self.dir.join(format!("robot-{robot}-{unix_ms}.json"));
        let result = MotorCalibration {
            robot_id: robot,
            unix_ms,
            plan: self.plan.clone(),
            wheel_radius_m: self.wheel_radius_m,
            axle_length_m: self.axle_length_m,
            fit,
            spins,
            frames: track.len(),
            frames_unseen: self.sampler.unseen,
            stored,
            track,
            file: file.clone(),
        };
        let io = |reason: String| CalibrationError::Io {
            path: file.clone(),
            reason,
        };
        std::fs::create_dir_all(&self.dir).map_err(|e| io(e.to_string()))?;
        let json = serde_json::to_string_pretty(&result).map_err(|e| io(e.to_string()))?;
        std::fs::write(&file, json).map_err(|e| io(e.to_string()))?;
        if let Some(s) = stored.filter(|s| !s.ok) {
            return Err(CalibrationError::NotStored {
                robot,
                left: (s.left[0], s.left[1]),
                right: (s.right[0], s.right[1]),
                file,
            });
        }
        Ok(result)
    }
}

impl Handler<CalibrateMotors> for Trial {
    type Result = ResponseActFuture<Self, Result<MotorCalibration, CalibrationError>>;

    fn handle(&mut self, msg: CalibrateMotors, _: &mut Context<Self>) -> Self::Result {
        let id = msg.robot_id;
        let refuse = |e| Box::pin(fut::ready(Err(e))) as Self::Result;
        match self.state {
            TrialState::Starting => return refuse(CalibrationError::TrialRunning("starting")),
            TrialState::Running => return refuse(CalibrationError::TrialRunning("running")),
            _ => {}
        }
        if !self.slots.iter().any(|s| s.id == id) {
            return refuse(CalibrationError::UnknownRobot(id));
        }
        if let Some(busy) = self.calibrating {
            return refuse(CalibrationError::Busy(busy));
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
