//! A dense, exact, allocation-free dual active-set solver (Goldfarb–Idnani) for the Euclidean
//! projection of a point onto a polytope:
//!
//! ```text
//! min 1/2 ||x - u||^2   s.t.   n_k . x <= b_k  (general rows, at most 4 nonzeros each),
//!                              lo_v <= x_v <= hi_v  (simple bounds)
//! ```
//!
//! The Hessian is the identity, so the method starts at the unconstrained optimum `x = u` with
//! an empty active set and repeatedly picks the most violated constraint (by distance,
//! `(n.x - b) / |n|`), then moves along the primal direction `z` (the projection of `-n_p` onto
//! the null space of the active normals) and the dual direction (`-R^{-1} J1' n_p`) until `p`
//! holds with equality (full step: `p` joins the active set) or an active multiplier reaches
//! zero first (partial step: that constraint leaves, and the step is retried). Each simple bound
//! is a one-nonzero row. The active normals are kept as `N_A = J1 R` with `J` orthogonal
//! (`nv x nv`, starting at `I`) and `R` upper triangular, updated by Givens rotations on every
//! addition and removal, so an iteration costs `O(nv^2)`; every buffer is sized in
//! [`ActiveSetQp::new`] and nothing is allocated while solving.
//!
//! Every iterate is the exact optimum over its active set with non-negative multipliers, so at
//! termination (no constraint violated by more than a round-off tolerance) the KKT conditions
//! hold to round-off. A violated constraint whose normal is (numerically) a combination of the
//! active ones with no multiplier able to decrease is a certificate of infeasibility. The dual
//! objective increases with every full step, so the method terminates; the iteration cap guards
//! against cycling on degenerate ties and round-off.

/// One general row `n . x <= b`, its normal given by up to four `(index, value)` entries.
#[derive(Debug, Clone, Copy, Default)]
pub struct SparseRow {
    /// Variable indices of the entries (unused entries have value 0).
    pub idx: [usize; 4],
    /// Entry values.
    pub val: [f64; 4],
    /// Right-hand side.
    pub b: f64,
}

/// Why a solve stopped without an optimum.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActiveSetFailure {
    /// A bound with `lo > hi`, a violated row with a zero normal, or a violated constraint
    /// that no feasible move can repair.
    Infeasible,
    /// The iteration cap was reached.
    MaxIterations,
    /// The solution came out non-finite.
    Numerical,
}

/// Primal-violation tolerance relative to the row's scale.
const FEAS_TOL: f64 = 1e-12;
/// A new normal whose part outside the span of the active normals is below this fraction of
/// its length counts as linearly dependent on them.
const DEPENDENT_TOL: f64 = 1e-10;
/// Dual-direction entries below this are treated as zero (round-off of dependent normals).
const DUAL_TOL: f64 = 1e-12;

/// Solver state and workspace for a fixed variable count and row count.
#[derive(Debug)]
pub struct ActiveSetQp {
    nv: usize,
    /// General rows, filled by the caller before each solve.
    pub rows: Vec<SparseRow>,
    /// Lower bounds, one per variable.
    pub lo: Vec<f64>,
    /// Upper bounds, one per variable.
    pub hi: Vec<f64>,
    x: Vec<f64>,
    /// Orthogonal factor, column-major (`j[k * nv + i]` is row `i` of column `k`).
    j: Vec<f64>,
    /// Upper-triangular factor, column-major, leading `q x q` block used.
    r: Vec<f64>,
    /// Active constraint ids in factor order: `k < rows.len()` a general row, else bound
    /// `m + 2 v` (lower) or `m + 2 v + 1` (upper).
    active: Vec<usize>,
    lambda: Vec<f64>,
    is_active: Vec<bool>,
    d: Vec<f64>,
    z: Vec<f64>,
    dual: Vec<f64>,
    iterations: u32,
}

impl ActiveSetQp {
    /// Workspace for `nv` variables and `m` general rows (allocates; once).
    pub fn new(nv: usize, m: usize) -> Self {
        Self {
            nv,
            rows: vec![SparseRow::default(); m],
            lo: vec![0.0; nv],
            hi: vec![0.0; nv],
            x: vec![0.0; nv],
            j: vec![0.0; nv * nv],
            r: vec![0.0; nv * nv],
            active: Vec::with_capacity(nv),
            lambda: Vec::with_capacity(nv),
            is_active: vec![false; m + 2 * nv],
            d: vec![0.0; nv],
            z: vec![0.0; nv],
            dual: vec![0.0; nv],
            iterations: 0,
        }
    }

    /// Total constraint count (general rows plus two per variable).
    pub fn constraint_count(&self) -> usize {
        self.is_active.len()
    }

    /// Iterations of the last solve (also when it failed).
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// The last solution.
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Active constraints of the last solve with their multipliers (ids as in `normal`).
    pub fn multipliers(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.active.iter().copied().zip(self.lambda.iter().copied())
    }

    /// Constraint `c`'s normal (`c` as in [`Self::multipliers`]) as up to four
    /// `(index, value)` entries (unused ones have value 0) and its right-hand side.
    pub fn normal(&self, c: usize) -> ([usize; 4], [f64; 4], f64) {
        let m = self.rows.len();
        if c < m {
            let row = &self.rows[c];
            (row.idx, row.val, row.b)
        } else {
            let v = (c - m) / 2;
            if (c - m).is_multiple_of(2) {
                ([v; 4], [-1.0, 0.0, 0.0, 0.0], -self.lo[v])
            } else {
                ([v; 4], [1.0, 0.0, 0.0, 0.0], self.hi[v])
            }
        }
    }

    /// `(n_c . x - b_c, |n_c|^2, b_c)`.
    fn residual(&self, c: usize) -> (f64, f64, f64) {
        let (idx, val, b) = self.normal(c);
        let (mut ax, mut nn) = (0.0, 0.0);
        for (&i, &v) in idx.iter().zip(&val) {
            ax += v * self.x[i];
            nn += v * v;
        }
        (ax - b, nn, b)
    }

    /// The inactive constraint violated the most (by distance), with its residual and
    /// squared norm; a violated row with a zero normal is infeasible.
    fn most_violated(&self) -> Result<Option<(usize, f64, f64)>, ActiveSetFailure> {
        let mut best: Option<(usize, f64, f64)> = None;
        let mut best_dist = 0.0;
        for c in 0..self.is_active.len() {
            if self.is_active[c] {
                continue;
            }
            let (s, nn, b) = self.residual(c);
            if s <= FEAS_TOL * (1.0 + b.abs()) {
                continue;
            }
            if nn == 0.0 {
                return Err(ActiveSetFailure::Infeasible);
            }
            let dist = s / nn.sqrt();
            if dist > best_dist {
                best_dist = dist;
                best = Some((c, s, nn));
            }
        }
        Ok(best)
    }

    /// Projects `u` onto the polytope. Returns the number of iterations (steps taken).
    pub fn solve(&mut self, u: &[f64], max_iterations: u32) -> Result<u32, ActiveSetFailure> {
        self.iterations = 0;
        let r = self.run(u, max_iterations);
        r.map(|()| self.iterations)
    }

    fn run(&mut self, u: &[f64], max_iterations: u32) -> Result<(), ActiveSetFailure> {
        let nv = self.nv;
        self.active.clear();
        self.lambda.clear();
        self.is_active.iter_mut().for_each(|a| *a = false);
        self.x.copy_from_slice(u);
        if self.lo.iter().zip(&self.hi).any(|(l, h)| l > h) {
            return Err(ActiveSetFailure::Infeasible);
        }
        self.j.iter_mut().for_each(|v| *v = 0.0);
        for k in 0..nv {
            self.j[k * nv + k] = 1.0;
        }
        while let Some((p, mut s, nn)) = self.most_violated()? {
            let mut lambda_p = 0.0;
            loop {
                if self.iterations >= max_iterations {
                    return Err(ActiveSetFailure::MaxIterations);
                }
                self.iterations += 1;
                let q = self.active.len();
                self.project(p);
                let d2sq: f64 = self.d[q..].iter().map(|v| v * v).sum();
                // full step length: n_p . (x + t z) = b_p with n_p . z = -|d2|^2
                let t_full = if d2sq > DEPENDENT_TOL * DEPENDENT_TOL * nn {
                    s.max(0.0) / d2sq
                } else {
                    f64::INFINITY
                };
                // partial step length: the first active multiplier to reach zero
                let (mut t_part, mut drop) = (f64::INFINITY, usize::MAX);
                for k in 0..q {
                    if self.dual[k] > DUAL_TOL {
                        let t = self.lambda[k] / self.dual[k];
                        if t < t_part {
                            (t_part, drop) = (t, k);
                        }
                    }
                }
                if t_full == f64::INFINITY && t_part == f64::INFINITY {
                    return Err(ActiveSetFailure::Infeasible);
                }
                let t = t_full.min(t_part);
                if t_full.is_finite() {
                    for (x, z) in self.x.iter_mut().zip(&self.z) {
                        *x += t * z;
                    }
                }
                for (l, r) in self.lambda.iter_mut().zip(&self.dual) {
                    // >= 0 up to round-off by the choice of t; entries below DUAL_TOL could
                    // otherwise drift below 0
                    *l = (*l - t * r).max(0.0);
                }
                lambda_p += t;
                if t_full <= t_part {
                    self.add(p, lambda_p);
                    break;
                }
                // p is still violated (in exact arithmetic: the partial step stopped short);
                // retry with the smaller active set, keeping p's multiplier
                self.remove(drop);
                s = self.residual(p).0;
            }
        }
        if !self.x.iter().all(|v| v.is_finite()) {
            // not expected with finite data; never hand out NaN
            return Err(ActiveSetFailure::Numerical);
        }
        Ok(())
    }

    /// `d = J' n_p`, the primal direction `z = -J2 d2` and the dual direction
    /// `dual = R^{-1} d1`.
    fn project(&mut self, p: usize) {
        let nv = self.nv;
        let q = self.active.len();
        let (idx, val, _) = self.normal(p);
        for (k, dk) in self.d.iter_mut().enumerate() {
            let col = &self.j[k * nv..(k + 1) * nv];
            *dk = idx.iter().zip(&val).map(|(&i, &v)| v * col[i]).sum();
        }
        self.z.iter_mut().for_each(|v| *v = 0.0);
        for k in q..nv {
            let dk = self.d[k];
            if dk != 0.0 {
                let col = &self.j[k * nv..(k + 1) * nv];
                for (z, jc) in self.z.iter_mut().zip(col) {
                    *z -= dk * jc;
                }
            }
        }
        for i in (0..q).rev() {
            let mut v = self.d[i];
            for c in i + 1..q {
                v -= self.r[c * nv + i] * self.dual[c];
            }
            self.dual[i] = v / self.r[i * nv + i];
        }
    }

    /// Adds constraint `p` (after `project(p)`): rotates `d`'s tail into `d[q]`, updating `J`,
    /// and appends `d[..=q]` as the new column of `R`.
    fn add(&mut self, p: usize, lambda_p: f64) {
        let nv = self.nv;
        let q = self.active.len();
        for k in (q + 1..nv).rev() {
            let (a, b) = (self.d[k - 1], self.d[k]);
            if b == 0.0 {
                continue;
            }
            let h = a.hypot(b);
            let (c, s) = (a / h, b / h);
            self.d[k - 1] = h;
            self.d[k] = 0.0;
            rotate_columns(&mut self.j, nv, k - 1, c, s);
        }
        for i in 0..=q {
            self.r[q * nv + i] = self.d[i];
        }
        self.active.push(p);
        self.lambda.push(lambda_p);
        self.is_active[p] = true;
    }

    /// Removes the active constraint at position `k`: drops column `k` of `R` and restores the
    /// triangle with rotations of rows `(i, i+1)`, applied to columns `(i, i+1)` of `J` too.
    fn remove(&mut self, k: usize) {
        let nv = self.nv;
        let q = self.active.len();
        for c in k..q - 1 {
            for i in 0..=c + 1 {
                self.r[c * nv + i] = self.r[(c + 1) * nv + i];
            }
        }
        for i in k..q - 1 {
            let (a, b) = (self.r[i * nv + i], self.r[i * nv + i + 1]);
            if b == 0.0 {
                continue;
            }
            let h = a.hypot(b);
            let (c, s) = (a / h, b / h);
            for col in i..q - 1 {
                let (ri, ri1) = (self.r[col * nv + i], self.r[col * nv + i + 1]);
                self.r[col * nv + i] = c * ri + s * ri1;
                self.r[col * nv + i + 1] = -s * ri + c * ri1;
            }
            self.r[i * nv + i + 1] = 0.0;
            rotate_columns(&mut self.j, nv, i, c, s);
        }
        self.is_active[self.active[k]] = false;
        self.active.remove(k);
        self.lambda.remove(k);
    }
}

/// Columns `(k, k+1)` of the column-major `nv x nv` matrix `j` become
/// `(c j_k + s j_k+1, -s j_k + c j_k+1)`.
fn rotate_columns(j: &mut [f64], nv: usize, k: usize, c: f64, s: f64) {
    let (left, right) = j[k * nv..(k + 2) * nv].split_at_mut(nv);
    for (a, b) in left.iter_mut().zip(right.iter_mut()) {
        let (ja, jb) = (*a, *b);
        *a = c * ja + s * jb;
        *b = -s * ja + c * jb;
    }
}
