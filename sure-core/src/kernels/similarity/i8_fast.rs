//! Fast twin of `i8.rs`'s rows of S: a blocked dot product (four rows of `b` per pass, sharing
//! each load of `a_i`; on a Cortex-M with the DSP extension, packed 16-bit multiply-accumulates:
//! `kernels::linear::dot4_i8_rows`) with the row's maximum taken in the same loop. The integer dots
//! are exact, so the row, and everything after it, is bit-identical with the reference twin.

use super::i8::dual_softmax_mnn_i8_candidates;
use super::DualSoftmaxScratch;
use crate::kernels::linear::{dot4_i8_rows, dot_i8};

/// Fast twin of [`super::sim_row_i8`]: `out[j] = <ai, b_j>`, four `j` per pass; returns the
/// largest (`i32::MIN` for an empty row).
pub fn sim_row_i8_fast(ai: &[i8], b: &[i8], out: &mut [i32]) -> i32 {
    let d = ai.len();
    if d == 0 {
        out.fill(0);
        return if out.is_empty() { i32::MIN } else { 0 };
    }
    let m = out.len();
    let b = &b[..m * d];
    let mut top = i32::MIN;
    let mut o4 = out.chunks_exact_mut(4);
    let mut b4 = b.chunks_exact(4 * d);
    for (o, bb) in (&mut o4).zip(&mut b4) {
        let s = dot4_i8_rows(ai, bb);
        top = top.max(s[0].max(s[1]).max(s[2].max(s[3])));
        o.copy_from_slice(&s);
    }
    for (o, bj) in o4
        .into_remainder()
        .iter_mut()
        .zip(b4.remainder().chunks_exact(d))
    {
        *o = dot_i8(ai, bj);
        top = top.max(*o);
    }
    top
}

/// Fast twin of [`super::dual_softmax_mnn_i8`]: the blocked rows of S, and P only at the
/// candidates above `tau_c` (`i8.rs`'s module doc); the same selection with `P > tau_c`.
pub fn dual_softmax_mnn_i8_fast(
    a: &[i8],
    b: &[i8],
    d: usize,
    scale: f32,
    tau_c: f32,
    s: &mut DualSoftmaxScratch<'_>,
) {
    dual_softmax_mnn_i8_candidates(a, b, d, scale, tau_c, s, sim_row_i8_fast);
}
