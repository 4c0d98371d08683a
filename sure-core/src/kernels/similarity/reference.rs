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
    /// `[M]` one row of P with `want_rows`; otherwise the column log-sum-exps.
    pub p_row: &'s mut [f32],
}

/// [`dual_softmax_mnn_traced_f32`] with every row passed to `on_row`.
pub fn dual_softmax_mnn_f32(
    a: &[f32],
    b: &[f32],
    d: usize,
    scale: f32,
    s: &mut DualSoftmaxScratch<'_>,
    on_row: impl FnMut(usize, &[f32], &[f32]),
) {
    dual_softmax_mnn_traced_f32(a, b, d, scale, s, true, on_row)
}

/// Streams S and P for features `a` `[N][d]` and `b` `[M][d]` (see the module doc).
///
/// Pass 1 gives each row's and column's max and sum of exponentials. With `want_rows`, pass 2
/// forms every `P[i, j] = exp(S - cmax_j) / csum_j * exp(S - rmax_i) / rsum_i` and calls
/// `on_row(i, S[i, ..], P[i, ..])`. Without it, pass 2 finds the argmaxes in the log domain:
/// along a row P increases with `2 S - lse_col_j`, along a column with `2 S - lse_row_i`, so no
/// exponential per entry is needed, and P is evaluated (by the same formula) only at the maxima.
/// Both ways give the same argmaxes (first index on ties, up to f32 rounding of the log-sum-exps)
/// and the same maxima.
pub fn dual_softmax_mnn_traced_f32(
    a: &[f32],
    b: &[f32],
    d: usize,
    scale: f32,
    s: &mut DualSoftmaxScratch<'_>,
    want_rows: bool,
    mut on_row: impl FnMut(usize, &[f32], &[f32]),
) {
    let n = a.len() / d;
    let m = b.len() / d;
    let sim = |i: usize, j: usize| dot_f32(&a[i * d..(i + 1) * d], &b[j * d..(j + 1) * d]) * scale;
    let sim_row = |i: usize, out: &mut [f32]| {
        let ai = &a[i * d..(i + 1) * d];
        for (j, o) in out.iter_mut().enumerate() {
            *o = dot_f32(ai, &b[j * d..(j + 1) * d]) * scale;
        }
    };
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
