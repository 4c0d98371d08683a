use super::gauss_newton::*;
use super::sampling::*;
use super::*;

/// [`refine_point`] with fresh windows.
fn refine_point_once(
    a: &Frame<'_>,
    b: &Frame<'_>,
    pa: [f32; 2],
    pb: [f32; 2],
    params: &RefineParams,
) -> ([f32; 2], Outcome, Option<[f32; 3]>) {
    refine_point(a, b, pa, pb, params, &mut Scratch::new(), &mut 0)
}
use std::prelude::rust_2021::*;

/// A smooth texture, evaluated at continuous positions (pixel centres at i + 0.5).
fn texture(x: f32, y: f32) -> f32 {
    let v = 128.0
        + 50.0 * libm::sinf(0.31 * x + 0.11 * y)
        + 40.0 * libm::cosf(0.23 * y - 0.17 * x + 1.0)
        + 25.0 * libm::sinf(0.53 * x * 0.7 + 0.41 * y);
    v.clamp(0.0, 255.0)
}

/// Frame whose pixel (i, j) holds `texture(i + 0.5 - dx, j + 0.5 - dy)`: the content
/// moved by (+dx, +dy).
fn render(w: usize, h: usize, dx: f32, dy: f32) -> Vec<u8> {
    pixels(w, h, |x, y| texture(x - dx, y - dy))
}

/// The `w x h` frame whose pixel (i, j) is `f(i + 0.5, j + 0.5)` rounded.
fn pixels(w: usize, h: usize, f: impl Fn(f32, f32) -> f32) -> Vec<u8> {
    let mut v = Vec::with_capacity(w * h);
    for j in 0..h {
        for i in 0..w {
            v.push(libm::roundf(f(i as f32 + 0.5, j as f32 + 0.5)) as u8);
        }
    }
    v
}

fn m(a: [f32; 2], b: [f32; 2]) -> Match {
    Match {
        a,
        b,
        confidence: 0.5,
        aleatoric: 1.0,
        epistemic: 2.0,
        refine: Refinement::NOT_RUN,
        net_aleatoric: 1.0,
        net_epistemic: 2.0,
    }
}

/// `data` as a frame of `w x h` pixels, rows `stride` apart.
fn strided(data: &[u8], w: usize, h: usize, stride: usize) -> Frame<'_> {
    Frame {
        stride,
        ..Frame::new(data, w, h)
    }
}

/// Pseudo-random pixels (a multiplicative hash of the index).
fn hashed_pixels(n: usize) -> Vec<u8> {
    (0..n).map(|k| ((k * 2_654_435_761) >> 13) as u8).collect()
}

#[test]
fn window_sampling_equals_the_plain_bilinear_sample() {
    let (w, h, stride) = (41, 29, 50);
    let data = hashed_pixels(stride * h);
    let f = strided(&data, w, h, stride);
    let mut out = [0.0f32; MAX_T * MAX_T];
    for &(u, v, n) in &[
        (0.0, 0.0, 3),
        (3.25, 7.75, 17),
        (22.999, 10.5, 17),
        (39.0 - 4.0, 27.0 - 4.0, 5),
    ] {
        sample_window(&f, u, v, n, &mut out);
        for j in 0..n {
            for i in 0..n {
                let want = sample(&f, u + i as f32, v + j as f32);
                assert!(
                    (out[j * n + i] - want).abs() < 1e-3,
                    "({u}, {v}) + ({i}, {j})"
                );
            }
        }
    }
}

/// The fixed-point sample is the bilinear interpolation at its position rounded to the
/// 1/256 px weight grid, to the f32 form's precision.
#[test]
fn fixed_point_sample_is_the_bilinear_sample_on_its_grid() {
    let (w, h, stride) = (41, 29, 50);
    let data = hashed_pixels(stride * h);
    let f = strided(&data, w, h, stride);
    for k in 0..5000 {
        let u = (w - 2) as f32 * (0.5 + 0.5 * noise(k, 1)).clamp(0.0, 1.0);
        let v = (h - 2) as f32 * (0.5 + 0.5 * noise(k, 2)).clamp(0.0, 1.0);
        let (wu, wv) = (to_fixed(u) + POS_ROUND, to_fixed(v) + POS_ROUND);
        let (wu, wv) = (
            wu.min(((w - 2) as i64) << POS_BITS) as i32,
            wv.min(((h - 2) as i64) << POS_BITS) as i32,
        );
        // The position the weights stand for: the top 8 fractional bits.
        let grid = |x: i32| (x >> (POS_BITS - WEIGHT_BITS)) as f32 / 256.0;
        let want = sample(&f, grid(wu), grid(wv));
        let got = sample_fixed(&f, wu, wv);
        assert!((got - want).abs() < 1e-3, "({u}, {v}): {got} vs {want}");
        // And within a 1/512 px move of the exact bilinear sample.
        assert!((grid(wu) - u).abs() <= 1.0 / 512.0 + 1e-5);
    }
}

/// `sample_warped` is the plain per-sample form (`WarpGrid::clamped`, `sample_fixed`) bit
/// for bit, inside (the unclamped rows) and across the borders, and the positions are
/// within a 1/512 px rounding (plus the fixed-point step's) of the f32 warp.
#[test]
fn warped_sampling_is_the_plain_form_bit_for_bit() {
    let (w, h, stride) = (64, 48, 70);
    let data = hashed_pixels(stride * h);
    let f = strided(&data, w, h, stride);
    let (umax, vmax) = ((w - 2) as f32, (h - 2) as f32);
    let mut out = [0.0f32; MAX_W * MAX_W];
    let mut inside_windows = 0;
    for k in 0..3000 {
        let r = |s: usize| noise(k, s);
        let n = 3 + 2 * (k % 7);
        let p = [w as f32 * (0.5 + 0.6 * r(1)), h as f32 * (0.5 + 0.6 * r(2))];
        let (sc, th) = (1.0 + 0.5 * r(3), 0.6 * r(4));
        let m = [
            [sc * libm::cosf(th) + 0.1 * r(5), -sc * libm::sinf(th)],
            [sc * libm::sinf(th), sc * libm::cosf(th) + 0.1 * r(6)],
        ];
        sample_warped(&f, p, m, n, &mut out);
        let g = WarpGrid::new(&f, p, m, n);
        let c0 = (n / 2) as f32;
        let mut all_in = true;
        for j in 0..n {
            for i in 0..n {
                let (u, v) = g.clamped(i, j);
                let want = sample_fixed(&f, u, v);
                assert_eq!(
                    out[j * n + i].to_bits(),
                    want.to_bits(),
                    "window {k} ({i}, {j})"
                );
                let (x, y) = (i as f32 - c0, j as f32 - c0);
                let fu = p[0] - 0.5 + m[0][0] * x + m[0][1] * y;
                let fv = p[1] - 0.5 + m[1][0] * x + m[1][1] * y;
                all_in &= (0.0..=umax).contains(&fu) && (0.0..=vmax).contains(&fv);
                let pos = |q: i32| (q >> (POS_BITS - WEIGHT_BITS)) as f32 / 256.0;
                let tol = 1.0 / 512.0 + 1e-3;
                assert!((pos(u) - fu.clamp(0.0, umax)).abs() <= tol, "window {k} u");
                assert!((pos(v) - fv.clamp(0.0, vmax)).abs() <= tol, "window {k} v");
            }
        }
        inside_windows += usize::from(all_in);
    }
    // Both paths were taken.
    assert!(
        (500..2900).contains(&inside_windows),
        "{inside_windows} windows inside"
    );
}

/// The affine gradient's fused row pass ([`warped_row_sums`]: samples consumed as they come)
/// gives the bits of the stored form: [`warped_row_inside`]'s row, then the accumulation
/// `Template::gradient` ran on it before the fusion, in the same order.
#[test]
fn fused_row_sums_equal_the_stored_row_bit_for_bit() {
    let (w, h, stride) = (64, 48, 70);
    let data = hashed_pixels(stride * h);
    let f = strided(&data, w, h, stride);
    let mut fused = 0;
    for k in 0..2000 {
        let r = |s: usize| noise(k, s);
        let n = 3 + 2 * (k % 7);
        let p = [w as f32 * (0.5 + 0.3 * r(1)), h as f32 * (0.5 + 0.3 * r(2))];
        let m = [
            [1.0 + 0.4 * r(3), 0.3 * r(4)],
            [0.3 * r(5), 1.0 + 0.4 * r(6)],
        ];
        let g = WarpGrid::new(&f, p, m, n);
        if !g.corners_inside(n) {
            continue;
        }
        let gx: Vec<f32> = (0..n).map(|i| 40.0 * noise(k, 10 + i)).collect();
        let gy: Vec<f32> = (0..n).map(|i| 40.0 * noise(k, 40 + i)).collect();
        let (t_mean, c0) = (100.0 + 50.0 * r(7), (n / 2) as f32);
        let step = (g.di.0 as i32, g.di.1 as i32);
        let (mut sw, mut sww) = (3.0 * r(8), 50.0 + r(9));
        let (mut sw2, mut sww2) = (sw, sww);
        for j in 0..n {
            let (u, v) = g.at(0, j);
            let (u, v) = (u as i32, v as i32);
            let got = warped_row_sums(&f, (u, v), step, &gx, &gy, t_mean, -c0, &mut sw, &mut sww);
            let mut row = vec![0.0f32; n];
            warped_row_inside(&f, u, v, step.0, step.1, &mut row);
            let (mut ra, mut rc, mut rax, mut rcx) = (0.0f32, 0.0, 0.0, 0.0);
            let mut x = -c0;
            for i in 0..n {
                let wv = row[i] - t_mean;
                sw2 += wv;
                sww2 += wv * wv;
                let (a, c) = (gx[i] * wv, gy[i] * wv);
                ra += a;
                rc += c;
                rax += a * x;
                rcx += c * x;
                x += 1.0;
            }
            let want = [ra, rc, rax, rcx];
            assert_eq!(
                got.map(f32::to_bits),
                want.map(f32::to_bits),
                "window {k} row {j}"
            );
            assert_eq!(
                (sw.to_bits(), sww.to_bits()),
                (sw2.to_bits(), sww2.to_bits())
            );
        }
        fused += 1;
    }
    assert!(fused > 500, "{fused} windows inside");
}

#[test]
fn fused_gradient_equals_the_reference() {
    let (w, h) = (112, 96);
    let s = [[1.1, -0.2], [0.25, 0.95]];
    let da = render_warped(w, h, [[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0], 1.0, 0.0);
    let db = render_warped(w, h, s, [1.3, -0.7], 0.7, 40.0);
    let (fa, fb) = (Frame::new(&da, w, h), Frame::new(&db, w, h));
    let mut cases = 0;
    for (motion, np) in [(Motion::Translation, 2), (Motion::Affine, NP)] {
        for r in [2, 4, MAX_RADIUS] {
            let (nt, nw) = (2 * r + 3, 2 * r + 1);
            for &(pa, pb, m) in &[
                ([40.0, 30.0], [41.2, 29.4], [[1.0, 0.0], [0.0, 1.0]]),
                ([70.3, 55.8], [72.0, 57.1], [[1.1, -0.2], [0.25, 0.95]]),
                // Near a border: the warped window is clamped.
                (
                    [12.0, 50.0],
                    [r as f32 + 1.0, 48.0],
                    [[1.3, 0.3], [-0.3, 1.3]],
                ),
            ] {
                let m = if np == 2 { [[1.0, 0.0], [0.0, 1.0]] } else { m };
                let mut t = [0.0f32; MAX_T * MAX_T];
                let rt = (r + 1) as f32;
                sample_window(&fa, pa[0] - 0.5 - rt, pa[1] - 0.5 - rt, nt, &mut t);
                let n = nw * nw;
                let (mut tw, mut gx, mut gy) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                // (template_moments_equal_the_plain_sums checks these against the plain form.)
                template_gradient(&t, nt, nw, np, &mut tw, &mut gx, &mut gy);
                let (tm, ts) = mean_std(&tw);
                let tpl = Template::new(&tw, &gx, &gy, nw, np, tm, ts);
                for gain_bias in [false, true] {
                    let mut w1 = vec![0.0; n];
                    let mut w2 = vec![0.0; n];
                    let fast = tpl.gradient(&fb, pb, m, gain_bias, &mut w1).unwrap();
                    let slow = tpl
                        .gradient_reference(&fb, pb, m, gain_bias, &mut w2)
                        .unwrap();
                    let scale = slow.iter().fold(1.0f32, |a, v| a.max(v.abs()));
                    for q in 0..np {
                        assert!(
                            (fast[q] - slow[q]).abs() <= 1e-4 * scale,
                            "{motion:?} r {r} gain_bias {gain_bias}: {fast:?} vs {slow:?}"
                        );
                    }
                    cases += 1;
                }
            }
        }
    }
    assert_eq!(cases, 36);
    // A flat B window under gain and bias is refused by both.
    let flat = vec![90u8; w * h];
    let ff = Frame::new(&flat, w, h);
    let (tw, gx, gy) = (vec![1.0; 25], vec![1.0; 25], vec![0.5; 25]);
    let tpl = Template::new(&tw, &gx, &gy, 5, NP, 1.0, 2.0);
    let mut win = vec![0.0; 25];
    let id = [[1.0, 0.0], [0.0, 1.0]];
    assert!(tpl
        .gradient(&ff, [40.0, 40.0], id, true, &mut win)
        .is_none());
    assert!(tpl
        .gradient_reference(&ff, [40.0, 40.0], id, true, &mut win)
        .is_none());
}

/// The moment form of the Gauss-Newton matrix and the row sums of the template equal the
/// plain pixel-by-pixel forms (to f32 rounding), for both motions and every radius.
#[test]
fn template_moments_equal_the_plain_sums() {
    let (w, h) = (112, 96);
    let da = render_warped(w, h, [[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0], 1.0, 0.0);
    let fa = Frame::new(&da, w, h);
    let mut cases = 0;
    for (np, r) in [2, NP]
        .into_iter()
        .flat_map(|np| (1..=MAX_RADIUS).map(move |r| (np, r)))
    {
        let (nt, nw) = (2 * r + 3, 2 * r + 1);
        for pa in [[40.0f32, 30.0], [70.3, 55.8], [20.6, 70.1]] {
            let mut t = [0.0f32; MAX_T * MAX_T];
            let rt = (r + 1) as f32;
            sample_window(&fa, pa[0] - 0.5 - rt, pa[1] - 0.5 - rt, nt, &mut t);
            let n = nw * nw;
            let (mut tw, mut gx, mut gy) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            let hm = template_gradient(&t, nt, nw, np, &mut tw, &mut gx, &mut gy);
            for j in 0..nw {
                for i in 0..nw {
                    let c = (j + 1) * nt + (i + 1);
                    assert_eq!(tw[j * nw + i], t[c]);
                    assert_eq!(gx[j * nw + i], 0.5 * (t[c + 1] - t[c - 1]));
                    assert_eq!(gy[j * nw + i], 0.5 * (t[c + nt] - t[c - nt]));
                }
            }
            let hr = hessian_reference(&gx, &gy, nw, np);
            let scale = hr.iter().flatten().fold(1.0f32, |a, v| a.max(v.abs()));
            for p in 0..np {
                for q in 0..=p {
                    assert!(
                        (hm[p][q] - hr[p][q]).abs() <= 1e-5 * scale,
                        "np {np} r {r} H[{p}][{q}] {} vs {}",
                        hm[p][q],
                        hr[p][q]
                    );
                }
            }
            let (tm, ts) = mean_std(&tw);
            let tpl = Template::new(&tw, &gx, &gy, nw, np, tm, ts);
            let (rj, rt) = tpl.sums_reference();
            let sj = rj.iter().chain(&rt).fold(1.0f32, |a, v| a.max(v.abs()));
            for q in 0..NP {
                assert!(
                    (tpl.sum_j[q] - rj[q]).abs() <= 1e-5 * sj,
                    "np {np} r {r} sum_j"
                );
                assert!(
                    (tpl.sum_jt[q] - rt[q]).abs() <= 1e-5 * sj,
                    "np {np} r {r} sum_jt"
                );
            }
            cases += 1;
        }
    }
    assert_eq!(cases, 2 * MAX_RADIUS * 3);
}

#[test]
fn recovers_a_known_sub_pixel_shift() {
    let (w, h) = (96, 64);
    let (dx, dy) = (1.37, -0.62);
    let (da, db) = (render(w, h, 0.0, 0.0), render(w, h, dx, dy));
    let (fa, fb) = (Frame::new(&da, w, h), Frame::new(&db, w, h));
    let p = RefineParams::default();
    let mut ms = Vec::with_capacity(4);
    for &(x, y) in &[(20.0, 20.0), (44.0, 28.0), (68.0, 36.0), (36.0, 44.0)] {
        // The network's guess: off by up to 1.5 px.
        ms.push(m([x, y], [x + dx + 1.2, y + dy - 0.9]));
    }
    let stats = refine_matches(&fa, &fb, &mut ms, &p).unwrap();
    assert_eq!(stats.refined, 4, "{stats:?}");
    for q in &ms {
        let e = ((q.b[0] - q.a[0] - dx).powi(2) + (q.b[1] - q.a[1] - dy).powi(2)).sqrt();
        assert!(e < 0.05, "refined error {e} px at {:?}", q.a);
        assert_eq!(q.confidence, 0.5);
        assert_eq!(q.refine, Refinement::REFINED);
        // The refined point's own uncertainty: tiny for a noise-free texture (far below
        // the network's 1 cell²), the epistemic part divided by the confidence 0.5.
        assert!(q.aleatoric > 0.0 && q.aleatoric < 1e-3, "{}", q.aleatoric);
        assert!((q.epistemic / q.aleatoric - 2.0).abs() < 1e-4);
    }
}

/// Pseudo-random noise in [-1, 1] (a hash of the index and a seed).
fn noise(k: usize, seed: usize) -> f32 {
    let h = (k.wrapping_mul(2_654_435_761) ^ seed.wrapping_mul(40_503)).wrapping_mul(2_246_822_519);
    ((h >> 8) & 0xffff) as f32 / 32767.5 - 1.0
}

/// The covariance follows the noise: a B frame with 4x the noise amplitude gives about 16x
/// the variance of the refined point (sigma^2 H^-1), and points keep their order of
/// precision whatever the network said.
#[test]
fn covariance_grows_with_the_noise_of_the_window() {
    let (w, h) = (96, 64);
    let (dx, dy) = (0.8, 0.3);
    let da = render(w, h, 0.0, 0.0);
    let clean = render(w, h, dx, dy);
    let noisy = |amp: f32| -> Vec<u8> {
        clean
            .iter()
            .enumerate()
            .map(|(k, &v)| libm::roundf((v as f32 + amp * noise(k, 7)).clamp(0.0, 255.0)) as u8)
            .collect()
    };
    let fa = Frame::new(&da, w, h);
    let mut var = [0.0f32; 2];
    for (slot, amp) in [(0, 3.0f32), (1, 12.0)] {
        let db = noisy(amp);
        let fb = Frame::new(&db, w, h);
        let mut ms = [m([48.0, 32.0], [48.0 + dx, 32.0 + dy])];
        refine_matches(&fa, &fb, &mut ms, &RefineParams::default()).unwrap();
        assert_eq!(ms[0].refine, Refinement::REFINED);
        var[slot] = ms[0].aleatoric;
    }
    let ratio = var[1] / var[0];
    assert!(
        (8.0..32.0).contains(&ratio),
        "variance ratio {ratio} ({var:?})"
    );
}

#[test]
fn point_uncertainty_combines_the_window_and_the_confidence() {
    // (c_xx + c_yy) / 2 = 0.64 px^2 = 0.01 cell^2; P = 0.25.
    let (ua, ue) = point_uncertainty(Some([0.5, 0.1, 0.78]), 0.2, 0.6, 0.25);
    assert!(
        (ua - 0.01).abs() < 1e-7 && (ue - 0.04).abs() < 1e-7,
        "{ua} {ue}"
    );
    // A point the refinement left: the network's u_a, its u_e over P.
    assert_eq!(point_uncertainty(None, 0.2, 0.6, 0.5), (0.2, 1.2));
    // A degenerate confidence does not divide by zero.
    let (_, ue) = point_uncertainty(None, 0.2, 0.6, 0.0);
    assert!(ue.is_finite() && ue > 1e5);
    let (_, ue) = point_uncertainty(None, 0.2, 0.6, f32::NAN);
    assert!(ue.is_finite());
}

#[test]
fn refinement_codes_name_their_outcomes() {
    for o in [
        Outcome::Refined,
        Outcome::Flat,
        Outcome::Outside,
        Outcome::Diverged,
    ] {
        assert_eq!(Refinement::from(o).outcome(), Some(o));
    }
    assert_eq!(Refinement::NOT_RUN.outcome(), None);
    assert_eq!(Refinement(77).outcome(), None);
    assert_eq!(Refinement(77).name(), "unknown");
    assert_eq!(Refinement::OUTSIDE.name(), "border");
    assert_eq!(Match::default().refine, Refinement::NOT_RUN);
}

#[test]
fn every_radius_and_a_strided_frame() {
    let (w, h, stride) = (80, 60, 97);
    let src = render(w, h, 0.0, 0.0);
    let moved = render(w, h, -0.8, 0.45);
    let mut padded = vec![0u8; stride * h];
    for j in 0..h {
        padded[j * stride..j * stride + w].copy_from_slice(&moved[j * w..(j + 1) * w]);
    }
    let fa = Frame::new(&src, w, h);
    let fb = strided(&padded, w, h, stride);
    for motion in [Motion::Translation, Motion::Affine] {
        let first = if motion == Motion::Affine {
            MIN_AFFINE_RADIUS
        } else {
            1
        };
        for radius in first..=MAX_RADIUS {
            // A 3x3 window is too small to estimate a gain and a bias as well.
            let p = RefineParams {
                radius,
                motion,
                gain_bias: false,
                ..RefineParams::default()
            };
            let (q, o, _) = refine_point_once(&fa, &fb, [40.0, 30.0], [40.0, 31.0], &p);
            assert_eq!(o, Outcome::Refined, "{motion:?} radius {radius}");
            let tol = if radius <= 2 { 0.3 } else { 0.08 };
            assert!(
                (q[0] - 39.2).abs() < tol && (q[1] - 30.45).abs() < tol,
                "{motion:?} radius {radius}: {q:?}"
            );
        }
    }
    let affine_r1 = RefineParams {
        radius: 1,
        ..RefineParams::default()
    };
    let mut one = [m([40.0, 30.0], [40.0, 31.0])];
    assert!(refine_matches(&fa, &fb, &mut one, &affine_r1).is_err());
}

/// A texture with structure from 4 to 30 px, like a photograph's (the smooth `texture`
/// looks like a ramp in a small window, which a gain and bias can mimic).
fn rich(x: f32, y: f32) -> f32 {
    let v = 0.6 * texture(x, y)
        + 30.0 * libm::sinf(0.9 * x + 0.3 * y) * libm::cosf(0.7 * y - 0.2 * x)
        + 20.0 * libm::sinf(1.3 * y + 0.5);
    v.clamp(0.0, 255.0)
}

/// Frame whose content is `rich` seen through `q = c + s (x - c) + t` (c the frame centre),
/// then `gain * v + bias`: A's point `x` lies at `q` in this frame.
fn render_warped(
    w: usize,
    h: usize,
    s: [[f32; 2]; 2],
    t: [f32; 2],
    gain: f32,
    bias: f32,
) -> Vec<u8> {
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    let inv = [
        [s[1][1] / det, -s[0][1] / det],
        [-s[1][0] / det, s[0][0] / det],
    ];
    pixels(w, h, |px, py| {
        let (qx, qy) = (px - cx - t[0], py - cy - t[1]);
        let x = cx + inv[0][0] * qx + inv[0][1] * qy;
        let y = cy + inv[1][0] * qx + inv[1][1] * qy;
        (gain * rich(x, y) + bias).clamp(0.0, 255.0)
    })
}

/// Mean end-point error of refining guesses `truth + off` on a grid of A points.
fn grid_error(
    w: usize,
    h: usize,
    s: [[f32; 2]; 2],
    t: [f32; 2],
    gain: f32,
    bias: f32,
    p: &RefineParams,
) -> (f32, RefineStats) {
    let da = render_warped(w, h, [[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0], 1.0, 0.0);
    let db = render_warped(w, h, s, t, gain, bias);
    let (fa, fb) = (Frame::new(&da, w, h), Frame::new(&db, w, h));
    let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
    let truth = |x: f32, y: f32| {
        [
            cx + s[0][0] * (x - cx) + s[0][1] * (y - cy) + t[0],
            cy + s[1][0] * (x - cx) + s[1][1] * (y - cy) + t[1],
        ]
    };
    let mut ms = Vec::new();
    for k in 0..9 {
        let (x, y) = (
            cx - 16.0 + 16.0 * (k % 3) as f32,
            cy - 12.0 + 12.0 * (k / 3) as f32,
        );
        let q = truth(x, y);
        ms.push(m([x, y], [q[0] + 0.9, q[1] - 1.1]));
    }
    let stats = refine_matches(&fa, &fb, &mut ms, p).unwrap();
    let mut sum = 0.0;
    for q in &ms {
        let g = truth(q.a[0], q.a[1]);
        sum += ((q.b[0] - g[0]).powi(2) + (q.b[1] - g[1]).powi(2)).sqrt();
    }
    (sum / ms.len() as f32, stats)
}

#[test]
fn affine_follows_rotation_and_scale_where_translation_is_biased() {
    let (c, sn) = (1.15 * libm::cosf(0.21), 1.15 * libm::sinf(0.21));
    let s = [[c, -sn], [sn, c]];
    let t = [1.3, -0.7];
    let affine = RefineParams::default();
    let translation = RefineParams {
        motion: Motion::Translation,
        ..affine
    };
    let (ea, sa) = grid_error(112, 96, s, t, 1.0, 0.0, &affine);
    let (et, _) = grid_error(112, 96, s, t, 1.0, 0.0, &translation);
    assert_eq!(sa.refined, 9, "{sa:?}");
    assert!(ea < 0.05, "affine: mean error {ea} px");
    assert!(et > 3.0 * ea, "translation {et} px vs affine {ea} px");
}

#[test]
fn gain_and_bias_do_not_move_the_point() {
    let s = [[1.0, 0.0], [0.0, 1.0]];
    let t = [1.37, -0.62];
    let on = RefineParams::default();
    let off = RefineParams {
        gain_bias: false,
        ..on
    };
    for motion in [Motion::Translation, Motion::Affine] {
        let (e_on, st) = grid_error(112, 96, s, t, 0.55, 70.0, &RefineParams { motion, ..on });
        let (e_off, _) = grid_error(112, 96, s, t, 0.55, 70.0, &RefineParams { motion, ..off });
        assert_eq!(st.refined, 9, "{motion:?} {st:?}");
        assert!(e_on < 0.05, "{motion:?} with gain and bias: {e_on} px");
        assert!(
            e_off > 3.0 * e_on,
            "{motion:?}: {e_off} px without vs {e_on} px with"
        );
    }
}

#[test]
fn cholesky_solves_a_symmetric_positive_definite_system() {
    let mut a = [[0.0f32; NP]; NP];
    for (i, row) in a.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = libm::sinf((i * 7 + j * 3) as f32) + if i == j { 3.0 } else { 0.0 };
        }
    }
    // h = a^T a, x = (1..6), b = h x.
    let mut h = [[0.0f32; NP]; NP];
    for i in 0..NP {
        for j in 0..NP {
            h[i][j] = (0..NP).map(|k| a[k][i] * a[k][j]).sum();
        }
    }
    let x: [f32; NP] = [1.0, -2.0, 3.0, 0.5, -0.25, 4.0];
    let mut b = [0.0f32; NP];
    for i in 0..NP {
        b[i] = (0..NP).map(|k| h[i][k] * x[k]).sum();
    }
    let mut l = h;
    assert!(cholesky(&mut l, NP));
    cholesky_solve(&l, NP, &mut b);
    for i in 0..NP {
        assert!((b[i] - x[i]).abs() < 1e-3, "{b:?}");
    }
    let mut singular = [[0.0f32; NP]; NP];
    singular[0][0] = 1.0;
    assert!(!cholesky(&mut singular, 2));
}

#[test]
fn flat_patch_outside_and_diverged_keep_the_network_position() {
    let (w, h) = (64, 48);
    let flat = vec![77u8; w * h];
    let tex = render(w, h, 0.0, 0.0);
    let p = RefineParams::default();
    let (ff, ft) = (Frame::new(&flat, w, h), Frame::new(&tex, w, h));
    assert_eq!(
        refine_point_once(&ff, &ft, [32.0, 24.0], [33.0, 24.0], &p),
        ([33.0, 24.0], Outcome::Flat, None)
    );
    // A textured A patch against a flat B window: nothing to normalise.
    assert_eq!(
        refine_point_once(&ft, &ff, [32.0, 24.0], [33.0, 24.0], &p),
        ([33.0, 24.0], Outcome::Diverged, None)
    );
    // Too close to a border of A, of B, and non-finite positions.
    assert_eq!(
        refine_point_once(&ft, &ft, [3.0, 24.0], [30.0, 24.0], &p).1,
        Outcome::Outside
    );
    assert_eq!(
        refine_point_once(&ft, &ft, [30.0, 24.0], [62.0, 24.0], &p).1,
        Outcome::Outside
    );
    assert_eq!(
        refine_point_once(&ft, &ft, [30.0, 24.0], [f32::NAN, 24.0], &p).1,
        Outcome::Outside
    );
    // The same texture, moved 3 px, guessed 1.5 px short: with max_shift 1 the result is
    // refused, with the default 4 px it is found.
    let moved = render(w, h, 3.0, 0.0);
    let fm = Frame::new(&moved, w, h);
    let tight = RefineParams {
        max_shift: 1.0,
        ..p
    };
    assert_eq!(
        refine_point_once(&ft, &fm, [30.0, 24.0], [31.5, 24.0], &tight),
        ([31.5, 24.0], Outcome::Diverged, None)
    );
    let (q, o, cov) = refine_point_once(&ft, &fm, [30.0, 24.0], [31.5, 24.0], &p);
    assert!(cov.is_some());
    assert_eq!(o, Outcome::Refined);
    assert!((q[0] - 33.0).abs() < 0.05, "{q:?}");
}

#[test]
fn bad_frames_and_parameters_are_errors() {
    let (w, h) = (64, 48);
    let tex = render(w, h, 0.0, 0.0);
    let fa = Frame::new(&tex, w, h);
    let short = Frame::new(&tex[..w * h - 1], w, h);
    let other = Frame::new(&tex[..32 * 48], 32, 48);
    let p = RefineParams::default();
    let mut ms = [m([30.0, 24.0], [31.0, 24.0])];
    assert!(matches!(
        refine_matches(&fa, &short, &mut ms, &p),
        Err(Error::FrameData { .. })
    ));
    assert!(matches!(
        refine_matches(&fa, &other, &mut ms, &p),
        Err(Error::FrameSize { .. })
    ));
    for bad in [
        RefineParams { radius: 0, ..p },
        RefineParams {
            radius: MAX_RADIUS + 1,
            ..p
        },
        RefineParams { eps: 0.0, ..p },
        RefineParams {
            max_shift: f32::NAN,
            ..p
        },
    ] {
        assert!(refine_matches(&fa, &fa, &mut ms, &bad).is_err());
    }
    assert_eq!(
        ms[0].b,
        [31.0, 24.0],
        "an error leaves the matches untouched"
    );
    // An empty list and a tiny frame are fine.
    assert_eq!(
        refine_matches(&fa, &fa, &mut [], &p).unwrap(),
        RefineStats::default()
    );
    let tiny = [0u8; 9];
    let ft = Frame::new(&tiny, 3, 3);
    let mut one = [m([1.5, 1.5], [1.5, 1.5])];
    assert_eq!(refine_matches(&ft, &ft, &mut one, &p).unwrap().outside, 1);
}

#[test]
fn a_budget_refines_the_most_confident_and_skips_the_rest() {
    let (w, h) = (96, 64);
    let (dx, dy) = (1.37, -0.62);
    let (da, db) = (render(w, h, 0.0, 0.0), render(w, h, dx, dy));
    let (fa, fb) = (Frame::new(&da, w, h), Frame::new(&db, w, h));
    // Twelve matches; confidences with ties (0.7 three times) and in no order.
    let conf = [0.3, 0.7, 0.9, 0.7, 0.1, 0.8, 0.7, 0.2, 0.95, 0.5, 0.6, 0.4];
    let ms: Vec<Match> = conf
        .iter()
        .enumerate()
        .map(|(k, &c)| {
            let (x, y) = (16.0 + 6.0 * k as f32, 20.0 + 2.0 * (k % 4) as f32);
            Match {
                confidence: c,
                ..m([x, y], [x + dx + 0.8, y + dy - 0.6])
            }
        })
        .collect();
    let mut all = ms.clone();
    let full = refine_matches(&fa, &fb, &mut all, &RefineParams::default()).unwrap();
    let budget = |max_matches| RefineParams {
        max_matches,
        ..RefineParams::default()
    };
    assert_eq!(full.skipped, 0);
    // A budget of 0 or of at least the count is no budget: the same bits.
    for k in [0, 12, 13, 1000] {
        let mut same = ms.clone();
        assert_eq!(
            refine_matches(&fa, &fb, &mut same, &budget(k)).unwrap(),
            full
        );
        assert_eq!(same, all, "max_matches {k}");
    }
    for k in [1u32, 3, 4, 5, 6, 11] {
        let mut some = ms.clone();
        let st = refine_matches(&fa, &fb, &mut some, &budget(k)).unwrap();
        assert_eq!(st.skipped, 12 - k as usize, "k {k}: {st:?}");
        // Which ones: by confidence, the ties in input order.
        let mut order: Vec<usize> = (0..12).collect();
        order.sort_by(|&i, &j| conf[j].total_cmp(&conf[i]).then(i.cmp(&j)));
        let taken = &order[..k as usize];
        for (i, (got, want)) in some.iter().zip(&all).enumerate() {
            if taken.contains(&i) {
                // Each match's refinement is its own: the same bits as without the budget.
                assert_eq!(got, want, "k {k}, match {i}");
            } else {
                assert_eq!(got.refine, Refinement::SKIPPED);
                assert_eq!(got.b, ms[i].b);
                let (ua, ue) = point_uncertainty(None, 1.0, 2.0, conf[i]);
                assert_eq!((got.aleatoric, got.epistemic), (ua, ue));
            }
        }
    }
    // The pipelines drop the skipped ones, the rest in order.
    let mut some = ms.clone();
    refine_matches(&fa, &fb, &mut some, &budget(5)).unwrap();
    let want: Vec<Match> = some
        .iter()
        .filter(|m| m.refine != Refinement::SKIPPED)
        .copied()
        .collect();
    let n = drop_skipped(&mut some);
    assert_eq!((n, &some[..n]), (5, &want[..]));
    assert_eq!(Refinement::SKIPPED.name(), "skipped");
    assert_eq!(Refinement::SKIPPED.outcome(), Some(Outcome::Skipped));
}
