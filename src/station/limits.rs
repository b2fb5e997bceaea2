//! ops: admission control for robot connections: a cap on open connections and a sliding-window
//! rate limit per peer IP, shared by the listener and the links it starts.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::config::LinkConfig;

/// Why a connection was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error("too many open robot connections (link.max_connections = {0})")]
    TooManyConnections(usize),
    #[error("too many new connections from this address (link.connects_per_ip = {0})")]
    RateLimited(u32),
}

/// Shared admission state.
#[derive(Debug)]
pub struct Admission {
    max_open: usize,
    per_ip: u32,
    window: Duration,
    open: Arc<AtomicUsize>,
    recent: Mutex<HashMap<IpAddr, VecDeque<Instant>>>,
}

/// Held while a connection is open; dropping it frees the slot.
#[derive(Debug)]
pub struct Slot(Arc<AtomicUsize>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Admission {
    pub fn new(cfg: &LinkConfig) -> Self {
        Self {
            max_open: cfg.max_connections,
            per_ip: cfg.connects_per_ip,
            window: Duration::from_secs_f64(cfg.rate_window_s.clamp(1e-3, 86_400.0)),
            open: Arc::new(AtomicUsize::new(0)),
            recent: Mutex::new(HashMap::new()),
        }
    }

    /// Open connections now.
    pub fn open(&self) -> usize {
        self.open.load(Ordering::SeqCst)
    }

    /// Admits a new connection from `ip` at `now`, or says why not.
    pub fn admit(&self, ip: IpAddr, now: Instant) -> Result<Slot, Refused> {
        {
            let mut recent = self.recent.lock().unwrap_or_else(|e| e.into_inner());
            let q = recent.entry(ip).or_default();
            while q
                .front()
                .is_some_and(|t| now.duration_since(*t) > self.window)
            {
                q.pop_front();
            }
            if q.len() >= self.per_ip as usize {
                return Err(Refused::RateLimited(self.per_ip));
            }
            q.push_back(now);
            if recent.len() > 4096 {
                let window = self.window;
                recent.retain(|_, q| q.back().is_some_and(|t| now.duration_since(*t) <= window));
            }
        }
        let prev = self.open.fetch_add(1, Ordering::SeqCst);
        if prev >= self.max_open {
            self.open.fetch_sub(1, Ordering::SeqCst);
            return Err(Refused::TooManyConnections(self.max_open));
        }
        Ok(Slot(self.open.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(max: usize, per_ip: u32) -> LinkConfig {
        LinkConfig {
            max_connections: max,
            connects_per_ip: per_ip,
            rate_window_s: 1.0,
            ..LinkConfig::default()
        }
    }

    #[test]
    fn caps_open_connections_and_frees_slots() {
        let a = Admission::new(&cfg(2, 100));
        let ip: IpAddr = [127, 0, 0, 1].into();
        let now = Instant::now();
        let s1 = a.admit(ip, now).unwrap();
        let _s2 = a.admit(ip, now).unwrap();
        assert_eq!(
            a.admit(ip, now).unwrap_err(),
            Refused::TooManyConnections(2)
        );
        drop(s1);
        assert!(a.admit(ip, now).is_ok());
    }

    #[test]
    fn rate_limits_per_ip_in_a_sliding_window() {
        let a = Admission::new(&cfg(100, 2));
        let (ip, other): (IpAddr, IpAddr) = ([10, 0, 0, 1].into(), [10, 0, 0, 2].into());
        let t0 = Instant::now();
        drop(a.admit(ip, t0).unwrap());
        drop(a.admit(ip, t0).unwrap());
        assert_eq!(a.admit(ip, t0).unwrap_err(), Refused::RateLimited(2));
        assert!(a.admit(other, t0).is_ok());
        assert!(a.admit(ip, t0 + Duration::from_millis(1100)).is_ok());
    }
}
