//! Transforming the d components of a vector field in parallel: one plan and scratch spectrum
//! per component, each transform whole on one thread.

use rustfft::num_complex::Complex64;

use super::fft::Spectral;
use super::grid::Grid;

/// Grids with at least this many nodes transform the d components of a vector field on
/// several threads at once (one plan and scratch per component) when rayon has more than one
/// thread: each transform then runs whole on one thread, with no synchronisation inside it.
pub const PARALLEL_AXES_MIN_NODES: usize = 1 << 16;

/// A field's component `a`, given a plan, a scratch spectrum and the output grid field.
pub type AxisJob<'a> = dyn Fn(usize, &mut Spectral, &mut [Complex64], &mut [f64]) + Sync + 'a;

/// Extra plans and scratch spectra for transforming the components of a vector field in
/// parallel (empty on one thread or below [`PARALLEL_AXES_MIN_NODES`]).
#[derive(Debug, Default)]
pub struct AxisPlans {
    extra: Vec<(Spectral, Vec<Complex64>)>,
}

impl AxisPlans {
    /// Plans for `components` components on `grid`, sized for the calling rayon pool.
    pub fn new(grid: Grid, components: usize) -> Self {
        let parallel = super::threads::available() > 1 && grid.len() >= PARALLEL_AXES_MIN_NODES;
        let extra = if parallel {
            (1..components)
                .map(|_| {
                    let sp = Spectral::new(grid);
                    let work = sp.make_spectrum();
                    (sp, work)
                })
                .collect()
        } else {
            Vec::new()
        };
        Self { extra }
    }

    /// Runs `job(a, plan, scratch, outs[a])` for every component: component 0 on `main` and
    /// `work`, the others on the extra plans, in parallel when there are enough of them
    /// (else one after the other on `main`). Every component uses its own plan and scratch,
    /// and each transform's arithmetic is the same on every thread, so the result does not
    /// depend on scheduling.
    pub fn run(
        &mut self,
        main: &mut Spectral,
        work: &mut [Complex64],
        outs: &mut [Vec<f64>],
        job: &AxisJob<'_>,
    ) {
        if self.extra.len() + 1 < outs.len() {
            for (a, o) in outs.iter_mut().enumerate() {
                job(a, main, work, o);
            }
            return;
        }
        split_run(0, main, work, &mut self.extra, outs, job);
    }
}

fn split_run(
    a: usize,
    main: &mut Spectral,
    work: &mut [Complex64],
    extra: &mut [(Spectral, Vec<Complex64>)],
    outs: &mut [Vec<f64>],
    job: &AxisJob<'_>,
) {
    let Some((first, rest)) = outs.split_first_mut() else {
        return;
    };
    match extra.split_first_mut() {
        Some((head, tail)) if !rest.is_empty() => {
            rayon::join(
                || job(a, main, work, first),
                || split_run(a + 1, &mut head.0, &mut head.1, tail, rest, job),
            );
        }
        _ => job(a, main, work, first),
    }
}
