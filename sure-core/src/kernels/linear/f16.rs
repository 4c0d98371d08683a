//! f16-weight twins of `reference.rs` (f32 activations and accumulation).

use half::f16;

/// `sum_i w[i] x[i]` with f16 weights, in the four-lane order of [`super::dot_f32`].
#[inline]
pub fn dot_f16(w: &[f16], x: &[f32]) -> f32 {
    let n = w.len().min(x.len());
    let mut acc = [0.0f32; 4];
    let chunks = n / 4;
    for k in 0..chunks {
        for l in 0..4 {
            acc[l] += w[4 * k + l].to_f32() * x[4 * k + l];
        }
    }
    let mut tail = 0.0;
    for k in 4 * chunks..n {
        tail += w[k].to_f32() * x[k];
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `out[o] = bias[o] + sum_i w[o][i] x[i]` with `w` `[out.len()][x.len()]` in f16.
pub fn linear_f16(x: &[f32], w: &[f16], bias: Option<&[f16]>, out: &mut [f32]) {
    let n_in = x.len();
    for (o, ov) in out.iter_mut().enumerate() {
        let acc = dot_f16(&w[o * n_in..(o + 1) * n_in], x);
        *ov = match bias {
            Some(b) => acc + b[o].to_f32(),
            None => acc,
        };
    }
}
