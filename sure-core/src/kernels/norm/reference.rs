use crate::kernels::Weight;
use crate::math;

/// In place: `x = (x - mean) / sqrt(var + eps) * gamma + beta` (biased variance, as PyTorch).
pub fn layer_norm_f32<W: Weight>(x: &mut [f32], gamma: &[W], beta: &[W], eps: f32) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let r = 1.0 / math::sqrt(var + eps);
    for ((v, &g), &b) in x.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * r * g.f32() + b.f32();
    }
}
