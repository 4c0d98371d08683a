//! Softmax of the int8 attention: an f32 island (see `crate::quant`) from int32 logits to Q15
//! probabilities (scale [`crate::quant::PROB_SCALE`] = 1/32767). (8-bit probabilities lose too
//! much: with 80 keys a typical weight is about 3/255.)

use crate::math::exp_f32;
use crate::quant::PROB_ONE;

/// `out[k] = round(32767 softmax(acc * scale)[k])`. The maximum is subtracted in integers (so
/// the f32 arguments of `exp` are `(acc[k] - max) * scale <= 0`); the exponentials are
/// recomputed in the second pass instead of being stored. `math::exp_f32` (single precision,
/// within 4e-7) rather than libm's `expf`: about 770 k of them per QVGA pair.
pub fn softmax_i32_q15(acc: &[i32], scale: f32, out: &mut [u16]) {
    let m = acc.iter().copied().max().unwrap_or(0);
    let e = |v: i32| exp_f32((v - m) as f32 * scale);
    let mut sum = 0.0f32;
    for &v in acc {
        sum += e(v);
    }
    let r = PROB_ONE as f32 / sum;
    for (o, &v) in out.iter_mut().zip(acc) {
        let p = e(v) * r + 0.5;
        *o = (p as i32).clamp(0, PROB_ONE) as u16;
    }
}
