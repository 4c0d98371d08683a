use crate::kernels::linear::dot_f32;
use crate::math;

/// Scratch and results of [`dual_softmax_mnn_f32`]; every slice has the length noted.
pub struct DualSoftmaxScratch<'s> {
    /// `[N]` max of row i of S.
    pub row_max: &'s mut [f32],
    /// `[N]` sum over j of exp(S[i, j] - row_max[i]).
    pub row_sum: &'s mut [f32],
    /// `[M]` max of column j of S.
    pub col_max: &'s mut [f32],
    /// `[M]` sum over i of exp(S[i, j] - col_max[j]).
    pub col_sum: &'s mut [f32],
    /// `[N]` result: max over j of P[i, j].
    pub row_best: &'s mut [f32],
    /// `[N]` result: first j attaining `row_best[i]` (stored as f32; exact below 2^24).
    pub row_arg: &'s mut [f32],
    /// `[M]` result: max over i of P[i, j].
    pub col_best: &'s mut [f32],
    /// `[M]` result: first i attaining `col_best[j]`.
    pub col_arg: &'s mut [f32],
    /// `[M]` one row of S.
    pub s_row: &'s mut [f32],
    /// `[M]` one row of P.
    pub p_row: &'s mut [f32],
}

/// Streams S and P for features `a` `[N][d]` and `b` `[M][d]` (see the module doc); calls
/// `on_row(i, S[i, ..], P[i, ..])` for every row in pass 2 (for tracing; may do nothing).
pub fn dual_softmax_mnn_f32(
    a: &[f32],
    b: &[f32],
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
            *o = dot_f32(ai, &b[j * d..(j + 1) * d]) * scale;
        }
    };
    s.col_max[..m].fill(f32::NEG_INFINITY);
    s.col_sum[..m].fill(0.0);
    // Pass 1: row statistics, and column statistics as an online softmax.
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
    // Pass 2: P row by row, row and column argmax (first index on ties).
    s.col_best[..m].fill(f32::NEG_INFINITY);
    s.col_arg[..m].fill(0.0);
    for i in 0..n {
        let row = &mut s.s_row[..m];
        sim_row(i, row);
        let (rmax, rsum) = (s.row_max[i], s.row_sum[i]);
        let mut best = f32::NEG_INFINITY;
        let mut arg = 0usize;
        for (j, &v) in row.iter().enumerate() {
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
