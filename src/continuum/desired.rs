//! Desired densities: mixtures of von Mises modes whose means follow trajectories
//! (hold, straight segment, circular orbit), with their time derivative, normalised to N.

use serde::{Deserialize, Serialize};

use super::grid::Grid;

/// One piece of a mode's mean trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Segment {
    /// Stay put for `duration`.
    Hold { duration: f64 },
    /// Move at constant speed to `to`, arriving after `duration`.
    Line { to: Vec<f64>, duration: f64 },
    /// Orbit `center` in the plane of axes 0 and 1 at `angular_speed` rad per time unit
    /// (positive is counter-clockwise). `radius` and `phase` default to the values that
    /// continue from where the previous segment ended; without `duration` it never ends.
    Orbit {
        center: Vec<f64>,
        angular_speed: f64,
        #[serde(default)]
        radius: Option<f64>,
        #[serde(default)]
        phase: Option<f64>,
        #[serde(default)]
        duration: Option<f64>,
    },
}

/// A von Mises mode: prod_a exp(kappa_a cos(x_a - mu_a)) / (2 pi I0(kappa_a)), weighted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mode {
    /// Mean at t = 0 (one coordinate per axis).
    pub mean: Vec<f64>,
    /// Concentration per axis (0 is uniform along that axis).
    pub kappa: Vec<f64>,
    /// Relative weight; the mixture is normalised to integrate to N.
    #[serde(default = "one")]
    pub weight: f64,
    /// How the mean moves; empty means it stays at `mean`.
    #[serde(default)]
    pub trajectory: Vec<Segment>,
}

fn one() -> f64 {
    1.0
}

/// The mixture of modes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct DesiredSpec {
    pub modes: Vec<Mode>,
}

/// e^{-x} I0(x) for x >= 0, relative accuracy about 1e-15.
pub fn bessel_i0e(x: f64) -> f64 {
    let x = x.abs();
    if x < 30.0 {
        // power series sum (x^2/4)^k / (k!)^2, scaled
        let q = x * x / 4.0;
        let mut term = 1.0;
        let mut sum = 1.0;
        let mut k = 1.0;
        while term > 1e-17 * sum {
            term *= q / (k * k);
            sum += term;
            k += 1.0;
        }
        sum * (-x).exp()
    } else {
        // asymptotic expansion: 1/sqrt(2 pi x) sum_k ((2k-1)!!)^2 / (k! 8^k x^k)
        let mut term = 1.0;
        let mut sum = 1.0;
        for k in 1..20 {
            let kf = k as f64;
            term *= (2.0 * kf - 1.0).powi(2) / (kf * 8.0 * x);
            sum += term;
            if term < 1e-17 {
                break;
            }
        }
        sum / (2.0 * std::f64::consts::PI * x).sqrt()
    }
}

#[derive(Debug, Clone, Copy)]
enum Piece {
    Line {
        from: [f64; 3],
        vel: [f64; 3],
    },
    Orbit {
        center: [f64; 3],
        radius: f64,
        phase: f64,
        omega: f64,
    },
}

#[derive(Debug, Clone)]
struct CompiledMode {
    weight: f64,
    kappa: [f64; 3],
    norm: [f64; 3],
    /// (start time, end time, piece); the last entry may end at infinity.
    pieces: Vec<(f64, f64, Piece)>,
}

impl CompiledMode {
    fn at(&self, t: f64, d: usize) -> ([f64; 3], [f64; 3]) {
        let mut chosen = &self.pieces[0];
        for p in &self.pieces {
            if t >= p.0 {
                chosen = p;
            }
        }
        let (t0, t1, piece) = *chosen;
        let (tau, moving) = if t < t1 {
            (t - t0, true)
        } else {
            (t1 - t0, false)
        };
        let tau = tau.max(0.0);
        let mut pos = [0.0; 3];
        let mut vel = [0.0; 3];
        match piece {
            Piece::Line { from, vel: v } => {
                for a in 0..d {
                    pos[a] = from[a] + v[a] * tau;
                    vel[a] = if moving && t >= t0 { v[a] } else { 0.0 };
                }
            }
            Piece::Orbit {
                center,
                radius,
                phase,
                omega,
            } => {
                pos = center;
                let ang = phase + omega * tau;
                pos[0] = center[0] + radius * ang.cos();
                pos[1] = center[1] + radius * ang.sin();
                if moving && t >= t0 {
                    vel[0] = -radius * omega * ang.sin();
                    vel[1] = radius * omega * ang.cos();
                }
            }
        }
        (pos, vel)
    }
}

/// Problems with a desired-density specification, named by field.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{field}: {message}")]
pub struct DesiredError {
    pub field: String,
    pub message: String,
}

fn err(field: String, message: impl Into<String>) -> DesiredError {
    DesiredError {
        field,
        message: message.into(),
    }
}

fn vec3(v: &[f64], d: usize, field: String) -> Result<[f64; 3], DesiredError> {
    if v.len() != d {
        return Err(err(
            field,
            format!("needs {d} coordinates, got {}", v.len()),
        ));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(err(field, "must be finite numbers"));
    }
    let mut o = [0.0; 3];
    o[..d].copy_from_slice(v);
    Ok(o)
}

fn finite_pos(x: f64, field: String, allow_zero: bool) -> Result<f64, DesiredError> {
    if !x.is_finite() || x < 0.0 || (!allow_zero && x == 0.0) {
        let bound = if allow_zero { ">= 0" } else { "> 0" };
        return Err(err(field, format!("must be finite and {bound}, got {x}")));
    }
    Ok(x)
}

/// A compiled desired density that evaluates rho_d and d/dt rho_d on a grid.
/// A mode's mean and mean velocity at one time.
type ModeState = ([f64; 3], [f64; 3]);

#[derive(Debug, Clone)]
pub struct Desired {
    dim: usize,
    total: f64,
    modes: Vec<CompiledMode>,
    g: Vec<Vec<f64>>,
    s: Vec<Vec<f64>>,
    /// Mode states (mean, mean velocity) and mesh of the last evaluation, for
    /// [`Desired::evaluate_if_moved`].
    last: Option<(usize, Vec<ModeState>)>,
}

impl Desired {
    /// Validates `spec` for dimension `dim` and a swarm of `total` agents.
    pub fn new(spec: &DesiredSpec, dim: usize, total: f64) -> Result<Self, DesiredError> {
        if spec.modes.is_empty() {
            return Err(err("desired.modes".into(), "needs at least one mode"));
        }
        let mut modes = Vec::new();
        let mut wsum = 0.0;
        for (i, m) in spec.modes.iter().enumerate() {
            let f = |s: &str| format!("desired.modes[{i}].{s}");
            let mean = vec3(&m.mean, dim, f("mean"))?;
            let kappa = vec3(&m.kappa, dim, f("kappa"))?;
            for a in 0..dim {
                finite_pos(kappa[a], f("kappa"), true)?;
            }
            wsum += finite_pos(m.weight, f("weight"), false)?;
            let mut norm = [1.0; 3];
            for a in 0..dim {
                norm[a] = 1.0 / (2.0 * std::f64::consts::PI * bessel_i0e(kappa[a]));
            }
            let mut pieces = Vec::new();
            let mut t = 0.0;
            let mut here = mean;
            for (j, seg) in m.trajectory.iter().enumerate() {
                let g = |s: &str| format!("desired.modes[{i}].trajectory[{j}].{s}");
                if t == f64::INFINITY {
                    return Err(err(g("kind"), "follows an orbit without duration"));
                }
                match seg {
                    Segment::Hold { duration } => {
                        let dur = finite_pos(*duration, g("duration"), false)?;
                        pieces.push((
                            t,
                            t + dur,
                            Piece::Line {
                                from: here,
                                vel: [0.0; 3],
                            },
                        ));
                        t += dur;
                    }
                    Segment::Line { to, duration } => {
                        let to = vec3(to, dim, g("to"))?;
                        let dur = finite_pos(*duration, g("duration"), false)?;
                        let mut vel = [0.0; 3];
                        for a in 0..dim {
                            vel[a] = (to[a] - here[a]) / dur;
                        }
                        pieces.push((t, t + dur, Piece::Line { from: here, vel }));
                        here = to;
                        t += dur;
                    }
                    Segment::Orbit {
                        center,
                        angular_speed,
                        radius,
                        phase,
                        duration,
                    } => {
                        if dim < 2 {
                            return Err(err(g("kind"), "orbits need dimension 2 or 3"));
                        }
                        let c = vec3(center, dim, g("center"))?;
                        if !angular_speed.is_finite() {
                            return Err(err(g("angular_speed"), "must be finite"));
                        }
                        let dx = here[0] - c[0];
                        let dy = here[1] - c[1];
                        let r = match radius {
                            Some(r) => finite_pos(*r, g("radius"), false)?,
                            None => (dx * dx + dy * dy).sqrt(),
                        };
                        let ph = match phase {
                            Some(p) if p.is_finite() => *p,
                            Some(_) => return Err(err(g("phase"), "must be finite")),
                            None => dy.atan2(dx),
                        };
                        let dur = match duration {
                            Some(d) => finite_pos(*d, g("duration"), false)?,
                            None => f64::INFINITY,
                        };
                        let piece = Piece::Orbit {
                            center: c,
                            radius: r,
                            phase: ph,
                            omega: *angular_speed,
                        };
                        pieces.push((t, t + dur, piece));
                        if dur.is_finite() {
                            let ang = ph + angular_speed * dur;
                            here = c;
                            here[0] = c[0] + r * ang.cos();
                            here[1] = c[1] + r * ang.sin();
                        }
                        t += dur;
                    }
                }
            }
            if t.is_finite() {
                pieces.push((
                    t,
                    f64::INFINITY,
                    Piece::Line {
                        from: here,
                        vel: [0.0; 3],
                    },
                ));
            }
            modes.push(CompiledMode {
                weight: m.weight,
                kappa,
                norm,
                pieces,
            });
        }
        for m in &mut modes {
            m.weight /= wsum;
        }
        Ok(Self {
            dim,
            total,
            modes,
            g: Vec::new(),
            s: Vec::new(),
            last: None,
        })
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of agents the density integrates to.
    pub fn total(&self) -> f64 {
        self.total
    }

    /// Means and mean velocities of every mode at time `t`.
    pub fn means(&self, t: f64) -> Vec<([f64; 3], [f64; 3])> {
        self.modes.iter().map(|m| m.at(t, self.dim)).collect()
    }

    /// Writes rho_d(., t) and d/dt rho_d(., t) on the grid nodes.
    /// Like [`Self::evaluate`], but leaves the buffers alone and returns false when no mode
    /// moved since the previous call of this method (same means and mean velocities, same
    /// mesh): the fields would come out identical. The caller passes the same buffers every
    /// time and writes nothing else into them. A regulation trial evaluates its target once.
    pub fn evaluate_if_moved(
        &mut self,
        grid: &Grid,
        t: f64,
        rho_d: &mut [f64],
        rho_d_t: &mut [f64],
    ) -> bool {
        let d = self.dim;
        let m = grid.mesh();
        let n = self.modes.len();
        let last = self
            .last
            .get_or_insert_with(|| (0, vec![Default::default(); n]));
        let mut moved = last.0 != m || last.1.len() != n;
        last.0 = m;
        last.1.resize(n, Default::default());
        for (mode, st) in self.modes.iter().zip(last.1.iter_mut()) {
            let now = mode.at(t, d);
            if now != *st {
                *st = now;
                moved = true;
            }
        }
        if !moved {
            return false;
        }
        self.evaluate(grid, t, rho_d, rho_d_t);
        true
    }

    pub fn evaluate(&mut self, grid: &Grid, t: f64, rho_d: &mut [f64], rho_d_t: &mut [f64]) {
        let d = self.dim;
        let m = grid.mesh();
        if self.g.len() != d || self.g[0].len() != m {
            self.g = vec![vec![0.0; m]; d];
            self.s = vec![vec![0.0; m]; d];
        }
        rho_d.iter_mut().for_each(|v| *v = 0.0);
        rho_d_t.iter_mut().for_each(|v| *v = 0.0);
        for mode in &self.modes {
            let (mu, mu_dot) = mode.at(t, d);
            for a in 0..d {
                let k = mode.kappa[a];
                for j in 0..m {
                    let x = grid.node(j) - mu[a];
                    let g = mode.norm[a] * (k * (x.cos() - 1.0)).exp();
                    self.g[a][j] = g;
                    // d/dmu of exp(k cos(x - mu)) = k sin(x - mu) exp(...); times mu_dot
                    self.s[a][j] = k * x.sin() * g * mu_dot[a];
                }
            }
            let c = self.total * mode.weight;
            let (g, s) = (&self.g, &self.s);
            match d {
                1 => {
                    for j in 0..m {
                        rho_d[j] += c * g[0][j];
                        rho_d_t[j] += c * s[0][j];
                    }
                }
                2 => {
                    for i in 0..m {
                        let (gi, si) = (g[0][i], s[0][i]);
                        let row = &mut rho_d[i * m..(i + 1) * m];
                        let row_t = &mut rho_d_t[i * m..(i + 1) * m];
                        for j in 0..m {
                            row[j] += c * gi * g[1][j];
                            row_t[j] += c * (si * g[1][j] + gi * s[1][j]);
                        }
                    }
                }
                _ => {
                    for i in 0..m {
                        for j in 0..m {
                            let base = (i * m + j) * m;
                            let gij = g[0][i] * g[1][j];
                            let sij = s[0][i] * g[1][j] + g[0][i] * s[1][j];
                            for k in 0..m {
                                rho_d[base + k] += c * gij * g[2][k];
                                rho_d_t[base + k] += c * (sij * g[2][k] + gij * s[2][k]);
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// The monomodal tracking scenario's mode: hold, line to (pi/2, 0), orbit.
    fn monomodal_tracking() -> Mode {
        Mode {
            mean: vec![0.0, 0.0],
            kappa: vec![1.0, 1.0],
            weight: 1.0,
            trajectory: vec![
                Segment::Hold { duration: 1.0 },
                Segment::Line {
                    to: vec![PI / 2.0, 0.0],
                    duration: 1.0,
                },
                Segment::Orbit {
                    center: vec![0.0, 0.0],
                    angular_speed: PI / 4.0,
                    radius: None,
                    phase: None,
                    duration: None,
                },
            ],
        }
    }

    fn spec(modes: Vec<Mode>) -> DesiredSpec {
        DesiredSpec { modes }
    }

    #[test]
    fn bessel_matches_known_values() {
        // I0(1) = 1.2660658777520082, I0(50) = 2.932553783849336e20
        assert!((bessel_i0e(1.0) * 1f64.exp() - 1.2660658777520082).abs() < 1e-14);
        let v = bessel_i0e(50.0) * 50f64.exp();
        assert!((v / 2.932553783849336e20 - 1.0).abs() < 1e-12, "{v}");
        // continuity across the switch
        assert!((bessel_i0e(29.999999) / bessel_i0e(30.0) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn von_mises_mixture_integrates_to_n_in_every_dimension() {
        for dim in 1..=3 {
            let grid = Grid::new(dim, if dim == 3 { 32 } else { 64 });
            let modes = vec![
                Mode {
                    mean: vec![0.3; dim],
                    kappa: vec![1.5; dim],
                    weight: 2.0,
                    trajectory: vec![],
                },
                Mode {
                    mean: vec![-2.0; dim],
                    kappa: vec![4.0; dim],
                    weight: 1.0,
                    trajectory: vec![],
                },
            ];
            let mut des = Desired::new(&spec(modes), dim, 100.0).unwrap();
            let mut rho = vec![0.0; grid.len()];
            let mut rho_t = vec![0.0; grid.len()];
            des.evaluate(&grid, 0.0, &mut rho, &mut rho_t);
            let mass = grid.integrate(&rho);
            assert!((mass - 100.0).abs() < 1e-9, "dim {dim}: {mass}");
            assert!(rho_t.iter().all(|v| *v == 0.0));
        }
    }

    #[test]
    fn time_derivative_matches_a_central_difference() {
        let grid = Grid::new(2, 48);
        let modes = vec![monomodal_tracking()];
        let mut des = Desired::new(&spec(modes), 2, 100.0).unwrap();
        let n = grid.len();
        let (mut a, mut b, mut c, mut dt_) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for t in [0.5, 1.5, 3.0] {
            let h = 1e-5;
            des.evaluate(&grid, t + h, &mut a, &mut c);
            des.evaluate(&grid, t - h, &mut b, &mut c);
            des.evaluate(&grid, t, &mut c, &mut dt_);
            let err = a
                .iter()
                .zip(&b)
                .zip(&dt_)
                .map(|((p, q), r)| ((p - q) / (2.0 * h) - r).abs())
                .fold(0.0, f64::max);
            let scale = dt_.iter().map(|v| v.abs()).fold(1e-12, f64::max);
            assert!(err < 1e-5 * scale.max(1.0), "t {t}: {err}");
        }
    }

    #[test]
    fn trajectories_follow_the_scenario() {
        let modes = vec![monomodal_tracking()];
        let des = Desired::new(&spec(modes), 2, 1.0).unwrap();
        let at = |t: f64| des.means(t)[0];
        assert_eq!(at(0.5).0[0], 0.0);
        assert!((at(1.5).0[0] - PI / 4.0).abs() < 1e-12);
        assert!((at(1.5).1[0] - PI / 2.0).abs() < 1e-12);
        // two time units into the orbit: quarter turn, at (0, pi/2)
        let (p, v) = at(4.0);
        assert!(p[0].abs() < 1e-12 && (p[1] - PI / 2.0).abs() < 1e-12);
        assert!((v[0] + PI / 2.0 * PI / 4.0).abs() < 1e-12);
    }

    #[test]
    fn a_held_target_is_evaluated_once_and_a_moving_one_every_time() {
        let grid = Grid::new(2, 32);
        let mut des = Desired::new(&spec(vec![monomodal_tracking()]), 2, 10.0).unwrap();
        let (mut a, mut at) = (vec![0.0; grid.len()], vec![0.0; grid.len()]);
        let (mut b, mut bt) = (vec![0.0; grid.len()], vec![0.0; grid.len()]);
        // held until t = 1: evaluated at the first call only
        assert!(des.evaluate_if_moved(&grid, 0.0, &mut a, &mut at));
        assert!(!des.evaluate_if_moved(&grid, 0.5, &mut a, &mut at));
        // moving on the segment: every call, and the same fields as a plain evaluation
        for t in [1.2, 1.3] {
            assert!(des.evaluate_if_moved(&grid, t, &mut a, &mut at));
            des.clone().evaluate(&grid, t, &mut b, &mut bt);
            assert_eq!((&a, &at), (&b, &bt));
        }
    }

    #[test]
    fn bad_specs_name_the_field() {
        let m = Mode {
            mean: vec![0.0],
            kappa: vec![1.0, 1.0],
            weight: 1.0,
            trajectory: vec![],
        };
        let e = Desired::new(&spec(vec![m]), 2, 1.0).unwrap_err();
        assert_eq!(e.field, "desired.modes[0].mean");
        let m = Mode {
            mean: vec![0.0, 0.0],
            kappa: vec![-1.0, 1.0],
            weight: 1.0,
            trajectory: vec![],
        };
        assert_eq!(
            Desired::new(&spec(vec![m]), 2, 1.0).unwrap_err().field,
            "desired.modes[0].kappa"
        );
        assert!(Desired::new(&spec(vec![]), 2, 1.0).is_err());
    }
}
