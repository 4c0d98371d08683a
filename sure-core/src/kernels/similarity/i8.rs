//! int8 twin of `reference.rs`: the similarity `S[i, j] = <a_i, b_j> * scale` from int8
//! features by exact int32 dot products; the dual softmax is an f32 island (see
//! `crate::quant`) with the same streaming passes as the reference.

use super::DualSoftmaxScratch;
use crate::kernels::linear::dot_i8;
use crate::math;

/// [`super::dual_softmax_mnn_f32`] on int8 features `a` `[N][d]`, `b` `[M][d]`; `scale` folds
/// in both activation scales (`s_a s_b / (d tau)`).
pub fn dual_softmax_mnn_i8(
    a: &[i8],
    b: &[i8],
    d: usize,
    scale: f32,
    s: &mut DualSoftmaxScratch<'_>,
    mut on_row: impl FnMut(usize, &[f32], &[f32]),
) {
    let n = a.len() / d;
    let m = b.len() / d;
    let sim_row = |i: usize, out: &mut [f32]| {
        let ai = &a[i * d..(i + 1) * d];
        for (j, o) in out.iter_mut().enumerate() {
            *o = dot_i8(ai, &b[j * d..(j + 1) * d]) as f32 * scale;
        }
    };
    s.col_max[..m].fill(f32::NEG_INFINITY);
    s.col_sum[..m].fill(0.0);
    for i in 0..n {
        let row = &mut s.s_row[..m];
        sim_row(i, row);
        let rmax = row.iter().fold(f32::NEG_INFINITY, |x, &y| x.max(y));
        let mut rsum = 0.0;
        for (j, &v) in row.iter().enumerate() {
            rsum += math::exp(v - rmax);
            let cm = s.col_max[j];
            if v > cm {
                s.col_sum[j] = s.col_sum[j] * math::exp(cm - v) + 1.0;
                s.col_max[j] = v;
            } else {
                s.col_sum[j] += math::exp(v - cm);
            }
        }
        s.row_max[i] = rmax;
        s.row_sum[i] = rsum;
    }
    s.col_best[..m].fill(f32::NEG_INFINITY);
    s.col_arg[..m].fill(0.0);
    for i in 0..n {
        let row = &mut s.s_row[..m];
        sim_row(i, row);
        let (rmax, rsum) = (s.row_max[i], s.row_sum[i]);
        let mut best = f32::NEG_INFINITY;
        let mut arg = 0usize;
        for j in 0..m {
            let v = row[j];
            let p = (math::exp(v - s.col_max[j]) / s.col_sum[j]) * (math::exp(v - rmax) / rsum);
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
}
