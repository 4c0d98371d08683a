//! The SURE pipeline (paper section III), one module per stage:
//! [`backbone`] → [`fusion`] (per image) → [`coarse_attention`] → [`coarse_matching`] →
//! [`evidential_head`] → [`filter`].

pub mod backbone;
pub mod coarse_attention;
pub mod coarse_matching;
pub mod evidential_head;
pub mod filter;
pub mod fusion;
pub mod trace;

use crate::arena::{carve, cast, ArenaPlan};
use crate::blob::Model;
use crate::config::{FineInput, InputMode, MatchMode};
use crate::error::Error;
use backbone::{Backbone, BackboneOut};
use coarse_attention::CoarseAttention;
use coarse_matching::CoarseMatching;
pub use coarse_matching::CoarseThreshold;
use evidential_head::EvidentialHead;
use fusion::Fusion;
pub use trace::{Stage, Trace, TraceData};

/// An 8-bit gray frame: pixel `(x, y)` is `data[y * stride + x]`.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    pub data: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

impl<'a> Frame<'a> {
    /// A tightly packed frame (`stride = width`).
    pub fn new(data: &'a [u8], width: usize, height: usize) -> Self {
        Frame {
            data,
            width,
            height,
            stride: width,
        }
    }

    /// Row `y` (`width` pixels); only called after [`Frame::check`].
    pub(crate) fn row(&self, y: usize) -> &'a [u8] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }

    /// Checks the frame against the expected size and its own `data`: a zero side, a stride
    /// below the width and `data` shorter than `stride * (height - 1) + width` are errors,
    /// with every product and sum checked (a `stride` near `usize::MAX` must not wrap around
    /// to a small `needed` and let a row index past `data`).
    pub(crate) fn check(&self, width: usize, height: usize) -> Result<(), Error> {
        if self.width == 0 || self.height == 0 {
            return Err(Error::FrameEmpty {
                width: self.width,
                height: self.height,
            });
        }
        if self.width != width || self.height != height {
            return Err(Error::FrameSize {
                expected_width: width,
                expected_height: height,
                width: self.width,
                height: self.height,
            });
        }
        if self.stride < self.width {
            return Err(Error::FrameStride {
                width: self.width,
                stride: self.stride,
            });
        }
        let needed = self
            .stride
            .checked_mul(self.height - 1)
            .and_then(|v| v.checked_add(self.width));
        match needed {
            Some(needed) if self.data.len() >= needed => Ok(()),
            _ => Err(Error::FrameData {
                needed: needed.unwrap_or(usize::MAX),
                got: self.data.len(),
            }),
        }
    }
}

/// One match: pixel positions in A and B, the coarse confidence `P[i, j]`, and the aleatoric
/// (`u_a`) and epistemic (`u_e`) uncertainties of the B point.
///
/// **Units of `aleatoric` and `epistemic`:** variances in **cells²** of the coarse grid (one
/// cell = 8 pixels of the frame the matcher saw), averaged over the x and y axes: a standard
/// deviation in those pixels is `8 * sqrt(u)`. The network's head gives them for its own B
/// point (paper: `u_a = ρ/(κ−1)`, `u_e = ρ/(η(κ−1))`); after
/// [`crate::refine::refine_matches`] moved the point, they describe the refined point instead (the
/// refinement's own covariance, see that module), and `refine` records what it did.
#[derive(Clone, Copy, Debug, PartialEq, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(C)]
pub struct Match {
    pub a: [f32; 2],
    pub b: [f32; 2],
    pub confidence: f32,
    pub aleatoric: f32,
    pub epistemic: f32,
    /// What the sub-pixel refinement did to this match ([`Refinement::NOT_RUN`] when it did
    /// not run).
    pub refine: Refinement,
}

pub use crate::refine::Refinement;

/// The matcher: the resolved weights of a [`Model`] (borrowed from the blob, lifetime `'m`)
/// and a caller-provided arena (lifetime `'a`), planned for one frame size.
pub struct Matcher<'m, 'a> {
    plan: ArenaPlan,
    arena: &'a mut [f32],
    backbone: Backbone<'m>,
    fusion: Fusion<'m>,
    attention: CoarseAttention<'m>,
    matching: CoarseMatching,
    head: EvidentialHead<'m>,
    quantile_a: f64,
    quantile_e: f64,
    has_keyframe: bool,
}

impl<'m, 'a> Matcher<'m, 'a> {
    /// Checks the model's options, the frame size and the arena (size and alignment), and
    /// resolves every weight. Nothing is computed; after this only frames are checked.
    pub fn new(
        model: &Model<'m>,
        arena: &'a mut [u8],
        width: usize,
        height: usize,
    ) -> Result<Self, Error> {
        let cfg = model.config();
        let unsupported = |what| Err(Error::Unsupported { what });
        if cfg.input != InputMode::Gray255 {
            return unsupported("input rgb_imagenet (frames are 8-bit gray)");
        }
        if cfg.match_mode != MatchMode::Mnn {
            return unsupported("match_mode topk");
        }
        if cfg.fine_input != FineInput::Fused {
            return unsupported("fine_input fused_plus_coarse");
        }
        if cfg.bidirectional {
            return unsupported("bidirectional");
        }
        if cfg.residual_bn_relu {
            return unsupported("residual_bn_relu");
        }
        let plan = ArenaPlan::new(cfg, width, height)?;
        if arena.len() < plan.bytes() {
            return Err(Error::ArenaTooSmall {
                needed: plan.bytes(),
                got: arena.len(),
            });
        }
        let address_mod_4 = arena.as_ptr() as usize % 4;
        let arena = cast::f32_slice_mut(&mut arena[..plan.bytes()])
            .ok_or(Error::ArenaMisaligned { address_mod_4 })?;
        Ok(Matcher {
            plan,
            arena,
            backbone: Backbone::new(model, width, height)?,
            fusion: Fusion::new(model)?,
            attention: CoarseAttention::new(model)?,
            matching: CoarseMatching::new(cfg),
            head: EvidentialHead::new(model)?,
            quantile_a: cfg.quantile_a,
            quantile_e: cfg.quantile_e,
            has_keyframe: false,
        })
    }

    /// The arena plan in use.
    pub fn plan(&self) -> &ArenaPlan {
        &self.plan
    }

    /// Most matches one pair can give (the number of coarse cells): an `out` this long never
    /// overflows.
    pub fn max_matches(&self) -> usize {
        self.plan.n8
    }

    /// The uncertainty filter's quantiles (the model's `quantile_a`, `quantile_e` until
    /// changed). `1.0, 1.0` keeps every match with finite uncertainties: the way to filter
    /// after the refinement instead ([`crate::pipeline::filter::filter_matches`]).
    /// `Unsupported` outside `[0, 1]` or NaN.
    pub fn set_quantiles(&mut self, quantile_a: f64, quantile_e: f64) -> Result<(), Error> {
        crate::pipeline::filter::check_quantiles(quantile_a, quantile_e)?;
        self.quantile_a = quantile_a;
        self.quantile_e = quantile_e;
        Ok(())
    }

    /// The coarse threshold: a mutual nearest neighbour becomes a match when its dual-softmax
    /// probability exceeds `threshold.at(cells)` (the model's `tau_c` and `tau_c_cells` until
    /// changed; [`CoarseThreshold`]). `Unsupported` unless [`CoarseThreshold::check`] passes.
    pub fn set_coarse_threshold(&mut self, threshold: CoarseThreshold) -> Result<(), Error> {
        self.matching.set_threshold(threshold.check()?);
        Ok(())
    }

    /// The coarse threshold in use.
    pub fn coarse_threshold(&self) -> CoarseThreshold {
        self.matching.threshold()
    }

    /// Matches frame `a` to frame `b`; writes the filtered matches to `out` and returns their
    /// number. Reuses the keyframe's storage: call [`Matcher::set_keyframe`] again afterwards.
    pub fn match_pair(
        &mut self,
        a: &Frame<'_>,
        b: &Frame<'_>,
        out: &mut [Match],
    ) -> Result<usize, Error> {
        self.match_pair_traced(a, b, out, &mut ())
    }

    /// [`Matcher::match_pair`] reporting stages and tensors to `tr`.
    pub fn match_pair_traced(
        &mut self,
        a: &Frame<'_>,
        b: &Frame<'_>,
        out: &mut [Match],
        tr: &mut impl Trace,
    ) -> Result<usize, Error> {
        a.check(self.plan.width, self.plan.height)?;
        b.check(self.plan.width, self.plan.height)?;
        self.has_keyframe = false;
        self.features(a, 0, tr)?;
        self.features(b, 1, tr)?;
        self.match_features(false, out, tr)
    }

    /// Computes and keeps the backbone and fusion features of keyframe `k`.
    pub fn set_keyframe(&mut self, k: &Frame<'_>) -> Result<(), Error> {
        self.set_keyframe_traced(k, &mut ())
    }

    /// [`Matcher::set_keyframe`] reporting to `tr`.
    pub fn set_keyframe_traced(&mut self, k: &Frame<'_>, tr: &mut impl Trace) -> Result<(), Error> {
        k.check(self.plan.width, self.plan.height)?;
        self.has_keyframe = false;
        self.features(k, 0, tr)?;
        self.has_keyframe = true;
        Ok(())
    }

    /// Matches the keyframe (as A) to `f` (as B) without recomputing the keyframe's backbone.
    pub fn match_to_keyframe(&mut self, f: &Frame<'_>, out: &mut [Match]) -> Result<usize, Error> {
        self.match_to_keyframe_traced(f, out, &mut ())
    }

    /// [`Matcher::match_to_keyframe`] reporting to `tr`.
    pub fn match_to_keyframe_traced(
        &mut self,
        f: &Frame<'_>,
        out: &mut [Match],
        tr: &mut impl Trace,
    ) -> Result<usize, Error> {
        if !self.has_keyframe {
            return Err(Error::NoKeyframe);
        }
        f.check(self.plan.width, self.plan.height)?;
        self.features(f, 1, tr)?;
        self.match_features(true, out, tr)
    }

    /// Backbone and fusion of one image into the persistent regions of `side` (0 = A, 1 = B).
    fn features(
        &mut self,
        frame: &Frame<'_>,
        side: usize,
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        let p = self.plan;
        tr.stage(Stage::Backbone);
        let [feat8, fine, rings, last_row, p2, p4, tmp] = carve(
            self.arena,
            [
                p.feat8[side],
                p.fine[side],
                p.rings,
                p.last_row,
                p.p2,
                p.p4,
                p.fusion_tmp,
            ],
        )?;
        let mut out = BackboneOut { feat8, p2, p4 };
        self.backbone
            .run(frame, side, rings, last_row, &mut out, tr)?;
        tr.stage(Stage::Fusion);
        self.fusion
            .run(out.p2, out.p4, out.feat8, fine, tmp, p.h8, p.w8, side, tr);
        Ok(())
    }

    /// Attention, matching, head and filter on the features in the persistent regions (A from
    /// a copy when `keep_a`, so that the keyframe stays as it is).
    fn match_features(
        &mut self,
        keep_a: bool,
        out: &mut [Match],
        tr: &mut impl Trace,
    ) -> Result<usize, Error> {
        let p = self.plan;
        let xa_region = if keep_a {
            let [src, dst] = carve(self.arena, [p.feat8[0], p.key_copy])?;
            dst.copy_from_slice(src);
            p.key_copy
        } else {
            p.feat8[0]
        };
        tr.stage(Stage::CoarseAttention);
        {
            let [xa, xb, attn] = carve(self.arena, [xa_region, p.feat8[1], p.attn])?;
            self.attention.run(xa, xb, p.h8, p.w8, attn, tr)?;
        }
        tr.stage(Stage::CoarseMatching);
        let [xa, xb, fine_a, fine_b, stats, coarse, head_tmp, sort_tmp] = carve(
            self.arena,
            [
                xa_region, p.feat8[1], p.fine[0], p.fine[1], p.stats, p.coarse, p.head_tmp,
                p.sort_tmp,
            ],
        )?;
        let n = self.matching.run(xa, xb, p.h8, p.w8, stats, coarse, tr)?;
        tr.stage(Stage::EvidentialHead);
        self.head.run(fine_a, fine_b, coarse, n, head_tmp, tr)?;
        tr.stage(Stage::Filter);
        let kept = filter::filter(
            coarse,
            n,
            p.w8,
            self.quantile_a,
            self.quantile_e,
            sort_tmp,
            out,
            tr,
        )?;
        tr.stage(Stage::Done);
        Ok(kept)
    }
}
