//! LayerNorm with f16 parameters (f32 arithmetic), the twin of `reference.rs`.

use half::f16;

use crate::math;

/// In place: `x = (x - mean) / sqrt(var + eps) * gamma + beta` with f16 `gamma`, `beta`.
pub fn layer_norm_f16(x: &mut [f32], gamma: &[f16], beta: &[f16], eps: f32) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let r = 1.0 / math::sqrt(var + eps);
    for ((v, g), b) in x.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * r * g.to_f32() + b.to_f32();
    }
}
