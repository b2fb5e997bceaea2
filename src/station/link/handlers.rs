//! The robot link's handlers of the station's commands (drive, stop, calibration traffic,
//! replaced by a newer connection).

use actix::prelude::*;
use swarmlab_protocol::{bounded, Reject, RejectReason, StationToRobot};

use super::commands::{CalibrationReply, Replaced, SendCalibration, SendDrive, SendStop};
use super::session::RobotLink;

impl Handler<SendDrive> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: SendDrive, _: &mut Context<Self>) {
        if self.robot_id().is_some() {
            let mut d = msg.drive;
            d.epoch = self.epoch.stamp(d.seq);
            self.send_with_receipt(&StationToRobot::Drive(d), msg.receipt);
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
