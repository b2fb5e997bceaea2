//! The controller's view of the arena: kernel and bandwidth in core units, and the desired
//! density, which is the scenario's density inside the arena tapered smoothly to almost zero
//! in the extension around it. The unit maps themselves (metres, scenario and core
//! coordinates) are in [`crate::units`].

use std::f64::consts::{FRAC_PI_2, PI};

use crate::config::{ArenaConfig, Config};
use crate::continuum::{Desired, DesiredSpec, Grid, KernelParams};
use crate::units::SCALE;

/// Kernel parameters in core units: the scenario's interaction scaled by [`SCALE`] like every
/// other length, so that the arena runs the scenario geometrically shrunk and its velocities
/// shrink with it. The kernel's lengths scale by `SCALE`; `strength` is a velocity
/// (`f = strength exp(-r / L)`) and scales by `SCALE`; Morse `Cr` and `Ca` are a velocity
/// times a length (`f = Cr / lr exp(-r / lr) - ...`) and scale by `SCALE` once more. Without the
/// velocity scaling the interaction would be twice as strong against the control law in the
/// arena as in the scenario (the station's fully virtual E 5.7 % against 2.8 % headless in
/// monomodal regulation).
pub(crate) fn core_kernel(k: &KernelParams) -> KernelParams {
    KernelParams {
        length: k.length * SCALE,
        strength: k.strength * SCALE,
        repulsion: k.repulsion * SCALE,
        repulsion_length: k.repulsion_length * SCALE,
        attraction: k.attraction * SCALE,
        attraction_length: k.attraction_length * SCALE,
        ..*k
    }
}

/// KDE bandwidth in core units.
pub(crate) fn core_bandwidth(cfg: &Config) -> f64 {
    cfg.density.bandwidth * SCALE
}

/// The scenario's desired density on the arena, extended with a smooth taper.
#[derive(Debug)]
pub(crate) struct ArenaDesired {
    inner: Desired,
    inner_grid: Grid,
    grid: Grid,
    taper: Vec<f64>,
    inner_index: Vec<usize>,
    inner_rho: Vec<f64>,
    inner_rho_t: Vec<f64>,
    total: f64,
}

impl ArenaDesired {
    /// `grid` is the extended grid (2-D, mesh divisible by 4); `total` the number of agents.
    pub fn new(
        spec: &DesiredSpec,
        grid: Grid,
        total: f64,
        arena: &ArenaConfig,
    ) -> Result<Self, String> {
        let m = grid.mesh();
        let inner =
            Desired::new(spec, 2, total).map_err(|e| format!("{}: {}", e.field, e.message))?;
        let inner_grid = Grid::new(2, m / 2);
        let band = arena.taper * FRAC_PI_2;
        let q = m / 4;
        let mut taper = vec![0.0; grid.len()];
        let mut inner_index = vec![0; grid.len()];
        for j in 0..grid.len() {
            let [a, b, _] = grid.unflatten(j);
            let ia = a.saturating_sub(q).min(m / 2 - 1);
            let ib = b.saturating_sub(q).min(m / 2 - 1);
            inner_index[j] = ia * (m / 2) + ib;
            // distance outside the arena, core units
            let out = |i: usize| (grid.node(i).abs() - FRAC_PI_2 + 0.5 * grid.spacing()).max(0.0);
            let d = (out(a).powi(2) + out(b).powi(2)).sqrt();
            let s = (d / band).min(1.0);
            let smooth = 0.5 * (1.0 + (PI * s).cos());
            taper[j] = arena.floor + (1.0 - arena.floor) * smooth;
        }
        Ok(Self {
            inner,
            inner_grid,
            grid,
            taper,
            inner_index,
            inner_rho: vec![0.0; inner_grid.len()],
            inner_rho_t: vec![0.0; inner_grid.len()],
            total,
        })
    }

    /// Fills the extended rho_d and its time derivative at time `t`, normalised to `total`.
    /// Skipped when no mode moved since the last call (the caller passes the same buffers);
    /// returns whether it wrote them.
    pub fn evaluate(&mut self, t: f64, rho_d: &mut [f64], rho_d_t: &mut [f64]) -> bool {
        if !self.inner.evaluate_if_moved(
            &self.inner_grid,
            t,
            &mut self.inner_rho,
            &mut self.inner_rho_t,
        ) {
            return false;
        }
        for j in 0..self.grid.len() {
            let i = self.inner_index[j];
            rho_d[j] = self.inner_rho[i] * self.taper[j];
            rho_d_t[j] = self.inner_rho_t[i] * self.taper[j];
        }
        let mass = self.grid.integrate(rho_d);
        if mass > 0.0 {
            let k = self.total / mass;
            rho_d.iter_mut().for_each(|v| *v *= k);
            rho_d_t.iter_mut().for_each(|v| *v *= k);
        }
        true
    }

    /// Mask of the grid nodes inside the arena (metrics are measured there).
    pub(crate) fn inner_mask(grid: &Grid) -> Vec<bool> {
        (0..grid.len())
            .map(|j| {
                let [a, b, _] = grid.unflatten(j);
                grid.node(a).abs() < FRAC_PI_2 && grid.node(b).abs() < FRAC_PI_2
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::continuum::{Kernel, KernelKind};

    /// The interaction of agents at scaled positions in core units is the scenario's
    /// interaction scaled by SCALE (a velocity), for both kernel kinds.
    #[test]
    fn the_core_kernel_is_the_scenario_kernel_shrunk_by_scale() {
        for kind in [KernelKind::Repulsive, KernelKind::Morse] {
            let k = KernelParams {
                kind,
                images: 0,
                ..KernelParams::default()
            };
            let scenario = Kernel::new(k, 2);
            let core = Kernel::new(core_kernel(&k), 2);
            for r in [0.1, 0.4, 1.0, 1.7] {
                let x = [r, 0.3 * r, 0.0];
                let f = scenario.base(x);
                let g = core.base([x[0] * SCALE, x[1] * SCALE, 0.0]);
                for a in 0..2 {
                    assert!(
                        (g[a] - SCALE * f[a]).abs() < 1e-12,
                        "{kind:?} r {r}: {g:?} vs {f:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn tapered_density_is_small_outside_and_normalised() {
        let cfg = Config::defaults().unwrap();
        let grid = Grid::new(2, 64);
        let mut d = ArenaDesired::new(&cfg.desired, grid, 100.0, &cfg.arena).unwrap();
        let mut r = vec![0.0; grid.len()];
        let mut rt = vec![0.0; grid.len()];
        d.evaluate(0.0, &mut r, &mut rt);
        assert!((grid.integrate(&r) - 100.0).abs() < 1e-9);
        let corner = r[0];
        let centre = r[32 * 64 + 32];
        assert!(corner < 1e-2 * centre, "{corner} vs {centre}");
    }
}
