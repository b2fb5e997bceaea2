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

use super::density::{interpolate, DensityEstimator};
use super::fft::Spectral;
use super::grid::Grid;
use super::kernel::Kernel;
use super::metrics::{kl_divergence, l2_error_sq};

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
    estimator: DensityEstimator,
    params: ControlParams,
    total: f64,
    kernel_hat: Vec<Vec<Complex64>>,
    k: Vec<Vec<f64>>,
    inv_k2: Vec<f64>,
    pub(crate) rho: Vec<f64>,
    rho_hat: Vec<Complex64>,
    pub(crate) rho_d: Vec<f64>,
    pub(crate) rho_d_t: Vec<f64>,
    source: Vec<f64>,
    spec: Vec<Complex64>,
    spec2: Vec<Complex64>,
    v: Vec<Vec<f64>>,
    v2: Vec<Vec<f64>>,
    flux: Vec<Vec<f64>>,
    pub(crate) w: Vec<Vec<f64>>,
    pub(crate) u: Vec<Vec<f64>>,
}

impl Controller {
    /// Plans a controller for `total` agents with bandwidth `sigma`.
    pub fn new(grid: Grid, kernel: &Kernel, sigma: f64, params: ControlParams, total: f64) -> Self {
        let d = grid.dim();
        let mut spectral = Spectral::new(grid);
        let estimator = DensityEstimator::new(&spectral, sigma);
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
        // per-axis wavenumbers of the spectral layout, Nyquist zeroed for first derivatives
        let m = grid.mesh();
        let k = (0..d)
            .map(|a| {
                let n = if a + 1 == d { spectral.half() } else { m };
                (0..n)
                    .map(|i| {
                        if spectral.is_nyquist(i) {
                            0.0
                        } else {
                            spectral.wavenumber(a, i)
                        }
                    })
                    .collect()
            })
            .collect();
        let inv_k2 = (0..spectral.spectral_len())
            .map(|flat| {
                let idx = spectral.unflatten(flat);
                let k2: f64 = (0..d).map(|a| spectral.wavenumber(a, idx[a]).powi(2)).sum();
                if k2 == 0.0 {
                    0.0
                } else {
                    1.0 / k2
                }
            })
            .collect();
        let n = grid.len();
        let field = || vec![0.0; n];
        let fields = || vec![vec![0.0; n]; d];
        Self {
            grid,
            estimator,
            params,
            total,
            kernel_hat,
            k,
            inv_k2,
            rho: field(),
            rho_hat: spectral.make_spectrum(),
            rho_d: field(),
            rho_d_t: field(),
            source: field(),
            spec: spectral.make_spectrum(),
            spec2: spectral.make_spectrum(),
            v: fields(),
            v2: fields(),
            flux: fields(),
            w: fields(),
            u: fields(),
            spectral,
        }
    }

    pub fn grid(&self) -> Grid {
        self.grid
    }

    pub fn params(&self) -> &ControlParams {
        &self.params
    }

    /// Replaces the live parameters (validated by the caller); takes effect on the next field.
    pub fn set_params(&mut self, params: ControlParams) {
        self.params = params;
    }

    /// Replaces the density bandwidth (re-plans the estimator's multiplier).
    pub fn set_bandwidth(&mut self, sigma: f64) {
        self.estimator = DensityEstimator::new(&self.spectral, sigma);
    }

    /// Estimated density on the grid.
    pub fn rho(&self) -> &[f64] {
        &self.rho
    }

    /// Desired density on the grid.
    pub fn rho_d(&self) -> &[f64] {
        &self.rho_d
    }

    /// Controlled velocity field U, one grid field per axis.
    pub fn velocity_field(&self) -> &[Vec<f64>] {
        &self.u
    }

    /// Flux w = rho U = -grad phi, one grid field per axis.
    pub fn flux(&self) -> &[Vec<f64>] {
        &self.w
    }

    /// Interaction field V = f * rho on the grid (valid after [`Self::compute`]).
    pub fn interaction_field(&self) -> &[Vec<f64>] {
        &self.v
    }

    /// Kernel density estimate of `positions` (flat, stride d).
    pub fn estimate(&mut self, positions: &[f64]) {
        self.estimator.estimate(
            &mut self.spectral,
            positions,
            &mut self.rho_hat,
            &mut self.rho,
        );
    }

    /// Uses a given density field instead of an estimate (continuum tests, replays).
    pub fn set_density(&mut self, rho: &[f64]) {
        self.rho.copy_from_slice(rho);
        self.spectral.forward(&self.rho, &mut self.rho_hat);
    }

    /// Mutable access to the desired density buffers, to be filled before [`Self::compute`].
    pub fn desired_buffers(&mut self) -> (&mut [f64], &mut [f64]) {
        (&mut self.rho_d, &mut self.rho_d_t)
    }

    /// V_a = f_a * (spectrum in `src`), written into `out`.
    fn convolve(
        spectral: &mut Spectral,
        kernel_hat: &[Vec<Complex64>],
        src: &[Complex64],
        work: &mut [Complex64],
        out: &mut [Vec<f64>],
    ) {
        for (kh, o) in kernel_hat.iter().zip(out.iter_mut()) {
            work.iter_mut()
                .zip(kh)
                .zip(src)
                .for_each(|((w, k), s)| *w = k * s);
            spectral.inverse(work, o);
        }
    }

    /// Computes q, w and U from the current rho and the desired buffers.
    pub fn compute(&mut self) {
        let d = self.grid.dim();
        let kp = self.params.kp;
        match self.params.law {
            Law::Tracking => {
                Self::convolve(
                    &mut self.spectral,
                    &self.kernel_hat,
                    &self.rho_hat,
                    &mut self.spec,
                    &mut self.v,
                );
                for a in 0..d {
                    for ((f, r), v) in self.flux[a].iter_mut().zip(&self.rho).zip(&self.v[a]) {
                        *f = r * v;
                    }
                }
                divergence(&self.grid, &self.flux, &mut self.source);
                for ((s, (rd, rdt)), r) in self
                    .source
                    .iter_mut()
                    .zip(self.rho_d.iter().zip(&self.rho_d_t))
                    .zip(&self.rho)
                {
                    *s += kp * (rd - r) + rdt;
                }
            }
            Law::Paper => {
                // V_d = f * rho_d, V_e = f * e
                self.spectral.forward(&self.rho_d, &mut self.spec2);
                Self::convolve(
                    &mut self.spectral,
                    &self.kernel_hat,
                    &self.spec2,
                    &mut self.spec,
                    &mut self.v2,
                );
                self.spec2
                    .iter_mut()
                    .zip(&self.rho_hat)
                    .for_each(|(e, r)| *e -= r);
                Self::convolve(
                    &mut self.spectral,
                    &self.kernel_hat,
                    &self.spec2,
                    &mut self.spec,
                    &mut self.v,
                );
                for a in 0..d {
                    for (((f, r), rd), (vd, ve)) in self.flux[a]
                        .iter_mut()
                        .zip(&self.rho)
                        .zip(&self.rho_d)
                        .zip(self.v2[a].iter().zip(&self.v[a]))
                    {
                        *f = (rd - r) * vd + r * ve;
                    }
                }
                divergence(&self.grid, &self.flux, &mut self.source);
                for ((s, rd), r) in self.source.iter_mut().zip(&self.rho_d).zip(&self.rho) {
                    *s = kp * (rd - r) - *s;
                }
            }
        }
        self.solve_flux();
        let floor = self.params.rho_floor * self.total / self.grid.volume();
        for a in 0..d {
            for ((u, w), r) in self.u[a].iter_mut().zip(&self.w[a]).zip(&self.rho) {
                *u = w / r.max(floor);
            }
        }
    }

    /// Solves lap(phi) = q (q in `source`, mean dropped) and writes w = -grad phi.
    fn solve_flux(&mut self) {
        self.spectral.forward(&self.source, &mut self.spec2);
        // phi_hat = -q_hat / |k|^2
        self.spec2
            .iter_mut()
            .zip(&self.inv_k2)
            .for_each(|(c, ik2)| *c *= -ik2);
        let d = self.grid.dim();
        for a in 0..d {
            // w_hat_a = -i k_a phi_hat
            let ka = &self.k[a];
            let (m, half) = (self.grid.mesh(), self.spectral.half());
            let inner = if a + 1 == d {
                1
            } else {
                (self.spectral.spectral_len() / m.pow(a as u32 + 1)).max(1)
            };
            let n_axis = if a + 1 == d { half } else { m };
            for (flat, (w, p)) in self.spec.iter_mut().zip(&self.spec2).enumerate() {
                let i = (flat / inner) % n_axis;
                let k = ka[i];
                *w = Complex64::new(k * p.im, -k * p.re);
            }
            self.spectral.inverse(&mut self.spec, &mut self.w[a]);
        }
    }

    /// Solves the Poisson problem for a given q (test and snapshot hook); returns w.
    pub fn flux_for_source(&mut self, q: &[f64]) -> &[Vec<f64>] {
        self.source.copy_from_slice(q);
        self.solve_flux();
        &self.w
    }

    /// Samples U at `positions` into `out` (both flat, stride d), applying the speed limit.
    pub fn sample(&self, positions: &[f64], out: &mut [f64]) {
        let d = self.grid.dim();
        for (p, o) in positions.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for a in 0..d {
                o[a] = interpolate(&self.grid, &self.u[a], p);
            }
            if let Some(limit) = self.params.speed_limit {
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
        let floor = 1e-12 * self.total / self.grid.volume();
        kl_divergence(&self.grid, &self.rho_d, &self.rho, self.total, floor)
    }
}

/// Second-order central-difference divergence of a periodic vector field.
pub fn divergence(grid: &Grid, field: &[Vec<f64>], out: &mut [f64]) {
    let m = grid.mesh();
    let inv2h = 1.0 / (2.0 * grid.spacing());
    out.iter_mut().for_each(|v| *v = 0.0);
    for (a, f) in field.iter().enumerate() {
        let inner = grid.stride(a);
        let outer = grid.len() / (m * inner);
        for o in 0..outer {
            for i in 0..m {
                let plus = (i + 1) % m;
                let minus = (i + m - 1) % m;
                let base = o * m * inner;
                let (dst, p, q) = (base + i * inner, base + plus * inner, base + minus * inner);
                for j in 0..inner {
                    out[dst + j] += (f[p + j] - f[q + j]) * inv2h;
                }
            }
        }
    }
}
