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
    if n <= MAX_FAST
        && (in_scale.len() == 1 || in_scale.len() >= n)
        && gamma.len() >= n
        && beta.len() >= n
        && out.len() >= n
        && residual.is_none_or(|(r, _)| r.len() >= n)
    {
        let mut buf = [0.0f32; MAX_FAST];
        layer_norm_buffered(
            x,
            in_scale,
            gamma,
            beta,
            eps,
            residual,
            out_scale,
            out,
            &mut buf[..n],
        );
        return;
    }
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

/// Longest row that [`layer_norm_i32_i8`] takes through [`layer_norm_buffered`].
const MAX_FAST: usize = 128;

/// [`layer_norm_i32_i8`] with every slice checked once by the caller and `v` computed once
/// into `v` (`n` entries) instead of in each of the three passes: the same operations in the
/// same order, so the same bits, without the per-element index checks and scale branch (about a
/// third of the attention layer norm's instructions on the M7).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn layer_norm_buffered<T: Copy + Into<i32>>(
    x: &[T],
    in_scale: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    residual: Option<(&[i8], f32)>,
    out_scale: f32,
    out: &mut [i8],
    v: &mut [f32],
) {
    let n = v.len();
    if in_scale.len() == 1 {
        let s = in_scale[0];
        for (o, &xv) in v.iter_mut().zip(x) {
            *o = xv.into() as f32 * s;
        }
    } else {
        for ((o, &xv), &s) in v.iter_mut().zip(x).zip(in_scale) {
            *o = xv.into() as f32 * s;
        }
    }
    let nf = n as f32;
    let mut sum = 0.0f32;
    for &a in v.iter() {
        sum += a;
    }
    let mean = sum / nf;
    let mut ss = 0.0f32;
    for &a in v.iter() {
        let dv = a - mean;
        ss += dv * dv;
    }
    let r = 1.0 / math::sqrt(ss / nf + eps);
    let inv = 1.0 / out_scale;
    let terms = out[..n]
        .iter_mut()
        .zip(v.iter())
        .zip(gamma.iter().zip(beta));
    match residual {
        Some((res, rs)) => {
            for (((o, &a), (&g, &b)), &rv) in terms.zip(res) {
                let mut y = (a - mean) * r * g + b;
                y += rv as f32 * rs;
                *o = quantize_f32(y, inv);
            }
        }
        None => {
            for ((o, &a), (&g, &b)) in terms {
                let y = (a - mean) * r * g + b;
                *o = quantize_f32(y, inv);
            }
        }
    }
}
