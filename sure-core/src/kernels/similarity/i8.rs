//! The int8 path's coarse matching island: `S[i, j] = <a_i, b_j> * scale` from int8 features
//! by exact int32 dot products (converted to f32 exactly below 2^24), the dual softmax
//! `P = softmax_over_i(S) * softmax_over_j(S)` in f32, and the row and column maxima of P that
//! mutual-nearest-neighbour selection with `P > tau_c` needs. Two twins share pass 1 bit for
//! bit and give the same selection:
//!
//! - [`dual_softmax_mnn_i8`], the reference: plain rows of S, and a second pass that forms P at
//!   every entry (and can hand every row to a tracer);
//! - [`super::dual_softmax_mnn_i8_fast`]: blocked rows of S, and no second pass over S at all.
//!
//! **Pass 1** streams the rows of S once, as the exact int32 dots `s[i, j]` (S is `s scale`,
//! `scale > 0`, so a row's largest dot gives its largest S: the maximum is taken on the
//! integers, fused into the fast twin's dot loop). Row `i` gives its maximum and
//! `sum_j e^(S - max)` (its log-sum-exp `lse_r`). The columns accumulate
//! `sum_i e^(S[i, j] - G)` against `G`, the largest row maximum so far (rescaled when it grows:
//! a multiply per column, a few times per pair), with `e^(S - G) = e^(S - rmax_i) e^(rmax_i - G)`:
//! one exponential per entry, shared by the row and the column sums, where an online softmax
//! per column needs a second one (the float reference, `reference.rs`, keeps that form). A
//! column whose sum underflows the f32 range that way (all of its S more than about 40 below
//! G; `2^-60` is the test) is recomputed exactly with its own running maximum, so the result
//! never depends on the spread of S.
//!
//! **The exponential of an entry is a table lookup** ([`math::ExpTable`]): its argument is
//! `-k scale` for the integer gap `k = rmax_i - s[i, j] >= 0`, so `e^(-k scale) =
//! e^(-(k >> 8) 256 scale) e^(-(k & 255) scale)` is the product of two entries of two 256-entry
//! tables built once per call with [`math::exp_f32`] (no approximation of the argument; the
//! product is within about 1e-6 of `e^x`). The tables cover gaps below 2^16 (92 nats for the
//! shipped model's scale, where the rows of the demo pair span at most 89); a larger gap takes
//! `exp_f32` itself. On the M7 an entry costs about 20 instructions where the polynomial with
//! its range checks, after a float conversion and a NaN-aware maximum, took about 60.
//!
//! **Candidates.** `P[i, j] <= e^(S[i, j] - lse_r_i)` (the column factor is at most 1), and a
//! row's softmax sums to 1, so an entry with `P > tau_c` has a row factor above `tau_c` and each
//! row has at most `1 / tau_c` such entries. The fast twin lists, while each row is still in its
//! buffer, the entries with `S - lse_r > ln tau_c - 1e-3` (the margin covers every rounding of
//! the P formula several hundred times over) and evaluates P only at them, once the column sums
//! are complete. Wherever the maximum of a row or a column of P exceeds `tau_c`, that maximum
//! and its first argument are among the candidates, so both twins give the same bits there;
//! elsewhere the fast twin reports the largest candidate (or 0), which selection rejects either
//! way. The list lives in `p_row` and `row_sum` (`M + N` entries); when a pair has more
//! candidates, the rows from the one that overflowed are streamed once more after pass 1, so
//! the result is the same.
//!
//! Results: `row_best[i]` / `row_arg[i]` the maximum over j of P and its first j (as above for
//! the fast twin), `col_best[j]` / `col_arg[j]` over i; `row_max[i]` the log-sum-exp of row i
//! and `col_max[j]` of column j. `row_sum`, `col_sum`, `s_row`, `p_row` are scratch (the int8
//! island leaves `row_sum` without the row sums).

use super::DualSoftmaxScratch;
use crate::kernels::linear::dot_i8;
use crate::math::{self, exp_f32_call, ExpTable};

/// Column sums below this (`2^-60`) are recomputed with the column's own maximum.
const COL_SUM_FLOOR: f32 = 8.673_617e-19;

/// Slack of the candidate test in nats (see the module doc).
const CANDIDATE_MARGIN: f32 = 1e-3;

/// A row of S as exact int32 dots into `out`, returning the row's largest dot (`i32::MIN`
/// for an empty row): the contract of [`sim_row_i8`] and its fast twin.
pub type SimRow = fn(&[i8], &[i8], &mut [i32]) -> i32;

/// Two rows of S (the two rows `a[..d]`, `a[d..2 d]` of A, `a.len() = 2 d`, against all of
/// `b`) into `out0`, `out1`, returning both largest dots: the contract of [`sim_rows2_i8`] (two
/// [`sim_row_i8`]) and its fast twin, which reads each row of B once for both.
pub type SimRows2 = fn(&[i8], &[i8], &mut [i32], &mut [i32]) -> (i32, i32);

/// Two rows of S by [`sim_row_i8`], one after the other: the plain form of [`SimRows2`].
pub fn sim_rows2_i8(a: &[i8], b: &[i8], out0: &mut [i32], out1: &mut [i32]) -> (i32, i32) {
    let (a0, a1) = a.split_at(a.len() / 2);
    (sim_row_i8(a0, b, out0), sim_row_i8(a1, b, out1))
}

/// The reference twin: pass 1, then P at every entry; with `want_rows`, `on_row(i, S[i, ..],
/// P[i, ..])` for every row. `scale` folds in both activation scales (`s_a s_b / (d tau)`) and
/// must be positive (or zero); with a negative or NaN scale no entry is selected (every P is 0
/// and the log-sum-exps are NaN).
#[allow(clippy::too_many_arguments)]
pub fn dual_softmax_mnn_i8(
    a: &[i8],
    b: &[i8],
    d: usize,
    scale: f32,
    s: &mut DualSoftmaxScratch<'_>,
    want_rows: bool,
    mut on_row: impl FnMut(usize, &[f32], &[f32]),
) {
    let (n, m) = (a.len() / d.max(1), b.len() / d.max(1));
    if !usable(scale, s, n, m) {
        return;
    }
    let rows = Rows { a, b, d, scale };
    let row_fn = |i: usize, out: &mut [i32]| rows.row(i, out, sim_row_i8);
    let rows2_fn = |i: usize, o0: &mut [i32], o1: &mut [i32]| rows.rows2(i, o0, o1, sim_rows2_i8);
    pass1(&rows, n, m, s, row_fn, rows2_fn, |_, _, _, _| {});
    let mut best = Best::new(s, n, m);
    for i in 0..n {
        row_fn(i, bytemuck::cast_slice_mut(&mut best.s_row[..m]));
        // S as f32 in place of the dots, for P and the tracer.
        for v in best.s_row[..m].iter_mut() {
            *v = v.to_bits() as i32 as f32 * scale;
        }
        let (lse_row, lse_col) = (best.lse_row, best.lse_col);
        for (j, (&v, p)) in best.s_row[..m]
            .iter()
            .zip(best.p_row.iter_mut())
            .enumerate()
        {
            *p = p_at(lse_row, lse_col, i, j, v);
        }
        for j in 0..m {
            let p = best.p_row[j];
            best.offer(i, j, p);
        }
        if want_rows {
            on_row(i, &best.s_row[..m], &best.p_row[..m]);
        }
    }
}

/// Whether `scale` allows the integer maximum (positive or zero); otherwise the results are
/// set to "nothing selected".
fn usable(scale: f32, s: &mut DualSoftmaxScratch<'_>, n: usize, m: usize) -> bool {
    if scale >= 0.0 && scale.is_finite() {
        return true;
    }
    s.row_max[..n].fill(f32::NAN);
    s.col_max[..m].fill(f32::NAN);
    Best::new(s, n, m);
    false
}

/// The fast twin's algorithm with the rows of S from `row_fn` (the contract of
/// [`sim_row_i8`], which it must equal bit for bit); `tau_c` the selection threshold.
#[allow(clippy::too_many_arguments)]
pub(super) fn dual_softmax_mnn_i8_candidates(
    a: &[i8],
    b: &[i8],
    d: usize,
    scale: f32,
    tau_c: f32,
    s: &mut DualSoftmaxScratch<'_>,
    row_fn: SimRow,
    rows2_fn: SimRows2,
) {
    let (n, m) = (a.len() / d.max(1), b.len() / d.max(1));
    if !usable(scale, s, n, m) {
        return;
    }
    let rows = Rows { a, b, d, scale };
    let row_of = |i: usize, out: &mut [i32]| rows.row(i, out, row_fn);
    let rows2_of = |i: usize, o0: &mut [i32], o1: &mut [i32]| rows.rows2(i, o0, o1, rows2_fn);
    // Every entry passes a threshold at or below 0 (and NaN): no list, all rows after pass 1.
    let listing = tau_c > 0.0;
    let floor = if listing {
        math::ln(tau_c) - CANDIDATE_MARGIN
    } else {
        f32::NEG_INFINITY
    };
    // Pass 1, listing each row's candidates in `p_row` and then `row_sum` (as `i m + j` bits)
    // while it is in its buffer; `resume` is the first row whose candidates did not fit.
    let first = core::mem::take(&mut s.p_row);
    let keep = first.len().min(m);
    let mut list = List::new(first, keep, core::mem::take(&mut s.row_sum));
    let mut resume = (!listing).then_some(0);
    pass1(&rows, n, m, s, row_of, rows2_of, |i, row, rmax, lse_r| {
        if resume.is_none() && !list.push_row(i, m, row, rmax, scale, lse_r + floor) {
            resume = Some(i);
        }
    });
    let len = list.len;
    s.p_row = list.first;
    let second = list.second;
    let mut best = Best::new(s, n, m);
    for k in 0..len {
        let key = if k < keep {
            best.p_row[k]
        } else {
            second[k - keep]
        }
        .to_bits() as usize;
        let (i, j) = (key / m, key % m);
        let p = best.p(i, j, rows.sim(i, j));
        best.offer(i, j, p);
    }
    if let Some(from) = resume {
        // The list overflowed at row `from`: the column sums are complete now, so the rows
        // from it are streamed once more and their candidates taken as they come.
        for i in from..n {
            let t = best.lse_row[i] + floor;
            let row: &mut [i32] = bytemuck::cast_slice_mut(&mut best.s_row[..m]);
            row_of(i, row);
            for j in 0..m {
                let row: &[i32] = bytemuck::cast_slice(&best.s_row[..m]);
                let v = row[j] as f32 * scale;
                if v > t {
                    let p = best.p(i, j, v);
                    best.offer(i, j, p);
                }
            }
        }
    }
    s.row_sum = second;
}

/// One row of S as exact int32 dots: `out[j] = <ai, b_j>` for the `out.len()` rows `b_j` of
/// `b` `[M][d]`, `d = ai.len()`; returns the largest (`i32::MIN` for an empty row). The plain
/// loop; `i8_fast.rs` has the blocked twin. S is `out[j] as f32 * scale`.
pub fn sim_row_i8(ai: &[i8], b: &[i8], out: &mut [i32]) -> i32 {
    let d = ai.len();
    for (j, o) in out.iter_mut().enumerate() {
        *o = dot_i8(ai, &b[j * d..(j + 1) * d]);
    }
    out.iter().copied().max().unwrap_or(i32::MIN)
}

/// The features and the scale of S.
struct Rows<'f> {
    a: &'f [i8],
    b: &'f [i8],
    d: usize,
    scale: f32,
}

impl Rows<'_> {
    /// `S[i, j]`, bit-identical with `row[j] as f32 * scale` of the rows (the integer dot is
    /// exact).
    fn sim(&self, i: usize, j: usize) -> f32 {
        let d = self.d;
        dot_i8(&self.a[i * d..(i + 1) * d], &self.b[j * d..(j + 1) * d]) as f32 * self.scale
    }

    fn row(&self, i: usize, out: &mut [i32], f: SimRow) -> i32 {
        let d = self.d;
        f(&self.a[i * d..(i + 1) * d], self.b, out)
    }

    /// Rows `i` and `i + 1` of S.
    fn rows2(&self, i: usize, o0: &mut [i32], o1: &mut [i32], f: SimRows2) -> (i32, i32) {
        let d = self.d;
        f(&self.a[i * d..(i + 2) * d], self.b, o0, o1)
    }
}

/// Pass 1 (module doc): `row_max[i]` becomes the log-sum-exp of row `i`, `col_max[j]` of
/// column `j`; `after_row(i, dots of row i, its largest dot, lse_r)` sees each row while it is
/// in `s_row`.
fn pass1(
    rows: &Rows<'_>,
    n: usize,
    m: usize,
    s: &mut DualSoftmaxScratch<'_>,
    row_of: impl Fn(usize, &mut [i32]) -> i32,
    rows2_of: impl Fn(usize, &mut [i32], &mut [i32]) -> (i32, i32),
    mut after_row: impl FnMut(usize, &[i32], i32, f32),
) {
    let tab = ExpTable::new(rows.scale);
    let col_sum = &mut s.col_sum[..m];
    col_sum.fill(0.0);
    let mut g = f32::NEG_INFINITY;
    // Rows in pairs: row `i` into `s_row`, row `i + 1` into `col_best`, which `Best::new`
    // clears after this pass; each row is then taken in order, so the column sums see the
    // rows as one at a time would (one copy of the row's code: written twice, it doubled the
    // matching's flash). An odd last row goes alone.
    let mut i = 0;
    while i < n {
        let pair = i + 1 < n;
        let (tops, rows_here) = {
            let r0: &mut [i32] = bytemuck::cast_slice_mut(&mut s.s_row[..m]);
            let r1: &mut [i32] = bytemuck::cast_slice_mut(&mut s.col_best[..m]);
            if pair {
                let (t0, t1) = rows2_of(i, r0, r1);
                ([t0, t1], 2)
            } else {
                ([row_of(i, r0), 0], 1)
            }
        };
        for (k, &top) in tops.iter().enumerate().take(rows_here) {
            let row: &[i32] = if k == 0 {
                bytemuck::cast_slice(&s.s_row[..m])
            } else {
                bytemuck::cast_slice(&s.col_best[..m])
            };
            // The largest S of the row: the largest dot, scaled (monotone for scale >= 0).
            let rmax = if m == 0 {
                f32::NEG_INFINITY
            } else {
                top as f32 * rows.scale
            };
            if rmax > g {
                if g > f32::NEG_INFINITY {
                    let f = exp_f32_call(g - rmax);
                    col_sum.iter_mut().for_each(|c| *c *= f);
                }
                g = rmax;
            }
            let w = exp_f32_call(rmax - g);
            let rsum = exp_sums(row, top, &tab, col_sum, w);
            let lse_r = rmax + math::ln(rsum);
            s.row_max[i + k] = lse_r;
            after_row(i + k, row, top, lse_r);
        }
        i += rows_here;
    }
    for (j, (lse, &cs)) in s.col_max[..m].iter_mut().zip(col_sum.iter()).enumerate() {
        *lse = if cs >= COL_SUM_FLOOR {
            g + math::ln(cs)
        } else {
            // Underflowed against G: the column with its own running maximum.
            let (mut cm, mut acc) = (f32::NEG_INFINITY, 0.0f32);
            for i in 0..n {
                let v = rows.sim(i, j);
                if v > cm {
                    acc = acc * exp_f32_call(cm - v) + 1.0;
                    cm = v;
                } else {
                    acc += exp_f32_call(v - cm);
                }
            }
            cm + math::ln(acc)
        };
    }
}

/// `sum_j e^(S_j - rmax)`, in order from `j = 0`, and `col_sum[j] += e^(S_j - rmax) w`: one
/// table exponential per entry of the gap `top - row[j]` (`top` the row's largest dot). Out of
/// line: inlined into the pass, the loop ran short of registers and reloaded a table pointer
/// from the stack at every entry (17 instructions per entry on the M7, 18 inlined; one call per
/// row instead). Listing the candidates from this loop instead of scanning the row afterwards
/// (6 instructions per entry) measured 1.0 M more per pair: the loop ran short of registers
/// again (22 per entry).
#[inline(never)]
fn exp_sums(row: &[i32], top: i32, tab: &ExpTable, col_sum: &mut [f32], w: f32) -> f32 {
    let mut rsum = 0.0;
    for (&v, cs) in row.iter().zip(col_sum.iter_mut()) {
        // `top >= v`; the gap of two int32 dots fits in u32.
        let e = tab.exp_neg(top.wrapping_sub(v) as u32);
        rsum += e;
        *cs += e * w;
    }
    rsum
}

/// The smallest dot `s <= top` with `s as f32 * scale > t`, if any: `S > t` holds exactly for
/// the dots from it on, because `s as f32 * scale` is monotone in `s` for `scale >= 0` (every
/// rounding is). Binary search, 32 steps per row.
fn first_dot_above(t: f32, scale: f32, top: i32) -> Option<i32> {
    // In i64, so that `hi - lo` cannot overflow; every value searched is an i32.
    let above = |s: i64| s as i32 as f32 * scale > t;
    let (mut lo, mut hi) = (i32::MIN as i64, top as i64);
    if !above(hi) {
        return None;
    }
    if above(lo) {
        return Some(i32::MIN);
    }
    // Invariant: above(hi), !above(lo).
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if above(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    Some(hi as i32)
}

/// The candidate list: `i m + j` as the bits of an f32, in the first `keep` entries of `first`
/// (`p_row`) and then in `second` (`row_sum`, which the int8 island does not need otherwise);
/// the bits are only stored and loaded, never computed with.
struct List<'s> {
    first: &'s mut [f32],
    keep: usize,
    second: &'s mut [f32],
    len: usize,
    cap: usize,
}

impl<'s> List<'s> {
    fn new(first: &'s mut [f32], keep: usize, second: &'s mut [f32]) -> Self {
        let cap = keep + second.len();
        List {
            first,
            keep,
            second,
            len: 0,
            cap,
        }
    }

    /// Lists the entries of row `i` (its dots `row`, the largest `top`) whose S is above `t`;
    /// false (and none of the row listed) when they do not fit. The test is on the integers
    /// ([`first_dot_above`]), exactly the f32 test `S > t`.
    fn push_row(&mut self, i: usize, m: usize, row: &[i32], top: i32, scale: f32, t: f32) -> bool {
        let Some(lo) = first_dot_above(t, scale, top) else {
            return true;
        };
        let start = self.len;
        // Four entries per test (few pass it): on the M7 about 3.5 instructions per entry
        // where the one-entry loop took 6. The entries are listed in the same order.
        let mut quads = row.chunks_exact(4);
        let mut j = 0;
        for q in &mut quads {
            if q[0] >= lo || q[1] >= lo || q[2] >= lo || q[3] >= lo {
                for (k, &v) in q.iter().enumerate() {
                    if v >= lo && !self.push(i * m + j + k) {
                        self.len = start;
                        return false;
                    }
                }
            }
            j += 4;
        }
        for (k, &v) in quads.remainder().iter().enumerate() {
            if v >= lo && !self.push(i * m + j + k) {
                self.len = start;
                return false;
            }
        }
        true
    }

    /// Lists the entry `i m + j` (its index `ij`); false when the list is full.
    #[inline(always)]
    fn push(&mut self, ij: usize) -> bool {
        if self.len == self.cap {
            return false;
        }
        let key = f32::from_bits(ij as u32);
        if self.len < self.keep {
            self.first[self.len] = key;
        } else {
            self.second[self.len - self.keep] = key;
        }
        self.len += 1;
        true
    }
}

/// `P[i, j]` from `v = S[i, j]` and the log-sum-exps (the one formula of both twins).
fn p_at(lse_row: &[f32], lse_col: &[f32], i: usize, j: usize, v: f32) -> f32 {
    exp_f32_call(v - lse_row[i]) * exp_f32_call(v - lse_col[j])
}

/// The result arrays and the log-sum-exps, split out of the scratch.
struct Best<'s> {
    lse_row: &'s [f32],
    lse_col: &'s [f32],
    row_best: &'s mut [f32],
    row_arg: &'s mut [f32],
    col_best: &'s mut [f32],
    col_arg: &'s mut [f32],
    s_row: &'s mut [f32],
    p_row: &'s mut [f32],
}

impl<'s> Best<'s> {
    fn new(s: &'s mut DualSoftmaxScratch<'_>, n: usize, m: usize) -> Self {
        let b = Best {
            lse_row: &s.row_max[..n],
            lse_col: &s.col_max[..m],
            row_best: &mut s.row_best[..n],
            row_arg: &mut s.row_arg[..n],
            col_best: &mut s.col_best[..m],
            col_arg: &mut s.col_arg[..m],
            s_row: &mut *s.s_row,
            p_row: &mut *s.p_row,
        };
        b.row_best.fill(0.0);
        b.row_arg.fill(0.0);
        b.col_best.fill(0.0);
        b.col_arg.fill(0.0);
        b
    }

    fn p(&self, i: usize, j: usize, v: f32) -> f32 {
        p_at(self.lse_row, self.lse_col, i, j, v)
    }

    /// Takes `P[i, j] = p` into the row and column maxima (strictly greater: offered in
    /// increasing j within a row and increasing i within a column, the first index wins ties).
    fn offer(&mut self, i: usize, j: usize, p: f32) {
        if p > self.row_best[i] {
            self.row_best[i] = p;
            self.row_arg[i] = j as f32;
        }
        if p > self.col_best[j] {
            self.col_best[j] = p;
            self.col_arg[j] = i as f32;
        }
    }
}
