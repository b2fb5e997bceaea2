//! Firmware side of the motor calibration routine: spin one wheel with a raw pulse for a
//! requested duration (the camera measures its speed), report, and accept the trim and gain the
//! station fits.
//!
//! Station procedure (per wheel): send `calibrate` for a few pulses on both sides of stop
//! (e.g. 1300, 1400, 1450, 1550, 1600, 1700 us, 2-3 s each), measure the wheel's angular speed
//! from the marker's motion, fit `speed = k (pulse - 1500 - trim)` and send `store_calibration`
//! with `trim_us = trim`, `gain = (14 rad/s / 500 us) / k`.

use swarmlab_protocol::{Calibrate, CalibrationReport, Wheel, MAX_CALIBRATION_MS, PULSE_RANGE_US};

/// Why a calibration request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationError {
    /// Pulse outside 1000..=2000 us.
    PulseOutOfRange,
    /// Duration zero or above the maximum.
    BadDuration,
}

#[derive(Debug, Clone, Copy)]
struct Spin {
    wheel: Wheel,
    pulse_us: u16,
    start_ms: u64,
    duration_ms: u32,
}

/// The calibration spin in progress, if any.
#[derive(Debug, Clone, Copy, Default)]
pub struct CalibrationRoutine {
    spin: Option<Spin>,
}

impl CalibrationRoutine {
    /// Idle.
    pub const fn new() -> Self {
        Self { spin: None }
    }

    /// Starts a spin; a spin already running is replaced (its report is returned as aborted).
    pub fn start(
        &mut self,
        cmd: &Calibrate,
        now_ms: u64,
    ) -> Result<Option<CalibrationReport>, CalibrationError> {
        if !PULSE_RANGE_US.contains(&cmd.pulse_us) {
            return Err(CalibrationError::PulseOutOfRange);
        }
        if cmd.duration_ms == 0 || cmd.duration_ms > MAX_CALIBRATION_MS {
            return Err(CalibrationError::BadDuration);
        }
        let previous = self.abort(now_ms);
        self.spin = Some(Spin {
            wheel: cmd.wheel,
            pulse_us: cmd.pulse_us,
            start_ms: now_ms,
            duration_ms: cmd.duration_ms,
        });
        Ok(previous)
    }

    /// True while spinning.
    pub fn active(&self) -> bool {
        self.spin.is_some()
    }

    /// Ends the spin when its time is up, returning the report.
    pub fn poll(&mut self, now_ms: u64) -> Option<CalibrationReport> {
        let spin = self.spin?;
        let elapsed = now_ms.saturating_sub(spin.start_ms);
        if elapsed >= u64::from(spin.duration_ms) {
            self.spin = None;
            Some(CalibrationReport {
                wheel: spin.wheel,
                pulse_us: spin.pulse_us,
                duration_ms: spin.duration_ms,
                aborted: false,
            })
        } else {
            None
        }
    }

    /// Cuts the spin short, returning its report if one was running.
    pub fn abort(&mut self, now_ms: u64) -> Option<CalibrationReport> {
        let spin = self.spin.take()?;
        let elapsed = now_ms.saturating_sub(spin.start_ms);
        Some(CalibrationReport {
            wheel: spin.wheel,
            pulse_us: spin.pulse_us,
            duration_ms: u32::try_from(elapsed)
                .unwrap_or(u32::MAX)
                .min(spin.duration_ms),
            aborted: true,
        })
    }

    /// Raw pulses `[left, right]` for the spin (`None` when idle); `stop` gives the stop pulse
    /// of each wheel for the one that does not spin.
    pub fn pulses(&self, stop: [u16; 2]) -> Option<[u16; 2]> {
        let spin = self.spin?;
        let mut p = stop;
        p[spin.wheel.index()] = spin.pulse_us;
        Some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(pulse_us: u16, duration_ms: u32) -> Calibrate {
        Calibrate {
            wheel: Wheel::Right,
            pulse_us,
            duration_ms,
        }
    }

    #[test]
    fn spin_runs_for_its_duration() {
        let mut c = CalibrationRoutine::new();
        assert_eq!(c.start(&cmd(1700, 2000), 100), Ok(None));
        assert_eq!(c.pulses([1500, 1490]), Some([1500, 1700]));
        assert_eq!(c.poll(2099), None);
        let r = c.poll(2100).unwrap();
        assert!(!r.aborted && r.duration_ms == 2000 && r.pulse_us == 1700);
        assert!(!c.active());
        assert_eq!(c.pulses([1500, 1500]), None);
    }

    #[test]
    fn abort_and_validation() {
        let mut c = CalibrationRoutine::new();
        assert_eq!(
            c.start(&cmd(999, 100), 0),
            Err(CalibrationError::PulseOutOfRange)
        );
        assert_eq!(
            c.start(&cmd(2001, 100), 0),
            Err(CalibrationError::PulseOutOfRange)
        );
        assert_eq!(
            c.start(&cmd(1600, 0), 0),
            Err(CalibrationError::BadDuration)
        );
        assert_eq!(
            c.start(&cmd(1600, MAX_CALIBRATION_MS + 1), 0),
            Err(CalibrationError::BadDuration)
        );
        c.start(&cmd(1600, 1000), 0).unwrap();
        let r = c.abort(300).unwrap();
        assert!(r.aborted && r.duration_ms == 300);
        assert_eq!(c.abort(400), None);
    }
}
