//! Keyframe mode of the int8 matcher: the keyframe's backbone and fusion run once
//! ([`QuantMatcher::set_keyframe`]); each later frame then costs one backbone and fusion plus
//! attention, matching, head and filter ([`QuantMatcher::match_to_keyframe`]), and, in
//! [`QuantMatcher::match_to_keyframe_refined_in_arena`], the sub-pixel refinement and the
//! filter on the final uncertainties: the output of `sure match` (refinement on, `--filter
//! final`), bit for bit.
//!
//! The keyframe's features stay in `feat8[A]` and `fine[A]`, its pixels in `key_pixels` (the
//! refinement's template windows come from them). Attention rewrites its inputs in
//! place, so each match first copies `feat8[A]` to the arena's `key_copy` region (which lies
//! in the attention and matching phases: at the tiny config it adds nothing to the arena).
//! The results are bit-identical to [`QuantMatcher::match_pair`]`(keyframe, frame)`: the same
//! kernels run on the same values, only in other arena regions.
//!
//! A [`StageHook`] is told when each stage begins, which is how firmware counts instructions
//! per stage.

use super::{carve_bytes, int8_rest, int8_side, Error, Net, QuantMatcher};
use crate::arena::cast as fcast;
use crate::pipeline::filter::{filter, filter_matches};
use crate::pipeline::refine::{self, refine_matches, RefineParams, RefineStats};
use crate::pipeline::{Frame, Match};
use crate::quantized::arena::cast;

/// The stages of the quantized matcher, in the order they run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Stage {
    /// Backbone of one frame (RepVGG blocks, pooled F(1/2) and F(1/4)).
    Backbone,
    /// Multi-scale fusion of one frame (coarse tokens and fine features).
    Fusion,
    /// Coarse self/cross attention of the pair.
    Attention,
    /// Coarse matching (dual softmax, mutual nearest neighbours).
    Matching,
    /// Evidential head (sub-cell offset, u_a, u_e).
    Head,
    /// Sub-pixel refinement of the B points against the keyframe's pixels
    /// (`pipeline::refine`; only in the refined keyframe mode).
    Refine,
    /// Uncertainty filter.
    Filter,
    /// Everything is done (the call returns next).
    End,
}

impl Stage {
    /// Number of stages, [`Stage::End`] included.
    pub const COUNT: usize = 8;

    /// Position in [`Stage`]'s order (0..[`Stage::COUNT`]).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Short lower-case name (`backbone`, `fusion`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            Stage::Backbone => "backbone",
            Stage::Fusion => "fusion",
            Stage::Attention => "attention",
            Stage::Matching => "matching",
            Stage::Head => "head",
            Stage::Refine => "refine",
            Stage::Filter => "filter",
            Stage::End => "end",
        }
    }
}

/// Told when each stage begins (and [`Stage::End`] at the end of the call).
pub trait StageHook {
    /// `stage` begins now.
    fn at(&mut self, stage: Stage);
}

impl StageHook for () {
    #[inline(always)]
    fn at(&mut self, _stage: Stage) {}
}

impl<F: FnMut(Stage)> StageHook for F {
    fn at(&mut self, stage: Stage) {
        self(stage)
    }
}

impl<'m, 'a> QuantMatcher<'m, 'a> {
    /// Computes and keeps the backbone and fusion features of keyframe `k` (int8 models).
    pub fn set_keyframe(&mut self, k: &Frame<'_>) -> Result<(), Error> {
        self.set_keyframe_staged(k, &mut ())
    }

    /// [`QuantMatcher::set_keyframe`] telling `hook` when each stage begins.
    pub fn set_keyframe_staged(
        &mut self,
        k: &Frame<'_>,
        hook: &mut impl StageHook,
    ) -> Result<(), Error> {
        super::check_frame(k, &self.plan)?;
        let Net::I8(net) = &self.net else {
            return Err(Error::Unsupported {
                what: "keyframe mode of an f16/f32 blob in the quantized matcher",
            });
        };
        self.has_keyframe = false;
        int8_side(net, &self.plan, self.arena, 0, k, hook)?;
        let [pixels] = carve_bytes(self.arena, [self.plan.key_pixels])?;
        let w = k.width;
        for (y, dst) in pixels.chunks_exact_mut(w).enumerate() {
            dst.copy_from_slice(k.row(y));
        }
        hook.at(Stage::End);
        self.has_keyframe = true;
        Ok(())
    }

    /// Matches the keyframe (as A) to `f` (as B) without recomputing the keyframe; writes the
    /// filtered matches to `out` and returns their number. Bit-identical to
    /// [`QuantMatcher::match_pair`]`(keyframe, f, out)`.
    pub fn match_to_keyframe(&mut self, f: &Frame<'_>, out: &mut [Match]) -> Result<usize, Error> {
        let m = self.match_to_keyframe_in_arena(f, &mut ())?;
        let got = out.len();
        let dst = out.get_mut(..m.len()).ok_or(Error::OutputTooSmall {
            needed: m.len(),
            got,
        })?;
        dst.copy_from_slice(m);
        Ok(m.len())
    }

    /// [`QuantMatcher::match_to_keyframe`] returning the matches where they are, in the arena
    /// (valid until the next call; saves the caller a `[Match; N8]` buffer), and telling
    /// `hook` when each stage begins.
    pub fn match_to_keyframe_in_arena(
        &mut self,
        f: &Frame<'_>,
        hook: &mut impl StageHook,
    ) -> Result<&[Match], Error> {
        let n = self.keyframe_network(f, hook)?;
        hook.at(Stage::Filter);
        let n = self.collect(n, self.quantile_a, self.quantile_e)?;
        hook.at(Stage::End);
        self.arena_matches(n)
    }

    /// What a robot gets: the keyframe (as A) matched to `f` (as B), every match refined to
    /// sub-pixel agreement of the two frames' windows (`refine_matches` with `params`, against
    /// the keyframe's pixels kept by [`QuantMatcher::set_keyframe`]), then filtered on the
    /// uncertainties of the refined points with the matcher's quantiles
    /// (`filter::filter_matches`). The network's own filter is off for this call (quantiles
    /// 1, 1: every match with finite uncertainties goes on to the refinement), so the result
    /// is the bits of `sure match` with `--refine` and `--filter final` on the same blob and
    /// frames: `match_pair` with quantiles (1, 1), `refine_matches`, `filter_matches`.
    /// Returns the matches in the arena (valid until the next call) and what the refinement
    /// did; `hook` hears [`Stage::Refine`] and then [`Stage::Filter`] after the head.
    pub fn match_to_keyframe_refined_in_arena(
        &mut self,
        f: &Frame<'_>,
        params: &RefineParams,
        hook: &mut impl StageHook,
    ) -> Result<(&[Match], RefineStats), Error> {
        refine::check_params(params)?;
        let n = self.keyframe_network(f, hook)?;
        let n = self.collect(n, 1.0, 1.0)?;
        hook.at(Stage::Refine);
        let p = self.plan;
        let [pixels, sort_tmp, matches] =
            carve_bytes(self.arena, [p.key_pixels, p.sort_tmp, p.matches])?;
        let key = Frame::new(pixels, p.width, p.height);
        let matches = cast::match_slice_mut(matches).ok_or(Error::Internal { code: 106 })?;
        let matches = matches.get_mut(..n).ok_or(Error::Internal { code: 109 })?;
        let stats = refine_matches(&key, f, matches, params)?;
        hook.at(Stage::Filter);
        let sort_tmp = fcast::f32_slice_mut(sort_tmp).ok_or(Error::Internal { code: 102 })?;
        let kept = filter_matches(matches, self.quantile_a, self.quantile_e, sort_tmp)?;
        hook.at(Stage::End);
        Ok((self.arena_matches(kept)?, stats))
    }

    /// The first `n` matches of the arena's `matches` region.
    fn arena_matches(&mut self, n: usize) -> Result<&[Match], Error> {
        let [matches] = carve_bytes(self.arena, [self.plan.matches])?;
        let matches = cast::match_slice_mut(matches).ok_or(Error::Internal { code: 106 })?;
        matches.get(..n).ok_or(Error::Internal { code: 109 })
    }

    /// The network on `f` against the keyframe; returns the number of coarse matches (head
    /// outputs in the arena's `coarse` records).
    fn keyframe_network(
        &mut self,
        f: &Frame<'_>,
        hook: &mut impl StageHook,
    ) -> Result<usize, Error> {
        super::check_frame(f, &self.plan)?;
        if !self.has_keyframe {
            return Err(Error::NoKeyframe);
        }
        let Net::I8(net) = &self.net else {
            return Err(Error::Unsupported {
                what: "keyframe mode of an f16/f32 blob in the quantized matcher",
            });
        };
        let p = self.plan;
        int8_side(net, &p, self.arena, 1, f, hook)?;
        {
            let [key, copy] = carve_bytes(self.arena, [p.feat8[0], p.key_copy])?;
            copy.copy_from_slice(key);
        }
        int8_rest(net, &p, self.arena, p.key_copy, hook)
    }

    /// The first `n` coarse records filtered with quantiles `qa`, `qe` into the arena's
    /// `matches` region; returns how many were kept.
    fn collect(&mut self, n: usize, qa: f64, qe: f64) -> Result<usize, Error> {
        let p = self.plan;
        let [coarse, sort_tmp, matches] =
            carve_bytes(self.arena, [p.coarse, p.sort_tmp, p.matches])?;
        let coarse = fcast::f32_slice_mut(coarse).ok_or(Error::Internal { code: 102 })?;
        let sort_tmp = fcast::f32_slice_mut(sort_tmp).ok_or(Error::Internal { code: 102 })?;
        let matches = cast::match_slice_mut(matches).ok_or(Error::Internal { code: 106 })?;
        filter(coarse, n, p.w8, qa, qe, sort_tmp, matches, &mut ())
    }
}
