//! Branch-free exp and ln for the hot loops: written with only arithmetic, selects and bit
//! operations so that the compiler vectorises the loops that call them (the standard library's
//! versions are calls into libm and keep those loops scalar).

/// 1.5 * 2^52: adding it to |x| < 2^51 rounds x to an integer held in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// e^x with relative error below 1e-14 for x in [-700, 700] (arguments outside are clamped;
/// the kernels only ever pass x <= 0).
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    let x = x.clamp(-700.0, 700.0);
    // x = k ln 2 + r, |r| <= ln 2 / 2
    let kd = x * std::f64::consts::LOG2_E + ROUND_MAGIC;
    let k = kd - ROUND_MAGIC;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Taylor series to r^12: truncation below 3e-16 relative on |r| <= 0.347
    let mut p: f64 = 1.0 / 479_001_600.0;
    p = p.mul_add(r, 1.0 / 39_916_800.0);
    p = p.mul_add(r, 1.0 / 3_628_800.0);
    p = p.mul_add(r, 1.0 / 362_880.0);
    p = p.mul_add(r, 1.0 / 40_320.0);
    p = p.mul_add(r, 1.0 / 5_040.0);
    p = p.mul_add(r, 1.0 / 720.0);
    p = p.mul_add(r, 1.0 / 120.0);
    p = p.mul_add(r, 1.0 / 24.0);
    p = p.mul_add(r, 1.0 / 6.0);
    p = p.mul_add(r, 0.5);
    p = p.mul_add(r, 1.0);
    p = p.mul_add(r, 1.0);
    // 2^k from the low bits of kd: (2^51 + k) << 52 keeps k << 52, the bias adds 1023 << 52
    let scale = f64::from_bits((kd.to_bits().wrapping_add(1023)) << 52);
    p * scale
}

/// ln x for finite x > 0 (normal numbers), relative error below 1e-14.
#[inline(always)]
pub fn ln(x: f64) -> f64 {
    let bits = x.to_bits();
    // x = 2^e m with m in [sqrt(1/2), sqrt(2)): shift the mantissa range by sqrt(2)'s bits
    let shifted = bits.wrapping_sub(0x3fe6_a09e_667f_3bcd);
    let e = ((shifted as i64) >> 52) as f64;
    let m = f64::from_bits(bits.wrapping_sub(shifted & 0xfff0_0000_0000_0000));
    // ln m = 2 atanh(s), s = (m - 1) / (m + 1), |s| <= 0.1716
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p: f64 = 1.0 / 19.0;
    p = p.mul_add(s2, 1.0 / 17.0);
    p = p.mul_add(s2, 1.0 / 15.0);
    p = p.mul_add(s2, 1.0 / 13.0);
    p = p.mul_add(s2, 1.0 / 11.0);
    p = p.mul_add(s2, 1.0 / 9.0);
    p = p.mul_add(s2, 1.0 / 7.0);
    p = p.mul_add(s2, 1.0 / 5.0);
    p = p.mul_add(s2, 1.0 / 3.0);
    p = p.mul_add(s2, 1.0);
    let lnm = 2.0 * s * p;
    e.mul_add(LN2_HI, e.mul_add(LN2_LO, lnm))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_std_over_the_kernel_range() {
        let mut worst: f64 = 0.0;
        for i in 0..=200_000 {
            let x = -700.0 + i as f64 * 0.007;
            let rel = (exp(x) - x.exp()).abs() / x.exp();
            worst = worst.max(rel);
        }
        assert!(worst < 1e-14, "worst relative error {worst:e}");
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn ln_matches_std_across_magnitudes() {
        let mut worst: f64 = 0.0;
        let mut x = 1e-300;
        while x < 1e300 {
            let rel = (ln(x) - x.ln()).abs() / x.ln().abs().max(1.0);
            worst = worst.max(rel);
            x *= 1.0137;
        }
        for i in 1..20_000 {
            let x = i as f64 * 1e-4;
            worst = worst.max((ln(x) - x.ln()).abs() / x.ln().abs().max(1.0));
        }
        assert!(worst < 1e-14, "worst relative error {worst:e}");
        assert_eq!(ln(1.0), 0.0);
    }
}
