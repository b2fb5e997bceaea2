//! What robot links report to whoever runs the trial: the link event messages and
//! [`LinkEvents`], the recipients they go to (the link never names the trial's actor type).

use actix::prelude::*;
use swarmlab_protocol::{Hello, RejectReason, Telemetry};

use super::commands::LinkAddr;

/// A robot finished its (authenticated) handshake.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RobotConnected {
    pub robot_id: u16,
    pub conn_id: u64,
    pub hello: Hello,
    pub link: LinkAddr,
}

/// A robot's connection ended.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RobotDisconnected {
    pub robot_id: u16,
    pub conn_id: u64,
    pub reason: String,
}

/// Telemetry of a robot. `ack_seq` is already that of the current drive epoch (0 for an ack of
/// an older one); values outside [`swarmlab_protocol::plausible`] arrive as NaN (unknown).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct RobotTelemetry {
    pub robot_id: u16,
    pub conn_id: u64,
    pub telemetry: Telemetry,
    /// Last measured round-trip time, microseconds.
    pub rtt_us: Option<f64>,
}

/// A connection or handshake was refused (already counted and logged by the link).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct LinkRejected {
    pub robot_id: Option<u16>,
    pub reason: RejectReason,
}

/// A line from a robot was rejected (malformed, oversized, unexpected, failed integrity).
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct LinkRxError {
    pub robot_id: Option<u16>,
    pub error: String,
}

/// Where links send their events.
#[derive(Debug, Clone)]
pub struct LinkEvents {
    pub connected: Recipient<RobotConnected>,
    pub disconnected: Recipient<RobotDisconnected>,
    pub telemetry: Recipient<RobotTelemetry>,
    pub rejected: Recipient<LinkRejected>,
    pub rx_error: Recipient<LinkRxError>,
}

impl LinkEvents {
    /// All events to one actor.
    pub fn to<A>(addr: &Addr<A>) -> Self
    where
        A: Actor<Context = Context<A>>
            + Handler<RobotConnected>
            + Handler<RobotDisconnected>
            + Handler<RobotTelemetry>
            + Handler<LinkRejected>
            + Handler<LinkRxError>,
    {
        Self {
            connected: addr.clone().recipient(),
            disconnected: addr.clone().recipient(),
            telemetry: addr.clone().recipient(),
            rejected: addr.clone().recipient(),
            rx_error: addr.clone().recipient(),
        }
    }
}
