//! Telemetry inputs: link quality over a sliding second and a filtered battery voltage.

/// Fraction of expected drive commands received, measured over windows of one second from the
/// sequence numbers: `received / (last_seq - first_seq + 1)`, or by the expected count at the
/// station's tick rate when fewer than two commands arrived.
#[derive(Debug, Clone, Copy)]
pub struct LinkQuality {
    window_ms: u64,
    expected_per_window: u32,
    window_start_ms: u64,
    received: u32,
    first_seq: Option<u32>,
    last_seq: u32,
    quality: u8,
}

impl LinkQuality {
    /// A meter expecting `tick_hz` commands per second.
    pub fn new(tick_hz: u16) -> Self {
        Self {
            window_ms: 1000,
            expected_per_window: u32::from(tick_hz.max(1)),
            window_start_ms: 0,
            received: 0,
            first_seq: None,
            last_seq: 0,
            quality: 0,
        }
    }

    /// Restarts measuring at `now_ms` (new connection, new tick rate).
    pub fn reset(&mut self, now_ms: u64, tick_hz: u16) {
        *self = Self::new(tick_hz);
        self.window_start_ms = now_ms;
    }

    /// Records an accepted drive command.
    pub fn on_drive(&mut self, seq: u32) {
        if self.first_seq.is_none() {
            self.first_seq = Some(seq);
        }
        self.last_seq = seq;
        self.received = self.received.saturating_add(1);
    }

    /// Closes the window when it is over.
    pub fn poll(&mut self, now_ms: u64) {
        if now_ms.saturating_sub(self.window_start_ms) < self.window_ms {
            return;
        }
        let span = match self.first_seq {
            Some(first) if self.received >= 2 => {
                self.last_seq.wrapping_sub(first).saturating_add(1)
            }
            _ => self.expected_per_window,
        };
        let q = u64::from(self.received) * 100 / u64::from(span.max(1));
        self.quality = u8::try_from(q.min(100)).unwrap_or(100);
        self.window_start_ms = now_ms;
        self.received = 0;
        self.first_seq = None;
    }

    /// Quality of the last complete window, percent.
    pub fn percent(&self) -> u8 {
        self.quality
    }
}

/// Battery voltage, sampled at most every `interval_ms` and smoothed (exponential average).
#[derive(Debug, Clone, Copy)]
pub struct BatteryMonitor {
    interval_ms: u64,
    last_sample_ms: Option<u64>,
    volts: f32,
    read_errors: u32,
}

impl BatteryMonitor {
    /// Samples every `interval_ms`.
    pub fn new(interval_ms: u64) -> Self {
        Self {
            interval_ms,
            last_sample_ms: None,
            volts: 0.0,
            read_errors: 0,
        }
    }

    /// Samples `adc` if due.
    pub fn poll<B: crate::hal::BatteryAdc>(&mut self, now_ms: u64, adc: &mut B) {
        let due = match self.last_sample_ms {
            None => true,
            Some(t) => now_ms.saturating_sub(t) >= self.interval_ms,
        };
        if !due {
            return;
        }
        self.last_sample_ms = Some(now_ms);
        match adc.read_volts() {
            Ok(v) if v.is_finite() && v >= 0.0 => {
                self.volts = if self.volts == 0.0 {
                    v
                } else {
                    0.7 * self.volts + 0.3 * v
                };
            }
            _ => self.read_errors = self.read_errors.saturating_add(1),
        }
    }

    /// Filtered voltage, 0 if never read.
    pub fn volts(&self) -> f32 {
        self.volts
    }

    /// Failed reads.
    pub fn read_errors(&self) -> u32 {
        self.read_errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mock::MockBattery;

    #[test]
    fn quality_counts_gaps() {
        let mut q = LinkQuality::new(20);
        q.reset(0, 20);
        for seq in 1..=20 {
            if seq % 4 != 2 {
                q.on_drive(seq);
            }
        }
        q.poll(999);
        assert_eq!(q.percent(), 0, "window not over");
        q.poll(1000);
        assert_eq!(q.percent(), 75);
        q.poll(2000);
        assert_eq!(q.percent(), 0, "nothing received");
    }

    #[test]
    fn battery_is_sampled_and_filtered() {
        let mut adc = MockBattery::new(5.0);
        let mut b = BatteryMonitor::new(1000);
        b.poll(0, &mut adc);
        assert_eq!(b.volts(), 5.0);
        adc.volts = 4.0;
        b.poll(500, &mut adc);
        assert_eq!(b.volts(), 5.0, "not due");
        b.poll(1000, &mut adc);
        assert!((b.volts() - 4.7).abs() < 1e-5);
        adc.fail = true;
        b.poll(2000, &mut adc);
        assert_eq!(b.read_errors(), 1);
    }
}
