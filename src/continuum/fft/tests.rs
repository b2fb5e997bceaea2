//! Tests of the spectral transforms against full transforms and known modes.

use super::*;

/// The largest absolute difference between two fields.
fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn roundtrip(dim: usize, mesh: usize) {
    let g = Grid::new(dim, mesh);
    let mut sp = Spectral::new(g);
    let f: Vec<f64> = (0..g.len())
        .map(|i| ((i * 7919) % 113) as f64 / 113.0 - 0.3)
        .collect();
    let mut s = sp.make_spectrum();
    sp.forward(&f, &mut s);
    let mut back = vec![0.0; g.len()];
    sp.inverse(&mut s, &mut back);
    let err = max_diff(&f, &back);
    assert!(err < 1e-12, "dim {dim} mesh {mesh}: {err}");
}

#[test]
fn inverse_undoes_forward_in_every_dimension() {
    roundtrip(1, 16);
    roundtrip(2, 12);
    roundtrip(2, 9);
    roundtrip(3, 8);
    roundtrip(2, 256);
    roundtrip(3, 9);
    roundtrip(2, 200);
}

/// A real field whose spectrum is zero outside per-axis |k| <= band (a sum of modes, with
/// negative wavenumbers on the full axes and several along the half axis at d = 3).
fn band_limited(g: Grid, band: i64) -> Vec<f64> {
    let k0s: Vec<i64> = if g.dim() == 3 {
        vec![-band, -2, 0, 1, band]
    } else {
        (-band..=band).collect()
    };
    let k2s: &[i64] = if g.dim() == 3 { &[0, 1, band] } else { &[0] };
    (0..g.len())
        .map(|i| {
            let idx = g.unflatten(i);
            let x = |a: usize| if a < g.dim() { g.node(idx[a]) } else { 0.0 };
            let mut v = 0.0;
            for &k0 in &k0s {
                for k1 in [-band, -1, 0, 3, band] {
                    for &k2 in k2s {
                        let phase = (k0 as f64 * x(0) + k1 as f64 * x(1)) + k2 as f64 * x(2);
                        let weight = 1.0 + (k0 * k0 + k1 * k1 + k2 * k2) as f64;
                        v += (phase + 0.1 * (k0 + 2 * k2) as f64).cos() / weight;
                    }
                }
            }
            v
        })
        .collect()
}

/// Pruned forward and inverse transforms of a band-limited field against the full ones:
/// equal bit for bit inside the band, exactly zero outside, and the inverse reads nothing
/// outside the band.
fn check_pruned(sp: &mut Spectral, band: usize) {
    let g = sp.grid();
    let (dim, mesh) = (g.dim(), g.mesh());
    let f = band_limited(g, band as i64);
    let mut full = sp.make_spectrum();
    sp.forward(&f, &mut full);
    let mut pruned = sp.make_spectrum();
    pruned.fill(Complex64::new(7.0, 7.0));
    sp.forward_band(&f, &mut pruned, band);
    let scale = full.iter().map(|c| c.norm()).fold(0.0, f64::max);
    let inside = |sp: &Spectral, flat: usize| {
        let idx = sp.unflatten(flat);
        (0..dim).all(|a| sp.wavenumber(a, idx[a]).abs() <= band as f64)
    };
    for (flat, (a, b)) in full.iter().zip(&pruned).enumerate() {
        let idx = sp.unflatten(flat);
        if inside(sp, flat) {
            assert_eq!(a, b, "dim {dim} mesh {mesh}: mode {idx:?}");
        } else {
            assert_eq!(*b, Complex64::default(), "mode {idx:?} not zeroed");
            assert!(
                a.norm() < 1e-12 * scale,
                "field not band-limited at {idx:?}"
            );
        }
    }
    // the inverse reads only the band: poison the rest (past band_len, and every mode
    // outside the band)
    let mut spec = pruned.clone();
    let used = sp.band_len(band);
    spec[used..].fill(Complex64::new(f64::NAN, 1.0));
    for (flat, c) in spec.iter_mut().enumerate() {
        if !inside(sp, flat) {
            *c = Complex64::new(f64::NAN, f64::INFINITY);
        }
    }
    let mut back = vec![0.0; g.len()];
    sp.inverse_band(&mut spec, &mut back, band);
    let mut reference = vec![0.0; g.len()];
    let mut spec = pruned.clone();
    sp.inverse(&mut spec, &mut reference);
    for ((a, b), x) in back.iter().zip(&reference).zip(&f) {
        assert!(a == b, "dim {dim} mesh {mesh}: {a} vs {b}");
        assert!(
            (a - x).abs() < 1e-12,
            "dim {dim} mesh {mesh}: {a} vs field {x}"
        );
    }
}

#[test]
fn pruned_transforms_match_the_full_ones() {
    for (dim, mesh, band) in [
        (2, 200, 31),
        (2, 64, 10),
        (2, 45, 7),
        (2, 16, 8),
        (1, 64, 5),
        (1, 9, 3),
        (3, 64, 23),
        (3, 32, 10),
        (3, 16, 8),
        (3, 16, 7),
        (3, 9, 3),
        (3, 12, 5),
    ] {
        check_pruned(&mut Spectral::new(Grid::new(dim, mesh)), band);
    }
}

#[test]
fn pruned_transforms_match_the_full_ones_on_the_threaded_path() {
    // grids this small are transformed on one thread unless the threshold is lowered
    for (mesh, band) in [(16, 5), (9, 3)] {
        let mut sp = Spectral::new(Grid::new(3, mesh));
        sp.parallel_min = 1;
        check_pruned(&mut sp, band);
    }
}

#[test]
fn a_pruned_round_trip_recovers_a_band_limited_field_in_3d() {
    for (mesh, band) in [(20, 6), (15, 4)] {
        let g = Grid::new(3, mesh);
        let mut sp = Spectral::new(g);
        let f = band_limited(g, band as i64);
        let mut s = sp.make_spectrum();
        s.fill(Complex64::new(-3.0, 5.0));
        sp.forward_band(&f, &mut s, band);
        let mut back = vec![f64::NAN; g.len()];
        sp.inverse_band(&mut s, &mut back, band);
        let err = max_diff(&f, &back);
        assert!(err < 1e-12, "mesh {mesh} band {band}: {err}");
    }
}

#[test]
fn a_single_mode_lands_on_its_wavenumber() {
    let g = Grid::new(2, 16);
    let mut sp = Spectral::new(g);
    // f = cos(3 x0 - 2 x1): coefficients at k = (3, -2) and (-3, 2)
    let f: Vec<f64> = (0..g.len())
        .map(|i| {
            let [a, b, _] = g.unflatten(i);
            (3.0 * g.node(a) - 2.0 * g.node(b)).cos()
        })
        .collect();
    let mut s = sp.make_spectrum();
    sp.forward(&f, &mut s);
    for (flat, c) in s.iter().enumerate() {
        let [i0, i1, _] = sp.unflatten(flat);
        let k = (sp.wavenumber(0, i0), sp.wavenumber(1, i1));
        let expect = if k == (-3.0, 2.0) {
            g.len() as f64 / 2.0
        } else {
            0.0
        };
        assert!((c.norm() - expect).abs() < 1e-9, "k {k:?}: {c}");
    }
}

/// Row-limited transforms at d = 2 (even and odd M, full and pruned bands): the forward of a
/// field with rows outside the set taken as zero equals the forward of the field with those
/// rows zeroed; the inverse writes the set's rows equal to the full inverse's, and any other
/// row it writes (the partner of a paired row) too.
#[test]
fn row_limited_transforms_match_the_full_ones_on_their_rows() {
    for (mesh, band) in [(200, 31), (64, usize::MAX), (45, 7), (9, usize::MAX)] {
        let g = Grid::new(2, mesh);
        let mut sp = Spectral::new(g);
        let f = band_limited(g, band.min(mesh / 2 - 1) as i64);
        // rows 1, 2, 5 and the last (an unpaired row when M is odd), and a run of three
        let rows: Vec<bool> = (0..mesh)
            .map(|r| [1, 2, 5, mesh - 1].contains(&r) || (mesh / 2..mesh / 2 + 3).contains(&r))
            .collect();
        let mut zeroed = f.clone();
        for (r, row) in zeroed.chunks_exact_mut(mesh).enumerate() {
            if !rows[r] {
                row.fill(0.0);
            }
        }
        let mut want = sp.make_spectrum();
        sp.forward_band(&zeroed, &mut want, band);
        // the rows of pairs with no row in the set are not read
        let mut poisoned = zeroed.clone();
        for (r, row) in poisoned.chunks_exact_mut(mesh).enumerate() {
            let pair = r / 2 * 2;
            let read = rows[r] || (pair + 1 < mesh && (rows[pair] || rows[pair + 1]));
            if !read && (mesh % 2 == 0 || r + 1 < mesh) {
                row.fill(f64::NAN);
            }
        }
        let mut got = sp.make_spectrum();
        got.fill(Complex64::new(3.0, 3.0));
        sp.forward_band_rows(&poisoned, &mut got, band, &rows);
        for (flat, (a, b)) in want.iter().zip(&got).enumerate() {
            // equal, zeros of either sign alike
            assert!(
                a == b,
                "M {mesh}: mode {:?}: {a} vs {b}",
                sp.unflatten(flat)
            );
        }
        let mut spec = want.clone();
        let mut reference = vec![0.0; g.len()];
        sp.inverse_band(&mut spec, &mut reference, band);
        let mut spec = want.clone();
        let mut back = vec![-5.0; g.len()];
        sp.inverse_band_rows(&mut spec, &mut back, band, &rows);
        for (r, (a, b)) in back
            .chunks_exact(mesh)
            .zip(reference.chunks_exact(mesh))
            .enumerate()
        {
            let partner = if r % 2 == 0 { r + 1 } else { r - 1 };
            let paired = mesh % 2 == 0 || r + 1 < mesh;
            if rows[r] || (paired && partner < mesh && rows[partner]) {
                assert_eq!(a, b, "M {mesh}: row {r}");
            } else {
                assert!(a.iter().all(|v| *v == -5.0), "M {mesh}: row {r} written");
            }
        }
    }
}
