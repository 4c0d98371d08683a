use std::prelude::rust_2021::*;

use super::*;

#[test]
fn bilinear_matches_pytorch_for_scale_4() {
    // torch.nn.functional.interpolate(torch.tensor([[[[0., 1.], [2., 3.]]]]), scale_factor=4,
    // mode="bilinear", align_corners=False)[0, 0, 0] =
    // [0, 0, 0.125, 0.375, 0.625, 0.875, 1, 1].
    let m = [0.0f32, 1.0, 2.0, 3.0];
    let want = [0.0f32, 0.0, 0.125, 0.375, 0.625, 0.875, 1.0, 1.0];
    for (x, &wv) in want.iter().enumerate() {
        let mut o = [0.0f32];
        bilinear_up_token_f32(&m, 2, 2, 1, 4, 0, x, &mut o);
        assert!((o[0] - wv).abs() < 1e-6, "x={x}: {} vs {wv}", o[0]);
    }
    let mut o = [0.0f32];
    bilinear_up_token_f32(&m, 2, 2, 1, 4, 7, 7, &mut o);
    assert_eq!(o[0], 3.0);
}

#[test]
fn pools_pad_at_bottom_right() {
    // A 3x3 single-channel map pooled by 2: windows at the border see only inside cells.
    let x: Vec<f32> = (1..=9).map(|v| v as f32).collect();
    let mut mx = [0.0f32; 4];
    max_pool_f32(&x, 3, 3, 1, 2, &mut mx);
    assert_eq!(mx, [5.0, 6.0, 8.0, 9.0]);
    let mut ag = [0.0f32; 4];
    aggregate_dw_f32(&x, 3, 3, 1, 2, &[1.0, 1.0, 1.0, 1.0], &mut ag);
    assert_eq!(ag, [12.0, 9.0, 15.0, 9.0]);
    let row = [1.0f32, 2.0, 3.0, 4.0, 10.0, 20.0, 30.0, 40.0]; // [c=2][w=4]
    let mut acc = [0.0f32; 4];
    avg_pool_accumulate_row_f32(&row, 2, 4, 2, &mut acc);
    assert_eq!(acc, [3.0, 30.0, 7.0, 70.0]);
}
