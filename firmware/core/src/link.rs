//! Link state machine: Disconnected → Connecting → HelloSent → (Authenticating) → Running →
//! Lost → reconnect after an exponential backoff with a cap, or, when the station answered
//! `busy` (it is shedding unauthenticated connections for now), after a short jittered delay
//! that leaves the backoff where it was.
//!
//! [`Link`] owns no socket: [`Link::poll`] drives a [`ByteStream`]'s connection and timeouts,
//! and the robot reports handshake messages with [`Link::on_challenge`] / [`Link::on_welcome`].

use crate::hal::{ByteStream, ConnectStatus};

/// Link states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// Not connected, connect on the next poll (boot).
    Disconnected,
    /// TCP connection in progress.
    Connecting,
    /// Connected, `hello` sent, waiting for `welcome` or `challenge`.
    HelloSent,
    /// `auth` sent, waiting for `welcome`.
    Authenticating,
    /// Handshake done, drive commands accepted.
    Running,
    /// Connection lost or refused; reconnect when the backoff delay has passed.
    Lost,
}

/// Why a connection ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LostReason {
    /// The connection attempt failed.
    ConnectFailed,
    /// The connection attempt took too long.
    ConnectTimeout,
    /// No `welcome` in time.
    HandshakeTimeout,
    /// The station sent nothing for the silence timeout.
    Silence,
    /// The socket closed or failed.
    Closed,
    /// The station sent `reject`.
    Rejected,
    /// The station sent `reject {busy}`: retried soon, see [`Link::fail_busy`].
    Busy,
    /// The station broke the protocol (e.g. wrong protocol version in `welcome`).
    ProtocolError,
}

/// What [`Link::poll`] wants the robot to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEvent {
    /// Nothing.
    None,
    /// The socket just connected: send `hello` now.
    Connected,
    /// The connection was closed for this reason (the socket is already closed).
    Lost(LostReason),
}

/// Link timeouts, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkTiming {
    /// Give up a connection attempt after this long.
    pub connect_timeout_ms: u64,
    /// Give up when `welcome` has not arrived this long after connecting.
    pub handshake_timeout_ms: u64,
    /// Consider the station lost when nothing arrived for this long while running.
    pub silence_timeout_ms: u64,
    /// First reconnect delay.
    pub backoff_initial_ms: u64,
    /// Longest reconnect delay.
    pub backoff_max_ms: u64,
    /// After `reject {busy}`: the retry waits a delay drawn uniformly from
    /// `busy_retry_min_ms..=busy_retry_max_ms` (jittered, so robots shed together do not come
    /// back together), and the exponential backoff is neither used nor advanced.
    pub busy_retry_min_ms: u64,
    /// See [`LinkTiming::busy_retry_min_ms`].
    pub busy_retry_max_ms: u64,
}

impl Default for LinkTiming {
    fn default() -> Self {
        Self {
            connect_timeout_ms: 3000,
            handshake_timeout_ms: u64::from(swarmlab_protocol::HANDSHAKE_TIMEOUT_MS),
            silence_timeout_ms: u64::from(swarmlab_protocol::STATION_SILENCE_MS),
            backoff_initial_ms: 250,
            backoff_max_ms: 8000,
            busy_retry_min_ms: 100,
            busy_retry_max_ms: 300,
        }
    }
}

/// Exponential backoff: initial, 2x, 4x, ... capped at max; reset on a successful handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    initial_ms: u64,
    max_ms: u64,
    next_ms: u64,
}

impl Backoff {
    /// A backoff starting at `initial_ms`, capped at `max_ms`.
    pub fn new(initial_ms: u64, max_ms: u64) -> Self {
        let initial_ms = initial_ms.max(1);
        let max_ms = max_ms.max(initial_ms);
        Self {
            initial_ms,
            max_ms,
            next_ms: initial_ms,
        }
    }

    /// The delay to wait now; doubles the following one.
    pub fn next_delay(&mut self) -> u64 {
        let d = self.next_ms;
        self.next_ms = self.next_ms.saturating_mul(2).min(self.max_ms);
        d
    }

    /// The delay the next failure will wait.
    pub fn peek(&self) -> u64 {
        self.next_ms
    }

    /// Back to the initial delay.
    pub fn reset(&mut self) {
        self.next_ms = self.initial_ms;
    }

    /// Jump to the cap (after a definitive refusal such as an unknown robot id).
    pub fn saturate(&mut self) {
        self.next_ms = self.max_ms;
    }
}

/// The link state machine.
#[derive(Debug, Clone)]
pub struct Link {
    state: LinkState,
    since_ms: u64,
    last_rx_ms: u64,
    retry_at_ms: u64,
    backoff: Backoff,
    timing: LinkTiming,
    connects: u32,
    losses: u32,
    last_lost: Option<LostReason>,
}

impl Link {
    /// A disconnected link that connects on its first poll.
    pub fn new(timing: LinkTiming) -> Self {
        Self {
            state: LinkState::Disconnected,
            since_ms: 0,
            last_rx_ms: 0,
            retry_at_ms: 0,
            backoff: Backoff::new(timing.backoff_initial_ms, timing.backoff_max_ms),
            timing,
            connects: 0,
            losses: 0,
            last_lost: None,
        }
    }

    /// Current state.
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// True once the handshake has completed.
    pub fn is_running(&self) -> bool {
        self.state == LinkState::Running
    }

    /// True while a socket is connected (handshake or running).
    pub fn is_connected(&self) -> bool {
        matches!(
            self.state,
            LinkState::HelloSent | LinkState::Authenticating | LinkState::Running
        )
    }

    /// When the next connection attempt happens while [`LinkState::Lost`], ms.
    pub fn retry_at_ms(&self) -> u64 {
        self.retry_at_ms
    }

    /// Time of entering the current state, ms.
    pub fn since_ms(&self) -> u64 {
        self.since_ms
    }

    /// The backoff (for inspection).
    pub fn backoff(&self) -> &Backoff {
        &self.backoff
    }

    /// Number of successful TCP connections.
    pub fn connects(&self) -> u32 {
        self.connects
    }

    /// Number of lost connections or failed attempts.
    pub fn losses(&self) -> u32 {
        self.losses
    }

    /// Why the last connection ended.
    pub fn last_lost(&self) -> Option<LostReason> {
        self.last_lost
    }

    fn enter(&mut self, state: LinkState, now_ms: u64) {
        self.state = state;
        self.since_ms = now_ms;
    }

    /// Advances connection handling and timeouts.
    pub fn poll<S: ByteStream>(&mut self, now_ms: u64, stream: &mut S) -> LinkEvent {
        match self.state {
            LinkState::Disconnected => self.start_connect(now_ms, stream),
            LinkState::Lost => {
                if now_ms >= self.retry_at_ms {
                    self.start_connect(now_ms, stream)
                } else {
                    LinkEvent::None
                }
            }
            LinkState::Connecting => self.check_connecting(now_ms, stream),
            LinkState::HelloSent | LinkState::Authenticating => {
                if stream.status() != ConnectStatus::Connected {
                    self.fail(now_ms, LostReason::Closed, stream)
                } else if now_ms.saturating_sub(self.since_ms) >= self.timing.handshake_timeout_ms {
                    self.fail(now_ms, LostReason::HandshakeTimeout, stream)
                } else {
                    LinkEvent::None
                }
            }
            LinkState::Running => {
                if stream.status() != ConnectStatus::Connected {
                    self.fail(now_ms, LostReason::Closed, stream)
                } else if now_ms.saturating_sub(self.last_rx_ms) >= self.timing.silence_timeout_ms {
                    self.fail(now_ms, LostReason::Silence, stream)
                } else {
                    LinkEvent::None
                }
            }
        }
    }

    fn start_connect<S: ByteStream>(&mut self, now_ms: u64, stream: &mut S) -> LinkEvent {
        match stream.connect() {
            Ok(()) => {
                self.enter(LinkState::Connecting, now_ms);
                self.check_connecting(now_ms, stream)
            }
            Err(_) => self.fail(now_ms, LostReason::ConnectFailed, stream),
        }
    }

    fn check_connecting<S: ByteStream>(&mut self, now_ms: u64, stream: &mut S) -> LinkEvent {
        match stream.status() {
            ConnectStatus::Connected => {
                self.connects = self.connects.saturating_add(1);
                self.enter(LinkState::HelloSent, now_ms);
                self.last_rx_ms = now_ms;
                LinkEvent::Connected
            }
            ConnectStatus::Failed | ConnectStatus::Disconnected => {
                self.fail(now_ms, LostReason::ConnectFailed, stream)
            }
            ConnectStatus::Connecting => {
                if now_ms.saturating_sub(self.since_ms) >= self.timing.connect_timeout_ms {
                    self.fail(now_ms, LostReason::ConnectTimeout, stream)
                } else {
                    LinkEvent::None
                }
            }
        }
    }

    /// Records that bytes arrived from the station.
    pub fn on_received(&mut self, now_ms: u64) {
        self.last_rx_ms = now_ms;
    }

    /// A `challenge` arrived; returns false if it is not expected in this state.
    pub fn on_challenge(&mut self, now_ms: u64) -> bool {
        if self.state == LinkState::HelloSent {
            self.enter(LinkState::Authenticating, now_ms);
            true
        } else {
            false
        }
    }

    /// A `welcome` arrived; returns false if it is not expected in this state.
    pub fn on_welcome(&mut self, now_ms: u64) -> bool {
        if matches!(self.state, LinkState::HelloSent | LinkState::Authenticating) {
            self.enter(LinkState::Running, now_ms);
            self.last_rx_ms = now_ms;
            self.backoff.reset();
            true
        } else {
            false
        }
    }

    /// Ends the connection: closes the socket and schedules a reconnect after the backoff.
    pub fn fail<S: ByteStream>(
        &mut self,
        now_ms: u64,
        reason: LostReason,
        stream: &mut S,
    ) -> LinkEvent {
        stream.close();
        self.losses = self.losses.saturating_add(1);
        self.last_lost = Some(reason);
        self.retry_at_ms = now_ms.saturating_add(self.backoff.next_delay());
        self.enter(LinkState::Lost, now_ms);
        LinkEvent::Lost(reason)
    }

    /// The station answered `busy`: closes the socket and retries after a short delay in
    /// `busy_retry_min_ms..=busy_retry_max_ms`, placed by `jitter` (0 the shortest, `u16::MAX`
    /// the longest; the robot draws it at random). The backoff is left as it was.
    pub fn fail_busy<S: ByteStream>(
        &mut self,
        now_ms: u64,
        jitter: u16,
        stream: &mut S,
    ) -> LinkEvent {
        stream.close();
        self.losses = self.losses.saturating_add(1);
        self.last_lost = Some(LostReason::Busy);
        let lo = self.timing.busy_retry_min_ms;
        let span = self.timing.busy_retry_max_ms.saturating_sub(lo);
        let delay = lo.saturating_add(span.saturating_mul(u64::from(jitter)) / u64::from(u16::MAX));
        self.retry_at_ms = now_ms.saturating_add(delay);
        self.enter(LinkState::Lost, now_ms);
        LinkEvent::Lost(LostReason::Busy)
    }

    /// Like [`Link::fail`], but waits the maximum backoff (definitive refusals).
    pub fn fail_hard<S: ByteStream>(
        &mut self,
        now_ms: u64,
        reason: LostReason,
        stream: &mut S,
    ) -> LinkEvent {
        self.backoff.saturate();
        self.fail(now_ms, reason, stream)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mock::MockStream;

    #[test]
    fn connects_and_runs() {
        let mut s = MockStream::new();
        let mut link = Link::new(LinkTiming::default());
        assert_eq!(link.state(), LinkState::Disconnected);
        assert_eq!(link.poll(0, &mut s), LinkEvent::Connected);
        assert_eq!(link.state(), LinkState::HelloSent);
        assert_eq!(s.connect_calls, 1);
        assert!(link.on_challenge(10));
        assert_eq!(link.state(), LinkState::Authenticating);
        assert!(!link.on_challenge(11), "second challenge is unexpected");
        assert!(link.on_welcome(20));
        assert!(link.is_running());
        assert_eq!(link.poll(500, &mut s), LinkEvent::None);
    }

    #[test]
    fn slow_connect_times_out() {
        let mut s = MockStream::new();
        s.connect_outcome = ConnectStatus::Connecting;
        let mut link = Link::new(LinkTiming::default());
        assert_eq!(link.poll(0, &mut s), LinkEvent::None);
        assert_eq!(link.state(), LinkState::Connecting);
        assert_eq!(link.poll(2999, &mut s), LinkEvent::None);
        assert_eq!(
            link.poll(3000, &mut s),
            LinkEvent::Lost(LostReason::ConnectTimeout)
        );
        assert!(s.close_calls >= 1);
    }

    #[test]
    fn handshake_timeout() {
        let mut s = MockStream::new();
        let mut link = Link::new(LinkTiming::default());
        link.poll(0, &mut s);
        assert_eq!(link.poll(1999, &mut s), LinkEvent::None);
        assert_eq!(
            link.poll(2000, &mut s),
            LinkEvent::Lost(LostReason::HandshakeTimeout)
        );
    }

    #[test]
    fn silence_and_close_are_lost() {
        let mut s = MockStream::new();
        let mut link = Link::new(LinkTiming::default());
        link.poll(0, &mut s);
        link.on_welcome(0);
        link.on_received(900);
        assert_eq!(link.poll(1899, &mut s), LinkEvent::None);
        assert_eq!(
            link.poll(1900, &mut s),
            LinkEvent::Lost(LostReason::Silence)
        );

        // reconnect, then the peer closes
        assert_eq!(link.poll(link.retry_at_ms(), &mut s), LinkEvent::Connected);
        link.on_welcome(link.retry_at_ms());
        s.peer_close();
        assert_eq!(
            link.poll(link.since_ms() + 10, &mut s),
            LinkEvent::Lost(LostReason::Closed)
        );
    }

    #[test]
    fn reconnect_backoff_doubles_and_caps_then_resets() {
        let mut s = MockStream::new();
        s.connect_outcome = ConnectStatus::Failed;
        let mut link = Link::new(LinkTiming::default());
        let mut now = 0;
        let mut delays = Vec::new();
        for _ in 0..8 {
            let ev = link.poll(now, &mut s);
            assert_eq!(ev, LinkEvent::Lost(LostReason::ConnectFailed));
            let retry = link.retry_at_ms();
            delays.push(retry - now);
            // nothing happens before the retry time
            assert_eq!(link.poll(retry - 1, &mut s), LinkEvent::None);
            now = retry;
        }
        assert_eq!(delays, vec![250, 500, 1000, 2000, 4000, 8000, 8000, 8000]);
        assert_eq!(s.connect_calls, 8);

        // the station comes back: connect, handshake, backoff resets
        s.connect_outcome = ConnectStatus::Connected;
        assert_eq!(link.poll(now, &mut s), LinkEvent::Connected);
        assert!(link.on_welcome(now));
        assert_eq!(link.backoff().peek(), 250);
        s.peer_close();
        link.poll(now + 1, &mut s);
        assert_eq!(link.retry_at_ms(), now + 1 + 250);
    }

    /// A link connected at 0 over a mock stream.
    fn connected() -> (MockStream, Link) {
        let mut s = MockStream::new();
        let mut link = Link::new(LinkTiming::default());
        link.poll(0, &mut s);
        (s, link)
    }

    #[test]
    fn busy_retries_soon_within_bounds_and_leaves_the_backoff() {
        let (mut s, mut link) = connected();
        // an earlier failure advanced the backoff to 500 ms
        link.fail(0, LostReason::Closed, &mut s);
        let backoff = link.backoff().peek();
        for (jitter, want) in [(0u16, 100u64), (u16::MAX, 300), (u16::MAX / 2, 199)] {
            assert_eq!(link.poll(link.retry_at_ms(), &mut s), LinkEvent::Connected);
            let now = link.since_ms() + 7;
            assert_eq!(
                link.fail_busy(now, jitter, &mut s),
                LinkEvent::Lost(LostReason::Busy)
            );
            assert_eq!(link.retry_at_ms() - now, want);
            assert_eq!(
                link.backoff().peek(),
                backoff,
                "busy does not advance the backoff"
            );
        }
        assert_eq!(link.last_lost(), Some(LostReason::Busy));
    }

    #[test]
    fn hard_failure_waits_the_cap() {
        let (mut s, mut link) = connected();
        link.fail_hard(5, LostReason::Rejected, &mut s);
        assert_eq!(link.retry_at_ms(), 5 + 8000);
        assert_eq!(link.last_lost(), Some(LostReason::Rejected));
    }
}
