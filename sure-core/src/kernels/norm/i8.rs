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
    let (gamma, beta, out) = (&gamma[..n], &beta[..n], &mut out[..n]);
    let residual = residual.map(|(r, rs)| (&r[..n], rs));
    if n <= MAX_FAST {
        // `v` once into a buffer, instead of in each of the three passes. The attention's rows
        // (d = 32) take a buffer of 32, so that zeroing it costs a few stores where the
        // 128-entry one took a `memclr` call of 512 bytes per row (about 3 M instructions per
        // pair on the M7); one code path for both (one copy in flash).
        let mut small = [0.0f32; 32];
        let mut large;
        let v: &mut [f32] = if n <= small.len() {
            &mut small[..n]
        } else {
            large = [0.0f32; MAX_FAST];
            &mut large[..n]
        };
        if in_scale.len() == 1 {
            let s = in_scale[0];
            for (o, &xv) in v.iter_mut().zip(x) {
                *o = xv.into() as f32 * s;
            }
        } else {
            for (o, (&xv, &s)) in v.iter_mut().zip(x.iter().zip(&in_scale[..n])) {
                *o = xv.into() as f32 * s;
            }
        }
        let v = &*v;
        passes(
            || v.iter().copied(),
            gamma,
            beta,
            eps,
            residual,
            out_scale,
            out,
        );
    } else {
        let per_channel = in_scale.len() != 1;
        let scale = |k: usize| in_scale[if per_channel { k } else { 0 }];
        let values = || {
            x.iter()
                .enumerate()
                .map(move |(k, &xv)| xv.into() as f32 * scale(k))
        };
        passes(values, gamma, beta, eps, residual, out_scale, out);
    }
}

/// Rows up to this long take their scaled inputs from a buffer (about a third of the
/// attention layer norm's instructions on the M7 went to recomputing them, with an index check
/// and a scale branch per element).
const MAX_FAST: usize = 128;

/// The three passes of [`layer_norm_i32_i8`] over the scaled inputs `values()` (`n` of them,
/// the length of `gamma`, `beta` and `out`): the mean, the biased variance, then the
/// normalised, scaled, shifted (and residual-added) output quantized to `out_scale`.
#[inline(always)]
fn passes<I: Iterator<Item = f32>>(
    values: impl Fn() -> I,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    residual: Option<(&[i8], f32)>,
    out_scale: f32,
    out: &mut [i8],
) {
    let nf = out.len() as f32;
    let mut sum = 0.0f32;
    for a in values() {
        sum += a;
    }
    let mean = sum / nf;
    let mut ss = 0.0f32;
    for a in values() {
        let dv = a - mean;
        ss += dv * dv;
    }
    let r = 1.0 / math::sqrt(ss / nf + eps);
    let inv = 1.0 / out_scale;
    let terms = out.iter_mut().zip(values()).zip(gamma.iter().zip(beta));
    match residual {
        Some((res, rs)) => {
            for (((o, a), (&g, &b)), &rv) in terms.zip(res) {
                let mut y = (a - mean) * r * g + b;
                y += rv as f32 * rs;
                *o = quantize_f32(y, inv);
            }
        }
        None => {
            for ((o, a), (&g, &b)) in terms {
                let y = (a - mean) * r * g + b;
                *o = quantize_f32(y, inv);
            }
        }
    }
}
