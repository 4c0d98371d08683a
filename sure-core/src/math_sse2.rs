//! [`crate::math::exp_f32`] on four lanes at once, for the host's int8 dual softmax (x86-64,
//! SSE2, which every x86-64 processor has). Each lane runs the scalar function's operations in
//! the scalar function's order (`MULPS`/`ADDPS` round each lane exactly as `MULSS`/`ADDSS` do,
//! and Rust never fuses), the range cases by compare-and-select, so every lane is the scalar
//! result's bits (`exp4_is_the_scalar_exp_bit_for_bit`): the host and the M7, which keeps the
//! scalar loop, still compute the same matches.

// The named SIMD module where STYLE.md allows `unsafe`: the unaligned loads and stores of four
// floats, each of a slice of exactly four, and the call of the `#[target_feature]` function
// from code compiled without the attribute.
#![allow(unsafe_code)]

use core::arch::x86_64::{
    __m128, _mm_add_epi32, _mm_add_ps, _mm_and_ps, _mm_andnot_ps, _mm_castps_si128,
    _mm_castsi128_ps, _mm_cmpge_ps, _mm_cmplt_ps, _mm_cmpunord_ps, _mm_loadu_ps, _mm_mul_ps,
    _mm_or_ps, _mm_set1_epi32, _mm_set1_ps, _mm_setzero_ps, _mm_slli_epi32, _mm_storeu_ps,
    _mm_sub_epi32, _mm_sub_ps,
};

/// `exp_f32(x_k - c)` for the four `x`.
#[inline]
pub fn exp4_sub(x: &[f32; 4], c: f32) -> [f32; 4] {
    // SAFETY: this module is compiled only where SSE2 is enabled for the whole build
    // (`cfg(target_feature = "sse2")`), the one precondition of the `#[target_feature]` fn.
    unsafe { exp4_sub_sse2(x, c) }
}

#[inline]
#[target_feature(enable = "sse2")]
fn exp4_sub_sse2(x: &[f32; 4], c: f32) -> [f32; 4] {
    // The constants of `math::exp_f32`, bit for bit.
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = f32::from_bits(0x3f31_7200);
    const LN2_LO: f32 = f32::from_bits(0x35bf_be8e);
    const SHIFT: f32 = 12_582_912.0;
    // SAFETY: an unaligned read of the four floats of `x`.
    let x = _mm_sub_ps(unsafe { _mm_loadu_ps(x.as_ptr()) }, _mm_set1_ps(c));
    let k = _mm_set1_ps;
    let t = _mm_add_ps(_mm_mul_ps(x, k(LOG2E)), k(SHIFT));
    let nf = _mm_sub_ps(t, k(SHIFT));
    let n = _mm_sub_epi32(_mm_castps_si128(t), _mm_set1_epi32(SHIFT.to_bits() as i32));
    let r = _mm_sub_ps(
        _mm_sub_ps(x, _mm_mul_ps(nf, k(LN2_HI))),
        _mm_mul_ps(nf, k(LN2_LO)),
    );
    // 1 + r (1 + r (1/2 + r (1/6 + r (1/24 + r (1/120 + r / 720))))), innermost first.
    let mut p = _mm_add_ps(k(1.0 / 120.0), _mm_mul_ps(r, k(1.0 / 720.0)));
    for c in [1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = _mm_add_ps(k(c), _mm_mul_ps(r, p));
    }
    let e = _mm_castsi128_ps(_mm_add_epi32(_mm_castps_si128(p), _mm_slli_epi32(n, 23)));
    // The range cases, in the scalar function's order of precedence: NaN, then below -86,
    // then from 88.72.
    let select = |mask: __m128, yes: __m128, no: __m128| {
        _mm_or_ps(_mm_and_ps(mask, yes), _mm_andnot_ps(mask, no))
    };
    let e = select(_mm_cmpge_ps(x, k(88.72)), k(f32::INFINITY), e);
    let e = select(_mm_cmplt_ps(x, k(-86.0)), _mm_setzero_ps(), e);
    let e = select(_mm_cmpunord_ps(x, x), x, e);
    let mut out = [0.0f32; 4];
    // SAFETY: an unaligned write of the four floats of `out`.
    unsafe { _mm_storeu_ps(out.as_mut_ptr(), e) };
    out
}

#[cfg(test)]
mod tests {
    use super::exp4_sub;
    use crate::math::exp_f32;

    /// Every lane equals the scalar `exp_f32(x - c)`, bit for bit, over a dense sweep of the
    /// arguments the dual softmax meets (and every range case: NaN, the under- and overflow
    /// ends, signed zeros, infinities).
    #[test]
    fn exp4_is_the_scalar_exp_bit_for_bit() {
        let mut xs: std::vec::Vec<f32> = std::vec![
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            -86.0,
            -86.000_01,
            88.72,
            88.719_99,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            f32::MAX,
            f32::MIN,
        ];
        // 2^22 evenly spread bit patterns of [-100, 100] and every 97th pattern of [-1, 1].
        let (lo, hi) = (-100.0f32, 100.0f32);
        for k in 0..(1u32 << 22) {
            xs.push(lo + (hi - lo) * (k as f32 / (1u32 << 22) as f32));
        }
        for bits in (0..0x3f80_0000u32).step_by(97) {
            xs.push(f32::from_bits(bits));
            xs.push(-f32::from_bits(bits));
        }
        for c in [0.0f32, 1.5, -3.25] {
            for q in xs.chunks(4) {
                let mut x = [0.0f32; 4];
                x[..q.len()].copy_from_slice(q);
                let got = exp4_sub(&x, c);
                for (g, &v) in got.iter().zip(&x) {
                    let want = exp_f32(v - c);
                    assert!(
                        g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                        "exp_f32({v} - {c}): lane {g:e} ({:#x}), scalar {want:e} ({:#x})",
                        g.to_bits(),
                        want.to_bits()
                    );
                }
            }
        }
    }
}
