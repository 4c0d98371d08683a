//! Kernels, one folder per op.
//!
//! Each op folder holds `reference.rs` (the plain f32 kernel that equals PyTorch, generic over
//! its weights' [`Weight`] type, f32 or f16; every
//! optimized variant is tested against it) and `tests.rs`. Optimized or quantized variants sit
//! beside the reference as `i8.rs`, `i8_dsp.rs`, with the same argument order, so a
//! reviewer can diff them. Kernels check nothing: the callers (the pipeline, which took its
//! sizes from the checked arena plan) pass slices of the documented lengths.
//!
//! Layouts: a *row* is `[c][w]` (channel-major within one image row); a *token map* is
//! `[h][w][c]` (row-major cells, channels innermost), the layout of the coarse features.

/// A weight element of the float kernels: f32, or IEEE half (`half::f16`), converted exactly to
/// f32 where a kernel reads it. Activations and arithmetic are f32 either way (the `_f32` of the
/// float kernels' names), in the same order, so the f16 path is the f32 path on rounded weights
/// bit for bit.
pub trait Weight: Copy + 'static {
    /// The value as f32 (exact for both).
    fn f32(self) -> f32;
}

impl Weight for f32 {
    #[inline(always)]
    fn f32(self) -> f32 {
        self
    }
}

impl Weight for half::f16 {
    #[inline(always)]
    fn f32(self) -> f32 {
        self.to_f32()
    }
}

pub mod conv3x3;
pub mod linear;
pub mod norm;
pub mod pool;
pub mod quantile;
pub mod similarity;
pub mod softmax;
