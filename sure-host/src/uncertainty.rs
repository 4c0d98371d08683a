//! How well uncertainties rank errors: rank correlations and sparsification curves.
//!
//! Sparsification (Ilg et al., "Uncertainty estimates and multi-hypotheses networks for
//! optical flow", ECCV 2018, the usual measure for matching and flow): drop the fraction `f`
//! of matches with the largest uncertainty and take the error of the rest; the *oracle* drops
//! by the true error instead. The area between the two curves of the mean error, each
//! normalised by the mean error of all matches (AUSE), is 0 for an uncertainty that orders the
//! matches exactly as their errors and grows as the ranking gets worse.

use serde::Serialize;

use crate::geometry;

/// Fractions dropped in the reported table.
pub const TABLE_FRACTIONS: [f64; 3] = [0.10, 0.25, 0.50];
/// Fractions `0, 0.05, ..., 0.95` over which AUSE is integrated.
const CURVE_STEPS: usize = 20;

/// One row of a sparsification table.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SparsificationRow {
    /// Fraction of the most uncertain matches dropped.
    pub dropped: f64,
    /// Mean end-point error of the kept matches.
    pub mean_epe: f64,
    /// Median end-point error of the kept matches.
    pub median_epe: f64,
    /// The same two when dropping by the true error (the oracle).
    pub oracle_mean_epe: f64,
    pub oracle_median_epe: f64,
}

/// The sparsification of one uncertainty against the errors.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Sparsification {
    /// Matches with a finite error and a finite uncertainty.
    pub n: usize,
    /// Mean and median error of all of them.
    pub mean_epe: f64,
    pub median_epe: f64,
    /// Rows at [`TABLE_FRACTIONS`].
    pub rows: Vec<SparsificationRow>,
    /// Area between the normalised mean-error curve and the oracle's, fractions 0 to 0.95.
    pub ause: f64,
}

/// The median of ascending `v` (non-empty).
fn median_sorted(v: &[f64]) -> f64 {
    crate::stats::quantile_sorted(v, 0.5).unwrap_or(f64::NAN)
}

/// Errors ordered by `key` ascending (the most certain first), ties in input order.
fn ordered(epe: &[f64], key: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..epe.len()).collect();
    idx.sort_by(|&i, &j| key[i].total_cmp(&key[j]));
    idx.into_iter().map(|i| epe[i]).collect()
}

/// Mean and median of the first `keep` values of `e` (already ordered).
fn kept_stats(e: &[f64], keep: usize) -> (f64, f64) {
    let kept = &e[..keep.max(1).min(e.len())];
    let mean = kept.iter().sum::<f64>() / kept.len() as f64;
    let mut s = kept.to_vec();
    s.sort_by(f64::total_cmp);
    (mean, median_sorted(&s))
}

/// Sparsification of `u` against `epe` (pairs with a non-finite value are left out); `None`
/// for fewer than 2 pairs.
pub fn sparsification(epe: &[f64], u: &[f64]) -> Option<Sparsification> {
    let (e, u): (Vec<f64>, Vec<f64>) = epe
        .iter()
        .zip(u)
        .filter(|(e, u)| e.is_finite() && u.is_finite())
        .map(|(e, u)| (*e, *u))
        .unzip();
    let n = e.len();
    if n < 2 {
        return None;
    }
    let by_u = ordered(&e, &u);
    let by_e = ordered(&e, &e);
    let keep_of = |f: f64| n - ((f * n as f64).round() as usize).min(n - 1);
    let (mean_all, median_all) = kept_stats(&by_e, n);
    let rows = TABLE_FRACTIONS
        .iter()
        .map(|&f| {
            let k = keep_of(f);
            let (m, md) = kept_stats(&by_u, k);
            let (om, omd) = kept_stats(&by_e, k);
            SparsificationRow {
                dropped: f,
                mean_epe: m,
                median_epe: md,
                oracle_mean_epe: om,
                oracle_median_epe: omd,
            }
        })
        .collect();
    let norm = if mean_all > 0.0 { mean_all } else { 1.0 };
    let gap: Vec<f64> = (0..CURVE_STEPS)
        .map(|s| {
            let k = keep_of(s as f64 / CURVE_STEPS as f64);
            (kept_stats(&by_u, k).0 - kept_stats(&by_e, k).0) / norm
        })
        .collect();
    let step = 1.0 / CURVE_STEPS as f64;
    let ause = gap.windows(2).map(|w| 0.5 * (w[0] + w[1]) * step).sum();
    Some(Sparsification {
        n,
        mean_epe: mean_all,
        median_epe: median_all,
        rows,
        ause,
    })
}

/// The median of the per-group Spearman correlations of `epe` with `u`, over groups (pairs)
/// with at least `min_n` finite values; `None` when no group qualifies.
pub fn median_group_spearman(groups: &[(Vec<f64>, Vec<f64>)], min_n: usize) -> Option<f64> {
    let mut r: Vec<f64> = groups
        .iter()
        .filter(|(e, _)| e.iter().filter(|v| v.is_finite()).count() >= min_n)
        .filter_map(|(e, u)| geometry::spearman(e, u))
        .collect();
    if r.is_empty() {
        return None;
    }
    r.sort_by(f64::total_cmp);
    Some(median_sorted(&r))
}

/// The median of `|x - 1|` (`x` the ratios of a quantized to a float uncertainty), and the
/// median ratio itself; finite ratios only.
pub fn ratio_stats(ratios: &[f64]) -> Option<(f64, f64)> {
    let mut r: Vec<f64> = ratios.iter().copied().filter(|v| v.is_finite()).collect();
    if r.is_empty() {
        return None;
    }
    r.sort_by(f64::total_cmp);
    let med = median_sorted(&r);
    let mut d: Vec<f64> = r.iter().map(|v| (v - 1.0).abs()).collect();
    d.sort_by(f64::total_cmp);
    Some((med, median_sorted(&d)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_perfect_uncertainty_is_the_oracle() {
        let e: Vec<f64> = (1..=100).map(f64::from).collect();
        let u: Vec<f64> = e.iter().map(|v| v * v).collect();
        let s = sparsification(&e, &u).unwrap();
        assert_eq!(s.n, 100);
        assert!(s.ause.abs() < 1e-12);
        let half = &s.rows[2];
        assert_eq!(half.dropped, 0.5);
        assert_eq!(half.mean_epe, half.oracle_mean_epe);
        assert!((half.mean_epe - 25.5).abs() < 1e-12);
        assert!((s.mean_epe - 50.5).abs() < 1e-12);
    }

    #[test]
    fn a_reversed_uncertainty_is_worse_than_a_random_one() {
        let e: Vec<f64> = (1..=200).map(f64::from).collect();
        let rev: Vec<f64> = e.iter().map(|v| -v).collect();
        // a fixed scramble
        let scr: Vec<f64> = (0..200)
            .map(|k| f64::from((k * 7919 % 200) as u32))
            .collect();
        let (a_rev, a_scr) = (
            sparsification(&e, &rev).unwrap().ause,
            sparsification(&e, &scr).unwrap().ause,
        );
        assert!(a_rev > a_scr && a_scr > 0.05, "{a_rev} {a_scr}");
        // Dropping by a reversed uncertainty makes the mean error grow.
        let s = sparsification(&e, &rev).unwrap();
        assert!(s.rows[2].mean_epe > s.mean_epe);
    }

    #[test]
    fn non_finite_values_are_left_out_and_tiny_inputs_are_none() {
        let s =
            sparsification(&[1.0, f64::INFINITY, 2.0, 3.0], &[1.0, 2.0, f64::NAN, 3.0]).unwrap();
        assert_eq!(s.n, 2);
        assert!(sparsification(&[1.0], &[1.0]).is_none());
    }

    #[test]
    fn group_medians_and_ratios() {
        let up = (vec![1.0, 2.0, 3.0, 4.0], vec![1.0, 2.0, 3.0, 4.0]);
        let down = (vec![1.0, 2.0, 3.0, 4.0], vec![4.0, 3.0, 2.0, 1.0]);
        let small = (vec![1.0, 2.0], vec![2.0, 1.0]);
        let m = median_group_spearman(&[up.clone(), up, down, small], 3).unwrap();
        assert!((m - 1.0).abs() < 1e-12);
        let (med, dev) = ratio_stats(&[0.9, 1.0, 1.2, f64::NAN]).unwrap();
        assert!((med - 1.0).abs() < 1e-12 && (dev - 0.1).abs() < 1e-12);
    }
}
