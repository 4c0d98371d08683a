//! int8 twins of `reference.rs`: int8 inputs and weights, int32 accumulation.

use crate::quant::Requant;

/// `sum_i a[i] b[i]` in int32 (exact: no overflow below 2^16 terms).
#[inline]
pub fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    a.iter().zip(b).map(|(&x, &y)| x as i32 * y as i32).sum()
}

/// Accumulators `out[o] = bias[o] + sum_i w[o][i] x[i]`, `w` `[out.len()][x.len()]`.
pub fn linear_i8(x: &[i8], w: &[i8], bias: Option<&[i32]>, out: &mut [i32]) {
    let n_in = x.len();
    for (o, ov) in out.iter_mut().enumerate() {
        let acc = dot_i8(&w[o * n_in..(o + 1) * n_in], x);
        *ov = match bias {
            Some(b) => acc + b[o],
            None => acc,
        };
    }
}

/// The dots of `x` with `x.len()` consecutive columns of each of the `out.len()` rows of `w`,
/// row `o` starting at `o stride` (`stride >= x.len()`): `out[o] = sum_k x[k] w[o stride + k]`
/// (exact int32). A dense layer applied to one part of its input: with `w` offset by the
/// part's first column, any part (the attention MLP's first layer, `x` half and message half).
pub fn dots_cols_i8(x: &[i8], w: &[i8], stride: usize, out: &mut [i32]) {
    let n = x.len();
    for (o, ov) in out.iter_mut().enumerate() {
        *ov = dot_i8(&w[o * stride..o * stride + n], x);
    }
}

/// LeakyReLU folded into the requantization of accumulators: `out[o]` is `acc[o]` requantized
/// by `rq_pos[o]` when it is non-negative, by `rq_neg[o]` (= slope x `rq_pos[o]`) else (the
/// activation of [`linear_leaky_i8`]).
pub fn leaky_rq_i8(acc: &[i32], rq_pos: &[Requant], rq_neg: &[Requant], out: &mut [i8]) {
    for (o, ov) in out.iter_mut().enumerate() {
        let a = acc[o];
        let r = if a >= 0 { rq_pos[o] } else { rq_neg[o] };
        *ov = r.apply_i8(a, false);
    }
}

/// [`linear_i8`] requantized per output channel to int8 (0..=127 when `relu`).
pub fn linear_rq_i8(
    x: &[i8],
    w: &[i8],
    bias: Option<&[i32]>,
    rq: &[Requant],
    relu: bool,
    out: &mut [i8],
) {
    let n_in = x.len();
    for (o, ov) in out.iter_mut().enumerate() {
        let mut acc = dot_i8(&w[o * n_in..(o + 1) * n_in], x);
        if let Some(b) = bias {
            acc += b[o];
        }
        *ov = rq[o].apply_i8(acc, relu);
    }
}

/// [`linear_i8`] followed by LeakyReLU, folded into the requantization: the multiplier is
/// `rq_pos[o]` for a non-negative accumulator and `rq_neg[o]` (= slope x `rq_pos[o]`) else.
pub fn linear_leaky_i8(x: &[i8], w: &[i8], rq_pos: &[Requant], rq_neg: &[Requant], out: &mut [i8]) {
    let n_in = x.len();
    for (o, ov) in out.iter_mut().enumerate() {
        let acc = dot_i8(&w[o * n_in..(o + 1) * n_in], x);
        let r = if acc >= 0 { rq_pos[o] } else { rq_neg[o] };
        *ov = r.apply_i8(acc, false);
    }
}
