//! Coarse attention on F(1/8): E-LoFTR's aggregated attention layers
//! (`AggregatedAttentionLayer` in `tools/sure_ref/model.py`).
//!
//! One layer updates `x` `[N8][d]` from `source` `[N8][d]`:
//! `q0 = norm1(dwconv_agg(x))`, `kv0 = norm1(maxpool_agg(source))` on the reduced grid;
//! `q = Wq q0`, `k = Wk kv0`, `v = Wv kv0` (RoPE on q and k in self layers); per head
//! `softmax(q.k / sqrt(d_head)) v` (or the cosine form); `m = Wmerge o`; then per cell
//! `x += norm2(W2 leaky_relu(W1 [x, up(m)]))` with `up` the bilinear `agg`-times upsampling.
//! Self layers update A from A and B from B; cross layers update A from B, then B from the
//! updated A (as E-LoFTR).

use crate::blob::Model;
use crate::error::Error;
use crate::pipeline::trace::Trace;
use crate::quantized::coarse_attention::{FloatAttention, FloatScratch};

/// The reference's attention: the quantized matcher's float layers
/// ([`FloatAttention`]`<f32>`, one implementation for f32 and f16 weights) with libm's RoPE
/// angles, run on the reference arena's `attn` region.
pub struct CoarseAttention<'w> {
    inner: FloatAttention<'w, f32>,
    d: usize,
    agg: usize,
}

impl<'w> CoarseAttention<'w> {
    pub fn new(model: &Model<'w>) -> Result<Self, Error> {
        let cfg = model.config();
        Ok(CoarseAttention {
            inner: FloatAttention::reference(model)?,
            d: cfg.d_model,
            agg: cfg.agg_size,
        })
    }

    /// Runs every layer on `xa`, `xb` (`[h8][w8][d]` each, updated in place); `attn` is the
    /// scratch region (`arena::attn_len`). Traces `coarse_{a,b}_{l}` after each layer.
    pub fn run(
        &self,
        xa: &mut [f32],
        xb: &mut [f32],
        h8: usize,
        w8: usize,
        attn: &mut [f32],
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        let d = self.d;
        let nr = h8.div_ceil(self.agg) * w8.div_ceil(self.agg);
        if attn.len() < 5 * nr * d + nr + 7 * d {
            return Err(Error::Internal { code: 20 });
        }
        let (q, rest) = attn.split_at_mut(nr * d);
        let (k, rest) = rest.split_at_mut(nr * d);
        let (v, rest) = rest.split_at_mut(nr * d);
        let (stage, rest) = rest.split_at_mut(nr * d);
        let (msg, rest) = rest.split_at_mut(nr * d);
        let (scores, tok) = rest.split_at_mut(nr);
        let mut s = FloatScratch {
            q,
            k,
            v,
            stage,
            msg,
            scores,
            tok: &mut tok[..7 * d],
        };
        self.inner.run(xa, xb, h8, w8, &mut s, tr);
        Ok(())
    }
}
