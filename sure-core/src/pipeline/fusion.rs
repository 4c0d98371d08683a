//! Spatial fusion to 1/8 (paper eq. 4), per coarse cell:
//! `F_fused = relu(merge(concat(proj2(p2), proj4(p4), proj8(F(1/8)))))`,
//! `F_f = F_fused + residual(p2)`, with `p2 = avgpool4(F(1/2))` and `p4 = avgpool2(F(1/4))`
//! pooled by the backbone as the rows passed. Reads F(1/8) from before the attention.

use crate::blob::Model;
use crate::error::Error;
use crate::pipeline::trace::Trace;
use crate::quantized::fusion::FloatFusion;
use crate::quantized::Resolver;

/// The reference's fusion: the quantized matcher's float fusion ([`FloatFusion`]`<f32>`, one
/// implementation for f32 and f16 weights).
pub struct Fusion<'w>(FloatFusion<'w, f32>);

impl<'w> Fusion<'w> {
    pub fn new(model: &Model<'w>) -> Result<Self, Error> {
        Ok(Fusion(FloatFusion::new(&Resolver { model })?))
    }

    /// `fine` `[N8][c_f]` from `p2` `[N8][c2]`, `p4` `[N8][c4]`, `feat8` `[N8][d]`;
    /// `tmp` holds `5 c_f`. Traces `fused` and `fine` (`[c_f, H8, W8]`).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        p2: &[f32],
        p4: &[f32],
        feat8: &[f32],
        fine: &mut [f32],
        tmp: &mut [f32],
        h8: usize,
        w8: usize,
        side: usize,
        tr: &mut impl Trace,
    ) {
        self.0.run(p2, p4, feat8, fine, tmp, (h8, w8, side), tr)
    }
}
