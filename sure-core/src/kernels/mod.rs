//! Kernels, one folder per op.
//!
//! Each op folder holds `reference.rs` (the plain f32 kernel that equals PyTorch; every
//! optimized variant is tested against it) and `tests.rs`. Optimized or quantized variants sit
//! beside the reference as `f16.rs`, `i8.rs`, `i8_dsp.rs`, with the same argument order, so a
//! reviewer can diff them. Kernels check nothing: the callers (the pipeline, which took its
//! sizes from the checked arena plan) pass slices of the documented lengths.
//!
//! Layouts: a *row* is `[c][w]` (channel-major within one image row); a *token map* is
//! `[h][w][c]` (row-major cells, channels innermost), the layout of the coarse features.

pub mod conv3x3;
pub mod linear;
pub mod norm;
pub mod pool;
pub mod quantile;
pub mod similarity;
pub mod softmax;
