//! Spatial fusion to 1/8 (paper eq. 4), per coarse cell, float (the f32 reference's too) and
//! int8: `F_fused = relu(merge([proj2(p2), proj4(p4), proj8(F(1/8))]))`,
//! `F_f = F_fused + residual(p2)`, with `p2 = avgpool4(F(1/2))` and `p4 = avgpool2(F(1/4))`
//! pooled by the backbone as the rows passed. Reads F(1/8) from before the attention.
//! int8: the three projections requantize to one concat scale ([`Site::FusionCat`]); the
//! merge (with ReLU) and the residual requantize to the fine scale and are added with
//! saturation.

use crate::blob::{TensorKey, TensorKind};
use crate::error::Error;
use crate::kernels::linear::{linear_f32, PreparedIn};
use crate::pipeline::trace::{self, Trace, TraceData};
use crate::quant::sat_i8;
use crate::quantized::{FloatWeight, QWeight, Resolver, Site};

fn key(kind: TensorKind) -> TensorKey {
    TensorKey::new(kind, 0, 0)
}

/// Widths the fusion reads.
#[derive(Clone, Copy)]
struct Dims {
    c2: usize,
    c4: usize,
    d: usize,
    c_f: usize,
}

impl Dims {
    const EMPTY: Dims = Dims {
        c2: 0,
        c4: 0,
        d: 0,
        c_f: 0,
    };

    fn of(r: &Resolver<'_, '_>) -> Dims {
        let cfg = r.model.config();
        Dims {
            c2: cfg.widths[1],
            c4: cfg.widths[2],
            d: cfg.d_model,
            c_f: cfg.c_f,
        }
    }
}

/// The float fusion (f32 or f16 weights): `[weight, bias]` of proj2, proj4, proj8, merge,
/// residual.
pub struct FloatFusion<'w, W: FloatWeight> {
    convs: [(&'w [W], &'w [W]); 5],
    dims: Dims,
}

impl<'w, W: FloatWeight> FloatFusion<'w, W> {
    /// Nothing resolved yet.
    pub(crate) const EMPTY: FloatFusion<'w, W> = FloatFusion {
        convs: [(&[], &[]); 5],
        dims: Dims::EMPTY,
    };

    pub(crate) fn new(r: &Resolver<'_, 'w>) -> Result<Self, Error> {
        use TensorKind::*;
        let c = |w, b| -> Result<(&'w [W], &'w [W]), Error> {
            Ok((r.float(key(w))?, r.float(key(b))?))
        };
        Ok(FloatFusion {
            convs: [
                c(Proj2Weight, Proj2Bias)?,
                c(Proj4Weight, Proj4Bias)?,
                c(Proj8Weight, Proj8Bias)?,
                c(FusionMergeWeight, FusionMergeBias)?,
                c(ResidualWeight, ResidualBias)?,
            ],
            dims: Dims::of(r),
        })
    }

    /// `fine` `[N8][c_f]` from `p2` `[N8][c2]`, `p4` `[N8][c4]`, `feat8` `[N8][d]` of image
    /// `side` (`N8 = h8 w8`); `tmp` holds `5 c_f`. Traces `fused` and `fine` (`[c_f, H8, W8]`,
    /// the goldens' names) and the fusion's sites.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        p2: &[f32],
        p4: &[f32],
        feat8: &[f32],
        fine: &mut [f32],
        tmp: &mut [f32],
        (h8, w8, side): (usize, usize, usize),
        tr: &mut impl Trace,
    ) {
        let n8 = h8 * w8;
        let Dims { c2, c4, d, c_f: cf } = self.dims;
        let (cat, rest) = tmp.split_at_mut(3 * cf);
        let (fused, rest) = rest.split_at_mut(cf);
        let res = &mut rest[..cf];
        let [p2w, p4w, p8w, mw, rw] = self.convs;
        for t in 0..n8 {
            let x2 = &p2[t * c2..(t + 1) * c2];
            let projections = [(p2w, p2, c2), (p4w, p4, c4), (p8w, feat8, d)];
            for (k, ((w, b), x, c)) in projections.into_iter().enumerate() {
                let out = &mut cat[k * cf..(k + 1) * cf];
                linear_f32(&x[t * c..(t + 1) * c], w, Some(b), out);
            }
            if tr.wants_sites() {
                tr.observe(Site::FusionCat, cat);
            }
            linear_f32(cat, mw.0, Some(mw.1), fused);
            for v in fused.iter_mut() {
                *v = v.max(0.0);
            }
            linear_f32(x2, rw.0, Some(rw.1), res);
            let f = &mut fine[t * cf..(t + 1) * cf];
            for ((o, &a), &b) in f.iter_mut().zip(fused.iter()).zip(res.iter()) {
                *o = a + b;
            }
            if tr.wants_sites() {
                tr.observe(Site::Fine, f);
            }
            if tr.wants_tensors() {
                // F_fused is not stored as a map, so it is traced cell by cell.
                let nm = trace::name("fused", Some(side), None);
                let data = TraceData::Token {
                    h: h8,
                    w: w8,
                    c: cf,
                    t,
                    data: fused,
                };
                tr.tensor(nm.as_str(), data);
            }
        }
        if tr.wants_tensors() {
            let nm = trace::name("fine", Some(side), None);
            let data = TraceData::Hwc {
                h: h8,
                w: w8,
                c: cf,
                data: &fine[..n8 * cf],
            };
            tr.tensor(nm.as_str(), data);
        }
    }
}

/// The int8 fusion.
pub struct Int8Fusion<'w> {
    convs: [QWeight<'w>; 5],
    dims: Dims,
}

impl<'w> Int8Fusion<'w> {
    /// Nothing resolved yet.
    pub(crate) const EMPTY: Int8Fusion<'w> = Int8Fusion {
        convs: [QWeight::EMPTY; 5],
        dims: Dims::EMPTY,
    };

    pub(crate) fn new(r: &Resolver<'_, 'w>) -> Result<Self, Error> {
        use TensorKind::*;
        let q = |w, b| r.qweight(key(w), Some(key(b)), true, false);
        Ok(Int8Fusion {
            convs: [
                q(Proj2Weight, Proj2Bias)?,
                q(Proj4Weight, Proj4Bias)?,
                q(Proj8Weight, Proj8Bias)?,
                q(FusionMergeWeight, FusionMergeBias)?,
                q(ResidualWeight, ResidualBias)?,
            ],
            dims: Dims::of(r),
        })
    }

    /// `fine` `[N8][c_f]` int8 from `p2`, `p4`, `feat8` (int8); `tmp` holds `5 c_f` bytes.
    /// `words` (the plan's `fusion_w`, dead backbone scratch) takes the five layers' rows
    /// unpacked once for the `N8` tokens where it is long enough (on the M7; the same bits as
    /// without, since the int32 dots are exact: [`PreparedIn`]).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        p2: &[i8],
        p4: &[i8],
        feat8: &[i8],
        fine: &mut [i8],
        tmp: &mut [i8],
        n8: usize,
        mut words: &mut [u32],
    ) {
        let Dims { c2, c4, d, c_f: cf } = self.dims;
        let (cat, rest) = tmp.split_at_mut(3 * cf);
        let (fused, rest) = rest.split_at_mut(cf);
        let res = &mut rest[..cf];
        let [p2w, p4w, p8w, mw, rw] = &self.convs;
        let mut prep = |q: &QWeight<'_>, n_in| PreparedIn::prepare(&mut words, q.w, n_in, n_in, cf);
        let layers = [
            (p2w, prep(p2w, c2)),
            (p4w, prep(p4w, c4)),
            (p8w, prep(p8w, d)),
            (mw, prep(mw, 3 * cf)),
            (rw, prep(rw, c2)),
        ];
        let [l2, l4, l8, lm, lr] = &layers;
        let acc = &mut [0i32; MAX_OUT];
        for t in 0..n8 {
            let x2 = &p2[t * c2..(t + 1) * c2];
            dense(l2, x2, false, &mut cat[..cf], acc);
            dense(
                l4,
                &p4[t * c4..(t + 1) * c4],
                false,
                &mut cat[cf..2 * cf],
                acc,
            );
            dense(
                l8,
                &feat8[t * d..(t + 1) * d],
                false,
                &mut cat[2 * cf..],
                acc,
            );
            dense(lm, cat, true, fused, acc);
            dense(lr, x2, false, res, acc);
            let f = &mut fine[t * cf..(t + 1) * cf];
            for ((o, &a), &b) in f.iter_mut().zip(fused.iter()).zip(res.iter()) {
                *o = sat_i8(a as i32 + b as i32);
            }
        }
    }
}

/// Most outputs of a fusion layer that take the prepared rows (`c_f`; the shipped model has 32).
const MAX_OUT: usize = 64;

/// One dense layer of the int8 fusion: [`crate::kernels::linear::linear_rq_i8_fast`], its dots from the prepared rows
/// when there are any ([`PreparedIn::linear_rq`]).
#[inline(always)]
fn dense(
    l: &(&QWeight<'_>, PreparedIn<'_>),
    x: &[i8],
    relu: bool,
    out: &mut [i8],
    acc: &mut [i32; MAX_OUT],
) {
    let (q, p) = l;
    p.linear_rq(x, q.w, q.b, q.rq, relu, out, acc);
}
