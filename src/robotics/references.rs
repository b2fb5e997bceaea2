//! Reference dynamics that know the robots: after the swarm's step, each robot's reference point
//! is shaped so that the robot can reach it and stop there.
//!
//! A reference moves with the swarm's velocity field like a virtual agent, but a robot is a body
//! the safety filter keeps apart from the others (`robotics::safety`: point-B distance
//! `min_center_distance + 2 b`) and inside the arena, and it cannot go faster than its box bound.
//! A dense mode of the desired density packs agents closer than that distance (about 0.15 m at
//! the default monomodal peak against a point-B distance of 0.23 m), so references that only
//! follow the field sit where their robots cannot go: the robots press against each other's
//! barrier, every command is clamped and the swarm circles. Shaping the references after each
//! step keeps them reachable:
//!
//! 1. **speed**: a reference moves at most `max_speed * dt` per step;
//! 2. **leash**: it stays within `leash` of its robot's point B (a blocked robot holds it back);
//! 3. **spacing**: references of driven robots, and the point B of every stopped robot (an
//!    obstacle), stay `spacing` apart: pairs closer than that are pushed apart symmetrically
//!    along the line joining them (a few Gauss-Seidel sweeps; an obstacle does not move);
//! 4. **arena**: it stays in the arena shrunk by `arena_margin`.
//!
//! Only the robots' references are shaped; the virtual agents follow the continuum law
//! untouched. A reference held apart by spacing is at rest, so its robot comes to rest at it
//! and the safety filter leaves its command alone.

use nalgebra::Vector2;

use super::arena::Arena;

/// Gauss-Seidel sweeps of the spacing projection (4 to 8 robots settle in a few).
const SPACING_SWEEPS: usize = 8;

/// How references are shaped (metres, seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceShape {
    /// Smallest distance between two references (m): the safety filter's point-B distance
    /// plus a margin, so that robots resting at their references leave every barrier inactive.
    pub spacing: f64,
    /// Largest reference speed (m/s), below the robots' point-B speed bound so that the
    /// tracking law has headroom to close its error.
    pub max_speed: f64,
    /// Largest distance from a reference to its robot's point B (m).
    pub leash: f64,
    /// References stay in this rectangle (the arena shrunk by the safety margin and more).
    pub arena: Arena,
}

/// One robot at the reference step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapedRobot {
    /// Its reference before the swarm's step (m).
    pub previous: Vector2<f64>,
    /// Its reference after the step, shaped in place (m).
    pub reference: Vector2<f64>,
    /// Its measured point B (m).
    pub point_b: Vector2<f64>,
    /// Driven this tick; a stopped robot's reference is left alone and its point B is an
    /// obstacle for the others.
    pub driven: bool,
}

/// Shapes the driven robots' references in place for a step of `dt` seconds.
pub fn shape(cfg: &ReferenceShape, dt: f64, robots: &mut [ShapedRobot]) {
    let step = cfg.max_speed * dt.max(0.0);
    for r in robots.iter_mut().filter(|r| r.driven) {
        r.reference = within(r.reference, r.previous, step);
        r.reference = within(r.reference, r.point_b, cfg.leash);
    }
    for _ in 0..SPACING_SWEEPS {
        if !spacing_sweep(cfg.spacing, robots) {
            break;
        }
    }
    for r in robots.iter_mut().filter(|r| r.driven) {
        r.reference = clamp_to(r.reference, &cfg.arena);
    }
}

/// `p` pulled onto the closed disc of radius `radius` around `centre`.
fn within(p: Vector2<f64>, centre: Vector2<f64>, radius: f64) -> Vector2<f64> {
    let d = p - centre;
    let n = d.norm();
    if n > radius && n > 0.0 {
        centre + d * (radius / n)
    } else {
        p
    }
}

fn clamp_to(p: Vector2<f64>, a: &Arena) -> Vector2<f64> {
    if a.x_min > a.x_max || a.y_min > a.y_max {
        return p;
    }
    Vector2::new(p.x.clamp(a.x_min, a.x_max), p.y.clamp(a.y_min, a.y_max))
}

/// Where robot `r` stands for the spacing: its reference when driven, else its point B.
fn spot(r: &ShapedRobot) -> Vector2<f64> {
    if r.driven {
        r.reference
    } else {
        r.point_b
    }
}

/// One sweep over every pair with at least one driven robot; true when something moved.
fn spacing_sweep(spacing: f64, robots: &mut [ShapedRobot]) -> bool {
    let mut moved = false;
    for i in 0..robots.len() {
        for j in i + 1..robots.len() {
            let (a, b) = (robots[i], robots[j]);
            if !a.driven && !b.driven {
                continue;
            }
            let d = spot(&b) - spot(&a);
            let n = d.norm();
            if n >= spacing {
                continue;
            }
            // coincident spots part along the line between the robots (then along x)
            let dir = if n > 1e-12 {
                d / n
            } else {
                let e = b.point_b - a.point_b;
                if e.norm() > 1e-12 {
                    e / e.norm()
                } else {
                    Vector2::x()
                }
            };
            let deficit = spacing - n;
            let (wa, wb) = match (a.driven, b.driven) {
                (true, true) => (0.5, 0.5),
                (true, false) => (1.0, 0.0),
                _ => (0.0, 1.0),
            };
            robots[i].reference -= dir * (deficit * wa);
            robots[j].reference += dir * (deficit * wb);
            moved = true;
        }
    }
    moved
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> ReferenceShape {
        ReferenceShape {
            spacing: 0.25,
            max_speed: 0.15,
            leash: 0.15,
            arena: Arena {
                x_min: -0.88,
                x_max: 0.88,
                y_min: -0.88,
                y_max: 0.88,
            },
        }
    }

    fn robot(previous: [f64; 2], reference: [f64; 2], b: [f64; 2]) -> ShapedRobot {
        ShapedRobot {
            previous: Vector2::new(previous[0], previous[1]),
            reference: Vector2::new(reference[0], reference[1]),
            point_b: Vector2::new(b[0], b[1]),
            driven: true,
        }
    }

    #[test]
    fn a_reference_moves_at_most_max_speed_dt_towards_where_the_field_sends_it() {
        let mut r = [robot([0.0, 0.0], [0.3, 0.4], [0.0, 0.0])];
        shape(&cfg(), 0.05, &mut r);
        // 0.15 m/s x 0.05 s along (0.6, 0.8)
        assert!((r[0].reference - Vector2::new(0.0045, 0.006)).norm() < 1e-12);
        // a slow step is left as it is
        let mut r = [robot([0.0, 0.0], [0.001, 0.0], [0.0, 0.0])];
        shape(&cfg(), 0.05, &mut r);
        assert_eq!(r[0].reference, Vector2::new(0.001, 0.0));
    }

    #[test]
    fn references_converging_on_one_peak_end_spacing_apart_and_at_rest() {
        // four references pulled to the origin every step, as a monomodal peak does
        let c = cfg();
        let mut robots: Vec<ShapedRobot> = [[0.5, 0.0], [0.0, 0.5], [-0.5, 0.0], [0.0, -0.5]]
            .iter()
            .map(|p| robot(*p, *p, *p))
            .collect();
        for _ in 0..400 {
            for r in &mut robots {
                r.previous = r.reference;
                r.point_b = r.reference; // robots track perfectly
                r.reference *= 0.5; // the field's step towards the peak
            }
            shape(&c, 0.05, &mut robots);
        }
        for i in 0..4 {
            for j in i + 1..4 {
                let d = (robots[i].reference - robots[j].reference).norm();
                assert!(d >= c.spacing - 1e-3, "{i} {j} {d}");
            }
        }
        // at rest: one more step moves nothing beyond the projection's round-off
        for r in &mut robots {
            r.previous = r.reference;
        }
        let before: Vec<_> = robots.iter().map(|r| r.reference).collect();
        for r in &mut robots {
            r.reference *= 0.5;
        }
        shape(&c, 0.05, &mut robots);
        for (b, r) in before.iter().zip(&robots) {
            assert!((b - r.reference).norm() < 1e-3, "{b:?} {:?}", r.reference);
        }
    }

    #[test]
    fn a_stopped_robot_is_an_obstacle_that_does_not_move() {
        let c = cfg();
        let mut stopped = robot([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]);
        stopped.driven = false;
        let mut r = [robot([0.1, 0.0], [0.1, 0.0], [0.1, 0.0]), stopped];
        shape(&c, 0.05, &mut r);
        assert_eq!(r[1].reference, Vector2::zeros());
        assert!((r[0].reference - Vector2::new(c.spacing, 0.0)).norm() < 1e-12);
        // two stopped robots are left alone
        let mut r = [stopped, stopped];
        shape(&c, 0.05, &mut r);
        assert_eq!(r[0].reference, Vector2::zeros());
    }

    #[test]
    fn coincident_references_part_along_the_robots_line_and_stay_in_the_arena() {
        let c = cfg();
        let mut r = [
            robot([0.87, 0.0], [0.87, 0.0], [0.8, 0.0]),
            robot([0.87, 0.0], [0.87, 0.0], [0.9, 0.0]),
        ];
        shape(&c, 0.05, &mut r);
        for x in &r {
            assert!(c.arena.contains(x.reference), "{:?}", x.reference);
        }
        assert!(r[0].reference.x < r[1].reference.x);
    }

    #[test]
    fn a_reference_far_from_its_robot_is_leashed() {
        let c = ReferenceShape {
            max_speed: 100.0,
            ..cfg()
        };
        let mut r = [robot([0.5, 0.0], [0.5, 0.0], [0.0, 0.0])];
        shape(&c, 0.05, &mut r);
        assert!((r[0].reference - Vector2::new(0.15, 0.0)).norm() < 1e-12);
    }
}
