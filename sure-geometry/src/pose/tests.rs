extern crate std;
use super::*;
use crate::homography::Slices;
use std::vec::Vec;

/// A camera 640x480 with a 500 px focal length.
fn k() -> Intrinsics<f64> {
    Intrinsics::new(500.0, 510.0, 319.5, 239.5).unwrap()
}

fn rot(axis: [f64; 3], deg: f64) -> Mat3<f64> {
    let v = Vector3::new(axis[0], axis[1], axis[2]).normalize() * deg.to_radians();
    to_mat3(Rotation3::from_scaled_axis(v).matrix())
}

fn unit(rng: &mut SplitMix64) -> f64 {
    rng.below(1 << 20) as f64 / f64::from(1 << 20)
}

/// `n` points of a non-planar scene (depths 4 to 12) seen by camera 1, projected into both
/// cameras (pixels), with Gaussian-ish noise of `noise(i)` px on camera 2's points.
fn scene(
    r: &Mat3<f64>,
    t: &[f64; 3],
    n: usize,
    noise: impl Fn(usize) -> f64,
    seed: u64,
) -> (Vec<Point<f64>>, Vec<Point<f64>>) {
    let (rm, tv) = (from_mat3(r), Vector3::new(t[0], t[1], t[2]));
    let k = k();
    let mut rng = SplitMix64(seed);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    while src.len() < n {
        let z = 4.0 + 8.0 * unit(&mut rng);
        let x = (unit(&mut rng) - 0.5) * z * 1.2;
        let y = (unit(&mut rng) - 0.5) * z * 0.9;
        let p1 = Vector3::new(x, y, z);
        let p2 = rm * p1 + tv;
        if p2[2] <= 0.5 {
            continue;
        }
        let a = [k.fx * x / z + k.cx, k.fy * y / z + k.cy];
        let b = [k.fx * p2[0] / p2[2] + k.cx, k.fy * p2[1] / p2[2] + k.cy];
        let i = src.len();
        // Sum of four uniforms: roughly Gaussian, variance 4/12 times the scale squared.
        let g =
            |rng: &mut SplitMix64| ((0..4).map(|_| unit(rng)).sum::<f64>() - 2.0) * (3.0f64).sqrt();
        let s = noise(i);
        let b = [b[0] + s * g(&mut rng), b[1] + s * g(&mut rng)];
        if !(0.0..640.0).contains(&b[0]) || !(0.0..480.0).contains(&b[1]) {
            continue;
        }
        src.push(a);
        dst.push(b);
    }
    (src, dst)
}

const T_SIDE: [f64; 3] = [0.8, 0.1, 0.2];

fn pose_errors<T: Real>(p: &Pose<T>, r: &Mat3<f64>, t: &[f64; 3]) -> (f64, f64) {
    let r_est = p.r.map(|row| row.map(|v| v.as_f64()));
    let t_est = p.t.map(|v| v.as_f64());
    (
        rotation_error_deg(&r_est, r),
        translation_error_deg(&t_est, t),
    )
}

fn angle_signed(t_est: &[f64; 3], t: &[f64; 3]) -> f64 {
    let (a, b) = (Vector3::from(*t_est), Vector3::from(*t));
    (a.dot(&b) / (a.norm() * b.norm())).acos().to_degrees()
}

#[test]
fn eight_point_recovers_an_exact_essential_matrix() {
    let r = rot([0.2, 1.0, 0.1], 12.0);
    let (src, dst) = scene(&r, &T_SIDE, 40, |_| 0.0, 1);
    let px = Slices::new(&src, &dst, None).unwrap();
    let c = Calibrated::new(&px, k(), k());
    let e = eight_point(&c).unwrap();
    let tn = Vector3::from(T_SIDE).normalize();
    let e_gt = essential_from_pose(&r, &[tn[0], tn[1], tn[2]]);
    // Equal up to sign (both have unit singular values).
    let s = if e[0][0] * e_gt[0][0] + e[1][1] * e_gt[1][1] + e[0][1] * e_gt[0][1] < 0.0 {
        -1.0
    } else {
        1.0
    };
    let d = e
        .iter()
        .flatten()
        .zip(e_gt.iter().flatten())
        .map(|(a, b)| (s * a - b).abs())
        .fold(0.0, f64::max);
    // `E = [t]x R` with unit t has singular values (1, 1, 0): the same scale as the estimate.
    assert!(d < 1e-8, "{e:?} vs {e_gt:?}");
    for (a, b) in src.iter().zip(&dst) {
        let (x1, x2) = (k().normalize(*a), k().normalize(*b));
        assert!(sampson_error_sq(&e, x1, x2) < 1e-20);
    }
}

fn ransac_recovers<T: Real>(t_gt: [f64; 3], tol_deg: f64) {
    let r = rot([0.3, -1.0, 0.2], 9.0);
    let (mut src, mut dst) = scene(&r, &t_gt, 300, |_| 0.5, 2);
    // 30 % outliers: random points of the second image.
    let mut rng = SplitMix64(9);
    for d in dst.iter_mut().take(90) {
        *d = [unit(&mut rng) * 640.0, unit(&mut rng) * 480.0];
    }
    let cast = |v: &[Point<f64>]| v.iter().map(|p| p.map(T::c)).collect::<Vec<_>>();
    let (s, d) = (cast(&src), cast(&dst));
    let px = Slices::new(&s, &d, None).unwrap();
    let kt = Intrinsics::new(T::c(500.0), T::c(510.0), T::c(319.5), T::c(239.5)).unwrap();
    let c = Calibrated::new(&px, kt, kt);
    let params = PoseParams {
        threshold: threshold_from_pixels(T::c(1.5), &kt, &kt),
        ..PoseParams::default()
    };
    let mut mask = std::vec![false; s.len()];
    let p = ransac(&c, &params, Some(&mut mask)).unwrap();
    let (er, et) = pose_errors(&p, &r, &t_gt);
    assert!(er < tol_deg && et < tol_deg, "R {er} deg, t {et} deg");
    // The sign of t is the true one (cheirality), not only its line.
    assert!(angle_signed(&p.t.map(|v| v.as_f64()), &t_gt) < tol_deg);
    // Few outliers among the inliers (a random point can fall near its epipolar line), and
    // nearly all true matches kept.
    let outliers_in = mask[..90].iter().filter(|&&m| m).count();
    let true_in = mask[90..].iter().filter(|&&m| m).count();
    assert!(outliers_in < 15, "{outliers_in} outliers kept");
    assert!(true_in > 190, "{true_in} of 210 true matches kept");
    assert_eq!(p.n_inliers, outliers_in + true_in);
    assert!(p.n_in_front >= true_in - 5 && p.n_in_front <= p.n_inliers);
    // Deterministic for a seed.
    let q = ransac(&c, &params, None).unwrap();
    assert_eq!(
        p.r.map(|r| r.map(|v| v.as_f64())),
        q.r.map(|r| r.map(|v| v.as_f64()))
    );
    assert_eq!(p.iterations, q.iterations);
    src.clear();
    dst.clear();
}

#[test]
fn ransac_recovers_sideways_and_forward_motion_in_f64_and_f32() {
    ransac_recovers::<f64>(T_SIDE, 0.5);
    ransac_recovers::<f32>(T_SIDE, 0.5);
    // Forward motion: the epipole inside the image, E33 = 0 exactly (a fixed-entry linear solve
    // would fail here).
    ransac_recovers::<f64>([0.05, -0.02, 1.0], 1.0);
    ransac_recovers::<f32>([0.05, -0.02, 1.0], 1.0);
}

#[test]
fn lm_lowers_the_cost_and_its_covariance_follows_the_noise() {
    let r = rot([0.1, 1.0, 0.0], 8.0);
    let sd_of = |noise: f64| {
        let (src, dst) = scene(&r, &T_SIDE, 400, |_| noise, 5);
        let px = Slices::new(&src, &dst, None).unwrap();
        let c = Calibrated::new(&px, k(), k());
        let e0 = eight_point(&c).unwrap();
        let (r0, t0, _) = decompose(&from_mat3(&e0), &c, &|_| true).unwrap();
        let start = sampson_cost(&(cross_matrix(&t0) * r0), &c, &|_| Some(1.0));
        let lm = refine_lm(&to_mat3(&r0), &[t0[0], t0[1], t0[2]], &c, 20).unwrap();
        assert!(lm.cost <= start, "{} > {start}", lm.cost);
        let cov = lm.covariance.unwrap();
        (cov[0][0].sqrt(), pose_errors_of(&lm, &r))
    };
    let (sd1, e1) = sd_of(0.5);
    let (sd2, e2) = sd_of(2.0);
    // Four times the noise: about four times the standard deviation.
    let ratio = sd2 / sd1;
    assert!((3.0..5.0).contains(&ratio), "{sd1} {sd2}");
    assert!(e1 < 0.3 && e2 < 1.0, "{e1} {e2}");
}

fn pose_errors_of(lm: &Lm<f64>, r: &Mat3<f64>) -> f64 {
    rotation_error_deg(&lm.r, r)
}

#[test]
fn inverse_variance_weights_beat_equal_weights_on_mixed_noise() {
    let r = rot([0.0, 1.0, 0.3], 10.0);
    let noise = |i: usize| if i.is_multiple_of(2) { 0.2 } else { 3.0 };
    let mut gain = 0.0;
    for seed in 0..6 {
        let (src, dst) = scene(&r, &T_SIDE, 300, noise, 20 + seed);
        let w: Vec<f64> = (0..src.len())
            .map(|i| 1.0 / (noise(i) * noise(i)))
            .collect();
        let err = |weights: Option<&[f64]>| {
            let px = Slices::new(&src, &dst, weights).unwrap();
            let c = Calibrated::new(&px, k(), k());
            let params = PoseParams {
                threshold: threshold_from_pixels(12.0, &k(), &k()),
                ..PoseParams::default()
            };
            let p = ransac(&c, &params, None).unwrap();
            let (er, et) = pose_errors(&p, &r, &T_SIDE);
            er.max(et)
        };
        gain += err(None) - err(Some(&w));
    }
    assert!(gain > 0.0, "weights lost {gain} deg over six scenes");
}

#[test]
fn f32_and_f64_fits_agree() {
    let r = rot([0.3, 1.0, 0.0], 6.0);
    let (src, dst) = scene(&r, &T_SIDE, 200, |_| 0.5, 7);
    let s32: Vec<Point<f32>> = src.iter().map(|p| p.map(|v| v as f32)).collect();
    let d32: Vec<Point<f32>> = dst.iter().map(|p| p.map(|v| v as f32)).collect();
    let k32 = Intrinsics::new(500.0f32, 510.0, 319.5, 239.5).unwrap();
    let (p64, p32) = (
        Slices::new(&src, &dst, None).unwrap(),
        Slices::new(&s32, &d32, None).unwrap(),
    );
    let params = PoseParams {
        threshold: threshold_from_pixels(1.5, &k(), &k()),
        ..PoseParams::default()
    };
    let a = ransac(&Calibrated::new(&p64, k(), k()), &params, None).unwrap();
    let params32 = PoseParams {
        threshold: params.threshold as f32,
        ..PoseParams::default()
    };
    let b = ransac(&Calibrated::new(&p32, k32, k32), &params32, None).unwrap();
    let b64 = b.r.map(|r| r.map(f64::from));
    assert!(rotation_error_deg(&a.r, &b64) < 0.05);
    assert!(translation_error_deg(&a.t, &b.t.map(f64::from)) < 0.1);
}

#[test]
fn bad_input_is_an_error_never_a_panic() {
    let r = rot([0.0, 1.0, 0.0], 5.0);
    let (src, dst) = scene(&r, &T_SIDE, 40, |_| 0.0, 3);
    let params = PoseParams::<f64>::default();
    // Too few.
    let px = Slices::new(&src[..7], &dst[..7], None).unwrap();
    assert_eq!(
        ransac(&Calibrated::new(&px, k(), k()), &params, None).unwrap_err(),
        Error::TooFew { got: 7, needed: 8 }
    );
    assert!(matches!(
        eight_point(&Calibrated::new(&px, k(), k())),
        Err(Error::TooFew { .. })
    ));
    // NaN.
    let mut bad = src.clone();
    bad[5][1] = f64::NAN;
    let px = Slices::new(&bad, &dst, None).unwrap();
    assert_eq!(
        ransac(&Calibrated::new(&px, k(), k()), &params, None).unwrap_err(),
        Error::NonFinite { index: 5 }
    );
    // Mask of another length.
    let px = Slices::new(&src, &dst, None).unwrap();
    let mut mask = [false; 3];
    assert!(matches!(
        ransac(&Calibrated::new(&px, k(), k()), &params, Some(&mut mask)),
        Err(Error::LengthMismatch { .. })
    ));
    // A bad threshold.
    let zero = PoseParams {
        threshold: 0.0,
        ..params
    };
    assert!(ransac(&Calibrated::new(&px, k(), k()), &zero, None).is_err());
    // Every point the same: degenerate, no model.
    let same = std::vec![[100.0, 100.0]; 20];
    let px = Slices::new(&same, &same, None).unwrap();
    assert!(ransac(&Calibrated::new(&px, k(), k()), &params, None).is_err());
    // No motion at all (identical images): E is undefined; whatever comes out is an error or
    // a finite pose, never a panic.
    let px = Slices::new(&src, &src, None).unwrap();
    if let Ok(p) = ransac(&Calibrated::new(&px, k(), k()), &params, None) {
        assert!(p.r.iter().flatten().all(|v| v.is_finite()));
    }
    // Intrinsics.
    assert_eq!(
        Intrinsics::new(0.0, 500.0, 1.0, 1.0).unwrap_err(),
        Error::InvalidIntrinsics
    );
    assert_eq!(
        Intrinsics::new(f64::NAN, 500.0, 1.0, 1.0).unwrap_err(),
        Error::InvalidIntrinsics
    );
    let skewed = [[500.0, 3.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]];
    assert_eq!(
        Intrinsics::from_matrix(&skewed).unwrap_err(),
        Error::InvalidIntrinsics
    );
    let good = [[500.0, 0.0, 320.0], [0.0, 510.0, 240.0], [0.0, 0.0, 1.0]];
    assert_eq!(
        Intrinsics::from_matrix(&good).unwrap(),
        Intrinsics::new(500.0, 510.0, 320.0, 240.0).unwrap()
    );
    // Zero translation for refine_lm.
    let px = Slices::new(&src, &dst, None).unwrap();
    assert_eq!(
        refine_lm(&r, &[0.0; 3], &Calibrated::new(&px, k(), k()), 5).unwrap_err(),
        Error::Degenerate
    );
}

#[test]
fn a_planar_scene_is_refused_by_the_linear_solver() {
    // All points on one plane, exact: the eight-point system has a null space of more than one
    // dimension.
    let r = rot([0.0, 1.0, 0.0], 5.0);
    let (rm, tv) = (from_mat3(&r), Vector3::from(T_SIDE));
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for i in 0..6 {
        for j in 0..5 {
            let p = Vector3::new(i as f64 - 2.5, j as f64 - 2.0, 8.0);
            let q = rm * p + tv;
            src.push([500.0 * p[0] / p[2] + 319.5, 510.0 * p[1] / p[2] + 239.5]);
            dst.push([500.0 * q[0] / q[2] + 319.5, 510.0 * q[1] / q[2] + 239.5]);
        }
    }
    let px = Slices::new(&src, &dst, None).unwrap();
    assert_eq!(
        eight_point(&Calibrated::new(&px, k(), k())).unwrap_err(),
        Error::Degenerate
    );
}

#[test]
fn error_measures() {
    let r = rot([1.0, 2.0, 3.0], 20.0);
    assert!(rotation_error_deg(&r, &r) < 1e-6);
    let r2 = to_mat3(&(from_mat3(&rot([0.0, 0.0, 1.0], 7.0)) * from_mat3(&r)));
    assert!((rotation_error_deg(&r2, &r) - 7.0).abs() < 1e-9);
    assert!(translation_error_deg(&[1.0, 0.0, 0.0], &[-2.0, 0.0, 0.0]) < 1e-9);
    assert!((translation_error_deg::<f64>(&[1.0, 0.0, 0.0], &[1.0, 1.0, 0.0]) - 45.0).abs() < 1e-9);
    assert_eq!(
        translation_error_deg(&[1.0, 0.0, 0.0], &[0.0, 0.0, 0.0]),
        0.0
    );
    let k2 = k().scaled(0.5, 0.5);
    assert_eq!(k2, Intrinsics::new(250.0, 255.0, 159.5, 119.5).unwrap());
}

#[test]
fn a_first_hypothesis_with_few_inliers_does_not_stop_the_search() {
    // f32: a ratio of 1/300 gives p_good = 1.5e-20 for eight points; 1 - p_good rounds to 1.
    assert_eq!(adaptive_iterations(1.5e-20f32, 0.999, 1000), 1000);
    assert_eq!(adaptive_iterations(0.0f32, 0.999, 1000), 1000);
    assert_eq!(adaptive_iterations(f32::NAN, 0.999, 1000), 1000);
    assert_eq!(adaptive_iterations(1.0f64 - 1e-15, 0.999, 1000), 1);
    // 0.8^8: log(0.001) / log(1 - 0.1678) = 37.6.
    assert_eq!(adaptive_iterations(0.8f64.powi(8), 0.999, 1000), 38);
    assert_eq!(adaptive_iterations(0.8f32.powi(8), 0.999, 1000), 38);
}

/// Source and destination pixels, and the true `(R, t)`.
type Scene = (Vec<Point<f64>>, Vec<Point<f64>>, Mat3<f64>, [f64; 3]);

fn ground_scene(off_every: usize, noise: f64) -> Scene {
    let r = rot([0.2, 1.0, 0.0], 6.0);
    let t = [0.5, -0.1, 0.3];
    let (rm, tv) = (from_mat3(&r), Vector3::from(t));
    let k = k();
    let mut rng = SplitMix64(31);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    while src.len() < 300 {
        let on_plane = off_every == 0 || src.len() % off_every != 0;
        let (x, y, z) = if on_plane {
            // The plane y = 1.5 (camera 1.5 above the ground), depths 3 to 12.
            let z = 3.0 + 9.0 * unit(&mut rng);
            ((unit(&mut rng) - 0.5) * z, 1.5, z)
        } else {
            let z = 5.0 + unit(&mut rng);
            ((unit(&mut rng) - 0.5) * 2.0, 0.5 + unit(&mut rng), z)
        };
        let p = Vector3::new(x, y, z);
        let q = rm * p + tv;
        let a = [k.fx * x / z + k.cx, k.fy * y / z + k.cy];
        let b = [k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy];
        if !(0.0..640.0).contains(&a[0]) || !(0.0..480.0).contains(&a[1]) {
            continue;
        }
        let n = |rng: &mut SplitMix64| (unit(rng) - 0.5) * noise;
        src.push(a);
        dst.push([b[0] + n(&mut rng), b[1] + n(&mut rng)]);
    }
    (src, dst, r, t)
}

#[test]
fn a_planar_scene_takes_the_homography_start() {
    // Every point on the ground (a drone's view), exact: no eight-point sample gives an
    // essential matrix; the homography's decomposition gives the pose. Two views of one plane
    // allow two motions that put every point in front of both cameras (the classic two-fold
    // ambiguity); either is a correct answer to the data, and the true one must be among them.
    let (src, dst, r, t) = ground_scene(0, 0.0);
    let k = k();
    let px = Slices::new(&src, &dst, None).unwrap();
    let c = Calibrated::new(&px, k, k);
    assert_eq!(eight_point(&c).unwrap_err(), Error::Degenerate);
    let params = PoseParams {
        threshold: threshold_from_pixels(1.0, &k, &k),
        ..PoseParams::default()
    };
    let p = ransac(&c, &params, None).unwrap();
    assert_eq!((p.n_inliers, p.n_in_front), (300, 300));
    assert!(p.cost < 1e-16, "{}", p.cost);
    let (rm, tv) = (from_mat3(&r), Vector3::from(t));
    let h = rm + tv * Vector3::new(0.0, 1.0, 0.0).transpose() / 1.5;
    let valid: Vec<(Mat3<f64>, [f64; 3])> = homography_poses(&h)
        .into_iter()
        .flatten()
        .filter(|(hr, ht)| (0..c.len()).all(|i| in_front(hr, ht, c.src(i), c.dst(i))))
        .map(|(hr, ht)| (to_mat3(&hr), [ht[0], ht[1], ht[2]]))
        .collect();
    let near = |a: &(Mat3<f64>, [f64; 3]), r: &Mat3<f64>, t: &[f64; 3]| {
        rotation_error_deg(&a.0, r) < 0.01 && translation_error_deg(&a.1, t) < 0.1
    };
    assert!(
        valid.iter().any(|v| near(v, &r, &t)),
        "truth not among {valid:?}"
    );
    assert!(
        valid.iter().any(|v| near(v, &p.r, &p.t)),
        "{p:?} not among {valid:?}"
    );
    // Mostly planar with noise (4 % on a box): recovered as well.
    let (src, dst, r, t) = ground_scene(25, 0.6);
    let px = Slices::new(&src, &dst, None).unwrap();
    let p = ransac(&Calibrated::new(&px, k, k), &params, None).unwrap();
    let (er, et) = pose_errors(&p, &r, &t);
    assert!(er < 0.5 && et < 3.0, "R {er} deg, t {et} deg");
}

#[test]
fn homography_decomposition_contains_the_true_motion() {
    let (_, _, r, t) = ground_scene(0, 0.0);
    let tv = Vector3::from(t);
    let rm = from_mat3(&r);
    let tn = tv.normalize();
    let n = Vector3::new(0.0, 1.0, 0.0);
    let h = rm + tv * n.transpose() / 1.5;
    let best = homography_poses(&h)
        .into_iter()
        .flatten()
        .map(|(hr, ht)| {
            rotation_error_deg(&to_mat3(&hr), &r).max(translation_error_deg(
                &[ht[0], ht[1], ht[2]],
                &[tn[0], tn[1], tn[2]],
            ))
        })
        .fold(f64::INFINITY, f64::min);
    assert!(best < 1e-6, "{best}");
}

#[test]
fn the_minimal_solver_agrees_with_the_least_squares_one_on_eight_points() {
    let r = rot([0.2, 1.0, 0.1], 12.0);
    for (seed, t) in [
        (1u64, T_SIDE),
        (2, [0.05, -0.02, 1.0]),
        (3, [0.0, 0.9, 0.1]),
    ] {
        let (src, dst) = scene(&r, &t, 8, |_| 0.3, seed);
        let (s8, d8): ([Point<f64>; 8], [Point<f64>; 8]) = (
            core::array::from_fn(|i| k().normalize(src[i])),
            core::array::from_fn(|i| k().normalize(dst[i])),
        );
        let a = eight_point_minimal(&s8, &d8).unwrap();
        let b = eight_point_selected(&Slices::pair(&s8, &d8), &|_| Some(1.0)).unwrap();
        // Equal up to sign.
        let sgn = if (a.component_mul(&b)).sum() < 0.0 {
            -1.0
        } else {
            1.0
        };
        let d = (a * sgn - b).abs().max();
        assert!(d < 1e-6, "seed {seed}: {d}");
        let a32 = eight_point_minimal(
            &s8.map(|p| p.map(|v| v as f32)),
            &d8.map(|p| p.map(|v| v as f32)),
        )
        .unwrap();
        let d32 = (a32.map(f64::from) * sgn - b).abs().max();
        assert!(d32 < 1e-2, "seed {seed}: f32 {d32}");
    }
    // Repeated points: rank below eight.
    let p = [[0.1, 0.2]; 8];
    assert_eq!(eight_point_minimal(&p, &p).unwrap_err(), Error::Degenerate);
}

/// The guided draws: on a scene whose weighted half is clean and whose other half is mostly
/// outliers (55 % inliers overall, 0.8 % of uniform eight-point samples clean), RANSAC with
/// the more certain half in every other draw stops far sooner than with uniform draws, and
/// both recover the pose; without weights the two draw the same samples.
#[test]
fn guided_draws_from_the_certain_half_stop_sooner() {
    let r = rot([0.3, -1.0, 0.2], 9.0);
    let (src, mut dst) = scene(&r, &T_SIDE, 300, |_| 0.5, 31);
    // The first 150 are certain (weight 4) and clean; 135 of the last 150 (weight 1) outliers.
    let mut rng = SplitMix64(17);
    for d in dst.iter_mut().skip(150).take(135) {
        *d = [unit(&mut rng) * 640.0, unit(&mut rng) * 480.0];
    }
    let w: Vec<f64> = (0..300).map(|i| if i < 150 { 4.0 } else { 1.0 }).collect();
    let run = |weights: Option<&[f64]>, guided: bool, seed: u64| {
        let px = Slices::new(&src, &dst, weights).unwrap();
        let c = Calibrated::new(&px, k(), k());
        let params = PoseParams {
            threshold: threshold_from_pixels(1.5, &k(), &k()),
            seed,
            guided,
            ..PoseParams::default()
        };
        ransac(&c, &params, None).unwrap()
    };
    let (mut guided_its, mut uniform_its) = (0, 0);
    for seed in 0..5 {
        let (g, u) = (run(Some(&w), true, seed), run(Some(&w), false, seed));
        for p in [&g, &u] {
            let (er, et) = pose_errors(p, &r, &T_SIDE);
            assert!(er < 1.0 && et < 2.0, "seed {seed}: R {er} deg, t {et} deg");
        }
        guided_its += g.iterations;
        uniform_its += u.iterations;
    }
    assert!(
        guided_its * 10 < uniform_its,
        "guided {guided_its} vs uniform {uniform_its} hypotheses over five seeds"
    );
    // Unweighted: no certain half, the same draws.
    let (g, u) = (run(None, true, 3), run(None, false, 3));
    assert_eq!((g.iterations, g.r), (u.iterations, u.r));
}

#[test]
fn the_certain_half_is_at_least_half_the_correspondences() {
    let pts: Vec<Point<f64>> = (0..21).map(|i| [i as f64, 0.0]).collect();
    for w in [
        (0..21).map(|i| i as f64).collect::<Vec<_>>(),
        (0..21).map(|i| if i < 14 { 1.0 } else { 2.0 }).collect(),
        (0..21)
            .map(|i| if i % 2 == 0 { 5.0 } else { 0.1 })
            .collect(),
    ] {
        let c = Slices::new(&pts, &pts, Some(&w)).unwrap();
        let t = upper_half_weight(&c).unwrap();
        let above = w.iter().filter(|&&v| v >= t).count();
        // At least half pass, and the next weight up would leave fewer than half.
        assert!(above >= 11, "{w:?}: {t} keeps {above}");
        let next = w
            .iter()
            .copied()
            .filter(|&v| v > t)
            .fold(f64::INFINITY, f64::min);
        assert!(w.iter().filter(|&&v| v >= next).count() < 11, "{w:?}: {t}");
    }
    let ones = std::vec![1.0; 21];
    assert_eq!(
        upper_half_weight(&Slices::new(&pts, &pts, Some(&ones)).unwrap()),
        None
    );
    // Drawing from a set: every index accepted and distinct.
    let mut rng = SplitMix64(4);
    for _ in 0..200 {
        let idx: [usize; 8] = rng.distinct_where(20, |i| i % 2 == 0);
        assert!(idx.iter().all(|i| i % 2 == 0));
        assert!((0..8).all(|a| (0..a).all(|b| idx[a] != idx[b])));
    }
}
