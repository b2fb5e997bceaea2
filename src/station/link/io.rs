//! Socket glue of a robot link: the writer task (bounded queue, a stalled peer is given up
//! after [`WRITE_STALL`]) and the reader task (line framing, waits for the link actor instead
//! of dropping lines, a line budget against floods). Both end with the link: the reader is
//! aborted when the actor stops, the writer when its queue closes, so the socket is released.

use std::time::{Duration, Instant};

use actix::prelude::*;
use swarmlab_protocol::{FrameError, LineFramer};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};
use tokio::sync::mpsc;

/// A write that makes no progress for this long ends the connection.
pub const WRITE_STALL: Duration = Duration::from_millis(500);
/// The reader waits at most this long for the link to take a line; longer is a flood.
pub const DELIVER_WAIT: Duration = Duration::from_secs(2);

/// A line (or framing error) from the socket reader.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct Incoming(pub Result<String, FrameError>);

/// The socket reader ended: the peer closed, or it sent more than its budget.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub enum ReaderEnded {
    Closed,
    /// More lines than the budget allows, or the link could not keep up for [`DELIVER_WAIT`].
    Flooded,
}

/// Token bucket of lines: `rate` per second, bursts of `4 * rate`.
#[derive(Debug)]
pub struct LineBudget {
    rate: f64,
    tokens: f64,
    at: Instant,
}

impl LineBudget {
    pub fn new(rate: u32) -> Self {
        let rate = f64::from(rate.max(1));
        Self {
            rate,
            tokens: 4.0 * rate,
            at: Instant::now(),
        }
    }

    /// Takes one line; false when over budget.
    pub fn take(&mut self, now: Instant) -> bool {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * self.rate).min(4.0 * self.rate);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// A line for the writer, with the receipt of a drive command (settled once written).
#[derive(Debug)]
pub struct Outgoing {
    pub line: String,
    pub receipt: Option<super::receipt::WriteReceipt>,
}

/// Writes queued lines until the queue closes or the peer stalls, then shuts the socket.
pub fn spawn_writer(
    mut wr: OwnedWriteHalf,
    mut rx: mpsc::Receiver<Outgoing>,
) -> tokio::task::JoinHandle<()> {
    actix_rt::spawn(async move {
        while let Some(out) = rx.recv().await {
            match tokio::time::timeout(WRITE_STALL, wr.write_all(out.line.as_bytes())).await {
                Ok(Ok(())) => {
                    if let Some(r) = out.receipt {
                        r.written(Instant::now());
                    }
                }
                _ => break,
            }
        }
        let _ = tokio::time::timeout(WRITE_STALL, wr.shutdown()).await;
    })
}

/// Reads lines and hands them to `link` one at a time (waiting for it, never dropping).
pub fn spawn_reader<A>(
    mut rd: OwnedReadHalf,
    link: Addr<A>,
    lines_per_s: u32,
) -> tokio::task::JoinHandle<()>
where
    A: Actor<Context = Context<A>> + Handler<Incoming> + Handler<ReaderEnded>,
{
    actix_rt::spawn(async move {
        let mut framer: LineFramer = LineFramer::new();
        let mut budget = LineBudget::new(lines_per_s);
        let mut buf = [0u8; 2048];
        let mut lines = Vec::new();
        let end = 'read: loop {
            match rd.read(&mut buf).await {
                Ok(0) | Err(_) => break 'read ReaderEnded::Closed,
                Ok(n) => {
                    framer.feed(&buf[..n], |ev| lines.push(ev.map(str::to_owned)));
                    for l in lines.drain(..) {
                        if !budget.take(Instant::now()) {
                            break 'read ReaderEnded::Flooded;
                        }
                        match tokio::time::timeout(DELIVER_WAIT, link.send(Incoming(l))).await {
                            Ok(Ok(())) => {}
                            // the link is gone: nothing more to read for
                            Ok(Err(_)) => break 'read ReaderEnded::Closed,
                            Err(_) => break 'read ReaderEnded::Flooded,
                        }
                    }
                }
            }
        };
        link.do_send(end);
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_budget_allows_bursts_then_the_rate() {
        let mut b = LineBudget::new(10);
        let t0 = Instant::now();
        assert_eq!((0..45).filter(|_| b.take(t0)).count(), 40);
        assert!(!b.take(t0));
        assert!(b.take(t0 + Duration::from_millis(110)));
        assert!(!b.take(t0 + Duration::from_millis(110)));
    }
}
