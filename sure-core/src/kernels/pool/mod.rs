//! Pooling and resampling: average pooling of streamed rows (fusion), depth-wise aggregation
//! and max pooling of token maps (attention), bilinear upsampling of one token.

mod reference;
pub use reference::{
    aggregate_dw_f32, avg_pool_accumulate_row_f32, bilinear_up_token_f32, max_pool_f32,
};

#[cfg(test)]
mod tests;

/// The windows of an `agg x agg` pooling with stride `agg` over the token map `x` `[h][w][d]`,
/// clipped at the bottom and right: each output token `out[r][c]` (`[hr][wr][d]`) is filled
/// with `init`, then `f(out_token, in_token, ky, kx)` sees the window's cells inside the map,
/// row by row (the order the float sums round in).
#[inline(always)]
fn for_each_window<T, O: Copy>(
    x: &[T],
    (h, w, d, agg): (usize, usize, usize, usize),
    out: &mut [O],
    init: O,
    mut f: impl FnMut(&mut [O], &[T], usize, usize),
) {
    let (hr, wr) = (h.div_ceil(agg), w.div_ceil(agg));
    for r in 0..hr {
        for c in 0..wr {
            let o = &mut out[(r * wr + c) * d..(r * wr + c + 1) * d];
            o.fill(init);
            for ky in 0..agg.min(h - r * agg) {
                for kx in 0..agg.min(w - c * agg) {
                    let (y, xx) = (r * agg + ky, c * agg + kx);
                    f(o, &x[(y * w + xx) * d..(y * w + xx + 1) * d], ky, kx);
                }
            }
        }
    }
}

mod i8;
pub use self::i8::{
    aggregate_dw_i8, avg_pool_accumulate_row_i8, bilinear_mix_add_i32, bilinear_source,
    bilinear_up_token_i8, max_pool_i8, mix2_i32,
};
#[cfg(test)]
mod tests_i8;
