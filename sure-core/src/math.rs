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
