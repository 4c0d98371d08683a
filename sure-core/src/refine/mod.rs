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
//! factorisation, then per iteration `(2r+1)^2` bilinear samples of B, each summed as it comes
//! into the gradient and the window's mean and variance (about 20 flops per pixel; an affine
//! window that a border clamps is sampled into a buffer first; the plain
//! sample-normalise-accumulate form stays beside it for the tests). On the demo pair
//! (470 matches) the affine model runs about 9 iterations per match, the translation model 7;
//! `sure bench` on the host measured 13.4 ms against 2.6 ms (median of 15, one run each).
//! Everything lives on the stack (at most 17 x 17 + 4 x 15 x 15 f32 plus a 6x6 matrix, 4.9 KB
//! at `MAX_RADIUS`).

mod gauss_newton;
mod sampling;
#[cfg(test)]
mod tests;

use crate::error::Error;
use crate::kernels::quantile::rank::{key_of_rank, total_key};
use crate::math;
use crate::pipeline::{Frame, Match};
use gauss_newton::{cholesky, cholesky_solve, mean_std, template_gradient, Template};
pub use sampling::MAX_REFINE_SIDE;
use sampling::{far, inside, sample_window};

/// Largest supported window radius (window `2 r + 1` pixels square).
pub const MAX_RADIUS: usize = 7;
pub(crate) const MAX_T: usize = 2 * MAX_RADIUS + 3;
pub(crate) const MAX_W: usize = 2 * MAX_RADIUS + 1;
/// Distance of `gy[i]` from `gx[i]` in [`Scratch`]'s gradient, in values.
pub(crate) const GY_OFFSET: usize = MAX_W * MAX_W;
/// Parameters of the affine model.
pub(crate) const NP: usize = 6;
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
    /// Refine at most this many matches of a call, the most confident first (coarse `P`; ties
    /// in input order); the others keep the network's point and u as [`Outcome::Skipped`], and
    /// the pipelines (the matcher's refined keyframe mode, `sure match`) drop them before the
    /// final filter ([`drop_skipped`]). 0: every match. Bounds the refinement's cost per frame
    /// pair (a robot's cycle budget; docs/FIRMWARE.md, "The refinement budget").
    pub max_matches: u32,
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
        max_matches: 0,
    };

    /// [`RefineParams::DEFAULT`] with a budget of 400 matches per pair: the robot's default
    /// (`sure_match_loop::LoopConfig::new`, the firmware images; `sure match
    /// --refine-max-matches 400` gives its bits on the host). On `data/hpatches-val` at S = 240
    /// (QVGA's 1,200 cells), mean of seeds 0-7, it kept the AUC@5 of refining every match
    /// (87.67 against 87.61 unweighted, 90.01 against 90.03 inverse-variance, 308 matches per
    /// pair against 462), and on the committed QVGA stream it took frame 1's refinement from
    /// 86.1 M to 34.3 M instructions (docs/FIRMWARE.md, "The refinement budget"). It binds
    /// only above 400 matches: at 160 x 120 (300 cells) it never does.
    pub const ON_TARGET: RefineParams = RefineParams {
        max_matches: 400,
        ..Self::DEFAULT
    };
}

impl Default for RefineParams {
    /// [`RefineParams::DEFAULT`].
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What happened to one match.
/// The discriminants are [`Refinement`]'s codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u32)]
pub enum Outcome {
    /// `b` moved to the refined position.
    Refined = 1,
    /// The A patch has no texture: `b` kept.
    Flat,
    /// A window around the network's points leaves its frame: `b` kept.
    Outside,
    /// The estimate is implausible (more than `max_shift` away, walked out of the frame, a
    /// degenerate or extreme warp, a flat B window): `b` kept.
    Diverged,
    /// Past [`RefineParams::max_matches`] (less confident than the matches refined): `b` kept.
    Skipped,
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
    pub const REFINED: Refinement = Refinement(Outcome::Refined as u32);
    /// [`Outcome::Flat`].
    pub const FLAT: Refinement = Refinement(Outcome::Flat as u32);
    /// [`Outcome::Outside`].
    pub const OUTSIDE: Refinement = Refinement(Outcome::Outside as u32);
    /// [`Outcome::Diverged`].
    pub const DIVERGED: Refinement = Refinement(Outcome::Diverged as u32);
    /// [`Outcome::Skipped`].
    pub const SKIPPED: Refinement = Refinement(Outcome::Skipped as u32);

    /// The outcome, `None` for [`Refinement::NOT_RUN`] and unknown codes.
    pub fn outcome(self) -> Option<Outcome> {
        use Outcome::*;
        let by_code = [Refined, Flat, Outside, Diverged, Skipped];
        by_code.into_iter().find(|&o| o as u32 == self.0)
    }

    /// A short name: `none`, `refined`, `flat`, `border`, `diverged`, `skipped` (`unknown`
    /// otherwise).
    pub fn name(self) -> &'static str {
        let names = ["none", "refined", "flat", "border", "diverged", "skipped"];
        names.get(self.0 as usize).copied().unwrap_or("unknown")
    }
}

impl From<Outcome> for Refinement {
    fn from(o: Outcome) -> Self {
        Refinement(o as u32)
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
    /// Left by [`RefineParams::max_matches`].
    pub skipped: usize,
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
            Outcome::Skipped => self.skipped += 1,
        }
    }
}

/// Refines `b` of every match in place (A's points in `a`, B's in `b`, both frames of one
/// size), records each match's [`Outcome`] in [`Match::refine`], and gives every match the
/// uncertainty of the point it now has ([`point_uncertainty`]: the refinement's covariance
/// for a refined point, the network's for one it left, the epistemic part divided by the
/// coarse confidence). `Unsupported` for a radius out of
/// range, non-finite thresholds or a side over [`MAX_REFINE_SIDE`], frame errors as the
/// matchers give them. Out of line: its 5.6 KB frame (the window scratch) would otherwise
/// add to the caller's while the network's deepest frames are on the stack.
#[inline(never)]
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
    let mut budget = Budget::new(matches, params.max_matches);
    // The windows, zeroed once for all matches (every value a match reads it writes first).
    let mut scratch = Scratch::new();
    for m in matches.iter_mut() {
        let (pos, outcome, cov) = if budget.takes(m.confidence) {
            refine_point(a, b, m.a, m.b, params, &mut scratch, &mut stats.steps)
        } else {
            (m.b, Outcome::Skipped, None)
        };
        let (ua, ue) = point_uncertainty(cov, m.aleatoric, m.epistemic, m.confidence);
        m.aleatoric = ua;
        m.epistemic = ue;
        m.b = pos;
        m.refine = outcome.into();
        stats.add(outcome);
    }
    Ok(stats)
}

/// Removes the matches [`RefineParams::max_matches`] skipped ([`Refinement::SKIPPED`]),
/// keeping the others in order at the front of `matches`; returns how many are kept. A skipped
/// match's point is the network's, about a pixel off where a refined one is a tenth of that:
/// kept, they cost the val sequences' homographies 2 points of AUC@5 (S = 240, unweighted fit,
/// a budget of 400), dropped nothing measurable.
pub fn drop_skipped(matches: &mut [Match]) -> usize {
    let mut kept = 0;
    for i in 0..matches.len() {
        if matches[i].refine != Refinement::SKIPPED {
            matches.swap(kept, i);
            kept += 1;
        }
    }
    kept
}

/// Which matches [`RefineParams::max_matches`] lets through: those whose confidence is above
/// the `k`-th largest, and of those equal to it the first ones in order, `k` in all. The
/// threshold is `kernels::quantile::rank`'s, without a buffer.
struct Budget {
    /// Order key of the `k`-th largest confidence (`None`: every match goes).
    at: Option<u32>,
    /// Matches equal to it still to take.
    ties: usize,
}

impl Budget {
    fn new(matches: &[Match], max: u32) -> Budget {
        let (n, k) = (matches.len(), max as usize);
        let keys = || matches.iter().map(|m| total_key(m.confidence));
        // The k-th largest of n is the one of ascending rank n - k.
        let at = match n.checked_sub(k) {
            Some(r) if k > 0 && r > 0 => key_of_rank(keys, r),
            _ => None,
        };
        let above = at.map_or(0, |t| keys().filter(|&c| c > t).count());
        Budget {
            at,
            ties: k.saturating_sub(above),
        }
    }

    /// Whether the next match (in order) is refined.
    fn takes(&mut self, confidence: f32) -> bool {
        let Some(t) = self.at else {
            return true;
        };
        let c = total_key(confidence);
        if c > t {
            true
        } else if c == t && self.ties > 0 {
            self.ties -= 1;
            true
        } else {
            false
        }
    }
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

/// The windows of one match: the template with its rim, its values and gradient, and B's
/// window (4.9 KB at `MAX_RADIUS`), shared by the matches of one call.
struct Scratch {
    t: [f32; MAX_T * MAX_T],
    tw: [f32; MAX_W * MAX_W],
    /// The gradient: `gx` in the first [`GY_OFFSET`] values, `gy` in the next (at a fixed
    /// distance, which the M7's window pass reads with one pointer:
    /// `sampling::warped_window_sums`).
    g: [f32; 2 * GY_OFFSET],
    win: [f32; MAX_W * MAX_W],
}

impl Scratch {
    fn new() -> Self {
        Scratch {
            t: [0.0; MAX_T * MAX_T],
            tw: [0.0; MAX_W * MAX_W],
            g: [0.0; 2 * GY_OFFSET],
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
    let Scratch { t, tw, g, win } = sc;
    let (gx, gy) = g.split_at_mut(GY_OFFSET);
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
