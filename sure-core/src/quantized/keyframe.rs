//! Keyframe mode of the int8 matcher: the keyframe's backbone and fusion run once
//! ([`QuantMatcher::set_keyframe`]); each later frame then costs one backbone and fusion plus
//! attention, matching, head and filter ([`QuantMatcher::match_to_keyframe`]).
//!
//! The keyframe's features stay in `feat8[A]` and `fine[A]`. Attention rewrites its inputs in
//! place, so each match first copies `feat8[A]` to the arena's `key_copy` region (which lies
//! in the attention and matching phases: at the tiny config it adds nothing to the arena).
//! The results are bit-identical to [`QuantMatcher::match_pair`]`(keyframe, frame)`: the same
//! kernels run on the same values, only in other arena regions.
//!
//! A [`StageHook`] is told when each stage begins, which is how firmware counts instructions
//! per stage.

use super::{carve_bytes, int8_rest, int8_side, Error, Net, QuantMatcher};
use crate::arena::cast as fcast;
use crate::pipeline::{filter::filter, Frame, Match};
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
    /// Evidential head (refinement, u_a, u_e).
    Head,
    /// Uncertainty filter.
    Filter,
    /// Everything is done (the call returns next).
    End,
}

impl Stage {
    /// Number of stages, [`Stage::End`] included.
    pub const COUNT: usize = 7;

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
        let n = int8_rest(net, &p, self.arena, p.key_copy, hook)?;
        hook.at(Stage::Filter);
        let [coarse, sort_tmp, matches] =
            carve_bytes(self.arena, [p.coarse, p.sort_tmp, p.matches])?;
        let coarse = fcast::f32_slice_mut(coarse).ok_or(Error::Internal { code: 102 })?;
        let sort_tmp = fcast::f32_slice_mut(sort_tmp).ok_or(Error::Internal { code: 102 })?;
        let matches = cast::match_slice_mut(matches).ok_or(Error::Internal { code: 106 })?;
        let kept = filter(
            coarse,
            n,
            p.w8,
            self.quantile_a,
            self.quantile_e,
            sort_tmp,
            matches,
            &mut (),
        )?;
        hook.at(Stage::End);
        Ok(&matches[..kept])
    }
}
