use super::*;

#[test]
fn normalised_token_has_zero_mean_unit_variance() {
    let mut x = [1.0f32, 2.0, 3.0, 10.0];
    layer_norm_f32(&mut x, &[1.0; 4], &[0.0; 4], 1e-5);
    let mean: f32 = x.iter().sum::<f32>() / 4.0;
    let var: f32 = x.iter().map(|v| v * v).sum::<f32>() / 4.0;
    assert!(
        mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4,
        "{mean} {var}"
    );
    let mut y = [2.0f32, 2.0];
    layer_norm_f32(&mut y, &[3.0, 3.0], &[0.5, -0.5], 1e-5);
    assert_eq!(y, [0.5, -0.5]);
}
