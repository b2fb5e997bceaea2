//! Pose streams: how a robot's pose reaches the station over a channel of its own, apart from
//! the robot link (which carries only what a real robot sends).
//!
//! Two uses, one path. A `robot-sim` process (or container, or machine) publishes its
//! simulated robot's *true* pose, which the station writes into its
//! [`SimWorld`](super::SimWorld) so that the simulated and synthetic cameras observe it with
//! their noise, latency and drops exactly as they observe the station's own simulated robots. With `camera.source = "poses"` a
//! motion-capture bridge (OptiTrack, Vicon) publishes the poses it measures, and the poses
//! received are the camera's detections ([`super::poses::PoseCamera`]). The station listens on
//! `camera.pose_listen` ([`server::PoseServer`]); `robot-sim` publishes with
//! [`publisher::PosePublisher`]. A real camera (device, file, url) observes real robots, and
//! the station then takes no pose streams at all.
//!
//! Wire format: newline-delimited JSON, one object per line of at most [`MAX_LINE`] bytes.
//!
//! ```text
//! publisher -> station  {"type":"pose_hello","version":1,"robot_id":3,"nonce":"<32 hex>"}
//! station -> publisher  {"type":"challenge","nonce":"<32 hex>","proof":"<64 hex>"}
//!                       or {"type":"refused","reason":"..."} and the connection closes
//! publisher -> station  {"type":"auth","mac":"<64 hex>"}
//! station -> publisher  {"type":"welcome","role":"truth"|"detections"}\t1\t<tag>   (sealed)
//! publisher -> station  {"type":"pose","x_m":0.1,"y_m":-0.2,"theta":1.5,"applied_seq":42}\t1\t<tag>
//! ```
//!
//! Authentication is the robot link's mutual challenge-response and per-line seal
//! (`swarmlab_protocol::auth`, `swarmlab_protocol::secure`), keyed not with the robot's link
//! key itself but with [`stream_key`] = HMAC-SHA256(link key, `"swarmlab pose-stream v1 key"`
//! || id as big-endian u16): a pose stream's proofs are worthless on the robot link and the
//! link's on the pose stream. Whoever holds robot N's link key may publish robot N's pose,
//! nobody else, and one stream per robot: a newer authenticated stream replaces the older.
//! `applied_seq` (optional) is the last drive command whose motion the pose includes
//! (lockstep waits for it). Publishers send at least every [`HEARTBEAT`]; a stream silent for
//! [`SILENCE`] is closed, and the robot leaves the simulated world when its stream ends.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use serde::{Deserialize, Serialize};

pub mod publisher;
pub mod server;

/// Version of the pose stream's wire format, in `pose_hello`.
pub const VERSION: u8 = 1;
/// Longest line either side sends or accepts, bytes (newline included).
pub const MAX_LINE: usize = 512;
/// Lines of an authenticated stream that fail their seal or do not parse, before it is closed.
pub const BAD_LINE_BUDGET: u32 = 8;
/// A publisher sends its pose at least this often, changed or not.
pub const HEARTBEAT: Duration = Duration::from_millis(200);
/// An authenticated stream silent this long is closed.
pub const SILENCE: Duration = Duration::from_secs(2);
/// Farthest a published position may be from the arena's centre, metres.
pub const MAX_ABS_M: f64 = 1000.0;

const KEY_LABEL: &[u8] = b"swarmlab pose-stream v1 key";

/// What the station does with the poses of a stream (told to the publisher in `welcome`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseRole {
    /// The robot's true pose, observed by the simulated or synthetic camera.
    Truth,
    /// A measured pose, taken as the camera's detection (`camera.source = "poses"`).
    Detections,
}

/// A line from a publisher.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum PublisherLine {
    PoseHello {
        version: u8,
        robot_id: u16,
        nonce: String,
    },
    Auth {
        mac: String,
    },
    /// Arena coordinates: metres, radians.
    Pose {
        x_m: f64,
        y_m: f64,
        theta: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        applied_seq: Option<u32>,
    },
}

/// A line from the station.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum StationLine {
    Challenge { nonce: String, proof: String },
    Welcome { role: PoseRole },
    Refused { reason: String },
}

/// Why a pose stream could not be set up or ended.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseStreamError {
    #[error("{0}")]
    Io(String),
    #[error("refused by the station: {0}")]
    Refused(String),
    #[error("pose stream protocol: {0}")]
    Protocol(String),
    #[error("camera.pose_listen {addr}: {reason}")]
    Bind { addr: String, reason: String },
}

impl From<std::io::Error> for PoseStreamError {
    fn from(e: std::io::Error) -> Self {
        Self::Io(e.to_string())
    }
}

/// The key robot `id`'s pose stream is authenticated with, derived from its link key.
pub fn stream_key(link_key: &[u8], id: u16) -> [u8; 32] {
    // HMAC accepts keys of every length, so `mac_over` does not fail
    swarmlab_protocol::secure::mac_over(link_key, &[KEY_LABEL, &id.to_be_bytes()])
        .unwrap_or([0; 32])
}

/// The link key the station holds for robot `id`: the one function the pose stream's
/// authentication takes robot keys from, the same the robot link's handshake uses.
pub fn robot_link_key(link: &crate::config::LinkConfig, id: u16) -> Option<String> {
    link.key_for(id)
}

/// A line reader over a socket with a read timeout: keeps a partial line across timeouts.
#[derive(Debug)]
pub(crate) struct Lines {
    reader: BufReader<TcpStream>,
    buf: Vec<u8>,
}

/// One attempt to read a line.
#[derive(Debug, PartialEq)]
pub(crate) enum Read {
    Line(String),
    /// The read timed out; call again.
    Pending,
    Closed,
}

impl Lines {
    pub(crate) fn new(stream: TcpStream) -> Self {
        Self {
            reader: BufReader::with_capacity(MAX_LINE, stream),
            buf: Vec::with_capacity(MAX_LINE),
        }
    }

    /// The next line (without its newline), a timeout, or the end of the stream; a line over
    /// [`MAX_LINE`] bytes or not UTF-8 is an error.
    pub(crate) fn next(&mut self) -> Result<Read, PoseStreamError> {
        let limit = (MAX_LINE + 1).saturating_sub(self.buf.len()) as u64;
        let got = std::io::Read::take(&mut self.reader, limit).read_until(b'\n', &mut self.buf);
        match got {
            Ok(0) if self.buf.is_empty() => return Ok(Read::Closed),
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(Read::Pending)
            }
            Err(e) => return Err(e.into()),
        }
        if self.buf.last() != Some(&b'\n') {
            if self.buf.len() > MAX_LINE {
                return Err(PoseStreamError::Protocol(format!(
                    "a line longer than {MAX_LINE} bytes"
                )));
            }
            // closed in the middle of a line
            return Ok(Read::Closed);
        }
        self.buf.pop();
        let line = String::from_utf8(std::mem::take(&mut self.buf))
            .map_err(|_| PoseStreamError::Protocol("a line that is not UTF-8".into()))?;
        Ok(Read::Line(line))
    }

    pub(crate) fn stream(&self) -> &TcpStream {
        self.reader.get_ref()
    }
}

/// Writes `line` (JSON of `msg`) with `trailer` (a seal, or empty) and a newline.
pub(crate) fn write_line<T: Serialize>(
    mut w: &TcpStream,
    msg: &T,
    session: Option<&mut swarmlab_protocol::Session>,
) -> Result<(), PoseStreamError> {
    let json = serde_json::to_string(msg).map_err(|e| PoseStreamError::Protocol(e.to_string()))?;
    let mut line = json.clone();
    if let Some(s) = session {
        line.push_str(&s.seal(json.as_bytes()));
    }
    line.push('\n');
    w.write_all(line.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests;
