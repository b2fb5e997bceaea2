//! The continuification controller: from the estimated and desired densities to the macroscopic
//! action q, the Poisson solve for the flux w = -grad phi, and the velocity field U = w / rho.
//!
//! Two laws are provided. `tracking` (the default) uses q = Kp e + d/dt rho_d + div(rho V), which
//! gives e_t = -Kp e for any prescribed rho_d(t). `paper` is equation (10) of the reference paper,
//! q = Kp e - div(e V_d) - div(rho V_e); its convergence proof assumes that rho_d itself obeys
//! rho_d,t + div(rho_d V_d) = 0. A stationary von Mises target does not, so the paper's law
//! settles at e = div(rho_d V_d) / Kp rather than at zero; with the full-strength repulsive
//! kernel the normalised error of the reference scenarios grows instead of shrinking. Keep
//! `paper` for reproducing the paper, `tracking` for control.

use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

use super::axes::AxisPlans;
use super::density::DensityEstimator;
use super::fft::Spectral;
use super::grid::Grid;
use super::kernel::Kernel;
use super::metrics::{
    kl_divergence, kl_divergence_where, l2_and_kl, l2_error_sq, target_entropy_sum,
};
use super::product::ProductGrid;
use super::sampling::{
    bspline_prefilter, for_each_row, sample_cubic, sample_linear, sample_linear_nodes,
    sample_linear_nodes_2d, spline_node_values, FluxNodes, Sampling, SumOf,
};

/// Which macroscopic control law to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Law {
    /// q = Kp e + d/dt rho_d + div(rho V): exact error dynamics e_t = -Kp e.
    #[default]
    Tracking,
    /// q = Kp e - div(e V_d) - div(rho V_e): the paper's equation (10).
    Paper,
}

impl std::fmt::Display for Law {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Law::Tracking => "tracking",
            Law::Paper => "paper",
        })
    }
}

/// Live-changeable control parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlParams {
    #[serde(default)]
    pub law: Law,
    /// Proportional gain, > 0.
    pub kp: f64,
    /// Floor for rho in U = w / rho, as a fraction of the uniform density N / |Omega|.
    #[serde(default = "default_floor")]
    pub rho_floor: f64,
    /// Optional bound on |u_i|.
    #[serde(default)]
    pub speed_limit: Option<f64>,
    /// How U is sampled at the agents.
    #[serde(default)]
    pub sampling: Sampling,
}

fn default_floor() -> f64 {
    1e-3
}

impl Default for ControlParams {
    fn default() -> Self {
        Self {
            law: Law::Tracking,
            kp: 20.0,
            rho_floor: default_floor(),
            speed_limit: None,
            sampling: Sampling::default(),
        }
    }
}

/// Wall time of each stage of the last tick, in microseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageTimes {
    pub density_us: f64,
    pub desired_us: f64,
    pub field_us: f64,
    pub sample_us: f64,
}

/// Owns the plans, spectra and grid fields of the controller; allocation-free per tick.
#[derive(Debug)]
pub struct Controller {
    grid: Grid,
    spectral: Spectral,
    /// Plans for transforming the d components of V and w in parallel.
    axes: AxisPlans,
    estimator: DensityEstimator,
    params: ControlParams,
    full_counts: bool,
    total: f64,
    kernel_hat: Vec<Vec<Complex64>>,
    k_over_k2: Vec<Vec<f64>>,
    pub(crate) rho: Vec<f64>,
    rho_hat: Vec<Complex64>,
    /// Per-axis |k| outside which `rho_hat` is zero (the estimator's band after
    /// [`Self::estimate`], unbounded after [`Self::set_density`]).
    rho_band: usize,
    pub(crate) rho_d: Vec<f64>,
    pub(crate) rho_d_t: Vec<f64>,
    source: Vec<f64>,
    /// 1 / B(k) of the cubic B-spline, per spectral index.
    prefilter: Vec<f64>,
    /// Cubic B-spline coefficients of rho (cubic sampling only).
    rho_coef: Vec<f64>,
    /// The sampling the last [`Self::compute`] prepared `w` (and `rho_coef`) for: `linear`
    /// or `cubic` (`auto` resolved for the grid and bandwidth).
    prepared: Sampling,
    /// KDE bandwidth, for resolving `auto` sampling.
    sigma: f64,
    spec: Vec<Complex64>,
    spec2: Vec<Complex64>,
    v: Vec<Vec<f64>>,
    v2: Vec<Vec<f64>>,
    /// Flux w per axis: node values (linear sampling) or cubic B-spline coefficients; with a
    /// held target (`target_added`) only the part that is not the target's.
    pub(crate) w: Vec<Vec<f64>>,
    /// U = w / max(rho, floor) at every node, per axis: kept for swarms large enough that
    /// dividing once per node is cheaper than 2^d times per agent (linear sampling only;
    /// empty otherwise).
    u_nodes: Vec<Vec<f64>>,
    /// Whether the desired buffers may have changed since the last field.
    target_changed: bool,
    /// The target's part of the KL divergence, recomputed when the target changes.
    target_entropy: f64,
    /// Flux of Kp rho_d + d/dt rho_d (in the layout `w` has), for a held target.
    target_w: Vec<Vec<f64>>,
    /// (Kp bits, sampling) `target_w` was solved for.
    target_key: Option<(u64, Sampling)>,
    /// The tracking law's div(rho V) on a coarser grid without aliasing (d = 2, when one
    /// smaller than the grid exists for the estimate's band).
    product: Option<ProductGrid>,
    /// Whether `v` is behind the last [`Self::compute`] (the coarse grid computed the
    /// product instead); [`Self::interaction_field`] brings it up to date.
    v_stale: bool,
    /// The grid rows (index along axis 0, d = 2) that sampling at the positions given to
    /// [`Self::compute_for`] reads.
    sample_rows: Vec<bool>,
    /// Whether `w` was solved only on `sample_rows` ([`Self::compute_for`]); the diagnostics
    /// solve the other rows when they need them.
    rows_limited: bool,
    /// The band of q `w` was solved from (`spec2` keeps q's spectrum until the next field).
    flux_band: usize,
    /// Whether the flux is `w + target_w` (a held target: the sum is taken where it is read,
    /// at the sampled nodes, not over the grid) rather than `w` alone.
    target_added: bool,
}

/// Whether a swarm of `total` agents samples U from its node values: when the agents' 2^d
/// divisions per sample outnumber the nodes.
fn node_velocity(grid: &Grid, total: f64) -> bool {
    total * (1usize << grid.dim()) as f64 > grid.len() as f64
}

impl Controller {
    /// Plans a controller for `total` agents with bandwidth `sigma`.
    pub fn new(grid: Grid, kernel: &Kernel, sigma: f64, params: ControlParams, total: f64) -> Self {
        let d = grid.dim();
        let mut spectral = Spectral::new(grid);
        let estimator = DensityEstimator::new(&spectral, sigma);
        let product = ProductGrid::new(grid, estimator.band(), product_band(estimator.band()));
        let h_d = grid.cell_volume();
        let kernel_hat = kernel
            .sample_at_lags(&grid)
            .into_iter()
            .map(|f| {
                let mut s = spectral.make_spectrum();
                spectral.forward(&f, &mut s);
                s.iter_mut().for_each(|c| *c *= h_d);
                s
            })
            .collect();
        // k_a / |k|^2 per spectral coefficient (Nyquist zeroed for first derivatives, 0 at
        // k = 0): w_hat_a = i k_a q_hat / |k|^2 solves lap(phi) = q, w = -grad phi
        let k_over_k2 = (0..d)
            .map(|a| {
                (0..spectral.spectral_len())
                    .map(|flat| {
                        let idx = spectral.unflatten(flat);
                        let k2: f64 = (0..d).map(|b| spectral.wavenumber(b, idx[b]).powi(2)).sum();
                        if k2 == 0.0 || spectral.is_nyquist(idx[a]) {
                            0.0
                        } else {
                            spectral.wavenumber(a, idx[a]) / k2
                        }
                    })
                    .collect()
            })
            .collect();
        let n = grid.len();
        let field = || vec![0.0; n];
        let fields = || vec![vec![0.0; n]; d];
        Self {
            grid,
            estimator,
            params,
            full_counts: false,
            total,
            kernel_hat,
            k_over_k2,
            rho: field(),
            rho_hat: spectral.make_spectrum(),
            rho_band: usize::MAX,
            rho_d: field(),
            rho_d_t: field(),
            source: field(),
            prefilter: bspline_prefilter(&spectral),
            rho_coef: field(),
            prepared: params.sampling.resolve(&grid, sigma),
            sigma,
            spec: spectral.make_spectrum(),
            spec2: spectral.make_spectrum(),
            v: fields(),
            v2: fields(),
            w: fields(),
            u_nodes: if node_velocity(&grid, total) {
                fields()
            } else {
                Vec::new()
            },
            target_changed: true,
            target_entropy: 0.0,
            target_w: fields(),
            target_key: None,
            target_added: false,
            sample_rows: if d == 2 {
                vec![false; grid.mesh()]
            } else {
                Vec::new()
            },
            rows_limited: false,
            flux_band: usize::MAX,
            product,
            v_stale: false,
            axes: AxisPlans::new(grid, d),
            spectral,
        }
    }

    pub fn grid(&self) -> Grid {
        self.grid
    }

    /// The mesh of the coarse grid the tracking law's div(rho V) is computed on, if one serves
    /// this grid and bandwidth ([`ProductGrid`]).
    pub fn product_mesh(&self) -> Option<usize> {
        self.product.as_ref().map(|p| p.mesh())
    }

    pub fn params(&self) -> &ControlParams {
        &self.params
    }

    /// The concrete sampling the next [`Self::compute`] prepares for (`control.sampling`,
    /// `auto` resolved for this grid and bandwidth).
    pub fn sampling(&self) -> Sampling {
        self.params.sampling.resolve(&self.grid, self.sigma)
    }

    /// Replaces the live parameters (validated by the caller); takes effect on the next field.
    pub fn set_params(&mut self, params: ControlParams) {
        self.params = params;
    }

    /// Replaces the density bandwidth (re-plans the estimator's multiplier).
    pub fn set_bandwidth(&mut self, sigma: f64) {
        let full = self.full_counts;
        self.estimator = DensityEstimator::new(&self.spectral, sigma);
        self.estimator.set_full_counts(full);
        self.sigma = sigma;
        let band = self.estimator.band();
        if self.product.as_ref().map(|p| p.band()) != Some(band) {
            self.product = ProductGrid::new(self.grid, band, product_band(band));
        }
    }

    /// Whether [`Self::counts_hat`] must hold every mode of the counts' spectrum (particle-mesh
    /// interaction on the controller's grid reads it); by default only the modes the density
    /// estimate keeps are transformed.
    pub fn set_full_counts(&mut self, full: bool) {
        self.full_counts = full;
        self.estimator.set_full_counts(full);
    }

    /// Estimated density on the grid.
    pub fn rho(&self) -> &[f64] {
        &self.rho
    }

    /// Desired density on the grid.
    pub fn rho_d(&self) -> &[f64] {
        &self.rho_d
    }

    /// Time derivative of the desired density on the grid.
    pub fn rho_d_dot(&self) -> &[f64] {
        &self.rho_d_t
    }

    /// Controlled velocity field U = w / max(rho, floor) on the whole grid, one field per axis.
    /// A diagnostic: it allocates. The tick itself evaluates U only at the nodes around the
    /// sample positions ([`Self::sample`]).
    pub fn velocity_field(&mut self) -> Vec<Vec<f64>> {
        let floor = self.floor();
        self.flux()
            .iter()
            .map(|w| {
                w.iter()
                    .zip(&self.rho)
                    .map(|(w, r)| w / r.max(floor))
                    .collect()
            })
            .collect()
    }

    /// The density floor of U = w / rho, in agents per unit volume.
    pub(crate) fn floor(&self) -> f64 {
        self.params.rho_floor * self.total / self.grid.volume()
    }

    /// Flux w = rho U = -grad phi at the nodes, one grid field per axis (a diagnostic: it
    /// allocates).
    pub fn flux(&mut self) -> Vec<Vec<f64>> {
        if self.rows_limited {
            // the rows the last samples did not read
            self.flux_from_spectrum(self.flux_band, false);
            self.rows_limited = false;
        }
        let mut w = self.w.clone();
        if self.target_added {
            for (w, t) in w.iter_mut().zip(&self.target_w) {
                w.iter_mut().zip(t).for_each(|(w, t)| *w += t);
            }
        }
        // `prepared` is resolved: `auto` never occurs
        match self.prepared {
            Sampling::Linear | Sampling::Auto => w,
            Sampling::Cubic => w
                .iter()
                .map(|c| spline_node_values(&self.grid, c))
                .collect(),
        }
    }

    /// Interaction field V = f * rho on the grid for the density of the last
    /// [`Self::compute`] (a diagnostic: when the coarse product grid served the tick, V is
    /// transformed here).
    pub fn interaction_field(&mut self) -> &[Vec<f64>] {
        if self.v_stale {
            self.interaction_from_rho();
            self.v_stale = false;
        }
        &self.v
    }

    /// Spectrum of the TSC counts of the last [`Self::estimate`] (before smoothing); only
    /// the estimate's band unless [`Self::set_full_counts`] asked for every mode.
    pub fn counts_hat(&self) -> &[Complex64] {
        self.estimator.counts_hat()
    }

    /// Kernel density estimate of `positions` (flat, stride d).
    pub fn estimate(&mut self, positions: &[f64]) {
        self.estimator.estimate(
            &mut self.spectral,
            positions,
            &mut self.rho_hat,
            &mut self.rho,
        );
        self.rho_band = self.estimator.band();
    }

    /// Uses a given density field instead of an estimate (continuum tests, replays).
    pub fn set_density(&mut self, rho: &[f64]) {
        self.rho.copy_from_slice(rho);
        self.spectral.forward(&self.rho, &mut self.rho_hat);
        self.rho_band = usize::MAX;
    }

    /// Mutable access to the desired density buffers, to be filled before [`Self::compute`].
    pub fn desired_buffers(&mut self) -> (&mut [f64], &mut [f64]) {
        self.target_changed = true;
        (&mut self.rho_d, &mut self.rho_d_t)
    }

    /// Declares that the desired buffers hold what they held at the last [`Self::compute`]
    /// (after a [`Self::desired_buffers`] call that wrote nothing). The flux of the target's
    /// part of q is then reused instead of solved again.
    pub fn desired_unchanged(&mut self) {
        self.target_changed = false;
    }

    /// V = f * rho on the grid, into `v`.
    fn interaction_from_rho(&mut self) {
        Self::convolve(
            &mut self.spectral,
            &mut self.axes,
            &self.kernel_hat,
            &self.rho_hat,
            self.rho_band,
            &mut self.spec,
            &mut self.v,
        );
    }

    /// V_a = f_a * (spectrum in `src`, zero outside per-axis |k| <= `band`), into `out`.
    fn convolve(
        spectral: &mut Spectral,
        axes: &mut AxisPlans,
        kernel_hat: &[Vec<Complex64>],
        src: &[Complex64],
        band: usize,
        work: &mut [Complex64],
        out: &mut [Vec<f64>],
    ) {
        let used = spectral.band_len(band);
        let job = |a: usize, sp: &mut Spectral, work: &mut [Complex64], o: &mut [f64]| {
            work[..used]
                .iter_mut()
                .zip(&kernel_hat[a])
                .zip(src)
                .for_each(|((w, k), s)| *w = k * s);
            sp.inverse_band(work, o, band);
        };
        axes.run(spectral, work, out, &job);
    }

    /// Computes q and w from the current rho and the desired buffers (U = w / rho is
    /// evaluated where it is sampled).
    pub fn compute(&mut self) {
        self.rows_limited = false;
        self.compute_field();
    }

    /// [`Self::compute`] for sampling at `positions` (flat, stride d) only: at d = 2 the flux
    /// is transformed back only on the grid rows those samples read (2 per agent, 4 with cubic
    /// sampling), which a small swarm in part of the domain leaves mostly unread.
    /// [`Self::sample`] must then be given the same positions (debug builds check it);
    /// [`Self::flux`] and [`Self::velocity_field`] solve the remaining rows when asked.
    pub fn compute_for(&mut self, positions: &[f64]) {
        self.rows_limited = !self.sample_rows.is_empty() && self.u_nodes.is_empty();
        if self.rows_limited {
            self.sample_rows.fill(false);
            let sampling = self.sampling();
            let rows = &mut self.sample_rows;
            for_each_row(&self.grid, sampling, positions, |i| rows[i] = true);
        }
        self.compute_field();
    }

    /// The field of [`Self::compute`] and [`Self::compute_for`].
    fn compute_field(&mut self) {
        if self.target_changed {
            self.target_entropy = target_entropy_sum(&self.rho_d, self.kl_floor());
        }
        self.prepared = self.sampling();
        // the part of q that does not depend on rho is band-unlimited; with the target held
        // still its flux is solved once and the rest is band-limited
        let band2 = product_band(self.rho_band);
        let split = self.params.law == Law::Tracking
            && !self.target_changed
            && self.spectral.band_len(band2) < self.spectral.spectral_len();
        if split && self.target_key != Some((self.params.kp.to_bits(), self.prepared)) {
            self.solve_target_flux(self.params.kp);
        }
        if !split {
            self.target_key = None;
        }
        let coarse = self
            .product
            .as_ref()
            .is_some_and(|p| p.band() == self.rho_band);
        self.v_stale = false;
        // the band of q, and whether its spectrum is in `spec2` already
        let (flux_band, q_ready) = match self.params.law {
            Law::Tracking if coarse => (self.tracking_coarse(split, band2), true),
            Law::Tracking => (self.tracking_fine(split, band2), false),
            Law::Paper => {
                self.paper_source();
                (usize::MAX, false)
            }
        };
        if self.prepared == Sampling::Cubic {
            let used = self.spectral.band_len(self.rho_band);
            self.spec[..used]
                .iter_mut()
                .zip(&self.rho_hat)
                .zip(&self.prefilter)
                .for_each(|((s, r), p)| *s = r * *p);
            self.spectral
                .inverse_band(&mut self.spec, &mut self.rho_coef, self.rho_band);
        }
        let limited = self.rows_limited;
        if q_ready {
            self.flux_from_spectrum(flux_band, limited);
        } else {
            self.solve_flux_band(flux_band, limited);
        }
        self.target_added = split;
        if self.prepared == Sampling::Linear && !self.u_nodes.is_empty() {
            self.velocity_nodes(split);
        }
    }

    /// `source` = Kp (rho_d - rho) + d/dt rho_d: q without div(rho V).
    fn error_source(&mut self) {
        let kp = self.params.kp;
        let desired = self.rho_d.iter().zip(&self.rho_d_t);
        for ((s, (rd, rdt)), r) in self.source.iter_mut().zip(desired).zip(&self.rho) {
            *s = kp * (rd - r) + rdt;
        }
    }

    /// The tracking law with div(rho V) from the coarse product grid: q's spectrum into
    /// `spec2`, without the held target's part when `split` (then in the product's band
    /// `band2`, which it returns; else every mode).
    fn tracking_coarse(&mut self, split: bool, band2: usize) -> usize {
        let band = if split {
            // q - q_target = -Kp rho + div(rho V), all in the product's band
            let used = self.spectral.band_len(band2);
            let kp = self.params.kp;
            self.spec2[..used]
                .iter_mut()
                .zip(&self.rho_hat)
                .for_each(|(q, r)| *q = r * -kp);
            band2
        } else {
            self.error_source();
            self.spectral.forward(&self.source, &mut self.spec2);
            usize::MAX
        };
        if let Some(p) = self.product.as_mut() {
            p.add_divergence(&self.rho_hat, &self.kernel_hat, &mut self.spec2);
        }
        self.v_stale = true;
        band
    }

    /// The tracking law on the fine grid: q into `source`, without the held target's part
    /// when `split`; returns the band q lies in.
    fn tracking_fine(&mut self, split: bool, band2: usize) -> usize {
        self.interaction_from_rho();
        let band = if split {
            // q - q_target = -Kp rho + div(rho V): rho and V lie in the band, so their
            // product lies in the product's band (the central difference keeps it there)
            let kp = self.params.kp;
            for (s, r) in self.source.iter_mut().zip(&self.rho) {
                *s = -kp * r;
            }
            band2
        } else {
            // q = Kp e + d/dt rho_d + div(rho V), the divergence of the product taken
            // without storing it
            self.error_source();
            usize::MAX
        };
        add_divergence_of_product(&self.grid, &self.rho, &self.v, &mut self.source);
        band
    }

    /// The paper's law, q = Kp e - div(e V_d) - div(rho V_e), into `source`.
    fn paper_source(&mut self) {
        let kp = self.params.kp;
        // V_d = f * rho_d, V_e = f * e
        self.spectral.forward(&self.rho_d, &mut self.spec2);
        Self::convolve(
            &mut self.spectral,
            &mut self.axes,
            &self.kernel_hat,
            &self.spec2,
            usize::MAX,
            &mut self.spec,
            &mut self.v2,
        );
        self.spec2
            .iter_mut()
            .zip(&self.rho_hat)
            .for_each(|(e, r)| *e -= r);
        Self::convolve(
            &mut self.spectral,
            &mut self.axes,
            &self.kernel_hat,
            &self.spec2,
            usize::MAX,
            &mut self.spec,
            &mut self.v,
        );
        // div(e V_d + rho V_e) = div(rho_d V_d) + div(rho (V_e - V_d))
        for (vd, ve) in self.v2.iter().zip(self.v.iter_mut()) {
            ve.iter_mut().zip(vd).for_each(|(e, d)| *e -= d);
        }
        self.source.iter_mut().for_each(|s| *s = 0.0);
        add_divergence_of_product(&self.grid, &self.rho_d, &self.v2, &mut self.source);
        add_divergence_of_product(&self.grid, &self.rho, &self.v, &mut self.source);
        for ((s, rd), r) in self.source.iter_mut().zip(&self.rho_d).zip(&self.rho) {
            *s = kp * (rd - r) - *s;
        }
        // keep V = V_e in the interaction field
        for (vd, ve) in self.v2.iter().zip(self.v.iter_mut()) {
            ve.iter_mut().zip(vd).for_each(|(e, d)| *e += d);
        }
    }

    /// U = w / max(rho, floor) at every node (with the held target's flux when `split`).
    fn velocity_nodes(&mut self, split: bool) {
        let floor = self.floor();
        let parts = self.u_nodes.iter_mut().zip(&self.w).zip(&self.target_w);
        for ((u, w), t) in parts {
            if split {
                for (((u, w), t), r) in u.iter_mut().zip(w).zip(t).zip(&self.rho) {
                    *u = (w + t) / r.max(floor);
                }
            } else {
                for ((u, w), r) in u.iter_mut().zip(w).zip(&self.rho) {
                    *u = w / r.max(floor);
                }
            }
        }
    }

    /// Solves lap(phi) = q (q in `source`, mean dropped) and writes w = -grad phi (as node
    /// values, or as cubic B-spline coefficients when prepared for cubic sampling).
    /// Only the modes with per-axis |k| <= `band` of q are kept (the caller knows the rest
    /// vanish).
    fn solve_flux_band(&mut self, band: usize, limited: bool) {
        self.spectral
            .forward_band(&self.source, &mut self.spec2, band);
        self.flux_from_spectrum(band, limited);
    }

    /// Solves the flux of the target's part of q, Kp rho_d + d/dt rho_d, into `target_w`, for
    /// the gain `kp` and the prepared sampling.
    fn solve_target_flux(&mut self, kp: f64) {
        for ((s, rd), rdt) in self.source.iter_mut().zip(&self.rho_d).zip(&self.rho_d_t) {
            *s = kp * rd + rdt;
        }
        self.solve_flux_band(usize::MAX, false);
        std::mem::swap(&mut self.w, &mut self.target_w);
        self.target_key = Some((kp.to_bits(), self.prepared));
    }

    /// w from the spectrum of q in `spec2` (modes with per-axis |k| <= `band`; the mean is
    /// dropped), on the rows of `sample_rows` only when `limited`.
    fn flux_from_spectrum(&mut self, band: usize, limited: bool) {
        self.flux_band = band;
        let used = self.spectral.band_len(band);
        let (q_hat, k_over_k2, prefilter) = (&self.spec2, &self.k_over_k2, &self.prefilter);
        let rows = &self.sample_rows[..];
        let cubic = self.prepared == Sampling::Cubic;
        let job = |a: usize, sp: &mut Spectral, work: &mut [Complex64], o: &mut [f64]| {
            // phi_hat = -q_hat / |k|^2, w_hat_a = -i k_a phi_hat = i k_a q_hat / |k|^2
            let pairs = work[..used].iter_mut().zip(q_hat).zip(&k_over_k2[a]);
            if cubic {
                for (((w, q), s), p) in pairs.zip(prefilter) {
                    let s = s * p;
                    *w = Complex64::new(-s * q.im, s * q.re);
                }
            } else {
                for ((w, q), s) in pairs {
                    *w = Complex64::new(-s * q.im, s * q.re);
                }
            }
            if limited {
                sp.inverse_band_rows(work, o, band, rows);
            } else {
                sp.inverse_band(work, o, band);
            }
        };
        self.axes
            .run(&mut self.spectral, &mut self.spec, &mut self.w, &job);
    }

    /// Solves the Poisson problem for a given q (test and snapshot hook); returns w at the
    /// nodes.
    pub fn flux_for_source(&mut self, q: &[f64]) -> Vec<Vec<f64>> {
        self.source.copy_from_slice(q);
        self.solve_flux_band(usize::MAX, false);
        self.rows_limited = false;
        self.target_added = false;
        self.flux()
    }

    /// Samples U at `positions` into `out` (both flat, stride d), applying the speed limit.
    /// Large swarms split across threads.
    pub fn sample(&self, positions: &[f64], out: &mut [f64]) {
        use rayon::prelude::*;
        let d = self.grid.dim();
        debug_assert!(
            !self.rows_limited || self.rows_cover(positions),
            "sampled at positions whose grid rows compute_for did not solve"
        );
        if super::swarm::parallel_agents(positions.len() / d) {
            let chunk = super::swarm::AGENT_CHUNK * d;
            positions
                .par_chunks(chunk)
                .zip(out.par_chunks_mut(chunk))
                .for_each(|(p, o)| self.sample_serial(p, o));
        } else {
            self.sample_serial(positions, out);
        }
    }

    /// U = w / max(rho, floor) at `positions` from the flux node values (or spline
    /// coefficients) `w`, with the prepared sampler.
    fn sample_flux<W: FluxNodes + ?Sized>(&self, w: &W, positions: &[f64], out: &mut [f64]) {
        let d = self.grid.dim();
        let floor = self.floor();
        let pairs = positions.chunks_exact(d).zip(out.chunks_exact_mut(d));
        if self.prepared == Sampling::Cubic {
            pairs.for_each(|(p, o)| sample_cubic(&self.grid, w, &self.rho_coef, floor, p, o));
        } else {
            pairs.for_each(|(p, o)| sample_linear(&self.grid, w, &self.rho, floor, p, o));
        }
    }

    /// Whether every row that sampling at `positions` reads was solved.
    fn rows_cover(&self, positions: &[f64]) -> bool {
        let mut covered = true;
        for_each_row(&self.grid, self.prepared, positions, |i| {
            covered &= self.sample_rows[i]
        });
        covered
    }

    /// [`Self::sample`] on the calling thread.
    pub fn sample_serial(&self, positions: &[f64], out: &mut [f64]) {
        let d = self.grid.dim();
        let pairs = positions.chunks_exact(d).zip(out.chunks_exact_mut(d));
        // the choice of sampler is made once per call, not per agent; `prepared` is resolved
        // (linear or cubic); large swarms sample U's node values, the others w and rho
        match self.prepared {
            Sampling::Linear if d == 2 && !self.u_nodes.is_empty() => {
                sample_linear_nodes_2d(&self.grid, &self.u_nodes, positions, out)
            }
            Sampling::Linear if !self.u_nodes.is_empty() => {
                pairs.for_each(|(p, o)| sample_linear_nodes(&self.grid, &self.u_nodes, p, o))
            }
            _ if self.target_added => {
                self.sample_flux(&SumOf(&self.w, &self.target_w), positions, out)
            }
            _ => self.sample_flux(&self.w[..], positions, out),
        }
        if let Some(limit) = self.params.speed_limit {
            for o in out.chunks_exact_mut(d) {
                let s = o.iter().map(|v| v * v).sum::<f64>().sqrt();
                if s > limit {
                    o.iter_mut().for_each(|v| *v *= limit / s);
                }
            }
        }
    }

    /// ||e||^2 of the current fields.
    pub fn l2_error_sq(&self) -> f64 {
        l2_error_sq(&self.grid, &self.rho_d, &self.rho)
    }

    /// KL divergence of the current fields.
    pub fn kl(&self) -> f64 {
        kl_divergence(
            &self.grid,
            &self.rho_d,
            &self.rho,
            self.total,
            self.kl_floor(),
        )
    }

    /// [`Self::l2_error_sq`] and [`Self::kl`] of the fields of the last [`Self::compute`] in one
    /// pass, with the target's part of the KL divergence computed once per target.
    pub fn l2_and_kl(&self) -> (f64, f64) {
        l2_and_kl(
            &self.grid,
            &self.rho_d,
            &self.rho,
            self.total,
            self.kl_floor(),
            self.target_entropy,
        )
    }

    /// The density floor inside the KL divergence's logarithms.
    fn kl_floor(&self) -> f64 {
        1e-12 * self.total / self.grid.volume()
    }

    /// ||e||^2 of the current fields over the nodes where `keep(node)` holds.
    pub fn l2_error_sq_where(&self, keep: impl Fn(usize) -> bool) -> f64 {
        let sum: f64 = (self.rho_d.iter().zip(&self.rho).enumerate())
            .filter(|(i, _)| keep(*i))
            .map(|(_, (a, b))| (a - b) * (a - b))
            .sum();
        sum * self.grid.cell_volume()
    }

    /// KL divergence of the current fields over the nodes where `keep(node)` holds.
    pub fn kl_where(&self, keep: impl Fn(usize) -> bool) -> f64 {
        let floor = 1e-12 * self.total / self.grid.volume();
        kl_divergence_where(&self.grid, &self.rho_d, &self.rho, self.total, floor, keep)
    }
}

/// The band that holds the product of two fields of the estimate's band `band`: rho and
/// V = f * rho both fall as rho's Gaussian factor exp(-sigma^2 |k|^2 / 2), so their product
/// falls as exp(-sigma^2 |k|^2 / 4), a Gaussian sqrt(2) times wider, and passes the same
/// tolerance at sqrt(2) times the band, not at twice it (the spectrum of rho V beyond 1.3
/// times the band is at the transforms' rounding floor, 1e-16 of its peak, at sigma = 0.2 and
/// 0.4 on M = 200). The exact sqrt(2) is rounded up and given one more mode.
fn product_band(band: usize) -> usize {
    if band >= usize::MAX / 2 {
        return usize::MAX;
    }
    (band as f64 * std::f64::consts::SQRT_2).ceil() as usize + 1
}

/// Adds the second-order central-difference divergence of the periodic field `s f` (a scalar
/// times a vector field, multiplied node by node) to `out`.
pub fn add_divergence_of_product(grid: &Grid, s: &[f64], field: &[Vec<f64>], out: &mut [f64]) {
    let m = grid.mesh();
    let inv2h = 1.0 / (2.0 * grid.spacing());
    for (a, f) in field.iter().enumerate() {
        let inner = grid.stride(a);
        if inner == 1 {
            // last axis: neighbours are adjacent within each row
            for ((row_out, row), sr) in out
                .chunks_exact_mut(m)
                .zip(f.chunks_exact(m))
                .zip(s.chunks_exact(m))
            {
                let g = |j: usize| sr[j] * row[j];
                row_out[0] += (g(1) - g(m - 1)) * inv2h;
                for j in 1..m - 1 {
                    row_out[j] += (g(j + 1) - g(j - 1)) * inv2h;
                }
                row_out[m - 1] += (g(0) - g(m - 2)) * inv2h;
            }
            continue;
        }
        let outer = grid.len() / (m * inner);
        for o in 0..outer {
            let base = o * m * inner;
            for i in 0..m {
                let plus = base + ((i + 1) % m) * inner;
                let minus = base + ((i + m - 1) % m) * inner;
                let dst = &mut out[base + i * inner..base + (i + 1) * inner];
                for (((d, p), q), (sp, sq)) in dst
                    .iter_mut()
                    .zip(&f[plus..plus + inner])
                    .zip(&f[minus..minus + inner])
                    .zip(s[plus..plus + inner].iter().zip(&s[minus..minus + inner]))
                {
                    *d += (sp * p - sq * q) * inv2h;
                }
            }
        }
    }
}

/// Second-order central-difference divergence of a periodic vector field (a diagnostic; it
/// allocates: the tick uses [`add_divergence_of_product`]).
pub fn divergence(grid: &Grid, field: &[Vec<f64>], out: &mut [f64]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    add_divergence_of_product(grid, &vec![1.0; grid.len()], field, out);
}
