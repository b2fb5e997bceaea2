//! The robot link: the listener, one actor per robot connection, admission of peers that have
//! not authenticated yet, socket glue, the master secret the per-robot keys derive from, and
//! the events links report. Rules and guarantees: docs/robot-link.md.
//!
//! | file | owns |
//! |---|---|
//! | [`server`] | [`Listener`]: accepts robot TCP connections |
//! | [`admission`] | unproven and pending connections, eviction, replayed hellos, refusal counters and logs |
//! | [`session`] | [`RobotLink`]: handshake, sealed lines, drive epochs, plausibility |
//! | [`commands`] | messages to a link: drive, stop, calibration, replaced; [`LinkAddr`] |
//! | [`handlers`] | the link's handlers of those messages |
//! | [`receipt`] | write receipts: a tick's commands counted until written to the sockets |
//! | [`epoch`] | drive epochs: a new trial on the same connection restarts `seq` |
//! | [`events`] | messages from links: [`LinkEvents`] (recipients, not the trial's type) |
//! | [`io`] | reader / writer tasks: framing, backpressure, flood budget, release of the socket |
//! | [`secret`] | the master secret file when none is configured; a robot's key |

pub mod admission;
pub mod commands;
pub mod epoch;
pub mod events;
mod handlers;
pub mod io;
pub mod receipt;
pub mod secret;
pub mod server;
pub mod session;

use std::sync::Arc;

pub use commands::{CalibrationReply, LinkAddr, Replaced, SendCalibration, SendDrive, SendStop};
pub use events::{
    LinkEvents, LinkRejected, LinkRxError, RobotConnected, RobotDisconnected, RobotTelemetry,
};
pub use receipt::{WriteReceipt, WriteTally};
pub use server::{GetListenAddr, Listener};
pub use session::RobotLink;

/// What links need from the station.
#[derive(Debug, Clone)]
pub struct LinkSettings {
    pub allowed: Vec<u16>,
    pub tick_hz: u16,
    pub queue: usize,
    /// Robot keys and connection limits (`[link]`); a station has a key for every robot here.
    pub link: crate::config::LinkConfig,
    /// Counters for `/metrics`.
    pub metrics: Arc<crate::obs::StationMetrics>,
    /// Where connections, telemetry, refusals and bad lines are reported.
    pub events: LinkEvents,
    /// The clock of the handshake, silence and probation deadlines.
    pub clock: crate::station::time::Clock,
}
