//! The float types the geometry runs in.

use nalgebra::RealField;

/// `f32` (the firmware) or `f64` (the host): nalgebra's `RealField` plus the few conversions
/// the algorithms need.
pub trait Real: RealField + Copy {
    /// `x` rounded to this type (for constants).
    fn c(x: f64) -> Self;
    /// This value as f64 (exact for both types).
    fn as_f64(self) -> f64;
    /// Neither NaN nor infinite.
    fn finite(self) -> bool;
    /// The smallest positive normal value: below it a pivot or determinant counts as zero.
    fn tiny() -> Self;
}

impl Real for f32 {
    fn c(x: f64) -> Self {
        x as f32
    }
    fn as_f64(self) -> f64 {
        f64::from(self)
    }
    fn finite(self) -> bool {
        self.is_finite()
    }
    fn tiny() -> Self {
        f32::MIN_POSITIVE
    }
}

impl Real for f64 {
    fn c(x: f64) -> Self {
        x
    }
    fn as_f64(self) -> f64 {
        self
    }
    fn finite(self) -> bool {
        self.is_finite()
    }
    fn tiny() -> Self {
        f64::MIN_POSITIVE
    }
}
