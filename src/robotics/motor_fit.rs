//! Motor calibration fit (pure, no I/O): from calibration spins (one wheel driven with a raw
//! servo pulse for a known time, its travel measured by the camera) a least-squares line of
//! wheel speed against pulse per wheel, and from it the firmware's `trim_us` (the pulse of zero
//! speed minus the nominal 1500 us stop) and `gain` (nominal slope over measured slope: the
//! firmware multiplies its nominal pulse-per-speed by it), with residuals.
//!
//! The firmware (`firmware/core/src/wheels.rs`) maps a wheel speed `w` to the pulse
//! `stop + trim + s * w * span / speed_at_span * gain` (`s = -1` for a mirrored servo), so a
//! servo whose true speed is `s * k * (pulse - stop - trim)` is driven exactly when
//! `gain = (speed_at_span / span) / k`.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use swarmlab_protocol::{Wheel, WheelTrim};
use swarmlab_robot_core::wheels::{GAIN_RANGE, TRIM_RANGE_US};
use swarmlab_robot_core::{Calibration, ServoModel};

/// Fewest spins per wheel a fit accepts (two for the line, one more for a residual).
pub const MIN_SPINS: usize = 3;

/// One calibration spin as measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpinSample {
    pub wheel: Wheel,
    /// Raw servo pulse of the spinning wheel, microseconds.
    pub pulse_us: u16,
    /// Time over which `travel_m` was measured, seconds.
    pub duration_s: f64,
    /// Distance the wheel's contact point travelled (forward positive), metres.
    pub travel_m: f64,
}

/// What the fit needs to know about the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSettings {
    pub wheel_radius_m: f64,
    /// Nominal stop pulse, microseconds (1500).
    pub stop_us: f64,
    /// Nominal slope, rad/s per microsecond (14 rad/s over 500 us).
    pub nominal_slope: f64,
    /// `[left, right]`: the servo is mounted mirrored (a forward speed needs a pulse below
    /// stop), as the firmware's default calibration says.
    pub inverted: [bool; 2],
}

impl FitSettings {
    /// The firmware's servo model and default mounting with the given wheel radius.
    pub fn firmware_defaults(wheel_radius_m: f64) -> Self {
        let servo = ServoModel::default();
        let cal = Calibration::default();
        Self {
            wheel_radius_m,
            stop_us: f64::from(servo.stop_us),
            nominal_slope: f64::from(servo.speed_at_span_rad_s) / f64::from(servo.span_us),
            inverted: [cal.wheels[0].inverted, cal.wheels[1].inverted],
        }
    }
}

/// The fitted line of one wheel.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WheelFit {
    /// Pulse of zero speed minus the nominal stop, microseconds (the firmware's `trim_us`).
    pub trim_us: f64,
    /// Nominal slope over the measured slope (the firmware's `gain`).
    pub gain: f64,
    /// Measured forward wheel speed per microsecond of pulse, rad/s/us (negative for a mirrored
    /// servo).
    pub slope_rad_s_per_us: f64,
    /// Pulse of zero speed, microseconds.
    pub zero_pulse_us: f64,
    /// Standard errors of `trim_us` and `gain` from the residuals (0 with exactly 2 dof short).
    pub trim_stderr_us: f64,
    pub gain_stderr: f64,
    /// Measured minus fitted speed per spin (in the order given), rad/s.
    pub residuals_rad_s: Vec<f64>,
    pub residual_rms_rad_s: f64,
    pub residual_max_rad_s: f64,
    pub spins: usize,
}

impl WheelFit {
    /// The firmware's message part.
    pub fn trim(&self) -> WheelTrim {
        WheelTrim {
            trim_us: self.trim_us as f32,
            gain: self.gain as f32,
        }
    }
}

/// Both wheels.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotorFit {
    pub left: WheelFit,
    pub right: WheelFit,
}

/// Why spins cannot be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("wheel radius must be finite and > 0, got {0}")]
    BadGeometry(f64),
    #[error("spin {index}: duration must be > 0 s, got {duration_s}")]
    ZeroDuration { index: usize, duration_s: f64 },
    #[error("spin {index}: {what} is not finite")]
    NonFinite { index: usize, what: &'static str },
    #[error("{wheel} wheel: {got} spins, need at least {need}")]
    TooFewSpins {
        wheel: &'static str,
        got: usize,
        need: usize,
    },
    #[error("{wheel} wheel: the spins need pulses on both sides of {stop_us} us")]
    OneSided { wheel: &'static str, stop_us: f64 },
    #[error("{wheel} wheel: the speed does not follow the pulse (slope {slope:.3e} rad/s per us)")]
    Flat { wheel: &'static str, slope: f64 },
    #[error(
        "{wheel} wheel turns the other way than its servo mounting (slope {slope:.3e} rad/s per \
         us); the firmware's `inverted` setting does not match the robot"
    )]
    WrongDirection { wheel: &'static str, slope: f64 },
    #[error("{wheel} wheel: fitted {what} = {value:.3} is outside the firmware's range {range}")]
    OutOfRange {
        wheel: &'static str,
        what: &'static str,
        value: f64,
        range: String,
    },
}

fn name(w: Wheel) -> &'static str {
    match w {
        Wheel::Left => "left",
        Wheel::Right => "right",
    }
}

/// Fits both wheels. Every spin is checked first (finite, positive duration); then each wheel
/// needs [`MIN_SPINS`] spins with pulses on both sides of stop, a slope of the mounting's sign
/// above 5 % of nominal, and a trim and gain the firmware accepts.
pub fn fit_motors(spins: &[SpinSample], s: &FitSettings) -> Result<MotorFit, FitError> {
    if !(s.wheel_radius_m.is_finite() && s.wheel_radius_m > 0.0) {
        return Err(FitError::BadGeometry(s.wheel_radius_m));
    }
    for (index, sp) in spins.iter().enumerate() {
        if !sp.duration_s.is_finite() {
            return Err(FitError::NonFinite {
                index,
                what: "duration",
            });
        }
        if !sp.travel_m.is_finite() {
            return Err(FitError::NonFinite {
                index,
                what: "travel",
            });
        }
        if sp.duration_s <= 0.0 {
            return Err(FitError::ZeroDuration {
                index,
                duration_s: sp.duration_s,
            });
        }
    }
    Ok(MotorFit {
        left: fit_wheel(spins, Wheel::Left, s)?,
        right: fit_wheel(spins, Wheel::Right, s)?,
    })
}

fn fit_wheel(spins: &[SpinSample], wheel: Wheel, s: &FitSettings) -> Result<WheelFit, FitError> {
    let wname = name(wheel);
    let pts: Vec<(f64, f64)> = spins
        .iter()
        .filter(|sp| sp.wheel == wheel)
        .map(|sp| {
            (
                f64::from(sp.pulse_us),
                sp.travel_m / (s.wheel_radius_m * sp.duration_s),
            )
        })
        .collect();
    if pts.len() < MIN_SPINS {
        return Err(FitError::TooFewSpins {
            wheel: wname,
            got: pts.len(),
            need: MIN_SPINS,
        });
    }
    if !(pts.iter().any(|p| p.0 < s.stop_us) && pts.iter().any(|p| p.0 > s.stop_us)) {
        return Err(FitError::OneSided {
            wheel: wname,
            stop_us: s.stop_us,
        });
    }
    // speed = a + c (pulse - stop): least squares in centred pulses (well conditioned)
    let n = pts.len();
    let a_mat = DMatrix::from_fn(n, 2, |i, j| if j == 0 { 1.0 } else { pts[i].0 - s.stop_us });
    let b = DVector::from_iterator(n, pts.iter().map(|p| p.1));
    let svd = a_mat.clone().svd(true, true);
    let x = svd.solve(&b, 1e-12).map_err(|_| FitError::OneSided {
        wheel: wname,
        stop_us: s.stop_us,
    })?;
    let (a, c) = (x[0], x[1]);
    let sign = if s.inverted[wheel.index()] { -1.0 } else { 1.0 };
    if c.abs() < 0.05 * s.nominal_slope {
        return Err(FitError::Flat {
            wheel: wname,
            slope: c,
        });
    }
    if c * sign < 0.0 {
        return Err(FitError::WrongDirection {
            wheel: wname,
            slope: c,
        });
    }
    let trim = -a / c;
    let gain = s.nominal_slope / (c * sign);
    let residuals: Vec<f64> = (&b - &a_mat * &x).iter().copied().collect();
    let ss: f64 = residuals.iter().map(|r| r * r).sum();
    let rms = (ss / n as f64).sqrt();
    let max = residuals.iter().fold(0.0f64, |m, r| m.max(r.abs()));
    // parameter covariance sigma^2 (A^T A)^-1, propagated to trim = -a/c and gain = k/c
    let (trim_se, gain_se) = if n > 2 {
        let sigma2 = ss / (n - 2) as f64;
        let ata = a_mat.transpose() * &a_mat;
        match ata.try_inverse() {
            Some(inv) => {
                let (vaa, vcc, vac) = (
                    inv[(0, 0)] * sigma2,
                    inv[(1, 1)] * sigma2,
                    inv[(0, 1)] * sigma2,
                );
                // d trim = -da/c + a dc / c^2 ; d gain = -gain dc / c
                let (ta, tc) = (-1.0 / c, a / (c * c));
                let tvar = ta * ta * vaa + tc * tc * vcc + 2.0 * ta * tc * vac;
                let gvar = (gain / c).powi(2) * vcc;
                (tvar.max(0.0).sqrt(), gvar.max(0.0).sqrt())
            }
            None => (0.0, 0.0),
        }
    } else {
        (0.0, 0.0)
    };
    if !(trim.is_finite() && trim.abs() <= f64::from(TRIM_RANGE_US)) {
        return Err(FitError::OutOfRange {
            wheel: wname,
            what: "trim_us",
            value: trim,
            range: format!("[-{TRIM_RANGE_US}, {TRIM_RANGE_US}] us"),
        });
    }
    if !(gain.is_finite() && gain >= f64::from(GAIN_RANGE.0) && gain <= f64::from(GAIN_RANGE.1)) {
        return Err(FitError::OutOfRange {
            wheel: wname,
            what: "gain",
            value: gain,
            range: format!("[{}, {}]", GAIN_RANGE.0, GAIN_RANGE.1),
        });
    }
    Ok(WheelFit {
        trim_us: trim,
        gain,
        slope_rad_s_per_us: c,
        zero_pulse_us: s.stop_us + trim,
        trim_stderr_us: trim_se,
        gain_stderr: gain_se,
        residuals_rad_s: residuals,
        residual_rms_rad_s: rms,
        residual_max_rad_s: max,
        spins: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const PULSES: [u16; 6] = [1300, 1380, 1440, 1560, 1620, 1700];

    /// Spins of a robot whose servos have true trims and gains, as the firmware defines them.
    fn synth(trim: [f64; 2], gain: [f64; 2], noise_rad_s: f64, seed: u64) -> Vec<SpinSample> {
        let s = FitSettings::firmware_defaults(0.028);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = Normal::new(0.0, noise_rad_s.max(1e-300)).unwrap();
        let mut out = Vec::new();
        for (i, wheel) in [Wheel::Left, Wheel::Right].into_iter().enumerate() {
            let sign = if s.inverted[i] { -1.0 } else { 1.0 };
            for p in PULSES {
                let k = s.nominal_slope / gain[i];
                let mut w = sign * k * (f64::from(p) - 1500.0 - trim[i]);
                if noise_rad_s > 0.0 {
                    w += n.sample(&mut rng);
                }
                let duration_s = 1.5;
                out.push(SpinSample {
                    wheel,
                    pulse_us: p,
                    duration_s,
                    travel_m: w * 0.028 * duration_s,
                });
            }
        }
        out
    }

    #[test]
    fn exact_data_gives_the_truth() {
        let s = FitSettings::firmware_defaults(0.028);
        let f = fit_motors(&synth([12.0, -20.0], [1.1, 0.85], 0.0, 1), &s).unwrap();
        assert!((f.left.trim_us - 12.0).abs() < 1e-9, "{f:?}");
        assert!((f.left.gain - 1.1).abs() < 1e-9);
        assert!((f.right.trim_us + 20.0).abs() < 1e-9);
        assert!((f.right.gain - 0.85).abs() < 1e-9);
        assert!(f.right.slope_rad_s_per_us < 0.0, "mirrored servo");
        assert!(f.left.residual_max_rad_s < 1e-9 && f.left.spins == 6);
        assert_eq!(f.left.residuals_rad_s.len(), 6);
        assert!((f.left.zero_pulse_us - 1512.0).abs() < 1e-9);
        let t = f.right.trim();
        assert!((t.trim_us + 20.0).abs() < 1e-4 && (t.gain - 0.85).abs() < 1e-6);
    }

    #[test]
    fn noisy_data_within_its_standard_error() {
        let s = FitSettings::firmware_defaults(0.028);
        // 0.1 rad/s noise on about 1.7..5.6 rad/s
        for seed in 0..20 {
            let f = fit_motors(&synth([25.0, 8.0], [0.9, 1.2], 0.1, seed), &s).unwrap();
            for (w, trim, gain) in [(&f.left, 25.0, 0.9), (&f.right, 8.0, 1.2)] {
                assert!(w.trim_stderr_us > 0.0 && w.gain_stderr > 0.0);
                assert!(
                    (w.trim_us - trim).abs() < 5.0 * w.trim_stderr_us + 1e-6,
                    "{w:?}"
                );
                assert!((w.gain - gain).abs() < 5.0 * w.gain_stderr + 1e-6, "{w:?}");
                assert!((w.trim_us - trim).abs() < 5.0, "{w:?}");
                assert!((w.gain - gain).abs() < 0.05, "{w:?}");
                assert!(w.residual_rms_rad_s > 0.02 && w.residual_rms_rad_s < 0.3);
            }
        }
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let s = FitSettings::firmware_defaults(0.028);
        let good = synth([0.0, 0.0], [1.0, 1.0], 0.0, 0);
        // too few spins of one wheel
        let few: Vec<_> = good
            .iter()
            .copied()
            .filter(|p| p.wheel == Wheel::Left || p.pulse_us > 1600)
            .collect();
        assert!(matches!(
            fit_motors(&few, &s),
            Err(FitError::TooFewSpins {
                wheel: "right",
                got: 2,
                need: 3
            })
        ));
        assert!(matches!(
            fit_motors(&[], &s),
            Err(FitError::TooFewSpins {
                wheel: "left",
                got: 0,
                ..
            })
        ));
        let mut zero = good.clone();
        zero[3].duration_s = 0.0;
        assert!(matches!(
            fit_motors(&zero, &s),
            Err(FitError::ZeroDuration { index: 3, .. })
        ));
        let mut nan = good.clone();
        nan[7].travel_m = f64::NAN;
        assert_eq!(
            fit_motors(&nan, &s),
            Err(FitError::NonFinite {
                index: 7,
                what: "travel"
            })
        );
        let mut inf = good.clone();
        inf[0].duration_s = f64::INFINITY;
        assert!(matches!(
            fit_motors(&inf, &s),
            Err(FitError::NonFinite { index: 0, .. })
        ));
        let one_sided: Vec<_> = good.iter().copied().filter(|p| p.pulse_us > 1500).collect();
        assert!(matches!(
            fit_motors(&one_sided, &s),
            Err(FitError::OneSided { wheel: "left", .. })
        ));
        let flat: Vec<_> = good
            .iter()
            .map(|p| SpinSample {
                travel_m: 0.001,
                ..*p
            })
            .collect();
        assert!(matches!(fit_motors(&flat, &s), Err(FitError::Flat { .. })));
        let mut swapped = s;
        swapped.inverted = [true, true];
        assert!(matches!(
            fit_motors(&good, &swapped),
            Err(FitError::WrongDirection { wheel: "left", .. })
        ));
        let off = synth([260.0, 0.0], [1.0, 1.0], 0.0, 0);
        let e = fit_motors(&off, &s).unwrap_err();
        assert!(
            matches!(
                e,
                FitError::OutOfRange {
                    what: "trim_us",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("left wheel"), "{e}");
        let weak = synth([0.0, 0.0], [1.0, 6.0], 0.0, 0);
        assert!(matches!(
            fit_motors(&weak, &s),
            Err(FitError::OutOfRange {
                wheel: "right",
                what: "gain",
                ..
            })
        ));
        let mut geo = s;
        geo.wheel_radius_m = 0.0;
        assert_eq!(fit_motors(&good, &geo), Err(FitError::BadGeometry(0.0)));
    }
}
