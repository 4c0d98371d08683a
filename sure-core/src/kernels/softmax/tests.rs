use super::*;

#[test]
fn softmax_sums_to_one_and_survives_large_logits() {
    let mut x = [1000.0f32, 1001.0, 999.0];
    softmax_f32(&mut x);
    let s: f32 = x.iter().sum();
    assert!((s - 1.0).abs() < 1e-6);
    let e = [(-1.0f64).exp(), 1.0, (-2.0f64).exp()];
    let t: f64 = e.iter().sum();
    for k in 0..3 {
        assert!((x[k] as f64 - e[k] / t).abs() < 1e-6);
    }
}
