//! int8 twin of `reference.rs`: the similarity `S[i, j] = <a_i, b_j> * scale` from int8
//! features by exact int32 dot products (converted to f32 exactly below 2^24); the dual softmax
//! is an f32 island (see `crate::quant`) with the reference's two passes, line for line.

use super::DualSoftmaxScratch;
use crate::kernels::linear::dot_i8;
use crate::math;

/// [`super::dual_softmax_mnn_traced_f32`] on int8 features `a` `[N][d]`, `b` `[M][d]` (with
/// `want_rows`, every row passed to `on_row`); `scale` folds in both activation scales (`s_a s_b / (d tau)`).
pub fn dual_softmax_mnn_i8(
    a: &[i8],
    b: &[i8],
    d: usize,
    scale: f32,
    s: &mut DualSoftmaxScratch<'_>,
    want_rows: bool,
    on_row: impl FnMut(usize, &[f32], &[f32]),
) {
    dual_softmax_mnn_i8_by(a, b, d, scale, s, want_rows, on_row, sim_row_i8);
}

/// One row of S: `out[j] = <ai, b_j> * scale` for the `out.len()` rows `b_j` of `b` `[M][d]`,
/// `d = ai.len()` (the plain loop; `i8_fast.rs` has the blocked twin).
pub fn sim_row_i8(ai: &[i8], b: &[i8], scale: f32, out: &mut [f32]) {
    let d = ai.len();
    for (j, o) in out.iter_mut().enumerate() {
        *o = dot_i8(ai, &b[j * d..(j + 1) * d]) as f32 * scale;
    }
}

/// [`dual_softmax_mnn_i8`] with the rows of S from `row` (same contract as [`sim_row_i8`],
/// which it must equal bit for bit).
#[allow(clippy::too_many_arguments)]
pub(super) fn dual_softmax_mnn_i8_by(
    a: &[i8],
    b: &[i8],
    d: usize,
    scale: f32,
    s: &mut DualSoftmaxScratch<'_>,
    want_rows: bool,
    mut on_row: impl FnMut(usize, &[f32], &[f32]),
    row: fn(&[i8], &[i8], f32, &mut [f32]),
) {
    let n = a.len() / d;
    let m = b.len() / d;
    let sim =
        |i: usize, j: usize| dot_i8(&a[i * d..(i + 1) * d], &b[j * d..(j + 1) * d]) as f32 * scale;
    let sim_row = |i: usize, out: &mut [f32]| row(&a[i * d..(i + 1) * d], b, scale, out);
    let (col_max, col_sum) = (&mut s.col_max[..m], &mut s.col_sum[..m]);
    col_max.fill(f32::NEG_INFINITY);
    col_sum.fill(0.0);
    // Pass 1: row statistics, and column statistics as an online softmax.
    for i in 0..n {
        let row = &mut s.s_row[..m];
        sim_row(i, row);
        let rmax = row.iter().fold(f32::NEG_INFINITY, |x, &y| x.max(y));
        let mut rsum = 0.0;
        for ((&v, cm), cs) in row.iter().zip(col_max.iter_mut()).zip(col_sum.iter_mut()) {
            rsum += math::exp(v - rmax);
            if v > *cm {
                *cs = *cs * math::exp(*cm - v) + 1.0;
                *cm = v;
            } else {
                *cs += math::exp(v - *cm);
            }
        }
        s.row_max[i] = rmax;
        s.row_sum[i] = rsum;
    }
    let (col_max, col_sum) = (&*col_max, &*col_sum);
    let p_at = |v: f32, i: usize, j: usize, row_max: &[f32], row_sum: &[f32]| {
        (math::exp(v - col_max[j]) / col_sum[j]) * (math::exp(v - row_max[i]) / row_sum[i])
    };
    s.col_best[..m].fill(f32::NEG_INFINITY);
    s.col_arg[..m].fill(0.0);
    if want_rows {
        // Pass 2, every P: row and column argmax of P (first index on ties).
        for i in 0..n {
            let row = &mut s.s_row[..m];
            sim_row(i, row);
            let mut best = f32::NEG_INFINITY;
            let mut arg = 0usize;
            for (j, &v) in row.iter().enumerate() {
                let p = p_at(v, i, j, s.row_max, s.row_sum);
                s.p_row[j] = p;
                if p > best {
                    best = p;
                    arg = j;
                }
                if p > s.col_best[j] {
                    s.col_best[j] = p;
                    s.col_arg[j] = i as f32;
                }
            }
            s.row_best[i] = best;
            s.row_arg[i] = arg as f32;
            on_row(i, &s.s_row[..m], &s.p_row[..m]);
        }
        return;
    }
    // Pass 2 in the log domain: `p_row` holds the column log-sum-exps, `col_best` the running
    // column maximum of `2 S - lse_row`.
    let lse_col = &mut s.p_row[..m];
    for (l, (&cm, &cs)) in lse_col.iter_mut().zip(col_max.iter().zip(col_sum.iter())) {
        *l = cm + math::ln(cs);
    }
    let lse_col = &*lse_col;
    for i in 0..n {
        let row = &mut s.s_row[..m];
        sim_row(i, row);
        let lse_row = s.row_max[i] + math::ln(s.row_sum[i]);
        let mut best = f32::NEG_INFINITY;
        let mut arg = 0usize;
        for (j, ((&v, &lc), cb)) in row
            .iter()
            .zip(lse_col.iter())
            .zip(s.col_best.iter_mut())
            .enumerate()
        {
            let t = 2.0 * v - lc;
            if t > best {
                best = t;
                arg = j;
            }
            let u = 2.0 * v - lse_row;
            if u > *cb {
                *cb = u;
                s.col_arg[j] = i as f32;
            }
        }
        s.row_best[i] = p_at(row[arg], i, arg, s.row_max, s.row_sum);
        s.row_arg[i] = arg as f32;
    }
    for j in 0..m {
        let i = s.col_arg[j] as usize;
        s.col_best[j] = p_at(sim(i, j), i, j, s.row_max, s.row_sum);
    }
}
