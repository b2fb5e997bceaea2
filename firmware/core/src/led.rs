//! Status LED blink pattern per robot state.

/// What the LED shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LedPattern {
    /// Off: no connection, waiting to retry (short flash every 2 s).
    Offline,
    /// Connecting or in the handshake: fast blink, 5 Hz.
    Connecting,
    /// Running, wheels stopped (idle, stopped or watchdog): slow blink, 1 Hz.
    RunningStopped,
    /// Running and driving: solid on.
    Driving,
    /// Calibration spin: double flash every second.
    Calibrating,
}

impl LedPattern {
    /// Whether the LED is on at `now_ms`.
    pub fn is_on(self, now_ms: u64) -> bool {
        match self {
            LedPattern::Offline => now_ms % 2000 < 100,
            LedPattern::Connecting => now_ms % 200 < 100,
            LedPattern::RunningStopped => now_ms % 1000 < 500,
            LedPattern::Driving => true,
            LedPattern::Calibrating => {
                let t = now_ms % 1000;
                t < 100 || (200..300).contains(&t)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn duty(p: LedPattern) -> u32 {
        (0..2000).filter(|&t| p.is_on(t)).count() as u32
    }

    #[test]
    fn patterns_are_distinct() {
        assert_eq!(duty(LedPattern::Offline), 100);
        assert_eq!(duty(LedPattern::Connecting), 1000);
        assert_eq!(duty(LedPattern::RunningStopped), 1000);
        assert_eq!(duty(LedPattern::Driving), 2000);
        assert_eq!(duty(LedPattern::Calibrating), 400);
        assert!(LedPattern::Connecting.is_on(0) && !LedPattern::Connecting.is_on(150));
    }
}
