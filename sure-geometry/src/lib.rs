//! What a flight controller does with the matches: the motion between two frames, and how sure
//! it can be of it. `no_std`, no allocation: every function works on the caller's slices, with
//! fixed-size matrices on the stack, so the same code runs in the firmware (f32, on the
//! Cortex-M7's single-precision FPU) and on the host (f64, in `sure eval` and `sure match`).
//!
//! * [`homography`]: the planar model (downward-looking drones, far scenes): normalised DLT,
//!   seeded RANSAC scored by MSAC with local optimisation, Levenberg-Marquardt, each optionally
//!   weighted per match (inverse-variance weights from the matches' uncertainties), and the
//!   covariance of the result.
//!
//! * [`pose`]: the general model for calibrated cameras: the essential matrix by the
//!   normalised eight-point algorithm in the same seeded MSAC RANSAC with local optimisation,
//!   its decomposition with the cheirality check, Levenberg-Marquardt on the Sampson
//!   distances over rotation and translation direction, weighted, with the covariance.
//!
//! Linear algebra is nalgebra's (without std or alloc): one 8x8 Cholesky solve serves the DLT
//! (h33 = 1 on Hartley-normalised points) and Levenberg-Marquardt, and the covariance. The
//! float functions come from libm on every target, and Rust never fuses a multiply and an add,
//! so an f32 fit gives the same bits on the host as on the M7 (`tests/tests/firmware_match.rs`
//! checks that on every pair of the committed stream).
//!
//! Determinism: RANSAC draws its samples from [`SplitMix64`] seeded by the caller; the same
//! matches and seed give the same model on every run and machine.
#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]
// `!(x > bound)` is meant: it is true for NaN as well, which is how the solvers reject a
// non-finite pivot, determinant or residual in one comparison.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod homography;
pub mod pose;
mod real;
mod sampler;

pub use real::Real;
pub use sampler::SplitMix64;

/// A point `[x, y]` in pixels.
pub type Point<T> = [T; 2];

/// A 3x3 matrix, row-major; as a homography it maps `[x, y, 1]` of the source image to the
/// destination.
pub type Mat3<T> = [[T; 3]; 3];

/// Why no model came out. Small and `Copy`, for firmware logs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// Fewer correspondences than the model needs.
    TooFew {
        /// Correspondences given (or selected).
        got: usize,
        /// The model's minimum.
        needed: usize,
    },
    /// The slices do not have one entry per correspondence.
    LengthMismatch {
        /// `src.len()`.
        src: usize,
        /// The length that differs (`dst`, the weights or the inlier mask).
        other: usize,
    },
    /// A coordinate or weight is NaN or infinite (or a weight is negative).
    NonFinite {
        /// Its correspondence.
        index: usize,
    },
    /// The points do not determine the model (all on a line, coincident, or a singular
    /// system).
    Degenerate,
    /// No hypothesis had the model's minimum of inliers (for a pose: in front of both
    /// cameras).
    NoModel,
    /// Camera intrinsics that are not finite, a focal length that is not positive, or a
    /// camera matrix with skew or a bottom row other than `[0, 0, 1]`.
    InvalidIntrinsics,
}

impl Error {
    /// A small number per variant (0 too few, 1 length mismatch, 2 non-finite, 3 degenerate,
    /// 4 no model, 5 invalid intrinsics), for results files and other binary records.
    pub fn code(&self) -> u32 {
        match self {
            Error::TooFew { .. } => 0,
            Error::LengthMismatch { .. } => 1,
            Error::NonFinite { .. } => 2,
            Error::Degenerate => 3,
            Error::NoModel => 4,
            Error::InvalidIntrinsics => 5,
        }
    }
}
