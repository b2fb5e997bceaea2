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

fn loop_at(dim: usize, mesh: usize, positions: Vec<f64>) -> ClosedLoop {
    ClosedLoop::new(LoopSetup {
        dim,
        mesh,
        bandwidth: 0.4,
        kernel: KernelParams::default(),
        control: ControlParams {
            speed_limit: Some(3.0),
            ..ControlParams::default()
        },
        dt: 0.01,
        interaction: InteractionMethod::Mesh,
        desired: DesiredSpec {
            modes: vec![Mode {
                mean: vec![0.5; dim],
                kappa: vec![1.5; dim],
                weight: 1.0,
                trajectory: vec![],
            }],
        },
        positions,
    })
    .expect("valid setup")
}

#[test]
fn sorted_and_unsorted_agents_give_the_same_tick() {
    use rand::{Rng, SeedableRng};
    let pi = std::f64::consts::PI;
    for (dim, mesh, n) in [(2, 64, 6000), (3, 16, 3000), (1, 128, 2500)] {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let start: Vec<f64> = (0..n * dim).map(|_| rng.gen_range(-pi..pi)).collect();
        let mut sorted = loop_at(dim, mesh, start);
        sorted.set_cell_order(Some(3));
        // every tick (sorting on ticks 0, 3, 6, 9, nearly sorted between) against one tick
        // of an unsorted swarm started from the same positions: they differ only by the
        // deposit's summation order
        for tick in 0..10 {
            let mut plain = loop_at(dim, mesh, sorted.positions().to_vec());
            plain.set_cell_order(None);
            let a = sorted.step().metrics;
            let b = plain.step().metrics;
            let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-300);
            assert!(
                rel(a.l2_error_sq, b.l2_error_sq) < 1e-12,
                "dim {dim} tick {tick}"
            );
            assert!(
                rel(a.kl, b.kl) < 1e-12,
                "dim {dim} tick {tick}: {} vs {}",
                a.kl,
                b.kl
            );
            let worst = sorted
                .positions()
                .iter()
                .zip(plain.positions())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-13,
                "dim {dim} tick {tick}: positions differ by {worst:e}"
            );
            let ids = sorted.agent_ids().unwrap().to_vec();
            assert!(plain.agent_ids().is_none());
            for (slot, id) in ids.iter().enumerate() {
                for a in 0..dim {
                    let u = sorted.control()[slot * dim + a];
                    let v = plain.control()[*id as usize * dim + a];
                    assert!(
                        (u - v).abs() < 1e-11 * v.abs().max(1.0),
                        "dim {dim} agent {id}"
                    );
                }
            }
        }
        // switching the order off puts storage back in id order
        let before = sorted.positions().to_vec();
        sorted.set_cell_order(None);
        assert_eq!(sorted.positions(), &before[..]);
        assert!(sorted.agent_ids().is_none());
    }
}

#[test]
fn pruned_transforms_give_the_unpruned_field() {
    use rand::{Rng, SeedableRng};
    // the estimate's spectrum is zero outside its band, so the controller transforms only the
    // band; a density set from outside is transformed in full: both must give the same field.
    // At d = 3 the bandwidth 1.0 keeps |k| <= 9 of the 12 a 24^3 grid resolves. At d = 2 a
    // held target's flux is solved in the product's band (34 of 48 for the band 23 at sigma =
    // 0.4 on M = 96, 68 of 100 for the band 47 at the station's sigma = 0.2 on M = 200).
    let cases = [(2, 96, 0.4), (2, 200, 0.2), (2, 200, 0.4), (3, 24, 1.0)];
    for ((dim, mesh, sigma), sampling) in cases
        .into_iter()
        .flat_map(|c| [(c, Sampling::Linear), (c, Sampling::Cubic)])
    {
        let grid = Grid::new(dim, mesh);
        let band = density::DensityEstimator::new(&Spectral::new(grid), sigma).band();
        assert!(band < mesh / 2, "d = {dim}: band {band} prunes nothing");
        let kernel = Kernel::new(KernelParams::default(), dim);
        let params = ControlParams {
            sampling,
            ..ControlParams::default()
        };
        let mut pruned = Controller::new(grid, &kernel, sigma, params, 300.0);
        let mut full = Controller::new(grid, &kernel, sigma, params, 300.0);
        // M = 200 at sigma = 0.4 computes div(rho V) on a 96-node grid
        let coarse = (mesh, sigma) == (200, 0.4);
        assert_eq!(
            pruned.product_mesh(),
            coarse.then_some(96),
            "{mesh}, {sigma}"
        );
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let pos: Vec<f64> = (0..600).map(|_| rng.gen_range(-1.5..2.0)).collect();
        pruned.estimate(&pos);
        let rho = pruned.rho().to_vec();
        full.set_density(&rho);
        let target: Vec<f64> = (0..grid.len())
            .map(|i| 300.0 / grid.volume() * (1.0 + 0.5 * coords(&grid, i)[0].cos()))
            .collect();
        for c in [&mut pruned, &mut full] {
            c.desired_buffers().0.copy_from_slice(&target);
            c.compute();
        }
        let compare = |a: &[Vec<f64>], b: &[Vec<f64>], what: &str| {
            for (x, y) in a.iter().zip(b) {
                let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let worst = x
                    .iter()
                    .zip(y)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0, f64::max);
                assert!(
                    worst < 1e-14 * scale,
                    "d = {dim} {sampling:?} {what}: {worst:e} of {scale:e}"
                );
            }
        };
        compare(pruned.interaction_field(), full.interaction_field(), "V");
        compare(&pruned.flux(), &full.flux(), "w");
        let mut up = vec![0.0; pos.len()];
        let mut uf = vec![0.0; pos.len()];
        pruned.sample(&pos, &mut up);
        full.sample(&pos, &mut uf);
        compare(&[up.clone()], &[uf.clone()], "u");
        // a held target: its flux is solved once (first call) and reused (second), the
        // rest of q is solved in the product's band
        for round in 0..2 {
            pruned.desired_unchanged();
            pruned.compute();
            compare(
                &pruned.flux(),
                &full.flux(),
                &format!("w, held target {round}"),
            );
            pruned.sample(&pos, &mut up);
            compare(&[up.clone()], &[uf.clone()], "u, held target");
        }
        // a new gain invalidates the held target's flux
        let mut p2 = params;
        p2.kp = 7.0;
        pruned.set_params(p2);
        full.set_params(p2);
        pruned.desired_unchanged();
        pruned.compute();
        full.compute();
        compare(&pruned.flux(), &full.flux(), "w, new gain");
    }
}

#[test]
fn node_velocity_sampling_matches_sampling_w_over_rho() {
    use super::sampling::sample_linear;
    use rand::{Rng, SeedableRng};
    // a swarm large enough (2^d N > M^d) samples U from node values computed once
    for dim in 1..=3 {
        let mesh = if dim == 3 { 12 } else { 32 };
        let grid = Grid::new(dim, mesh);
        let kernel = Kernel::new(KernelParams::default(), dim);
        let total = grid.len() as f64;
        let params = ControlParams {
            sampling: Sampling::Linear,
            ..ControlParams::default()
        };
        let mut c = Controller::new(grid, &kernel, 0.4, params, total);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let pos: Vec<f64> = (0..dim * 500).map(|_| rng.gen_range(-1.0..2.5)).collect();
        c.estimate(&pos);
        c.compute();
        let mut got = vec![0.0; pos.len()];
        c.sample(&pos, &mut got);
        for (p, g) in pos.chunks(dim).zip(got.chunks(dim)) {
            let mut want = [0.0; 3];
            sample_linear(&grid, &c.w[..], &c.rho, c.floor(), p, &mut want[..dim]);
            for a in 0..dim {
                assert!(
                    (g[a] - want[a]).abs() < 1e-12 * want[a].abs().max(1.0),
                    "dim {dim}: {} vs {}",
                    g[a],
                    want[a]
                );
            }
        }
    }
}

#[test]
fn one_pass_metrics_follow_the_target() {
    let (dim, total) = (2, 100.0);
    let mut c = controller(dim, 32, 5.0);
    let grid = c.grid();
    c.set_density(&initial_state(&grid, total));
    // the target moves at step 2; steps 1 and 3 declare it unchanged (its entropy is reused)
    for (step, mean) in [(0, 0.5), (1, 0.5), (2, -1.0), (3, -1.0)] {
        let spec = DesiredSpec {
            modes: vec![Mode {
                mean: vec![mean; dim],
                kappa: vec![1.0; dim],
                weight: 1.0,
                trajectory: vec![],
            }],
        };
        let mut des = Desired::new(&spec, dim, total).unwrap();
        {
            let (rd, rdt) = c.desired_buffers();
            des.evaluate(&grid, 0.0, rd, rdt);
        }
        if step % 2 == 1 {
            c.desired_unchanged();
        }
        c.compute();
        let (l2, kl) = c.l2_and_kl();
        let (l2_ref, kl_ref) = (c.l2_error_sq(), c.kl());
        assert!(
            (l2 - l2_ref).abs() <= 1e-12 * l2_ref,
            "step {step}: {l2} vs {l2_ref}"
        );
        assert!(
            (kl - kl_ref).abs() <= 1e-12 * kl_ref.abs().max(1e-6),
            "step {step}: {kl} vs {kl_ref}"
        );
        assert!(kl_ref > 1e-3, "a real divergence: {kl_ref}");
    }
}
