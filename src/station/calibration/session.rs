//! One motor calibration session: the [`Sampler`] that follows the robot through the trial's
//! camera, and the [`Session`] that spins each wheel, turns the track into wheel speeds, fits
//! trim and gain, stores them on the robot and saves the record.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use actix::prelude::*;
use swarmlab_protocol::{Calibrate, CalibrationStored, StationToRobot, StoreCalibration, Wheel};
use tokio::sync::mpsc;

use super::{CalibrationError, CalibrationPlan, MotorCalibration, SpinRecord, StoredAck};
use crate::robotics::motor_fit::{fit_motors, FitSettings, MotorFit, SpinSample};
use crate::robotics::wheel_odometry::{wheel_travel, window_speed, TrackPoint};
use crate::station::camera::Observe;
use crate::station::estimator::{Estimator, TrackStatus};
use crate::station::link::{CalibrationReply, LinkAddr, SendCalibration};

/// Frames skipped at each end of a spin (servo start-up, link latency, frame timing), seconds.
const EDGE_S: f64 = 0.1;
/// Time allowed beyond a spin's duration for its report, and for `calibration_stored`.
const REPLY_GRACE: Duration = Duration::from_secs(2);
/// Longest time at the start for the camera to find the robot.
const FIND_TIMEOUT: Duration = Duration::from_secs(2);

/// Captures frames from the trial's camera and follows one robot through an estimator of
/// its own (the trial's estimator code, its state kept apart from the trial's; no position
/// smoothing, so the track does not lag).
pub(super) struct Sampler {
    pub(super) robot: u16,
    pub(super) camera: Recipient<Observe>,
    pub(super) estimator: Estimator,
    pub(super) time_unit_s: f64,
    pub(super) origin: Instant,
    pub(super) period: Duration,
    pub(super) seq: u64,
    pub(super) track: Vec<TrackPoint>,
    pub(super) unseen: usize,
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
            .send(Observe {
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
pub(super) struct Session {
    pub(super) robot: u16,
    pub(super) link: LinkAddr,
    pub(super) plan: CalibrationPlan,
    pub(super) sampler: Sampler,
    pub(super) wheel_radius_m: f64,
    pub(super) axle_length_m: f64,
    pub(super) dir: PathBuf,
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

    /// The whole calibration: find the robot, spin each wheel at each pulse, fit the motors
    /// from the camera's track, store the fit on the robot (if asked), save the result file.
    pub(super) async fn run(mut self) -> Result<MotorCalibration, CalibrationError> {
        let (tx, mut rx) = mpsc::channel(16);
        self.find().await?;
        let runs = self.spin_all(&tx, &mut rx).await?;
        let track = std::mem::take(&mut self.sampler.track);
        let (samples, spins) = self.measure(&track, runs)?;
        let fit = fit_motors(
            &samples,
            &FitSettings::firmware_defaults(self.wheel_radius_m),
        )?;
        let stored = if self.plan.store {
            Some(self.store(&fit, &tx, &mut rx).await?)
        } else {
            None
        };
        self.save(fit, spins, track, stored)
    }

    /// Samples the camera until it has seen the robot three times.
    async fn find(&mut self) -> Result<(), CalibrationError> {
        let found = Instant::now() + FIND_TIMEOUT;
        while self.sampler.track.len() < 3 {
            if Instant::now() >= found {
                return Err(CalibrationError::NotSeen(self.robot));
            }
            self.sampler.run_for(self.sampler.period).await?;
        }
        Ok(())
    }

    /// Every spin of the plan, each wheel at each pulse, with the camera sampling meanwhile.
    async fn spin_all(
        &mut self,
        tx: &mpsc::Sender<CalibrationReply>,
        rx: &mut mpsc::Receiver<CalibrationReply>,
    ) -> Result<Vec<Spun>, CalibrationError> {
        let settle = Duration::from_millis(u64::from(self.plan.settle_ms));
        let mut runs = Vec::new();
        for wheel in [Wheel::Left, Wheel::Right] {
            for &pulse_us in &self.plan.pulses_us.clone() {
                runs.push(self.spin(wheel, pulse_us, tx, rx).await?);
                self.sampler.run_for(settle).await?;
            }
        }
        Ok(runs)
    }

    /// One spin: the command sent, the robot's report awaited and checked.
    async fn spin(
        &mut self,
        wheel: Wheel,
        pulse_us: u16,
        tx: &mpsc::Sender<CalibrationReply>,
        rx: &mut mpsc::Receiver<CalibrationReply>,
    ) -> Result<Spun, CalibrationError> {
        let spin = Duration::from_millis(u64::from(self.plan.duration_ms));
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
            .until_reply(rx, spin + REPLY_GRACE, "calibration_report")
            .await?;
        let reported_s = self.sampler.now_s();
        match r {
            CalibrationReply::Report(rep)
                if rep.wheel == wheel && rep.pulse_us == pulse_us && !rep.aborted =>
            {
                Ok(Spun {
                    wheel,
                    pulse_us,
                    duration_ms: rep.duration_ms,
                    sent_s,
                    reported_s,
                })
            }
            CalibrationReply::Report(rep) => Err(CalibrationError::UnexpectedReply {
                robot: self.robot,
                detail: format!(
                    "spin of the {} wheel at {pulse_us} us reported as {} wheel at {} us{}",
                    wheel_name(wheel),
                    wheel_name(rep.wheel),
                    rep.pulse_us,
                    if rep.aborted { ", aborted" } else { "" }
                ),
            }),
            other => Err(self.refused(other)),
        }
    }

    /// Each spin's wheel speed from the track, over the spin's window less its edges.
    fn measure(
        &self,
        track: &[TrackPoint],
        runs: Vec<Spun>,
    ) -> Result<(Vec<SpinSample>, Vec<SpinRecord>), CalibrationError> {
        let travel = wheel_travel(track, self.axle_length_m)?;
        let mut spins = Vec::new();
        let mut samples = Vec::new();
        for r in runs {
            let d = f64::from(r.duration_ms) / 1000.0;
            // the spin began between sending and (report - duration): skip that slack
            let slack = (r.reported_s - r.sent_s - d).max(0.0);
            let window_s = [r.sent_s + slack + EDGE_S, r.sent_s + d - EDGE_S];
            let v = window_speed(track, &travel, window_s[0], window_s[1])?;
            let len = window_s[1] - window_s[0];
            let w = r.wheel.index();
            samples.push(SpinSample {
                wheel: r.wheel,
                pulse_us: r.pulse_us,
                duration_s: len,
                travel_m: v[w] * len,
            });
            spins.push(SpinRecord {
                wheel: r.wheel,
                pulse_us: r.pulse_us,
                duration_ms: r.duration_ms,
                sent_s: r.sent_s,
                reported_s: r.reported_s,
                window_s,
                wheel_speed_m_s: v,
                speed_rad_s: v[w] / self.wheel_radius_m,
            });
        }
        Ok((samples, spins))
    }

    /// Stores the fitted trims on the robot and returns what it acknowledged.
    async fn store(
        &mut self,
        fit: &MotorFit,
        tx: &mpsc::Sender<CalibrationReply>,
        rx: &mut mpsc::Receiver<CalibrationReply>,
    ) -> Result<StoredAck, CalibrationError> {
        self.link.calibration(SendCalibration {
            msg: StationToRobot::StoreCalibration(StoreCalibration {
                left: fit.left.trim(),
                right: fit.right.trim(),
            }),
            replies: tx.clone(),
        });
        let ack = |s: CalibrationStored, ok: bool| StoredAck {
            ok,
            left: [s.left.trim_us, s.left.gain],
            right: [s.right.trim_us, s.right.gain],
        };
        match self
            .sampler
            .until_reply(rx, REPLY_GRACE, "calibration_stored")
            .await?
        {
            CalibrationReply::Stored(s) => {
                let ok = s.ok;
                Ok(ack(s, ok))
            }
            // the robot answers a refused store with an error line, then calibration_stored
            CalibrationReply::Error(_) => match self
                .sampler
                .until_reply(rx, REPLY_GRACE, "calibration_stored")
                .await?
            {
                CalibrationReply::Stored(s) => Ok(ack(s, false)),
                other => Err(self.refused(other)),
            },
            other => Err(self.refused(other)),
        }
    }

    /// Writes the result file; a store the robot refused is an error naming it.
    fn save(
        &self,
        fit: MotorFit,
        spins: Vec<SpinRecord>,
        track: Vec<TrackPoint>,
        stored: Option<StoredAck>,
    ) -> Result<MotorCalibration, CalibrationError> {
        let robot = self.robot;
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

/// One spin as the robot reported it, with the station's send and report times (s).
struct Spun {
    wheel: Wheel,
    pulse_us: u16,
    duration_ms: u32,
    sent_s: f64,
    reported_s: f64,
}
