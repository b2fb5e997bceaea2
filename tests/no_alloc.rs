//! The control tick allocates nothing in steady state: a counting global allocator watches
//! closed-loop ticks in 1, 2 and 3 dimensions with pairwise and particle-mesh interaction, on
//! one and two threads, and the station's pure tick stepper (tracking, CBF safety QP, commands,
//! rows) for four robots. Only the measuring thread's and rayon workers' allocations count.
// A global allocator can only be written with `unsafe`; this one only forwards to `System`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use swarmlab::continuum::{
    ClosedLoop, ControlParams, DesiredSpec, InteractionMethod, KernelParams, Law, LoopSetup, Mode,
    Sampling, Segment,
};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

/// While set, rayon workers' allocations count too (the tick's parallel paths run there).
static COUNT_WORKERS: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

thread_local! {
    /// Allocations are counted on the measuring thread (the test harness's own threads
    /// allocate now and then while a test runs). Const-initialised: reading it never allocates.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// Allocations the calling thread (and, inside a pool, its rayon workers) makes while
/// running `f`.
fn allocations_in<R>(f: impl FnOnce() -> R) -> (usize, R) {
    let before = ALLOCS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    COUNT_WORKERS.store(true, Ordering::Relaxed);
    let r = f();
    COUNT_WORKERS.store(false, Ordering::Relaxed);
    COUNTING.with(|c| c.set(false));
    (ALLOCS.load(Ordering::Relaxed) - before, r)
}

// SAFETY: every call is forwarded unchanged to the system allocator; we only count.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let worker =
            COUNT_WORKERS.load(Ordering::Relaxed) && rayon::current_thread_index().is_some();
        if worker || COUNTING.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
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
    bandwidth: f64,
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
        bandwidth,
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
    check_ticks_at(threads, 0.4, cases);
}

fn check_ticks_at(
    threads: usize,
    bandwidth: f64,
    cases: &[(usize, usize, usize, InteractionMethod, Law, Sampling)],
) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        for &(dim, mesh, agents, inter, law, sampling) in cases {
            let mut lp = closed_loop(dim, mesh, agents, inter, law, sampling, bandwidth);
            for _ in 0..3 {
                lp.step();
            }
            let (n, ()) = allocations_in(|| {
                for _ in 0..10 {
                    lp.step();
                }
            });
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
    // a bandwidth whose band (|k| <= 9) is narrower than the 24^3 grid: the pruned d = 3
    // transforms
    check_ticks_at(
        1,
        1.0,
        &[
            (3, 24, 64, Mesh, Law::Tracking, Cubic),
            (3, 24, 64, Mesh, Law::Tracking, Linear),
        ],
    );
    held_target_ticks_do_not_allocate();
    stepper_ticks_do_not_allocate();
}

/// A target that holds still: the controller reuses its flux and solves the rest on pruned
/// transforms; a large swarm kept in cell order re-sorts (every 8 ticks) and its positions are
/// read back in agent-id order every tick.
fn held_target_ticks_do_not_allocate() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        for (dim, mesh, agents, inter) in [
            (2, 64, 100, InteractionMethod::Pairwise),
            (2, 64, 40_000, InteractionMethod::Mesh),
        ] {
            let mut lp = ClosedLoop::new(LoopSetup {
                dim,
                mesh,
                bandwidth: 0.4,
                kernel: KernelParams::default(),
                control: ControlParams::default(),
                dt: 0.01,
                interaction: inter,
                desired: DesiredSpec {
                    modes: vec![Mode {
                        mean: vec![0.5; dim],
                        kappa: vec![1.5; dim],
                        weight: 1.0,
                        trajectory: vec![],
                    }],
                },
                positions: swarmlab::continuum::swarm::lattice(agents, dim),
            })
            .expect("valid setup");
            for _ in 0..3 {
                lp.step();
                let _ = lp.positions().len();
            }
            let (n, ()) = allocations_in(|| {
                for _ in 0..10 {
                    lp.step();
                    let _ = lp.positions().len();
                }
            });
            assert_eq!(
                n, 0,
                "held target, {agents} agents: {n} allocations in 10 ticks"
            );
        }
    });
}

fn stepper_ticks_do_not_allocate() {
    use swarmlab::robotics::{Pose, RobotController};
    use swarmlab::station::trial::stepper::{RobotIn, RobotOut, Stepper};
    use swarmlab::units::ArenaMap;
    let cfg = swarmlab::config::Config::from_layers(None, &[]).unwrap();
    let arena = ArenaMap::new(&cfg.arena);
    let rc = swarmlab::config::robot_control::controller_config(&cfg).unwrap();
    let ctl = RobotController::new(rc, 4).unwrap();
    let shape = swarmlab::config::robot_control::reference_shape(&cfg);
    let mut stepper = Stepper::new(ctl, shape);
    let starts = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)];
    let robots: Vec<RobotIn> = starts
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| RobotIn {
            id: i as u16 + 1,
            ref_index: 10 + i,
            pose: Pose::new(x, y, 0.3 * i as f64),
            active: true,
            // its reference moved 1 mm along x since the previous tick
            previous_reference_m: Some([x + 0.049, y + 0.02]),
        })
        .collect();
    // 10 virtual agents, then one reference per robot a little ahead of it
    let mut positions = vec![0.1; 20];
    for &(x, y) in &starts {
        positions.extend_from_slice(&arena.to_core([x + 0.05, y + 0.02]));
    }
    let mut drives = 0;
    for seq in 0..3 {
        stepper.step(&arena, seq, &robots, &positions);
    }
    // the robot controller alone, for comparison
    let rc = swarmlab::config::robot_control::controller_config(&cfg).unwrap();
    let mut alone = RobotController::new(rc, 4).unwrap();
    let poses: Vec<Pose> = robots.iter().map(|r| r.pose).collect();
    let mut refs: Vec<swarmlab::robotics::RobotReference> = robots
        .iter()
        .map(|r| swarmlab::robotics::RobotReference {
            position: nalgebra::Vector2::new(r.pose.x + 0.05, r.pose.y + 0.02),
            velocity: nalgebra::Vector2::new(0.02, 0.0),
        })
        .collect();
    let active = [true; 4];
    for _ in 0..3 {
        alone.step(&poses, &mut refs, &active).unwrap();
    }
    let (n_ctl, ()) = allocations_in(|| {
        for _ in 0..10 {
            alone.step(&poses, &mut refs, &active).unwrap();
        }
    });
    let (n, ()) = allocations_in(|| {
        for seq in 3..13 {
            let out = stepper.step(&arena, seq, &robots, &positions);
            drives += out
                .robots
                .iter()
                .filter(|r| matches!(r, RobotOut::Drive(d) if d.v_m_s != 0.0))
                .count();
        }
    });
    assert_eq!(drives, 40, "every robot driven (moving) every tick");
    // Robots far apart and inside the arena: the nominal commands meet every constraint, so
    // the safety QP answers with them without iterating and nothing allocates. (Ticks whose
    // QP iterates are covered by tests/no_alloc_qp.rs.)
    assert_eq!(
        n_ctl, 0,
        "the robot controller alone: {n_ctl} allocations in 10 ticks"
    );
    assert_eq!(n, 0, "stepper: {n} allocations in 10 ticks");
}
