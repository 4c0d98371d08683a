//! Coarse attention on F(1/8): E-LoFTR's aggregated attention layers
//! (`AggregatedAttentionLayer` in `tools/sure_ref/model.py`), for float weights (the f32
//! reference's too) and for int8.
//!
//! One layer updates `x` `[N8][d]` from `source` `[N8][d]`:
//! `q0 = norm1(dwconv_agg(x))`, `kv0 = norm1(maxpool_agg(source))` on the reduced grid;
//! `q = Wq q0`, `k = Wk kv0`, `v = Wv kv0` (RoPE on q and k in self layers); per head
//! `softmax(q.k / sqrt(d_head)) v` (or the cosine form); `m = Wmerge o`; then per cell
//! `x += norm2(W2 leaky_relu(W1 [x, up(m)]))` with `up` the bilinear `agg`-times upsampling.
//! Self layers update A from A and B from B; cross layers update A from B, then B from the
//! updated A (as E-LoFTR).
//!
//! int8 form of one layer updating `x` (scale `s_x`) from `source` (`s_src`):
//! 1. `acc = dwconv_agg(x)` (int32), `q0 = LN1(acc * s_w s_x)` (f32 island → int8 `s_q0`);
//!    `kv0 = LN1(maxpool_agg(source) * s_src)` (→ int8 `s_kv0`);
//! 2. `q, k, v` = int8 linear layers requantized to `s_q`, `s_k`, `s_v`; RoPE (self layers) in
//!    integers with Q15 cos/sin (`round(32768 cos)`; the angles as the reference computes them);
//! 3. per head: `S = q.k` (int32), `A = softmax(S s_q s_k / sqrt(d_head))` as u8 (island,
//!    scale 1/255), `o = A v` (int32: u8 x int8), requantized to `s_o`; `m = merge(o)` → `s_cat`;
//! 4. per cell: `W1 [x, up(m)]` as `W1x x + up(W1m m)` (`x` at `s_x` brought to `s_cat`, `m`
//!    at `s_cat`; `W1m m_t` once per message token in int32, mixed with the integer bilinear
//!    weights and rounded once), `h = leaky(..)` with the slope folded into a second
//!    requantization (`.rqn`), `y = W2 h` (int32),
//!    `x_new = q(x s_x + LN2(y s_w2 s_h))` (island, → `s_out`).

use crate::blob::{TensorKey, TensorKind};
use crate::config::{AttentionMode, LayerType, MAX_LAYERS};
use crate::error::Error;
use crate::kernels::linear::{
    dot8_rows_strided, dot_f32, dot_i8, linear_f32, mix2_leaky_rq_i8_fast, mix2_leaky_rq_i8_narrow,
    PreparedRows,
};
use crate::kernels::norm::{layer_norm_f32, layer_norm_i32_i8};
use crate::kernels::pool::{
    aggregate_dw_f32, aggregate_dw_i8, bilinear_source, bilinear_up_token_f32, max_pool_f32,
    max_pool_i8, mix2_i32,
};
use crate::kernels::softmax::{softmax_f32, softmax_i32_q15};
use crate::math::{self, ExpTable};
use crate::pipeline::trace::Trace;
use crate::quant::{sat_i8, NarrowRequant, Requant};
use crate::quantized::sites::x_site;
use crate::quantized::{FloatWeight, QWeight, Resolver, Site};

/// Largest hidden width (`2 d`) whose LeakyReLU multipliers the int8 update keeps in their
/// narrow form on the stack (1 KB; the shipped `d = 32` needs 64).
const NARROW_HIDDEN: usize = 64;

/// Geometry and options shared by both forms.
#[derive(Clone, Copy)]
struct Common {
    n_layers: usize,
    d: usize,
    nhead: usize,
    agg: usize,
    attention: AttentionMode,
    cosine_scale: f32,
    slope: f32,
    eps: f32,
    rope_fp16: bool,
    /// `-ln(10000) / (d / 4)` (RoPE frequency step).
    rope_step: f32,
}

impl Common {
    /// No layers (the start of an in-place [`Int8Attention::init`]).
    const EMPTY: Common = Common {
        n_layers: 0,
        d: 0,
        nhead: 1,
        agg: 1,
        attention: AttentionMode::Softmax,
        cosine_scale: 0.0,
        slope: 0.0,
        eps: 0.0,
        rope_fp16: false,
        rope_step: 0.0,
    };

    fn of(r: &Resolver<'_, '_>) -> Common {
        let cfg = r.model.config();
        Common {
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
        }
    }

    /// The RoPE angle of pair `p` at reduced cell `(r, c)` (1-based positions; channels 2p and
    /// 2p+1 share angle index p: frequency p / 2, the row if p is even).
    fn rope_angle(&self, p: usize, r: usize, c: usize) -> f32 {
        let omega = math::exp((p / 2) as f32 * self.rope_step);
        if p.is_multiple_of(2) {
            (r + 1) as f32 * omega
        } else {
            (c + 1) as f32 * omega
        }
    }

    /// `(cos, sin)` rounded to f16 when the model says so.
    fn rope_round(&self, cs: f32, sn: f32) -> (f32, f32) {
        if self.rope_fp16 {
            (
                half::f16::from_f32(cs).to_f32(),
                half::f16::from_f32(sn).to_f32(),
            )
        } else {
            (cs, sn)
        }
    }

    /// `(cos, sin)` of RoPE pair `p` at reduced cell `(r, c)` with `math::sin_cos_f32` (within
    /// 2e-7 of libm's `cosf`/`sinf`, without their huge-argument reduction in flash).
    fn rope_cs(&self, p: usize, r: usize, c: usize) -> (f32, f32) {
        let (sn, cs) = math::sin_cos_f32(self.rope_angle(p, r, c));
        self.rope_round(cs, sn)
    }

    fn logit_scale(&self) -> f32 {
        match self.attention {
            AttentionMode::Softmax => (1.0 / libm::sqrt((self.d / self.nhead) as f64)) as f32,
            AttentionMode::Cosine => self.cosine_scale,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Float weights.

#[derive(Clone, Copy)]
struct FloatLayer<'w, W> {
    aggregate: &'w [W],
    q: &'w [W],
    k: &'w [W],
    v: &'w [W],
    merge: &'w [W],
    mlp0: &'w [W],
    mlp2: &'w [W],
    norm1_w: &'w [W],
    norm1_b: &'w [W],
    norm2_w: &'w [W],
    norm2_b: &'w [W],
    rope: bool,
    cross: bool,
}

/// Scratch of a float layer (the attention regions of the arena).
pub struct FloatScratch<'s> {
    /// `[Nr][d]` queries, keys, values.
    pub q: &'s mut [f32],
    pub k: &'s mut [f32],
    pub v: &'s mut [f32],
    /// `[Nr][d]` the normalised pooled inputs.
    pub stage: &'s mut [f32],
    /// `[Nr][d]` the merged message.
    pub msg: &'s mut [f32],
    /// `[Nr]` attention weights of one query and head.
    pub scores: &'s mut [f32],
    /// `[7 d]` per-cell scratch.
    pub tok: &'s mut [f32],
}

/// Float coarse attention (f32 or f16 weights).
pub struct FloatAttention<'w, W: FloatWeight> {
    layers: [Option<FloatLayer<'w, W>>; MAX_LAYERS],
    c: Common,
    /// RoPE's cosines and sines from libm's `cosf` / `sinf` (the f32 reference matcher,
    /// [`crate::pipeline`], as PyTorch) instead of `math::sin_cos_f32` (the quantized matcher,
    /// whose float path must give the int8 path's calibration the values it will see).
    libm_rope: bool,
}

impl<'w, W: FloatWeight> FloatAttention<'w, W> {
    /// Nothing resolved yet (the start of [`FloatAttention::init`]).
    pub(crate) const EMPTY: FloatAttention<'w, W> = FloatAttention {
        layers: [None; MAX_LAYERS],
        c: Common::EMPTY,
        libm_rope: false,
    };

    /// RoPE from libm's `cosf` / `sinf` (the f32 reference matcher).
    pub(crate) fn use_libm_rope(&mut self) {
        self.libm_rope = true;
    }

    /// Resolves every layer's weights into `self`, in place.
    pub(crate) fn init(&mut self, r: &Resolver<'_, 'w>) -> Result<(), Error> {
        use TensorKind::*;
        let cfg = r.model.config();
        self.c = Common::of(r);
        for (l, lw) in self.layers.iter_mut().enumerate() {
            if l >= cfg.n_layers {
                *lw = None;
                continue;
            }
            let t = |kind| r.float::<W>(TensorKey::new(kind, l, 0));
            let cross = cfg.layer_types[l] == LayerType::Cross;
            *lw = Some(FloatLayer {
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
            });
        }
        Ok(())
    }

    /// Runs every layer on `xa`, `xb` (`[h8][w8][d]`, in place); traces `coarse_{a,b}_{l}`
    /// after each layer (the goldens' names) and the activations at every site.
    pub fn run(
        &self,
        xa: &mut [f32],
        xb: &mut [f32],
        h8: usize,
        w8: usize,
        s: &mut FloatScratch<'_>,
        tr: &mut impl Trace,
    ) {
        for (l, lw) in self.layers.iter().enumerate().take(self.c.n_layers) {
            let Some(lw) = lw else { continue };
            // A cross layer's B reads the updated A.
            let source = if lw.cross { &*xb } else { &*xa };
            self.message(l, lw, xa, source, h8, w8, s, tr);
            self.update(l, lw, xa, h8, w8, s, tr);
            let source = if lw.cross { &*xa } else { &*xb };
            self.message(l, lw, xb, source, h8, w8, s, tr);
            self.update(l, lw, xb, h8, w8, s, tr);
            if tr.wants_tensors() {
                for (side, x) in [(0, &*xa), (1, &*xb)] {
                    let nm = crate::pipeline::trace::name("coarse", Some(side), Some(l));
                    let data = crate::pipeline::trace::TraceData::Hwc {
                        h: h8,
                        w: w8,
                        c: self.c.d,
                        data: x,
                    };
                    tr.tensor(nm.as_str(), data);
                }
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn message(
        &self,
        l: usize,
        lw: &FloatLayer<'_, W>,
        x: &[f32],
        source: &[f32],
        h8: usize,
        w8: usize,
        s: &mut FloatScratch<'_>,
        tr: &mut impl Trace,
    ) {
        let (d, agg) = (self.c.d, self.c.agg);
        let (hr, wr) = (h8.div_ceil(agg), w8.div_ceil(agg));
        let nr = hr * wr;
        aggregate_dw_f32(x, h8, w8, d, agg, lw.aggregate, s.stage);
        for t in 0..nr {
            let q0 = &mut s.stage[t * d..(t + 1) * d];
            layer_norm_f32(q0, lw.norm1_w, lw.norm1_b, self.c.eps);
            if tr.wants_sites() {
                tr.observe(Site::Q0(l), q0);
            }
            linear_f32(q0, lw.q, None, &mut s.q[t * d..(t + 1) * d]);
            if tr.wants_sites() {
                tr.observe(Site::Q(l), &mut s.q[t * d..(t + 1) * d]);
            }
        }
        max_pool_f32(source, h8, w8, d, agg, s.stage);
        for t in 0..nr {
            let kv0 = &mut s.stage[t * d..(t + 1) * d];
            layer_norm_f32(kv0, lw.norm1_w, lw.norm1_b, self.c.eps);
            if tr.wants_sites() {
                tr.observe(Site::Kv0(l), kv0);
            }
            linear_f32(kv0, lw.k, None, &mut s.k[t * d..(t + 1) * d]);
            linear_f32(kv0, lw.v, None, &mut s.v[t * d..(t + 1) * d]);
            if tr.wants_sites() {
                tr.observe(Site::K(l), &mut s.k[t * d..(t + 1) * d]);
                tr.observe(Site::V(l), &mut s.v[t * d..(t + 1) * d]);
            }
        }
        if lw.rope {
            for t in 0..nr {
                let (r, c) = (t / wr, t % wr);
                self.rope(&mut s.q[t * d..(t + 1) * d], r, c);
                self.rope(&mut s.k[t * d..(t + 1) * d], r, c);
                if tr.wants_sites() {
                    tr.observe(Site::Q(l), &mut s.q[t * d..(t + 1) * d]);
                    tr.observe(Site::K(l), &mut s.k[t * d..(t + 1) * d]);
                }
            }
        }
        let dh = d / self.c.nhead;
        if self.c.attention == AttentionMode::Cosine {
            for t in 0..nr {
                for h in 0..self.c.nhead {
                    l2_normalize(&mut s.q[t * d + h * dh..t * d + (h + 1) * dh]);
                    l2_normalize(&mut s.k[t * d + h * dh..t * d + (h + 1) * dh]);
                }
            }
        }
        let logit_scale = self.c.logit_scale();
        let scores = &mut s.scores[..nr];
        let (o, _) = s.tok.split_at_mut(d);
        for t in 0..nr {
            for h in 0..self.c.nhead {
                let qh = &s.q[t * d + h * dh..t * d + (h + 1) * dh];
                for (j, sc) in scores.iter_mut().enumerate() {
                    *sc = dot_f32(qh, &s.k[j * d + h * dh..j * d + (h + 1) * dh]) * logit_scale;
                }
                softmax_f32(scores);
                let oh = &mut o[h * dh..(h + 1) * dh];
                oh.fill(0.0);
                for (j, &a) in scores.iter().enumerate() {
                    for (ov, &vv) in oh
                        .iter_mut()
                        .zip(&s.v[j * d + h * dh..j * d + (h + 1) * dh])
                    {
                        *ov += a * vv;
                    }
                }
            }
            if tr.wants_sites() {
                tr.observe(Site::O(l), o);
            }
            linear_f32(o, lw.merge, None, &mut s.msg[t * d..(t + 1) * d]);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn update(
        &self,
        l: usize,
        lw: &FloatLayer<'_, W>,
        x: &mut [f32],
        h8: usize,
        w8: usize,
        s: &mut FloatScratch<'_>,
        tr: &mut impl Trace,
    ) {
        let (d, agg) = (self.c.d, self.c.agg);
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
                if tr.wants_sites() {
                    tr.observe(Site::Cat(l), &mut cat[d..]);
                }
                linear_f32(cat, lw.mlp0, None, hidden);
                for hv in hidden.iter_mut() {
                    if *hv < 0.0 {
                        *hv *= self.c.slope;
                    }
                }
                if tr.wants_sites() {
                    tr.observe(Site::Hidden(l), hidden);
                }
                linear_f32(hidden, lw.mlp2, None, y);
                layer_norm_f32(y, lw.norm2_w, lw.norm2_b, self.c.eps);
                for (xv, &yv) in xt.iter_mut().zip(y.iter()) {
                    *xv += yv;
                }
                if tr.wants_sites() {
                    tr.observe(Site::Out(l), xt);
                }
            }
        }
    }

    fn rope(&self, x: &mut [f32], r: usize, c: usize) {
        for p in 0..x.len() / 2 {
            let (cs, sn) = if self.libm_rope {
                let ang = self.c.rope_angle(p, r, c);
                self.c.rope_round(math::cos(ang), math::sin(ang))
            } else {
                self.c.rope_cs(p, r, c)
            };
            let (a, b) = (x[2 * p], x[2 * p + 1]);
            x[2 * p] = a * cs + -b * sn;
            x[2 * p + 1] = b * cs + a * sn;
        }
    }
}

/// `x / max(||x||, 1e-12)`.
fn l2_normalize(x: &mut [f32]) {
    let n = math::sqrt(x.iter().map(|v| v * v).sum::<f32>()).max(1e-12);
    for v in x.iter_mut() {
        *v /= n;
    }
}

// ---------------------------------------------------------------------------------------------
// int8.

#[derive(Clone, Copy, Default)]
struct Int8Layer<'w> {
    aggregate: QWeight<'w>,
    q: QWeight<'w>,
    k: QWeight<'w>,
    v: QWeight<'w>,
    merge: QWeight<'w>,
    mlp0: QWeight<'w>,
    mlp2: QWeight<'w>,
    norm1_w: &'w [f32],
    norm1_b: &'w [f32],
    norm2_w: &'w [f32],
    norm2_b: &'w [f32],
    rope: bool,
    cross: bool,
    /// Scales: input x, queries before Wq, pooled source, q, k, hidden, output.
    s_x: f32,
    s_q0: f32,
    s_kv0: f32,
    s_q: f32,
    s_k: f32,
    s_hid: f32,
    s_out: f32,
    /// `x` (at `s_x`) to the concat scale, and `A v` (`PROB_SCALE s_v`) to `s_o`.
    x_to_cat: Requant,
    pv_to_o: Requant,
}

impl Int8Layer<'_> {
    /// An unused layer.
    const EMPTY: Int8Layer<'static> = Int8Layer {
        aggregate: QWeight::EMPTY,
        q: QWeight::EMPTY,
        k: QWeight::EMPTY,
        v: QWeight::EMPTY,
        merge: QWeight::EMPTY,
        mlp0: QWeight::EMPTY,
        mlp2: QWeight::EMPTY,
        norm1_w: &[],
        norm1_b: &[],
        norm2_w: &[],
        norm2_b: &[],
        rope: false,
        cross: false,
        s_x: 0.0,
        s_q0: 0.0,
        s_kv0: 0.0,
        s_q: 0.0,
        s_k: 0.0,
        s_hid: 0.0,
        s_out: 0.0,
        x_to_cat: Requant::ONE,
        pv_to_o: Requant::ONE,
    };
}

/// Scratch of an int8 layer (the attention regions of the arena).
pub struct Int8Scratch<'s> {
    /// `[Nr][d]` int8 each.
    pub q: &'s mut [i8],
    pub k: &'s mut [i8],
    pub v: &'s mut [i8],
    pub stage: &'s mut [i8],
    pub msg: &'s mut [i8],
    /// `[Nr][d]` aggregation accumulators.
    pub acc: &'s mut [i32],
    /// `[Nr]` logits of one query and head, and their Q15 probabilities.
    pub scores: &'s mut [i32],
    pub probs: &'s mut [u16],
    /// `[7 d]`: `o [d]`, `cat [2d]`, `hidden [2d]`, a copy of `x_t [d]`.
    pub tok: &'s mut [i8],
    /// `[2 d]` accumulators of one cell.
    pub tok_acc: &'s mut [i32],
    /// `[2][wr][2 d]`: the message half of the MLP's first layer applied to two rows of
    /// message tokens.
    pub mproj: &'s mut [i32],
    /// `[2 d]` per-channel input scales of a layer norm.
    pub tok_scale: &'s mut [f32],
}

/// int8 coarse attention.
pub struct Int8Attention<'w> {
    layers: [Int8Layer<'w>; MAX_LAYERS],
    c: Common,
}

impl<'w> Int8Attention<'w> {
    /// Nothing resolved yet (the start of [`Int8Attention::init`]), built at run time (the
    /// layer table by a loop, not copied from a constant image in flash; see
    /// `Int8Backbone::empty`).
    #[inline(always)]
    pub(crate) fn empty() -> Int8Attention<'w> {
        let l = core::hint::black_box(Int8Layer::EMPTY);
        Int8Attention {
            layers: [l; MAX_LAYERS],
            c: Common::EMPTY,
        }
    }

    /// Resolves every layer's weights and scales into `self`, in place (the layer table is
    /// 5.8 KB on a 32-bit target; by value it was copied on the stack at every move).
    pub(crate) fn init(&mut self, r: &Resolver<'_, 'w>, scales: &[f32]) -> Result<(), Error> {
        use TensorKind::*;
        let cfg = r.model.config();
        if cfg.attention != AttentionMode::Softmax {
            return Err(Error::Unsupported {
                what: "int8 cosine attention",
            });
        }
        let layer_rq = r.layer_rq()?;
        let sc = |s: Site| scales[s.index(cfg)];
        self.c = Common::of(r);
        for (l, lw) in self.layers.iter_mut().enumerate() {
            if l >= cfg.n_layers {
                *lw = Int8Layer::EMPTY;
                continue;
            }
            let k = |kind| TensorKey::new(kind, l, 0);
            let cross = cfg.layer_types[l] == LayerType::Cross;
            *lw = Int8Layer {
                aggregate: r.qweight(k(Aggregate), None, false, false)?,
                q: r.qweight(k(QProj), None, true, false)?,
                k: r.qweight(k(KProj), None, true, false)?,
                v: r.qweight(k(VProj), None, true, false)?,
                merge: r.qweight(k(Merge), None, true, false)?,
                mlp0: r.qweight(k(Mlp0), None, true, true)?,
                mlp2: r.qweight(k(Mlp2), None, false, false)?,
                norm1_w: r.model.f32(k(Norm1Weight))?,
                norm1_b: r.model.f32(k(Norm1Bias))?,
                norm2_w: r.model.f32(k(Norm2Weight))?,
                norm2_b: r.model.f32(k(Norm2Bias))?,
                rope: cfg.rope && !cross,
                cross,
                s_x: sc(x_site(cfg, l)),
                s_q0: sc(Site::Q0(l)),
                s_kv0: sc(Site::Kv0(l)),
                s_q: sc(Site::Q(l)),
                s_k: sc(Site::K(l)),
                s_hid: sc(Site::Hidden(l)),
                s_out: sc(Site::Out(l)),
                x_to_cat: layer_rq[2 * l],
                pv_to_o: layer_rq[2 * l + 1],
            };
        }
        Ok(())
    }

    /// Runs every layer on `xa`, `xb` (`[h8][w8][d]` int8, in place; they enter at the scale
    /// of F(1/8) and leave at the last layer's output scale).
    pub fn run(&self, xa: &mut [i8], xb: &mut [i8], h8: usize, w8: usize, s: &mut Int8Scratch<'_>) {
        for lw in self.layers.iter().take(self.c.n_layers) {
            if lw.cross {
                self.message(lw, xa, lw.s_x, xb, lw.s_x, h8, w8, s);
                self.update(lw, xa, h8, w8, s);
                self.message(lw, xb, lw.s_x, xa, lw.s_out, h8, w8, s);
                self.update(lw, xb, h8, w8, s);
            } else {
                self.message(lw, xa, lw.s_x, xa, lw.s_x, h8, w8, s);
                self.update(lw, xa, h8, w8, s);
                self.message(lw, xb, lw.s_x, xb, lw.s_x, h8, w8, s);
                self.update(lw, xb, h8, w8, s);
            }
        }
    }

    /// The merged message `s.msg` (int8, the concat scale) for `x` attending to `source`.
    #[allow(clippy::too_many_arguments)]
    fn message(
        &self,
        lw: &Int8Layer<'_>,
        x: &[i8],
        s_x: f32,
        source: &[i8],
        s_src: f32,
        h8: usize,
        w8: usize,
        s: &mut Int8Scratch<'_>,
    ) {
        let (d, agg) = (self.c.d, self.c.agg);
        let (hr, wr) = (h8.div_ceil(agg), w8.div_ceil(agg));
        let nr = hr * wr;
        // Queries.
        aggregate_dw_i8(x, h8, w8, d, agg, lw.aggregate.w, s.acc);
        let in_scale = &mut s.tok_scale[..d];
        for (v, &ws) in in_scale.iter_mut().zip(lw.aggregate.wscale) {
            *v = ws * s_x;
        }
        // The four projections' rows, each prepared once for the tokens (on the M7 unpacked:
        // `PreparedRows`, one 4 KB buffer in turn).
        let mut prep = PreparedRows::new();
        prep.prepare(lw.q.w, d, d, d);
        for t in 0..nr {
            let q0 = &mut s.stage[t * d..(t + 1) * d];
            layer_norm_i32_i8(
                &s.acc[t * d..(t + 1) * d],
                in_scale,
                lw.norm1_w,
                lw.norm1_b,
                self.c.eps,
                None,
                lw.s_q0,
                q0,
            );
            let q = &mut s.q[t * d..(t + 1) * d];
            prep.view()
                .linear_rq(q0, lw.q.w, None, lw.q.rq, false, q, s.tok_acc);
        }
        // Keys and values from LN1(maxpool(source)), pooled through `msg`.
        max_pool_i8(source, h8, w8, d, agg, s.msg);
        for t in 0..nr {
            layer_norm_i32_i8(
                &s.msg[t * d..(t + 1) * d],
                &[s_src],
                lw.norm1_w,
                lw.norm1_b,
                self.c.eps,
                None,
                lw.s_kv0,
                &mut s.stage[t * d..(t + 1) * d],
            );
        }
        let stage = &s.stage[..nr * d];
        project_tokens(&mut prep, &lw.k, d, stage, &mut s.k[..nr * d], s.tok_acc);
        project_tokens(&mut prep, &lw.v, d, stage, &mut s.v[..nr * d], s.tok_acc);
        if lw.rope {
            for t in 0..nr {
                let (r, c) = (t / wr, t % wr);
                self.rope(&mut s.q[t * d..(t + 1) * d], r, c);
                self.rope(&mut s.k[t * d..(t + 1) * d], r, c);
            }
        }
        let dh = d / self.c.nhead;
        let logit = lw.s_q * lw.s_k * self.c.logit_scale();
        let tab = ExpTable::new(logit);
        let (scores, probs) = (&mut s.scores[..nr], &mut s.probs[..nr]);
        let (o, _) = s.tok.split_at_mut(d);
        // `tok_acc` holds `A v` of a head and then the merge's dots.
        let (pv, macc) = s.tok_acc.split_at_mut(dh);
        prep.prepare(lw.merge.w, d, d, d);
        let (keys, values) = (&s.k[..nr * d], &s.v[..nr * d]);
        for t in 0..nr {
            for h in 0..self.c.nhead {
                let qh = &s.q[t * d + h * dh..t * d + (h + 1) * dh];
                let at = h * dh;
                if dh == 8 {
                    // The shipped head width, unrolled (the same integer sums).
                    let q8: &[i8; 8] = qh.try_into().expect("dh = 8");
                    dot8_rows_strided(q8, &keys[at..], d, scores);
                } else {
                    for (sc, kj) in scores.iter_mut().zip(keys.chunks_exact(d)) {
                        *sc = dot_i8(qh, &kj[at..at + dh]);
                    }
                }
                softmax_i32_q15(scores, &tab, probs);
                // `o = A v` key by key: each value row is read once, contiguously (the integer
                // sums do not depend on the order).
                if dh == 8 {
                    pv.copy_from_slice(&head_values::<8>(probs, values, d, at));
                } else {
                    pv.fill(0);
                    for (&p, vr) in probs.iter().zip(values.chunks_exact(d)) {
                        for (acc, &v) in pv.iter_mut().zip(&vr[at..at + dh]) {
                            *acc += p as i32 * v as i32;
                        }
                    }
                }
                for (ch, &acc) in pv.iter().enumerate() {
                    o[h * dh + ch] = lw.pv_to_o.apply_i8(acc, false);
                }
            }
            let msg = &mut s.msg[t * d..(t + 1) * d];
            prep.view()
                .linear_rq(o, lw.merge.w, None, lw.merge.rq, false, msg, macc);
        }
    }

    /// `x = q(x s_x + LN2(W2 leaky(W1 [x, up(msg)])))` for every cell, with the message half of
    /// `W1` applied before the upsampling: `W1 [x, up(m)] = W1x x + up(W1m m)` (bilinear and
    /// linear commute), so `W1m m_t` is computed once per token (`s.mproj`, two token rows at
    /// a time) and each cell mixes four of them (`bilinear_mix_add_i32`, rounded once; here in its
    /// separable form, [`mix2_i32`] then [`mix2_leaky_rq_i8_fast`]) where
    /// it multiplied the whole `2 d` concatenation: half the first layer's multiply-accumulates,
    /// and no int8 rounding of `up(m)`.
    fn update(
        &self,
        lw: &Int8Layer<'_>,
        x: &mut [i8],
        h8: usize,
        w8: usize,
        s: &mut Int8Scratch<'_>,
    ) {
        let (d, agg) = (self.c.d, self.c.agg);
        let d2 = 2 * d;
        let (hr, wr) = (h8.div_ceil(agg), w8.div_ceil(agg));
        let den = (2 * agg) as i32;
        let (_, rest) = s.tok.split_at_mut(d);
        let (cat, rest) = rest.split_at_mut(d2);
        let (hidden, rest) = rest.split_at_mut(d2);
        let x_copy = &mut rest[..d];
        let acc = &mut s.tok_acc[..d2];
        let in_scale = &mut s.tok_scale[..d];
        for (v, &ws) in in_scale.iter_mut().zip(lw.mlp2.wscale) {
            *v = ws * lw.s_hid;
        }
        // `x` to the concatenation's scale for all 256 int8 values (the same requantization,
        // one load per channel instead of a multiply and its shifts).
        let mut to_cat = [0i8; 256];
        for (k, v) in to_cat.iter_mut().enumerate() {
            *v = lw.x_to_cat.apply_i8(k as u8 as i8 as i32, false);
        }
        let w1 = lw.mlp0.w;
        // The cell's two dense layers, prepared once for the 1,200 cells (on the M7 their
        // rows unpacked: `PreparedRows`).
        let mut w1x = PreparedRows::new();
        w1x.prepare(w1, d2, d, d2);
        let mut w2 = PreparedRows::new();
        w2.prepare(lw.mlp2.w, d2, d2, d);
        // And the message half `W1m` (columns `d..2 d`), for the tokens' projections.
        let mut w1m = PreparedRows::new();
        w1m.prepare(&w1[d..], d2, d, d2);
        // The hidden layer's LeakyReLU multipliers side by side in their narrow form, where
        // the shape and the multipliers allow it (`mix2_leaky_rq_i8_narrow`: `agg_size` 4,
        // `2 d <= 64`, every multiplier below 1/4; the shipped models').
        let mut leaky = [[NarrowRequant::ZERO; 2]; NARROW_HIDDEN];
        let narrow = den * den == 64
            && d2 <= NARROW_HIDDEN
            && lw.mlp0.rq.len() >= d2
            && lw.mlp0.rqn.len() >= d2
            && leaky
                .iter_mut()
                .zip(lw.mlp0.rq.iter().zip(lw.mlp0.rqn))
                .take(d2)
                .all(|(pair, (p, n))| match (p.narrow(), n.narrow()) {
                    (Some(p), Some(n)) => {
                        *pair = [p, n];
                        true
                    }
                    _ => false,
                });
        // Slot `y % 2` of `mproj` holds `W1m m_t` (`[wr][2 d]` i32) of token row `slot_row[y % 2]`.
        let mproj = &mut s.mproj[..2 * wr * d2];
        let mut slot_row = [usize::MAX; 2];
        // Slot `t % 2` of `colmix` (in `s.acc`, dead after `message`) holds the column mix
        // `gy W1m m(y0, t) + fy W1m m(y1, t)` of token column `col_tok[t % 2]` for the current
        // row: the bilinear mix is separable, so a cell mixes two of them where it mixed four
        // projections, and a column mix serves the `agg` cells of its token.
        let colmix = &mut s.acc[..2 * d2];
        let cat_x = &mut cat[..d];
        for r in 0..h8 {
            let (y0, y1, fy) = bilinear_source(r, agg, hr);
            for y in [y0, y1] {
                if slot_row[y % 2] != y {
                    let slot = &mut mproj[(y % 2) * wr * d2..(y % 2 + 1) * wr * d2];
                    for (t, pt) in slot.chunks_exact_mut(d2).enumerate() {
                        let m = &s.msg[(y * wr + t) * d..(y * wr + t + 1) * d];
                        w1m.dots(m, &w1[d..], d2, pt);
                    }
                    slot_row[y % 2] = y;
                }
            }
            let gy = den - fy;
            let row = |y: usize, t: usize| {
                let o = ((y % 2) * wr + t) * d2;
                o..o + d2
            };
            let mut col_tok = [usize::MAX; 2];
            for c in 0..w8 {
                let (x0, x1, fx) = bilinear_source(c, agg, wr);
                let gx = den - fx;
                for tc in [x0, x1] {
                    if col_tok[tc % 2] != tc {
                        let (a, b) = (&mproj[row(y0, tc)], &mproj[row(y1, tc)]);
                        mix2_i32(
                            a,
                            b,
                            [gy, fy],
                            &mut colmix[(tc % 2) * d2..(tc % 2 + 1) * d2],
                        );
                        col_tok[tc % 2] = tc;
                    }
                }
                let t = r * w8 + c;
                let xt = &mut x[t * d..(t + 1) * d];
                x_copy.copy_from_slice(xt);
                for (cv, &xv) in cat_x.iter_mut().zip(x_copy.iter()) {
                    *cv = to_cat[xv as u8 as usize];
                }
                w1x.dots(cat_x, w1, d2, acc);
                let col = |tc: usize| &colmix[(tc % 2) * d2..(tc % 2 + 1) * d2];
                if narrow {
                    mix2_leaky_rq_i8_narrow(acc, [col(x0), col(x1)], [gx, fx], &leaky, hidden);
                } else {
                    mix2_leaky_rq_i8_fast(
                        acc,
                        [col(x0), col(x1)],
                        [gx, fx],
                        den * den,
                        lw.mlp0.rq,
                        lw.mlp0.rqn,
                        hidden,
                    );
                }
                let acc = &mut acc[..d];
                w2.dots(hidden, lw.mlp2.w, d2, acc);
                layer_norm_i32_i8(
                    acc,
                    in_scale,
                    lw.norm2_w,
                    lw.norm2_b,
                    self.c.eps,
                    Some((x_copy, lw.s_x)),
                    lw.s_out,
                    xt,
                );
            }
        }
    }

    /// RoPE in integers: `y = round((x R) / 32768)` with `R` the Q15 rotation.
    fn rope(&self, x: &mut [i8], r: usize, c: usize) {
        for p in 0..x.len() / 2 {
            let (cs, sn) = self.c.rope_cs(p, r, c);
            let (cq, sq) = (
                libm::roundf(cs * 32768.0) as i32,
                libm::roundf(sn * 32768.0) as i32,
            );
            let (a, b) = (x[2 * p] as i32, x[2 * p + 1] as i32);
            x[2 * p] = sat_i8((a * cq - b * sq + (1 << 14)) >> 15);
            x[2 * p + 1] = sat_i8((b * cq + a * sq + (1 << 14)) >> 15);
        }
    }
}

/// `out[t] = q(W x_t)` for the tokens `x_t` of `input` (rows of `d`), `W` the `d x d`
/// projection `q`, its rows prepared once in `prep` (`acc`: the dots' scratch); no bias, no
/// ReLU.
#[inline(always)]
fn project_tokens(
    prep: &mut PreparedRows,
    q: &QWeight<'_>,
    d: usize,
    input: &[i8],
    out: &mut [i8],
    acc: &mut [i32],
) {
    if d == 0 {
        return;
    }
    prep.prepare(q.w, d, d, d);
    let p = prep.view();
    for (x, o) in input.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        p.linear_rq(x, q.w, None, q.rq, false, o, acc);
    }
}

/// `sum_j p_j v_j[at..at + DH]` over the keys (rows of `d` in `values`), the `DH` sums in
/// registers.
#[inline(always)]
fn head_values<const DH: usize>(probs: &[u16], values: &[i8], d: usize, at: usize) -> [i32; DH] {
    let mut acc = [0i32; DH];
    for (&p, vr) in probs.iter().zip(values.chunks_exact(d)) {
        let v: &[i8; DH] = vr[at..at + DH].try_into().expect("DH bytes");
        let p = p as i32;
        for c in 0..DH {
            acc[c] += p * v[c] as i32;
        }
    }
    acc
}
