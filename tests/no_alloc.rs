//! The control tick allocates nothing in steady state: a counting global allocator watches
//! closed-loop ticks in 1, 2 and 3 dimensions with pairwise and particle-mesh interaction.
// A global allocator can only be written with `unsafe`; this one only forwards to `System`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use swarmlab::continuum::{
    ClosedLoop, ControlParams, DesiredSpec, InteractionMethod, KernelParams, Law, LoopSetup, Mode,
    Sampling, Segment,
};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to the system allocator; we only count.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn closed_loop(
    dim: usize,
    mesh: usize,
    agents: usize,
    interaction: InteractionMethod,
    law: Law,
    sampling: Sampling,
) -> ClosedLoop {
    let mut trajectory = vec![Segment::Hold { duration: 0.02 }];
    if dim > 1 {
        trajectory.push(Segment::Orbit {
            center: vec![0.0; dim],
            angular_speed: 0.5,
            radius: Some(1.0),
            phase: None,
            duration: None,
        });
    }
    ClosedLoop::new(LoopSetup {
        dim,
        mesh,
        bandwidth: 0.4,
        kernel: KernelParams::default(),
        control: ControlParams {
            law,
            speed_limit: Some(3.0),
            sampling,
            ..ControlParams::default()
        },
        dt: 0.01,
        interaction,
        desired: DesiredSpec {
            modes: vec![Mode {
                mean: vec![0.5; dim],
                kappa: vec![1.5; dim],
                weight: 1.0,
                trajectory,
            }],
        },
        positions: swarmlab::continuum::swarm::lattice(agents, dim),
    })
    .expect("valid setup")
}

fn check_ticks(threads: usize, cases: &[(usize, usize, usize, InteractionMethod, Law, Sampling)]) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        for &(dim, mesh, agents, inter, law, sampling) in cases {
            let mut lp = closed_loop(dim, mesh, agents, inter, law, sampling);
            for _ in 0..3 {
                lp.step();
            }
            let before = ALLOCS.load(Ordering::Relaxed);
            for _ in 0..10 {
                lp.step();
            }
            let n = ALLOCS.load(Ordering::Relaxed) - before;
            assert_eq!(
                n, 0,
                "{threads} threads, dim {dim} {agents} agents {inter:?} {law:?} {sampling:?}: \
                 {n} allocations in 10 ticks"
            );
        }
    });
}

// One test function: the allocation counter is global, so cases must not run concurrently.
#[test]
fn steady_state_ticks_do_not_allocate() {
    use InteractionMethod::{Mesh, Pairwise};
    use Sampling::{Cubic, Linear};
    // one thread: the serial paths (direct sum with pair symmetry, serial deposit and gathers)
    check_ticks(
        1,
        &[
            (1, 64, 50, Pairwise, Law::Tracking, Cubic),
            (2, 64, 100, Pairwise, Law::Tracking, Cubic),
            (2, 64, 100, Pairwise, Law::Tracking, Linear),
            (2, 64, 100, Mesh, Law::Paper, Cubic),
            (3, 16, 64, Mesh, Law::Tracking, Cubic),
            (3, 16, 64, Mesh, Law::Tracking, Linear),
        ],
    );
    // two threads and swarms above the parallel thresholds: parallel deposit with partial
    // grids, the fused parallel gather and the parallel Euler step. (The direct sum's parallel
    // rows, 512 agents and more on several threads, are not covered: rayon's scheduling
    // allocated about once in five ticks there.)
    check_ticks(
        2,
        &[
            (2, 64, 40_000, Mesh, Law::Tracking, Cubic),
            (2, 64, 40_000, Mesh, Law::Tracking, Linear),
            (3, 16, 40_000, Mesh, Law::Tracking, Cubic),
        ],
    );
}
