//! Planar geometry for evaluation: the homography of `sure-geometry` (normalised DLT,
//! Levenberg–Marquardt refinement, seeded MSAC RANSAC with local optimisation; the same code the
//! firmware runs, here in f64) behind the host's `Vec`-returning API, and the evaluation
//! measures: the HPatches corner error, the AUC of an error curve, the Spearman rank
//! correlation.
//!
//! RANSAC is deterministic: the same matches and seed give the same homography on every run and
//! machine. `tools/tests/test_geometry_crosscheck.py` compares it with OpenCV's
//! `cv2.findHomography` on the same matches.

use sure_geometry::homography as hg;

/// A 3x3 homography, row-major, mapping `[x, y, 1]` of the source image to the destination.
pub type Mat3 = sure_geometry::Mat3<f64>;

/// The identity homography.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub use hg::{apply, invert, mul, normalize, reprojection_error_sq, scaling};

/// Least-squares homography from `n >= 4` correspondences by the normalised DLT. `None` for
/// fewer than four points, a non-finite value or a degenerate configuration.
pub fn dlt(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Mat3> {
    hg::dlt(src, dst, None).ok()
}

/// Refines `h` by Levenberg–Marquardt on the sum of squared forward reprojection errors, as
/// OpenCV does after its estimate (`h` unchanged on invalid input).
pub fn refine_lm(h: &Mat3, src: &[[f64; 2]], dst: &[[f64; 2]], iterations: usize) -> Mat3 {
    hg::refine_lm(h, src, dst, None, iterations).map_or(*h, |r| r.h)
}

/// Parameters of [`ransac_homography`].
#[derive(Clone, Copy, Debug)]
pub struct RansacParams {
    /// Inlier threshold on the forward reprojection error, in pixels of the destination.
    pub threshold: f64,
    /// Largest number of hypotheses (OpenCV's default is 2000).
    pub max_iterations: usize,
    /// Confidence for the adaptive stop (OpenCV's default is 0.995).
    pub confidence: f64,
    /// Seed of the sampler: the same seed gives the same result.
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        let d = hg::RansacParams::<f64>::default();
        Self {
            threshold: d.threshold,
            max_iterations: d.max_iterations,
            confidence: d.confidence,
            seed: d.seed,
        }
    }
}

/// A homography with its inlier mask.
#[derive(Clone, Debug)]
pub struct RansacResult {
    /// The estimate, normalised so that `h[2][2] = 1`.
    pub h: Mat3,
    /// `inliers[i]` is whether correspondence `i` is within the threshold of `h`.
    pub inliers: Vec<bool>,
    /// How many hypotheses were scored.
    pub iterations: usize,
    /// Covariance of the eight free entries of `h` (`sure_geometry::homography::Ransac`).
    pub covariance: Option<[[f64; 8]; 8]>,
}

impl RansacResult {
    /// The number of inliers.
    pub fn n_inliers(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

/// Robust homography (`sure_geometry::homography::ransac`), unweighted. `None` for fewer than
/// four correspondences, a non-finite value, or when no hypothesis has four inliers.
pub fn ransac_homography(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    params: &RansacParams,
) -> Option<RansacResult> {
    ransac_homography_weighted(src, dst, None, params)
}

/// [`ransac_homography`] with per-correspondence weights in the least-squares steps
/// (inverse-variance weights from the matches' uncertainties).
pub fn ransac_homography_weighted(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    weights: Option<&[f64]>,
    params: &RansacParams,
) -> Option<RansacResult> {
    let p = hg::RansacParams {
        threshold: params.threshold,
        max_iterations: params.max_iterations,
        confidence: params.confidence,
        seed: params.seed,
        ..hg::RansacParams::default()
    };
    let mut inliers = vec![false; src.len()];
    let c = hg::Slices::new(src, dst, weights).ok()?;
    let r = hg::ransac(&c, &p, Some(&mut inliers)).ok()?;
    Some(RansacResult {
        h: r.h,
        inliers,
        iterations: r.iterations,
        covariance: r.covariance,
    })
}

/// The HPatches corner error: the mean distance between the four corners of a `width x height`
/// image warped by the ground truth and by the estimate, in pixels of the destination. Corners
/// are the pixel centres `(0, 0), (w-1, 0), (0, h-1), (w-1, h-1)`, as in the LoFTR-family
/// evaluation code. Infinite when a corner maps to infinity.
pub fn corner_error(h_gt: &Mat3, h_est: &Mat3, width: usize, height: usize) -> f64 {
    let (w, h) = ((width.max(1) - 1) as f64, (height.max(1) - 1) as f64);
    let corners = [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]];
    let mut sum = 0.0;
    for c in corners {
        match (apply(h_gt, c), apply(h_est, c)) {
            (Some(a), Some(b)) => sum += (a[0] - b[0]).hypot(a[1] - b[1]),
            _ => return f64::INFINITY,
        }
    }
    sum / 4.0
}

/// Area under the cumulative error curve up to each threshold, divided by the threshold, as
/// LoFTR's `error_auc`: errors are sorted, the recall of the `k`-th smallest is `k / n`, the curve
/// starts at `(0, 0)` and is integrated by the trapezoid rule up to the threshold. Failures
/// count as infinite errors. Returns one value in `[0, 1]` per threshold (0 for no errors).
pub fn error_auc(errors: &[f64], thresholds: &[f64]) -> Vec<f64> {
    let mut e: Vec<f64> = errors
        .iter()
        .map(|&x| if x.is_nan() { f64::INFINITY } else { x })
        .collect();
    e.sort_by(f64::total_cmp);
    let n = e.len();
    thresholds
        .iter()
        .map(|&t| {
            if n == 0 || t <= 0.0 {
                return 0.0;
            }
            // Points of the curve: (0, 0), (e_k, (k+1)/n) for e_k < t, then (t, last recall).
            let mut area = 0.0;
            let (mut px, mut py) = (0.0, 0.0);
            for (k, &x) in e.iter().enumerate() {
                if x >= t {
                    break;
                }
                let y = (k + 1) as f64 / n as f64;
                area += (x - px) * (y + py) / 2.0;
                // LoFTR's curve steps: the segment to e_k keeps the previous recall at its start.
                px = x;
                py = y;
            }
            area += (t - px) * py;
            area / t
        })
        .collect()
}

pub use crate::stats::spearman;

#[cfg(test)]
mod tests {
    use super::*;
    use sure_geometry::SplitMix64;

    const H: Mat3 = [[0.9, 0.05, 12.0], [-0.04, 1.1, -7.0], [1e-4, -2e-4, 1.0]];

    fn grid() -> Vec<[f64; 2]> {
        (0..12)
            .flat_map(|i| (0..9).map(move |j| [i as f64 * 27.0 + 3.0, j as f64 * 25.0 + 5.0]))
            .collect()
    }

    fn max_abs_diff(a: &Mat3, b: &Mat3) -> f64 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn dlt_recovers_exact_homography() {
        let src = grid();
        let dst: Vec<_> = src.iter().map(|p| apply(&H, *p).unwrap()).collect();
        let h = dlt(&src, &dst).unwrap();
        assert!(max_abs_diff(&h, &H) < 1e-8, "{h:?}");
        // Also from a minimal sample (the grid's four corners).
        let idx = [0, 8, 99, 107];
        let h4 = dlt(&idx.map(|i| src[i]), &idx.map(|i| dst[i])).unwrap();
        assert!(max_abs_diff(&h4, &H) < 1e-8, "{h4:?}");
    }

    #[test]
    fn dlt_rejects_degenerate_input() {
        let line: Vec<[f64; 2]> = (0..6).map(|i| [i as f64, 2.0 * i as f64]).collect();
        assert!(dlt(&line[..3], &line[..3]).is_none());
        let same = vec![[1.0, 1.0]; 5];
        assert!(dlt(&same, &same).is_none());
    }

    #[test]
    fn invert_roundtrip() {
        let inv = invert(&H).unwrap();
        assert!(max_abs_diff(&normalize(mul(&H, &inv)), &IDENTITY) < 1e-12);
        assert!(invert(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
    }

    #[test]
    fn ransac_ignores_outliers_and_is_deterministic() {
        let src = grid();
        let mut rng = SplitMix64(7);
        let mut dst: Vec<_> = src.iter().map(|p| apply(&H, *p).unwrap()).collect();
        let n_out = dst.len() * 4 / 10;
        for d in dst.iter_mut().take(n_out) {
            d[0] += 20.0 + rng.below(100) as f64;
            d[1] -= 15.0 + rng.below(80) as f64;
        }
        let p = RansacParams::default();
        let r = ransac_homography(&src, &dst, &p).unwrap();
        assert_eq!(r.n_inliers(), src.len() - n_out);
        assert!(r.inliers[..n_out].iter().all(|&b| !b));
        assert!(corner_error(&H, &r.h, 320, 240) < 1e-6);
        let again = ransac_homography(&src, &dst, &p).unwrap();
        assert_eq!(again.h, r.h);
        assert_eq!(again.iterations, r.iterations);
        assert!(ransac_homography(&src[..3], &dst[..3], &p).is_none());
    }

    /// Precise matches (0.05 px noise) plus a cluster of wrong ones near the right border,
    /// just above the threshold: a model tilted towards the cluster has more inliers and
    /// corners a pixel off. The demo pair with the affine refinement showed this (corner error
    /// 0.05 to 1.0 px by seed with inlier counting, 0.06 px with OpenCV).
    #[test]
    fn ransac_prefers_the_precise_model_over_more_inliers() {
        let mut rng = SplitMix64(11);
        let mut unit = move || rng.below(1 << 20) as f64 / f64::from(1 << 20);
        let (mut src, mut dst) = (Vec::new(), Vec::new());
        for _ in 0..300 {
            let p = [unit() * 319.0, unit() * 239.0];
            let q = apply(&H, p).unwrap();
            src.push(p);
            dst.push([q[0] + 0.1 * (unit() - 0.5), q[1] + 0.1 * (unit() - 0.5)]);
        }
        for _ in 0..40 {
            let p = [280.0 + unit() * 39.0, unit() * 239.0];
            let q = apply(&H, p).unwrap();
            let (r, a) = (1.6 + 1.4 * unit(), unit() * std::f64::consts::TAU);
            src.push(p);
            dst.push([q[0] + r * a.cos(), q[1] + r * a.sin()]);
        }
        for seed in 1..=8 {
            let p = RansacParams {
                threshold: 1.5,
                seed,
                ..RansacParams::default()
            };
            let r = ransac_homography(&src, &dst, &p).unwrap();
            let e = corner_error(&H, &r.h, 320, 240);
            assert!(
                e < 0.1,
                "seed {seed}: corner error {e:.3} px, {} inliers",
                r.n_inliers()
            );
        }
    }

    #[test]
    fn lm_reduces_noisy_error() {
        let src = grid();
        let mut rng = SplitMix64(3);
        let dst: Vec<_> = src
            .iter()
            .map(|p| {
                let q = apply(&H, *p).unwrap();
                [
                    q[0] + rng.below(1000) as f64 / 1000.0 - 0.5,
                    q[1] + rng.below(1000) as f64 / 1000.0 - 0.5,
                ]
            })
            .collect();
        let h0 = dlt(&src, &dst).unwrap();
        let h1 = refine_lm(&h0, &src, &dst, 20);
        let cost = |h: &Mat3| -> f64 {
            src.iter()
                .zip(&dst)
                .map(|(s, d)| reprojection_error_sq(h, *s, *d))
                .sum()
        };
        assert!(cost(&h1) <= cost(&h0));
        assert!(corner_error(&H, &h1, 320, 240) < 0.5);
    }

    #[test]
    fn corner_error_of_a_shift() {
        let shift = [[1.0, 0.0, 3.0], [0.0, 1.0, 4.0], [0.0, 0.0, 1.0]];
        assert!((corner_error(&IDENTITY, &shift, 100, 50) - 5.0).abs() < 1e-12);
        assert_eq!(corner_error(&IDENTITY, &IDENTITY, 100, 50), 0.0);
    }

    #[test]
    fn auc_matches_hand_computation() {
        // Errors 1 and 2 of two pairs, threshold 4: the curve rises to 0.5 at 1, to 1.0 at 2, and
        // stays: area = 0.25 + 0.75 + 2.0 = 3.0, AUC = 0.75.
        let auc = error_auc(&[2.0, 1.0], &[4.0, 1.0]);
        assert!((auc[0] - 0.75).abs() < 1e-12, "{auc:?}");
        assert_eq!(auc[1], 0.0);
        assert_eq!(error_auc(&[0.0, 0.0], &[3.0])[0], 1.0);
        assert_eq!(error_auc(&[f64::INFINITY], &[3.0])[0], 0.0);
        assert_eq!(error_auc(&[], &[3.0])[0], 0.0);
    }

    #[test]
    fn spearman_basics() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert!((spearman(&x, &[10.0, 20.0, 30.0, 40.0, 50.0]).unwrap() - 1.0).abs() < 1e-12);
        assert!((spearman(&x, &[5.0, 4.0, 3.0, 2.0, 1.0]).unwrap() + 1.0).abs() < 1e-12);
        // A monotone but non-linear relation is still 1.
        assert!((spearman(&x, &[1.0, 8.0, 27.0, 64.0, 1000.0]).unwrap() - 1.0).abs() < 1e-12);
        // Ties: scipy.stats.spearmanr([1,2,2,3],[1,2,3,4]) = 0.9486832980505138.
        assert!(
            (spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]).unwrap()
                - 0.948_683_298_050_513_8)
                .abs()
                < 1e-12
        );
        assert!(spearman(&[1.0, 1.0], &[1.0, 2.0]).is_none());
        assert!(spearman(&[1.0], &[1.0]).is_none());
    }
}
