//! Admission of robot connections (the rules and what they guarantee: docs/robot-link.md).
//!
//! A connection is *unproven* from accept until its first line, a `hello`, proves the key of
//! the robot id it claims; then *pending* until its answer to the challenge authenticates it;
//! then it leaves admission. Unproven connections share a budget (`link.max_connections`, and
//! `link.preauth_per_ip` per address, IPv6 by /64) that never refuses a newcomer: a newcomer
//! beyond its address's share evicts that address's oldest unproven connection, and one that
//! finds the budget full evicts the oldest unproven connection of the address holding the most
//! (addresses on probation first). Pending connections are out of that budget, so floods of
//! connections without a robot's key cannot evict a robot mid-handshake; they are bounded per
//! robot ([`PENDING_PER_ROBOT`], the oldest of that robot gives way), and a hello whose nonce
//! the station has already seen for that robot is refused (a replayed hello proves nothing).
//! Probation (many failed handshakes from an address) only orders evictions; it never limits
//! what an address may open. Also here: the rate-limited log and counters of every refusal.

use std::collections::{HashMap, HashSet, VecDeque};
use std::net::{IpAddr, Ipv6Addr};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use swarmlab_protocol::{RejectReason, NONCE_BYTES};
use tokio::sync::oneshot;

use crate::config::LinkConfig;
use crate::obs::StationMetrics;
use crate::station::time::Clock;

/// Connections of one robot id that proved its key and wait for their answer to the challenge.
pub const PENDING_PER_ROBOT: usize = 4;
/// Hello nonces remembered per robot id (a hello repeating one of them is refused).
pub const HELLO_NONCES_PER_ROBOT: usize = 512;

/// One connection in admission.
#[derive(Debug)]
struct Holder {
    conn_id: u64,
    group: IpAddr,
    evict: Option<oneshot::Sender<()>>,
}

impl Holder {
    fn evict(mut self) {
        if let Some(tx) = self.evict.take() {
            let _ = tx.send(());
        }
    }
}

/// The recent hello nonces of one robot.
#[derive(Debug, Default)]
struct Nonces {
    order: VecDeque<[u8; NONCE_BYTES]>,
    seen: HashSet<[u8; NONCE_BYTES]>,
}

impl Nonces {
    /// Records `n`; false if it was seen already.
    fn insert(&mut self, n: [u8; NONCE_BYTES]) -> bool {
        if !self.seen.insert(n) {
            return false;
        }
        self.order.push_back(n);
        if self.order.len() > HELLO_NONCES_PER_ROBOT {
            if let Some(old) = self.order.pop_front() {
                self.seen.remove(&old);
            }
        }
        true
    }
}

#[derive(Debug, Default)]
struct State {
    /// Unproven connections, oldest first.
    unproven: VecDeque<Holder>,
    /// Unproven connections per address group.
    per_group: HashMap<IpAddr, usize>,
    /// Pending connections per robot id, oldest first.
    pending: HashMap<u16, VecDeque<Holder>>,
    /// Recent failed handshakes per address group.
    failures: HashMap<IpAddr, VecDeque<Instant>>,
    /// Recent hello nonces per robot id.
    nonces: HashMap<u16, Nonces>,
}

impl State {
    fn remove_unproven(&mut self, i: usize) -> Option<Holder> {
        let h = self.unproven.remove(i)?;
        if let Some(n) = self.per_group.get_mut(&h.group) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                self.per_group.remove(&h.group);
            }
        }
        Some(h)
    }

    fn oldest_of(&self, group: IpAddr) -> Option<usize> {
        self.unproven.iter().position(|h| h.group == group)
    }
}

/// Shared admission state of one listener.
#[derive(Debug)]
pub struct Admission {
    budget: usize,
    per_group: usize,
    probation_after: usize,
    window: Duration,
    /// The clock failed handshakes are stamped by (the probation window).
    clock: Clock,
    state: Mutex<State>,
}

/// What `admit` decided for a new connection.
#[derive(Debug)]
pub struct Admitted {
    pub ticket: Ticket,
    /// Fires when a newer connection evicts this one.
    pub evicted: oneshot::Receiver<()>,
    /// Connections this admission evicted (their links close with `busy`).
    pub evictions: usize,
}

/// Where a connection is in admission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Unproven,
    Pending(u16),
    Authenticated,
}

/// A hello whose nonce was already seen for its robot id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("hello nonce already seen for this robot (a replayed hello)")]
pub struct Replayed;

/// Held by a link while it lives; leaves admission when the link authenticates or ends (an end
/// before authentication, unless evicted, counts as a failed handshake of its address).
#[derive(Debug)]
pub struct Ticket {
    admission: Arc<Admission>,
    conn_id: u64,
    ip: IpAddr,
    stage: Stage,
}

impl Ticket {
    /// The connection's hello proved the key of robot `id` with `nonce`: it leaves the unproven
    /// budget for the robot's pending handshakes. Returns the connections evicted for it (an
    /// older pending handshake of the same robot beyond [`PENDING_PER_ROBOT`]).
    pub fn prove(&mut self, id: u16, nonce: [u8; NONCE_BYTES]) -> Result<usize, Replayed> {
        if self.stage != Stage::Unproven {
            return Ok(0);
        }
        let evictions = self.admission.prove(self.conn_id, id, nonce)?;
        self.stage = Stage::Pending(id);
        Ok(evictions)
    }

    /// The link authenticated: it leaves admission.
    pub fn authenticated(&mut self) {
        if self.stage != Stage::Authenticated {
            self.admission.leave(self.conn_id, self.stage, false);
            self.stage = Stage::Authenticated;
        }
    }

    pub fn peer_ip(&self) -> IpAddr {
        self.ip
    }
}

impl Drop for Ticket {
    fn drop(&mut self) {
        if self.stage != Stage::Authenticated {
            self.admission.leave(self.conn_id, self.stage, true);
        }
    }
}

/// The address group admission counts by: an IPv4 address (also IPv4-mapped IPv6), or the
/// /64 prefix of an IPv6 address (one host or site typically owns a whole /64).
pub fn address_group(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V4(_) => ip,
        IpAddr::V6(v6) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let s = v6.segments();
                IpAddr::V6(Ipv6Addr::new(s[0], s[1], s[2], s[3], 0, 0, 0, 0))
            }
        },
    }
}

impl Admission {
    /// Admission under `cfg`, its probation window on `clock`.
    pub fn new(cfg: &LinkConfig, clock: Clock) -> Arc<Self> {
        Arc::new(Self {
            budget: cfg.max_connections.max(1),
            per_group: cfg.preauth_per_ip.max(1),
            probation_after: cfg.connects_per_ip.max(1) as usize,
            window: Duration::from_secs_f64(cfg.rate_window_s.clamp(1e-3, 86_400.0)),
            clock,
            state: Mutex::new(State::default()),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Connections in admission now (unproven and pending).
    pub fn unauthenticated(&self) -> usize {
        let st = self.lock();
        st.unproven.len() + st.pending.values().map(VecDeque::len).sum::<usize>()
    }

    /// Whether `group` is on probation at `now` (prunes its old failures).
    fn on_probation(&self, st: &mut State, group: IpAddr, now: Instant) -> bool {
        let window = self.window;
        st.failures.get_mut(&group).is_some_and(|q| {
            while q.front().is_some_and(|t| now.duration_since(*t) > window) {
                q.pop_front();
            }
            q.len() >= self.probation_after
        })
    }

    /// The unproven connection a newcomer evicts when the budget is full: the oldest of the
    /// group ranked highest by (on probation, unproven connections held).
    fn victim(&self, st: &mut State, now: Instant) -> Option<usize> {
        let groups: Vec<(IpAddr, usize)> = st.per_group.iter().map(|(g, n)| (*g, *n)).collect();
        let mut best: Option<(bool, usize)> = None;
        let mut rank = HashMap::with_capacity(groups.len());
        for (g, n) in groups {
            let r = (self.on_probation(st, g, now), n);
            rank.insert(g, r);
            best = best.max(Some(r));
        }
        let best = best?;
        st.unproven
            .iter()
            .position(|h| rank.get(&h.group) == Some(&best))
    }

    /// Admits a new connection from `ip`. Never refuses: beyond the address's share its oldest
    /// unproven connection is evicted, and when the budget is full the victim is chosen by
    /// [`Self::victim`]; pending and authenticated connections are never evicted for it.
    pub fn admit(self: &Arc<Self>, ip: IpAddr, conn_id: u64, now: Instant) -> Admitted {
        let group = address_group(ip);
        let mut st = self.lock();
        let mut evictions = 0;
        while st.per_group.get(&group).copied().unwrap_or(0) >= self.per_group {
            let Some(h) = st.oldest_of(group).and_then(|i| st.remove_unproven(i)) else {
                break;
            };
            h.evict();
            evictions += 1;
        }
        while st.unproven.len() >= self.budget {
            let Some(h) = self
                .victim(&mut st, now)
                .and_then(|i| st.remove_unproven(i))
            else {
                break;
            };
            h.evict();
            evictions += 1;
        }
        let (tx, rx) = oneshot::channel();
        st.unproven.push_back(Holder {
            conn_id,
            group,
            evict: Some(tx),
        });
        *st.per_group.entry(group).or_default() += 1;
        if st.failures.len() > 4096 {
            let window = self.window;
            st.failures
                .retain(|_, q| q.back().is_some_and(|t| now.duration_since(*t) <= window));
        }
        Admitted {
            ticket: Ticket {
                admission: self.clone(),
                conn_id,
                ip,
                stage: Stage::Unproven,
            },
            evicted: rx,
            evictions,
        }
    }

    fn prove(&self, conn_id: u64, id: u16, nonce: [u8; NONCE_BYTES]) -> Result<usize, Replayed> {
        let mut st = self.lock();
        if !st.nonces.entry(id).or_default().insert(nonce) {
            return Err(Replayed);
        }
        let Some(i) = st.unproven.iter().position(|h| h.conn_id == conn_id) else {
            // evicted meanwhile: its link is closing with `busy`
            return Ok(0);
        };
        let Some(h) = st.remove_unproven(i) else {
            return Ok(0);
        };
        let queue = st.pending.entry(id).or_default();
        let mut evictions = 0;
        while queue.len() >= PENDING_PER_ROBOT {
            if let Some(old) = queue.pop_front() {
                old.evict();
                evictions += 1;
            }
        }
        queue.push_back(h);
        Ok(evictions)
    }

    /// A connection leaves admission from `stage`; if it was still held there and `failed`,
    /// its address's failed handshakes grow by one (an evicted connection is not held).
    fn leave(&self, conn_id: u64, stage: Stage, failed: bool) {
        let mut st = self.lock();
        let group = match stage {
            Stage::Unproven => st
                .unproven
                .iter()
                .position(|h| h.conn_id == conn_id)
                .and_then(|i| st.remove_unproven(i))
                .map(|h| h.group),
            Stage::Pending(id) => {
                let q = st.pending.entry(id).or_default();
                let g = q
                    .iter()
                    .position(|h| h.conn_id == conn_id)
                    .and_then(|i| q.remove(i))
                    .map(|h| h.group);
                if q.is_empty() {
                    st.pending.remove(&id);
                }
                g
            }
            Stage::Authenticated => None,
        };
        if let (Some(g), true) = (group, failed) {
            let q = st.failures.entry(g).or_default();
            q.push_back(self.clock.now());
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
        Admission::new(
            &LinkConfig {
                max_connections: budget,
                preauth_per_ip: per_ip,
                connects_per_ip: probation_after,
                rate_window_s: 60.0,
                ..LinkConfig::default()
            },
            Clock::system(),
        )
    }

    fn ip(i: u8) -> IpAddr {
        IpAddr::V4(std::net::Ipv4Addr::new(10, 0, 0, i))
    }

    #[test]
    fn a_full_budget_evicts_from_the_address_holding_the_most() {
        let a = adm(4, 10, 100);
        let now = Instant::now();
        let mut robot = a.admit(ip(1), 1, now);
        let mut flood: Vec<Admitted> = (2..5).map(|c| a.admit(ip(2), c, now)).collect();
        let newcomer = a.admit(ip(3), 5, now);
        assert_eq!(newcomer.evictions, 1);
        assert_eq!(flood[0].evicted.try_recv(), Ok(()), "the flood's oldest");
        assert!(robot.evicted.try_recv().is_err(), "not the robot");
        // every address holding one each: the oldest of them gives way
        let b = adm(3, 10, 100);
        let mut first = b.admit(ip(1), 1, now);
        let _second = b.admit(ip(2), 2, now);
        let _third = b.admit(ip(3), 3, now);
        let fourth = b.admit(ip(4), 4, now);
        assert_eq!(fourth.evictions, 1);
        assert_eq!(first.evicted.try_recv(), Ok(()));
        assert_eq!(b.unauthenticated(), 3);
        flood.clear();
    }

    #[test]
    fn the_address_share_evicts_its_own_oldest() {
        let a = adm(100, 2, 100);
        let now = Instant::now();
        let mut x = a.admit(ip(1), 1, now);
        let _y = a.admit(ip(1), 2, now);
        let z = a.admit(ip(1), 3, now);
        assert_eq!(z.evictions, 1, "a third from one address evicts its oldest");
        assert_eq!(x.evicted.try_recv(), Ok(()));
        assert_eq!(
            a.admit(ip(2), 4, now).evictions,
            0,
            "other addresses unaffected"
        );
        // IPv6 addresses of one /64 share one share
        let v6 = |last: u16| IpAddr::V6(Ipv6Addr::new(0x2001, 0xdb8, 1, 2, 0, 0, 0, last));
        assert_eq!(address_group(v6(1)), address_group(v6(99)));
        let _p = a.admit(v6(1), 10, now);
        let _q = a.admit(v6(2), 11, now);
        assert_eq!(a.admit(v6(3), 12, now).evictions, 1);
    }

    #[test]
    fn proven_connections_leave_the_budget_and_replays_are_refused() {
        let a = adm(2, 10, 100);
        let now = Instant::now();
        let mut robot = a.admit(ip(1), 1, now);
        assert_eq!(robot.ticket.prove(4, [7; NONCE_BYTES]), Ok(0));
        // a flood of unproven newcomers never evicts the pending robot
        let mut flood: Vec<Admitted> = (2..50).map(|c| a.admit(ip(2), c, now)).collect();
        assert!(robot.evicted.try_recv().is_err());
        assert_eq!(a.unauthenticated(), 3);
        // the same nonce for robot 4 again is a replay; for robot 5 it is not
        let mut again = flood.pop().unwrap();
        assert_eq!(again.ticket.prove(4, [7; NONCE_BYTES]), Err(Replayed));
        assert_eq!(again.ticket.prove(5, [7; NONCE_BYTES]), Ok(0));
        robot.ticket.authenticated();
        assert_eq!(a.unauthenticated(), 2);
    }

    #[test]
    fn pending_handshakes_per_robot_are_bounded() {
        let a = adm(100, 100, 100);
        let now = Instant::now();
        let mut held: Vec<Admitted> = (0..PENDING_PER_ROBOT as u64)
            .map(|c| {
                let mut t = a.admit(ip(1), c, now);
                assert_eq!(t.ticket.prove(4, [c as u8; NONCE_BYTES]), Ok(0));
                t
            })
            .collect();
        let mut last = a.admit(ip(1), 99, now);
        assert_eq!(last.ticket.prove(4, [99; NONCE_BYTES]), Ok(1));
        assert_eq!(
            held[0].evicted.try_recv(),
            Ok(()),
            "the oldest pending of robot 4"
        );
        assert!(held[1].evicted.try_recv().is_err());
    }

    #[test]
    fn probation_orders_evictions_but_never_limits_an_address() {
        let a = adm(3, 10, 2);
        let now = Instant::now();
        // two failed handshakes from address 1: on probation
        drop(a.admit(ip(1), 1, now));
        drop(a.admit(ip(1), 2, now));
        // it may still hold as many connections as anyone
        let mut p1 = a.admit(ip(1), 3, now);
        let _p2 = a.admit(ip(1), 4, now);
        assert_eq!(a.unauthenticated(), 2);
        let _o1 = a.admit(ip(2), 5, now);
        let mut o2 = a.admit(ip(3), 6, now);
        // full: the address on probation gives way first
        assert_eq!(o2.evictions, 1);
        assert_eq!(p1.evicted.try_recv(), Ok(()));
        // an evicted connection is not a failed handshake
        drop(p1);
        assert!(o2.evicted.try_recv().is_err());
        // a connection that proves a key is never held back by its address's probation
        let mut r = a.admit(ip(1), 7, now);
        assert_eq!(r.ticket.prove(1, [1; NONCE_BYTES]), Ok(0));
        for c in 8..20 {
            let _ = a.admit(ip(4), c, now);
        }
        assert!(r.evicted.try_recv().is_err());
    }
}
