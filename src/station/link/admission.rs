//! Admission of robot connections: a small budget for peers that have not authenticated yet
//! (global and per IP), eviction of the oldest unauthenticated holder when it is full (so a
//! robot that authenticates always gets in), probation for addresses with many failed
//! handshakes, and the rate-limited log and counters of every refusal.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use swarmlab_protocol::RejectReason;
use tokio::sync::oneshot;

use crate::config::LinkConfig;
use crate::obs::StationMetrics;

/// One connection that has not authenticated yet.
#[derive(Debug)]
struct Holder {
    conn_id: u64,
    ip: IpAddr,
    evict: Option<oneshot::Sender<()>>,
}

#[derive(Debug, Default)]
struct State {
    /// Unauthenticated connections, oldest first.
    preauth: VecDeque<Holder>,
    /// Recent failed handshakes per address.
    failures: HashMap<IpAddr, VecDeque<Instant>>,
}

/// Shared admission state of one listener.
#[derive(Debug)]
pub struct Admission {
    budget: usize,
    per_ip: usize,
    probation_after: usize,
    window: Duration,
    state: Mutex<State>,
}

/// What `admit` decided for a new connection.
#[derive(Debug)]
pub struct Admitted {
    pub ticket: Ticket,
    /// Fires when a newer connection evicts this one from the unauthenticated budget.
    pub evicted: oneshot::Receiver<()>,
    /// Connections this admission evicted (their links close with `busy`).
    pub evictions: usize,
}

/// Held by a link while it lives; leaves the unauthenticated budget when the link
/// authenticates or ends (an end before authentication counts as a failed handshake).
#[derive(Debug)]
pub struct Ticket {
    admission: Arc<Admission>,
    conn_id: u64,
    ip: IpAddr,
    authenticated: bool,
}

impl Ticket {
    /// The link authenticated: it no longer uses the unauthenticated budget.
    pub fn authenticated(&mut self) {
        if !self.authenticated {
            self.authenticated = true;
            self.admission.leave(self.conn_id, None);
        }
    }

    pub fn peer_ip(&self) -> IpAddr {
        self.ip
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        if !self.authenticated {
            self.admission.leave(self.conn_id, Some(self.ip));
        }
    }
}

impl Admission {
    pub fn new(cfg: &LinkConfig) -> Arc<Self> {
        Arc::new(Self {
            budget: cfg.max_connections.max(1),
            per_ip: cfg.preauth_per_ip.max(1),
            probation_after: cfg.connects_per_ip.max(1) as usize,
            window: Duration::from_secs_f64(cfg.rate_window_s.clamp(1e-3, 86_400.0)),
            state: Mutex::new(State::default()),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Unauthenticated connections now.
    pub fn unauthenticated(&self) -> usize {
        self.lock().preauth.len()
    }

    /// Admits a new connection from `ip`. Never refuses: when the budget (or the address's
    /// share of it) is full, the oldest unauthenticated holder is evicted instead, so peers
    /// that never authenticate cannot keep a robot out. An address on probation (too many
    /// failed handshakes in the window) may hold one unauthenticated connection.
    pub fn admit(self: &Arc<Self>, ip: IpAddr, conn_id: u64, now: Instant) -> Admitted {
        let mut st = self.lock();
        let window = self.window;
        let on_probation = st.failures.get_mut(&ip).is_some_and(|q| {
            while q.front().is_some_and(|t| now.duration_since(*t) > window) {
                q.pop_front();
            }
            q.len() >= self.probation_after
        });
        let quota = if on_probation { 1 } else { self.per_ip };
        let mut evictions = 0;
        while st.preauth.iter().filter(|h| h.ip == ip).count() >= quota {
            let Some(i) = st.preauth.iter().position(|h| h.ip == ip) else {
                break;
            };
            if let Some(mut h) = st.preauth.remove(i) {
                if let Some(tx) = h.evict.take() {
                    let _ = tx.send(());
                }
                evictions += 1;
            }
        }
        while st.preauth.len() >= self.budget {
            if let Some(mut h) = st.preauth.pop_front() {
                if let Some(tx) = h.evict.take() {
                    let _ = tx.send(());
                }
                evictions += 1;
            }
        }
        let (tx, rx) = oneshot::channel();
        st.preauth.push_back(Holder {
            conn_id,
            ip,
            evict: Some(tx),
        });
        if st.failures.len() > 4096 {
            st.failures
                .retain(|_, q| q.back().is_some_and(|t| now.duration_since(*t) <= window));
        }
        Admitted {
            ticket: Ticket {
                admission: self.clone(),
                conn_id,
                ip,
                authenticated: false,
            },
            evicted: rx,
            evictions,
        }
    }

    fn leave(&self, conn_id: u64, failed_from: Option<IpAddr>) {
        let mut st = self.lock();
        if let Some(i) = st.preauth.iter().position(|h| h.conn_id == conn_id) {
            st.preauth.remove(i);
        }
        if let Some(ip) = failed_from {
            let q = st.failures.entry(ip).or_default();
            q.push_back(Instant::now());
            if q.len() > 1024 {
                q.pop_front();
            }
        }
    }
}

/// Counts every refusal by reason (`swarmlab_protocol_rejected_total{reason}`) and logs it,
/// at most one warning per reason and second (the rest are summed into the next one).
#[derive(Debug)]
pub struct Refusals {
    metrics: Arc<StationMetrics>,
    last: Mutex<HashMap<&'static str, (Instant, u64)>>,
}

/// Label of a rejection reason (as in `/metrics`).
pub fn reason_label(r: RejectReason) -> &'static str {
    match r {
        RejectReason::UnknownRobot => "unknown_robot",
        RejectReason::ProtocolMismatch => "protocol_mismatch",
        RejectReason::AuthFailed => "auth_failed",
        RejectReason::Replaced => "replaced",
        RejectReason::Busy => "busy",
        RejectReason::ProtocolError => "protocol_error",
        RejectReason::Implausible => "implausible",
        RejectReason::Integrity => "integrity",
        RejectReason::Flood => "flood",
        RejectReason::Timeout => "timeout",
    }
}

impl Refusals {
    pub fn new(metrics: Arc<StationMetrics>) -> Arc<Self> {
        Arc::new(Self {
            metrics,
            last: Mutex::new(HashMap::new()),
        })
    }

    pub fn metrics(&self) -> &Arc<StationMetrics> {
        &self.metrics
    }

    /// One refusal: counted, and logged unless this reason was logged less than 1 s ago.
    pub fn refused(&self, reason: RejectReason, peer: IpAddr, robot: Option<u16>, detail: &str) {
        self.metrics.rejected(reason);
        self.log(
            reason_label(reason),
            peer,
            robot,
            detail,
            "robot connection refused",
        );
    }

    /// A dropped line (integrity, flood, implausible values), logged like refusals.
    pub fn dropped(&self, label: &'static str, peer: IpAddr, robot: Option<u16>, detail: &str) {
        self.log(label, peer, robot, detail, "robot line dropped");
    }

    fn log(&self, label: &'static str, peer: IpAddr, robot: Option<u16>, detail: &str, what: &str) {
        if let Some(suppressed) = self.due(label) {
            tracing::warn!(reason = label, %peer, robot = ?robot, detail, suppressed, "{what}");
        }
    }

    /// Whether `label` may be logged now; the number of suppressed events since the last log.
    fn due(&self, label: &'static str) -> Option<u64> {
        let now = Instant::now();
        let mut last = self.last.lock().unwrap_or_else(|e| e.into_inner());
        let e = last
            .entry(label)
            .or_insert((now - Duration::from_secs(2), 0));
        if now.duration_since(e.0) >= Duration::from_secs(1) {
            let n = e.1;
            *e = (now, 0);
            Some(n)
        } else {
            e.1 += 1;
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn adm(budget: usize, per_ip: usize, probation_after: u32) -> Arc<Admission> {
        Admission::new(&LinkConfig {
            max_connections: budget,
            preauth_per_ip: per_ip,
            connects_per_ip: probation_after,
            rate_window_s: 60.0,
            ..LinkConfig::default()
        })
    }

    const A: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(10, 0, 0, 1));
    const B: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(10, 0, 0, 2));

    #[test]
    fn full_budget_evicts_the_oldest_unauthenticated_holder() {
        let a = adm(2, 10, 100);
        let now = Instant::now();
        let mut first = a.admit(A, 1, now);
        let _second = a.admit(B, 2, now);
        let third = a.admit(B, 3, now);
        assert_eq!(third.evictions, 1);
        assert_eq!(first.evicted.try_recv(), Ok(()));
        assert_eq!(a.unauthenticated(), 2);
        // an authenticated link leaves the budget
        let mut t = third.ticket;
        t.authenticated();
        assert_eq!(a.unauthenticated(), 1);
        drop(t);
        assert_eq!(a.unauthenticated(), 1);
    }

    #[test]
    fn per_address_share_and_probation() {
        let a = adm(100, 2, 3);
        let now = Instant::now();
        let mut x = a.admit(A, 1, now);
        let _y = a.admit(A, 2, now);
        let z = a.admit(A, 3, now);
        assert_eq!(z.evictions, 1, "a third from one address evicts its oldest");
        assert_eq!(x.evicted.try_recv(), Ok(()));
        assert_eq!(
            a.admit(B, 4, now).evictions,
            0,
            "other addresses unaffected"
        );
        drop(x.ticket);
        drop(z.ticket);
        // three failed handshakes from A: probation, one unauthenticated connection at a time
        drop(a.admit(A, 5, now).ticket);
        let _p = a.admit(A, 6, now);
        let q = a.admit(A, 7, now);
        assert!(q.evictions >= 1);
    }
}
