//! The statistics every report of the host uses, one definition each: quantiles by linear
//! interpolation between order statistics (numpy's and PyTorch's default, R's type 7; the
//! median is the mean of the two middle values for an even count), the same definition as
//! `sure-core`'s uncertainty filter (`kernels::quantile::quantile_linear_f64`), and Spearman's
//! rank correlation with average ranks for ties.

/// The `q` quantile (`0 <= q <= 1`) of `sorted` (ascending): `pos = q (n - 1)`, linear between
/// the order statistics either side. `None` for an empty slice.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    Some(sorted[lo] + (pos - lo as f64) * (sorted[hi] - sorted[lo]))
}

/// [`quantile_sorted`] of a sorted copy of `v` (NaN sorts last, as `f64::total_cmp` orders).
pub fn quantile(v: &[f64], q: f64) -> Option<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    quantile_sorted(&s, q)
}

/// The median of `v` ([`quantile`] at 0.5).
pub fn median(v: &[f64]) -> Option<f64> {
    quantile(v, 0.5)
}

/// Ranks with ties given their average rank (1-based).
fn ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut r = vec![0.0; values.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && values[order[j + 1]] == values[order[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation (Pearson correlation of the average ranks). `None` for fewer than
/// two finite pairs or when one side is constant. Pairs with a non-finite value are skipped.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    let (fx, fy): (Vec<f64>, Vec<f64>) = x
        .iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (*a, *b))
        .unzip();
    if fx.len() < 2 {
        return None;
    }
    let (rx, ry) = (ranks(&fx), ranks(&fy));
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return None;
    }
    Some(sxy / (sxx * syy).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_and_agree_with_the_core_filter() {
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0]), Some(3.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(quantile(&[0.0, 10.0], 0.25), Some(2.5));
        assert_eq!(quantile(&[5.0, 1.0, 3.0], 1.0), Some(5.0));
        assert_eq!(quantile(&[5.0, 1.0, 3.0], 0.0), Some(1.0));
        // The same definition as sure-core's filter quantile (its lerp differs from this one
        // only in the last bit).
        let v: Vec<f64> = (0..101).map(|k| ((k * 37) % 101) as f64 * 0.25).collect();
        for q in [0.05, 0.5, 0.9, 0.95, 0.999] {
            let f: Vec<f32> = v.iter().map(|&x| x as f32).collect();
            let core = sure_core::kernels::quantile::quantile_linear_f64(&f, q).unwrap();
            let host = quantile(&v, q).unwrap();
            assert!(
                (core - host).abs() <= 1e-12 * host.abs().max(1.0),
                "{q}: {core} vs {host}"
            );
        }
    }
}
