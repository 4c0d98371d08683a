//! Sub-pixel refinement of the filtered matches: a classical stage after the network, not part
//! of the paper (which stops at the evidential head and the filter).
//!
//! The evidential head regresses B's point inside an 8 px cell from one 1/8-resolution feature
//! per image; on the val sequences only about one match in ten lands within 1 px of the truth
//! (README, accuracy section). This stage moves each B point to where the image patch around
//! it best agrees with the patch around the A point, by translation-only Lucas-Kanade (the
//! inverse compositional form: the template gradient and its 2x2 structure tensor are computed
//! once, from A): with `e(o) = B(p + o) - A(a + o)` over the window offsets `o`,
//! `p <- p - H^-1 sum g(o) e(o)`, `H = sum g g^T`, `g` the central-difference gradient of the A
//! patch, until the step is shorter than `eps`. Images are sampled bilinearly at continuous
//! positions, pixel centres at `i + 0.5` (the convention of [`Match`]).
//!
//! A point keeps its network position (and says why) when the A patch has no texture (the
//! smaller eigenvalue of `H`, per window pixel, below `min_eigen`), when a window leaves a
//! frame, or when the point would move farther than `max_shift` from where the network put it.
//! Confidence and uncertainties are the network's; only `b` moves.
//!
//! Cost per match: `(2r+3)^2` template samples, then per iteration `(2r+1)^2` bilinear samples
//! of B and two multiply-adds each; at r = 7 and a few iterations about 3,000 multiply-adds,
//! well under 1 % of a QVGA pair's network MACs for a few hundred matches. Everything lives on
//! the stack (at most 17 x 17 + 3 x 15 x 15 f32 = 3.9 KB at `MAX_RADIUS`).

use super::{Frame, Match};
use crate::error::Error;
use crate::math;

/// Largest supported window radius (window `2 r + 1` pixels square).
pub const MAX_RADIUS: usize = 7;
const MAX_T: usize = 2 * MAX_RADIUS + 3;
const MAX_W: usize = 2 * MAX_RADIUS + 1;

/// Parameters of [`refine_matches`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineParams {
    /// Window radius `r` (window `2 r + 1` pixels square), 1 to [`MAX_RADIUS`].
    pub radius: usize,
    /// Most Gauss-Newton steps per match.
    pub max_iters: u32,
    /// Stop when a step is shorter than this (pixels).
    pub eps: f32,
    /// A point that would move farther than this from the network's position keeps that
    /// position (pixels).
    pub max_shift: f32,
    /// Smallest eigenvalue of the structure tensor per window pixel (gray levels² / px²) below
    /// which the A patch counts as textureless.
    pub min_eigen: f32,
}

impl Default for RefineParams {
    /// 15 x 15 window, 20 steps, 0.01 px, 4 px (half a cell), eigenvalue 0.5. The radius was
    /// chosen on HPatches-format sequences made from train images (radius 3/4/5/7: AUC@5
    /// 39.6/43.6/42.2/45.0 at S = 240 with the int8 model, against 25.9 unrefined); the
    /// eigenvalue threshold made no difference between 0.1 and 2.
    fn default() -> Self {
        RefineParams {
            radius: 7,
            max_iters: 20,
            eps: 0.01,
            max_shift: 4.0,
            min_eigen: 0.5,
        }
    }
}

/// What happened to one match.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Outcome {
    /// `b` moved to the refined position.
    Refined,
    /// The A patch has no texture: `b` kept.
    Flat,
    /// A window left its frame: `b` kept.
    Outside,
    /// The refined position is more than `max_shift` away: `b` kept.
    Diverged,
}

/// Counts of the outcomes of one [`refine_matches`] call.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RefineStats {
    pub refined: usize,
    pub flat: usize,
    pub outside: usize,
    pub diverged: usize,
}

impl RefineStats {
    fn add(&mut self, o: Outcome) {
        match o {
            Outcome::Refined => self.refined += 1,
            Outcome::Flat => self.flat += 1,
            Outcome::Outside => self.outside += 1,
            Outcome::Diverged => self.diverged += 1,
        }
    }
}

/// Refines `b` of every match in place (A's points in `a`, B's in `b`, both frames of one
/// size). `BadDimensions` for a radius out of range or non-finite thresholds, frame errors as
/// the matchers give them.
pub fn refine_matches(
    a: &Frame<'_>,
    b: &Frame<'_>,
    matches: &mut [Match],
    params: &RefineParams,
) -> Result<RefineStats, Error> {
    check_params(params)?;
    a.check(a.width, a.height)?;
    b.check(a.width, a.height)?;
    let mut stats = RefineStats::default();
    for m in matches.iter_mut() {
        let (pos, outcome) = refine_point(a, b, m.a, m.b, params);
        m.b = pos;
        stats.add(outcome);
    }
    Ok(stats)
}

fn check_params(p: &RefineParams) -> Result<(), Error> {
    let ok = (1..=MAX_RADIUS).contains(&p.radius)
        && p.eps.is_finite()
        && p.eps > 0.0
        && p.max_shift.is_finite()
        && p.max_shift >= 0.0
        && p.min_eigen.is_finite()
        && p.min_eigen >= 0.0;
    if ok {
        Ok(())
    } else {
        Err(Error::Unsupported {
            what: "refine parameters (radius 1..=7, eps > 0, finite thresholds)",
        })
    }
}

/// Bilinear sample at index-space position `(u, v)`; the caller guarantees
/// `0 <= u <= width - 2`, `0 <= v <= height - 2`.
#[cfg(test)]
fn sample(f: &Frame<'_>, u: f32, v: f32) -> f32 {
    let (x0, y0) = (u as usize, v as usize);
    let (fx, fy) = (u - x0 as f32, v - y0 as f32);
    let r0 = y0 * f.stride + x0;
    let r1 = r0 + f.stride;
    let (p00, p01) = (f32::from(f.data[r0]), f32::from(f.data[r0 + 1]));
    let (p10, p11) = (f32::from(f.data[r1]), f32::from(f.data[r1 + 1]));
    let top = p00 + fx * (p01 - p00);
    let bot = p10 + fx * (p11 - p10);
    top + fy * (bot - top)
}

/// The `n x n` window of bilinear samples whose top-left sample sits at index-space position
/// `(u, v)` (sample `(i, j)` at `(u + i, v + j)`), into `out[j * n + i]`. A translation keeps
/// the fractional part, so the four weights are computed once for the window (`sample` is the
/// plain per-pixel form; the tests hold the two together). The caller guarantees
/// `0 <= u`, `u + n - 1 <= width - 2` and the same for `v`.
fn sample_window(f: &Frame<'_>, u: f32, v: f32, n: usize, out: &mut [f32]) {
    let (x0, y0) = (u as usize, v as usize);
    let (fx, fy) = (u - x0 as f32, v - y0 as f32);
    let (w00, w01) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy));
    let (w10, w11) = ((1.0 - fx) * fy, fx * fy);
    for j in 0..n {
        let r0 = &f.data[(y0 + j) * f.stride + x0..][..n + 1];
        let r1 = &f.data[(y0 + j + 1) * f.stride + x0..][..n + 1];
        let o = &mut out[j * n..(j + 1) * n];
        for i in 0..n {
            o[i] = w00 * f32::from(r0[i])
                + w01 * f32::from(r0[i + 1])
                + w10 * f32::from(r1[i])
                + w11 * f32::from(r1[i + 1]);
        }
    }
}

/// Whether a window of radius `r` around continuous point `p` can be sampled.
#[inline]
fn inside(f: &Frame<'_>, p: [f32; 2], r: usize) -> bool {
    if f.width < 2 || f.height < 2 {
        return false;
    }
    let (u, v, r) = (p[0] - 0.5, p[1] - 0.5, r as f32);
    u.is_finite()
        && v.is_finite()
        && u - r >= 0.0
        && v - r >= 0.0
        && u + r <= (f.width - 2) as f32
        && v + r <= (f.height - 2) as f32
}

/// One match: the refined (or kept) B position and why. The frames must have passed
/// `Frame::check` (as [`refine_matches`] does).
fn refine_point(
    a: &Frame<'_>,
    b: &Frame<'_>,
    pa: [f32; 2],
    pb: [f32; 2],
    params: &RefineParams,
) -> ([f32; 2], Outcome) {
    let r = params.radius.clamp(1, MAX_RADIUS);
    let (nt, nw) = (2 * r + 3, 2 * r + 1);
    if a.width < nt + 1 || a.height < nt + 1 || !inside(a, pa, r + 1) || !inside(b, pb, r) {
        return (pb, Outcome::Outside);
    }
    // Template (with a one-pixel rim for the gradient) and its gradient.
    let mut t = [0.0f32; MAX_T * MAX_T];
    let rt = (r + 1) as f32;
    sample_window(a, pa[0] - 0.5 - rt, pa[1] - 0.5 - rt, nt, &mut t);
    let mut gx = [0.0f32; MAX_W * MAX_W];
    let mut gy = [0.0f32; MAX_W * MAX_W];
    let (mut hxx, mut hxy, mut hyy) = (0.0f32, 0.0f32, 0.0f32);
    for j in 0..nw {
        for i in 0..nw {
            let c = (j + 1) * nt + (i + 1);
            let x = 0.5 * (t[c + 1] - t[c - 1]);
            let y = 0.5 * (t[c + nt] - t[c - nt]);
            gx[j * nw + i] = x;
            gy[j * nw + i] = y;
            hxx += x * x;
            hxy += x * y;
            hyy += y * y;
        }
    }
    let n = (nw * nw) as f32;
    let half_tr = 0.5 * (hxx + hyy);
    let disc = math::sqrt(0.25 * (hxx - hyy) * (hxx - hyy) + hxy * hxy);
    let det = hxx * hyy - hxy * hxy;
    if (half_tr - disc) / n < params.min_eigen || det <= 0.0 {
        return (pb, Outcome::Flat);
    }
    let (ixx, ixy, iyy) = (hyy / det, -hxy / det, hxx / det);
    let mut win = [0.0f32; MAX_W * MAX_W];
    let mut p = pb;
    for _ in 0..params.max_iters {
        if !inside(b, p, r) {
            return (pb, Outcome::Outside);
        }
        sample_window(
            b,
            p[0] - 0.5 - r as f32,
            p[1] - 0.5 - r as f32,
            nw,
            &mut win,
        );
        let (mut bx, mut by) = (0.0f32, 0.0f32);
        for j in 0..nw {
            for i in 0..nw {
                let e = win[j * nw + i] - t[(j + 1) * nt + (i + 1)];
                bx += gx[j * nw + i] * e;
                by += gy[j * nw + i] * e;
            }
        }
        let dx = ixx * bx + ixy * by;
        let dy = ixy * bx + iyy * by;
        p = [p[0] - dx, p[1] - dy];
        if dx * dx + dy * dy < params.eps * params.eps {
            break;
        }
    }
    let (sx, sy) = (p[0] - pb[0], p[1] - pb[1]);
    let far = (sx * sx + sy * sy)
        .partial_cmp(&(params.max_shift * params.max_shift))
        .is_none_or(|o| o == core::cmp::Ordering::Greater);
    if far || !inside(b, p, r) {
        return (pb, Outcome::Diverged);
    }
    (p, Outcome::Refined)
}

#[cfg(test)]
mod tests {
    use super::*;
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
        let mut v = Vec::with_capacity(w * h);
        for j in 0..h {
            for i in 0..w {
                let val = texture(i as f32 + 0.5 - dx, j as f32 + 0.5 - dy);
                v.push(libm::roundf(val) as u8);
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
        }
    }

    #[test]
    fn window_sampling_equals_the_plain_bilinear_sample() {
        let (w, h, stride) = (41, 29, 50);
        let mut data = vec![0u8; stride * h];
        for (k, v) in data.iter_mut().enumerate() {
            *v = ((k * 2_654_435_761) >> 13) as u8;
        }
        let f = Frame {
            data: &data,
            width: w,
            height: h,
            stride,
        };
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
            assert_eq!((q.confidence, q.aleatoric, q.epistemic), (0.5, 1.0, 2.0));
        }
    }

    #[test]
    fn every_radius_and_a_strided_frame() {
        let (w, h, stride) = (80, 60, 97);
        let src = render(w, h, 0.0, 0.0);
        let moved = render(w, h, -0.8, 0.45);
        let mut strided = vec![0u8; stride * h];
        for j in 0..h {
            strided[j * stride..j * stride + w].copy_from_slice(&moved[j * w..(j + 1) * w]);
        }
        let fa = Frame::new(&src, w, h);
        let fb = Frame {
            data: &strided,
            width: w,
            height: h,
            stride,
        };
        for radius in 1..=MAX_RADIUS {
            let p = RefineParams {
                radius,
                ..RefineParams::default()
            };
            let (q, o) = refine_point(&fa, &fb, [40.0, 30.0], [40.0, 31.0], &p);
            assert_eq!(o, Outcome::Refined, "radius {radius}");
            let tol = if radius == 1 { 0.3 } else { 0.08 };
            assert!(
                (q[0] - 39.2).abs() < tol && (q[1] - 30.45).abs() < tol,
                "radius {radius}: {q:?}"
            );
        }
    }

    #[test]
    fn flat_patch_outside_and_diverged_keep_the_network_position() {
        let (w, h) = (64, 48);
        let flat = vec![77u8; w * h];
        let tex = render(w, h, 0.0, 0.0);
        let p = RefineParams::default();
        let (ff, ft) = (Frame::new(&flat, w, h), Frame::new(&tex, w, h));
        assert_eq!(
            refine_point(&ff, &ft, [32.0, 24.0], [33.0, 24.0], &p),
            ([33.0, 24.0], Outcome::Flat)
        );
        // Too close to a border of A, of B, and non-finite positions.
        assert_eq!(
            refine_point(&ft, &ft, [3.0, 24.0], [30.0, 24.0], &p).1,
            Outcome::Outside
        );
        assert_eq!(
            refine_point(&ft, &ft, [30.0, 24.0], [62.0, 24.0], &p).1,
            Outcome::Outside
        );
        assert_eq!(
            refine_point(&ft, &ft, [30.0, 24.0], [f32::NAN, 24.0], &p).1,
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
            refine_point(&ft, &fm, [30.0, 24.0], [31.5, 24.0], &tight),
            ([31.5, 24.0], Outcome::Diverged)
        );
        let (q, o) = refine_point(&ft, &fm, [30.0, 24.0], [31.5, 24.0], &p);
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
}
