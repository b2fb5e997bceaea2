//! Host adapters (feature `std`): [`ByteStream`] over a non-blocking `std::net::TcpStream`, and
//! a [`Clock`] over `std::time::Instant`. Used by `swarmlab robot-sim` and the loopback tests.

extern crate std;

use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use crate::hal::{ByteStream, Clock, ConnectStatus, StreamError};

/// A TCP client [`ByteStream`].
///
/// `connect` uses `TcpStream::connect_timeout` (blocking for at most the connect timeout,
/// 200 ms by default: instant on loopback), then switches the socket to non-blocking with
/// `TCP_NODELAY`, so `read`/`write` never block.
#[derive(Debug)]
pub struct TcpByteStream {
    addr: SocketAddr,
    connect_timeout: Duration,
    stream: Option<TcpStream>,
    status: ConnectStatus,
}

impl TcpByteStream {
    /// A stream that will connect to `addr`.
    pub fn new(addr: SocketAddr) -> Self {
        Self {
            addr,
            connect_timeout: Duration::from_millis(200),
            stream: None,
            status: ConnectStatus::Disconnected,
        }
    }

    /// Sets the connect timeout.
    pub fn with_connect_timeout(mut self, timeout: Duration) -> Self {
        self.connect_timeout = timeout;
        self
    }

    /// The station address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    fn drop_stream(&mut self, status: ConnectStatus) {
        if let Some(s) = self.stream.take() {
            let _ = s.shutdown(Shutdown::Both);
        }
        self.status = status;
    }
}

impl ByteStream for TcpByteStream {
    fn connect(&mut self) -> Result<(), StreamError> {
        self.drop_stream(ConnectStatus::Disconnected);
        match TcpStream::connect_timeout(&self.addr, self.connect_timeout) {
            Ok(s) => {
                if s.set_nonblocking(true).is_err() {
                    self.status = ConnectStatus::Failed;
                    return Ok(());
                }
                let _ = s.set_nodelay(true);
                self.stream = Some(s);
                self.status = ConnectStatus::Connected;
            }
            Err(_) => self.status = ConnectStatus::Failed,
        }
        Ok(())
    }

    fn status(&mut self) -> ConnectStatus {
        self.status
    }

    fn read(&mut self, buf: &mut [u8]) -> Result<usize, StreamError> {
        let Some(s) = self.stream.as_mut() else {
            return Err(StreamError::NotConnected);
        };
        match s.read(buf) {
            Ok(0) if !buf.is_empty() => {
                self.drop_stream(ConnectStatus::Disconnected);
                Err(StreamError::Closed)
            }
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => Ok(0),
            Err(_) => {
                self.drop_stream(ConnectStatus::Disconnected);
                Err(StreamError::Closed)
            }
        }
    }

    fn write(&mut self, buf: &[u8]) -> Result<usize, StreamError> {
        let Some(s) = self.stream.as_mut() else {
            return Err(StreamError::NotConnected);
        };
        match s.write(buf) {
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => Ok(0),
            Err(_) => {
                self.drop_stream(ConnectStatus::Disconnected);
                Err(StreamError::Closed)
            }
        }
    }

    fn close(&mut self) {
        self.drop_stream(ConnectStatus::Disconnected);
    }
}

/// Monotonic clock from `Instant`, zero at construction.
#[derive(Debug, Clone, Copy)]
pub struct StdClock {
    start: Instant,
}

impl Default for StdClock {
    fn default() -> Self {
        Self::new()
    }
}

impl StdClock {
    /// A clock starting now.
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Clock for StdClock {
    fn now_us(&self) -> u64 {
        u64::try_from(self.start.elapsed().as_micros()).unwrap_or(u64::MAX)
    }
}
