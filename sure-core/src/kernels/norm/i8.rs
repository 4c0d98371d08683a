//! LayerNorm of the int8 path: an f32 island (see `crate::quant`) from integer inputs to an
//! int8 output.

use crate::math;
use crate::quant::quantize_f32;

/// `out = q(LN(v) * gamma + beta [+ residual])` with `v[k] = x[k] * in_scale[k]` (`in_scale`
/// has one entry, broadcast, or one per channel), biased variance, and `q` the int8 quantizer
/// of scale `out_scale`. `residual`, if given, is an int8 vector and its scale, added in f32
/// before quantizing (the attention layer's `x + norm2(..)`).
#[allow(clippy::too_many_arguments)]
pub fn layer_norm_i32_i8<T: Copy + Into<i32>>(
    x: &[T],
    in_scale: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    residual: Option<(&[i8], f32)>,
    out_scale: f32,
    out: &mut [i8],
) {
    let n = x.len();
    let sc = |k: usize| {
        if in_scale.len() == 1 {
            in_scale[0]
        } else {
            in_scale[k]
        }
    };
    let v = |k: usize| x[k].into() as f32 * sc(k);
    let nf = n as f32;
    let mut sum = 0.0f32;
    for k in 0..n {
        sum += v(k);
    }
    let mean = sum / nf;
    let mut ss = 0.0f32;
    for k in 0..n {
        let dv = v(k) - mean;
        ss += dv * dv;
    }
    let r = 1.0 / math::sqrt(ss / nf + eps);
    let inv = 1.0 / out_scale;
    for k in 0..n {
        let mut y = (v(k) - mean) * r * gamma[k] + beta[k];
        if let Some((res, rs)) = residual {
            y += res[k] as f32 * rs;
        }
        out[k] = quantize_f32(y, inv);
    }
}
