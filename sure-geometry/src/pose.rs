//! Relative pose of a calibrated camera between two frames: the essential matrix, its rotation
//! and translation direction, and their covariance.
//!
//! Convention: a point `X1` in the first camera's frame is `X2 = R X1 + t` in the second's, so
//! that normalised image points (`K^-1 [u, v, 1]`) satisfy `x2^T E x1 = 0` with `E = [t]x R`.
//! `t` has unit length: two views fix the translation's direction, not its length.
//!
//! [`ransac`] is what the firmware and the host call, on correspondences already in normalised
//! image coordinates ([`Calibrated`] normalises pixel matches on the fly):
//! 1. minimal samples of eight drawn by the seeded [`SplitMix64`], each fitted by the
//!    **normalised eight-point algorithm** ([`eight_point`]): Hartley-normalised points, the
//!    null vector of the 9x9 normal matrix by nalgebra's symmetric eigen-decomposition, then
//!    the nearest essential matrix (singular values `(1, 1, 0)`, by nalgebra's SVD);
//! 2. MSAC scoring on the squared Sampson distance truncated at the threshold;
//! 3. local optimisation of every new best (weighted eight-point refits on its inliers while
//!    they lower the cost, LO-RANSAC), an adaptive number of hypotheses;
//! 4. decomposition of the winner into its four `(R, t)` and the **cheirality check**: the one
//!    that puts the most inliers in front of both cameras (each inlier triangulated by the
//!    two-ray least-squares depths);
//! 5. a second start from the scene's plane: a robust homography of the same correspondences
//!    decomposed into its eight motions (Faugeras), the one with most inliers in front and the
//!    lowest MSAC cost as an essential matrix. Matches on one plane (a downward-looking drone,
//!    a wall filling the view) fit a whole family of essential matrices, and an exact plane
//!    gives no eight-point solution at all; on the rendered pose set this start took SIFT's
//!    pose AUC@5 from 62.6 to 92.0 (`tests/data/pose-mini`). Both starts are refined as below
//!    and the lower MSAC cost wins. Two views of one plane allow two motions (the two-fold
//!    ambiguity); an exactly planar scene gets one of them;
//! 6. **Levenberg-Marquardt on the Sampson distances** of the inliers over the five degrees of
//!    freedom (a rotation increment `R <- exp([w]x) R`, and the translation direction moved in
//!    its tangent plane), weighted, kept while it lowers the MSAC cost; the covariance of those
//!    five parameters, `s^2 (J^T W J)^-1` with `s^2 = sum_i w_i r_i^2 / (n - 5)`.
//!
//! **Why the eight-point and not the five-point solver.** Nistér's five-point solver needs a
//! degree-10 polynomial (or a 10x10 non-symmetric eigenproblem) per sample and returns up to ten
//! solutions to score; the eight-point is one linear solve with one solution, small in flash and
//! the same code for f32 and f64. Its cost is the sample size: at an inlier ratio `p` RANSAC
//! needs `log(1 - c) / log(1 - p^8)` samples instead of `... p^5`: at `c = 0.999`, 38 against
//! 20 at `p = 0.8`, 1,765 against 218 at `p = 0.5`. The matcher's matches at the paper's 0.5 px
//! threshold have `p` from below 0.1 to 0.95 on the rendered pose set, so the host evaluation
//! allows 10,000 hypotheses (`sure_host::pose_eval::MAX_ITERATIONS`; at 1,000 some pairs never
//! drew a clean sample) and the firmware's budget caps its own. LO-RANSAC plus
//! Levenberg-Marquardt remove the eight-point's known bias from the final estimate. A scene
//! that is a single plane is degenerate for it (as for every essential-matrix solver without a
//! homography fallback); the firmware fits the homography as well.
//!
//! The threshold is in normalised image units; [`threshold_from_pixels`] converts a pixel
//! threshold with the mean focal length, as LoFTR's and E-LoFTR's pose evaluation does (0.5 px
//! in the paper's tables).
//!
//! Everything works in the caller's memory (the inlier mask is the caller's slice) on fixed-size
//! matrices on the stack.

use crate::homography::{
    adaptive_iterations, adaptive_iterations_alternating, check, check_ransac_input, hartley,
    Correspondences, Slices,
};
use crate::{Error, Mat3, Point, Real, SplitMix64};
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, SymmetricEigen, Vector3, SVD};

/// Correspondences the eight-point algorithm needs.
pub const MIN_POINTS: usize = 8;

/// Pinhole intrinsics: pixel `(u, v)` is the normalised point `((u - cx) / fx, (v - cy) / fy)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics<T> {
    /// Focal length along x, pixels.
    pub fx: T,
    /// Focal length along y, pixels.
    pub fy: T,
    /// Principal point x, pixels.
    pub cx: T,
    /// Principal point y, pixels.
    pub cy: T,
}

impl<T: Real> Intrinsics<T> {
    /// Checked intrinsics: finite, positive focal lengths.
    pub fn new(fx: T, fy: T, cx: T, cy: T) -> Result<Self, Error> {
        let finite = fx.finite() && fy.finite() && cx.finite() && cy.finite();
        if !finite || fx <= T::zero() || fy <= T::zero() {
            return Err(Error::InvalidIntrinsics);
        }
        Ok(Self { fx, fy, cx, cy })
    }

    /// From a camera matrix `[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`; an error for a skew `s`
    /// above `1e-6 fx`, a bottom row other than `[0, 0, 1]` or invalid values.
    pub fn from_matrix(k: &Mat3<T>) -> Result<Self, Error> {
        let small = |v: T, scale: T| v.abs() <= T::c(1e-6) * scale.abs().max(T::one());
        let shape = small(k[0][1], k[0][0])
            && small(k[1][0], k[1][1])
            && small(k[2][0], T::one())
            && small(k[2][1], T::one())
            && small(k[2][2] - T::one(), T::one());
        if !shape {
            return Err(Error::InvalidIntrinsics);
        }
        Self::new(k[0][0], k[1][1], k[0][2], k[1][2])
    }

    /// The same camera for an image resized by `(sx, sy)` (pixel centres at half-integers, as
    /// `image`'s resize and OpenCV place them).
    pub fn scaled(&self, sx: T, sy: T) -> Self {
        let h = T::c(0.5);
        Self {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + h) * sx - h,
            cy: (self.cy + h) * sy - h,
        }
    }

    /// The same camera for coordinates that put pixel centres at `i + 0.5` (sure's matches)
    /// when these intrinsics put them at `i` (OpenCV's calibrations).
    pub fn for_half_pixel_centres(&self) -> Self {
        let h = T::c(0.5);
        Self {
            cx: self.cx + h,
            cy: self.cy + h,
            ..*self
        }
    }

    /// The normalised image point of pixel `p`.
    pub fn normalize(&self, p: Point<T>) -> Point<T> {
        [(p[0] - self.cx) / self.fx, (p[1] - self.cy) / self.fy]
    }
}

/// A pixel threshold in normalised image units: `px` over the mean of the two cameras' four
/// focal lengths.
pub fn threshold_from_pixels<T: Real>(px: T, k1: &Intrinsics<T>, k2: &Intrinsics<T>) -> T {
    px * T::c(4.0) / (k1.fx + k1.fy + k2.fx + k2.fy)
}

/// Pixel correspondences seen through two calibrated cameras, normalised on the fly (no copy).
#[derive(Clone, Copy, Debug)]
pub struct Calibrated<'a, C, T> {
    pixels: &'a C,
    k1: Intrinsics<T>,
    k2: Intrinsics<T>,
}

impl<'a, C, T: Real> Calibrated<'a, C, T> {
    /// `pixels` (source image seen by `k1`, destination by `k2`).
    pub fn new(pixels: &'a C, k1: Intrinsics<T>, k2: Intrinsics<T>) -> Self {
        Self { pixels, k1, k2 }
    }
}

impl<C: Correspondences<T>, T: Real> Correspondences<T> for Calibrated<'_, C, T> {
    fn len(&self) -> usize {
        self.pixels.len()
    }
    fn src(&self, i: usize) -> Point<T> {
        self.k1.normalize(self.pixels.src(i))
    }
    fn dst(&self, i: usize) -> Point<T> {
        self.k2.normalize(self.pixels.dst(i))
    }
    fn weight(&self, i: usize) -> T {
        self.pixels.weight(i)
    }
}

fn to_mat3<T: Real>(m: &Matrix3<T>) -> Mat3<T> {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

fn from_mat3<T: Real>(m: &Mat3<T>) -> Matrix3<T> {
    Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    )
}

fn cross_matrix<T: Real>(t: &Vector3<T>) -> Matrix3<T> {
    let z = T::zero();
    Matrix3::new(z, -t[2], t[1], t[2], z, -t[0], -t[1], t[0], z)
}

/// `E = [t]x R`.
pub fn essential_from_pose<T: Real>(r: &Mat3<T>, t: &[T; 3]) -> Mat3<T> {
    to_mat3(&(cross_matrix(&Vector3::new(t[0], t[1], t[2])) * from_mat3(r)))
}

/// Iteration caps of the decompositions (far above what 3x3 and 9x9 need; a cap turns a
/// pathological input into an error instead of a long loop).
const MAX_SWEEPS: usize = 200;

/// The essential matrix nearest `m` in the Frobenius norm, scaled to singular values
/// `(1, 1, 0)`.
fn nearest_essential<T: Real>(m: &Matrix3<T>) -> Result<Matrix3<T>, Error> {
    let svd =
        SVD::try_new(*m, true, true, T::default_epsilon(), MAX_SWEEPS).ok_or(Error::Degenerate)?;
    let (u, v_t) = (
        svd.u.ok_or(Error::Degenerate)?,
        svd.v_t.ok_or(Error::Degenerate)?,
    );
    if svd.singular_values[1] <= T::tiny() {
        return Err(Error::Degenerate);
    }
    let d = Matrix3::from_diagonal(&Vector3::new(T::one(), T::one(), T::zero()));
    let e = u * d * v_t;
    if e.iter().all(|v| v.finite()) {
        Ok(e)
    } else {
        Err(Error::Degenerate)
    }
}

/// The row of `x2^T E x1 = 0` in the nine entries of `E` (row-major) for `p <-> q` after the
/// Hartley normalisations `ts`, `td` (scale and shift only).
fn epipolar_row<T: Real>(ts: &Matrix3<T>, td: &Matrix3<T>, p: Point<T>, q: Point<T>) -> [T; 9] {
    let x = ts[(0, 0)] * p[0] + ts[(0, 2)];
    let y = ts[(1, 1)] * p[1] + ts[(1, 2)];
    let u = td[(0, 0)] * q[0] + td[(0, 2)];
    let v = td[(1, 1)] * q[1] + td[(1, 2)];
    [u * x, u * y, u, v * x, v * y, v, x, y, T::one()]
}

/// The normalised eight-point algorithm on the correspondences `sel` picks (`sel(i) =
/// Some(weight)`): the weighted least-squares `E` of `x2^T E x1 = 0` on Hartley-normalised
/// points, projected to the nearest essential matrix.
#[inline(never)]
fn eight_point_selected<T: Real>(
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
) -> Result<Matrix3<T>, Error> {
    let n = c.len();
    let count = (0..n).filter(|&i| sel(i).is_some()).count();
    if count < MIN_POINTS {
        return Err(Error::TooFew {
            got: count,
            needed: MIN_POINTS,
        });
    }
    let ts = from_mat3(&hartley(n, sel, &|i| c.src(i), count)?);
    let td = from_mat3(&hartley(n, sel, &|i| c.dst(i), count)?);
    let mut m = SMatrix::<T, 9, 9>::zeros();
    for i in 0..n {
        let Some(w) = sel(i) else { continue };
        let a = epipolar_row(&ts, &td, c.src(i), c.dst(i));
        for j in 0..9 {
            let aj = a[j] * w;
            for k in j..9 {
                m[(j, k)] += aj * a[k];
            }
        }
    }
    for j in 0..9 {
        for k in 0..j {
            m[(j, k)] = m[(k, j)];
        }
    }
    let eig =
        SymmetricEigen::try_new(m, T::default_epsilon(), MAX_SWEEPS).ok_or(Error::Degenerate)?;
    let vals = eig.eigenvalues;
    let (mut lo, mut hi) = (0, 0);
    for k in 1..9 {
        if vals[k] < vals[lo] {
            lo = k;
        }
        if vals[k] > vals[hi] {
            hi = k;
        }
    }
    // A null space of more than one dimension (a planar or otherwise critical configuration):
    // the second smallest eigenvalue is zero too.
    let second = (0..9)
        .filter(|&k| k != lo)
        .map(|k| vals[k])
        .fold(vals[hi], |a, b| a.min(b));
    if !(second > T::c(10.0) * T::default_epsilon() * vals[hi]) {
        return Err(Error::Degenerate);
    }
    let f = eig.eigenvectors.column(lo);
    let fn_ = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    nearest_essential(&(td.transpose() * fn_ * ts))
}

/// The eight-point algorithm on a minimal sample: the null vector of the 8x9 system on
/// Hartley-normalised points by Gaussian elimination with full pivoting (a few hundred
/// operations, where the 9x9 eigen-decomposition of [`eight_point_selected`] costs tens of
/// thousands of instructions on the M7), projected to the nearest essential matrix. The same
/// solution as the least-squares one for eight points (an exact null vector), up to rounding.
/// Degenerate when the system's rank is below eight (the last pivot below `1e-6` of the
/// first, about f32's resolution of a rank drop).
#[inline(never)]
fn eight_point_minimal<T: Real>(
    src: &[Point<T>; MIN_POINTS],
    dst: &[Point<T>; MIN_POINTS],
) -> Result<Matrix3<T>, Error> {
    let c = Slices::pair(src, dst);
    let one = |_: usize| Some(T::one());
    let ts = from_mat3(&hartley(MIN_POINTS, &one, &|i| c.src(i), MIN_POINTS)?);
    let td = from_mat3(&hartley(MIN_POINTS, &one, &|i| c.dst(i), MIN_POINTS)?);
    let mut a = [[T::zero(); 9]; MIN_POINTS];
    for (row, (p, q)) in a.iter_mut().zip(src.iter().zip(dst)) {
        *row = epipolar_row(&ts, &td, *p, *q);
    }
    // Full pivoting: `col[k]` is the unknown eliminated at step k; the one left over is free.
    let mut col = [0usize, 1, 2, 3, 4, 5, 6, 7, 8];
    let mut first = T::zero();
    for k in 0..MIN_POINTS {
        let (mut pr, mut pc, mut best) = (k, k, T::zero());
        for (r, row) in a.iter().enumerate().skip(k) {
            for (cc, v) in row.iter().enumerate().skip(k) {
                if v.abs() > best {
                    (pr, pc, best) = (r, cc, v.abs());
                }
            }
        }
        if k == 0 {
            first = best;
        }
        if !(best > T::c(1e-6) * first) || !(best > T::tiny()) {
            return Err(Error::Degenerate);
        }
        a.swap(k, pr);
        for row in a.iter_mut() {
            row.swap(k, pc);
        }
        col.swap(k, pc);
        let pivot_row = a[k];
        for row in a.iter_mut().skip(k + 1) {
            let f = row[k] / pivot_row[k];
            if f != T::zero() {
                for (x, p) in row[k..].iter_mut().zip(&pivot_row[k..]) {
                    *x -= f * *p;
                }
            }
        }
    }
    // Back-substitution with the free unknown (column 8 after the swaps) set to 1.
    let mut z = [T::zero(); 9];
    z[8] = T::one();
    for k in (0..MIN_POINTS).rev() {
        let mut s = a[k][8];
        for j in k + 1..MIN_POINTS {
            s += a[k][j] * z[j];
        }
        z[k] = -s / a[k][k];
    }
    let mut f = [T::zero(); 9];
    for (k, &cidx) in col.iter().enumerate() {
        f[cidx] = z[k];
    }
    if !f.iter().all(|v| v.finite()) {
        return Err(Error::Degenerate);
    }
    let fn_ = Matrix3::new(f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]);
    nearest_essential(&(td.transpose() * fn_ * ts))
}

/// The essential matrix of all `n >= 8` correspondences (normalised image coordinates) by the
/// normalised eight-point algorithm, each weighted by `weights[i]` when given.
pub fn eight_point<T: Real>(c: &impl Correspondences<T>) -> Result<Mat3<T>, Error> {
    check(c)?;
    eight_point_selected(c, &|i| Some(c.weight(i))).map(|e| to_mat3(&e))
}

fn homogeneous<T: Real>(p: Point<T>) -> Vector3<T> {
    Vector3::new(p[0], p[1], T::one())
}

/// The signed Sampson distance of `x1 <-> x2` under `e` (normalised units), and its gradient
/// with respect to the nine entries of `e` (row-major) when `grad` is given.
fn sampson<T: Real>(
    e: &Matrix3<T>,
    p: Point<T>,
    q: Point<T>,
    grad: Option<&mut [T; 9]>,
) -> Option<T> {
    let (x1, x2) = (homogeneous(p), homogeneous(q));
    let l = e * x1;
    let lt = e.transpose() * x2;
    let num = x2.dot(&l);
    let d = l[0] * l[0] + l[1] * l[1] + lt[0] * lt[0] + lt[1] * lt[1];
    if !(d > T::tiny()) {
        return None;
    }
    let sd = d.sqrt();
    let r = num / sd;
    if let Some(g) = grad {
        let two = T::c(2.0);
        let k = num / (two * d);
        for i in 0..3 {
            for j in 0..3 {
                let mut dd = T::zero();
                if i < 2 {
                    dd += two * l[i] * x1[j];
                }
                if j < 2 {
                    dd += two * lt[j] * x2[i];
                }
                g[i * 3 + j] = (x2[i] * x1[j] - k * dd) / sd;
            }
        }
    }
    Some(r)
}

/// The squared Sampson distance, infinite where it is undefined.
fn sampson_sq<T: Real>(e: &Matrix3<T>, p: Point<T>, q: Point<T>) -> T {
    sampson(e, p, q, None).map_or(T::max_value().unwrap_or_else(T::one), |r| r * r)
}

/// The squared Sampson distance of `x1 <-> x2` (normalised image coordinates) under `e`:
/// the first-order geometric error of the correspondence, infinite where it is undefined.
pub fn sampson_error_sq<T: Real>(e: &Mat3<T>, x1: Point<T>, x2: Point<T>) -> T {
    sampson_sq(&from_mat3(e), x1, x2)
}

fn msac_cost_below<T: Real>(
    e: &Matrix3<T>,
    c: &dyn Correspondences<T>,
    thr_sq: T,
    bound: Option<T>,
) -> T {
    let mut cost = T::zero();
    for i in 0..c.len() {
        cost += sampson_sq(e, c.src(i), c.dst(i)).min(thr_sq);
        if bound.is_some_and(|b| cost >= b) {
            return cost;
        }
    }
    cost
}

fn count_inliers<T: Real>(e: &Matrix3<T>, c: &dyn Correspondences<T>, thr_sq: T) -> usize {
    count_inliers_from(e, c, thr_sq, None).0
}

/// The inliers of `e` among the correspondences of weight at least `w` (all when `None`), and
/// how many those are.
#[inline(never)]
fn count_inliers_from<T: Real>(
    e: &Matrix3<T>,
    c: &dyn Correspondences<T>,
    thr_sq: T,
    w: Option<T>,
) -> (usize, usize) {
    let (mut inliers, mut of) = (0, 0);
    for i in 0..c.len() {
        if w.is_none_or(|w| c.weight(i) >= w) {
            of += 1;
            inliers += usize::from(sampson_sq(e, c.src(i), c.dst(i)) <= thr_sq);
        }
    }
    (inliers, of)
}

/// Whether the point seen at `x1` and `x2` triangulates in front of both cameras under
/// `(r, t)`: the least-squares depths of `d2 x2 = d1 R x1 + t` are both positive.
fn in_front<T: Real>(r: &Matrix3<T>, t: &Vector3<T>, x1: Point<T>, x2: Point<T>) -> bool {
    let a = r * homogeneous(x1);
    let b = -homogeneous(x2);
    let (aa, ab, bb) = (a.dot(&a), a.dot(&b), b.dot(&b));
    let det = aa * bb - ab * ab;
    if !(det > T::c(1e-12) * aa * bb) {
        return false;
    }
    let (at, bt) = (a.dot(t), b.dot(t));
    let d1 = (ab * bt - bb * at) / det;
    let d2 = (ab * at - aa * bt) / det;
    d1 > T::zero() && d2 > T::zero()
}

/// The `(R, t)` of `e` that puts the most of the selected correspondences in front of both
/// cameras, with that count.
fn decompose<T: Real>(
    e: &Matrix3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> bool,
) -> Result<(Matrix3<T>, Vector3<T>, usize), Error> {
    let svd =
        SVD::try_new(*e, true, true, T::default_epsilon(), MAX_SWEEPS).ok_or(Error::Degenerate)?;
    let (mut u, mut v_t) = (
        svd.u.ok_or(Error::Degenerate)?,
        svd.v_t.ok_or(Error::Degenerate)?,
    );
    if u.determinant() < T::zero() {
        u = -u;
    }
    if v_t.determinant() < T::zero() {
        v_t = -v_t;
    }
    let (o, z) = (T::one(), T::zero());
    let w = Matrix3::new(z, -o, z, o, z, z, z, z, o);
    let t = u.column(2).into_owned();
    let mut best: Option<(Matrix3<T>, Vector3<T>, usize)> = None;
    for r in [u * w * v_t, u * w.transpose() * v_t] {
        for t in [t, -t] {
            let count = (0..c.len())
                .filter(|&i| sel(i) && in_front(&r, &t, c.src(i), c.dst(i)))
                .count();
            if best.as_ref().is_none_or(|b| count > b.2) {
                best = Some((r, t, count));
            }
        }
    }
    match best {
        Some(b) if b.2 > 0 => Ok(b),
        _ => Err(Error::NoModel),
    }
}

/// An orthonormal basis of the plane orthogonal to the unit vector `t`.
fn tangent_basis<T: Real>(t: &Vector3<T>) -> (Vector3<T>, Vector3<T>) {
    let (o, z) = (T::one(), T::zero());
    let axis = if t[0].abs() <= t[1].abs() && t[0].abs() <= t[2].abs() {
        Vector3::new(o, z, z)
    } else if t[1].abs() <= t[2].abs() {
        Vector3::new(z, o, z)
    } else {
        Vector3::new(z, z, o)
    };
    let b1 = t.cross(&axis).normalize();
    let b2 = t.cross(&b1);
    (b1, b2)
}

/// A Levenberg-Marquardt result.
#[derive(Clone, Copy, Debug)]
pub struct Lm<T> {
    /// Rotation, row-major.
    pub r: Mat3<T>,
    /// Translation direction (unit length).
    pub t: [T; 3],
    /// `sum_i w_i r_i^2` (squared Sampson distances, normalised units) at `(r, t)`.
    pub cost: T,
    /// Covariance of the five parameters at the result: the rotation increment `w` (radians,
    /// `R <- exp([w]x) R`, in the second camera's frame) and the translation direction's two
    /// tangent angles (radians); `None` without redundancy (`n <= 5`) or for a singular
    /// system.
    pub covariance: Option<[[T; 5]; 5]>,
}

/// `J^T W J`, `J^T W r` of the Sampson residuals at `(r, t)` over the selected
/// correspondences, and the count.
#[inline(never)]
fn pose_normal_equations<T: Real>(
    r: &Matrix3<T>,
    t: &Vector3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
) -> (SMatrix<T, 5, 5>, SVector<T, 5>, usize) {
    let tx = cross_matrix(t);
    let e = tx * r;
    let (b1, b2) = tangent_basis(t);
    let (o, z) = (T::one(), T::zero());
    let axes = [
        Vector3::new(o, z, z),
        Vector3::new(z, o, z),
        Vector3::new(z, z, o),
    ];
    // dE / dp_k for the five parameters.
    let mut g = [Matrix3::<T>::zeros(); 5];
    for k in 0..3 {
        g[k] = tx * cross_matrix(&axes[k]) * r;
    }
    g[3] = cross_matrix(&b1) * r;
    g[4] = cross_matrix(&b2) * r;
    let mut jtj = SMatrix::<T, 5, 5>::zeros();
    let mut jtr = SVector::<T, 5>::zeros();
    let mut count = 0;
    let mut grad = [T::zero(); 9];
    for i in 0..c.len() {
        let Some(w) = sel(i) else { continue };
        count += 1;
        let Some(res) = sampson(&e, c.src(i), c.dst(i), Some(&mut grad)) else {
            continue;
        };
        let mut j = [T::zero(); 5];
        for (jk, gk) in j.iter_mut().zip(g.iter()) {
            let mut s = T::zero();
            for a in 0..3 {
                for b in 0..3 {
                    s += grad[a * 3 + b] * gk[(a, b)];
                }
            }
            *jk = s;
        }
        for a in 0..5 {
            jtr[a] += w * j[a] * res;
            for b in a..5 {
                jtj[(a, b)] += w * j[a] * j[b];
            }
        }
    }
    for a in 0..5 {
        for b in 0..a {
            jtj[(a, b)] = jtj[(b, a)];
        }
    }
    (jtj, jtr, count)
}

fn sampson_cost<T: Real>(
    e: &Matrix3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
) -> T {
    let mut cost = T::zero();
    for i in 0..c.len() {
        if let Some(w) = sel(i) {
            cost += w * sampson_sq(e, c.src(i), c.dst(i));
        }
    }
    cost
}

fn solve5<T: Real>(m: &SMatrix<T, 5, 5>, b: &SVector<T, 5>) -> Option<SVector<T, 5>> {
    let x = m.cholesky()?.solve(b);
    x.iter().all(|v| v.finite()).then_some(x)
}

/// Applies the parameter step `p` to `(r, t)`.
fn step<T: Real>(r: &Matrix3<T>, t: &Vector3<T>, p: &SVector<T, 5>) -> (Matrix3<T>, Vector3<T>) {
    let (b1, b2) = tangent_basis(t);
    let rot = Rotation3::from_scaled_axis(Vector3::new(p[0], p[1], p[2]));
    let t2 = (t + b1 * p[3] + b2 * p[4]).normalize();
    (rot.matrix() * r, t2)
}

/// Rotation, translation direction, cost and covariance of a Levenberg-Marquardt refit.
type Refit<T> = (Matrix3<T>, Vector3<T>, T, Option<[[T; 5]; 5]>);

#[inline(never)]
fn refine_lm_selected<T: Real>(
    r: &Matrix3<T>,
    t: &Vector3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
    iterations: usize,
) -> Refit<T> {
    let (mut r, mut t) = (*r, *t);
    let mut current = sampson_cost(&(cross_matrix(&t) * r), c, sel);
    let mut lambda = T::c(1e-3);
    for _ in 0..iterations {
        let (jtj, jtr, _) = pose_normal_equations(&r, &t, c, sel);
        let mut improved = false;
        for _ in 0..10 {
            let mut m = jtj;
            for a in 0..5 {
                m[(a, a)] += lambda * (T::one() + jtj[(a, a)]);
            }
            let Some(d) = solve5(&m, &jtr) else {
                lambda *= T::c(10.0);
                continue;
            };
            let (r2, t2) = step(&r, &t, &(-d));
            let cost = sampson_cost(&(cross_matrix(&t2) * r2), c, sel);
            if cost < current {
                let rel = (current - cost) / current.max(T::tiny());
                (r, t, current) = (r2, t2, cost);
                lambda = (lambda / T::c(10.0)).max(T::c(1e-12));
                // As the homography's LM: 16 epsilons in f32 (rounding moves its sums that much).
                improved = rel > T::c(1e-12).max(T::c(16.0) * T::default_epsilon());
                break;
            }
            lambda *= T::c(10.0);
        }
        if !improved {
            break;
        }
    }
    let covariance = covariance_at(&r, &t, c, sel, current);
    (r, t, current, covariance)
}

/// The covariance of the five pose parameters at `(r, t)` over the selected correspondences:
/// `s^2 (J^T W J)^-1` with `s^2 = cost / (n - 5)`; `None` without redundancy or for a
/// singular system.
fn covariance_at<T: Real>(
    r: &Matrix3<T>,
    t: &Vector3<T>,
    c: &dyn Correspondences<T>,
    sel: &dyn Fn(usize) -> Option<T>,
    cost: T,
) -> Option<[[T; 5]; 5]> {
    let (jtj, _, count) = pose_normal_equations(r, t, c, sel);
    if count <= 5 {
        return None;
    }
    let s2 = cost / T::c((count - 5) as f64);
    let mut cov = [[T::zero(); 5]; 5];
    for k in 0..5 {
        let mut e = SVector::<T, 5>::zeros();
        e[k] = T::one();
        let col = solve5(&jtj, &e)?;
        (0..5).for_each(|a| cov[a][k] = col[a] * s2);
    }
    Some(cov)
}

/// Refines `(r, t)` by Levenberg-Marquardt on the Sampson distances of all correspondences
/// (normalised coordinates, weighted by their weights), at most `iterations` steps.
pub fn refine_lm<T: Real>(
    r: &Mat3<T>,
    t: &[T; 3],
    c: &impl Correspondences<T>,
    iterations: usize,
) -> Result<Lm<T>, Error> {
    check(c)?;
    let tv = Vector3::new(t[0], t[1], t[2]);
    if !(tv.norm() > T::tiny()) {
        return Err(Error::Degenerate);
    }
    let (r, t, cost, covariance) = refine_lm_selected(
        &from_mat3(r),
        &tv.normalize(),
        c,
        &|i| Some(c.weight(i)),
        iterations,
    );
    Ok(Lm {
        r: to_mat3(&r),
        t: [t[0], t[1], t[2]],
        cost,
        covariance,
    })
}

/// Parameters of [`ransac`].
#[derive(Clone, Copy, Debug)]
pub struct PoseParams<T> {
    /// Inlier threshold on the Sampson distance, normalised image units
    /// ([`threshold_from_pixels`]).
    pub threshold: T,
    /// Most hypotheses scored.
    pub max_iterations: usize,
    /// Confidence of the adaptive stop (OpenCV's `findEssentialMat` default is 0.999).
    pub confidence: T,
    /// Seed of the sampler.
    pub seed: u64,
    /// Levenberg-Marquardt steps of each final refit.
    pub lm_iterations: usize,
    /// Most hypotheses of the homography behind the planar start (0: no planar start). On a
    /// planar scene the homography's inlier ratio is high and its adaptive stop comes early;
    /// elsewhere this cap is what the start costs.
    pub planar_iterations: usize,
    /// Every other minimal sample from the more certain half of the correspondences (weight
    /// at least their median), as PROSAC draws from the best-ranked first; the others
    /// uniform. Unweighted correspondences draw as without it.
    pub guided: bool,
}

impl<T: Real> Default for PoseParams<T> {
    fn default() -> Self {
        Self {
            threshold: T::c(1e-3),
            max_iterations: 10_000,
            confidence: T::c(0.999),
            seed: 0x5eed_5a3e,
            lm_iterations: 20,
            planar_iterations: 2000,
            guided: true,
        }
    }
}

/// A robust relative pose.
#[derive(Clone, Copy, Debug)]
pub struct Pose<T> {
    /// Rotation from the first camera's frame to the second's, row-major.
    pub r: Mat3<T>,
    /// Translation direction, unit length (`X2 = R X1 + t`, up to scale).
    pub t: [T; 3],
    /// `E = [t]x R`.
    pub e: Mat3<T>,
    /// Correspondences within the threshold (the `true` entries of the mask).
    pub n_inliers: usize,
    /// Inliers that triangulate in front of both cameras.
    pub n_in_front: usize,
    /// Hypotheses scored.
    pub iterations: usize,
    /// The MSAC cost of the result (squared Sampson distances truncated at the threshold).
    pub cost: T,
    /// Covariance of the rotation increment and the translation's tangent angles at the result
    /// over its inliers (see [`Lm::covariance`]); `None` without redundancy.
    pub covariance: Option<[[T; 5]; 5]>,
}

/// Robust relative pose (module doc) of the correspondences `c` in normalised image
/// coordinates (their weights weight the least-squares steps); `inliers`, when given, receives
/// the final inlier mask. Errors: a mask of another length, a NaN or infinite value, fewer than
/// eight correspondences, or no hypothesis with eight inliers in front of the cameras.
pub fn ransac<T: Real>(
    c: &impl Correspondences<T>,
    params: &PoseParams<T>,
    inliers: Option<&mut [bool]>,
) -> Result<Pose<T>, Error> {
    ransac_dyn(c, params, inliers)
}

#[inline(never)]
fn ransac_dyn<T: Real>(
    c: &dyn Correspondences<T>,
    params: &PoseParams<T>,
    inliers: Option<&mut [bool]>,
) -> Result<Pose<T>, Error> {
    let n = c.len();
    check_ransac_input(c, inliers.as_deref(), MIN_POINTS)?;
    if !(params.threshold > T::zero() && params.threshold.finite()) {
        return Err(Error::NonFinite { index: 0 });
    }
    let thr_sq = params.threshold * params.threshold;
    let inliers_of = |e: Matrix3<T>| {
        move |i: usize| (sampson_sq(&e, c.src(i), c.dst(i)) <= thr_sq).then(|| c.weight(i))
    };
    let mut rng = SplitMix64(params.seed);
    let mut best: Option<(T, Matrix3<T>)> = None;
    let mut needed = params.max_iterations;
    let (mut iterations, mut attempts) = (0usize, 0usize);
    let confident = params.guided.then(|| upper_half_weight(c)).flatten();
    while iterations < needed && attempts < params.max_iterations * 10 {
        attempts += 1;
        let idx: [usize; MIN_POINTS] = match confident {
            Some(w) if iterations % 2 == 0 => rng.distinct_where(n, |i| c.weight(i) >= w),
            _ => rng.distinct(n),
        };
        iterations += 1;
        let (s8, d8) = (idx.map(|i| c.src(i)), idx.map(|i| c.dst(i)));
        let Ok(e) = eight_point_minimal(&s8, &d8) else {
            continue;
        };
        let cost = msac_cost_below(&e, c, thr_sq, best.as_ref().map(|(b, _)| *b));
        if best.as_ref().is_none_or(|(b, _)| cost < *b) {
            let (mut cost, mut e) = (cost, e);
            for _ in 0..4 {
                let Ok(fit) = eight_point_selected(c, &inliers_of(e)) else {
                    break;
                };
                let f = msac_cost_below(&fit, c, thr_sq, None);
                if f >= cost {
                    break;
                }
                (cost, e) = (f, fit);
            }
            let count = count_inliers(&e, c, thr_sq);
            best = Some((cost, e));
            // The chance that a sample is all inliers at this model's inlier ratio.
            let p_all = |inliers: usize, of: usize| {
                let ratio = T::c(inliers as f64 / of as f64);
                (0..MIN_POINTS).fold(T::one(), |p, _| p * ratio)
            };
            let p_good = p_all(count, n);
            needed = match confident {
                _ if p_good >= T::one() - T::c(1e-12) => iterations,
                // Every other draw from the certain half: its own ratio for those.
                Some(w) => {
                    let (inl, of) = count_inliers_from(&e, c, thr_sq, Some(w));
                    adaptive_iterations_alternating(
                        p_good,
                        p_all(inl, of),
                        params.confidence,
                        params.max_iterations,
                    )
                }
                None => adaptive_iterations(p_good, params.confidence, params.max_iterations),
            };
        }
    }
    // Two starts for the final refinement: the essential matrix's own decomposition, and the
    // best pose of the homography's decomposition (the eight-point family is degenerate for
    // matches on one plane, where many essential matrices fit them all, or none comes out of
    // the minimal samples; the homography's poses are right there). Each is refined; the lower
    // MSAC cost wins.
    let from_e = best
        .filter(|(_, e)| count_inliers(e, c, thr_sq) >= MIN_POINTS)
        .and_then(|(_, e)| {
            let sel_e = inliers_of(e);
            decompose(&e, c, &|i| sel_e(i).is_some()).ok()
        })
        .map(|(r, t, _)| (r, t));
    let from_h = if params.planar_iterations > 0 {
        planar_start(c, params, thr_sq)
    } else {
        None
    };
    let mut won: Option<Refit<T>> = None;
    for (r0, t0) in [from_e, from_h].into_iter().flatten() {
        // A second start that begins above the first's refined cost is not refined: on a
        // non-planar scene the plane's motion leaves the other surfaces' matches out, and
        // refining it would only cost time (Levenberg-Marquardt lowers a cost, rarely past a
        // start that much better).
        if let Some(w) = &won {
            if msac_cost_below(&(cross_matrix(&t0) * r0), c, thr_sq, Some(w.2)) >= w.2 {
                continue;
            }
        }
        let fit = polish(&r0, &t0, c, params, thr_sq);
        if won.as_ref().is_none_or(|w| fit.2 < w.2) {
            won = Some(fit);
        }
    }
    let (r, t, cost, _) = won.ok_or(Error::NoModel)?;
    // The covariance at the result, over its inliers (whether or not a refit was kept).
    let e_final = cross_matrix(&t) * r;
    let sel_final =
        |i: usize| (sampson_sq(&e_final, c.src(i), c.dst(i)) <= thr_sq).then(|| c.weight(i));
    let covariance = covariance_at(&r, &t, c, &sel_final, sampson_cost(&e_final, c, &sel_final));
    let e = cross_matrix(&t) * r;
    let (mut n_inliers, mut n_in_front) = (0, 0);
    let mut mask = inliers;
    for i in 0..n {
        let inlier = sampson_sq(&e, c.src(i), c.dst(i)) <= thr_sq;
        n_inliers += usize::from(inlier);
        n_in_front += usize::from(inlier && in_front(&r, &t, c.src(i), c.dst(i)));
        if let Some(m) = mask.as_deref_mut() {
            m[i] = inlier;
        }
    }
    if n_in_front < MIN_POINTS {
        return Err(Error::NoModel);
    }
    Ok(Pose {
        r: to_mat3(&r),
        t: [t[0], t[1], t[2]],
        e: to_mat3(&e),
        n_inliers,
        n_in_front,
        iterations,
        cost,
        covariance,
    })
}

/// The weight that at least half of the correspondences reach (the largest such value among
/// them, found by bisection over the weights' values without a buffer); `None` when every weight
/// is the same (unweighted) or fewer than [`MIN_POINTS`] would pass.
#[inline(never)]
fn upper_half_weight<T: Real>(c: &dyn Correspondences<T>) -> Option<T> {
    let n = c.len();
    let at_or_above = |w: T| weights_at_or_above(c, w);
    let (lo, _) = at_or_above(T::zero());
    let mut lo = lo?;
    let mut hi = (0..n)
        .map(|i| c.weight(i))
        .fold(lo, |m, v| if v > m { v } else { m });
    if !(hi > lo) {
        return None;
    }
    // The largest `lo` that keeps at least half (ceil), by 24 halvings (a 2^-24 part of the
    // range, an f32's resolution), then the weight itself.
    let half = n.div_ceil(2);
    for _ in 0..24 {
        let mid = lo + (hi - lo) * T::c(0.5);
        if at_or_above(mid).1 >= half {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    match at_or_above(lo) {
        (Some(t), count) if count >= MIN_POINTS.max(half) => Some(t),
        _ => None,
    }
}

/// The smallest weight at or above `w` (`None`: none is), and how many weights are at or above
/// `w`.
#[inline(never)]
fn weights_at_or_above<T: Real>(c: &dyn Correspondences<T>, w: T) -> (Option<T>, usize) {
    let (mut next, mut count) = (None, 0);
    for i in 0..c.len() {
        let v = c.weight(i);
        if v >= w {
            count += 1;
            next = Some(match next {
                Some(m) if m <= v => m,
                _ => v,
            });
        }
    }
    (next, count)
}

/// Refines the start `(r0, t0)`: Levenberg-Marquardt on its inliers, twice (the inlier set
/// can change), each kept while it lowers the MSAC cost. Returns the pose, its MSAC cost and
/// the covariance of the last kept refit.
fn polish<T: Real>(
    r0: &Matrix3<T>,
    t0: &Vector3<T>,
    c: &dyn Correspondences<T>,
    params: &PoseParams<T>,
    thr_sq: T,
) -> Refit<T> {
    let (mut r, mut t) = (*r0, *t0);
    let mut cost = msac_cost_below(&(cross_matrix(&t) * r), c, thr_sq, None);
    let mut covariance = None;
    for _ in 0..2 {
        let e = cross_matrix(&t) * r;
        let sel = |i: usize| (sampson_sq(&e, c.src(i), c.dst(i)) <= thr_sq).then(|| c.weight(i));
        let (r2, t2, _, cov) = refine_lm_selected(&r, &t, c, &sel, params.lm_iterations);
        let f = msac_cost_below(&(cross_matrix(&t2) * r2), c, thr_sq, None);
        if f >= cost {
            break;
        }
        (r, t, cost, covariance) = (r2, t2, f, cov);
    }
    (r, t, cost, covariance)
}

/// The pose of a planar scene: a robust homography of the (normalised) correspondences,
/// decomposed into its up to eight `(R, t)` ([`homography_poses`]); of those that put most of
/// their inliers in front of both cameras, the one of the lowest MSAC cost as an essential
/// matrix. `None` when no homography or no candidate qualifies.
fn planar_start<T: Real>(
    c: &dyn Correspondences<T>,
    params: &PoseParams<T>,
    thr_sq: T,
) -> Option<(Matrix3<T>, Vector3<T>)> {
    let hp = crate::homography::RansacParams {
        threshold: params.threshold,
        max_iterations: params.planar_iterations,
        confidence: params.confidence,
        seed: params.seed ^ 0x9e37_79b9,
        lm_iterations: 10,
    };
    let h = crate::homography::ransac_dyn(c, &hp, None).ok()?;
    let mut best: Option<(T, Matrix3<T>, Vector3<T>)> = None;
    for (r, t) in homography_poses(&from_mat3(&h.h)).into_iter().flatten() {
        let e = cross_matrix(&t) * r;
        let (mut inl, mut front) = (0usize, 0usize);
        for i in 0..c.len() {
            if sampson_sq(&e, c.src(i), c.dst(i)) <= thr_sq {
                inl += 1;
                front += usize::from(in_front(&r, &t, c.src(i), c.dst(i)));
            }
        }
        if inl < MIN_POINTS || front * 2 < inl {
            continue;
        }
        let cost = msac_cost_below(&e, c, thr_sq, best.as_ref().map(|b| b.0));
        if best.as_ref().is_none_or(|b| cost < b.0) {
            best = Some((cost, r, t));
        }
    }
    best.map(|(_, r, t)| (r, t))
}

/// The motions `(R, t)` (t of unit length) of a homography between normalised images,
/// `H ~ R + t n^T / d` for a plane `n^T X = d`, by Faugeras' SVD decomposition: eight
/// candidates (four for each sign of the middle singular value), `None` where the singular
/// values coincide (no translation, or a degenerate homography).
pub(crate) fn homography_poses<T: Real>(h: &Matrix3<T>) -> [Option<(Matrix3<T>, Vector3<T>)>; 8] {
    let mut out = [None; 8];
    let Some(svd) = SVD::try_new(*h, true, true, T::default_epsilon(), MAX_SWEEPS) else {
        return out;
    };
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return out;
    };
    let (d1, d2, d3) = (
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    );
    let close = T::c(1.00001);
    if !(d3 > T::tiny()) || d1 / d2 < close || d2 / d3 < close {
        return out;
    }
    let s = u.determinant() * v_t.determinant();
    let (a1, a3) = (
        ((d1 * d1 - d2 * d2) / (d1 * d1 - d3 * d3)).sqrt(),
        ((d2 * d2 - d3 * d3) / (d1 * d1 - d3 * d3)).sqrt(),
    );
    let x1 = [a1, a1, -a1, -a1];
    let x3 = [a3, -a3, a3, -a3];
    let root = ((d1 * d1 - d2 * d2) * (d2 * d2 - d3 * d3)).sqrt();
    let (o, z) = (T::one(), T::zero());
    // d' = d2.
    let st = root / ((d1 + d3) * d2);
    let ct = (d2 * d2 + d1 * d3) / ((d1 + d3) * d2);
    let stheta = [st, -st, -st, st];
    // d' = -d2.
    let sp = root / ((d1 - d3) * d2);
    let cp = (d1 * d3 - d2 * d2) / ((d1 - d3) * d2);
    let sphi = [sp, -sp, -sp, sp];
    for i in 0..4 {
        let rp = Matrix3::new(ct, z, -stheta[i], z, o, z, stheta[i], z, ct);
        let r = u * rp * v_t * s;
        let t = u * Vector3::new(x1[i], z, -x3[i]) * (d1 - d3);
        out[i] = finite_pose(r, t);
        let rp = Matrix3::new(cp, z, sphi[i], z, -o, z, sphi[i], z, -cp);
        let r = u * rp * v_t * s;
        let t = u * Vector3::new(x1[i], z, x3[i]) * (d1 + d3);
        out[4 + i] = finite_pose(r, t);
    }
    out
}

fn finite_pose<T: Real>(r: Matrix3<T>, t: Vector3<T>) -> Option<(Matrix3<T>, Vector3<T>)> {
    let n = t.norm();
    (n > T::tiny() && r.iter().chain(t.iter()).all(|v| v.finite())).then(|| (r, t / n))
}

/// The angle of `r_est^T r_gt`, degrees: the rotation error of a pose estimate.
pub fn rotation_error_deg<T: Real>(r_est: &Mat3<T>, r_gt: &Mat3<T>) -> T {
    let d = from_mat3(r_est).transpose() * from_mat3(r_gt);
    // atan2 of the skew part's norm and the trace: accurate near 0 and 180 degrees, where
    // acos of the trace alone loses half the digits.
    let (sx, sy, sz) = (
        d[(2, 1)] - d[(1, 2)],
        d[(0, 2)] - d[(2, 0)],
        d[(1, 0)] - d[(0, 1)],
    );
    let sin2 = (sx * sx + sy * sy + sz * sz).sqrt();
    let cos2 = d.trace() - T::one();
    sin2.atan2(cos2) * T::c(180.0 / core::f64::consts::PI)
}

/// The angle between the translation directions, degrees, folded to `[0, 90]` (`min(a, 180 -
/// a)`, as LoFTR's and SuperGlue's evaluation does); 0 when the ground truth has no
/// translation (norm below `1e-9`: the direction is undefined). Infinite for a zero estimate.
pub fn translation_error_deg<T: Real>(t_est: &[T; 3], t_gt: &[T; 3]) -> T {
    let (a, b) = (
        Vector3::new(t_est[0], t_est[1], t_est[2]),
        Vector3::new(t_gt[0], t_gt[1], t_gt[2]),
    );
    if b.norm() < T::c(1e-9) {
        return T::zero();
    }
    if !(a.norm() > T::tiny()) {
        return T::max_value().unwrap_or_else(T::one);
    }
    let cos = (a.dot(&b) / (a.norm() * b.norm())).clamp(-T::one(), T::one());
    let deg = cos.acos() * T::c(180.0 / core::f64::consts::PI);
    deg.min(T::c(180.0) - deg)
}

#[cfg(test)]
mod tests;
