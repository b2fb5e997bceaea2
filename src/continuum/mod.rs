//! Pure continuification numerics: grids, FFT plans, kernels, densities, control laws, metrics.
