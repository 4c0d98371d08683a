//! Observing a matcher, the reference one ([`crate::Matcher`]) and the quantized one
//! ([`crate::quantized::QuantMatcher`]) alike, through one trait, [`Trace`]: stage boundaries
//! (timing, the firmware's instruction counts per stage), intermediate tensors (golden tests;
//! names are the keys of `SureModel.forward` in `tools/sure_ref/model.py`) and the float
//! activations at every quantization site (calibration, fake quantization).

use crate::quantized::Site;

/// A stage of Section III, in the order the matchers run them, plus the refinement and the
/// end of the call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Stage {
    /// Backbone of one frame (RepVGG blocks, pooled F(1/2) and F(1/4)).
    Backbone,
    /// Multi-scale fusion of one frame (coarse tokens and fine features).
    Fusion,
    /// Coarse self/cross attention of the pair.
    CoarseAttention,
    /// Coarse matching (dual softmax, mutual nearest neighbours).
    CoarseMatching,
    /// Evidential head (sub-cell offset, u_a, u_e).
    EvidentialHead,
    /// Sub-pixel refinement of the B points (`refine`; the quantized matcher's
    /// refined keyframe mode).
    Refine,
    /// Uncertainty filter.
    Filter,
    /// Everything is done (the call returns next).
    Done,
}

impl Stage {
    /// Number of stages, [`Stage::Done`] included.
    pub const COUNT: usize = 8;

    /// Position in [`Stage`]'s order (0..[`Stage::COUNT`]).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Short lower-case name, the key of the firmware's log lines and of
    /// `budgets/instructions.toml` (`backbone`, `fusion`, `attention`, `matching`, `head`,
    /// `refine`, `filter`, `end`).
    pub const fn name(self) -> &'static str {
        match self {
            Stage::Backbone => "backbone",
            Stage::Fusion => "fusion",
            Stage::CoarseAttention => "attention",
            Stage::CoarseMatching => "matching",
            Stage::EvidentialHead => "head",
            Stage::Refine => "refine",
            Stage::Filter => "filter",
            Stage::Done => "end",
        }
    }
}

/// A traced tensor, or a piece of one; every layout says where its values sit in the PyTorch
/// tensor (batch dimension dropped).
#[derive(Clone, Copy, Debug)]
pub enum TraceData<'t> {
    /// Row `y` of a `[c, h, w]` map, as `[c][w]`.
    ChwRow {
        c: usize,
        h: usize,
        w: usize,
        y: usize,
        data: &'t [f32],
    },
    /// Token `t` (cell `t = row * w + col`) of a `[c, h, w]` map, as `[c]`.
    Token {
        h: usize,
        w: usize,
        c: usize,
        t: usize,
        data: &'t [f32],
    },
    /// A whole map stored as tokens `[h][w][c]` (PyTorch: `[c, h, w]`).
    Hwc {
        h: usize,
        w: usize,
        c: usize,
        data: &'t [f32],
    },
    /// Row `i` of an `[n, m]` matrix.
    MatRow {
        n: usize,
        m: usize,
        i: usize,
        data: &'t [f32],
    },
    /// A whole 1-D tensor.
    Vector { data: &'t [f32] },
    /// Row `k` of a per-match tensor `[M, data.len()]` (M is known when the stage ends).
    MatchRow { k: usize, data: &'t [f32] },
}

/// Receives stage boundaries, tensors and quantization-site activations; every method
/// defaults to doing nothing (and the `wants_*` to `false`), `()` traces nothing (the
/// compiler removes the calls), and a closure `FnMut(Stage)` hears the stages.
///
/// Who reports what: the reference matcher reports stages and tensors; the quantized
/// matcher's int8 network reports every stage as it begins, its f32 and f16 networks the
/// filter and the end (their stages run in one call of the float driver) and the activations
/// at every [`Site`].
pub trait Trace {
    /// Called when `stage` starts ([`Stage::Done`] at the end of the call).
    fn stage(&mut self, _stage: Stage) {}
    /// Called with the tensor `name` (or a piece of it).
    fn tensor(&mut self, _name: &str, _data: TraceData<'_>) {}
    /// Whether `tensor` wants data (lets the pipeline skip work done only for tracing).
    fn wants_tensors(&self) -> bool {
        false
    }
    /// Called with a piece (a row, a token) of the f32 activations at `site`, right after they
    /// are computed and before anything reads them: calibration records them, and a
    /// sensitivity study may change them (fake quantization).
    fn observe(&mut self, _site: Site, _values: &mut [f32]) {}
    /// Whether `observe` wants data.
    fn wants_sites(&self) -> bool {
        false
    }
}

impl Trace for () {}

impl<F: FnMut(Stage)> Trace for F {
    fn stage(&mut self, stage: Stage) {
        self(stage)
    }
}

/// `"{base}_{side}"` or `"{base}_{side}_{index}"` without allocation.
pub(crate) fn name(base: &str, side: Option<usize>, index: Option<usize>) -> crate::blob::NameBuf {
    use core::fmt::Write;
    let mut n = crate::blob::NameBuf::new();
    let _ = n.write_str(base);
    if let Some(s) = side {
        let _ = n.write_str(if s == 0 { "_a" } else { "_b" });
    }
    if let Some(i) = index {
        let _ = write!(n, "_{i}");
    }
    n
}
