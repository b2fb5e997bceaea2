//! The control tick allocates nothing in steady state: a counting global allocator watches
//! closed-loop ticks in 1, 2 and 3 dimensions with pairwise and particle-mesh interaction.
// A global allocator can only be written with `unsafe`; this one only forwards to `System`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use swarmlab::continuum::{
    ClosedLoop, ControlParams, DesiredSpec, InteractionMethod, KernelParams, Law, LoopSetup, Mode,
    Segment,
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

#[test]
fn steady_state_ticks_do_not_allocate() {
    // one thread: no rayon job allocations, and grids stay below the parallel threshold
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        for (dim, mesh, agents, inter, law) in [
            (1, 64, 50, InteractionMethod::Pairwise, Law::Tracking),
            (2, 64, 100, InteractionMethod::Pairwise, Law::Tracking),
            (2, 64, 100, InteractionMethod::Mesh, Law::Paper),
            (3, 16, 64, InteractionMethod::Mesh, Law::Tracking),
        ] {
            let mut lp = closed_loop(dim, mesh, agents, inter, law);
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
                "dim {dim} {inter:?} {law:?}: {n} allocations in 10 ticks"
            );
        }
    });
}
