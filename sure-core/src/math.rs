//! Scalar math for the f32 reference path.
//!
//! `core` has no `exp`, `ln` or `sqrt` for f32 on stable; these wrap the `libm` crate, whose
//! results are correctly rounded or within 1 ulp, so that the reference path equals PyTorch to
//! f32 rounding. micromath's approximations, measured on the ranges the pipeline uses
//! (`micromath_error_on_pipeline_ranges`): `exp` 2.4e-3 relative on [-30, 0] (softmax
//! arguments), `sqrt` 6.1e-2 on [1e-5, 300] (LayerNorm); both far above the 1e-4 golden
//! tolerance, so an optimized path may use them only where the measured loss in matches is nil.

/// `e^x`.
#[inline]
pub fn exp(x: f32) -> f32 {
    libm::expf(x)
}

/// `e^x` in single-precision arithmetic alone, for the int8 path's dual-softmax island, which
/// evaluates it about 1.4 M times per QVGA pair: Cody-Waite reduction `x = n ln 2 + r`
/// (`|r| <= ln 2 / 2`, `n` rounded by the `1.5 * 2^23` shift), `e^r` by its Taylor polynomial
/// to degree 6 (truncation below 1.7e-7 relative), `2^n` added to the exponent bits. No branch
/// but the range checks, no division, no call: about 20 instructions on a Cortex-M7 against
/// libm's `expf` (its division, `scalbnf` call and argument cases). Relative error at most
/// 4e-7 on [-86, 88.7] (`exp_f32_error_is_bounded`); 0 below -86 (`e^-86` is 4.5e-38, so no
/// subnormal is formed), `+inf` from 88.72, NaN stays NaN. Plain `*` and `+` (Rust does not
/// fuse them), so the host and the target compute the same bits.
#[inline]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = f32::from_bits(0x3f31_7200); // 0.693145751953125: n LN2_HI is exact
    const LN2_LO: f32 = f32::from_bits(0x35bf_be8e); // ln 2 - LN2_HI
    const SHIFT: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer
    if x.is_nan() {
        return x;
    }
    if x < -86.0 {
        return 0.0;
    }
    if x >= 88.72 {
        return f32::INFINITY;
    }
    let t = x * LOG2E + SHIFT;
    let nf = t - SHIFT;
    // The low mantissa bits of `t` hold `n` (two's complement, |n| <= 128).
    let n = (t.to_bits() as i32).wrapping_sub(SHIFT.to_bits() as i32);
    let r = (x - nf * LN2_HI) - nf * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // p in [0.70, 1.42] and n in [-124, 128]: the exponent field stays in [2, 254].
    f32::from_bits((p.to_bits() as i32).wrapping_add(n << 23) as u32)
}

/// [`exp_f32`] out of line, for the call sites outside the inner loops (a copy of its body at
/// each costs flash that the firmware's budget does not have).
#[inline(never)]
pub fn exp_f32_call(x: f32) -> f32 {
    exp_f32(x)
}

/// `(sin x, cos x)` in single precision, for the int8 path's RoPE rotations (angles
/// `(r + 1) omega` with `omega <= 1` and `r` a grid row or column): `k = round(2x / pi)` by the
/// `1.5 * 2^23` shift, `r = x - k pi/2` with pi/2 in three parts (Cephes' constants, the
/// products exact for `|k| < 2^16`), Taylor polynomials on `|r| <= pi/4` (truncation below
/// 3e-8), the quadrant from `k mod 4`. Absolute error at most 2e-7 for `|x| <= 8192`
/// (`sin_cos_f32_error_is_bounded`), degrading slowly beyond; NaN and infinities give NaN.
/// It replaces libm's `sinf`/`cosf` there because their reduction for huge arguments
/// (`rem_pio2f` and its tables, 3.9 KB) does not fit the firmware's flash.
pub fn sin_cos_f32(x: f32) -> (f32, f32) {
    const FRAC_2_PI: f32 = core::f32::consts::FRAC_2_PI;
    const PIO2_1: f32 = 1.570_312_5;
    const PIO2_2: f32 = 4.837_513e-4; // 4.837512969970703125e-4, 11 significant bits
    const PIO2_3: f32 = 7.549_79e-8;
    const SHIFT: f32 = 12_582_912.0;
    if !x.is_finite() {
        return (f32::NAN, f32::NAN);
    }
    let t = x * FRAC_2_PI + SHIFT;
    let kf = t - SHIFT;
    let k = (t.to_bits() as i32).wrapping_sub(SHIFT.to_bits() as i32);
    let r = ((x - kf * PIO2_1) - kf * PIO2_2) - kf * PIO2_3;
    let r2 = r * r;
    let sin_r = r + r
        * r2
        * (-1.0 / 6.0 + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0))));
    let cos_r = 1.0 + r2 * (-0.5 + r2 * (1.0 / 24.0 + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0))));
    match k & 3 {
        0 => (sin_r, cos_r),
        1 => (cos_r, -sin_r),
        2 => (-sin_r, -cos_r),
        _ => (-cos_r, sin_r),
    }
}

/// Natural logarithm.
#[inline]
pub fn ln(x: f32) -> f32 {
    libm::logf(x)
}

/// `ln(1 + x)`, accurate near 0.
#[inline]
pub fn ln_1p(x: f32) -> f32 {
    libm::log1pf(x)
}

/// Square root.
#[inline]
pub fn sqrt(x: f32) -> f32 {
    libm::sqrtf(x)
}

/// Sine.
#[inline]
pub fn sin(x: f32) -> f32 {
    libm::sinf(x)
}

/// Cosine.
#[inline]
pub fn cos(x: f32) -> f32 {
    libm::cosf(x)
}

/// Error function (for GELU).
#[inline]
pub fn erf(x: f32) -> f32 {
    libm::erff(x)
}

/// Largest integer not above `x` (as f64).
#[inline]
pub fn floor_f64(x: f64) -> f64 {
    libm::floor(x)
}

/// PyTorch's `softplus` (beta 1, threshold 20): `ln(1 + e^x)`, and `x` for `x > 20`.
#[inline]
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        ln_1p(exp(x))
    }
}

/// Exact GELU, `x/2 (1 + erf(x / sqrt 2))` (PyTorch's default).
#[inline]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * core::f32::consts::FRAC_1_SQRT_2))
}

/// `e^(-k scale)` for integer gaps `k >= 0` (the softmaxes of the int8 path, whose arguments
/// are a scale times the gap between two int32 logits): `hi[k >> 8] lo[k & 255]` below 2^16,
/// two 256-entry tables of [`exp_f32`] (the argument exact, the product within about 1e-6 of
/// `e^x`), and `exp_f32` itself above. Building it costs 512 `exp_f32`.
pub struct ExpTable {
    hi: [f32; 256],
    lo: [f32; 256],
    scale: f32,
}

impl ExpTable {
    /// The tables for `scale` (512 calls of `exp_f32`).
    pub fn new(scale: f32) -> Self {
        let mut t = ExpTable {
            hi: [0.0; 256],
            lo: [0.0; 256],
            scale,
        };
        for k in 0..256u32 {
            t.lo[k as usize] = exp_f32_call(-(k as f32) * scale);
            t.hi[k as usize] = exp_f32_call(-((k << 8) as f32) * scale);
        }
        t
    }

    /// `e^(-k scale)`.
    #[inline(always)]
    pub fn exp_neg(&self, k: u32) -> f32 {
        if k < 1 << 16 {
            self.hi[(k >> 8) as usize] * self.lo[(k & 255) as usize]
        } else {
            exp_f32_call(-(k as f32) * self.scale)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_matches_definition_and_threshold() {
        for &x in &[-30.0f32, -5.0, -1e-3, 0.0, 0.7, 5.0, 19.9] {
            let want = (x as f64).exp().ln_1p() as f32;
            assert!(
                (softplus(x) - want).abs() <= 1e-6 * want.abs().max(1e-30),
                "{x}"
            );
        }
        assert_eq!(softplus(25.0), 25.0);
    }

    /// Measures micromath's approximations on the ranges the pipeline feeds them (softmax and
    /// dual-softmax arguments `x - max <= 0`, LayerNorm's `sqrt(var + eps)`), to show why the
    /// reference path uses libm. Printed with `--nocapture`; the bounds pin the measurement.
    #[test]
    fn micromath_error_on_pipeline_ranges() {
        use micromath::F32Ext;
        let (mut exp_rel, mut sqrt_rel) = (0.0f64, 0.0f64);
        for k in 0..=30_000 {
            let x = -(k as f32) * 1e-3; // softmax arguments in [-30, 0]
            let want = (x as f64).exp();
            exp_rel = exp_rel.max(((F32Ext::exp(x) as f64) - want).abs() / want);
        }
        for k in 1..=30_000 {
            let v = k as f32 * 1e-2 + 1e-5; // var + eps of LayerNorm inputs
            let want = (v as f64).sqrt();
            sqrt_rel = sqrt_rel.max(((F32Ext::sqrt(v) as f64) - want).abs() / want);
        }
        std::println!("micromath: exp max rel error {exp_rel:.2e} on [-30, 0], sqrt {sqrt_rel:.2e} on [1e-5, 300]");
        // Far above the 1e-4 golden tolerance: not usable in the reference path.
        assert!(exp_rel > 1e-4 && sqrt_rel > 1e-4);
        assert!(exp_rel < 0.2 && sqrt_rel < 0.2);
    }

    /// `exp_f32` against f64 `exp` on a dense grid of its range, the softmax arguments
    /// `[-30, 0]` densest, and its edge cases.
    #[test]
    fn exp_f32_error_is_bounded() {
        let mut worst = 0.0f64;
        let mut check = |x: f32| {
            let want = (x as f64).exp();
            let rel = ((exp_f32(x) as f64) - want).abs() / want;
            worst = worst.max(rel);
            assert!(rel <= 4e-7, "exp_f32({x}) = {} want {want}", exp_f32(x));
        };
        for k in 0..=3_000_000 {
            check(-(k as f32) * 1e-5);
        }
        for k in -85_999..=88_700 {
            check(k as f32 * 1e-3);
        }
        for x in [
            -86.0f32,
            -0.0,
            f32::MIN_POSITIVE,
            1e-30,
            -1e-30,
            0.5 * core::f32::consts::LN_2,
        ] {
            check(x);
        }
        std::println!("exp_f32: max relative error {worst:.2e}");
        assert_eq!(exp_f32(0.0), 1.0);
        assert_eq!(exp_f32(-86.01), 0.0);
        assert_eq!(exp_f32(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp_f32(88.72), f32::INFINITY);
        assert_eq!(exp_f32(f32::INFINITY), f32::INFINITY);
        assert!(exp_f32(f32::NAN).is_nan());
    }

    #[test]
    fn sin_cos_f32_error_is_bounded() {
        let mut worst = 0.0f64;
        let mut check = |x: f32| {
            let (s, c) = sin_cos_f32(x);
            let es = (s as f64 - (x as f64).sin()).abs();
            let ec = (c as f64 - (x as f64).cos()).abs();
            worst = worst.max(es).max(ec);
            assert!(es <= 2e-7 && ec <= 2e-7, "sin_cos_f32({x}) = ({s}, {c})");
        };
        for k in -200_000..=200_000 {
            check(k as f32 * 1e-4); // |x| <= 20, dense
        }
        for k in -81_920..=81_920 {
            check(k as f32 * 0.1 + 0.013); // |x| <= 8192
        }
        // The RoPE angles of the shipped configs: (r + 1) omega_p on grids up to 160 x 120.
        for p in 0..16 {
            let omega = exp(-(p as f32) * 9.21034 / 8.0);
            for r in 0..160 {
                check((r + 1) as f32 * omega);
            }
        }
        std::println!("sin_cos_f32: max absolute error {worst:.2e}");
        assert!(sin_cos_f32(f32::NAN).0.is_nan() && sin_cos_f32(f32::INFINITY).1.is_nan());
        assert_eq!(sin_cos_f32(0.0), (0.0, 1.0));
    }

    #[test]
    fn libm_exp_sqrt_are_accurate() {
        for k in -200..200 {
            let x = k as f32 * 0.37;
            let want = (x as f64).exp();
            assert!(((exp(x) as f64 - want) / want).abs() < 2e-7, "{x}");
        }
        assert_eq!(sqrt(2.0), core::f32::consts::SQRT_2);
    }
}
