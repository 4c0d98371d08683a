//! RepVGG backbone (fused: one 3x3 conv + bias + ReLU per block), streamed row by row.
//!
//! Each block owns a ring of its last three input rows (`[3][c_in][w_in]`). The rows travel
//! depth first: as soon as a block has the rows one output row needs, it computes that row
//! straight into the next block's ring and the next block runs before the current one goes on,
//! so no full-resolution map is ever stored. Taps on the way: F(1/2) (the last block of stage 1)
//! and F(1/4) (stage 2) are average-pooled to 1/8 as they pass (`p2`, `p4`); F(1/8) (stage 3)
//! is written as tokens `[N8][d]`.

use crate::blob::Model;
use crate::error::Error;
use crate::pipeline::trace::Trace;
use crate::pipeline::Frame;
use crate::quantized::backbone::FloatBackbone;
use crate::quantized::Resolver;

/// The reference's backbone: the quantized matcher's float backbone
/// ([`FloatBackbone`]`<f32>`, one implementation for f32 and f16 weights, whose row driver the
/// int8 backbone shares).
pub struct Backbone<'w> {
    inner: FloatBackbone<'w, f32>,
    /// Frame width: the first block's three input rows, the head of the `rings` region.
    width: usize,
}

/// Output regions of one image's backbone run.
pub struct BackboneOut<'o> {
    /// `[N8][d]` F(1/8) tokens.
    pub feat8: &'o mut [f32],
    /// `[N8][C(1/2)]` avgpool4(F(1/2)).
    pub p2: &'o mut [f32],
    /// `[N8][C(1/4)]` avgpool2(F(1/4)).
    pub p4: &'o mut [f32],
}

impl<'w> Backbone<'w> {
    pub fn new(model: &Model<'w>, width: usize, height: usize) -> Result<Self, Error> {
        let mut inner = FloatBackbone::EMPTY;
        inner.init(&Resolver { model }, width, height)?;
        Ok(Backbone { inner, width })
    }

    /// Runs the backbone on `frame`: `rings` (`arena::rings_len`: the first block's
    /// `[3][W]` scratch, then the rings of the others) and `last_row` (`[d][W8]`) are scratch;
    /// the results go to `out`. Traces `feat_2`, `feat_4`, `feat_8` row by row.
    pub fn run(
        &self,
        frame: &Frame<'_>,
        side: usize,
        rings: &mut [f32],
        last_row: &mut [f32],
        out: &mut BackboneOut<'_>,
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        if rings.len() < 3 * self.width {
            return Err(Error::Internal { code: 10 });
        }
        let (tmp, rings) = rings.split_at_mut(3 * self.width);
        self.inner.run(
            frame, side, rings, last_row, tmp, out.feat8, out.p2, out.p4, tr,
        )
    }
}
