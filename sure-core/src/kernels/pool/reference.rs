use super::for_each_window;
use crate::kernels::Weight;

/// Adds one image row `row` (`[c][w]`) into the pooled token row `acc` (`[w / f][c]`):
/// `acc[x / f][ch] += row[ch][x]`. After `f` rows the caller divides by `f * f`.
pub fn avg_pool_accumulate_row_f32(row: &[f32], c: usize, w: usize, f: usize, acc: &mut [f32]) {
    for ch in 0..c {
        let r = &row[ch * w..(ch + 1) * w];
        for (x, &v) in r.iter().enumerate() {
            acc[(x / f) * c + ch] += v;
        }
    }
}

/// Depth-wise `agg x agg` convolution with stride `agg` and zero padding at the bottom/right,
/// on a token map `x` `[h][w][d]`, giving `out` `[ceil(h/agg)][ceil(w/agg)][d]`;
/// `weight` is `[d][agg][agg]`.
pub fn aggregate_dw_f32<W: Weight>(
    x: &[f32],
    h: usize,
    w: usize,
    d: usize,
    agg: usize,
    weight: &[W],
    out: &mut [f32],
) {
    for_each_window(x, (h, w, d, agg), out, 0.0, |o, t, ky, kx| {
        for (ch, (ov, &tv)) in o.iter_mut().zip(t).enumerate() {
            *ov += weight[(ch * agg + ky) * agg + kx].f32() * tv;
        }
    });
}

/// `agg x agg` max pooling with stride `agg` (padding = -inf, so windows that run past the
/// bottom/right take the maximum of their cells inside), `[h][w][d]` -> `[hr][wr][d]`.
pub fn max_pool_f32(x: &[f32], h: usize, w: usize, d: usize, agg: usize, out: &mut [f32]) {
    for_each_window(x, (h, w, d, agg), out, f32::NEG_INFINITY, |o, t, _, _| {
        for (ov, &tv) in o.iter_mut().zip(t) {
            // `max` of PyTorch's max_pool2d propagates NaN; f32::max would drop it.
            if tv > *ov || tv.is_nan() {
                *ov = tv;
            }
        }
    });
}

/// Source index and weight of PyTorch's bilinear upsampling (align_corners = false) with an
/// integer scale factor: `src = max((dst + 0.5) / agg - 0.5, 0)`, `i0 = floor(src)`,
/// `i1 = min(i0 + 1, n - 1)`, `lambda = src - i0`.
#[inline]
fn source(dst: usize, agg: usize, n: usize) -> (usize, usize, f32) {
    let scale = 1.0 / agg as f32;
    let src = (scale * (dst as f32 + 0.5) - 0.5).max(0.0);
    let i0 = (src as usize).min(n - 1);
    let i1 = if i0 < n - 1 { i0 + 1 } else { i0 };
    (i0, i1, src - i0 as f32)
}

/// Token `(y, x)` of the bilinear `agg`-times upsampling of `m` `[hr][wr][d]` into `out` `[d]`.
#[allow(clippy::too_many_arguments)]
pub fn bilinear_up_token_f32(
    m: &[f32],
    hr: usize,
    wr: usize,
    d: usize,
    agg: usize,
    y: usize,
    x: usize,
    out: &mut [f32],
) {
    let (y0, y1, ly) = source(y, agg, hr);
    let (x0, x1, lx) = source(x, agg, wr);
    let (hy, hx) = (1.0 - ly, 1.0 - lx);
    let t = |r: usize, c: usize| &m[(r * wr + c) * d..(r * wr + c + 1) * d];
    let (a, b, c, e) = (t(y0, x0), t(y0, x1), t(y1, x0), t(y1, x1));
    for k in 0..d {
        out[k] = hy * (hx * a[k] + lx * b[k]) + ly * (hx * c[k] + lx * e[k]);
    }
}
