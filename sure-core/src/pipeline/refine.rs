//! Sub-pixel refinement of the filtered matches: a classical stage after the network, not part
//! of the paper (which stops at the evidential head and the filter).
//!
//! The evidential head regresses B's point inside an 8 px cell from one 1/8-resolution feature
//! per image; on the val sequences only about one match in eight lands within 1 px of the truth
//! (README, accuracy section). This stage moves each B point to where the image patch around
//! it best agrees with the patch around the A point, by inverse-compositional Lucas-Kanade
//! (Baker & Matthews): the template is the A patch, its gradient, steepest-descent images and
//! Gauss-Newton matrix are computed once, and each iteration warps the B window by the current
//! estimate `W(o) = p + M o` (window offsets `o`), takes the error `e(o) = B(W(o)) - A(a + o)`,
//! solves `H d = sum J(o)^T e(o)` and composes `W <- W o W(d)^-1`, until the step moves the
//! point less than `eps`. Two motion models:
//!
//! * [`Motion::Affine`] (the default): `M` is a full 2x2 matrix, six parameters. The pairs a
//!   drone sees differ by rotation, scale and perspective; a translation-only window is biased
//!   by them.
//! * [`Motion::Translation`]: `M` stays the identity, two parameters; each window is sampled
//!   with one set of bilinear weights (cheaper).
//!
//! With `gain_bias` (the default) the B window is brought to the template's mean and standard
//! deviation before the error is taken, so a change of exposure or contrast between the frames
//! does not pull the point (HPatches-style illumination changes; on HPatches-format sequences
//! made from train images it lifts AUC@5 at S = 240 from 53.4 to 86.3 with the affine model,
//! `docs/MODEL.md`). Images are sampled bilinearly at continuous positions, pixel centres at
//! `i + 0.5` (the convention of [`Match`]); the affine model's warped B window on a 1/256 px
//! grid in fixed point (`WarpGrid`, `sample_fixed`: integer weights, the same bits on every
//! target), the template and the translation model's window in f32.
//!
//! A point keeps its network position (and says why) when the A patch has no texture (the
//! smaller eigenvalue of the translation block of `H`, per window pixel, below `min_eigen`),
//! when a window leaves a frame (for the affine model: the square window around the point; the
//! warped window's samples beyond the border take the nearest border pixel), when the B window is flat, or when the estimate is implausible:
//! the point would move farther than `max_shift` from where the network put it, or `M` scales
//! area by more than 4x either way. Only `b` moves; the confidence stays the network's, and
//! u_a / u_e become those of the point that goes out ([`point_uncertainty`]).
//!
//! Cost per match: `(2r+3)^2` template samples, the Gauss-Newton matrix and a 6x6 Cholesky
//! factorisation, then per iteration `(2r+1)^2` bilinear samples of B and one fused pass that
//! gathers the gradient and the window's mean and variance (about 20 flops per pixel; the
//! plain sample-normalise-accumulate form stays beside it for the tests). On the demo pair
//! (470 matches) the affine model runs about 9 iterations per match, the translation model 7;
//! `sure bench` on the host measured 13.4 ms against 2.6 ms (median of 15, one run each).
//! Everything lives on the stack (at most 17 x 17 + 4 x 15 x 15 f32 plus a 6x6 matrix, 4.9 KB
//! at `MAX_RADIUS`).

use super::{Frame, Match};
use crate::error::Error;
use crate::math;

/// Largest supported window radius (window `2 r + 1` pixels square).
pub const MAX_RADIUS: usize = 7;
const MAX_T: usize = 2 * MAX_RADIUS + 3;
const MAX_W: usize = 2 * MAX_RADIUS + 1;
/// Parameters of the affine model.
const NP: usize = 6;
/// Smallest window radius of the affine model (25 pixels for 6 parameters).
pub const MIN_AFFINE_RADIUS: usize = 2;

/// How the B window may deform against the A window.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Motion {
    /// Shift only (2 parameters).
    Translation,
    /// Shift and a 2x2 matrix: rotation, scale, shear (6 parameters).
    Affine,
}

/// Parameters of [`refine_matches`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineParams {
    /// Motion model of the window.
    pub motion: Motion,
    /// Bring the B window to the template's mean and standard deviation at every iteration
    /// (needs a window of more than 3x3 pixels to be useful).
    pub gain_bias: bool,
    /// Window radius `r` (window `2 r + 1` pixels square), 1 (translation) or
    /// [`MIN_AFFINE_RADIUS`] (affine) to [`MAX_RADIUS`].
    pub radius: usize,
    /// Most Gauss-Newton steps per match.
    pub max_iters: u32,
    /// Stop when a step moves the point less than this (pixels).
    pub eps: f32,
    /// A point that would move farther than this from the network's position keeps that
    /// position (pixels).
    pub max_shift: f32,
    /// Smallest eigenvalue of the structure tensor per window pixel (gray levels² / px²) below
    /// which the A patch counts as textureless.
    pub min_eigen: f32,
}

impl RefineParams {
    /// Affine with gain and bias, 15 x 15 window, 20 steps, 0.01 px, 4 px (half a cell),
    /// eigenvalue 0.5. Chosen on HPatches-format sequences made from train images at S = 240
    /// with the int8 model (`tools/refine_ablation.py`, `docs/MODEL.md`): AUC@5 31.6 unrefined,
    /// 46.0 translation, 60.9 translation with gain and bias, 53.4 affine, 86.3 affine with gain
    /// and bias (radius 5: 84.3, radius 3: 77.2). The eigenvalue threshold made no difference
    /// between 0.1 and 2.
    pub const DEFAULT: RefineParams = RefineParams {
        motion: Motion::Affine,
        gain_bias: true,
        radius: 7,
        max_iters: 20,
        eps: 0.01,
        max_shift: 4.0,
        min_eigen: 0.5,
    };
}

impl Default for RefineParams {
    /// [`RefineParams::DEFAULT`].
    fn default() -> Self {
        Self::DEFAULT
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
    /// A window around the network's points leaves its frame: `b` kept.
    Outside,
    /// The estimate is implausible (more than `max_shift` away, walked out of the frame, a
    /// degenerate or extreme warp, a flat B window): `b` kept.
    Diverged,
}

/// What the refinement did to one match, as [`Match::refine`] stores it: a plain `u32` code
/// (match records also live in arenas viewed from bytes, so every bit pattern must be a valid
/// value; an unknown code reads as [`Refinement::outcome`] `None`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Hash, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(transparent)]
pub struct Refinement(pub u32);

impl Refinement {
    /// The refinement did not run: the network's point and uncertainties.
    pub const NOT_RUN: Refinement = Refinement(0);
    /// [`Outcome::Refined`].
    pub const REFINED: Refinement = Refinement(1);
    /// [`Outcome::Flat`].
    pub const FLAT: Refinement = Refinement(2);
    /// [`Outcome::Outside`].
    pub const OUTSIDE: Refinement = Refinement(3);
    /// [`Outcome::Diverged`].
    pub const DIVERGED: Refinement = Refinement(4);

    /// The outcome, `None` for [`Refinement::NOT_RUN`] and unknown codes.
    pub fn outcome(self) -> Option<Outcome> {
        match self {
            Refinement::REFINED => Some(Outcome::Refined),
            Refinement::FLAT => Some(Outcome::Flat),
            Refinement::OUTSIDE => Some(Outcome::Outside),
            Refinement::DIVERGED => Some(Outcome::Diverged),
            _ => None,
        }
    }

    /// A short name: `none`, `refined`, `flat`, `border`, `diverged` (`unknown` otherwise).
    pub fn name(self) -> &'static str {
        match self {
            Refinement::NOT_RUN => "none",
            Refinement::REFINED => "refined",
            Refinement::FLAT => "flat",
            Refinement::OUTSIDE => "border",
            Refinement::DIVERGED => "diverged",
            _ => "unknown",
        }
    }
}

impl From<Outcome> for Refinement {
    fn from(o: Outcome) -> Self {
        match o {
            Outcome::Refined => Refinement::REFINED,
            Outcome::Flat => Refinement::FLAT,
            Outcome::Outside => Refinement::OUTSIDE,
            Outcome::Diverged => Refinement::DIVERGED,
        }
    }
}

/// Counts of the outcomes of one [`refine_matches`] call.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RefineStats {
    pub refined: usize,
    pub flat: usize,
    pub outside: usize,
    pub diverged: usize,
    /// Gauss-Newton steps taken, over all matches (each step warps and samples one window).
    pub steps: usize,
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
/// size), records each match's [`Outcome`] in [`Match::refine`], and gives every match the
/// uncertainty of the point it now has ([`point_uncertainty`]: the refinement's covariance
/// for a refined point, the network's for one it left, the epistemic part divided by the
/// coarse confidence). `Unsupported` for a radius out of
/// range, non-finite thresholds or a side over [`MAX_REFINE_SIDE`], frame errors as the
/// matchers give them.
pub fn refine_matches(
    a: &Frame<'_>,
    b: &Frame<'_>,
    matches: &mut [Match],
    params: &RefineParams,
) -> Result<RefineStats, Error> {
    check_params(params)?;
    a.check(a.width, a.height)?;
    b.check(a.width, a.height)?;
    if a.width > MAX_REFINE_SIDE || a.height > MAX_REFINE_SIDE {
        return Err(Error::Unsupported {
            what: "refinement of frames with a side over 32768 pixels",
        });
    }
    let mut stats = RefineStats::default();
    // The windows, zeroed once for all matches (every value a match reads it writes first).
    let mut scratch = Scratch::new();
    for m in matches.iter_mut() {
        let (pos, outcome, cov) =
            refine_point(a, b, m.a, m.b, params, &mut scratch, &mut stats.steps);
        let (ua, ue) = point_uncertainty(cov, m.aleatoric, m.epistemic, m.confidence);
        m.aleatoric = ua;
        m.epistemic = ue;
        m.b = pos;
        m.refine = outcome.into();
        stats.add(outcome);
    }
    Ok(stats)
}

/// The uncertainties of a match after the refinement, in cells² (the unit of [`Match`]).
///
/// `cov = [c_xx, c_xy, c_yy]` is the refinement's covariance of a refined point (pixels²;
/// `None` for a match that kept the network's point), `u_a`, `u_e` the network's own, and
/// `confidence` the coarse match probability `P` (dual softmax).
///
/// * aleatoric: for a refined point, the refinement's covariance averaged over the axes,
///   `(c_xx + c_yy) / 2 / 64`: the noise of the B point as the two image windows measure it
///   (Gauss-Newton: residual variance times the inverse Hessian); otherwise the network's u_a;
/// * epistemic: that point's variance (the refinement's for a refined point, the network's
///   u_e otherwise) divided by `P`, the evidence that the coarse match is the right cell at
///   all: a match the matcher gives even odds counts as half an observation (`u_e = u / P`,
///   as Deep Evidential Regression's `u_e = u_a / η` with the evidence `η = P`). A refined
///   point that sits on the wrong cell is as precise as a right one; only `P` tells them
///   apart. Measured on the val split (docs/MODEL.md, "Uncertainty of the output point"): `P`
///   separates the wrong coarse matches (AUROC 0.76), the head's own `η` does not (0.53).
pub fn point_uncertainty(cov: Option<[f32; 3]>, u_a: f32, u_e: f32, confidence: f32) -> (f32, f32) {
    let p = if confidence.is_finite() {
        confidence.clamp(1e-6, 1.0)
    } else {
        1e-6
    };
    match cov {
        Some(c) => {
            let ua = 0.5 * (c[0] + c[2]) / 64.0;
            (ua, ua / p)
        }
        None => (u_a, u_e / p),
    }
}

pub(crate) fn check_params(p: &RefineParams) -> Result<(), Error> {
    let min_radius = match p.motion {
        Motion::Translation => 1,
        Motion::Affine => MIN_AFFINE_RADIUS,
    };
    let ok = (min_radius..=MAX_RADIUS).contains(&p.radius)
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
            what: "refine parameters (radius 1..=7, 2..=7 for affine, eps > 0, finite thresholds)",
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

/// Fractional bits of the warped window's sample positions (16.16 fixed point).
const POS_BITS: u32 = 16;
/// Bits of the bilinear weights: the position's top fractional bits, so the affine window is
/// sampled on a 1/256 px grid (its intensities exact in `f32`).
const WEIGHT_BITS: u32 = 8;
/// Added to a position so that dropping its low `POS_BITS - WEIGHT_BITS` bits rounds it.
const POS_ROUND: i64 = 1 << (POS_BITS - WEIGHT_BITS - 1);
/// Largest frame side the fixed-point positions hold (`(side - 2) << POS_BITS` in an `i32`).
pub const MAX_REFINE_SIDE: usize = 1 << 15;

/// `u` in 16.16 fixed point (truncated; saturating, NaN to 0, as `as` does).
#[inline]
fn to_fixed(u: f32) -> i64 {
    i64::from((u * (1 << POS_BITS) as f32) as i32)
}

/// Bilinear sample at the fixed-point index-space position `(wu, wv)` (16.16, already
/// rounded by [`POS_ROUND`]), with 8-bit weights in integers: the plain form of the warped
/// window's samples. The caller guarantees `0 <= wu <= (width - 2) << 16` and the same for
/// `wv`.
#[inline]
fn sample_fixed(f: &Frame<'_>, wu: i32, wv: i32) -> f32 {
    let (x0, y0) = ((wu >> POS_BITS) as usize, (wv >> POS_BITS) as usize);
    let mask = (1 << WEIGHT_BITS) - 1;
    let shift = POS_BITS - WEIGHT_BITS;
    let (ax, ay) = ((wu >> shift) & mask, (wv >> shift) & mask);
    let r0 = y0 * f.stride + x0;
    // One bounds check for the four taps: `q` spans both rows.
    let q = &f.data[r0..r0 + f.stride + 2];
    let px = |k: usize| i32::from(q[k]);
    let top = (px(0) << WEIGHT_BITS) + ax * (px(1) - px(0));
    let bot = (px(f.stride) << WEIGHT_BITS) + ax * (px(f.stride + 1) - px(f.stride));
    // At most 255 * 2^16: exact in f32, and the scale is a power of two.
    ((top << WEIGHT_BITS) + ay * (bot - top)) as f32 * (1.0 / (1u32 << (2 * WEIGHT_BITS)) as f32)
}

/// The warp's sample positions, in 16.16 fixed point: the window's first sample (the warp of
/// offset `(-c0, -c0)`, in `f32`, then fixed and rounded by [`POS_ROUND`]) and the steps
/// along a row (`M00`, `M10`) and down a column (`M01`, `M11`), with the clamp range.
/// Sample `(i, j)` sits at `origin + i col_step + j row_step`, clamped to `[0, max]`: the
/// definition that [`sample_warped`] and the reference forms share. The positions are linear
/// in `i` and `j`, so their extremes lie at the window's four corners.
struct WarpGrid {
    origin: (i64, i64),
    /// Along a row (`i`).
    di: (i64, i64),
    /// Down a column (`j`).
    dj: (i64, i64),
    max: (i64, i64),
}

impl WarpGrid {
    fn new(f: &Frame<'_>, p: [f32; 2], m: [[f32; 2]; 2], n: usize) -> Self {
        let c0 = (n / 2) as f32;
        let (u, v) = warped_row0(p, m, c0, -c0);
        WarpGrid {
            origin: (to_fixed(u) + POS_ROUND, to_fixed(v) + POS_ROUND),
            di: (to_fixed(m[0][0]), to_fixed(m[1][0])),
            dj: (to_fixed(m[0][1]), to_fixed(m[1][1])),
            max: (
                ((f.width - 2) as i64) << POS_BITS,
                ((f.height - 2) as i64) << POS_BITS,
            ),
        }
    }

    /// The unclamped position of sample `(i, j)`.
    #[inline]
    fn at(&self, i: usize, j: usize) -> (i64, i64) {
        let (i, j) = (i as i64, j as i64);
        (
            self.origin.0 + i * self.di.0 + j * self.dj.0,
            self.origin.1 + i * self.di.1 + j * self.dj.1,
        )
    }

    /// The clamped position of sample `(i, j)`.
    #[inline]
    fn clamped(&self, i: usize, j: usize) -> (i32, i32) {
        let (u, v) = self.at(i, j);
        (u.clamp(0, self.max.0) as i32, v.clamp(0, self.max.1) as i32)
    }
}

/// The `n x n` window warped by `p + M o` (offsets `o` from the window centre), bilinear,
/// into `out[j * n + i]`; a sample beyond the frame takes the nearest border position. The
/// positions are [`WarpGrid`]'s, the samples [`sample_fixed`]'s (the tests hold them
/// together, bit for bit).
///
/// The positions are linear in `i` and `j`, so their extremes lie at the four corners: when
/// the corners are inside the frame no sample is clamped, and the rows step in `i32` without
/// the clamps.
/// Integer positions and weights cost the M7 about 25 instructions per sample where the `f32`
/// form cost 40 (it converts four taps and two coordinates between the register files).
fn sample_warped(f: &Frame<'_>, p: [f32; 2], m: [[f32; 2]; 2], n: usize, out: &mut [f32]) {
    let g = WarpGrid::new(f, p, m, n);
    let last = n.saturating_sub(1);
    let inside = [0, last].iter().all(|&j| {
        [0, last].iter().all(|&i| {
            let (u, v) = g.at(i, j);
            (0..=g.max.0).contains(&u) && (0..=g.max.1).contains(&v)
        })
    });
    if inside {
        // Every position is in [0, max] and max < 2^31 (MAX_REFINE_SIDE): i32 steps hold it
        // (the step after a row's last sample may wrap; it is not used).
        let (du, dv) = (g.di.0 as i32, g.di.1 as i32);
        for (j, row) in out[..n * n].chunks_exact_mut(n).enumerate() {
            let (u, v) = g.at(0, j);
            warped_row_inside(f, u as i32, v as i32, du, dv, row);
        }
    } else {
        for (j, row) in out[..n * n].chunks_exact_mut(n).enumerate() {
            for (i, o) in row.iter_mut().enumerate() {
                let (u, v) = g.clamped(i, j);
                *o = sample_fixed(f, u, v);
            }
        }
    }
}

/// One row of [`sample_warped`] whose every position is inside the frame: `sample_fixed` at
/// `(u + i du, v + i dv)` for each `i`, with the four taps read without bounds checks (they
/// cost the M7 a third of the sample).
#[allow(unsafe_code)]
#[inline(never)]
fn warped_row_inside(f: &Frame<'_>, mut u: i32, mut v: i32, du: i32, dv: i32, row: &mut [f32]) {
    let st = f.stride;
    let mask = (1 << WEIGHT_BITS) - 1;
    let shift = POS_BITS - WEIGHT_BITS;
    let base = f.data.as_ptr();
    // The frame was checked (`Frame::check`: `data.len() >= (height - 1) stride + width`).
    assert!(f.height >= 2 && f.data.len() >= (f.height - 1) * st + f.width);
    for o in row.iter_mut() {
        let (x0, y0) = ((u >> POS_BITS) as usize, (v >> POS_BITS) as usize);
        debug_assert!(x0 + 1 < f.width && y0 + 1 < f.height);
        let (ax, ay) = ((u >> shift) & mask, (v >> shift) & mask);
        // SAFETY: the caller guarantees 0 <= u <= (width - 2) << 16 and the same for v, so
        // x0 <= width - 2, y0 <= height - 2 and the last tap, (y0 + 1) stride + x0 + 1 <=
        // (height - 1) stride + width - 1, is inside `data` (asserted above).
        let (p00, p01, p10, p11) = unsafe {
            let q = base.add(y0 * st + x0);
            (
                i32::from(*q),
                i32::from(*q.add(1)),
                i32::from(*q.add(st)),
                i32::from(*q.add(st + 1)),
            )
        };
        let top = (p00 << WEIGHT_BITS) + ax * (p01 - p00);
        let bot = (p10 << WEIGHT_BITS) + ax * (p11 - p10);
        *o = ((top << WEIGHT_BITS) + ay * (bot - top)) as f32
            * (1.0 / (1u32 << (2 * WEIGHT_BITS)) as f32);
        u = u.wrapping_add(du);
        v = v.wrapping_add(dv);
    }
}

/// Position of the first sample of the window row at offset `y` (`c0` the centre index).
#[inline]
fn warped_row0(p: [f32; 2], m: [[f32; 2]; 2], c0: f32, y: f32) -> (f32, f32) {
    (
        p[0] - 0.5 - m[0][0] * c0 + m[0][1] * y,
        p[1] - 0.5 - m[1][0] * c0 + m[1][1] * y,
    )
}

/// Whether `p` lies farther than `max_shift` from `pb` (or is not a number).
#[inline]
fn far(p: [f32; 2], pb: [f32; 2], max_shift: f32) -> bool {
    let (sx, sy) = (p[0] - pb[0], p[1] - pb[1]);
    (sx * sx + sy * sy)
        .partial_cmp(&(max_shift * max_shift))
        .is_none_or(|o| o == core::cmp::Ordering::Greater)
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

/// Cholesky factorisation of the leading `n x n` block of the symmetric `h` in place (lower
/// triangle, `L L^T`). `false` when it is not positive definite.
fn cholesky(h: &mut [[f32; NP]; NP], n: usize) -> bool {
    for j in 0..n {
        let d = h[j][j] - h[j][..j].iter().map(|v| v * v).sum::<f32>();
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = math::sqrt(d);
        h[j][j] = d;
        for i in j + 1..n {
            let s = h[i][j]
                - h[i][..j]
                    .iter()
                    .zip(&h[j][..j])
                    .map(|(x, y)| x * y)
                    .sum::<f32>();
            h[i][j] = s / d;
        }
    }
    true
}

/// Solves `L L^T x = b` for the factor from [`cholesky`], in place in `b`.
fn cholesky_solve(l: &[[f32; NP]; NP], n: usize, b: &mut [f32; NP]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * b[k];
        }
        b[i] = s / l[i][i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k][i] * b[k];
        }
        b[i] = s / l[i][i];
    }
}

/// The Jacobian row of window pixel `(x, y)` (offsets from the centre) with template gradient
/// `(gx, gy)`: `[gx, gy]` for a translation, `[gx x, gx y, gy x, gy y, gx, gy]` for an affine
/// warp `(1 + d0) x + d1 y + d4, d2 x + (1 + d3) y + d5`. The plain form the reference
/// twins of the moment sums are written in (the fast paths fold it into moments).
#[cfg(test)]
#[inline]
fn jacobian(n: usize, x: f32, y: f32, gx: f32, gy: f32) -> [f32; NP] {
    if n == 2 {
        [gx, gy, 0.0, 0.0, 0.0, 0.0]
    } else {
        [gx * x, gx * y, gy * x, gy * y, gx, gy]
    }
}

/// `h += jr jr^T` on the lower triangle.
#[cfg(test)]
fn add_outer(h: &mut [[f32; NP]; NP], jr: &[f32; NP]) {
    for p in 0..NP {
        for q in 0..=p {
            h[p][q] += jr[p] * jr[q];
        }
    }
}

/// The template `tw`, its central-difference gradient `gx`, `gy` (`nw x nw`, from the sampled
/// window `t` of `nt = nw + 2` with its one-pixel rim) and the Gauss-Newton matrix
/// `sum J^T J` of the motion with `np` parameters (lower triangle). The matrix's entries are
/// moments of `gx^2`, `gx gy`, `gy^2` in the window offsets (module [`jacobian`]: each
/// affine entry is `sum g g' x^a y^b`, `a + b <= 2`), so each row keeps nine sums
/// (`sum g g' {1, x, x^2}`) in registers and folds them into the 18 moments with its `y`:
/// about 15 operations per pixel where `J J^T` took 21 multiply-adds on 21 entries in memory.
/// [`hessian_reference`] is the plain form; the tests hold them together.
fn template_gradient(
    t: &[f32],
    nt: usize,
    nw: usize,
    np: usize,
    tw: &mut [f32],
    gx: &mut [f32],
    gy: &mut [f32],
) -> [[f32; NP]; NP] {
    let c0 = (nw / 2) as f32;
    // Moments m[g][b][a] = sum g x^a y^b for g in (gx^2, gx gy, gy^2), a + b <= 2.
    let mut m = [[[0.0f32; 3]; 3]; 3];
    for j in 0..nw {
        let y = j as f32 - c0;
        let (row_t, row_x, row_y) = (
            &mut tw[j * nw..(j + 1) * nw],
            &mut gx[j * nw..(j + 1) * nw],
            &mut gy[j * nw..(j + 1) * nw],
        );
        let mid = &t[(j + 1) * nt..(j + 2) * nt];
        let (up, down) = (&t[j * nt..(j + 1) * nt], &t[(j + 2) * nt..(j + 3) * nt]);
        // Row sums of A = gx^2, B = gx gy, C = gy^2 times 1, x, x^2.
        let mut rs = [[0.0f32; 3]; 3];
        let mut x = -c0;
        for i in 0..nw {
            let (vx, vy) = (0.5 * (mid[i + 2] - mid[i]), 0.5 * (down[i + 1] - up[i + 1]));
            row_t[i] = mid[i + 1];
            row_x[i] = vx;
            row_y[i] = vy;
            let g = [vx * vx, vx * vy, vy * vy];
            for (r, &gv) in rs.iter_mut().zip(&g) {
                let gxv = gv * x;
                r[0] += gv;
                r[1] += gxv;
                r[2] += gxv * x;
            }
            x += 1.0;
        }
        for (mg, r) in m.iter_mut().zip(&rs) {
            mg[0][0] += r[0];
            mg[0][1] += r[1];
            mg[0][2] += r[2];
            mg[1][0] += y * r[0];
            mg[1][1] += y * r[1];
            mg[2][0] += y * y * r[0];
        }
    }
    let [a, b, c] = m;
    let mut h = [[0.0f32; NP]; NP];
    if np == 2 {
        h[0][0] = a[0][0];
        h[1][0] = b[0][0];
        h[1][1] = c[0][0];
    } else {
        // jr = [gx x, gx y, gy x, gy y, gx, gy]: entry (p, q) is the moment of the two factors'
        // gradient product and offsets ([b][a] = y^b x^a).
        h[0][0] = a[0][2];
        h[1][0] = a[1][1];
        h[1][1] = a[2][0];
        h[2][0] = b[0][2];
        h[2][1] = b[1][1];
        h[2][2] = c[0][2];
        h[3][0] = b[1][1];
        h[3][1] = b[2][0];
        h[3][2] = c[1][1];
        h[3][3] = c[2][0];
        h[4][0] = a[0][1];
        h[4][1] = a[1][0];
        h[4][2] = b[0][1];
        h[4][3] = b[1][0];
        h[4][4] = a[0][0];
        h[5][0] = b[0][1];
        h[5][1] = b[1][0];
        h[5][2] = c[0][1];
        h[5][3] = c[1][0];
        h[5][4] = b[0][0];
        h[5][5] = c[0][0];
    }
    h
}

/// The plain form of [`template_gradient`]'s matrix: `sum J J^T` pixel by pixel.
#[cfg(test)]
fn hessian_reference(gx: &[f32], gy: &[f32], nw: usize, np: usize) -> [[f32; NP]; NP] {
    let c0 = (nw / 2) as f32;
    let mut h = [[0.0f32; NP]; NP];
    for j in 0..nw {
        for i in 0..nw {
            let k = j * nw + i;
            add_outer(
                &mut h,
                &jacobian(np, i as f32 - c0, j as f32 - c0, gx[k], gy[k]),
            );
        }
    }
    h
}

/// Mean and standard deviation of `v`.
fn mean_std(v: &[f32]) -> (f32, f32) {
    let n = v.len() as f32;
    let mean = v.iter().sum::<f32>() / n;
    let var = v.iter().map(|&x| (x - mean) * (x - mean)).sum::<f32>() / n;
    (mean, math::sqrt(var))
}

/// The A side of one match, fixed over the iterations: template values and gradient on the
/// `nw x nw` window, and the sums the fused gradient needs.
struct Template<'t> {
    /// Read by the residual and the reference form (the fused gradient uses `sum_jt`).
    tw: &'t [f32],
    gx: &'t [f32],
    gy: &'t [f32],
    nw: usize,
    np: usize,
    t_mean: f32,
    t_std: f32,
    /// `sum J(o)`.
    sum_j: [f32; NP],
    /// `sum J(o) (T(o) - mean T)`.
    sum_jt: [f32; NP],
}

impl<'t> Template<'t> {
    fn new(
        tw: &'t [f32],
        gx: &'t [f32],
        gy: &'t [f32],
        nw: usize,
        np: usize,
        t_mean: f32,
        t_std: f32,
    ) -> Self {
        let c0 = (nw / 2) as f32;
        // Per row (y fixed), the sums of gx, gx x, gy, gy x, and the same times T - mean T;
        // the affine entries [gx x, gx y, gy x, gy y, gx, gy] follow with the row's y
        // ([`Template::sums_reference`] is the plain form).
        let (mut sj, mut st) = ([0.0f32; NP], [0.0f32; NP]);
        for j in 0..nw {
            let y = j as f32 - c0;
            let row = j * nw..(j + 1) * nw;
            let (tr, xr, yr) = (&tw[row.clone()], &gx[row.clone()], &gy[row]);
            let (mut g, mut gt) = ([0.0f32; 4], [0.0f32; 4]);
            let mut x = -c0;
            for i in 0..nw {
                let tc = tr[i] - t_mean;
                let (a, c) = (xr[i], yr[i]);
                let (at, ct) = (a * tc, c * tc);
                g[0] += a;
                g[1] += a * x;
                g[2] += c;
                g[3] += c * x;
                gt[0] += at;
                gt[1] += at * x;
                gt[2] += ct;
                gt[3] += ct * x;
                x += 1.0;
            }
            for (out, r) in [(&mut sj, g), (&mut st, gt)] {
                out[0] += r[1];
                out[1] += y * r[0];
                out[2] += r[3];
                out[3] += y * r[2];
                out[4] += r[0];
                out[5] += r[2];
            }
        }
        // A translation's Jacobian is [gx, gy]: the sums of the last two entries.
        let (sum_j, sum_jt) = if np == 2 {
            (
                [sj[4], sj[5], 0.0, 0.0, 0.0, 0.0],
                [st[4], st[5], 0.0, 0.0, 0.0, 0.0],
            )
        } else {
            (sj, st)
        };
        Template {
            tw,
            gx,
            gy,
            nw,
            np,
            t_mean,
            t_std,
            sum_j,
            sum_jt,
        }
    }

    /// The plain form of [`Template::new`]'s `sum J` and `sum J (T - mean T)`, pixel by pixel.
    #[cfg(test)]
    fn sums_reference(&self) -> ([f32; NP], [f32; NP]) {
        let c0 = (self.nw / 2) as f32;
        let (mut sum_j, mut sum_jt) = ([0.0f32; NP], [0.0f32; NP]);
        for j in 0..self.nw {
            for i in 0..self.nw {
                let k = j * self.nw + i;
                let jr = jacobian(
                    self.np,
                    i as f32 - c0,
                    j as f32 - c0,
                    self.gx[k],
                    self.gy[k],
                );
                let tc = self.tw[k] - self.t_mean;
                for q in 0..NP {
                    sum_j[q] += jr[q];
                    sum_jt[q] += jr[q] * tc;
                }
            }
        }
        (sum_j, sum_jt)
    }

    /// `sum J(o)^T e(o)` for the warp `p + M o`, in one pass over the B window: with
    /// `w' = B(W(o)) - mean T`, the sums `A = sum J w'`, `sum w'`, `sum w'^2` give the
    /// normalised error's gradient as `g (A - mean(w') sum J) - sum J (T - mean T)`, `g` the
    /// ratio of the standard deviations (`g = 1`, no mean removed, without `gain_bias`).
    /// `None` when B's window is flat under `gain_bias`. `win` is scratch of `nw * nw`.
    /// [`Template::gradient_reference`] is the plain form; the tests hold them together.
    fn gradient(
        &self,
        b: &Frame<'_>,
        p: [f32; 2],
        m: [[f32; 2]; 2],
        gain_bias: bool,
        win: &mut [f32],
    ) -> Option<[f32; NP]> {
        let (nw, np) = (self.nw, self.np);
        let c0 = (nw / 2) as f32;
        let (mut sw, mut sww) = (0.0f32, 0.0f32);
        self.sample_b(b, p, m, win);
        // Per row (y fixed): with a = gx w', c = gy w', the affine sums are
        // sum a x, y sum a, sum c x, y sum c, sum a, sum c.
        let (mut ax, mut ay, mut cx, mut cy, mut sa, mut sc) = (0.0f32, 0.0, 0.0, 0.0, 0.0, 0.0);
        for j in 0..nw {
            let y = j as f32 - c0;
            let row = j * nw..(j + 1) * nw;
            let (wr, gxr, gyr) = (&win[row.clone()], &self.gx[row.clone()], &self.gy[row]);
            let (mut ra, mut rc, mut rax, mut rcx) = (0.0f32, 0.0, 0.0, 0.0);
            // `x = i - c0`, counted (exact: small integers) instead of converted.
            let mut x = -c0;
            for i in 0..nw {
                let w = wr[i] - self.t_mean;
                sw += w;
                sww += w * w;
                let (a, c) = (gxr[i] * w, gyr[i] * w);
                ra += a;
                rc += c;
                rax += a * x;
                rcx += c * x;
                x += 1.0;
            }
            ax += rax;
            ay += y * ra;
            cx += rcx;
            cy += y * rc;
            sa += ra;
            sc += rc;
        }
        let acc = if np == 2 {
            [sa, sc, 0.0, 0.0, 0.0, 0.0]
        } else {
            [ax, ay, cx, cy, sa, sc]
        };
        let mut d = [0.0f32; NP];
        if gain_bias {
            let n = (nw * nw) as f32;
            let mean = sw / n;
            let std = math::sqrt((sww / n - mean * mean).max(0.0));
            if std.is_nan() || std <= 1e-3 {
                return None;
            }
            let g = self.t_std / std;
            for q in 0..np {
                d[q] = g * (acc[q] - mean * self.sum_j[q]) - self.sum_jt[q];
            }
        } else {
            for q in 0..np {
                d[q] = acc[q] - self.sum_jt[q];
            }
        }
        Some(d)
    }

    /// B's window at the warp `p + M o` into `win` (`nw * nw`): one set of bilinear weights
    /// for the translation model, per-pixel samples for the affine one.
    fn sample_b(&self, b: &Frame<'_>, p: [f32; 2], m: [[f32; 2]; 2], win: &mut [f32]) {
        let nw = self.nw;
        let c0 = (nw / 2) as f32;
        if self.np == 2 {
            sample_window(b, p[0] - 0.5 - c0, p[1] - 0.5 - c0, nw, win);
        } else {
            sample_warped(b, p, m, nw, win);
        }
    }

    /// Sum of squared errors of the window at the warp `p + M o`: `sum (B(W(o)) - T(o))^2`,
    /// with B's window brought to the template's mean and standard deviation under
    /// `gain_bias`. `None` when B's window is flat under `gain_bias`.
    fn residual_ssd(
        &self,
        b: &Frame<'_>,
        p: [f32; 2],
        m: [[f32; 2]; 2],
        gain_bias: bool,
        win: &mut [f32],
    ) -> Option<f32> {
        self.sample_b(b, p, m, win);
        let (g, off) = if gain_bias {
            let (mean, std) = mean_std(win);
            if std.is_nan() || std <= 1e-3 {
                return None;
            }
            let g = self.t_std / std;
            (g, self.t_mean - g * mean)
        } else {
            (1.0, 0.0)
        };
        let mut ssd = 0.0f32;
        for (w, t) in win.iter().zip(self.tw) {
            let e = g * w + off - t;
            ssd += e * e;
        }
        Some(ssd)
    }

    /// The plain form of [`Template::gradient`]: sample the window, normalise it, take the
    /// error, accumulate.
    #[cfg(test)]
    fn gradient_reference(
        &self,
        b: &Frame<'_>,
        p: [f32; 2],
        m: [[f32; 2]; 2],
        gain_bias: bool,
        win: &mut [f32],
    ) -> Option<[f32; NP]> {
        let (nw, np) = (self.nw, self.np);
        let c0 = (nw / 2) as f32;
        let (umax, vmax) = ((b.width - 2) as f32, (b.height - 2) as f32);
        // The affine window on the fixed-point grid, sample by sample; a translation's in f32.
        let grid = WarpGrid::new(b, p, m, nw);
        for j in 0..nw {
            for i in 0..nw {
                win[j * nw + i] = if np == 2 {
                    let (x, y) = (i as f32 - c0, j as f32 - c0);
                    let u = p[0] - 0.5 + m[0][0] * x + m[0][1] * y;
                    let v = p[1] - 0.5 + m[1][0] * x + m[1][1] * y;
                    sample(b, u.clamp(0.0, umax), v.clamp(0.0, vmax))
                } else {
                    let (u, v) = grid.clamped(i, j);
                    sample_fixed(b, u, v)
                };
            }
        }
        if gain_bias {
            let (b_mean, b_std) = mean_std(win);
            if b_std.is_nan() || b_std <= 1e-3 {
                return None;
            }
            let gain = self.t_std / b_std;
            for w in win.iter_mut() {
                *w = (*w - b_mean) * gain + self.t_mean;
            }
        }
        let mut d = [0.0f32; NP];
        for j in 0..nw {
            for i in 0..nw {
                let k = j * nw + i;
                let e = win[k] - self.tw[k];
                let jr = jacobian(np, i as f32 - c0, j as f32 - c0, self.gx[k], self.gy[k]);
                for q in 0..np {
                    d[q] += jr[q] * e;
                }
            }
        }
        Some(d)
    }
}

/// The windows of one match: the template with its rim, its values and gradient, and B's
/// window (4.9 KB at `MAX_RADIUS`), shared by the matches of one call.
struct Scratch {
    t: [f32; MAX_T * MAX_T],
    tw: [f32; MAX_W * MAX_W],
    gx: [f32; MAX_W * MAX_W],
    gy: [f32; MAX_W * MAX_W],
    win: [f32; MAX_W * MAX_W],
}

impl Scratch {
    fn new() -> Self {
        Scratch {
            t: [0.0; MAX_T * MAX_T],
            tw: [0.0; MAX_W * MAX_W],
            gx: [0.0; MAX_W * MAX_W],
            gy: [0.0; MAX_W * MAX_W],
            win: [0.0; MAX_W * MAX_W],
        }
    }
}

/// One match: the refined (or kept) B position and why. The frames must have passed
/// `Frame::check` (as [`refine_matches`] does).
fn refine_point(
    a: &Frame<'_>,
    b: &Frame<'_>,
    pa: [f32; 2],
    pb: [f32; 2],
    params: &RefineParams,
    sc: &mut Scratch,
    steps: &mut usize,
) -> ([f32; 2], Outcome, Option<[f32; 3]>) {
    let r = params.radius.clamp(1, MAX_RADIUS);
    let (nt, nw) = (2 * r + 3, 2 * r + 1);
    if a.width < nt + 1 || a.height < nt + 1 || !inside(a, pa, r + 1) || !inside(b, pb, r) {
        return (pb, Outcome::Outside, None);
    }
    let np = match params.motion {
        Motion::Translation => 2,
        Motion::Affine => NP,
    };
    // Template (with a one-pixel rim for the gradient), its gradient and the Gauss-Newton
    // matrix.
    let Scratch { t, tw, gx, gy, win } = sc;
    let rt = (r + 1) as f32;
    sample_window(a, pa[0] - 0.5 - rt, pa[1] - 0.5 - rt, nt, t);
    let mut h = template_gradient(t, nt, nw, np, tw, gx, gy);
    let n = nw * nw;
    let (tw, gx, gy) = (&tw[..n], &gx[..n], &gy[..n]);
    // Texture test on the translation block (the last two parameters of the affine model).
    let (hxx, hxy, hyy) = if np == 2 {
        (h[0][0], h[1][0], h[1][1])
    } else {
        (h[4][4], h[5][4], h[5][5])
    };
    let half_tr = 0.5 * (hxx + hyy);
    let disc = math::sqrt(0.25 * (hxx - hyy) * (hxx - hyy) + hxy * hxy);
    if (half_tr - disc) / (n as f32) < params.min_eigen || hxx * hyy - hxy * hxy <= 0.0 {
        return (pb, Outcome::Flat, None);
    }
    if !cholesky(&mut h, np) {
        return (pb, Outcome::Flat, None);
    }
    let (t_mean, t_std) = mean_std(tw);
    let tpl = Template::new(tw, gx, gy, nw, np, t_mean, t_std);
    let win = &mut win[..n];
    let mut p = pb;
    // Rows of M (identity for a translation).
    let mut m = [[1.0f32, 0.0], [0.0, 1.0]];
    for _ in 0..params.max_iters {
        if !m.iter().flatten().all(|v| v.is_finite()) {
            return (pb, Outcome::Diverged, None);
        }
        // The point's own square window must be inside (the start was: the estimate walked
        // out). Samples of a warped window that fall outside take the nearest border pixel (a
        // rotated or scaled window near a border would otherwise refuse most border matches,
        // which steer a homography's corners the most).
        if !inside(b, p, r) {
            return (pb, Outcome::Diverged, None);
        }
        // d = H^-1 sum J^T e.
        *steps += 1;
        let Some(mut d) = tpl.gradient(b, p, m, params.gain_bias, win) else {
            return (pb, Outcome::Diverged, None);
        };
        cholesky_solve(&h, np, &mut d);
        // W <- W o W(d)^-1; the point moves by M t_inv.
        let (step_x, step_y) = if np == 2 {
            (-d[0], -d[1])
        } else {
            let (l00, l01, l10, l11) = (1.0 + d[0], d[1], d[2], 1.0 + d[3]);
            let det = l00 * l11 - l01 * l10;
            if det.is_nan() || det.abs() <= 1e-6 {
                return (pb, Outcome::Diverged, None);
            }
            let (i00, i01, i10, i11) = (l11 / det, -l01 / det, -l10 / det, l00 / det);
            let (tx, ty) = (-(i00 * d[4] + i01 * d[5]), -(i10 * d[4] + i11 * d[5]));
            let step = (m[0][0] * tx + m[0][1] * ty, m[1][0] * tx + m[1][1] * ty);
            m = [
                [m[0][0] * i00 + m[0][1] * i10, m[0][0] * i01 + m[0][1] * i11],
                [m[1][0] * i00 + m[1][1] * i10, m[1][0] * i01 + m[1][1] * i11],
            ];
            step
        };
        p = [p[0] + step_x, p[1] + step_y];
        if step_x * step_x + step_y * step_y < params.eps * params.eps {
            break;
        }
    }
    let far = far(p, pb, params.max_shift);
    let area = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let plausible = area.is_finite() && (0.25..=4.0).contains(&area.abs());
    if far || !plausible || !inside(b, p, r) {
        return (pb, Outcome::Diverged, None);
    }
    // Covariance of the point: sigma^2 H^-1 (Gauss-Newton at the converged warp, sigma^2 the
    // residual variance of the window over its degrees of freedom), its translation block
    // taken in the template's frame and turned into B's by M.
    let dof = n as f32 - np as f32 - if params.gain_bias { 2.0 } else { 0.0 };
    let ssd = tpl.residual_ssd(b, p, m, params.gain_bias, win);
    let (ix, iy) = if np == 2 { (0, 1) } else { (4, 5) };
    let mut ex = [0.0f32; NP];
    let mut ey = [0.0f32; NP];
    ex[ix] = 1.0;
    ey[iy] = 1.0;
    cholesky_solve(&h, np, &mut ex);
    cholesky_solve(&h, np, &mut ey);
    let cov = ssd.map(|ssd| {
        let s2 = ssd / dof.max(1.0);
        let (cxx, cxy, cyy) = (s2 * ex[ix], s2 * 0.5 * (ex[iy] + ey[ix]), s2 * ey[iy]);
        // M C M^T.
        let (a, bm, c, d) = (m[0][0], m[0][1], m[1][0], m[1][1]);
        let mxx = a * (a * cxx + bm * cxy) + bm * (a * cxy + bm * cyy);
        let mxy = a * (c * cxx + d * cxy) + bm * (c * cxy + d * cyy);
        let myy = c * (c * cxx + d * cxy) + d * (c * cxy + d * cyy);
        [mxx, mxy, myy]
    });
    match cov {
        Some(c) if c.iter().all(|v| v.is_finite()) && c[0] >= 0.0 && c[2] >= 0.0 => {
            (p, Outcome::Refined, Some(c))
        }
        // B's window turned flat at the end, or a degenerate system: not a usable point.
        _ => (pb, Outcome::Diverged, None),
    }
}

#[cfg(test)]
mod tests {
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
            refine: Refinement::NOT_RUN,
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

    /// The fixed-point sample is the bilinear interpolation at its position rounded to the
    /// 1/256 px weight grid, to the f32 form's precision.
    #[test]
    fn fixed_point_sample_is_the_bilinear_sample_on_its_grid() {
        let (w, h, stride) = (41, 29, 50);
        let data = hashed_pixels(stride * h);
        let f = Frame {
            data: &data,
            width: w,
            height: h,
            stride,
        };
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
        let f = Frame {
            data: &data,
            width: w,
            height: h,
            stride,
        };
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
                    for j in 0..nw {
                        for i in 0..nw {
                            let c = (j + 1) * nt + (i + 1);
                            tw[j * nw + i] = t[c];
                            gx[j * nw + i] = 0.5 * (t[c + 1] - t[c - 1]);
                            gy[j * nw + i] = 0.5 * (t[c + nt] - t[c - nt]);
                        }
                    }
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
        let h =
            (k.wrapping_mul(2_654_435_761) ^ seed.wrapping_mul(40_503)).wrapping_mul(2_246_822_519);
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
        let mut v = Vec::with_capacity(w * h);
        for j in 0..h {
            for i in 0..w {
                let (qx, qy) = (i as f32 + 0.5 - cx - t[0], j as f32 + 0.5 - cy - t[1]);
                let x = cx + inv[0][0] * qx + inv[0][1] * qy;
                let y = cy + inv[1][0] * qx + inv[1][1] * qy;
                v.push(libm::roundf((gain * rich(x, y) + bias).clamp(0.0, 255.0)) as u8);
            }
        }
        v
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
}
