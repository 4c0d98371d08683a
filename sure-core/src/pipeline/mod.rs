//! The SURE pipeline (paper section III): the f32 reference [`Matcher`], and the stages the
//! float and int8 networks share: [`coarse_matching`] (the float dual softmax and mutual
//! nearest neighbours), [`filter`], [`trace`]. The network's float stages (backbone → fusion
//! → coarse attention → evidential head) are one implementation for f32 and f16 weights, in
//! [`crate::quantized`] (`FloatBackbone`, `FloatFusion`, `FloatAttention`, `FloatHead`),
//! beside their int8 twins.

pub mod coarse_matching;
pub mod consistency;
pub mod filter;
pub mod trace;

use crate::blob::{Model, TensorKey, TensorKind};
use crate::error::Error;
use crate::quantized::{Precision, QuantMatcher};
pub use coarse_matching::CoarseThreshold;
pub use trace::{Stage, Trace, TraceData};

/// Side of a coarse cell in model-input pixels (the backbone's 1/8 grid): the unit of the
/// uncertainties, cells², is this squared.
pub const CELL_PX: f32 = 8.0;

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
/// refinement's own covariance, see that module), and `refine` records what it did. The
/// network's own `u_a`, `u_e` for its own point stay in `net_aleatoric`, `net_epistemic` (the
/// filter sets both pairs alike; nothing in sure-core reads the network's pair afterwards: it
/// is there for reports and the host's network-only output). One record for the firmware and
/// the host (`sure-host` uses this type), 40 bytes, plain data.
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
    /// The network's `u_a` for its own point (cells²), whatever later steps do to `aleatoric`.
    pub net_aleatoric: f32,
    /// The network's `u_e` for its own point.
    pub net_epistemic: f32,
}

impl Match {
    /// A variance in cells² as a standard deviation in pixels of the frame the matcher saw:
    /// `8 sqrt(u)` (0 for a negative `u`; NaN, an unknown uncertainty, stays NaN).
    pub fn sigma_px(u: f32) -> f32 {
        if u.is_nan() {
            return f32::NAN;
        }
        8.0 * crate::math::sqrt(u.max(0.0))
    }
}

pub use crate::refine::Refinement;

/// The f32 reference matcher: the quantized matcher's float network on an f32 blob
/// ([`QuantMatcher`], `Precision::F32`; one float stack for the reference, the calibration and
/// f16 models), with libm's RoPE angles (as PyTorch; the quantized float path takes
/// `math::sin_cos_f32`, the values its int8 twin uses), reporting every stage and the
/// goldens' tensors to a [`Trace`]. The weights are borrowed from the blob (lifetime `'m`), the
/// arena from the caller (lifetime `'a`, [`crate::arena_bytes`] bytes), planned for one frame
/// size. Its methods are the quantized matcher's, through `Deref`.
pub struct Matcher<'m, 'a>(QuantMatcher<'m, 'a>);

impl<'m, 'a> Matcher<'m, 'a> {
    /// Checks the model's options, the frame size and the arena (size and alignment), and
    /// resolves every weight (an f32 blob: `WeightDtype` otherwise). Nothing is computed;
    /// after this only frames are checked.
    pub fn new(
        model: &Model<'m>,
        arena: &'a mut [u8],
        width: usize,
        height: usize,
    ) -> Result<Self, Error> {
        let q = QuantMatcher::new(model, arena, width, height)?;
        if q.precision() != Precision::F32 {
            return Err(Error::WeightDtype {
                key: TensorKey::new(TensorKind::BackboneWeight, 0, 0),
            });
        }
        let mut m = Matcher(q);
        m.0.use_libm_rope();
        Ok(m)
    }
}

/// Every other method is the quantized matcher's ([`QuantMatcher::match_pair`],
/// [`QuantMatcher::set_keyframe`], [`QuantMatcher::set_quantiles`], ...): the reference adds
/// only its checks in [`Matcher::new`] (an f32 blob) and libm's RoPE.
impl<'m, 'a> core::ops::Deref for Matcher<'m, 'a> {
    type Target = QuantMatcher<'m, 'a>;
    fn deref(&self) -> &QuantMatcher<'m, 'a> {
        &self.0
    }
}

impl<'m, 'a> core::ops::DerefMut for Matcher<'m, 'a> {
    fn deref_mut(&mut self) -> &mut QuantMatcher<'m, 'a> {
        &mut self.0
    }
}
