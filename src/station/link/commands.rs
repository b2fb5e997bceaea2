//! What the station asks of a robot link: drive, stop, calibration traffic, and the end of a
//! connection replaced by a newer one of the same robot.

use actix::prelude::*;
use swarmlab_protocol::{
    bounded, CalibrationReport, CalibrationStored, Drive, ErrorReport, Reject, RejectReason,
    StationToRobot,
};
use tokio::sync::mpsc;

use super::session::RobotLink;

/// Send a drive command. Its `seq` is the trial's (tick + 1); the link sets `epoch`.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct SendDrive(pub Drive);

/// Stop the robot's wheels now.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct SendStop;

/// Calibration traffic (`calibration.rs`): send `msg` (`calibrate`, `store_calibration`, `stop`)
/// and route this robot's calibration replies and error lines to `replies` from now on (a
/// bounded queue; a reply that does not fit is dropped, the session then times out).
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct SendCalibration {
    pub msg: StationToRobot,
    pub replies: mpsc::Sender<CalibrationReply>,
}

/// What a robot answered during a calibration session.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationReply {
    Report(CalibrationReport),
    Stored(CalibrationStored),
    Error(ErrorReport),
    /// The connection ended.
    Disconnected,
}

/// A newer authenticated connection with the same id replaced this one: reject and close.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct Replaced;

impl Handler<SendDrive> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: SendDrive, _: &mut Context<Self>) {
        if self.robot_id().is_some() {
            let mut d = msg.0;
            d.epoch = self.epoch.stamp(d.seq);
            self.send(&StationToRobot::Drive(d));
        }
    }
}

impl Handler<SendStop> for RobotLink {
    type Result = ();
    fn handle(&mut self, _: SendStop, _: &mut Context<Self>) {
        if self.robot_id().is_some() {
            self.send(&StationToRobot::Stop);
        }
    }
}

impl Handler<SendCalibration> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: SendCalibration, _: &mut Context<Self>) {
        if self.robot_id().is_none() {
            let _ = msg.replies.try_send(CalibrationReply::Disconnected);
            return;
        }
        self.calibration = Some(msg.replies);
        self.send(&msg.msg);
    }
}

impl Handler<Replaced> for RobotLink {
    type Result = ();
    fn handle(&mut self, _: Replaced, ctx: &mut Context<Self>) {
        // the trial already knows (and counted it): no disconnect is reported
        self.send(&StationToRobot::Reject(Reject {
            reason: RejectReason::Replaced,
            detail: bounded("replaced by a newer connection"),
        }));
        self.quiet_close(ctx);
    }
}
