//! Command watchdog: wheels stop when no valid drive command arrived for a timeout (250 ms),
//! and from boot (or reconnect) until the first command.

/// The command watchdog. Time is in milliseconds from any monotonic epoch.
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    timeout_ms: u64,
    last_feed_ms: Option<u64>,
    trips: u32,
    tripped: bool,
}

impl Watchdog {
    /// A watchdog that is expired until first fed.
    pub const fn new(timeout_ms: u64) -> Self {
        Self {
            timeout_ms,
            last_feed_ms: None,
            trips: 0,
            tripped: false,
        }
    }

    /// The timeout in milliseconds.
    pub const fn timeout_ms(&self) -> u64 {
        self.timeout_ms
    }

    /// Records a valid command at `now_ms`.
    pub fn feed(&mut self, now_ms: u64) {
        self.last_feed_ms = Some(now_ms);
        self.tripped = false;
    }

    /// Forgets the last command: expired until fed again (on disconnect).
    pub fn disarm(&mut self) {
        self.last_feed_ms = None;
        self.tripped = false;
    }

    /// True when the wheels must be stopped: never fed, or last fed `timeout_ms` or more ago.
    pub fn expired(&self, now_ms: u64) -> bool {
        match self.last_feed_ms {
            None => true,
            Some(t) => now_ms.saturating_sub(t) >= self.timeout_ms,
        }
    }

    /// Like [`Watchdog::expired`], also counting transitions from fed to expired.
    pub fn check(&mut self, now_ms: u64) -> bool {
        let expired = self.expired(now_ms);
        if expired && self.last_feed_ms.is_some() && !self.tripped {
            self.tripped = true;
            self.trips = self.trips.saturating_add(1);
        }
        expired
    }

    /// True if the watchdog expired after having been fed (as opposed to never fed).
    pub fn tripped(&self) -> bool {
        self.tripped
    }

    /// How many times the watchdog expired after a command.
    pub fn trips(&self) -> u32 {
        self.trips
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::Clock;
    use crate::mock::MockClock;

    #[test]
    fn stopped_at_boot_until_first_command() {
        let clock = MockClock::new();
        let mut wd = Watchdog::new(250);
        for _ in 0..10 {
            assert!(wd.check(clock.now_ms()));
            clock.advance_ms(100);
        }
        assert!(!wd.tripped());
        assert_eq!(wd.trips(), 0);
        wd.feed(clock.now_ms());
        assert!(!wd.check(clock.now_ms()));
    }

    #[test]
    fn expires_exactly_at_timeout() {
        let clock = MockClock::new();
        clock.advance_ms(1000);
        let mut wd = Watchdog::new(250);
        wd.feed(clock.now_ms());
        clock.advance_ms(249);
        assert!(!wd.check(clock.now_ms()));
        clock.advance_ms(1);
        assert!(wd.check(clock.now_ms()));
        assert!(wd.tripped());
        assert_eq!(wd.trips(), 1);
        clock.advance_ms(500);
        assert!(wd.check(clock.now_ms()));
        assert_eq!(wd.trips(), 1, "one trip per silence");
    }

    #[test]
    fn commands_at_20hz_keep_it_fed() {
        let clock = MockClock::new();
        let mut wd = Watchdog::new(250);
        for _ in 0..100 {
            wd.feed(clock.now_ms());
            clock.advance_ms(50);
            assert!(!wd.check(clock.now_ms()));
        }
        // four lost commands in a row (200 ms) are tolerated, five (250 ms) are not
        clock.advance_ms(150);
        assert!(!wd.check(clock.now_ms()));
        clock.advance_ms(50);
        assert!(wd.check(clock.now_ms()));
    }

    #[test]
    fn disarm_stops_until_next_command() {
        let mut wd = Watchdog::new(250);
        wd.feed(10);
        assert!(!wd.expired(20));
        wd.disarm();
        assert!(wd.expired(20));
        wd.feed(30);
        assert!(!wd.expired(279));
        assert!(wd.expired(280));
    }

    #[test]
    fn clock_going_backwards_is_not_a_panic() {
        let mut wd = Watchdog::new(250);
        wd.feed(1000);
        assert!(!wd.check(10));
    }
}
