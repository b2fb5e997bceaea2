//! Wheel travel from camera poses (pure): a differential-drive robot's tracked poses turned
//! into the distance each wheel's contact point covered, and a wheel's mean speed over a time
//! window by a least-squares line through that travel. Used by the motor calibration.
//!
//! Between two frames the centre moves along an arc: its length is the chord projected on the
//! mid heading, times `(d/2) / sin(d/2)` for a heading change `d`; the left wheel covers
//! `arc - axle d / 2`, the right `arc + axle d / 2`. The sum telescopes, so camera noise does
//! not accumulate over a long track (only each frame's own noise, weighted by the heading
//! change between frames, adds up).

use super::Pose;

/// A pose seen at a time (seconds on any clock).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrackPoint {
    pub t_s: f64,
    pub pose: Pose,
}

/// Why a speed cannot be measured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OdometryError {
    #[error("axle length must be finite and > 0, got {0}")]
    BadAxle(f64),
    #[error("window {from_s:.3}..{to_s:.3} s holds {got} camera frames, need at least {need}")]
    TooFewFrames {
        from_s: f64,
        to_s: f64,
        got: usize,
        need: usize,
    },
    #[error("frame {0} is not finite")]
    NonFinite(usize),
}

/// Frames a window needs for a speed.
pub const MIN_FRAMES: usize = 3;

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// Cumulative travel `[left, right]` of the wheels at every point (0 at the first), metres.
/// Headings may be wrapped or unwrapped: each step is taken as the shortest turn.
pub fn wheel_travel(track: &[TrackPoint], axle_m: f64) -> Result<Vec<[f64; 2]>, OdometryError> {
    if !(axle_m.is_finite() && axle_m > 0.0) {
        return Err(OdometryError::BadAxle(axle_m));
    }
    if let Some(i) = track
        .iter()
        .position(|p| !(p.t_s.is_finite() && p.pose.is_finite()))
    {
        return Err(OdometryError::NonFinite(i));
    }
    let mut out = Vec::with_capacity(track.len());
    let mut acc = [0.0f64; 2];
    if !track.is_empty() {
        out.push(acc);
    }
    for w in track.windows(2) {
        let (a, b) = (w[0].pose, w[1].pose);
        let d = wrap(b.theta - a.theta);
        let mid = a.theta + 0.5 * d;
        let chord = (b.x - a.x) * mid.cos() + (b.y - a.y) * mid.sin();
        let half = 0.5 * d;
        let arc = if half.abs() < 1e-9 {
            chord
        } else {
            chord * half / half.sin()
        };
        acc[0] += arc - 0.5 * axle_m * d;
        acc[1] += arc + 0.5 * axle_m * d;
        out.push(acc);
    }
    Ok(out)
}

/// Mean speed `[left, right]` of the wheels' contact points (m/s) over the frames with
/// `from_s <= t <= to_s`: the least-squares slope of travel against time.
pub fn window_speed(
    track: &[TrackPoint],
    travel: &[[f64; 2]],
    from_s: f64,
    to_s: f64,
) -> Result<[f64; 2], OdometryError> {
    let idx: Vec<usize> = track
        .iter()
        .enumerate()
        .filter(|(i, p)| *i < travel.len() && p.t_s >= from_s && p.t_s <= to_s)
        .map(|(i, _)| i)
        .collect();
    let too_few = || OdometryError::TooFewFrames {
        from_s,
        to_s,
        got: idx.len(),
        need: MIN_FRAMES,
    };
    if idx.len() < MIN_FRAMES {
        return Err(too_few());
    }
    let n = idx.len() as f64;
    let tm = idx.iter().map(|&i| track[i].t_s).sum::<f64>() / n;
    let stt: f64 = idx.iter().map(|&i| (track[i].t_s - tm).powi(2)).sum();
    if stt <= 0.0 {
        return Err(too_few());
    }
    let mut out = [0.0; 2];
    for (k, o) in out.iter_mut().enumerate() {
        let sm = idx.iter().map(|&i| travel[i][k]).sum::<f64>() / n;
        let sts: f64 = idx
            .iter()
            .map(|&i| (track[i].t_s - tm) * (travel[i][k] - sm))
            .sum();
        *o = sts / stt;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const AXLE: f64 = 0.085;

    /// The exact track of a unicycle with wheel speeds (m/s) `[l, r]`, sampled every `dt`.
    fn drive(start: Pose, wheels: [f64; 2], dt: f64, n: usize, t0: f64) -> Vec<TrackPoint> {
        let (v, om) = (
            0.5 * (wheels[0] + wheels[1]),
            (wheels[1] - wheels[0]) / AXLE,
        );
        (0..n)
            .map(|k| {
                let t = k as f64 * dt;
                let th = start.theta + om * t;
                let (x, y) = if om.abs() < 1e-12 {
                    (
                        start.x + v * t * start.theta.cos(),
                        start.y + v * t * start.theta.sin(),
                    )
                } else {
                    (
                        start.x + v / om * (th.sin() - start.theta.sin()),
                        start.y - v / om * (th.cos() - start.theta.cos()),
                    )
                };
                TrackPoint {
                    t_s: t0 + t,
                    pose: Pose {
                        x,
                        y,
                        theta: wrap(th),
                    },
                }
            })
            .collect()
    }

    #[test]
    fn arcs_and_pivots_give_exact_wheel_travel() {
        let start = Pose {
            x: 0.1,
            y: -0.2,
            theta: 2.9,
        };
        // pivot about the left wheel, several turns (headings wrap many times), and a general arc
        for wheels in [
            [0.0, 0.16],
            [-0.05, 0.0],
            [0.03, 0.11],
            [0.1, 0.1],
            [0.2, -0.2],
        ] {
            let track = drive(start, wheels, 0.05, 81, 3.0);
            let tr = wheel_travel(&track, AXLE).unwrap();
            let last = tr[tr.len() - 1];
            for k in 0..2 {
                assert!(
                    (last[k] - wheels[k] * 4.0).abs() < 1e-9,
                    "{wheels:?} {last:?}"
                );
            }
            let sp = window_speed(&track, &tr, 3.5, 6.5).unwrap();
            for k in 0..2 {
                assert!((sp[k] - wheels[k]).abs() < 1e-9, "{sp:?}");
            }
        }
    }

    #[test]
    fn camera_noise_does_not_accumulate() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (np, nt) = (
            Normal::new(0.0, 0.002).unwrap(),
            Normal::new(0.0, 0.01).unwrap(),
        );
        let mut track = drive(Pose::default(), [0.0, 0.12], 0.05, 201, 0.0);
        for p in &mut track {
            p.pose.x += np.sample(&mut rng);
            p.pose.y += np.sample(&mut rng);
            p.pose.theta += nt.sample(&mut rng);
        }
        let tr = wheel_travel(&track, AXLE).unwrap();
        let sp = window_speed(&track, &tr, 0.0, 10.0).unwrap();
        // 1.2 m of travel in 200 frames: a random walk of 2 mm steps would be ~4 cm off
        assert!((tr[200][1] - 1.2).abs() < 0.01, "{:?}", tr[200]);
        assert!(
            (sp[1] - 0.12).abs() < 0.002 && sp[0].abs() < 0.002,
            "{sp:?}"
        );
    }

    #[test]
    fn bad_input() {
        let track = drive(Pose::default(), [0.1, 0.1], 0.05, 10, 0.0);
        assert_eq!(wheel_travel(&track, 0.0), Err(OdometryError::BadAxle(0.0)));
        let mut nan = track.clone();
        nan[4].pose.y = f64::NAN;
        assert_eq!(wheel_travel(&nan, AXLE), Err(OdometryError::NonFinite(4)));
        let tr = wheel_travel(&track, AXLE).unwrap();
        let e = window_speed(&track, &tr, 0.0, 0.08).unwrap_err();
        assert!(
            matches!(
                e,
                OdometryError::TooFewFrames {
                    got: 2,
                    need: 3,
                    ..
                }
            ),
            "{e}"
        );
        assert!(wheel_travel(&[], AXLE).unwrap().is_empty());
        assert!(window_speed(&[], &[], 0.0, 1.0).is_err());
    }
}
