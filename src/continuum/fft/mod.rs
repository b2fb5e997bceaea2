//! FFT plans and scratch for d-dimensional real fields: real-to-complex along the last axis,
//! complex along the others, planned once, allocation-free per transform.
//!
//! Band-limited transforms ([`Spectral::forward_band`], [`Spectral::inverse_band`]) skip the
//! work that only transforms zeros: at d = 2 the column pass runs on the band's columns, at
//! d = 3 the complex passes run on the lines whose other spectral indices lie in the band
//! (the d = 3 passes live in `three`); at d = 1 only the outside modes are zeroed.

use std::sync::Arc;

use rayon::prelude::*;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::{num_complex::Complex64, Fft, FftPlanner};

use super::grid::Grid;

mod three;

/// Real fields below this many nodes are transformed on one thread. Measured on the 2-core
/// development machine, splitting transforms of up to 64^3 nodes across rayon threads made
/// the tick slower (the transposes between axes dominate), so only very large grids split.
const PARALLEL_MIN_NODES: usize = 1 << 22;

/// Pairs of real rows a d = 2 row pass packs, transforms and unpacks at a time: 8 pairs of
/// 200-point rows are 25 KB of complex lines, which stay in the first-level cache between the
/// three steps instead of streaming the whole grid through memory three times.
const ROW_BLOCK: usize = 8;

/// Planned forward and inverse transforms of real M^d fields.
///
/// For d = 1 and 3 the spectrum has shape `[M; d-1] x (M/2 + 1)` in row-major order. For d = 2
/// it is stored transposed, `(M/2 + 1) x M` (the half axis slowest), so that the column pass
/// runs on contiguous lines with no transpose back; use [`Self::unflatten`] to read indices.
/// Forward transforms are unnormalised; inverse transforms divide by M^d, so
/// `inverse(forward(f)) == f`.
pub struct Spectral {
    grid: Grid,
    half: usize,
    r2c: Arc<dyn RealToComplex<f64>>,
    c2r: Arc<dyn ComplexToReal<f64>>,
    fwd: Arc<dyn Fft<f64>>,
    inv: Arc<dyn Fft<f64>>,
    real_work: Vec<f64>,
    lines: Vec<Complex64>,
    /// The row pairs a d = 2 row pass transforms (scratch of [`Self::list_pairs`]).
    pair_list: Vec<usize>,
    /// One row's half spectrum (d = 2 with odd M: the unpaired last row).
    row_spec: Vec<Complex64>,
    scratch: Vec<Vec<Complex64>>,
    /// Grids of this many nodes and more split transforms across threads
    /// ([`PARALLEL_MIN_NODES`]; tests lower it to reach the threaded path on small grids).
    parallel_min: usize,
}

impl std::fmt::Debug for Spectral {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spectral")
            .field("grid", &self.grid)
            .finish()
    }
}

impl Spectral {
    pub fn new(grid: Grid) -> Self {
        let m = grid.mesh();
        let mut rp = RealFftPlanner::<f64>::new();
        let r2c = rp.plan_fft_forward(m);
        let c2r = rp.plan_fft_inverse(m);
        let mut cp = FftPlanner::<f64>::new();
        let fwd = cp.plan_fft_forward(m);
        let inv = cp.plan_fft_inverse(m);
        let half = m / 2 + 1;
        let spectral_len = grid.len() / m * half;
        let threads = crate::continuum::threads::available().max(1);
        let per = r2c
            .get_scratch_len()
            .max(c2r.get_scratch_len())
            .max(fwd.get_inplace_scratch_len())
            .max(inv.get_inplace_scratch_len());
        Self {
            grid,
            half,
            r2c,
            c2r,
            fwd,
            inv,
            real_work: vec![0.0; grid.len()],
            lines: vec![Complex64::default(); if grid.dim() > 1 { spectral_len } else { 0 }],
            pair_list: Vec::with_capacity(m / 2),
            row_spec: vec![Complex64::default(); half],
            scratch: vec![vec![Complex64::default(); per]; threads],
            parallel_min: PARALLEL_MIN_NODES,
        }
    }

    pub fn grid(&self) -> Grid {
        self.grid
    }

    /// Length of the last spectral axis, M/2 + 1.
    pub fn half(&self) -> usize {
        self.half
    }

    /// Number of spectral coefficients.
    pub fn spectral_len(&self) -> usize {
        self.grid.len() / self.grid.mesh() * self.half
    }

    pub fn make_spectrum(&self) -> Vec<Complex64> {
        vec![Complex64::default(); self.spectral_len()]
    }

    /// Integer wavenumber of index `i` along axis `axis` of the spectrum.
    #[inline]
    pub fn wavenumber(&self, axis: usize, i: usize) -> f64 {
        let m = self.grid.mesh();
        if axis + 1 == self.grid.dim() || 2 * i <= m {
            i as f64
        } else {
            i as f64 - m as f64
        }
    }

    /// Whether index `i` is the Nyquist frequency along an axis (even M only); first
    /// derivatives are zeroed there so that real fields stay real.
    #[inline]
    pub fn is_nyquist(&self, i: usize) -> bool {
        let m = self.grid.mesh();
        m.is_multiple_of(2) && i == m / 2
    }

    /// Per-axis indices of a flat spectral index.
    #[inline]
    pub fn unflatten(&self, mut flat: usize) -> [usize; 3] {
        let d = self.grid.dim();
        let mut idx = [0usize; 3];
        if d == 2 {
            let m = self.grid.mesh();
            return [flat % m, flat / m, 0];
        }
        idx[d - 1] = flat % self.half;
        flat /= self.half;
        for a in (0..d - 1).rev() {
            idx[a] = flat % self.grid.mesh();
            flat /= self.grid.mesh();
        }
        idx
    }

    /// Forward transform of a real field into `out`.
    pub fn forward(&mut self, input: &[f64], out: &mut [Complex64]) {
        self.forward_band(input, out, usize::MAX);
    }

    /// Number of half-axis columns a transform limited to per-axis |k| <= `band` touches
    /// (d = 2; all of them when the band reaches the half axis' end).
    fn band_columns(&self, band: usize) -> usize {
        band.saturating_add(1).min(self.half)
    }

    /// How many leading spectral coefficients [`Self::inverse_band`] reads for `band` (the
    /// rest of the spectrum may hold anything). At d = 2 (half axis slowest) the band's
    /// columns are a prefix; at d = 1 and 3 the band is no prefix, so this is the whole
    /// spectrum, though the inverse still reads only the modes inside the band.
    pub fn band_len(&self, band: usize) -> usize {
        if self.grid.dim() == 2 {
            self.band_columns(band) * self.grid.mesh()
        } else {
            self.spectral_len()
        }
    }

    /// Forward transform keeping only the modes with |k_a| <= `band` on every axis: the
    /// coefficients outside are written as zero. The real rows are always transformed in
    /// full. At d = 2 the column pass then runs on `band + 1` of the M/2 + 1 columns; at
    /// d = 3 the axis-1 pass runs on the lines with half index <= `band` and the axis-0 pass
    /// on those that also have |k_1| <= `band` (one thread; grids of
    /// 2^22 nodes and more transform every line); at d = 1 the outside modes
    /// are just zeroed. The coefficients computed are the same operations on the same values
    /// as in [`Self::forward`], so they agree bit for bit.
    pub fn forward_band(&mut self, input: &[f64], out: &mut [Complex64], band: usize) {
        if self.grid.dim() == 2 {
            self.forward_2d(input, out, self.band_columns(band), None);
            return;
        }
        self.forward_rows(input, out, band);
    }

    /// [`Self::forward_band`] of a field whose rows (index along axis 0) outside `rows` are
    /// zero: the rows are transformed in pairs (2p, 2p + 1), and a pair with neither row in
    /// `rows` is not read and not transformed (zeros into zeros). The result equals
    /// [`Self::forward_band`] of the field bit for bit up to the sign of zeros. d = 2 only
    /// (other dimensions transform every row).
    pub fn forward_band_rows(
        &mut self,
        input: &[f64],
        out: &mut [Complex64],
        band: usize,
        rows: &[bool],
    ) {
        if self.grid.dim() == 2 && rows.len() == self.grid.mesh() {
            self.forward_2d(input, out, self.band_columns(band), Some(rows));
            return;
        }
        self.forward_band(input, out, band);
    }

    /// Forward transform (d = 1 and 3) limited to per-axis |k| <= `band`.
    fn forward_rows(&mut self, input: &[f64], out: &mut [Complex64], band: usize) {
        let m = self.grid.mesh();
        let half = self.half;
        if !self.paired() || self.groups() > 1 {
            self.real_work.copy_from_slice(input);
        }
        let r2c = &self.r2c;
        let groups = self.groups();
        let rows_per = (self.grid.len() / m).div_ceil(groups);
        let run = |rows: &mut [f64], specs: &mut [Complex64], scratch: &mut [Complex64]| {
            for (row, spec) in rows.chunks_mut(m).zip(specs.chunks_mut(half)) {
                // Lengths are fixed by construction, so this cannot fail.
                let _ = r2c.process_with_scratch(row, spec, scratch);
            }
        };
        if groups == 1 && self.paired() {
            self.forward_rows_paired(input, out);
        } else if groups == 1 {
            run(&mut self.real_work, out, &mut self.scratch[0]);
        } else {
            self.real_work
                .par_chunks_mut(rows_per * m)
                .zip(out.par_chunks_mut(rows_per * half))
                .zip(self.scratch.par_iter_mut())
                .with_max_len(1)
                .for_each(|((rows, specs), scratch)| run(rows, specs, scratch));
        }
        if self.grid.dim() == 3 {
            self.forward_axes_3d(out, band);
        } else if band < m / 2 {
            out[band + 1..].fill(Complex64::default());
        }
    }

    /// Inverse transform of a spectrum into a real field; `spec` is used as scratch.
    pub fn inverse(&mut self, spec: &mut [Complex64], out: &mut [f64]) {
        self.inverse_band(spec, out, usize::MAX);
    }

    /// Inverse transform of a spectrum whose modes outside per-axis |k_a| <= `band` are taken
    /// as zero: they are not read, and may hold anything. The real rows are always transformed in full. At d = 2
    /// the column pass runs on `band + 1` of the M/2 + 1 columns (the others would transform
    /// zeros into zeros); at d = 3 the axis-0 pass runs on the lines with |k_1| <= `band`
    /// and half index <= `band`, the axis-1 pass on those with half index <= `band` (one
    /// thread; grids of 2^22 nodes and more zero the outside and transform
    /// every line); at d = 1 the outside modes are zeroed. The result equals
    /// [`Self::inverse`] of the same spectrum with zeros outside the band bit for bit, up to
    /// the sign of zeros.
    pub fn inverse_band(&mut self, spec: &mut [Complex64], out: &mut [f64], band: usize) {
        if self.grid.dim() == 2 {
            self.inverse_2d(spec, out, self.band_columns(band), None);
            return;
        }
        let m = self.grid.mesh();
        let half = self.half;
        if self.grid.dim() == 3 {
            self.inverse_axes_3d(spec, band);
        } else if band < m / 2 {
            spec[band + 1..].fill(Complex64::default());
        }
        let nyq = m.is_multiple_of(2);
        let c2r = &self.c2r;
        let norm = 1.0 / self.grid.len() as f64;
        let groups = self.groups();
        let rows_per = (self.grid.len() / m).div_ceil(groups);
        let run = |specs: &mut [Complex64], rows: &mut [f64], scratch: &mut [Complex64]| {
            for (s, row) in specs.chunks_mut(half).zip(rows.chunks_mut(m)) {
                s[0].im = 0.0;
                if nyq {
                    s[half - 1].im = 0.0;
                }
                let _ = c2r.process_with_scratch(s, row, scratch);
                row.iter_mut().for_each(|v| *v *= norm);
            }
        };
        if groups == 1 && self.paired() {
            self.inverse_rows_paired(spec, out);
        } else if groups == 1 {
            run(spec, out, &mut self.scratch[0]);
        } else {
            spec.par_chunks_mut(rows_per * half)
                .zip(out.par_chunks_mut(rows_per * m))
                .zip(self.scratch.par_iter_mut())
                .with_max_len(1)
                .for_each(|((specs, rows), scratch)| run(specs, rows, scratch));
        }
    }

    /// [`Self::inverse_band`] written only on the rows (index along axis 0) in `rows` and
    /// their partners (rows are transformed in pairs 2p, 2p + 1): the others keep what `out`
    /// held, and their row transforms are skipped. The rows written equal
    /// [`Self::inverse_band`]'s bit for bit. d = 2 only (other dimensions write every row).
    pub fn inverse_band_rows(
        &mut self,
        spec: &mut [Complex64],
        out: &mut [f64],
        band: usize,
        rows: &[bool],
    ) {
        if self.grid.dim() == 2 && rows.len() == self.grid.mesh() {
            self.inverse_2d(spec, out, self.band_columns(band), Some(rows));
            return;
        }
        self.inverse_band(spec, out, band);
    }

    /// Fills `pair_list` with the row pairs (2p, 2p + 1) that hold a row of `rows` (every pair
    /// without a set).
    fn list_pairs(&mut self, rows: Option<&[bool]>) {
        let pairs = self.grid.mesh() / 2;
        self.pair_list.clear();
        match rows {
            None => self.pair_list.extend(0..pairs),
            Some(r) => self
                .pair_list
                .extend((0..pairs).filter(|&p| r[2 * p] || r[2 * p + 1])),
        }
    }

    /// Whether the real rows are transformed two at a time as one complex FFT (z = a + i b):
    /// an M-point complex FFT costs less than two M-point real FFTs here (measured: 100
    /// complex 200-point FFTs plus the split take about 2/3 of 200 real ones).
    fn paired(&self) -> bool {
        self.grid.dim() > 1 && (self.grid.len() / self.grid.mesh()).is_multiple_of(2)
    }

    /// Forward real FFT of every row, two rows per complex transform: with z = a + i b,
    /// A_k = (Z_k + conj Z_{-k}) / 2 and B_k = (Z_k - conj Z_{-k}) / 2i.
    fn forward_rows_paired(&mut self, input: &[f64], out: &mut [Complex64]) {
        let (m, half) = (self.grid.mesh(), self.half);
        let n = input.len() / (2 * m) * m;
        let z = &mut self.lines[..n];
        for (zr, rows) in z.chunks_exact_mut(m).zip(input.chunks_exact(2 * m)) {
            let (a, b) = rows.split_at(m);
            for ((c, x), y) in zr.iter_mut().zip(a).zip(b) {
                *c = Complex64::new(*x, *y);
            }
        }
        self.fwd.process_with_scratch(z, &mut self.scratch[0]);
        for (zr, specs) in z.chunks_exact(m).zip(out.chunks_exact_mut(2 * half)) {
            let (sa, sb) = specs.split_at_mut(half);
            for k in 0..half {
                let p = zr[k];
                let q = zr[(m - k) % m].conj();
                sa[k] = (p + q) * 0.5;
                let d = (p - q) * 0.5;
                sb[k] = Complex64::new(d.im, -d.re);
            }
        }
    }

    /// Inverse of [`Self::forward_rows_paired`]: Z_k = A_k + i B_k over the full row (the
    /// negative frequencies from Hermitian symmetry), one complex inverse FFT, a = Re z,
    /// b = Im z. DC and Nyquist imaginary parts are dropped, as a real inverse does.
    fn inverse_rows_paired(&mut self, spec: &mut [Complex64], out: &mut [f64]) {
        let (m, half) = (self.grid.mesh(), self.half);
        let nyq = m % 2 == 0;
        let n = out.len() / (2 * m) * m;
        let z = &mut self.lines[..n];
        for (zr, specs) in z.chunks_exact_mut(m).zip(spec.chunks_exact_mut(2 * half)) {
            let (sa, sb) = specs.split_at_mut(half);
            for s in [&mut *sa, &mut *sb] {
                s[0].im = 0.0;
                if nyq {
                    s[half - 1].im = 0.0;
                }
            }
            for k in 0..half {
                zr[k] = Complex64::new(sa[k].re - sb[k].im, sa[k].im + sb[k].re);
            }
            for k in half..m {
                let (a, b) = (sa[m - k], sb[m - k]);
                // conj(a) + i conj(b)
                zr[k] = Complex64::new(a.re + b.im, b.re - a.im);
            }
        }
        self.inv.process_with_scratch(z, &mut self.scratch[0]);
        let norm = 1.0 / self.grid.len() as f64;
        for (zr, rows) in z.chunks_exact(m).zip(out.chunks_exact_mut(2 * m)) {
            let (a, b) = rows.split_at_mut(m);
            for ((c, x), y) in zr.iter().zip(a).zip(b) {
                *x = c.re * norm;
                *y = c.im * norm;
            }
        }
    }

    /// d = 2 forward: rows two at a time as complex FFTs, split straight into the transposed
    /// layout (column `r` of the `half x M` spectrum is row `r`'s half spectrum), then the
    /// column FFTs in place on contiguous lines.
    fn forward_2d(
        &mut self,
        input: &[f64],
        out: &mut [Complex64],
        cols: usize,
        rows: Option<&[bool]>,
    ) {
        let (m, half) = (self.grid.mesh(), self.half);
        self.list_pairs(rows);
        let list = std::mem::take(&mut self.pair_list);
        if list.len() < m / 2 {
            // the skipped pairs' coefficients are zero
            out[..cols * m].fill(Complex64::default());
        }
        // blocks of pair rows: packed, transformed and split while they are in cache
        for block in list.chunks(ROW_BLOCK) {
            let z = &mut self.lines[..block.len() * m];
            for (zr, &p) in z.chunks_exact_mut(m).zip(block) {
                let (a, b) = input[2 * p * m..(2 * p + 2) * m].split_at(m);
                for ((c, x), y) in zr.iter_mut().zip(a).zip(b) {
                    *c = Complex64::new(*x, *y);
                }
            }
            self.fwd.process_with_scratch(z, &mut self.scratch[0]);
            // split: A_k = (Z_k + conj Z_{-k}) / 2, B_k = (Z_k - conj Z_{-k}) / 2i, written to
            // out[k * m + 2p] and out[k * m + 2p + 1]
            for (k, col) in out.chunks_exact_mut(m).take(cols).enumerate() {
                let nk = (m - k) % m;
                for (zr, &p) in z.chunks_exact(m).zip(block) {
                    let (zp, zq) = (zr[k], zr[nk].conj());
                    let d = (zp - zq) * 0.5;
                    col[2 * p] = (zp + zq) * 0.5;
                    col[2 * p + 1] = Complex64::new(d.im, -d.re);
                }
            }
        }
        self.pair_list = list;
        if m % 2 == 1 && rows.is_none_or(|r| r[m - 1]) {
            // the unpaired last row
            self.real_work[..m].copy_from_slice(&input[(m - 1) * m..]);
            let _ = self.r2c.process_with_scratch(
                &mut self.real_work[..m],
                &mut self.row_spec,
                &mut self.scratch[0],
            );
            for (k, c) in self.row_spec.iter().take(cols).enumerate() {
                out[k * m + m - 1] = *c;
            }
        }
        self.fwd
            .process_with_scratch(&mut out[..cols * m], &mut self.scratch[0]);
        out[cols * m..half * m].fill(Complex64::default());
        if cols < half {
            // the band's edge along axis 0: the column pass filled every k0
            let band = cols - 1;
            for col in out[..cols * m].chunks_exact_mut(m) {
                col[band + 1..m - band].fill(Complex64::default());
            }
        }
    }

    /// d = 2 inverse: column FFTs in place, then rows two at a time: Z_k = A_k + i B_k over
    /// the full row (negative frequencies from Hermitian symmetry), one complex inverse FFT,
    /// a = Re z, b = Im z. DC and Nyquist imaginary parts are dropped, as a real inverse does.
    fn inverse_2d(
        &mut self,
        spec: &mut [Complex64],
        out: &mut [f64],
        cols: usize,
        rows: Option<&[bool]>,
    ) {
        let (m, half) = (self.grid.mesh(), self.half);
        let nyq = m % 2 == 0;
        if cols < half {
            // the band's edge along axis 0: what lies outside is taken as zero, not read
            let band = cols - 1;
            for col in spec[..cols * m].chunks_exact_mut(m) {
                col[band + 1..m - band].fill(Complex64::default());
            }
        }
        self.inv
            .process_with_scratch(&mut spec[..cols * m], &mut self.scratch[0]);
        for r in 0..m {
            spec[r].im = 0.0;
            if nyq && cols == half {
                spec[(half - 1) * m + r].im = 0.0;
            }
        }
        let norm = 1.0 / self.grid.len() as f64;
        // blocks of pair rows: packed, transformed and unpacked while they are in cache
        self.list_pairs(rows);
        let list = std::mem::take(&mut self.pair_list);
        for block in list.chunks(ROW_BLOCK) {
            let z = &mut self.lines[..block.len() * m];
            if cols < half {
                // modes between the band and its mirror are zero
                for zr in z.chunks_exact_mut(m) {
                    zr[cols..m + 1 - cols].fill(Complex64::default());
                }
            }
            for (k, col) in spec.chunks_exact(m).take(cols).enumerate() {
                for (zr, &p) in z.chunks_exact_mut(m).zip(block) {
                    let (a, b) = (col[2 * p], col[2 * p + 1]);
                    // Z_k = A_k + i B_k; Z_{-k} = conj(A_k) + i conj(B_k)
                    zr[k] = Complex64::new(a.re - b.im, a.im + b.re);
                    if k != 0 && (k != m - k) {
                        zr[m - k] = Complex64::new(a.re + b.im, b.re - a.im);
                    }
                }
            }
            self.inv.process_with_scratch(z, &mut self.scratch[0]);
            for (zr, &p) in z.chunks_exact(m).zip(block) {
                let (a, b) = out[2 * p * m..(2 * p + 2) * m].split_at_mut(m);
                for ((c, x), y) in zr.iter().zip(a).zip(b) {
                    *x = c.re * norm;
                    *y = c.im * norm;
                }
            }
        }
        self.pair_list = list;
        if m % 2 == 1 && rows.is_none_or(|r| r[m - 1]) {
            for k in 0..half {
                self.row_spec[k] = if k < cols {
                    spec[k * m + m - 1]
                } else {
                    Complex64::default()
                };
            }
            let _ = self.c2r.process_with_scratch(
                &mut self.row_spec,
                &mut out[(m - 1) * m..],
                &mut self.scratch[0],
            );
            out[(m - 1) * m..].iter_mut().for_each(|v| *v *= norm);
        }
    }

    /// How many threads a transform of this grid uses.
    fn groups(&self) -> usize {
        if self.grid.len() >= self.parallel_min {
            self.scratch.len()
        } else {
            1
        }
    }
}

#[cfg(test)]
mod tests;
