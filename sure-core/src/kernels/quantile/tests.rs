use super::*;

#[test]
fn equals_numpy_linear_method() {
    // numpy.quantile([3, 1, 4, 1, 5, 9, 2, 6], [0, 0.5, 0.95, 1]) = [1, 3.5, 7.95, 9]
    let data = [3.0f32, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0];
    for &(q, want) in &[(0.0, 1.0), (0.5, 3.5), (0.95, 7.95), (1.0, 9.0)] {
        let mut v = data;
        let got = quantile_linear_f64(&mut v, q).unwrap();
        assert!((got - want).abs() < 1e-12, "q={q}: {got}");
    }
    assert_eq!(quantile_linear_f64(&mut [], 0.5), None);
    assert_eq!(quantile_linear_f64(&mut [2.5], 0.95), Some(2.5));
}
