//! Known-answer tests of the assembled controller: Poisson solve, FFT convolution, mass
//! conservation and the exponential error decay of the continuum equation under `tracking`.

use rustfft::num_complex::Complex64;

use super::fft::Spectral;
use super::law::divergence;
use super::*;

fn controller(dim: usize, mesh: usize, kp: f64) -> Controller {
    let grid = Grid::new(dim, mesh);
    let kernel = Kernel::new(KernelParams::default(), dim);
    let params = ControlParams {
        kp,
        ..ControlParams::default()
    };
    Controller::new(grid, &kernel, 0.3, params, 100.0)
}

fn coords(grid: &Grid, flat: usize) -> [f64; 3] {
    let idx = grid.unflatten(flat);
    let mut x = [0.0; 3];
    for a in 0..grid.dim() {
        x[a] = grid.node(idx[a]);
    }
    x
}

#[test]
fn poisson_solve_recovers_the_gradient_of_a_trigonometric_potential() {
    for dim in 1..=3 {
        let mesh = if dim == 3 { 16 } else { 32 };
        let mut c = controller(dim, mesh, 1.0);
        let grid = c.grid();
        // phi = prod_a sin((a+2) x_a + a), lap phi = -sum (a+2)^2 phi
        let kk: Vec<f64> = (0..dim).map(|a| a as f64 + 2.0).collect();
        let lap: f64 = kk.iter().map(|k| k * k).sum();
        let phi = |x: [f64; 3]| {
            (0..dim)
                .map(|a| (kk[a] * x[a] + a as f64).sin())
                .product::<f64>()
        };
        let q: Vec<f64> = (0..grid.len())
            .map(|i| -lap * phi(coords(&grid, i)))
            .collect();
        let w = c.flux_for_source(&q).to_vec();
        for i in 0..grid.len() {
            let x = coords(&grid, i);
            for a in 0..dim {
                // w_a = -d phi / d x_a
                let mut g = kk[a] * (kk[a] * x[a] + a as f64).cos();
                for b in (0..dim).filter(|b| *b != a) {
                    g *= (kk[b] * x[b] + b as f64).sin();
                }
                assert!(
                    (w[a][i] + g).abs() < 1e-10,
                    "dim {dim} axis {a}: {} vs {}",
                    w[a][i],
                    -g
                );
            }
        }
    }
}

#[test]
fn fft_convolution_matches_the_direct_sum() {
    for dim in 1..=3 {
        let mesh = if dim == 3 { 12 } else { 24 };
        let mut c = controller(dim, mesh, 1.0);
        let grid = c.grid();
        // an asymmetric density, so V is not zero by symmetry
        let rho: Vec<f64> = (0..grid.len())
            .map(|i| {
                let x = coords(&grid, i);
                2.0 + (x[0] - 0.4).cos() + 0.5 * (2.0 * x[1] + 1.0).sin() * (x[2] + 0.2).cos()
            })
            .collect();
        c.set_density(&rho);
        c.compute();
        let v = c.interaction_field().to_vec();
        let kernel = Kernel::new(KernelParams::default(), dim);
        for i in (0..grid.len()).step_by(grid.len() / 17 + 1) {
            let xi = coords(&grid, i);
            let mut direct = [0.0; 3];
            for (j, r) in rho.iter().enumerate() {
                let xj = coords(&grid, j);
                let mut rel = [0.0; 3];
                for a in 0..dim {
                    rel[a] = grid::wrap(xi[a] - xj[a]);
                }
                let f = kernel.periodic(rel);
                for a in 0..dim {
                    direct[a] += f[a] * r * grid.cell_volume();
                }
            }
            for a in 0..dim {
                assert!(
                    (v[a][i] - direct[a]).abs() < 1e-9,
                    "dim {dim} node {i} axis {a}: {} vs {}",
                    v[a][i],
                    direct[a]
                );
            }
        }
        // a mass to the right of a node pushes it left: the sign of V is physical
        assert!(v[0].iter().any(|x| x.abs() > 1e-3));
    }
}

/// Spectral divergence of a real vector field.
fn spectral_div(sp: &mut Spectral, field: &[Vec<f64>], out: &mut [f64]) {
    let d = sp.grid().dim();
    let mut acc = sp.make_spectrum();
    let mut s = sp.make_spectrum();
    for (a, f) in field.iter().enumerate() {
        sp.forward(f, &mut s);
        for (flat, (o, c)) in acc.iter_mut().zip(&s).enumerate() {
            let idx = sp.unflatten(flat);
            let k = if sp.is_nyquist(idx[a]) {
                0.0
            } else {
                sp.wavenumber(a, idx[a])
            };
            *o += Complex64::new(0.0, k) * c;
        }
    }
    let _ = d;
    sp.inverse(&mut acc, out);
}

fn initial_state(grid: &Grid, total: f64) -> Vec<f64> {
    let raw: Vec<f64> = (0..grid.len())
        .map(|i| {
            let x = coords(grid, i);
            1.0 + 0.3 * (x[0] + 0.5).cos() * (x[1] - 1.0).sin() + 0.2 * (2.0 * x[0]).sin()
        })
        .collect();
    let mass = grid.integrate(&raw);
    raw.iter().map(|r| r * total / mass).collect()
}

#[test]
fn the_discretised_pde_conserves_mass_without_control() {
    let mut c = controller(2, 32, 1.0);
    let grid = c.grid();
    let mut rho = initial_state(&grid, 100.0);
    let mut flux = vec![vec![0.0; grid.len()]; 2];
    let mut div = vec![0.0; grid.len()];
    for _ in 0..200 {
        c.set_density(&rho);
        c.compute();
        let v = c.interaction_field();
        for a in 0..2 {
            for ((f, r), va) in flux[a].iter_mut().zip(&rho).zip(&v[a]) {
                *f = r * va;
            }
        }
        divergence(&grid, &flux, &mut div);
        rho.iter_mut().zip(&div).for_each(|(r, d)| *r -= 0.01 * d);
    }
    let mass = grid.integrate(&rho);
    assert!((mass - 100.0).abs() < 1e-10, "mass drifted to {mass}");
}

#[test]
fn tracking_law_makes_the_error_decay_at_rate_kp() {
    for (dim, mesh) in [(1usize, 64usize), (2, 48), (3, 16)] {
        let kp = 5.0;
        let total = 100.0;
        let mut c = controller(dim, mesh, kp);
        let grid = c.grid();
        let spec = DesiredSpec {
            modes: vec![Mode {
                mean: vec![0.5; dim],
                kappa: vec![1.0; dim],
                weight: 1.0,
                trajectory: vec![],
            }],
        };
        let mut des = Desired::new(&spec, dim, total).unwrap();
        let mut rho = initial_state(&grid, total);
        let n = grid.len();
        let mut sp = Spectral::new(grid);
        let (mut flux, mut div_a, mut div_b) =
            (vec![vec![0.0; n]; dim], vec![0.0; n], vec![0.0; n]);
        let dt = 1e-3;
        let mut log_e = Vec::new();
        for step in 0..=300 {
            {
                let (rd, rdt) = c.desired_buffers();
                des.evaluate(&grid, step as f64 * dt, rd, rdt);
            }
            c.set_density(&rho);
            c.compute();
            log_e.push(c.l2_error_sq().sqrt().ln());
            // rho_t = -div(rho V) - div(rho U)
            let v = c.interaction_field();
            for a in 0..dim {
                for ((f, r), va) in flux[a].iter_mut().zip(&rho).zip(&v[a]) {
                    *f = r * va;
                }
            }
            divergence(&grid, &flux, &mut div_a);
            let u = c.velocity_field();
            for a in 0..dim {
                for ((f, r), ua) in flux[a].iter_mut().zip(&rho).zip(&u[a]) {
                    *f = r * ua;
                }
            }
            spectral_div(&mut sp, &flux, &mut div_b);
            for ((r, a), b) in rho.iter_mut().zip(&div_a).zip(&div_b) {
                *r -= dt * (a + b);
            }
        }
        let rate = -(log_e[300] - log_e[50]) / (250.0 * dt);
        assert!(
            (rate / kp - 1.0).abs() < 0.02,
            "dim {dim}: decay rate {rate} vs Kp {kp}"
        );
    }
}
