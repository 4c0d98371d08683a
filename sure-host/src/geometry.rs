//! Planar geometry for evaluation: homography estimation (normalised DLT, Levenberg–Marquardt
//! refinement, seeded RANSAC), the HPatches corner error, the AUC of an error curve and the
//! Spearman rank correlation.
//!
//! Everything runs in `f64`. RANSAC is deterministic: the same matches and seed give the same
//! homography on every run and machine. `tools/tests/test_geometry_crosscheck.py` compares this
//! module with OpenCV's `cv2.findHomography` on the same matches.

/// A 3x3 homography, row-major, mapping `[x, y, 1]` of the source image to the destination.
pub type Mat3 = [[f64; 3]; 3];

/// The identity homography.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Applies `h` to the point `p`; `None` where the point maps to infinity.
pub fn apply(h: &Mat3, p: [f64; 2]) -> Option<[f64; 2]> {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    if w.abs() < 1e-12 || !w.is_finite() {
        return None;
    }
    let x = (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w;
    let y = (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w;
    Some([x, y])
}

/// Matrix product `a * b`.
pub fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

/// Inverse of `m`; `None` when it is singular.
pub fn invert(m: &Mat3) -> Option<Mat3> {
    let c =
        |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let cof = [
        [c(1, 1, 2, 2), -c(1, 0, 2, 2), c(1, 0, 2, 1)],
        [-c(0, 1, 2, 2), c(0, 0, 2, 2), -c(0, 0, 2, 1)],
        [c(0, 1, 1, 2), -c(0, 0, 1, 2), c(0, 0, 1, 1)],
    ];
    let det = m[0][0] * cof[0][0] + m[0][1] * cof[0][1] + m[0][2] * cof[0][2];
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = cof[j][i] / det;
        }
    }
    Some(inv)
}

/// The diagonal scaling `diag(sx, sy, 1)`.
pub fn scaling(sx: f64, sy: f64) -> Mat3 {
    [[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]]
}

/// Scales `h` so that `h[2][2] == 1` (when it is not near zero).
pub fn normalize(mut h: Mat3) -> Mat3 {
    let s = h[2][2];
    if s.abs() > 1e-12 {
        for row in h.iter_mut() {
            for v in row.iter_mut() {
                *v /= s;
            }
        }
    }
    h
}

/// Hartley normalisation: a similarity moving the centroid to the origin and the mean distance
/// to it to sqrt(2). `None` for fewer than one point or when all points coincide.
fn hartley(points: &[[f64; 2]]) -> Option<Mat3> {
    let n = points.len() as f64;
    if points.is_empty() {
        return None;
    }
    let cx = points.iter().map(|p| p[0]).sum::<f64>() / n;
    let cy = points.iter().map(|p| p[1]).sum::<f64>() / n;
    let mean_d = points
        .iter()
        .map(|p| ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    if mean_d < 1e-12 || !mean_d.is_finite() {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean_d;
    Some([[s, 0.0, -s * cx], [0.0, s, -s * cy], [0.0, 0.0, 1.0]])
}

/// Eigen-decomposition of a symmetric 9x9 matrix by cyclic Jacobi rotations; returns the
/// eigenvector of the smallest eigenvalue.
#[allow(clippy::needless_range_loop)] // Index form mirrors the rotation formulas.
fn smallest_eigenvector(mut a: [[f64; 9]; 9]) -> [f64; 9] {
    let mut v = [[0.0; 9]; 9];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..100 {
        let off: f64 = (0..9)
            .flat_map(|i| (0..9).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let diag: f64 = (0..9).map(|i| a[i][i] * a[i][i]).sum();
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for p in 0..9 {
            for q in (p + 1)..9 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..9 {
                    let akp = a[k][p];
                    let akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..9 {
                    let apk = a[p][k];
                    let aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let vkp = row[p];
                    let vkq = row[q];
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let min = (0..9)
        .min_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))
        .unwrap_or(8);
    let mut out = [0.0; 9];
    for (k, o) in out.iter_mut().enumerate() {
        *o = v[k][min];
    }
    out
}

/// Least-squares homography from `n >= 4` correspondences by the normalised direct linear
/// transform (smallest eigenvector of `AᵀA` on Hartley-normalised points).
/// `None` for fewer than four points or a degenerate configuration.
pub fn dlt(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Mat3> {
    if src.len() < 4 || src.len() != dst.len() {
        return None;
    }
    let ts = hartley(src)?;
    let td = hartley(dst)?;
    let mut ata = [[0.0f64; 9]; 9];
    for (s, d) in src.iter().zip(dst) {
        let p = apply(&ts, *s)?;
        let q = apply(&td, *d)?;
        let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
        let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for r in [r1, r2] {
            for i in 0..9 {
                for j in 0..9 {
                    ata[i][j] += r[i] * r[j];
                }
            }
        }
    }
    let e = smallest_eigenvector(ata);
    let hn = [[e[0], e[1], e[2]], [e[3], e[4], e[5]], [e[6], e[7], e[8]]];
    let h = mul(&invert(&td)?, &mul(&hn, &ts));
    let h = normalize(h);
    if h.iter().flatten().all(|v| v.is_finite()) && h[2][2].abs() > 1e-12 {
        Some(h)
    } else {
        None
    }
}

/// Squared forward reprojection error `|dst - H src|²` (infinite for points sent to infinity).
pub fn reprojection_error_sq(h: &Mat3, s: [f64; 2], d: [f64; 2]) -> f64 {
    match apply(h, s) {
        Some(p) => (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2),
        None => f64::INFINITY,
    }
}

/// Solves the symmetric positive (semi-)definite system `m x = b` by Gaussian elimination with
/// partial pivoting; `None` when it is singular.
#[allow(clippy::needless_range_loop)] // Index form mirrors the elimination.
fn solve8(mut m: [[f64; 8]; 8], mut b: [f64; 8]) -> Option<[f64; 8]> {
    for col in 0..8 {
        let piv = (col..8).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[piv][col].abs() < 1e-300 {
            return None;
        }
        m.swap(col, piv);
        b.swap(col, piv);
        for row in (col + 1)..8 {
            let f = m[row][col] / m[col][col];
            for k in col..8 {
                m[row][k] -= f * m[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 8];
    for row in (0..8).rev() {
        let s: f64 = ((row + 1)..8).map(|k| m[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / m[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Refines `h` (with `h[2][2] = 1`) by Levenberg–Marquardt on the sum of squared forward
/// reprojection errors over the given correspondences, as OpenCV does after its estimate.
pub fn refine_lm(h: &Mat3, src: &[[f64; 2]], dst: &[[f64; 2]], iterations: usize) -> Mat3 {
    let to_params = |h: &Mat3| {
        [
            h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2], h[2][0], h[2][1],
        ]
    };
    let to_mat = |p: &[f64; 8]| [[p[0], p[1], p[2]], [p[3], p[4], p[5]], [p[6], p[7], 1.0]];
    let cost = |h: &Mat3| -> f64 {
        src.iter()
            .zip(dst)
            .map(|(s, d)| reprojection_error_sq(h, *s, *d))
            .sum()
    };
    let mut params = to_params(&normalize(*h));
    let mut current = cost(&to_mat(&params));
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        let hm = to_mat(&params);
        let mut jtj = [[0.0f64; 8]; 8];
        let mut jtr = [0.0f64; 8];
        for (s, d) in src.iter().zip(dst) {
            let (x, y) = (s[0], s[1]);
            let w = hm[2][0] * x + hm[2][1] * y + 1.0;
            if w.abs() < 1e-12 {
                continue;
            }
            let u = (hm[0][0] * x + hm[0][1] * y + hm[0][2]) / w;
            let v = (hm[1][0] * x + hm[1][1] * y + hm[1][2]) / w;
            let ju = [x / w, y / w, 1.0 / w, 0.0, 0.0, 0.0, -x * u / w, -y * u / w];
            let jv = [0.0, 0.0, 0.0, x / w, y / w, 1.0 / w, -x * v / w, -y * v / w];
            let (ru, rv) = (u - d[0], v - d[1]);
            for i in 0..8 {
                jtr[i] += ju[i] * ru + jv[i] * rv;
                for j in 0..8 {
                    jtj[i][j] += ju[i] * ju[j] + jv[i] * jv[j];
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut m = jtj;
            for (i, row) in m.iter_mut().enumerate() {
                row[i] += lambda * (1.0 + jtj[i][i]);
            }
            let Some(step) = solve8(m, jtr) else {
                lambda *= 10.0;
                continue;
            };
            let mut trial = params;
            for i in 0..8 {
                trial[i] -= step[i];
            }
            let c = cost(&to_mat(&trial));
            if c < current {
                let rel = (current - c) / current.max(1e-300);
                params = trial;
                current = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = rel > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    to_mat(&params)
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
        Self {
            threshold: 3.0,
            max_iterations: 2000,
            confidence: 0.995,
            seed: 0x5eed_5a3e,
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
}

impl RansacResult {
    /// The number of inliers.
    pub fn n_inliers(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

/// SplitMix64: a tiny, well-mixed, seedable generator (enough for sampling).
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 11) as u128 * n as u128) >> 53) as usize
    }
}

/// Whether three points are (nearly) collinear.
fn collinear(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> bool {
    let cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    let scale = ((b[0] - a[0]).hypot(b[1] - a[1])) * ((c[0] - a[0]).hypot(c[1] - a[1]));
    cross.abs() <= 1e-6 * scale.max(1e-12)
}

fn sample_degenerate(pts: &[[f64; 2]; 4]) -> bool {
    (0..4).any(|skip| {
        let t: Vec<[f64; 2]> = (0..4).filter(|&i| i != skip).map(|i| pts[i]).collect();
        collinear(t[0], t[1], t[2])
    })
}

fn inlier_mask(h: &Mat3, src: &[[f64; 2]], dst: &[[f64; 2]], thr_sq: f64) -> Vec<bool> {
    src.iter()
        .zip(dst)
        .map(|(s, d)| reprojection_error_sq(h, *s, *d) <= thr_sq)
        .collect()
}

/// MSAC cost of `h` (Torr & Zisserman): the sum over all correspondences of the squared
/// reprojection error, truncated at the threshold. Lower is better. Unlike the inlier count it
/// prefers, of two models with about as many inliers, the one that fits them more closely: a
/// count can be raised by tilting the model until a few wrong matches near a border slip under
/// the threshold, which moves the corners of the homography by up to a pixel.
fn msac_cost(h: &Mat3, src: &[[f64; 2]], dst: &[[f64; 2]], thr_sq: f64) -> f64 {
    src.iter()
        .zip(dst)
        .map(|(s, d)| reprojection_error_sq(h, *s, *d).min(thr_sq))
        .sum()
}

/// The correspondences of `mask`.
fn masked(src: &[[f64; 2]], dst: &[[f64; 2]], mask: &[bool]) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    src.iter()
        .zip(dst)
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|((s, d), _)| (*s, *d))
        .unzip()
}

/// Least-squares refits on the inliers of `h`, kept while each lowers the MSAC cost (at most
/// 4).
fn local_optimisation(
    mut h: Mat3,
    mut cost: f64,
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    thr_sq: f64,
) -> (f64, Mat3) {
    for _ in 0..4 {
        let (s, d) = masked(src, dst, &inlier_mask(&h, src, dst, thr_sq));
        let Some(fit) = dlt(&s, &d) else { break };
        let c = msac_cost(&fit, src, dst, thr_sq);
        if c >= cost {
            break;
        }
        cost = c;
        h = fit;
    }
    (cost, h)
}

/// Robust homography by RANSAC on minimal samples of four, scored by the MSAC cost (truncated
/// squared error; [`msac_cost`]), with an adaptive number of hypotheses from the inlier ratio
/// of the best, local optimisation of every new best, then least-squares fits and
/// Levenberg–Marquardt refinement on the inliers, kept while they lower the cost. `None` for
/// fewer than four correspondences or when no hypothesis has four inliers.
pub fn ransac_homography(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    params: &RansacParams,
) -> Option<RansacResult> {
    let n = src.len();
    if n < 4 || n != dst.len() {
        return None;
    }
    let thr_sq = params.threshold * params.threshold;
    let mut rng = SplitMix64(params.seed);
    let mut best: Option<(f64, Mat3)> = None;
    let mut needed = params.max_iterations;
    let mut iterations = 0;
    let mut attempts = 0;
    while iterations < needed && attempts < params.max_iterations * 10 {
        attempts += 1;
        let mut idx = [0usize; 4];
        let mut k = 0;
        while k < 4 {
            let i = rng.below(n);
            if !idx[..k].contains(&i) {
                idx[k] = i;
                k += 1;
            }
        }
        let s4 = idx.map(|i| src[i]);
        let d4 = idx.map(|i| dst[i]);
        if sample_degenerate(&s4) || sample_degenerate(&d4) {
            continue;
        }
        iterations += 1;
        let Some(h) = dlt(&s4, &d4) else { continue };
        let cost = msac_cost(&h, src, dst, thr_sq);
        if best.as_ref().is_none_or(|(c, _)| cost < *c) {
            // Local optimisation (as in LO-RANSAC): refit on the new best's inliers while that
            // lowers the cost, so one lucky sample is enough.
            let (cost, h) = local_optimisation(h, cost, src, dst, thr_sq);
            let count = inlier_mask(&h, src, dst, thr_sq)
                .iter()
                .filter(|&&b| b)
                .count();
            best = Some((cost, h));
            let ratio = count as f64 / n as f64;
            let p_good = ratio.powi(4);
            needed = if p_good >= 1.0 - 1e-12 {
                iterations
            } else if p_good <= 0.0 {
                params.max_iterations
            } else {
                let k = (1.0 - params.confidence).ln() / (1.0 - p_good).ln();
                (k.ceil().max(1.0) as usize).min(params.max_iterations)
            };
        }
    }
    let (mut cost, mut h) = best?;
    let mut inliers = inlier_mask(&h, src, dst, thr_sq);
    if inliers.iter().filter(|&&b| b).count() < 4 {
        return None;
    }
    // Refit on the inliers twice (the inlier set can change once the estimate improves).
    for _ in 0..2 {
        let (s, d) = masked(src, dst, &inliers);
        let Some(fit) = dlt(&s, &d) else { break };
        let refined = refine_lm(&fit, &s, &d, 20);
        let c = msac_cost(&refined, src, dst, thr_sq);
        if c >= cost {
            break;
        }
        h = refined;
        cost = c;
        inliers = inlier_mask(&h, src, dst, thr_sq);
    }
    Some(RansacResult {
        h: normalize(h),
        inliers,
        iterations,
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
