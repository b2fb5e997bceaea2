//! A TCP proxy for fault-injection tests: sits between robots and the station on loopback and
//! cuts their links on demand, either by closing both ends (the robot and the station see the
//! connection end at once) or by going silent (bytes dropped, sockets kept open, so only the
//! timeouts notice), and refuses new connections until restored. With a delay it delivers
//! every byte that long after it arrived, in each direction (a link with twice that round
//! trip; the station sees the connection at once and the robot's first line a delay later).
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Open,
    Closed,
    Silent,
}

#[derive(Debug)]
struct Pair {
    a: TcpStream,
    b: TcpStream,
    silent: Arc<AtomicBool>,
}

#[derive(Debug)]
struct State {
    mode: Mode,
    pairs: Vec<Pair>,
}

/// A running proxy; dropping it stops accepting.
#[derive(Debug)]
pub struct LinkProxy {
    addr: SocketAddr,
    state: Arc<Mutex<State>>,
    stop: Arc<AtomicBool>,
    accepted: Arc<AtomicU64>,
}

impl LinkProxy {
    /// Listens on a free loopback port and forwards to `upstream`.
    pub fn start(upstream: SocketAddr) -> Self {
        Self::start_delayed(upstream, Duration::ZERO)
    }

    /// Like [`Self::start`], each byte delivered `one_way` after it arrived.
    pub fn start_delayed(upstream: SocketAddr, one_way: Duration) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let addr = listener.local_addr().unwrap();
        let state = Arc::new(Mutex::new(State {
            mode: Mode::Open,
            pairs: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let accepted = Arc::new(AtomicU64::new(0));
        let (st, sp, acc) = (state.clone(), stop.clone(), accepted.clone());
        std::thread::spawn(move || {
            while !sp.load(Ordering::SeqCst) {
                let Ok((robot, _)) = listener.accept() else {
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                };
                let mut s = st.lock().unwrap();
                if s.mode != Mode::Open {
                    let _ = robot.shutdown(Shutdown::Both); // refused while cut
                    continue;
                }
                let Ok(station) = TcpStream::connect(upstream) else {
                    let _ = robot.shutdown(Shutdown::Both);
                    continue;
                };
                robot.set_nonblocking(false).unwrap();
                let _ = robot.set_nodelay(true);
                let _ = station.set_nodelay(true);
                acc.fetch_add(1, Ordering::SeqCst);
                let silent = Arc::new(AtomicBool::new(false));
                pump(&robot, &station, &silent, one_way);
                pump(&station, &robot, &silent, one_way);
                s.pairs.push(Pair {
                    a: robot,
                    b: station,
                    silent,
                });
            }
        });
        Self {
            addr,
            state,
            stop,
            accepted,
        }
    }

    /// Where robots connect.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Connections forwarded so far.
    pub fn accepted(&self) -> u64 {
        self.accepted.load(Ordering::SeqCst)
    }

    /// Closes every connection and refuses new ones; returns the instant of the cut.
    pub fn cut(&self) -> Instant {
        let mut s = self.state.lock().unwrap();
        s.mode = Mode::Closed;
        let at = Instant::now();
        for p in s.pairs.drain(..) {
            let _ = p.a.shutdown(Shutdown::Both);
            let _ = p.b.shutdown(Shutdown::Both);
        }
        at
    }

    /// Drops every byte from now on (sockets stay open) and refuses new connections; returns
    /// the instant of the cut.
    pub fn go_silent(&self) -> Instant {
        let mut s = self.state.lock().unwrap();
        s.mode = Mode::Silent;
        for p in &s.pairs {
            p.silent.store(true, Ordering::SeqCst);
        }
        Instant::now()
    }

    /// Closes what a silent cut left open and accepts connections again.
    pub fn restore(&self) {
        let mut s = self.state.lock().unwrap();
        for p in s.pairs.drain(..) {
            let _ = p.a.shutdown(Shutdown::Both);
            let _ = p.b.shutdown(Shutdown::Both);
        }
        s.mode = Mode::Open;
    }
}

impl Drop for LinkProxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.cut();
    }
}

/// Copies `from` to `to` on a thread until either closes; drops bytes once `silent`; each chunk
/// is written `delay` after it was read (a second thread writes, so reading never waits).
fn pump(from: &TcpStream, to: &TcpStream, silent: &Arc<AtomicBool>, delay: Duration) {
    let (mut from, mut to) = (from.try_clone().unwrap(), to.try_clone().unwrap());
    let silent = silent.clone();
    let (tx, rx) = std::sync::mpsc::channel::<(Instant, Vec<u8>)>();
    let from_r = from.try_clone().unwrap();
    std::thread::spawn(move || {
        for (due, bytes) in rx {
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            if to.write_all(&bytes).is_err() {
                break;
            }
        }
        // the reader ended (or the peer is gone): both ends close, after what was in flight
        let _ = from_r.shutdown(Shutdown::Both);
        let _ = to.shutdown(Shutdown::Both);
    });
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        loop {
            let n = match from.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => n,
            };
            if silent.load(Ordering::SeqCst) {
                continue;
            }
            if tx
                .send((Instant::now() + delay, buf[..n].to_vec()))
                .is_err()
            {
                break;
            }
        }
    });
}
