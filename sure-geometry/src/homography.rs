//! Robust homography between two frames.
//!
//! [`ransac`] is what the firmware and the host call: minimal samples of four drawn by the
//! seeded [`SplitMix64`], each fitted by the normalised DLT ([`dlt`]) and scored by MSAC (the
//! squared forward reprojection error truncated at the threshold, Torr and Zisserman); every
//! new best is locally optimised (least-squares refits on its inliers while they lower the
//! cost, as in LO-RANSAC); the number of hypotheses adapts to the best's inlier ratio; the
//! winner is refitted on its inliers and refined by Levenberg-Marquardt ([`refine_lm`]), kept
//! while that lowers the cost. OpenCV's `findHomography(RANSAC)` runs the same steps
//! without MSAC and LO; `tools/tests/test_geometry_crosscheck.py` compares the two.
//!
//! **Weights.** With `weights`, correspondence `i` counts `w_i` times in every least-squares
//! step (the DLT refits and Levenberg-Marquardt): inverse-variance weights, `w_i = 1 / var_i`
//! with `var_i` the match's positional variance, give the maximum-likelihood fit under
//! Gaussian errors of unequal size. Sampling and scoring are unweighted: the threshold
//! decides inliers, the weights only how much each inlier pulls.
//!
//! **Covariance.** [`Ransac::covariance`] is the covariance of the eight free entries of `H`
//! (`h33 = 1`, row-major) from the final Levenberg-Marquardt step, `s^2 (J^T W J)^-1` with the
//! a-posteriori variance factor `s^2 = sum_i w_i |r_i|^2 / (2 n - 8)`: it scales with how well
//! the inliers actually agree, whatever the scale of the weights.
//!
//! Everything works in the caller's memory: the inlier mask is the caller's slice; the
//! least-squares steps run over the selected correspondences in place (no copy of the inliers).

use crate::{Error, Mat3, Point, Real, SplitMix64};
use nalgebra::{SMatrix, SVector};

/// Correspondences a homography needs.
pub const MIN_POINTS: usize = 4;

/// The variance floor for the `sure` matcher's match variances (`u_a + u_e`, cells^2 of the
/// model-input grid): (0.008 px)^2, below every refined match's variance seen (3.5e-6 cells^2
/// on the demo pair). The firmware's fit and `sure eval hpatches --weights inverse-variance`
/// both use it.
pub const MATCH_VARIANCE_FLOOR: f32 = 1e-6;

/// The weight of a match with positional variance `variance` (any unit): `1 / variance`,
/// with the variance floored at `floor` so that no weight is infinite, and 0 for a NaN or
/// infinite variance (the match then only votes in RANSAC's scoring).
pub fn inverse_variance_weight<T: Real>(variance: T, floor: T) -> T {
    if variance.finite() {
        T::one() / variance.max(floor)
    } else {
        T::zero()
    }
}

/// The correspondences a fit reads, by index: slices ([`Slices`]) on the host, the match
/// records themselves in the firmware (no copy of 1,200 points into another buffer).
pub trait Correspondences<T> {
    /// Number of correspondences.
    fn len(&self) -> usize;
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Point `i` in the source image.
    fn src(&self, i: usize) -> Point<T>;
    /// Point `i` in the destination image.
    fn dst(&self, i: usize) -> Point<T>;
    /// Weight of correspondence `i` in the least-squares steps (finite, `>= 0`; 1 unweighted).
    fn weight(&self, i: usize) -> T;
}

/// Correspondences in slices, optionally weighted.
#[derive(Clone, Copy, Debug)]
pub struct Slices<'a, T> {
    src: &'a [Point<T>],
    dst: &'a [Point<T>],
    weights: Option<&'a [T]>,
}

impl<'a, T: Real> Slices<'a, T> {
    /// `src[i] <-> dst[i]`, weighted by `weights[i]` when given; an error unless every slice
    /// has one entry per correspondence.
    pub fn new(
        src: &'a [Point<T>],
        dst: &'a [Point<T>],
        weights: Option<&'a [T]>,
    ) -> Result<Self, Error> {
        let n = src.len();
        let other = if dst.len() != n {
            Some(dst.len())
        } else {
            weights.map(<[T]>::len).filter(|&l| l != n)
        };
        match other {
            Some(other) => Err(Error::LengthMismatch { src: n, other }),
            None => Ok(Slices { src, dst, weights }),
        }
    }
}

impl<'a, T> Slices<'a, T> {
    /// Unweighted, without the length check (the caller's arrays have equal lengths).
    pub(crate) fn pair(src: &'a [Point<T>], dst: &'a [Point<T>]) -> Self {
        Slices {
            src,
            dst,
            weights: None,
        }
    }
}

impl<T: Real> Correspondences<T> for Slices<'_, T> {
    fn len(&self) -> usize {
        self.src.len()
    }
    fn src(&self, i: usize) -> Point<T> {
        self.src[i]
    }
    fn dst(&self, i: usize) -> Point<T> {
        self.dst[i]
    }
    fn weight(&self, i: usize) -> T {
        self.weights.map_or(T::one(), |w| w[i])
    }
}

/// The identity.
pub fn identity<T: Real>() -> Mat3<T> {
    let (o, z) = (T::one(), T::zero());
    [[o, z, z], [z, o, z], [z, z, o]]
}

/// Applies `h` to `p`; `None` where the point maps to infinity.
pub fn apply<T: Real>(h: &Mat3<T>, p: Point<T>) -> Option<Point<T>> {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    if w.abs() < T::c(1e-12) || !w.finite() {
        return None;
    }
    let x = (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w;
    let y = (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w;
    Some([x, y])
}

/// `a * b`.
pub fn mul<T: Real>(a: &Mat3<T>, b: &Mat3<T>) -> Mat3<T> {
    let mut out = [[T::zero(); 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

/// The inverse of `m`; `None` when it is singular.
pub fn invert<T: Real>(m: &Mat3<T>) -> Option<Mat3<T>> {
    let c =
        |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let cof = [
        [c(1, 1, 2, 2), -c(1, 0, 2, 2), c(1, 0, 2, 1)],
        [-c(0, 1, 2, 2), c(0, 0, 2, 2), -c(0, 0, 2, 1)],
        [c(0, 1, 1, 2), -c(0, 0, 1, 2), c(0, 0, 1, 1)],
    ];
    let det = m[0][0] * cof[0][0] + m[0][1] * cof[0][1] + m[0][2] * cof[0][2];
    if det.abs() < T::tiny() || !det.finite() {
        return None;
    }
    let mut inv = [[T::zero(); 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = cof[j][i] / det;
        }
    }
    Some(inv)
}

/// `diag(sx, sy, 1)`.
pub fn scaling<T: Real>(sx: T, sy: T) -> Mat3<T> {
    let (o, z) = (T::one(), T::zero());
    [[sx, z, z], [z, sy, z], [z, z, o]]
}

/// `h / h33` (unchanged when `h33` is near zero).
pub fn normalize<T: Real>(mut h: Mat3<T>) -> Mat3<T> {
    let s = h[2][2];
    if s.abs() > T::c(1e-12) {
        for v in h.iter_mut().flatten() {
            *v /= s;
        }
    }
    h
}

/// `|dst - H src|^2`, infinite for a point sent to infinity.
pub fn reprojection_error_sq<T: Real>(h: &Mat3<T>, s: Point<T>, d: Point<T>) -> T {
    match apply(h, s) {
        Some(p) => (p[0] - d[0]) * (p[0] - d[0]) + (p[1] - d[1]) * (p[1] - d[1]),
        None => T::max_value().unwrap_or_else(T::one),
    }
}

/// Checks the values: finite coordinates, finite non-negative weights.
pub(crate) fn check<T: Real>(c: &dyn Correspondences<T>) -> Result<(), Error> {
    for i in 0..c.len() {
        let (p, q, w) = (c.src(i), c.dst(i), c.weight(i));
        let ok = p[0].finite() && p[1].finite() && q[0].finite() && q[1].finite();
        if !(ok && w.finite() && w >= T::zero()) {
            return Err(Error::NonFinite { index: i });
        }
    }
    Ok(())
}

/// RANSAC's checks of its input: a mask of one entry per correspondence, finite values, at
/// least `min` correspondences.
pub(crate) fn check_ransac_input<T: Real>(
    c: &dyn Correspondences<T>,
    mask: Option<&[bool]>,
    min: usize,
) -> Result<(), Error> {
    let n = c.len();
    if let Some(m) = mask.filter(|m| m.len() != n) {
        return Err(Error::LengthMismatch {
            src: n,
            other: m.len(),
        });
    }
    check(c)?;
    if n < min {
        return Err(Error::TooFew {
            got: n,
            needed: min,
        });
    }
    Ok(())
}

/// Hartley normalisation of the points `p(i)` for the `count` indices `sel` picks: a
/// similarity moving their centroid to the origin and their mean distance to it to sqrt(2).
pub(crate) fn hartley<T: Real>(
    n: usize,
    sel: &dyn Fn(usize) -> Option<T>,
    p: &dyn Fn(usize) -> Point<T>,
    count: usize,
) -> Result<Mat3<T>, Error> {
    let cnt = T::c(count as f64);
    let (mut cx, mut cy) = (T::zero(), T::zero());
    for i in (0..n).filter(|&i| sel(i).is_some()) {
        cx += p(i)[0];
        cy += p(i)[1];
    }
    let (cx, cy) = (cx / cnt, cy / cnt);
    let mut mean_d = T::zero();
    for i in (0..n).filter(|&i| sel(i).is_some()) {
        let (dx, dy) = (p(i)[0] - cx, p(i)[1] - cy);
        mean_d += (dx * dx + dy * dy).sqrt();
    }
    let mean_d = mean_d / cnt;
    if mean_d < T::c(1e-12) || !mean_d.finite() {
        return Err(Error::Degenerate);
    }
    let s = T::c(core::f64::consts::SQRT_2) / mean_d;
    let (o, z) = (T::one(), T::zero());
    Ok([[s, z, -s * cx], [z, s, -s * cy], [z, z, o]])
}

/// The normalised DLT on the correspondences `sel` picks, `sel(i) = Some(weight)`: on
/// Hartley-normalised points, the weighted least-squares solution of the linear equations
/// `h11 x + h12 y + h13 - (h31 x + h32 y) u = u` (and the same for `v`) with `h33 = 1`, by
/// Cholesky on the 8x8 normal equations (exact for a minimal sample of four), mapped back and
/// scaled to `h33 = 1`. Fixing `h33` is safe after the normalisation: there `h33` is the
/// image of the source centroid, which a homography between two views of points in front of
/// both cameras keeps finite. One 8x8 Cholesky serves this and Levenberg-Marquardt (the
/// firmware's flash holds one), instead of a 9x9 eigen-decomposition. The inputs must be
/// finite ([`check`] does that for the public entry points).
#[inline(never)]
fn dlt_selected<T: Real>(
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
) -> Result<Mat3<T>, Error> {
    let n = c.len();
    let count = (0..n).filter(|&i| sel(i).is_some()).count();
    if count < MIN_POINTS {
        return Err(Error::TooFew {
            got: count,
            needed: MIN_POINTS,
        });
    }
    let ts = hartley(n, sel, &|i| c.src(i), count)?;
    let td = hartley(n, sel, &|i| c.dst(i), count)?;
    let mut m = SMatrix::<T, 8, 8>::zeros();
    let mut r = SVector::<T, 8>::zeros();
    let (o, z) = (T::one(), T::zero());
    for i in 0..n {
        let Some(w) = sel(i) else { continue };
        let (Some(p), Some(q)) = (apply(&ts, c.src(i)), apply(&td, c.dst(i))) else {
            return Err(Error::Degenerate);
        };
        let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
        let a1 = [x, y, o, z, z, z, -x * u, -y * u];
        let a2 = [z, z, z, x, y, o, -x * v, -y * v];
        for (a, b) in [(a1, u), (a2, v)] {
            for j in 0..8 {
                let aj = a[j] * w;
                r[j] += aj * b;
                for k in j..8 {
                    m[(j, k)] += aj * a[k];
                }
            }
        }
    }
    let e = solve8(&m, &r).ok_or(Error::Degenerate)?;
    let hn = [[e[0], e[1], e[2]], [e[3], e[4], e[5]], [e[6], e[7], o]];
    let h = normalize(mul(&invert(&td).ok_or(Error::Degenerate)?, &mul(&hn, &ts)));
    if h.iter().flatten().all(|v| v.finite()) && h[2][2].abs() > T::c(1e-12) {
        Ok(h)
    } else {
        Err(Error::Degenerate)
    }
}

/// Solves `m x = b` for a symmetric positive-definite `m` of which only the upper triangle is
/// read, by Cholesky; `None` when `m` is not positive definite (a degenerate system) or the
/// solution is not finite.
#[inline(never)]
fn solve8<T: Real>(m: &SMatrix<T, 8, 8>, b: &SVector<T, 8>) -> Option<SVector<T, 8>> {
    let mut full = *m;
    for j in 0..8 {
        for k in 0..j {
            full[(j, k)] = full[(k, j)];
        }
    }
    let x = full.cholesky()?.solve(b);
    x.iter().all(|v| v.finite()).then_some(x)
}

/// Least-squares homography from all `n >= 4` correspondences by the normalised DLT, each
/// weighted by `weights[i]` when given.
pub fn dlt<T: Real>(
    src: &[Point<T>],
    dst: &[Point<T>],
    weights: Option<&[T]>,
) -> Result<Mat3<T>, Error> {
    let c = Slices::new(src, dst, weights)?;
    check(&c)?;
    dlt_selected(&c, &|i| Some(c.weight(i)))
}

/// A Levenberg-Marquardt result.
#[derive(Clone, Copy, Debug)]
pub struct Lm<T> {
    /// The refined homography, `h33 = 1`.
    pub h: Mat3<T>,
    /// `sum_i w_i |r_i|^2` at `h`.
    pub cost: T,
    /// Covariance of the eight free entries of `h` (row-major, `h33` fixed), `s^2 (J^T W
    /// J)^-1` with `s^2 = cost / (2 n - 8)`; `None` with no redundancy (`n <= 4`) or a
    /// singular system.
    pub covariance: Option<[[T; 8]; 8]>,
}

/// `J^T W J` and `J^T W r` of the forward reprojection residuals at `h` over the selected
/// correspondences, and the selected count.
#[inline(never)]
fn normal_equations<T: Real>(
    h: &Mat3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
) -> (SMatrix<T, 8, 8>, SVector<T, 8>, usize) {
    let mut jtj = SMatrix::<T, 8, 8>::zeros();
    let mut jtr = SVector::<T, 8>::zeros();
    let mut count = 0;
    let z = T::zero();
    for i in 0..c.len() {
        let Some(wt) = sel(i) else { continue };
        count += 1;
        let [x, y] = c.src(i);
        let d = c.dst(i);
        let w = h[2][0] * x + h[2][1] * y + T::one();
        if w.abs() < T::c(1e-12) {
            continue;
        }
        let u = (h[0][0] * x + h[0][1] * y + h[0][2]) / w;
        let v = (h[1][0] * x + h[1][1] * y + h[1][2]) / w;
        let ju = [x / w, y / w, T::one() / w, z, z, z, -x * u / w, -y * u / w];
        let jv = [z, z, z, x / w, y / w, T::one() / w, -x * v / w, -y * v / w];
        let (ru, rv) = (u - d[0], v - d[1]);
        for a in 0..8 {
            jtr[a] += wt * (ju[a] * ru + jv[a] * rv);
            for b in a..8 {
                jtj[(a, b)] += wt * (ju[a] * ju[b] + jv[a] * jv[b]);
            }
        }
    }
    for a in 0..8 {
        for b in 0..a {
            jtj[(a, b)] = jtj[(b, a)];
        }
    }
    (jtj, jtr, count)
}

fn lm_cost<T: Real>(
    h: &Mat3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
) -> T {
    let mut cost = T::zero();
    for i in 0..c.len() {
        if let Some(w) = sel(i) {
            cost += w * reprojection_error_sq(h, c.src(i), c.dst(i));
        }
    }
    cost
}

fn to_params<T: Real>(h: &Mat3<T>) -> [T; 8] {
    [
        h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2], h[2][0], h[2][1],
    ]
}

fn to_mat<T: Real>(p: &[T; 8]) -> Mat3<T> {
    [
        [p[0], p[1], p[2]],
        [p[3], p[4], p[5]],
        [p[6], p[7], T::one()],
    ]
}

/// Levenberg-Marquardt on `sum_i w_i |dst_i - H src_i|^2` over the selected correspondences,
/// from `h` (damping `lambda (1 + diag)`, as OpenCV refines its estimate).
#[inline(never)]
fn refine_lm_selected<T: Real>(
    h: &Mat3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
    iterations: usize,
) -> Lm<T> {
    let mut params = to_params(&normalize(*h));
    let mut current = lm_cost(&to_mat(&params), c, sel);
    let mut lambda = T::c(1e-3);
    for _ in 0..iterations {
        let (jtj, jtr, _) = normal_equations(&to_mat(&params), c, sel);
        let mut improved = false;
        for _ in 0..10 {
            let mut m = jtj;
            for a in 0..8 {
                m[(a, a)] += lambda * (T::one() + jtj[(a, a)]);
            }
            let Some(step) = solve8(&m, &jtr) else {
                lambda *= T::c(10.0);
                continue;
            };
            let mut trial = params;
            for (t, s) in trial.iter_mut().zip(step.iter()) {
                *t -= *s;
            }
            let cost = lm_cost(&to_mat(&trial), c, sel);
            if cost < current {
                let rel = (current - cost) / current.max(T::tiny());
                params = trial;
                current = cost;
                lambda = (lambda / T::c(10.0)).max(T::c(1e-12));
                // Converged once a step gains less than the float type can tell apart in a
                // sum over many points (1e-12 in f64; 16 epsilons, 1.9e-6, in f32, whose
                // cost sums wander by that much from rounding alone).
                improved = rel > T::c(1e-12).max(T::c(16.0) * T::default_epsilon());
                break;
            }
            lambda *= T::c(10.0);
        }
        if !improved {
            break;
        }
    }
    let h = to_mat(&params);
    let (jtj, _, count) = normal_equations(&h, c, sel);
    // (J^T W J)^-1 column by column through the same solver.
    let covariance = if count > MIN_POINTS {
        let s2 = current / T::c((2 * count - 8) as f64);
        let mut cov = [[T::zero(); 8]; 8];
        let mut ok = true;
        for k in 0..8 {
            let mut e = SVector::<T, 8>::zeros();
            e[k] = T::one();
            match solve8(&jtj, &e) {
                Some(col) => (0..8).for_each(|a| cov[a][k] = col[a] * s2),
                None => ok = false,
            }
        }
        ok.then_some(cov)
    } else {
        None
    };
    Lm {
        h,
        cost: current,
        covariance,
    }
}

/// Refines `h` by Levenberg-Marquardt over all correspondences (weighted by `weights` when
/// given), at most `iterations` steps.
pub fn refine_lm<T: Real>(
    h: &Mat3<T>,
    src: &[Point<T>],
    dst: &[Point<T>],
    weights: Option<&[T]>,
    iterations: usize,
) -> Result<Lm<T>, Error> {
    let c = Slices::new(src, dst, weights)?;
    check(&c)?;
    Ok(refine_lm_selected(
        h,
        &c,
        &|i| Some(c.weight(i)),
        iterations,
    ))
}

/// Parameters of [`ransac`].
#[derive(Clone, Copy, Debug)]
pub struct RansacParams<T> {
    /// Inlier threshold on the forward reprojection error, in pixels of the destination.
    pub threshold: T,
    /// Most hypotheses scored (OpenCV's default is 2000).
    pub max_iterations: usize,
    /// Confidence of the adaptive stop (OpenCV's default is 0.995).
    pub confidence: T,
    /// Seed of the sampler.
    pub seed: u64,
    /// Levenberg-Marquardt steps of each final refit.
    pub lm_iterations: usize,
}

impl<T: Real> Default for RansacParams<T> {
    fn default() -> Self {
        Self {
            threshold: T::c(3.0),
            max_iterations: 2000,
            confidence: T::c(0.995),
            seed: 0x5eed_5a3e,
            lm_iterations: 20,
        }
    }
}

/// A robust homography.
#[derive(Clone, Copy, Debug)]
pub struct Ransac<T> {
    /// The estimate, `h33 = 1`.
    pub h: Mat3<T>,
    /// Correspondences within the threshold of `h` (the `true` entries of the mask).
    pub n_inliers: usize,
    /// Hypotheses scored.
    pub iterations: usize,
    /// The MSAC cost of `h` (sum of squared errors truncated at the threshold, px^2).
    pub cost: T,
    /// Covariance of the eight free entries of `h` from the last Levenberg-Marquardt refit on
    /// the inliers (see the module doc); `None` when no refit was kept or it had no redundancy.
    pub covariance: Option<[[T; 8]; 8]>,
}

/// Hypotheses needed to draw one all-inlier sample with probability `confidence` when a
/// sample is all inliers with probability `p_good`, at most `max`: `log(1 - confidence) /
/// log(1 - p_good)`. `ln_1p` keeps a tiny `p_good` from rounding `1 - p_good` to 1 (in f32
/// below 6e-8, an inlier ratio under 1.6 % for four points), which would give an infinite
/// quotient and, rounded, a stop after one hypothesis.
pub(crate) fn adaptive_iterations<T: Real>(p_good: T, confidence: T, max: usize) -> usize {
    if !(p_good > T::zero()) {
        return max;
    }
    iterations_for((-p_good).ln_1p(), confidence, max)
}

/// [`adaptive_iterations`] for draws that alternate between two kinds, whose samples are all
/// inliers with probabilities `p_a` and `p_b`: `k` draws miss with probability
/// `((1 - p_a) (1 - p_b))^(k / 2)`, so the denominator is the mean of the two logarithms.
pub(crate) fn adaptive_iterations_alternating<T: Real>(
    p_a: T,
    p_b: T,
    confidence: T,
    max: usize,
) -> usize {
    if !(p_a > T::zero() || p_b > T::zero()) {
        return max;
    }
    let denom = ((-p_a).ln_1p() + (-p_b).ln_1p()) * T::c(0.5);
    iterations_for(denom, confidence, max)
}

/// `log(1 - confidence) / denom`, rounded up, at least 1 and at most `max` (`max` unless
/// `denom` is negative).
fn iterations_for<T: Real>(denom: T, confidence: T, max: usize) -> usize {
    if !(denom < T::zero()) {
        return max;
    }
    let k = (T::one() - confidence).ln() / denom;
    if !k.finite() {
        return max;
    }
    (k.ceil().max(T::one()).as_f64() as usize).min(max)
}

/// Whether three points are (nearly) collinear.
fn collinear<T: Real>(a: Point<T>, b: Point<T>, c: Point<T>) -> bool {
    let (bx, by, cx, cy) = (b[0] - a[0], b[1] - a[1], c[0] - a[0], c[1] - a[1]);
    let cross = bx * cy - by * cx;
    let scale = (bx * bx + by * by).sqrt() * (cx * cx + cy * cy).sqrt();
    cross.abs() <= T::c(1e-6) * scale.max(T::c(1e-12))
}

/// Whether any three of the four points are collinear.
fn sample_degenerate<T: Real>(p: &[Point<T>; 4]) -> bool {
    collinear(p[1], p[2], p[3])
        || collinear(p[0], p[2], p[3])
        || collinear(p[0], p[1], p[3])
        || collinear(p[0], p[1], p[2])
}

/// MSAC cost: `sum_i min(|r_i|^2, thr^2)`; lower is better. Unlike an inlier count it
/// prefers, of two models with about as many inliers, the one that fits them more closely.
#[inline(never)]
fn msac_cost<T: Real>(h: &Mat3<T>, c: &dyn Correspondences<T>, thr_sq: T) -> T {
    msac_cost_below(h, c, thr_sq, None)
}

/// [`msac_cost`], stopping as soon as the partial sum reaches `bound` (a hypothesis that
/// cannot beat the best so far; the terms are non-negative, so the comparison with the best
/// comes out the same).
#[inline(never)]
fn msac_cost_below<T: Real>(
    h: &Mat3<T>,
    c: &dyn Correspondences<T>,
    thr_sq: T,
    bound: Option<T>,
) -> T {
    let mut cost = T::zero();
    for i in 0..c.len() {
        cost += reprojection_error_sq(h, c.src(i), c.dst(i)).min(thr_sq);
        if bound.is_some_and(|b| cost >= b) {
            return cost;
        }
    }
    cost
}

fn count_inliers<T: Real>(h: &Mat3<T>, c: &dyn Correspondences<T>, thr_sq: T) -> usize {
    (0..c.len())
        .filter(|&i| reprojection_error_sq(h, c.src(i), c.dst(i)) <= thr_sq)
        .count()
}

/// Robust homography (module doc) of the correspondences `c` (their weights weight the
/// least-squares steps); `inliers`, when given (one entry per correspondence), receives the
/// final inlier mask. Errors: a mask of another length, a NaN or infinite value, fewer than
/// four correspondences, or no hypothesis with four inliers.
pub fn ransac<T: Real>(
    c: &impl Correspondences<T>,
    params: &RansacParams<T>,
    inliers: Option<&mut [bool]>,
) -> Result<Ransac<T>, Error> {
    ransac_dyn(c, params, inliers)
}

/// [`ransac`] through one instance per float type (the firmware's flash holds one copy).
#[inline(never)]
pub(crate) fn ransac_dyn<T: Real>(
    c: &dyn Correspondences<T>,
    params: &RansacParams<T>,
    inliers: Option<&mut [bool]>,
) -> Result<Ransac<T>, Error> {
    let n = c.len();
    check_ransac_input(c, inliers.as_deref(), MIN_POINTS)?;
    let thr_sq = params.threshold * params.threshold;
    let inliers_of = |h: Mat3<T>| {
        move |i: usize| {
            (reprojection_error_sq(&h, c.src(i), c.dst(i)) <= thr_sq).then(|| c.weight(i))
        }
    };
    let mut rng = SplitMix64(params.seed);
    let mut best: Option<(T, Mat3<T>)> = None;
    let mut needed = params.max_iterations;
    let (mut iterations, mut attempts) = (0usize, 0usize);
    while iterations < needed && attempts < params.max_iterations * 10 {
        attempts += 1;
        let idx: [usize; MIN_POINTS] = rng.distinct(n);
        let s4 = idx.map(|i| c.src(i));
        let d4 = idx.map(|i| c.dst(i));
        if sample_degenerate(&s4) || sample_degenerate(&d4) {
            continue;
        }
        iterations += 1;
        let sample = Slices {
            src: &s4,
            dst: &d4,
            weights: None,
        };
        let Ok(h) = dlt_selected(&sample, &|_| Some(T::one())) else {
            continue;
        };
        let cost = msac_cost_below(&h, c, thr_sq, best.as_ref().map(|(b, _)| *b));
        if best.as_ref().is_none_or(|(b, _)| cost < *b) {
            // Local optimisation: weighted least-squares refits on the new best's inliers
            // while they lower the cost (at most 4), so one lucky sample is enough.
            let (mut cost, mut h) = (cost, h);
            for _ in 0..4 {
                let Ok(fit) = dlt_selected(c, &inliers_of(h)) else {
                    break;
                };
                let f = msac_cost(&fit, c, thr_sq);
                if f >= cost {
                    break;
                }
                (cost, h) = (f, fit);
            }
            let count = count_inliers(&h, c, thr_sq);
            best = Some((cost, h));
            let ratio = T::c(count as f64 / n as f64);
            let p_good = ratio * ratio * ratio * ratio;
            needed = if p_good >= T::one() - T::c(1e-12) {
                iterations
            } else {
                adaptive_iterations(p_good, params.confidence, params.max_iterations)
            };
        }
    }
    let (mut cost, mut h) = best.ok_or(Error::NoModel)?;
    if count_inliers(&h, c, thr_sq) < MIN_POINTS {
        return Err(Error::NoModel);
    }
    // Refit on the inliers twice (the inlier set can change once the estimate improves).
    let mut covariance = None;
    for _ in 0..2 {
        let Ok(fit) = dlt_selected(c, &inliers_of(h)) else {
            break;
        };
        let lm = refine_lm_selected(&fit, c, &inliers_of(h), params.lm_iterations);
        let f = msac_cost(&lm.h, c, thr_sq);
        if f >= cost {
            break;
        }
        (h, cost, covariance) = (lm.h, f, lm.covariance);
    }
    let mut n_inliers = 0;
    let mut mask = inliers;
    for i in 0..n {
        let inlier = reprojection_error_sq(&h, c.src(i), c.dst(i)) <= thr_sq;
        n_inliers += usize::from(inlier);
        if let Some(m) = mask.as_deref_mut() {
            m[i] = inlier;
        }
    }
    Ok(Ransac {
        h: normalize(h),
        n_inliers,
        iterations,
        cost,
        covariance,
    })
}

#[cfg(test)]
mod tests;
