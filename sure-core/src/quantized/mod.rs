//! The quantized matcher: int8 models (integer kernels with documented f32 islands, see
//! [`crate::quant`]) and f16 models (f16 weights, f32 activations and accumulation), plus the
//! same network with f32 weights, which the host's calibration runs with a [`Trace`] to
//! record every activation that the int8 path quantizes.
//!
//! The stages (paper section III), each with its float form (f32 and f16 weights; the f32
//! reference [`crate::pipeline::Matcher`] runs it too) and its int8 form:
//! [`backbone`] → [`fusion`] → [`coarse_attention`] → [`coarse_matching`] (the float one is
//! [`crate::pipeline::coarse_matching`]) → [`evidential_head`] → filter
//! ([`crate::pipeline::filter`], on the f32 match records every precision produces).
//!
//! [`QuantMatcher::new`] looks at the dtype of `backbone.stage0.0.weight` (`I8`, `F16` or
//! `F32`), checks and resolves every weight and quantization tensor once; `match_pair` then
//! checks only the frames. Nothing allocates: the caller passes an arena of
//! [`quant_arena_bytes`] bytes.
//!
//! Cargo features `f32` and `f16` (default on) build the float paths into the dispatcher; the
//! firmware turns them off and links the int8 path alone. Without them the float stages'
//! code is still compiled (and type-checked) but never instantiated, hence the `allow` below.
#![cfg_attr(
    not(any(feature = "f32", feature = "f16")),
    allow(dead_code, unused_variables, unused_imports)
)]

pub mod arena;
pub mod backbone;
pub mod coarse_attention;
pub mod coarse_matching;
mod driver;
pub mod evidential_head;
pub mod fusion;
mod keyframe;
pub mod sites;
mod weights;

#[cfg(feature = "f16")]
use half::f16;

use crate::arena::carve_regions;
use crate::blob::{DType, Model, TensorKey, TensorKind};
use crate::config::{FineInput, HeadAct, InputMode, MatchMode};
use crate::error::Error;
pub use crate::pipeline::trace::{Stage, Trace};
use crate::pipeline::{filter::filter, CoarseThreshold, Frame, Match};
pub use arena::{quant_arena_bytes, QuantPlan};
#[cfg(any(feature = "f32", feature = "f16"))]
use driver::run_float;
use driver::run_int8;
pub use sites::Site;
pub use weights::FloatWeight;
pub(crate) use weights::{QWeight, Resolver};

/// Numeric form of a model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Precision {
    /// f32 weights and activations (the calibration run of the host).
    F32,
    /// f16 weights, f32 activations and accumulation.
    F16,
    /// int8 weights and activations, int32 accumulation.
    I8,
}

impl Precision {
    /// The precision of `model` (the dtype of its first backbone weight).
    pub fn of(model: &Model<'_>) -> Result<Precision, Error> {
        let key = TensorKey::new(TensorKind::BackboneWeight, 0, 0);
        let t = model.require(key)?;
        match t.dtype {
            DType::F32 => Ok(Precision::F32),
            DType::F16 => Ok(Precision::F16),
            DType::I8 => Ok(Precision::I8),
            DType::I32 => Err(Error::WeightDtype { key }),
        }
    }

    /// Bytes per activation in the arena.
    pub const fn act_bytes(self) -> usize {
        match self {
            Precision::I8 => 1,
            _ => 4,
        }
    }
}

/// An f32 or f16 blob in a sure-core built without that feature (the firmware links the int8
/// path alone).
#[cfg(not(all(feature = "f32", feature = "f16")))]
const NOT_BUILT: Error = Error::Unsupported {
    what: "f32/f16 blob: this sure-core is built without the `f32`/`f16` feature (int8 only)",
};

/// The resolved network of one precision (held by value: `sure-core` does not allocate, and
/// a matcher holds exactly one). Resolved in place ([`Net::resolve`]): the int8 network is
/// 11.7 KB on a 32-bit target, and every by-value move of it during construction used to cost
/// that much stack again.
#[allow(clippy::large_enum_variant)]
enum Net<'m> {
    #[cfg(feature = "f32")]
    F32(FloatNet<'m, f32>),
    #[cfg(feature = "f16")]
    F16(FloatNet<'m, f16>),
    I8(Int8Net<'m>),
}

#[cfg(any(feature = "f32", feature = "f16"))]
struct FloatNet<'m, W: FloatWeight> {
    backbone: backbone::FloatBackbone<'m, W>,
    fusion: fusion::FloatFusion<'m, W>,
    attention: coarse_attention::FloatAttention<'m, W>,
    head: evidential_head::FloatHead<'m, W>,
}

struct Int8Net<'m> {
    backbone: backbone::Int8Backbone<'m>,
    fusion: fusion::Int8Fusion<'m>,
    attention: coarse_attention::Int8Attention<'m>,
    matching: coarse_matching::Int8Matching,
    head: evidential_head::Int8Head<'m>,
}

impl<'m> Int8Net<'m> {
    /// Nothing resolved yet. Built at run time (the tables by loops), not from a constant:
    /// as a `const` the 11.6 KB empty network was an image in flash.
    #[inline(always)]
    fn empty() -> Int8Net<'m> {
        Int8Net {
            backbone: backbone::Int8Backbone::empty(),
            fusion: fusion::Int8Fusion::EMPTY,
            attention: coarse_attention::Int8Attention::empty(),
            matching: coarse_matching::Int8Matching::EMPTY,
            head: evidential_head::Int8Head::EMPTY,
        }
    }
}

impl<'m> Net<'m> {
    /// Resolves the network of `precision` for `width x height` frames into `self`, in place,
    /// part by part (no temporary of the network's size).
    // An int8-only build (the firmware's) has one variant: its `if let`s always match.
    #[allow(irrefutable_let_patterns)]
    fn resolve(
        &mut self,
        r: &Resolver<'_, 'm>,
        precision: Precision,
        width: usize,
        height: usize,
    ) -> Result<(), Error> {
        match precision {
            #[cfg(not(feature = "f32"))]
            Precision::F32 => return Err(NOT_BUILT),
            #[cfg(not(feature = "f16"))]
            Precision::F16 => return Err(NOT_BUILT),
            #[cfg(feature = "f32")]
            Precision::F32 => {
                *self = Net::F32(FloatNet::EMPTY);
                if let Net::F32(net) = self {
                    net.init(r, width, height)?;
                }
            }
            #[cfg(feature = "f16")]
            Precision::F16 => {
                *self = Net::F16(FloatNet::EMPTY);
                if let Net::F16(net) = self {
                    net.init(r, width, height)?;
                }
            }
            Precision::I8 => {
                let cfg = r.model.config();
                let scales = r.act_scales()?;
                // `new_in` made `self` an empty int8 network (an f32 or f16 one is replaced).
                if !matches!(self, Net::I8(_)) {
                    *self = Net::I8(Int8Net::empty());
                }
                if let Net::I8(net) = self {
                    net.backbone.init(r, width, height)?;
                    net.fusion = fusion::Int8Fusion::new(r)?;
                    net.attention.init(r, scales)?;
                    net.matching = coarse_matching::Int8Matching::new(cfg, scales);
                    net.head = evidential_head::Int8Head::new(r, scales)?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(any(feature = "f32", feature = "f16"))]
impl<'m, W: FloatWeight> FloatNet<'m, W> {
    const EMPTY: FloatNet<'m, W> = FloatNet {
        backbone: backbone::FloatBackbone::EMPTY,
        fusion: fusion::FloatFusion::EMPTY,
        attention: coarse_attention::FloatAttention::EMPTY,
        head: evidential_head::FloatHead::EMPTY,
    };

    /// Resolves the float network into `self`, in place.
    fn init(&mut self, r: &Resolver<'_, 'm>, width: usize, height: usize) -> Result<(), Error> {
        self.backbone.init(r, width, height)?;
        self.fusion = fusion::FloatFusion::new(r)?;
        self.attention.init(r)?;
        self.head = evidential_head::FloatHead::new(r)?;
        Ok(())
    }
}

/// The quantized (int8 / f16) matcher, also running f32 blobs through the same stages.
pub struct QuantMatcher<'m, 'a> {
    plan: QuantPlan,
    /// The arena as words (4-byte aligned, checked in `new`), carved by the plan's byte spans.
    arena: &'a mut [u32],
    net: Net<'m>,
    precision: Precision,
    matching: crate::pipeline::coarse_matching::CoarseMatching,
    quantile_a: f64,
    quantile_e: f64,
    /// `feat8[A]`/`fine[A]` hold a keyframe ([`QuantMatcher::set_keyframe`]).
    has_keyframe: bool,
}

impl<'m, 'a> QuantMatcher<'m, 'a> {
    /// Checks the model (options, dtypes, quantization tensors), the frame size and the arena,
    /// and resolves every weight. The matcher is returned by value (11.7 KB for an int8 model
    /// on a 32-bit target); on a small stack use [`QuantMatcher::new_in`].
    pub fn new(
        model: &Model<'m>,
        arena: &'a mut [u8],
        width: usize,
        height: usize,
    ) -> Result<Self, Error> {
        let mut slot = None;
        Self::new_in(&mut slot, model, arena, width, height)?;
        slot.ok_or(Error::Internal { code: 108 })
    }

    /// [`QuantMatcher::new`] into caller-provided storage: the matcher is built in `slot`
    /// (a `static`, or a local of the caller's frame) without a by-value temporary of the
    /// resolved network, so construction needs little more stack than matching. On an error
    /// `slot` is `None`.
    pub fn new_in<'s>(
        slot: &'s mut Option<Self>,
        model: &Model<'m>,
        arena: &'a mut [u8],
        width: usize,
        height: usize,
    ) -> Result<&'s mut Self, Error> {
        *slot = None;
        let (plan, precision) = check_setup(model, arena, width, height)?;
        let cfg = model.config();
        let address_mod_4 = arena.as_ptr() as usize % 4;
        let arena = bytemuck::try_cast_slice_mut(&mut arena[..plan.bytes()])
            .map_err(|_| Error::ArenaMisaligned { address_mod_4 })?;
        *slot = Some(QuantMatcher {
            plan,
            arena,
            // Replaced by `resolve` (an unresolved network never leaves `new_in`).
            net: Net::I8(Int8Net::empty()),
            precision,
            matching: crate::pipeline::coarse_matching::CoarseMatching::new(cfg),
            quantile_a: cfg.quantile_a,
            quantile_e: cfg.quantile_e,
            has_keyframe: false,
        });
        let resolved = match slot {
            Some(m) => m.net.resolve(&Resolver { model }, precision, width, height),
            None => Err(Error::Internal { code: 108 }),
        };
        if let Err(e) = resolved {
            *slot = None;
            return Err(e);
        }
        slot.as_mut().ok_or(Error::Internal { code: 108 })
    }

    /// RoPE from libm's `cosf` / `sinf` in the float attention (the f32 reference matcher,
    /// [`crate::pipeline::Matcher`]).
    pub(crate) fn use_libm_rope(&mut self) {
        match &mut self.net {
            #[cfg(feature = "f32")]
            Net::F32(net) => net.attention.use_libm_rope(),
            #[cfg(feature = "f16")]
            Net::F16(net) => net.attention.use_libm_rope(),
            _ => {}
        }
    }

    /// The model's precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The arena plan.
    pub fn plan(&self) -> &QuantPlan {
        &self.plan
    }

    /// Most matches a pair can give.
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

    /// The uncertainty filter's quantiles `(quantile_a, quantile_e)`.
    pub fn quantiles(&self) -> (f64, f64) {
        (self.quantile_a, self.quantile_e)
    }

    /// The coarse threshold: a mutual nearest neighbour becomes a match when its dual-softmax
    /// probability exceeds `threshold.at(cells)` (the model's `tau_c` and `tau_c_cells` until
    /// changed; every precision). `Unsupported` unless [`CoarseThreshold::check`] passes.
    #[allow(irrefutable_let_patterns)] // one variant in an int8-only build
    pub fn set_coarse_threshold(&mut self, threshold: CoarseThreshold) -> Result<(), Error> {
        let threshold = threshold.check()?;
        self.matching.set_threshold(threshold);
        if let Net::I8(net) = &mut self.net {
            net.matching.set_threshold(threshold);
        }
        Ok(())
    }

    /// The coarse threshold in use.
    pub fn coarse_threshold(&self) -> CoarseThreshold {
        self.matching.threshold()
    }

    /// Matches `a` to `b`; writes the filtered matches to `out` and returns their number.
    /// Reuses the keyframe's storage: call [`QuantMatcher::set_keyframe`] again afterwards.
    pub fn match_pair(
        &mut self,
        a: &Frame<'_>,
        b: &Frame<'_>,
        out: &mut [Match],
    ) -> Result<usize, Error> {
        self.match_pair_traced(a, b, out, &mut ())
    }

    /// [`QuantMatcher::match_pair`] reporting to `tr` ([`Trace`]): an int8 model tells when
    /// each stage begins (backbone and fusion of A, then of B, attention, matching, head,
    /// filter, [`Stage::Done`]: `sure bench`'s per-stage times); f32 and f16 models report the
    /// f32 activations at every [`Site`] (calibration) and only the filter and the end of the
    /// stages (their stages run in one call of the float driver).
    pub fn match_pair_traced(
        &mut self,
        a: &Frame<'_>,
        b: &Frame<'_>,
        out: &mut [Match],
        tr: &mut impl Trace,
    ) -> Result<usize, Error> {
        check_frame(a, &self.plan)?;
        check_frame(b, &self.plan)?;
        self.has_keyframe = false;
        let n = match &self.net {
            #[cfg(feature = "f32")]
            Net::F32(net) => run_float(net, &self.plan, self.arena, &self.matching, a, b, tr)?,
            #[cfg(feature = "f16")]
            Net::F16(net) => run_float(net, &self.plan, self.arena, &self.matching, a, b, tr)?,
            Net::I8(net) => run_int8(net, &self.plan, self.arena, a, b, tr)?,
        };
        tr.stage(Stage::Filter);
        let p = self.plan;
        let [coarse, sort_tmp] = carve_regions(self.arena, [p.coarse, p.sort_tmp])?;
        let coarse = coarse.coarse();
        let sort_tmp = sort_tmp.f32();
        let kept = filter(
            coarse,
            n,
            p.w8,
            self.quantile_a,
            self.quantile_e,
            sort_tmp,
            out,
            tr,
        );
        tr.stage(Stage::Done);
        kept
    }
}

/// The checks of [`QuantMatcher::new`] before any weight is resolved: model options, frame
/// size, arena size and alignment. Returns the arena plan and the model's precision.
fn check_setup(
    model: &Model<'_>,
    arena: &[u8],
    width: usize,
    height: usize,
) -> Result<(QuantPlan, Precision), Error> {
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
    if cfg.bidirectional || cfg.residual_bn_relu {
        return unsupported("bidirectional / residual_bn_relu");
    }
    let precision = Precision::of(model)?;
    if precision == Precision::I8 && cfg.head_act != HeadAct::Relu {
        return unsupported("int8 head with GELU");
    }
    if precision == Precision::I8 {
        check_accumulators(model)?;
    }
    let plan = QuantPlan::new(cfg, width, height, precision.act_bytes())?;
    if precision == Precision::I8 && plan.nr > crate::quant::MAX_KEYS {
        return unsupported("int8 attention over more than 516 keys (frame too large)");
    }
    if arena.len() < plan.bytes() {
        return Err(Error::ArenaTooSmall {
            needed: plan.bytes(),
            got: arena.len(),
        });
    }
    let address_mod_4 = arena.as_ptr() as usize % 4;
    if address_mod_4 != 0 {
        return Err(Error::ArenaMisaligned { address_mod_4 });
    }
    Ok((plan, precision))
}

/// Proves from the blob alone that no int8 layer's int32 accumulator can overflow, for any
/// input: the int8 kernels sum `x * w` over `i8` or `u8` inputs (`|x| <= 255`) onto the i32
/// bias, so for each output channel `o` of every layer with an i32 `*.bias` and an i8
/// `*.weight`, `|bias[o]| + 255 * sum_i |w[o][i]| <= i32::MAX` is required (in i64). The
/// kernels then need no per-element check. A blob that fails gives
/// [`Error::AccumulatorOverflow`] naming the bias tensor and the channel.
pub fn check_accumulators(model: &Model<'_>) -> Result<(), Error> {
    use crate::blob::{DType, NameBuf};
    let n = model.n_tensors();
    for bi in 0..n {
        let Some(b) = model.tensor_at(bi) else {
            continue;
        };
        if b.dtype != DType::I32 {
            continue;
        }
        let Some(stem) = b.name.strip_suffix(".bias") else {
            continue;
        };
        let weight = (0..n).filter_map(|k| model.tensor_at(k)).find(|w| {
            w.dtype == DType::I8
                && w.name.len() == stem.len() + ".weight".len()
                && w.name.starts_with(stem)
                && w.name.ends_with(".weight")
        });
        let Some(w) = weight else {
            continue;
        };
        let n_out = b.numel();
        if n_out == 0 || w.numel() % n_out != 0 {
            continue; // the resolver refuses the shapes
        }
        let per = w.numel() / n_out;
        for (o, (bias, row)) in b
            .data
            .chunks_exact(4)
            .zip(w.data.chunks_exact(per))
            .enumerate()
        {
            let bias = i32::from_le_bytes([bias[0], bias[1], bias[2], bias[3]]) as i64;
            let sum: i64 = row.iter().map(|&v| (v as i8 as i64).abs()).sum();
            if bias.abs() + 255 * sum > i32::MAX as i64 {
                return Err(Error::AccumulatorOverflow {
                    tensor: NameBuf::from_str_lossy(b.name),
                    channel: o,
                });
            }
        }
    }
    Ok(())
}

fn check_frame(f: &Frame<'_>, p: &QuantPlan) -> Result<(), Error> {
    f.check(p.width, p.height)
}
