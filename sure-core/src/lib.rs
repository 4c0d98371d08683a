//! `sure-core`: the SURE feature matcher (Semi-dense Uncertainty-REfined matching) for
//! microcontrollers: `no_std`, no allocation, weights viewed in place from a `.sure` blob,
//! activations in one caller-provided arena planned by `const fn`s.
//!
//! The crate follows the paper's section III:
//!
//! 1. [`blob`]: the `.sure` model blob, parsed and checked once ([`Model::from_bytes`]).
//! 2. [`arena`]: the exact arena bytes for a config and frame size ([`arena_bytes`]) and the
//!    stage-by-stage plan.
//! 3. [`pipeline`]: backbone → fusion → coarse attention → coarse matching → evidential head →
//!    uncertainty filter, driven by [`Matcher`].
//! 4. [`kernels`]: the f32 reference kernels (one folder per op; optimized variants sit beside).
//!
//! ```no_run
//! # fn demo(blob: &'static [u8], a: &[u8], b: &[u8]) -> Result<(), sure_core::Error> {
//! use sure_core::{arena_bytes, Config, Frame, Match, Matcher, Model};
//! #[repr(align(16))]
//! struct Arena([u8; arena_bytes(&Config::TINY, 160, 120)]);
//! static mut ARENA: Arena = Arena([0; arena_bytes(&Config::TINY, 160, 120)]);
//! let model = Model::from_bytes(blob)?;
//! # let arena: &mut [u8] = &mut [];
//! let mut matcher = Matcher::new(&model, arena, 160, 120)?;
//! let mut out = [Match::default(); 300];
//! let n = matcher.match_pair(&Frame::new(a, 160, 120), &Frame::new(b, 160, 120), &mut out)?;
//! # let _ = n; Ok(()) }
//! ```
#![no_std]
#![deny(unsafe_code)]

// Unit tests run on the host and may use std (vectors, printing); the library never does.
#[cfg(test)]
#[macro_use]
extern crate std;

#[cfg(target_endian = "big")]
compile_error!("sure-core reads little-endian blobs in place and needs a little-endian target");

pub mod arena;
pub mod blob;
pub mod config;
pub mod error;
pub mod kernels;
pub mod math;
pub mod pipeline;
pub mod quant;
pub mod quantized;
pub mod refine;

pub use arena::arena_bytes;
pub use blob::{DType, Model, Tensor, TensorKey, TensorKind};
pub use config::Config;
pub use error::{BlobError, Error};
pub use pipeline::{CoarseThreshold, Frame, Match, Matcher, Stage, Trace, TraceData};
