//! Observing the pipeline: stage boundaries (for timing) and intermediate tensors (for golden
//! tests). Names are the keys of `SureModel.forward` in `tools/sure_ref/model.py`.

/// A stage of Section III.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Stage {
    Backbone,
    Fusion,
    CoarseAttention,
    CoarseMatching,
    EvidentialHead,
    Filter,
    Done,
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

/// Receives stage boundaries and tensors; both methods default to doing nothing, and `()`
/// traces nothing (the compiler removes the calls).
pub trait Trace {
    /// Called when `stage` starts (`Stage::Done` after the filter).
    fn stage(&mut self, _stage: Stage) {}
    /// Called with the tensor `name` (or a piece of it).
    fn tensor(&mut self, _name: &str, _data: TraceData<'_>) {}
    /// Whether `tensor` wants data (lets the pipeline skip work done only for tracing).
    fn wants_tensors(&self) -> bool {
        true
    }
}

impl Trace for () {
    fn wants_tensors(&self) -> bool {
        false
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
