//! Integer requantization and the documented f32 islands of the int8 path.
//!
//! # Scheme
//!
//! - Weights: per-output-channel symmetric int8 (`w = s_w[o] * q`, `q` in -127..=127).
//! - Activations: per-tensor int8, `x = s_x (q - zp)`: symmetric (`zp = 0`) everywhere except
//!   the ReLU outputs of the backbone blocks before the last (`zp = -128`, see
//!   `quantized::sites::zero_point`). The frame is read as `u8` pixels with scale 1/255.
//! - Biases: int32 at the accumulator's scale `s_w[o] * s_x`.
//! - Accumulation: int32. A product of int8 by int8 is at most 2^14 in magnitude, so a dot
//!   product of up to 2^16 terms cannot overflow (`tiny`'s longest is 3 x 3 x 32 = 288).
//! - Requantization ([`Requant`]): `y = round(acc * M)` with `M = m * 2^-shift`, `m` a Q31
//!   fixed-point number in [0.5, 1) held as its i32 bits (`m * 2^31`), computed in i64 as
//!   `(acc * m + 2^(30 + shift)) >> (31 + shift)` (round half up), then saturated to int8.
//!
//! # f32 islands
//!
//! A few steps are not linear maps and run in f32 *islands* whose inputs are integers (exactly
//! converted to f32) times constant scales, and whose outputs are immediately re-quantized:
//! layer norm (`kernels::norm::layer_norm_i32_i8`), the attention softmax
//! (`kernels::softmax::softmax_i32_q15`), the dual softmax of the coarse matching
//! (`kernels::similarity::dual_softmax_mnn_i8`) and the evidential head's soft-argmax and
//! softplus. They are deterministic across the host (x86-64, SSE2) and the Cortex-M7 because
//! they use only IEEE-754 operations that are correctly rounded on both (`+ - * /`, `sqrt`,
//! conversions), evaluated in program order (Rust never contracts `a * b + c` into a fused
//! multiply-add), plus `libm`'s `expf`/`logf`/`log1pf` and sure-core's `math::exp_f32` (both
//! softmaxes) and `math::sin_cos_f32` (RoPE's rotations), which are the same pure-Rust code on
//! both targets (built from integer and basic-float operations, never a platform `libm`).
//! The M7 FPU is used with flush-to-zero off (the reset value of FPSCR), so subnormals behave
//! as on x86. Everything else (convolutions, linear layers, pooling, bilinear upsampling, the
//! int8 attention products, RoPE) is integer arithmetic.

/// Largest magnitude of a quantized int8 value (symmetric: -127..=127).
pub const QMAX: i32 = 127;
/// Scale of the frame pixels (`x = pixel / 255`).
pub const PIXEL_SCALE: f32 = 1.0 / 255.0;
/// The quantized attention probability 1.0 (Q15: `p = q / 32767`, `q` in 0..=32767).
pub const PROB_ONE: i32 = 32767;
/// Scale of the quantized attention probabilities.
pub const PROB_SCALE: f32 = 1.0 / PROB_ONE as f32;
/// Most keys one int8 attention query may see: `A v` sums `keys` products of at most
/// `32767 x 127` in int32.
pub const MAX_KEYS: usize = (i32::MAX / (PROB_ONE * QMAX)) as usize;

/// A fixed-point multiplier `M = mult * 2^-shift` with `mult` in [0.5, 1) (Q31), or 0.
///
/// `#[repr(C)]`, two little-endian i32 words: a blob stores a `[c_out][2]` int32 tensor of
/// them, viewed in place as `&[Requant]` after [`Requant::from_words`] checked every entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Requant {
    /// Q31 mantissa in [0.5, 1) (or 0 for a zero multiplier), as its bits: the real mantissa
    /// is `mult / 2^31`.
    pub mult: i32,
    /// Right shift after the Q31 product; -31..=30.
    pub shift: i32,
}

/// Smallest and largest shifts a [`Requant`] may hold.
pub const SHIFT_RANGE: (i32, i32) = (-31, 30);

impl Requant {
    /// The identity (`M = 1`).
    pub const ONE: Requant = Requant {
        mult: 1 << 30,
        shift: -1,
    };

    /// The multiplier closest to `m` (`m >= 0`, finite, below 2^31); `None` otherwise.
    /// Multipliers below 2^-61 become 0.
    pub fn from_real(m: f64) -> Option<Requant> {
        if !(0.0..2147483648.0).contains(&m) {
            return None;
        }
        if m == 0.0 {
            return Some(Requant { mult: 0, shift: 0 });
        }
        // m = f * 2^e with f in [0.5, 1) (exact: scaling by 2 is exact in f64).
        let (mut f, mut e) = (m, 0i32);
        while f >= 1.0 {
            f *= 0.5;
            e += 1;
        }
        while f < 0.5 {
            f *= 2.0;
            e -= 1;
        }
        let mut q = libm::round(f * 2147483648.0) as i64;
        if q == 1 << 31 {
            q = 1 << 30;
            e += 1;
        }
        let mut shift = -e;
        if shift > SHIFT_RANGE.1 {
            // Too small for the shift range: shift the mantissa instead.
            let extra = shift - SHIFT_RANGE.1;
            q = if extra >= 63 {
                0
            } else {
                (q + (1 << (extra - 1))) >> extra
            };
            shift = SHIFT_RANGE.1;
        }
        if shift < SHIFT_RANGE.0 {
            return None;
        }
        Some(Requant {
            mult: q as i32,
            shift,
        })
    }

    /// The real multiplier this represents.
    pub fn to_real(self) -> f64 {
        self.mult as f64 / 2147483648.0 * libm::pow(2.0, -(self.shift as f64))
    }

    /// `round(acc * M)` (half up), saturated to i32.
    ///
    /// With `p = acc * mult` (`|p| < 2^62`) and `t = 31 + shift`, the result is
    /// `floor((p + 2^(t-1)) / 2^t)`, which equals `(q + 1) >> 1` for `q = floor(p / 2^(t-1))`.
    /// For `shift >= 2` (`t >= 33`: every multiplier below 1/4, the usual case) `q` is the high
    /// word of the 64-bit product shifted by `shift - 2`, and `shift = 1` takes one bit of the
    /// low word: neither the 64-bit variable shifts nor the saturation are needed (about 6
    /// instructions on a Cortex-M7 instead of 25; `apply_equals_the_64_bit_form_everywhere`
    /// holds it to the plain 64-bit form on every shift and the extreme inputs).
    #[inline]
    pub fn apply(self, acc: i32) -> i32 {
        let p = acc as i64 * self.mult as i64;
        let hi = (p >> 32) as i32;
        if self.shift >= 2 {
            return ((hi >> (self.shift - 2)) + 1) >> 1;
        }
        if self.shift == 1 {
            let q = hi.wrapping_shl(1) | (p as u32 >> 31) as i32;
            return (q >> 1) + (q & 1);
        }
        Self::apply_wide(p, 31 + self.shift)
    }

    /// The 64-bit form of [`Requant::apply`] for `t = 31 + shift`: out of line and cold, so
    /// that its registers (a 64-bit add, variable 64-bit shifts, the saturation) do not push
    /// the hot loops' constants onto the stack; only multipliers of 1/2 and above take it.
    #[cold]
    #[inline(never)]
    fn apply_wide(p: i64, total: i32) -> i32 {
        let r = if total <= 0 {
            p
        } else {
            (p + (1i64 << (total - 1))) >> total
        };
        r.clamp(i32::MIN as i64, i32::MAX as i64) as i32
    }

    /// `round(acc * M)` saturated to int8 (-127..=127), or to 0..=127 when `relu`.
    #[inline]
    pub fn apply_i8(self, acc: i32, relu: bool) -> i8 {
        sat_i8_from(self.apply(acc), if relu { 0 } else { -QMAX })
    }

    /// The form of [`Requant::apply`] for `shift >= 2` (every multiplier below 1/4), with
    /// the shift's adjustment done once: `None` for smaller shifts. A loop over outputs
    /// whose multipliers all have it skips `apply`'s test of the shift and its subtraction
    /// per output.
    pub fn narrow(self) -> Option<NarrowRequant> {
        (self.shift >= 2).then(|| NarrowRequant {
            mult: self.mult,
            round: 1 << (self.shift - 2),
            sh1: (self.shift - 1) as u32,
        })
    }

    /// The two i32 words stored in a blob (`[mult bits, shift]`).
    pub fn to_words(self) -> [i32; 2] {
        [self.mult, self.shift]
    }

    /// Reads two stored words; `None` if they are not a valid multiplier.
    pub fn from_words(w: [i32; 2]) -> Option<Requant> {
        let (m, s) = (w[0], w[1]);
        let valid_mult = m == 0 || (1 << 30..=i32::MAX).contains(&m) || s == SHIFT_RANGE.1;
        let valid_shift = (SHIFT_RANGE.0..=SHIFT_RANGE.1).contains(&s);
        (m >= 0 && valid_mult && valid_shift).then_some(Requant { mult: m, shift: s })
    }
}

/// `x * inv_scale` rounded half away from zero and saturated to -127..=127 (f32 island
/// output; NaN becomes 0).
#[inline]
pub fn quantize_f32(x: f32, inv_scale: f32) -> i8 {
    let r = x * inv_scale;
    let q = if r >= 0.0 { r + 0.5 } else { r - 0.5 };
    (q as i32).clamp(-QMAX, QMAX) as i8
}

/// `v.clamp(lo, 127)` as int8 for `lo` in -128..=127 (an output zero point, or -127): on the
/// M7 `SSAT #8` and one compare, where the clamp compiles to two compares and two conditional
/// moves.
#[inline(always)]
pub fn sat_i8_from(v: i32, lo: i32) -> i8 {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    let r = crate::kernels::linear::sat_from(v, lo);
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    let r = v.max(lo).min(QMAX) as i8;
    r
}

/// `v.clamp(-128, 127)` as int8 ([`sat_i8_from`] with `lo = -128`): on the M7 one `SSAT #8`.
#[inline(always)]
pub fn sat_i8_full(v: i32) -> i8 {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    let r = crate::kernels::linear::ssat8(v);
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    let r = v.clamp(-128, 127) as i8;
    r
}

/// [`Requant::apply`] for a multiplier below 1/4 ([`Requant::narrow`]): `((hi >> sh) + 1) >> 1`
/// with `hi` the high word of `acc * mult` and `sh = shift - 2` (at most 28), computed as
/// `(hi + 2^sh) >> (sh + 1)`, the same value (for `hi = q 2^sh + r`, `0 <= r < 2^sh`, both are
/// `floor((q + 1) / 2)`; `|hi| < 2^30`, so the sum cannot overflow): on the M7 one `SMMLA`
/// and one `ASR`, where the two shifts and the add took four.
/// `apply_equals_the_64_bit_form_everywhere` tests it on every shift and the extreme inputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NarrowRequant {
    mult: i32,
    round: i32,
    sh1: u32,
}

impl NarrowRequant {
    /// The zero multiplier (a placeholder for tables).
    pub const ZERO: NarrowRequant = NarrowRequant {
        mult: 0,
        round: 0,
        sh1: 1,
    };

    /// `round(acc * M)`, as [`Requant::apply`] gives it.
    #[inline(always)]
    pub fn apply(self, acc: i32) -> i32 {
        let hi = ((acc as i64 * self.mult as i64) >> 32) as i32;
        (hi + self.round) >> (self.sh1 & 31)
    }
}

/// Saturates an integer to int8 (-127..=127).
#[inline]
pub fn sat_i8(v: i32) -> i8 {
    v.clamp(-QMAX, QMAX) as i8
}

/// `round(num / den)` for `den > 0`, halves away from zero (integer pooling and upsampling).
#[inline]
pub fn div_round(num: i32, den: i32) -> i32 {
    if num >= 0 {
        (num + den / 2) / den
    } else {
        -((-num + den / 2) / den)
    }
}

#[cfg(test)]
pub(crate) mod testing;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multiplier_round_trips_and_rounds() {
        for &m in &[
            1.0,
            0.5,
            0.75,
            1e-3,
            3.7e-6,
            123.456,
            2.0,
            0.999_999_999,
            1e-12,
        ] {
            let r = Requant::from_real(m).unwrap();
            let rel = (r.to_real() - m).abs() / m;
            assert!(rel < 1e-9 || m < 1e-10, "{m}: {} ({rel})", r.to_real());
            assert_eq!(Requant::from_words(r.to_words()), Some(r));
        }
        let half = Requant::from_real(0.5).unwrap();
        assert_eq!(half.apply(3), 2); // 1.5 rounds up
        assert_eq!(half.apply(-3), -1); // -1.5 rounds up (half up)
        assert_eq!(Requant::ONE.apply(-12345), -12345);
        assert_eq!(Requant::from_real(0.0).unwrap().apply(1 << 30), 0);
        assert!(Requant::from_real(-1.0).is_none());
        assert!(Requant::from_real(f64::NAN).is_none());
        assert!(Requant::from_words([5, 0]).is_none());
        assert!(Requant::from_words([1 << 30, 40]).is_none());
    }

    /// The 32-bit fast path of `apply` against the plain 64-bit form, on every shift of the
    /// range, the extreme multipliers and accumulators, and random ones.
    #[test]
    fn apply_equals_the_64_bit_form_everywhere() {
        let mut rng = testing::XorShift::new(13);
        let mut accs = std::vec![
            0,
            1,
            -1,
            2,
            -2,
            i32::MAX,
            i32::MIN,
            i32::MIN + 1,
            1 << 30,
            -(1 << 30)
        ];
        accs.extend((0..400).map(|_| rng.range_i32(i32::MIN, i32::MAX)));
        accs.extend((0..400).map(|_| rng.range_i32(-(1 << 16), 1 << 16)));
        for shift in SHIFT_RANGE.0..=SHIFT_RANGE.1 {
            let mut mults = std::vec![0, 1 << 30, (1 << 30) + 1, i32::MAX];
            mults.extend((0..20).map(|_| rng.range_i32(1 << 30, i32::MAX)));
            for &m in &mults {
                let r = Requant { mult: m, shift };
                for &acc in &accs {
                    let p = acc as i64 * m as i64;
                    assert_eq!(
                        r.apply(acc),
                        Requant::apply_wide(p, 31 + shift),
                        "{m} {shift} {acc}"
                    );
                    match r.narrow() {
                        Some(n) => assert_eq!(n.apply(acc), r.apply(acc), "{m} {shift} {acc}"),
                        None => assert!(shift < 2),
                    }
                }
            }
        }
    }

    #[test]
    fn apply_equals_exact_rounding_on_random_values() {
        let mut rng = testing::XorShift::new(11);
        for _ in 0..20_000 {
            let m = libm::pow(2.0, rng.range_f64(-20.0, 8.0));
            let r = Requant::from_real(m).unwrap();
            let acc = rng.range_i32(-(1 << 24), 1 << 24);
            // Exact value of acc * mult * 2^-(31 + shift), rounded half up, in i128.
            let total = 31 + r.shift as i32;
            let p = acc as i128 * r.mult as i128;
            let want = if total > 0 {
                (p + (1i128 << (total - 1))) >> total
            } else {
                p << -total
            };
            assert_eq!(
                r.apply(acc) as i128,
                want.clamp(i32::MIN as i128, i32::MAX as i128)
            );
            // And within half an output unit (plus the mantissa's rounding) of the real product.
            let real = acc as f64 * m;
            let err = (r.apply(acc) as f64 - real).abs();
            assert!(
                real.abs() >= 2147483647.0 || err <= 0.5 + real.abs() * 1e-9 + 1e-9,
                "{m} {acc} {r:?}: {} vs {real}",
                r.apply(acc)
            );
        }
    }

    #[test]
    fn island_quantizer_rounds_half_away_and_saturates() {
        assert_eq!(quantize_f32(0.5, 1.0), 1);
        assert_eq!(quantize_f32(-0.5, 1.0), -1);
        assert_eq!(quantize_f32(0.49, 1.0), 0);
        assert_eq!(quantize_f32(1e9, 1.0), 127);
        assert_eq!(quantize_f32(-1e9, 1.0), -127);
        assert_eq!(quantize_f32(f32::NAN, 1.0), 0);
        assert_eq!(div_round(7, 2), 4);
        assert_eq!(div_round(-7, 2), -4);
        assert_eq!(div_round(5, 16), 0);
    }
}
