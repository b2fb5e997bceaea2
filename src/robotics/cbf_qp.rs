//! The CBF quadratic program as a clarabel problem: sparsity built once for N robots, data
//! refilled in place every tick, one interior-point solve.
//!
//! Variables `u = (u_1x, u_1y, ..., u_Nx, u_Ny)`; objective `1/2 u'u - u_nom'u`
//! (`P = I`, `q = -u_nom`); constraints `A u + s = b`, `s >= 0`, rows:
//!
//! - pair `(i, j)` (`i < j`), in lexicographic order: `-n.u_i + n.u_j <= gamma h / (2 |dp|)` with
//!   `dp = p_i - p_j`, `n = dp / |dp|`, `h = |dp|^2 - d^2` (the CBF row divided by `2 |dp|`);
//! - then per robot `i`, 8 rows: arena `-u_x <= gamma (x - x_lo)`, `u_x <= gamma (x_hi - x)`,
//!   the same in y, then box `-u_x <= u_max`, `u_x <= u_max`, the same in y.
//!
//! A stopped robot's column entries are set to zero (its variable is then decoupled and the
//! objective drives it to 0; it is reported as exactly 0) and rows that only involve stopped
//! robots get `b = 1` so they are trivially satisfied. Zeros are kept as structural entries
//! (`input_sparse_dropzeros = false`), presolve and equilibration are off, so clarabel accepts
//! the in-place updates (`update_q`, `update_A`, `update_b`) without rebuilding.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use nalgebra::Vector2;

use super::arena::Arena;
use super::error::SetupError;

/// Coarse status of a failed QP solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpFailure {
    /// The solver certified (primal or dual) infeasibility.
    Infeasible,
    /// Iteration cap reached.
    MaxIterations,
    /// Numerical error or insufficient progress.
    Numerical,
    /// Any other non-solved status.
    Other,
}

impl QpFailure {
    fn from_status(s: SolverStatus) -> Option<Self> {
        use SolverStatus as S;
        match s {
            S::Solved | S::AlmostSolved => None,
            S::PrimalInfeasible
            | S::DualInfeasible
            | S::AlmostPrimalInfeasible
            | S::AlmostDualInfeasible => Some(Self::Infeasible),
            S::MaxIterations | S::MaxTime => Some(Self::MaxIterations),
            S::NumericalError | S::InsufficientProgress => Some(Self::Numerical),
            _ => Some(Self::Other),
        }
    }
}

/// Cost of one tick's solves. (Clarabel's own `solve_time` is not reported: it includes the
/// one-off setup time. Time the call from the caller if needed.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct QpStats {
    /// Interior-point iterations.
    pub iterations: u32,
    /// Solves answered without iterating: the nominal clamped to the speed box met every
    /// constraint.
    pub shortcuts: u32,
}

/// Parameters of the QP (already converted to point-B quantities).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CbfQpParams {
    /// Minimum distance between B points (m).
    pub distance: f64,
    /// Rectangle the B points stay in (m).
    pub bounds: Arena,
    /// Barrier gain (1/s).
    pub gamma: f64,
    /// Box bound per velocity component (m/s).
    pub max_speed: f64,
    /// Interior-point iteration cap.
    pub max_iterations: u32,
}

/// Nonzero positions in `A` of one robot coordinate's arena and box rows.
#[derive(Debug, Clone, Copy, Default)]
struct CoordNz {
    arena_lo: usize,
    arena_hi: usize,
    box_lo: usize,
    box_hi: usize,
}

/// The QP for a fixed robot count.
pub struct CbfQp {
    n: usize,
    params: CbfQpParams,
    pairs: Vec<(usize, usize)>,
    /// Per pair: nonzero indices of (i.x, i.y, j.x, j.y).
    pair_nz: Vec<[usize; 4]>,
    /// Per robot coordinate (index 2i + c).
    coord_nz: Vec<CoordNz>,
    solver: Option<DefaultSolver<f64>>,
    a_val: Vec<f64>,
    /// The sparsity of `A` (column pointers, row indices), kept for the feasibility check.
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    /// The nominal clamped to the speed box, and `A` times it (one per row).
    x: Vec<f64>,
    a_nominal: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    u: Vec<Vector2<f64>>,
}

impl std::fmt::Debug for CbfQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CbfQp")
            .field("n", &self.n)
            .field("params", &self.params)
            .field("rows", &self.b.len())
            .finish_non_exhaustive()
    }
}

/// Row of robot `i`'s coordinate `c` constraint `k` (0 arena lo, 1 arena hi, 2 box lo, 3 box hi).
fn robot_row(n_pairs: usize, i: usize, c: usize, k: usize) -> usize {
    n_pairs
        + 8 * i
        + if k < 2 {
            2 * c + k
        } else {
            4 + 2 * c + (k - 2)
        }
}

impl CbfQp {
    /// Builds the sparsity and the clarabel solver for `n` robots (allocates; once).
    pub fn new(n: usize, params: CbfQpParams) -> Result<Self, SetupError> {
        let pairs: Vec<(usize, usize)> = (0..n)
            .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
            .collect();
        let n_pairs = pairs.len();
        let m = n_pairs + 8 * n;
        let nv = 2 * n;
        // Column-major: per column the pair rows touching the robot (ascending), then its
        // four per-coordinate rows (ascending by construction of `robot_row`).
        let mut colptr = Vec::with_capacity(nv + 1);
        let mut rowval = Vec::new();
        let mut a_val = Vec::new();
        let mut pair_nz = vec![[0usize; 4]; n_pairs];
        let mut coord_nz = vec![CoordNz::default(); nv];
        colptr.push(0);
        for i in 0..n {
            for c in 0..2 {
                for (k, &(pi, pj)) in pairs.iter().enumerate() {
                    if pi == i || pj == i {
                        let slot = if pi == i { c } else { 2 + c };
                        pair_nz[k][slot] = rowval.len();
                        rowval.push(k);
                        a_val.push(if pi == i { -0.5 } else { 0.5 });
                    }
                }
                let cn = &mut coord_nz[2 * i + c];
                for (k, sign) in [(0, -1.0), (1, 1.0), (2, -1.0), (3, 1.0)] {
                    let idx = rowval.len();
                    match k {
                        0 => cn.arena_lo = idx,
                        1 => cn.arena_hi = idx,
                        2 => cn.box_lo = idx,
                        _ => cn.box_hi = idx,
                    }
                    rowval.push(robot_row(n_pairs, i, c, k));
                    a_val.push(sign);
                }
                colptr.push(rowval.len());
            }
        }
        let q = vec![0.0; nv];
        let b = vec![params.max_speed; m];
        let solver = if n == 0 {
            None
        } else {
            let p = CscMatrix::identity(nv);
            let a = CscMatrix::new(m, nv, colptr.clone(), rowval.clone(), a_val.clone());
            a.check_format()
                .map_err(|e| SetupError::Solver(format!("{e:?}")))?;
            let settings = DefaultSettings {
                verbose: false,
                presolve_enable: false,
                input_sparse_dropzeros: false,
                equilibrate_enable: false,
                max_iter: params.max_iterations,
                ..DefaultSettings::default()
            };
            let cones = [SupportedConeT::NonnegativeConeT(m)];
            let s = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
                .map_err(|e| SetupError::Solver(e.to_string()))?;
            if !s.is_data_update_allowed() {
                return Err(SetupError::Solver("solver refuses data updates".into()));
            }
            Some(s)
        };
        Ok(Self {
            n,
            params,
            pairs,
            pair_nz,
            coord_nz,
            solver,
            a_val,
            colptr,
            rowval,
            x: vec![0.0; nv],
            a_nominal: vec![0.0; m],
            q,
            b,
            u: vec![Vector2::zeros(); n],
        })
    }

    /// Robot pairs in row order.
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.pairs
    }

    /// Parameters the QP was built with.
    pub fn params(&self) -> &CbfQpParams {
        &self.params
    }

    /// Last solution (m/s); all zeros after a failure.
    pub fn solution(&self) -> &[Vector2<f64>] {
        &self.u
    }

    /// Fills the data for `positions` (B points, m), `nominal` (m/s) and the `stopped` mask,
    /// solves, and writes the solution. Slices must have the robot count (checked by caller).
    pub fn solve(
        &mut self,
        positions: &[Vector2<f64>],
        nominal: &[Vector2<f64>],
        stopped: &[bool],
        stats: &mut QpStats,
    ) -> Result<(), QpFailure> {
        let n_pairs = self.pairs.len();
        let CbfQpParams {
            distance,
            bounds,
            gamma,
            max_speed,
            ..
        } = self.params;
        for i in 0..self.n {
            let st = stopped[i];
            let h = bounds.barriers(positions[i]);
            let (lo, hi) = if st { (0.0, 0.0) } else { (-1.0, 1.0) };
            for c in 0..2 {
                let k = 2 * i + c;
                let cn = self.coord_nz[k];
                self.q[k] = if st { 0.0 } else { -nominal[i][c] };
                self.a_val[cn.arena_lo] = lo;
                self.a_val[cn.arena_hi] = hi;
                self.a_val[cn.box_lo] = lo;
                self.a_val[cn.box_hi] = hi;
                let (blo, bhi) = if st {
                    (1.0, 1.0)
                } else {
                    (gamma * h[2 * c], gamma * h[2 * c + 1])
                };
                self.b[robot_row(n_pairs, i, c, 0)] = blo;
                self.b[robot_row(n_pairs, i, c, 1)] = bhi;
                self.b[robot_row(n_pairs, i, c, 2)] = max_speed;
                self.b[robot_row(n_pairs, i, c, 3)] = max_speed;
            }
        }
        for (k, &(i, j)) in self.pairs.iter().enumerate() {
            let dp = positions[i] - positions[j];
            let dist = dp.norm().max(1e-9);
            let normal = dp / dist;
            let h = dp.norm_squared() - distance * distance;
            let wi = if stopped[i] { 0.0 } else { 1.0 };
            let wj = if stopped[j] { 0.0 } else { 1.0 };
            let nz = self.pair_nz[k];
            self.a_val[nz[0]] = -wi * normal.x;
            self.a_val[nz[1]] = -wi * normal.y;
            self.a_val[nz[2]] = wj * normal.x;
            self.a_val[nz[3]] = wj * normal.y;
            self.b[k] = if stopped[i] && stopped[j] {
                1.0
            } else {
                gamma * h / (2.0 * dist)
            };
        }
        // The objective is the distance to the nominal (P = I). Its projection onto the speed
        // box alone is the component-wise clamp; when the clamped command meets every other
        // constraint too it is the optimum over all of them (nothing in the feasible set is
        // closer than the projection onto a superset), so no iteration is needed. Most ticks
        // end here: robots apart and inside the arena.
        if self.clamped_nominal_is_feasible() {
            stats.shortcuts += 1;
            for (i, u) in self.u.iter_mut().enumerate() {
                *u = if stopped[i] {
                    Vector2::zeros()
                } else {
                    Vector2::new(self.x[2 * i], self.x[2 * i + 1])
                };
            }
            return Ok(());
        }
        let result = self.run(stats);
        match result {
            Ok(()) => {
                let Some(solver) = self.solver.as_ref() else {
                    return Ok(());
                };
                let x = &solver.solution.x;
                for (i, u) in self.u.iter_mut().enumerate() {
                    *u = if stopped[i] {
                        Vector2::zeros()
                    } else {
                        // Clip tolerance-level excursions to the box.
                        Vector2::new(
                            x[2 * i].clamp(-max_speed, max_speed),
                            x[2 * i + 1].clamp(-max_speed, max_speed),
                        )
                    };
                }
            }
            Err(_) => self.u.iter_mut().for_each(|u| *u = Vector2::zeros()),
        }
        result
    }

    /// Clamps the nominal `-q` to the speed box into `x` (a stopped robot's is 0) and checks
    /// `A x <= b` row by row.
    fn clamped_nominal_is_feasible(&mut self) -> bool {
        let max = self.params.max_speed;
        for (x, q) in self.x.iter_mut().zip(&self.q) {
            *x = (-q).clamp(-max, max);
        }
        self.a_nominal.iter_mut().for_each(|v| *v = 0.0);
        for (j, x) in self.x.iter().enumerate() {
            for k in self.colptr[j]..self.colptr[j + 1] {
                self.a_nominal[self.rowval[k]] += self.a_val[k] * x;
            }
        }
        self.a_nominal.iter().zip(&self.b).all(|(ax, b)| ax <= b)
    }

    fn run(&mut self, stats: &mut QpStats) -> Result<(), QpFailure> {
        let Some(solver) = self.solver.as_mut() else {
            return Ok(()); // no robots
        };
        solver
            .update_q(&self.q)
            .and_then(|()| solver.update_A(&self.a_val))
            .and_then(|()| solver.update_b(&self.b))
            .map_err(|_| QpFailure::Other)?;
        solver.solve();
        let sol = &solver.solution;
        stats.iterations += sol.iterations;
        match QpFailure::from_status(sol.status) {
            None => Ok(()),
            Some(f) => Err(f),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> CbfQpParams {
        CbfQpParams {
            distance: 0.3,
            bounds: Arena::default(),
            gamma: 4.0,
            max_speed: 0.25,
            max_iterations: 50,
        }
    }

    #[test]
    fn unconstrained_solution_is_the_nominal() {
        let mut qp = CbfQp::new(2, params()).unwrap();
        let p = [Vector2::new(0.5, 1.0), Vector2::new(1.5, 1.0)];
        let nom = [Vector2::new(0.1, 0.05), Vector2::new(-0.02, 0.1)];
        let mut st = QpStats::default();
        qp.solve(&p, &nom, &[false, false], &mut st).unwrap();
        assert_eq!(qp.solution(), &nom, "exactly the nominal");
        assert_eq!((st.iterations, st.shortcuts), (0, 1), "no iteration");
        // the interior-point solver agrees to its tolerance
        qp.run(&mut st).unwrap();
        let x = &qp.solver.as_ref().unwrap().solution.x;
        for (i, n) in nom.iter().enumerate() {
            assert!((x[2 * i] - n.x).abs() < 1e-6 && (x[2 * i + 1] - n.y).abs() < 1e-6);
        }
        assert!(st.iterations > 0);
    }

    #[test]
    fn the_shortcut_is_the_solvers_optimum_and_taken_only_when_exact() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut qp = CbfQp::new(4, params()).unwrap();
        let (mut short, mut solved) = (0, 0);
        for _ in 0..300 {
            let p: Vec<_> = (0..4)
                .map(|_| Vector2::new(rng.gen_range(0.05..1.95), rng.gen_range(0.05..1.95)))
                .collect();
            let nom: Vec<_> = (0..4)
                .map(|_| Vector2::new(rng.gen_range(-0.3..0.3), rng.gen_range(-0.3..0.3)))
                .collect();
            let stopped = [false, rng.gen_bool(0.2), false, false];
            let mut st = QpStats::default();
            if qp.solve(&p, &nom, &stopped, &mut st).is_err() {
                continue;
            }
            let fast = qp.solution().to_vec();
            if st.shortcuts == 1 {
                short += 1;
                // the solver's optimum is the same command, to its tolerance (it stays a little
                // inside a constraint that is nearly active)
                qp.run(&mut st).unwrap();
                let x = &qp.solver.as_ref().unwrap().solution.x;
                for (i, u) in fast.iter().enumerate() {
                    let close = (x[2 * i] - u.x).abs() < 1e-4 && (x[2 * i + 1] - u.y).abs() < 1e-4;
                    assert!(
                        close,
                        "robot {i}: solver {:?}, nominal {u:?}",
                        (x[2 * i], x[2 * i + 1])
                    );
                }
            } else {
                solved += 1;
                // some constraint was violated by the nominal: the answer differs from it
                let moved = fast
                    .iter()
                    .zip(&nom)
                    .enumerate()
                    .any(|(i, (u, n))| stopped[i] || (u - n).norm() > 1e-7);
                assert!(moved, "solved although the nominal was feasible");
            }
        }
        assert!(
            short > 30 && solved > 30,
            "both paths exercised: {short} / {solved}"
        );
    }

    #[test]
    fn head_on_pair_is_slowed_symmetrically() {
        let mut qp = CbfQp::new(2, params()).unwrap();
        // Distance 0.4, d = 0.3: h = 0.07, allowed closing speed gamma h / (2 |dp|) = 0.35.
        let p = [Vector2::new(0.8, 1.0), Vector2::new(1.2, 1.0)];
        let nom = [Vector2::new(0.25, 0.0), Vector2::new(-0.25, 0.0)];
        qp.solve(&p, &nom, &[false, false], &mut QpStats::default())
            .unwrap();
        let u = qp.solution();
        let closing = u[0].x - u[1].x;
        assert!((closing - 0.35).abs() < 1e-5, "closing speed {closing}");
        assert!((u[0].x + u[1].x).abs() < 1e-6);
    }

    #[test]
    fn stopped_robot_is_an_obstacle_with_zero_velocity() {
        let mut qp = CbfQp::new(2, params()).unwrap();
        let p = [Vector2::new(0.8, 1.0), Vector2::new(1.2, 1.0)];
        // Robot 0 may close at gamma h / (2 |dp|) = 0.35 alone; 0.3 exceeds the box, so the
        // box binds; robot 1's nominal is ignored.
        let nom = [Vector2::new(0.3, 0.0), Vector2::new(-0.25, 0.0)];
        qp.solve(&p, &nom, &[false, true], &mut QpStats::default())
            .unwrap();
        let u = qp.solution();
        assert_eq!(u[1], Vector2::zeros());
        assert!((u[0].x - 0.25).abs() < 1e-5, "{u:?}");
    }

    #[test]
    fn wall_limits_outward_speed() {
        let mut qp = CbfQp::new(1, params()).unwrap();
        // 0.01 m from the right wall: outward speed at most gamma * 0.01 = 0.04.
        let p = [Vector2::new(1.99, 1.0)];
        qp.solve(
            &p,
            &[Vector2::new(0.2, 0.0)],
            &[false],
            &mut QpStats::default(),
        )
        .unwrap();
        assert!((qp.solution()[0].x - 0.04).abs() < 1e-5);
    }

    #[test]
    fn zero_robots_is_a_no_op() {
        let mut qp = CbfQp::new(0, params()).unwrap();
        assert!(qp.solve(&[], &[], &[], &mut QpStats::default()).is_ok());
    }
}
