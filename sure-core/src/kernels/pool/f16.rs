//! f16-weight twin of the depth-wise aggregation in `reference.rs`.

use half::f16;

/// [`super::aggregate_dw_f32`] with `weight` `[d][agg][agg]` in f16.
pub fn aggregate_dw_f16(
    x: &[f32],
    h: usize,
    w: usize,
    d: usize,
    agg: usize,
    weight: &[f16],
    out: &mut [f32],
) {
    let (hr, wr) = (h.div_ceil(agg), w.div_ceil(agg));
    for r in 0..hr {
        for c in 0..wr {
            let o = &mut out[(r * wr + c) * d..(r * wr + c + 1) * d];
            o.fill(0.0);
            for ky in 0..agg.min(h - r * agg) {
                for kx in 0..agg.min(w - c * agg) {
                    let (y, xx) = (r * agg + ky, c * agg + kx);
                    let t = &x[(y * w + xx) * d..(y * w + xx + 1) * d];
                    for (ch, (ov, &tv)) in o.iter_mut().zip(t).enumerate() {
                        *ov += weight[(ch * agg + ky) * agg + kx].to_f32() * tv;
                    }
                }
            }
        }
    }
}
