extern crate std;
use super::*;
use std::vec::Vec;

const H: Mat3<f64> = [[0.9, 0.05, 12.0], [-0.04, 1.1, -7.0], [1e-4, -2e-4, 1.0]];

fn cast<T: Real>(h: &Mat3<f64>) -> Mat3<T> {
    h.map(|r| r.map(T::c))
}

fn grid<T: Real>() -> Vec<Point<T>> {
    (0..12)
        .flat_map(|i| {
            (0..9).map(move |j| [T::c(i as f64 * 27.0 + 3.0), T::c(j as f64 * 25.0 + 5.0)])
        })
        .collect()
}

fn max_abs_diff<T: Real>(a: &Mat3<T>, b: &Mat3<f64>) -> f64 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x.as_f64() - y).abs())
        .fold(0.0, f64::max)
}

/// Corner error (HPatches) of `h` against `H` on a 320x240 frame.
fn corner_error<T: Real>(h: &Mat3<T>) -> f64 {
    let hd = h.map(|r| r.map(|v| v.as_f64()));
    [[0.0, 0.0], [319.0, 0.0], [0.0, 239.0], [319.0, 239.0]]
        .iter()
        .map(|&c| {
            let (a, b) = (apply(&H, c).unwrap(), apply(&hd, c).unwrap());
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / 4.0
}

fn unit(rng: &mut SplitMix64) -> f64 {
    rng.below(1 << 20) as f64 / f64::from(1 << 20)
}

fn dlt_recovers_exact<T: Real>(tol: f64) {
    let src = grid::<T>();
    let hh = cast::<T>(&H);
    let dst: Vec<_> = src.iter().map(|p| apply(&hh, *p).unwrap()).collect();
    let h = dlt(&src, &dst, None).unwrap();
    assert!(max_abs_diff(&h, &H) < tol, "{h:?}");
    // From a minimal sample (the grid's four corners).
    let idx = [0, 8, 99, 107];
    let h4 = dlt(&idx.map(|i| src[i]), &idx.map(|i| dst[i]), None).unwrap();
    assert!(max_abs_diff(&h4, &H) < tol, "{h4:?}");
}

#[test]
fn dlt_recovers_an_exact_homography_in_f64_and_f32() {
    dlt_recovers_exact::<f64>(1e-8);
    // f32: the 12 px shift's relative precision (2^-24 of a few hundred pixels).
    dlt_recovers_exact::<f32>(2e-3);
}

#[test]
fn bad_input_is_an_error_never_a_panic() {
    let line: Vec<Point<f64>> = (0..6).map(|i| [i as f64, 2.0 * i as f64]).collect();
    assert_eq!(
        dlt(&line[..3], &line[..3], None),
        Err(Error::TooFew { got: 3, needed: 4 })
    );
    // Collinear points leave the DLT a family of solutions: one comes out, or an error; RANSAC
    // never fits such a sample (below).
    let _ = dlt(&line, &line, None);
    let same = [[1.0, 1.0]; 5];
    assert_eq!(dlt(&same, &same, None).err(), Some(Error::Degenerate));
    let src = grid::<f64>();
    let mut dst = src.clone();
    dst[7][1] = f64::NAN;
    let mut mask = std::vec![false; src.len()];
    let p = RansacParams::default();
    assert_eq!(
        ransac(&Slices::new(&src, &dst, None).unwrap(), &p, Some(&mut mask)).err(),
        Some(Error::NonFinite { index: 7 })
    );
    assert_eq!(
        Slices::new(&src, &src[1..], None).err(),
        Some(Error::LengthMismatch {
            src: src.len(),
            other: src.len() - 1
        })
    );
    assert_eq!(
        ransac(
            &Slices::new(&src, &src, None).unwrap(),
            &p,
            Some(&mut mask[1..])
        )
        .err(),
        Some(Error::LengthMismatch {
            src: src.len(),
            other: src.len() - 1
        })
    );
    let w = std::vec![-1.0; src.len()];
    assert_eq!(
        ransac(
            &Slices::new(&src, &src, Some(&w)).unwrap(),
            &p,
            Some(&mut mask)
        )
        .err(),
        Some(Error::NonFinite { index: 0 })
    );
    assert_eq!(
        ransac(
            &Slices::new(&src[..3], &src[..3], None).unwrap(),
            &p,
            Some(&mut mask[..3])
        )
        .err(),
        Some(Error::TooFew { got: 3, needed: 4 })
    );
    // Every point on one line: no sample is usable.
    let mut m = std::vec![false; line.len()];
    assert_eq!(
        ransac(&Slices::new(&line, &line, None).unwrap(), &p, Some(&mut m)).err(),
        Some(Error::NoModel)
    );
}

#[test]
fn invert_roundtrip() {
    let inv = invert(&H).unwrap();
    assert!(max_abs_diff(&normalize(mul(&H, &inv)), &identity()) < 1e-12);
    assert!(invert(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
}

fn outlier_set<T: Real>() -> (Vec<Point<T>>, Vec<Point<T>>, usize) {
    let src = grid::<T>();
    let hh = cast::<T>(&H);
    let mut rng = SplitMix64(7);
    let mut dst: Vec<_> = src.iter().map(|p| apply(&hh, *p).unwrap()).collect();
    let n_out = dst.len() * 4 / 10;
    for d in dst.iter_mut().take(n_out) {
        d[0] += T::c(20.0 + rng.below(100) as f64);
        d[1] -= T::c(15.0 + rng.below(80) as f64);
    }
    (src, dst, n_out)
}

fn ransac_ignores_outliers<T: Real>(tol: f64) {
    let (src, dst, n_out) = outlier_set::<T>();
    let p = RansacParams::default();
    let mut mask = std::vec![false; src.len()];
    let r = ransac(&Slices::new(&src, &dst, None).unwrap(), &p, Some(&mut mask)).unwrap();
    assert_eq!(r.n_inliers, src.len() - n_out);
    assert!(mask[..n_out].iter().all(|&b| !b));
    assert!(mask[n_out..].iter().all(|&b| b));
    assert!(corner_error(&r.h) < tol, "{}", corner_error(&r.h));
    let mut again_mask = std::vec![false; src.len()];
    let again = ransac(
        &Slices::new(&src, &dst, None).unwrap(),
        &p,
        Some(&mut again_mask),
    )
    .unwrap();
    assert_eq!(again.h, r.h);
    assert_eq!(again.iterations, r.iterations);
    assert_eq!(again_mask, mask);
}

#[test]
fn ransac_ignores_outliers_and_is_deterministic() {
    ransac_ignores_outliers::<f64>(1e-6);
    ransac_ignores_outliers::<f32>(2e-3);
}

/// Precise matches (0.05 px noise) plus a cluster of wrong ones near the right border, just
/// above the threshold: a model tilted towards the cluster has more inliers and corners a
/// pixel off; MSAC with local optimisation keeps the precise one.
#[test]
fn ransac_prefers_the_precise_model_over_more_inliers() {
    let mut rng = SplitMix64(11);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for _ in 0..300 {
        let p = [unit(&mut rng) * 319.0, unit(&mut rng) * 239.0];
        let q = apply(&H, p).unwrap();
        src.push(p);
        dst.push([
            q[0] + 0.1 * (unit(&mut rng) - 0.5),
            q[1] + 0.1 * (unit(&mut rng) - 0.5),
        ]);
    }
    for _ in 0..40 {
        let p = [280.0 + unit(&mut rng) * 39.0, unit(&mut rng) * 239.0];
        let q = apply(&H, p).unwrap();
        let (r, a) = (
            1.6 + 1.4 * unit(&mut rng),
            unit(&mut rng) * core::f64::consts::TAU,
        );
        src.push(p);
        dst.push([q[0] + r * a.cos(), q[1] + r * a.sin()]);
    }
    let mut mask = std::vec![false; src.len()];
    for seed in 1..=8 {
        let p = RansacParams {
            threshold: 1.5,
            seed,
            ..RansacParams::default()
        };
        let r = ransac(&Slices::new(&src, &dst, None).unwrap(), &p, Some(&mut mask)).unwrap();
        let e = corner_error(&r.h);
        assert!(
            e < 0.1,
            "seed {seed}: corner error {e:.3} px, {} inliers",
            r.n_inliers
        );
    }
}

/// Noisy matches: `noise_px(i)` uniform noise amplitude of match `i`.
fn noisy(noise_px: impl Fn(usize) -> f64, seed: u64) -> (Vec<Point<f64>>, Vec<Point<f64>>) {
    let src = grid::<f64>();
    let mut rng = SplitMix64(seed);
    let dst = src
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = apply(&H, *p).unwrap();
            let a = noise_px(i);
            [
                q[0] + a * (unit(&mut rng) - 0.5),
                q[1] + a * (unit(&mut rng) - 0.5),
            ]
        })
        .collect();
    (src, dst)
}

#[test]
fn lm_lowers_the_cost_and_its_covariance_follows_the_noise() {
    let cost = |h: &Mat3<f64>, s: &[Point<f64>], d: &[Point<f64>]| -> f64 {
        s.iter()
            .zip(d)
            .map(|(a, b)| reprojection_error_sq(h, *a, *b))
            .sum()
    };
    let mut traces = Vec::new();
    for amp in [0.5, 2.0] {
        let (src, dst) = noisy(|_| amp, 3);
        let h0 = dlt(&src, &dst, None).unwrap();
        let lm = refine_lm(&h0, &src, &dst, None, 20).unwrap();
        assert!(cost(&lm.h, &src, &dst) <= cost(&h0, &src, &dst));
        assert!((lm.cost - cost(&lm.h, &src, &dst)).abs() < 1e-9);
        assert!(corner_error(&lm.h) < amp);
        let c = lm.covariance.expect("108 points: redundant");
        // Symmetric, positive diagonal.
        for a in 0..8 {
            assert!(c[a][a] > 0.0);
            for b in 0..8 {
                assert!((c[a][b] - c[b][a]).abs() <= 1e-9 * c[a][a].abs().max(c[b][b].abs()));
            }
        }
        // The translation entries' standard deviations are about the noise over sqrt(n).
        traces.push((c[2][2].sqrt(), c[5][5].sqrt()));
    }
    // Four times the noise: about four times the standard deviation.
    let r = traces[1].0 / traces[0].0;
    assert!((3.0..5.0).contains(&r), "{traces:?}");
    // The minimal case has no redundancy, so no covariance.
    let idx = [0, 8, 99, 107];
    let (src, dst) = noisy(|_| 0.5, 3);
    let (s4, d4) = (idx.map(|i| src[i]), idx.map(|i| dst[i]));
    let h4 = dlt(&s4, &d4, None).unwrap();
    assert!(refine_lm(&h4, &s4, &d4, None, 5)
        .unwrap()
        .covariance
        .is_none());
}

/// Half the matches are ten times noisier: inverse-variance weights give a closer fit than
/// equal weights, and the same fit as leaving the noisy ones out would give, roughly.
#[test]
fn inverse_variance_weights_beat_equal_weights_on_mixed_noise() {
    let mut wins = 0;
    for seed in 0..10 {
        let amp = |i: usize| if i.is_multiple_of(2) { 0.2 } else { 2.0 };
        let (src, dst) = noisy(amp, 100 + seed);
        let w: Vec<f64> = (0..src.len()).map(|i| 1.0 / (amp(i) * amp(i))).collect();
        let p = RansacParams::default();
        let mut m = std::vec![false; src.len()];
        let plain = ransac(&Slices::new(&src, &dst, None).unwrap(), &p, Some(&mut m)).unwrap();
        let weighted = ransac(
            &Slices::new(&src, &dst, Some(&w)).unwrap(),
            &p,
            Some(&mut m),
        )
        .unwrap();
        wins += usize::from(corner_error(&weighted.h) < corner_error(&plain.h));
    }
    assert!(wins >= 8, "weighted closer on {wins} of 10 seeds");
}

/// The f32 fit (the firmware's) stays close to the f64 fit (the host's evaluation).
#[test]
fn f32_and_f64_fits_agree_to_f32_precision() {
    let (src, dst) = noisy(|_| 1.0, 5);
    let mut m = std::vec![false; src.len()];
    let r64 = ransac(
        &Slices::new(&src, &dst, None).unwrap(),
        &RansacParams::default(),
        Some(&mut m),
    )
    .unwrap();
    let s32: Vec<Point<f32>> = src.iter().map(|p| p.map(|v| v as f32)).collect();
    let d32: Vec<Point<f32>> = dst.iter().map(|p| p.map(|v| v as f32)).collect();
    let r32 = ransac(
        &Slices::new(&s32, &d32, None).unwrap(),
        &RansacParams::default(),
        None,
    )
    .unwrap();
    let h64 = r64.h;
    let d = corner_error(&r32.h) - corner_error(&h64);
    assert!(d.abs() < 0.01, "corner errors differ by {d}");
}
