//! Criterion benchmarks of the control tick, its transforms and the robots' safety QP.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector2;
use swarmlab::continuum::fft::Spectral;
use swarmlab::continuum::{
    ClosedLoop, ControlParams, DesiredSpec, Grid, InteractionMethod, KernelParams, LoopSetup, Mode,
    Sampling,
};
use swarmlab::robotics::{SafetyConfig, SafetyFilter};

fn setup(dim: usize, mesh: usize, agents: usize, interaction: InteractionMethod) -> ClosedLoop {
    let positions = swarmlab::continuum::swarm::lattice(agents, dim);
    let setup = LoopSetup {
        dim,
        mesh,
        bandwidth: 0.3,
        kernel: KernelParams::default(),
        // linear, what these benchmarks have always timed (`auto` takes cubic at d = 3, M = 64)
        control: ControlParams {
            sampling: Sampling::Linear,
            ..ControlParams::default()
        },
        dt: 0.01,
        interaction,
        desired: DesiredSpec {
            modes: vec![Mode {
                mean: vec![0.0; dim],
                kappa: vec![1.5; dim],
                weight: 1.0,
                trajectory: vec![],
            }],
        },
        positions,
    };
    ClosedLoop::new(setup).expect("valid setup")
}

fn bench(c: &mut Criterion) {
    let g = Grid::new(2, 200);
    let mut sp = Spectral::new(g);
    let f: Vec<f64> = (0..g.len()).map(|i| (i as f64 * 0.37).sin()).collect();
    let mut s = sp.make_spectrum();
    c.bench_function("fft2d_r2c_200", |b| b.iter(|| sp.forward(&f, &mut s)));

    let mut lp = setup(2, 200, 100, InteractionMethod::Auto);
    c.bench_function("tick_d2_m200_n100", |b| b.iter(|| lp.step()));
    let mut lp = setup(2, 200, 100, InteractionMethod::None);
    c.bench_function("control_only_d2_m200_n100", |b| b.iter(|| lp.step()));
    let mut group = c.benchmark_group("large");
    group.sample_size(10);
    let mut lp = setup(3, 64, 10_000, InteractionMethod::Mesh);
    group.bench_function("tick_d3_m64_n10000_mesh", |b| b.iter(|| lp.step()));
    group.finish();

    // The CBF safety QP of the station's tick: 4 robots clustered so that 6 pair rows are active.
    let mut f = SafetyFilter::new(&SafetyConfig::default(), 0.05, 4).expect("valid filter");
    let p = [
        Vector2::new(0.9, 0.9),
        Vector2::new(1.18, 0.9),
        Vector2::new(1.18, 1.18),
        Vector2::new(0.9, 1.18),
    ];
    let nom: Vec<Vector2<f64>> = p.iter().map(|q| Vector2::new(1.04, 1.04) - q).collect();
    c.bench_function("cbf_qp_4_robots_clustered", |b| {
        b.iter(|| f.filter(&p, &nom, &[true; 4]).map(|r| r.iterations).ok())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
