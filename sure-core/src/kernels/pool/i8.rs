//! int8 twins of `reference.rs`: integer pooling, aggregation and upsampling.

use super::for_each_window;
use crate::quant::div_round;

/// Adds one int8 row `row` (`[c][w]`) into the int32 pooled token row `acc` (`[w / f][c]`).
/// After `f` rows the caller rounds `acc / (f * f)` (the mean keeps the input's scale).
pub fn avg_pool_accumulate_row_i8(row: &[i8], c: usize, w: usize, f: usize, acc: &mut [i32]) {
    for ch in 0..c {
        let r = &row[ch * w..(ch + 1) * w];
        for (x, &v) in r.iter().enumerate() {
            acc[(x / f) * c + ch] += v as i32;
        }
    }
}

/// Depth-wise `agg x agg` convolution with stride `agg` and zero padding at the bottom/right
/// on an int8 token map `x` `[h][w][d]`, giving int32 accumulators `[hr][wr][d]` (the scale is
/// `s_w[ch] * s_x`); `weight` is `[d][agg][agg]` int8.
pub fn aggregate_dw_i8(
    x: &[i8],
    h: usize,
    w: usize,
    d: usize,
    agg: usize,
    weight: &[i8],
    out: &mut [i32],
) {
    for_each_window(x, (h, w, d, agg), out, 0, |o, t, ky, kx| {
        for (ch, (ov, &tv)) in o.iter_mut().zip(t).enumerate() {
            *ov += weight[(ch * agg + ky) * agg + kx] as i32 * tv as i32;
        }
    });
}

/// `agg x agg` max pooling with stride `agg` of an int8 token map (windows past the
/// bottom/right take the maximum of their cells inside; exact, the scale is kept).
pub fn max_pool_i8(x: &[i8], h: usize, w: usize, d: usize, agg: usize, out: &mut [i8]) {
    for_each_window(x, (h, w, d, agg), out, i8::MIN, |o, t, _, _| {
        for (ov, &tv) in o.iter_mut().zip(t) {
            *ov = (*ov).max(tv);
        }
    });
}

/// Integer source of the bilinear upsampling by `agg` (align_corners = false), in units of
/// `1 / (2 agg)`: `src = max((2 dst + 1 - agg) / (2 agg), 0)`; returns `(i0, i1, frac)` with
/// `src = i0 + frac / (2 agg)` and `i1 = min(i0 + 1, n - 1)`.
#[inline]
pub fn bilinear_source(dst: usize, agg: usize, n: usize) -> (usize, usize, i32) {
    let den = 2 * agg;
    let num = (2 * dst + 1).saturating_sub(agg);
    let (i0, frac) = (num / den, (num % den) as i32);
    let i0 = i0.min(n - 1);
    let i1 = if i0 < n - 1 { i0 + 1 } else { i0 };
    (i0, i1, frac)
}

/// Token `(y, x)` of the bilinear `agg`-times upsampling of the int8 map `m` `[hr][wr][d]`:
/// the exact integer weights `(2agg - f)`, `f` over `(2 agg)^2`, rounded once (the scale is
/// kept). Equals PyTorch's `interpolate(.., mode="bilinear", align_corners=False)` up to
/// that rounding.
#[allow(clippy::too_many_arguments)]
pub fn bilinear_up_token_i8(
    m: &[i8],
    hr: usize,
    wr: usize,
    d: usize,
    agg: usize,
    y: usize,
    x: usize,
    out: &mut [i8],
) {
    let den = (2 * agg) as i32;
    let (y0, y1, fy) = bilinear_source(y, agg, hr);
    let (x0, x1, fx) = bilinear_source(x, agg, wr);
    let (gy, gx) = (den - fy, den - fx);
    let t = |r: usize, c: usize| &m[(r * wr + c) * d..(r * wr + c + 1) * d];
    let (a, b, c, e) = (t(y0, x0), t(y0, x1), t(y1, x0), t(y1, x1));
    for k in 0..d {
        let v =
            gy * (gx * a[k] as i32 + fx * b[k] as i32) + fy * (gx * c[k] as i32 + fx * e[k] as i32);
        out[k] = div_round(v, den * den) as i8;
    }
}

/// `out[o] = w[0] a[o] + w[1] b[o]` for every `o < out.len()`: one axis of the separable
/// form of [`bilinear_mix_add_i32`]. With `a`, `b` the projections of tokens `(y0, x)` and
/// `(y1, x)` and `w = [gy, fy]` it is the column mix that
/// [`crate::kernels::linear::mix2_leaky_rq_i8_fast`] mixes along the row: `gx (gy p00 + fy p10)
/// + fx (gy p01 + fy p11)` is the same integer as the four-term sum.
pub fn mix2_i32(a: &[i32], b: &[i32], w: [i32; 2], out: &mut [i32]) {
    let n = out.len();
    for ((o, &av), &bv) in out.iter_mut().zip(&a[..n]).zip(&b[..n]) {
        *o = w[0] * av + w[1] * bv;
    }
}

/// `out[o] += floor((w[0] p[0][o] + w[1] p[1][o] + w[2] p[2][o] + w[3] p[3][o] + den2 / 2) /
/// den2)` for every `o < out.len()`: the bilinear mix of four int32 vectors with the integer
/// weights of [`bilinear_up_token_i8`] (`den2 = (2 agg)^2`), rounded once, half up. Applied to
/// the projections `W m_t` of four tokens it is `W up(m)` without rounding `up(m)` to int8
/// first (the weights sum to `den2`, and `W` is linear). The caller keeps
/// `sum |w| |p| < 2^31`.
pub fn bilinear_mix_add_i32(p: [&[i32]; 4], w: [i32; 4], den2: i32, out: &mut [i32]) {
    let n = out.len();
    let (p0, p1, p2, p3) = (&p[0][..n], &p[1][..n], &p[2][..n], &p[3][..n]);
    let half = den2 / 2;
    if den2 > 0 && (den2 & (den2 - 1)) == 0 {
        let sh = den2.trailing_zeros();
        for o in 0..n {
            let v = w[0] * p0[o] + w[1] * p1[o] + w[2] * p2[o] + w[3] * p3[o];
            out[o] += (v + half) >> sh;
        }
    } else {
        for o in 0..n {
            let v = w[0] * p0[o] + w[1] * p1[o] + w[2] * p2[o] + w[3] * p3[o];
            out[o] += (v + half).div_euclid(den2);
        }
    }
}
