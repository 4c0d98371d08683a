use std::prelude::rust_2021::*;

use super::*;

#[test]
fn linear_equals_textbook_sum() {
    let x: Vec<f32> = (0..7).map(|i| i as f32 * 0.5 - 1.0).collect();
    let w: Vec<f32> = (0..21).map(|i| ((i * 13) % 7) as f32 - 3.0).collect();
    let b = [0.25f32, -1.0, 2.0];
    let mut out = [0.0f32; 3];
    linear_f32(&x, &w, Some(&b), &mut out);
    for o in 0..3 {
        let want: f32 = b[o] + (0..7).map(|i| w[o * 7 + i] * x[i]).sum::<f32>();
        assert!((out[o] - want).abs() < 1e-5);
    }
    linear_f32(&x, &w, None, &mut out);
    assert!((out[0] - (0..7).map(|i| w[i] * x[i]).sum::<f32>()).abs() < 1e-5);
}
