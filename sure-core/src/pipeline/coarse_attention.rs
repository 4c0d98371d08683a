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

use crate::blob::{Model, TensorKey, TensorKind};
use crate::config::{AttentionMode, LayerType, MAX_LAYERS};
use crate::error::Error;
use crate::kernels::linear::{dot_f32, linear_f32};
use crate::kernels::norm::layer_norm_f32;
use crate::kernels::pool::{aggregate_dw_f32, bilinear_up_token_f32, max_pool_f32};
use crate::kernels::softmax::softmax_f32;
use crate::math;
use crate::pipeline::trace::{self, Trace, TraceData};

#[derive(Clone, Copy, Default)]
struct LayerWeights<'w> {
    /// `[d][agg][agg]` depth-wise aggregation.
    aggregate: &'w [f32],
    /// `[d][d]` each.
    q: &'w [f32],
    k: &'w [f32],
    v: &'w [f32],
    merge: &'w [f32],
    /// `[2d][2d]`, `[d][2d]`.
    mlp0: &'w [f32],
    mlp2: &'w [f32],
    /// `[d]` each.
    norm1_w: &'w [f32],
    norm1_b: &'w [f32],
    norm2_w: &'w [f32],
    norm2_b: &'w [f32],
    rope: bool,
    cross: bool,
}

/// Scratch of one layer (the `attn` arena region).
struct Scratch<'s> {
    /// `[Nr][d]` queries.
    q: &'s mut [f32],
    /// `[Nr][d]` keys, values.
    k: &'s mut [f32],
    v: &'s mut [f32],
    /// `[Nr][d]`: first the pooled source, then the merged message.
    msg: &'s mut [f32],
    /// `[Nr]` attention weights of one query and head.
    scores: &'s mut [f32],
    /// `[7 d]`: head outputs `[d]`, then per cell `[x, up(m)]` `[2d]`, hidden `[2d]`, out `[d]`
    /// (the upsampled message is written straight into the second half of the concatenation).
    tok: &'s mut [f32],
}

pub struct CoarseAttention<'w> {
    layers: [LayerWeights<'w>; MAX_LAYERS],
    n_layers: usize,
    d: usize,
    nhead: usize,
    agg: usize,
    attention: AttentionMode,
    cosine_scale: f32,
    slope: f32,
    eps: f32,
    rope_fp16: bool,
    /// `-ln(10000) / (d / 4)` as f32 (RoPE frequency step).
    rope_step: f32,
}

impl<'w> CoarseAttention<'w> {
    pub fn new(model: &Model<'w>) -> Result<Self, Error> {
        use TensorKind::*;
        let cfg = model.config();
        let mut layers = [LayerWeights::default(); MAX_LAYERS];
        for (l, lw) in layers.iter_mut().enumerate().take(cfg.n_layers) {
            let t = |kind| model.f32(TensorKey::new(kind, l, 0));
            let cross = cfg.layer_types[l] == LayerType::Cross;
            *lw = LayerWeights {
                aggregate: t(Aggregate)?,
                q: t(QProj)?,
                k: t(KProj)?,
                v: t(VProj)?,
                merge: t(Merge)?,
                mlp0: t(Mlp0)?,
                mlp2: t(Mlp2)?,
                norm1_w: t(Norm1Weight)?,
                norm1_b: t(Norm1Bias)?,
                norm2_w: t(Norm2Weight)?,
                norm2_b: t(Norm2Bias)?,
                rope: cfg.rope && !cross,
                cross,
            };
        }
        Ok(CoarseAttention {
            layers,
            n_layers: cfg.n_layers,
            d: cfg.d_model,
            nhead: cfg.nhead,
            agg: cfg.agg_size,
            attention: cfg.attention,
            cosine_scale: cfg.cosine_scale,
            slope: cfg.mlp_slope,
            eps: cfg.ln_eps,
            rope_fp16: cfg.rope_fp16,
            rope_step: (-libm::log(10000.0) / (cfg.d_model / 4) as f64) as f32,
        })
    }

    /// Runs every layer on `xa`, `xb` (`[h8][w8][d]` each, updated in place); `attn` is the
    /// scratch region (`arena::attn_len`). Traces `coarse_{a,b}_{l}` after each layer.
    #[allow(clippy::too_many_arguments)]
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
        let (hr, wr) = (h8.div_ceil(self.agg), w8.div_ceil(self.agg));
        let nr = hr * wr;
        if attn.len() < 4 * nr * d + nr + 7 * d {
            return Err(Error::Internal { code: 20 });
        }
        let (q, rest) = attn.split_at_mut(nr * d);
        let (k, rest) = rest.split_at_mut(nr * d);
        let (v, rest) = rest.split_at_mut(nr * d);
        let (msg, rest) = rest.split_at_mut(nr * d);
        let (scores, tok) = rest.split_at_mut(nr);
        let mut s = Scratch {
            q,
            k,
            v,
            msg,
            scores,
            tok: &mut tok[..7 * d],
        };
        for l in 0..self.n_layers {
            let lw = &self.layers[l];
            if lw.cross {
                self.message(lw, xa, xb, h8, w8, &mut s);
                self.update(lw, xa, h8, w8, &mut s);
                self.message(lw, xb, xa, h8, w8, &mut s);
                self.update(lw, xb, h8, w8, &mut s);
            } else {
                self.message(lw, xa, xa, h8, w8, &mut s);
                self.update(lw, xa, h8, w8, &mut s);
                self.message(lw, xb, xb, h8, w8, &mut s);
                self.update(lw, xb, h8, w8, &mut s);
            }
            if tr.wants_tensors() {
                for (side, x) in [(0, &*xa), (1, &*xb)] {
                    let nm = trace::name("coarse", Some(side), Some(l));
                    tr.tensor(
                        nm.as_str(),
                        TraceData::Hwc {
                            h: h8,
                            w: w8,
                            c: d,
                            data: x,
                        },
                    );
                }
            }
        }
        Ok(())
    }

    /// The merged message `s.msg` `[Nr][d]` for `x` attending to `source`.
    fn message(
        &self,
        lw: &LayerWeights<'_>,
        x: &[f32],
        source: &[f32],
        h8: usize,
        w8: usize,
        s: &mut Scratch<'_>,
    ) {
        let (d, agg) = (self.d, self.agg);
        let (hr, wr) = (h8.div_ceil(agg), w8.div_ceil(agg));
        let nr = hr * wr;
        // Queries: q = Wq norm1(dwconv(x)), via `msg` as the staging buffer.
        aggregate_dw_f32(x, h8, w8, d, agg, lw.aggregate, s.msg);
        for t in 0..nr {
            let q0 = &mut s.msg[t * d..(t + 1) * d];
            layer_norm_f32(q0, lw.norm1_w, lw.norm1_b, self.eps);
            linear_f32(q0, lw.q, None, &mut s.q[t * d..(t + 1) * d]);
        }
        // Keys and values from norm1(maxpool(source)).
        max_pool_f32(source, h8, w8, d, agg, s.msg);
        for t in 0..nr {
            let kv0 = &mut s.msg[t * d..(t + 1) * d];
            layer_norm_f32(kv0, lw.norm1_w, lw.norm1_b, self.eps);
            linear_f32(kv0, lw.k, None, &mut s.k[t * d..(t + 1) * d]);
            linear_f32(kv0, lw.v, None, &mut s.v[t * d..(t + 1) * d]);
        }
        if lw.rope {
            for t in 0..nr {
                let (r, c) = (t / wr, t % wr);
                self.rope(&mut s.q[t * d..(t + 1) * d], r, c);
                self.rope(&mut s.k[t * d..(t + 1) * d], r, c);
            }
        }
        let dh = d / self.nhead;
        if self.attention == AttentionMode::Cosine {
            for t in 0..nr {
                for h in 0..self.nhead {
                    l2_normalize(&mut s.q[t * d + h * dh..t * d + (h + 1) * dh]);
                    l2_normalize(&mut s.k[t * d + h * dh..t * d + (h + 1) * dh]);
                }
            }
        }
        let logit_scale = match self.attention {
            AttentionMode::Softmax => (1.0 / libm::sqrt(dh as f64)) as f32,
            AttentionMode::Cosine => self.cosine_scale,
        };
        let (o, _) = s.tok.split_at_mut(d);
        for t in 0..nr {
            for h in 0..self.nhead {
                let qh = &s.q[t * d + h * dh..t * d + (h + 1) * dh];
                for (j, sc) in s.scores.iter_mut().enumerate() {
                    let kh = &s.k[j * d + h * dh..j * d + (h + 1) * dh];
                    *sc = dot_f32(qh, kh) * logit_scale;
                }
                softmax_f32(s.scores);
                let oh = &mut o[h * dh..(h + 1) * dh];
                oh.fill(0.0);
                for (j, &a) in s.scores.iter().enumerate() {
                    let vh = &s.v[j * d + h * dh..j * d + (h + 1) * dh];
                    for (ov, &vv) in oh.iter_mut().zip(vh) {
                        *ov += a * vv;
                    }
                }
            }
            linear_f32(o, lw.merge, None, &mut s.msg[t * d..(t + 1) * d]);
        }
    }

    /// `x += norm2(W2 leaky_relu(W1 [x, up(msg)]))` for every cell.
    fn update(
        &self,
        lw: &LayerWeights<'_>,
        x: &mut [f32],
        h8: usize,
        w8: usize,
        s: &mut Scratch<'_>,
    ) {
        let (d, agg) = (self.d, self.agg);
        let (hr, wr) = (h8.div_ceil(agg), w8.div_ceil(agg));
        let (_, rest) = s.tok.split_at_mut(d);
        let (cat, rest) = rest.split_at_mut(2 * d);
        let (hidden, rest) = rest.split_at_mut(2 * d);
        let y = &mut rest[..d];
        for r in 0..h8 {
            for c in 0..w8 {
                let t = r * w8 + c;
                let xt = &mut x[t * d..(t + 1) * d];
                cat[..d].copy_from_slice(xt);
                bilinear_up_token_f32(s.msg, hr, wr, d, agg, r, c, &mut cat[d..]);
                linear_f32(cat, lw.mlp0, None, hidden);
                for hv in hidden.iter_mut() {
                    if *hv < 0.0 {
                        *hv *= self.slope;
                    }
                }
                linear_f32(hidden, lw.mlp2, None, y);
                layer_norm_f32(y, lw.norm2_w, lw.norm2_b, self.eps);
                for (xv, &yv) in xt.iter_mut().zip(y.iter()) {
                    *xv += yv;
                }
            }
        }
    }

    /// RoPE at reduced-grid cell `(r, c)` (1-based positions), in place on `[d]`.
    fn rope(&self, x: &mut [f32], r: usize, c: usize) {
        let (py, px) = ((r + 1) as f32, (c + 1) as f32);
        for p in 0..x.len() / 2 {
            // Channels 2p and 2p+1 share angle index a = p: frequency a / 2, row if a is even.
            let omega = math::exp((p / 2) as f32 * self.rope_step);
            let ang = if p % 2 == 0 { py * omega } else { px * omega };
            let (mut cs, mut sn) = (math::cos(ang), math::sin(ang));
            if self.rope_fp16 {
                cs = half::f16::from_f32(cs).to_f32();
                sn = half::f16::from_f32(sn).to_f32();
            }
            let (a, b) = (x[2 * p], x[2 * p + 1]);
            x[2 * p] = a * cs + -b * sn;
            x[2 * p + 1] = b * cs + a * sn;
        }
    }
}

/// `x / max(||x||, 1e-12)` (PyTorch's `F.normalize`).
fn l2_normalize(x: &mut [f32]) {
    let n = math::sqrt(x.iter().map(|v| v * v).sum::<f32>()).max(1e-12);
    for v in x.iter_mut() {
        *v /= n;
    }
}
