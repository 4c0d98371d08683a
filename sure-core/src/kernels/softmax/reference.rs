use crate::math;

/// In place: `x_k = exp(x_k - max) / sum_j exp(x_j - max)`.
pub fn softmax_f32(x: &mut [f32]) {
    let m = x.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
    let mut sum = 0.0;
    for v in x.iter_mut() {
        *v = math::exp(*v - m);
        sum += *v;
    }
    let r = 1.0 / sum;
    for v in x.iter_mut() {
        *v *= r;
    }
}
