//! Minimal robot tracking and safety hooks used by the station until `robotics::RobotController`
//! (feedback linearisation) and the CBF safety QP land; both are swapped in at merge time.

use crate::config::{SafetyConfig, TrackingConfig};

use super::arena::Arena;

/// A robot pose in the arena: metres and radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

/// Wheel geometry the commands are saturated with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    pub wheel_radius_m: f64,
    pub axle_length_m: f64,
    pub max_wheel_speed_rad_s: f64,
}

/// Input/output feedback linearisation (Siciliano et al., Sec. 11.6): the point B at `b_m`
/// ahead of the axle follows `ref_pos` with feed-forward `ref_vel` (m, m/s). Returns (v, omega).
pub fn track(pose: Pose, ref_pos: [f64; 2], ref_vel: [f64; 2], cfg: &TrackingConfig) -> (f64, f64) {
    let (s, c) = pose.theta.sin_cos();
    let bx = pose.x + cfg.b_m * c;
    let by = pose.y + cfg.b_m * s;
    let u1 = ref_vel[0] + cfg.gain * (ref_pos[0] - bx);
    let u2 = ref_vel[1] + cfg.gain * (ref_pos[1] - by);
    let v = c * u1 + s * u2;
    let omega = (-s * u1 + c * u2) / cfg.b_m;
    (v, omega)
}

/// Wheel speeds `[left, right]` for (v, omega), scaled together so neither exceeds the limit
/// (keeps the curvature); returns the wheels and the (v, omega) they actually produce.
pub fn saturate_wheels(v: f64, omega: f64, g: &WheelGeometry) -> ([f64; 2], f64, f64) {
    if !(v.is_finite() && omega.is_finite()) {
        return ([0.0; 2], 0.0, 0.0);
    }
    let half = 0.5 * g.axle_length_m * omega;
    let mut l = (v - half) / g.wheel_radius_m;
    let mut r = (v + half) / g.wheel_radius_m;
    let m = l.abs().max(r.abs());
    if m > g.max_wheel_speed_rad_s {
        let k = g.max_wheel_speed_rad_s / m;
        l *= k;
        r *= k;
    }
    let v = 0.5 * g.wheel_radius_m * (l + r);
    let omega = g.wheel_radius_m * (r - l) / g.axle_length_m;
    ([l, r], v, omega)
}

/// What the safety layer changed this tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SafetyReport {
    /// Commands modified.
    pub clamped: usize,
}

/// Safety layer hook between tracking and the robots. **Placeholder**: it only stops a robot
/// whose next position (one tick ahead) would leave the arena shrunk by the margin, or move it
/// closer than the minimum distance to another robot. It is replaced by the CBF QP of
/// `robotics` at merge time; keep the signature.
#[allow(clippy::needless_range_loop)]
pub fn safety_filter(
    poses: &[Pose],
    cmds: &mut [(f64, f64)],
    arena: &Arena,
    cfg: &SafetyConfig,
    dt_s: f64,
) -> SafetyReport {
    let mut report = SafetyReport::default();
    let next: Vec<[f64; 2]> = poses
        .iter()
        .zip(cmds.iter())
        .map(|(p, (v, _))| {
            [
                p.x + v * p.theta.cos() * dt_s,
                p.y + v * p.theta.sin() * dt_s,
            ]
        })
        .collect();
    for i in 0..poses.len() {
        let here = [poses[i].x, poses[i].y];
        let mut stop = outward(arena, here, next[i], cfg.arena_margin_m);
        for j in 0..poses.len() {
            if i != j {
                let pj = [poses[j].x, poses[j].y];
                if dist(next[i], pj) < cfg.min_distance_m && dist(next[i], pj) < dist(here, pj) {
                    stop = true;
                }
            }
        }
        if stop {
            cmds[i].0 = 0.0;
            report.clamped += 1;
        }
    }
    report
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// True if moving from `here` to `next` leaves the shrunk arena or moves further out of it.
fn outward(arena: &Arena, here: [f64; 2], next: [f64; 2], margin: f64) -> bool {
    let excess = |p: [f64; 2]| {
        let c = arena.clamp(p, margin);
        dist(c, p)
    };
    excess(next) > 0.0 && excess(next) >= excess(here)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_a_circle_and_a_line() {
        let cfg = TrackingConfig::default();
        let g = WheelGeometry {
            wheel_radius_m: 0.028,
            axle_length_m: 0.085,
            max_wheel_speed_rad_s: 14.0,
        };
        for circle in [true, false] {
            let mut p = Pose {
                x: 0.0,
                y: -0.1,
                theta: 0.0,
            };
            let dt = 0.005;
            let mut worst: f64 = 0.0;
            for k in 0..4000 {
                let t = k as f64 * dt;
                let (r, rv) = if circle {
                    let w = 0.5;
                    (
                        [0.5 * (w * t).sin(), -0.5 * (w * t).cos() + 0.4],
                        [0.25 * (w * t).cos(), 0.25 * (w * t).sin()],
                    )
                } else {
                    ([0.1 * t, 0.05 * t], [0.1, 0.05])
                };
                let (v, w) = track(p, r, rv, &cfg);
                let (_, v, w) = saturate_wheels(v, w, &g);
                p.x += v * p.theta.cos() * dt;
                p.y += v * p.theta.sin() * dt;
                p.theta += w * dt;
                let bx = p.x + cfg.b_m * p.theta.cos();
                let by = p.y + cfg.b_m * p.theta.sin();
                if t > 5.0 {
                    worst = worst.max(((bx - r[0]).powi(2) + (by - r[1]).powi(2)).sqrt());
                }
            }
            assert!(worst < 0.02, "circle={circle}: {worst}");
        }
    }

    #[test]
    fn safety_stops_a_robot_at_the_wall_and_near_another() {
        let arena = Arena {
            width_m: 2.0,
            height_m: 2.0,
        };
        let cfg = SafetyConfig::default();
        let poses = [
            Pose {
                x: 0.93,
                y: 0.0,
                theta: 0.0,
            },
            Pose {
                x: -0.5,
                y: 0.0,
                theta: 0.0,
            },
            Pose {
                x: -0.36,
                y: 0.0,
                theta: 0.0,
            },
        ];
        let mut cmds = [(0.4, 0.0), (0.4, 0.0), (-0.1, 0.0)];
        let r = safety_filter(&poses, &mut cmds, &arena, &cfg, 0.05);
        assert_eq!(cmds[0].0, 0.0);
        assert_eq!(cmds[1].0, 0.0);
        assert_eq!(r.clamped, 2);
    }
}
