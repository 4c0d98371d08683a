//! Fast twin of `i8.rs`'s rows of S: a blocked dot product (four rows of `b` per pass, sharing
//! each load of `a_i`; on a Cortex-M with the DSP extension, packed 16-bit multiply-accumulates
//! in one `asm!` loop over the row: `kernels::linear::dot_i8_rows`), then the row's maximum. The integer dots
//! are exact, so the row, and everything after it, is bit-identical with the reference twin.

use super::i8::dual_softmax_mnn_i8_candidates;
use super::DualSoftmaxScratch;
use crate::kernels::linear::{dot_i8_rows, dot_i8_rows2};

/// Fast twin of [`super::sim_row_i8`]: `out[j] = <ai, b_j>`, four `j` per pass; returns the
/// largest (`i32::MIN` for an empty row). Out of line: it is the odd last row of
/// [`sim_rows2_i8_fast`] and the rows streamed again after a full candidate list, and each
/// inlined copy of its blocked loops cost the matching 2 KB of flash on the M7.
#[inline(never)]
pub fn sim_row_i8_fast(ai: &[i8], b: &[i8], out: &mut [i32]) -> i32 {
    dot_i8_rows(ai, b, out);
    row_max(out)
}

/// Fast twin of [`super::sim_rows2_i8`]: two rows of S, each row of B read once for both
/// where `dot_i8_rows2` has a paired kernel (the M7, `d = 32`, an even number of rows of B);
/// otherwise two [`sim_row_i8_fast`]. Returns both largest dots.
#[inline(never)]
pub fn sim_rows2_i8_fast(a: &[i8], b: &[i8], out0: &mut [i32], out1: &mut [i32]) -> (i32, i32) {
    if dot_i8_rows2(a, b, out0, out1) {
        return (row_max(out0), row_max(out1));
    }
    let (a0, a1) = a.split_at(a.len() / 2);
    (sim_row_i8_fast(a0, b, out0), sim_row_i8_fast(a1, b, out1))
}

/// The largest of `v` (`i32::MIN` when empty), four independent maxima per pass (on the M7
/// about 3.3 instructions per entry where the one running maximum took 4.8).
#[inline(always)]
fn row_max(v: &[i32]) -> i32 {
    let mut m = [i32::MIN; 4];
    let mut quads = v.chunks_exact(4);
    for q in &mut quads {
        for k in 0..4 {
            m[k] = m[k].max(q[k]);
        }
    }
    let tail = quads.remainder().iter().copied().max().unwrap_or(i32::MIN);
    m[0].max(m[1]).max(m[2].max(m[3])).max(tail)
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
    dual_softmax_mnn_i8_candidates(a, b, d, scale, tau_c, s, sim_row_i8_fast, sim_rows2_i8_fast);
}
