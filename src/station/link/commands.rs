//! What the station asks of a robot link: drive, stop, calibration traffic, and the end of a
//! connection replaced by a newer one of the same robot.

use actix::prelude::*;
use swarmlab_protocol::{CalibrationReport, CalibrationStored, Drive, ErrorReport, StationToRobot};
use tokio::sync::mpsc;

use super::receipt::WriteReceipt;

/// Send a drive command. Its `seq` is the trial's (tick + 1); the link sets `epoch`. The
/// receipt is settled when the line has been written to the socket (or dropped).
#[derive(Debug, Message)]
#[rtype(result = "()")]
pub struct SendDrive {
    pub drive: Drive,
    pub receipt: Option<WriteReceipt>,
}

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

/// What the station holds of a robot link: a recipient per command (the trial never names
/// the link's actor type).
#[derive(Debug, Clone)]
pub struct LinkAddr {
    drive: Recipient<SendDrive>,
    stop: Recipient<SendStop>,
    calibration: Recipient<SendCalibration>,
    replaced: Recipient<Replaced>,
}

impl LinkAddr {
    /// Every command to one actor.
    pub fn to<A>(addr: &Addr<A>) -> Self
    where
        A: Actor<Context = Context<A>>
            + Handler<SendDrive>
            + Handler<SendStop>
            + Handler<SendCalibration>
            + Handler<Replaced>,
    {
        Self {
            drive: addr.clone().recipient(),
            stop: addr.clone().recipient(),
            calibration: addr.clone().recipient(),
            replaced: addr.clone().recipient(),
        }
    }

    pub fn drive(&self, drive: Drive, receipt: Option<WriteReceipt>) {
        self.drive.do_send(SendDrive { drive, receipt });
    }

    pub fn stop(&self) {
        self.stop.do_send(SendStop);
    }

    /// Resolves once the link has queued the `stop` for its socket.
    pub fn stop_queued(&self) -> impl std::future::Future<Output = ()> + 'static {
        let stop = self.stop.clone();
        async move {
            let _ = stop.send(SendStop).await;
        }
    }

    pub fn calibration(&self, msg: SendCalibration) {
        self.calibration.do_send(msg);
    }

    pub fn replaced(&self) {
        self.replaced.do_send(Replaced);
    }
}
