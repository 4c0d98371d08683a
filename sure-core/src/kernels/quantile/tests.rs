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

#[test]
fn ranks_without_a_buffer_equal_the_sorted_order() {
    use super::rank::{from_total_key, key_of_rank, total_key};
    let v = [
        3.5f32,
        -0.0,
        0.0,
        -2.0,
        7.25,
        3.5,
        f32::INFINITY,
        -1e-30,
        1e-30,
        -f32::INFINITY,
        2.0,
    ];
    let mut sorted = v;
    sorted.sort_by(f32::total_cmp);
    for (k, want) in sorted.iter().enumerate() {
        let got = key_of_rank(|| v.iter().map(|&x| total_key(x)), k).map(from_total_key);
        assert_eq!(got.map(f32::to_bits), Some(want.to_bits()), "rank {k}");
    }
    assert_eq!(
        key_of_rank(|| v.iter().map(|&x| total_key(x)), v.len()),
        None
    );
    assert_eq!(key_of_rank(core::iter::empty, 0), None);
    for x in v {
        assert_eq!(from_total_key(total_key(x)).to_bits(), x.to_bits());
    }
}
