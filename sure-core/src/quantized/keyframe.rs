//! Keyframe mode of the quantized matcher (every precision; the firmware runs it on int8
//! models): the keyframe's backbone and fusion run once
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
//! A [`Trace`] is told when each stage begins, which is how firmware counts instructions per
//! stage.

use super::driver::{int8_rest, int8_side};
use super::{carve_regions, Error, Net, QuantMatcher};
use crate::pipeline::filter::{filter, filter_matches};
use crate::pipeline::trace::{Stage, Trace};
use crate::pipeline::{Frame, Match};
use crate::refine::{self, refine_matches, RefineParams, RefineStats};

impl<'m, 'a> QuantMatcher<'m, 'a> {
    /// Computes and keeps the backbone and fusion features of keyframe `k`.
    pub fn set_keyframe(&mut self, k: &Frame<'_>) -> Result<(), Error> {
        self.set_keyframe_traced(k, &mut ())
    }

    /// [`QuantMatcher::set_keyframe`] telling `tr` when each stage begins.
    pub fn set_keyframe_traced(&mut self, k: &Frame<'_>, tr: &mut impl Trace) -> Result<(), Error> {
        super::check_frame(k, &self.plan)?;
        self.has_keyframe = false;
        let p = self.plan;
        match &self.net {
            #[cfg(feature = "f32")]
            Net::F32(net) => super::driver::float_side(net, &p, self.arena, 0, k, tr)?,
            #[cfg(feature = "f16")]
            Net::F16(net) => super::driver::float_side(net, &p, self.arena, 0, k, tr)?,
            Net::I8(net) => int8_side(net, &p, self.arena, 0, k, tr)?,
        }
        let [pixels] = carve_regions(self.arena, [self.plan.key_pixels])?;
        let w = k.width;
        for (y, dst) in pixels.u8().chunks_exact_mut(w).enumerate() {
            dst.copy_from_slice(k.row(y));
        }
        tr.stage(Stage::Done);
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
    /// `tr` when each stage begins.
    pub fn match_to_keyframe_in_arena(
        &mut self,
        f: &Frame<'_>,
        tr: &mut impl Trace,
    ) -> Result<&[Match], Error> {
        let n = self.keyframe_network(f, tr)?;
        tr.stage(Stage::Filter);
        let n = self.collect(n, self.quantile_a, self.quantile_e)?;
        tr.stage(Stage::Done);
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
    /// did; `tr` hears [`Stage::Refine`] and then [`Stage::Filter`] after the head. With
    /// `params.max_matches` the matches it skipped are not returned (`refine::drop_skipped`).
    pub fn match_to_keyframe_refined_in_arena(
        &mut self,
        f: &Frame<'_>,
        params: &RefineParams,
        tr: &mut impl Trace,
    ) -> Result<(&[Match], RefineStats), Error> {
        refine::check_params(params)?;
        let n = self.keyframe_network(f, tr)?;
        let n = self.collect(n, 1.0, 1.0)?;
        tr.stage(Stage::Refine);
        let p = self.plan;
        let [pixels, sort_tmp, matches] =
            carve_regions(self.arena, [p.key_pixels, p.sort_tmp, p.matches])?;
        let key = Frame::new(pixels.u8(), p.width, p.height);
        let matches = matches.matches();
        // `n` is at most `n8`, the region's records (`collect`).
        let matches = matches.split_at_mut(n.min(matches.len())).0;
        let stats = refine_matches(&key, f, matches, params)?;
        let n = refine::drop_skipped(matches);
        let matches = matches.split_at_mut(n.min(matches.len())).0;
        tr.stage(Stage::Filter);
        let kept = filter_matches(matches, self.quantile_a, self.quantile_e, sort_tmp.f32())?;
        tr.stage(Stage::Done);
        Ok((self.arena_matches(kept)?, stats))
    }

    /// The first `n` matches of the arena's `matches` region.
    fn arena_matches(&mut self, n: usize) -> Result<&[Match], Error> {
        let [matches] = carve_regions(self.arena, [self.plan.matches])?;
        let matches = matches.matches();
        Ok(matches.split_at_mut(n.min(matches.len())).0)
    }

    /// The network on `f` against the keyframe; returns the number of coarse matches (head
    /// outputs in the arena's `coarse` records).
    fn keyframe_network(&mut self, f: &Frame<'_>, tr: &mut impl Trace) -> Result<usize, Error> {
        super::check_frame(f, &self.plan)?;
        if !self.has_keyframe {
            return Err(Error::NoKeyframe);
        }
        let p = self.plan;
        let copy_key = |arena: &mut [u32]| -> Result<(), Error> {
            let [key, copy] = carve_regions(arena, [p.feat8[0], p.key_copy])?;
            // The same length (`n8 d` activations): the plan makes both.
            let (key, copy) = (key.words(), copy.words());
            let n = key.len().min(copy.len());
            copy[..n].copy_from_slice(&key[..n]);
            Ok(())
        };
        match &self.net {
            #[cfg(feature = "f32")]
            Net::F32(net) => {
                super::driver::float_side(net, &p, self.arena, 1, f, tr)?;
                copy_key(self.arena)?;
                super::driver::float_rest(net, &p, self.arena, &self.matching, p.key_copy, tr)
            }
            #[cfg(feature = "f16")]
            Net::F16(net) => {
                super::driver::float_side(net, &p, self.arena, 1, f, tr)?;
                copy_key(self.arena)?;
                super::driver::float_rest(net, &p, self.arena, &self.matching, p.key_copy, tr)
            }
            Net::I8(net) => {
                int8_side(net, &p, self.arena, 1, f, tr)?;
                copy_key(self.arena)?;
                int8_rest(net, &p, self.arena, p.key_copy, tr)
            }
        }
    }

    /// The first `n` coarse records filtered with quantiles `qa`, `qe` into the arena's
    /// `matches` region; returns how many were kept.
    fn collect(&mut self, n: usize, qa: f64, qe: f64) -> Result<usize, Error> {
        let p = self.plan;
        let [coarse, sort_tmp, matches] =
            carve_regions(self.arena, [p.coarse, p.sort_tmp, p.matches])?;
        filter(
            coarse.coarse(),
            n,
            p.w8,
            qa,
            qe,
            sort_tmp.f32(),
            matches.matches(),
            &mut (),
        )
    }
}
