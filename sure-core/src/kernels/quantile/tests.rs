use super::*;

#[test]
fn equals_numpy_linear_method() {
    // numpy.quantile([3, 1, 4, 1, 5, 9, 2, 6], [0, 0.5, 0.95, 1]) = [1, 3.5, 7.95, 9]
    let data = [3.0f32, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0];
    for &(q, want) in &[(0.0, 1.0), (0.5, 3.5), (0.95, 7.95), (1.0, 9.0)] {
        let got = quantile_linear_f64(&data, q).unwrap();
        assert!((got - want).abs() < 1e-12, "q={q}: {got}");
    }
    assert_eq!(quantile_linear_f64(&[], 0.5), None);
    assert_eq!(quantile_linear_f64(&[2.5], 0.95), Some(2.5));
}

/// The rank search gives the bits of the sorted order's interpolation, with ties, signed
/// zeros and infinities, for every length up to 40 and quantiles across [0, 1].
#[test]
fn equals_the_sorted_interpolation_bit_for_bit() {
    let mut next = crate::quant::testing::xorshift(0x9E37_79B9_7F4A_7C15);
    let pool = [
        -0.0f32,
        0.0,
        1.5,
        1.5,
        -3.25,
        1e-30,
        f32::INFINITY,
        -f32::INFINITY,
        2.0,
    ];
    for n in 1..=40 {
        let v: std::vec::Vec<f32> = (0..n)
            .map(|_| match next() % 3 {
                0 => pool[(next() % pool.len() as u64) as usize],
                _ => (next() % 2001) as f32 / 100.0 - 10.0,
            })
            .collect();
        let mut sorted = v.clone();
        sorted.sort_by(f32::total_cmp);
        for q in [0.0, 0.05, 0.25, 0.5, 0.9, 0.95, 0.999, 1.0] {
            let pos = q * (n - 1) as f64;
            let lo = (libm::floor(pos) as usize).min(n - 1);
            let hi = if (lo as f64) < pos { lo + 1 } else { lo }.min(n - 1);
            let (a, b) = (sorted[lo] as f64, sorted[hi] as f64);
            let w = pos - lo as f64;
            let want = if w < 0.5 {
                a + w * (b - a)
            } else {
                b - (b - a) * (1.0 - w)
            };
            let got = quantile_linear_f64(&v, q).unwrap();
            assert_eq!(got.to_bits(), want.to_bits(), "n {n} q {q}: {v:?}");
        }
    }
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
