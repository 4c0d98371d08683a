//! Softmax of the int8 attention: an f32 island (see `crate::quant`) from int32 logits to Q15
//! probabilities (scale [`crate::quant::PROB_SCALE`] = 1/32767). (8-bit probabilities lose too
//! much: with 80 keys a typical weight is about 3/255.)

use crate::math::ExpTable;
use crate::quant::PROB_ONE;

/// `out[k] = round(32767 softmax(acc * scale)[k])` for the `scale` of `tab`
/// ([`ExpTable::new`]`(scale)`, built once per layer). The maximum is subtracted in integers,
/// so each exponential is `e^(-(max - acc[k]) scale)` of an integer gap: two table entries
/// (`math::ExpTable`; about 10 instructions on the M7 where `exp_f32` of the converted
/// argument took about 40), recomputed in the second pass instead of being stored. About
/// 770 k of them per QVGA pair.
pub fn softmax_i32_q15(acc: &[i32], tab: &ExpTable, out: &mut [u16]) {
    let m = acc.iter().copied().max().unwrap_or(0);
    // `m >= v`; the gap of two int32 logits fits in u32.
    let e = |v: i32| tab.exp_neg(m.wrapping_sub(v) as u32);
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
