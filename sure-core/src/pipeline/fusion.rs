//! Spatial fusion to 1/8 (paper eq. 4), per coarse cell:
//! `F_fused = relu(merge(concat(proj2(p2), proj4(p4), proj8(F(1/8)))))`,
//! `F_f = F_fused + residual(p2)`, with `p2 = avgpool4(F(1/2))` and `p4 = avgpool2(F(1/4))`
//! pooled by the backbone as the rows passed. Reads F(1/8) from before the attention.

use crate::blob::{Model, TensorKey, TensorKind};
use crate::error::Error;
use crate::kernels::linear::linear_f32;
use crate::pipeline::trace::{self, Trace, TraceData};

/// A 1x1 convolution `[c_out][c_in]` with bias.
#[derive(Clone, Copy)]
struct Conv1x1<'w> {
    w: &'w [f32],
    b: &'w [f32],
}

impl<'w> Conv1x1<'w> {
    fn new(model: &Model<'w>, w: TensorKind, b: TensorKind) -> Result<Self, Error> {
        Ok(Conv1x1 {
            w: model.f32(TensorKey::new(w, 0, 0))?,
            b: model.f32(TensorKey::new(b, 0, 0))?,
        })
    }
}

pub struct Fusion<'w> {
    proj2: Conv1x1<'w>,
    proj4: Conv1x1<'w>,
    proj8: Conv1x1<'w>,
    merge: Conv1x1<'w>,
    residual: Conv1x1<'w>,
    c2: usize,
    c4: usize,
    d: usize,
    c_f: usize,
}

impl<'w> Fusion<'w> {
    pub fn new(model: &Model<'w>) -> Result<Self, Error> {
        use TensorKind::*;
        let cfg = model.config();
        Ok(Fusion {
            proj2: Conv1x1::new(model, Proj2Weight, Proj2Bias)?,
            proj4: Conv1x1::new(model, Proj4Weight, Proj4Bias)?,
            proj8: Conv1x1::new(model, Proj8Weight, Proj8Bias)?,
            merge: Conv1x1::new(model, FusionMergeWeight, FusionMergeBias)?,
            residual: Conv1x1::new(model, ResidualWeight, ResidualBias)?,
            c2: cfg.widths[1],
            c4: cfg.widths[2],
            d: cfg.d_model,
            c_f: cfg.c_f,
        })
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
        let cf = self.c_f;
        let (cat, rest) = tmp.split_at_mut(3 * cf);
        let (fused, rest) = rest.split_at_mut(cf);
        let res = &mut rest[..cf];
        for t in 0..h8 * w8 {
            let x2 = &p2[t * self.c2..(t + 1) * self.c2];
            let x4 = &p4[t * self.c4..(t + 1) * self.c4];
            let x8 = &feat8[t * self.d..(t + 1) * self.d];
            linear_f32(x2, self.proj2.w, Some(self.proj2.b), &mut cat[..cf]);
            linear_f32(x4, self.proj4.w, Some(self.proj4.b), &mut cat[cf..2 * cf]);
            linear_f32(x8, self.proj8.w, Some(self.proj8.b), &mut cat[2 * cf..]);
            linear_f32(cat, self.merge.w, Some(self.merge.b), fused);
            for v in fused.iter_mut() {
                *v = v.max(0.0);
            }
            linear_f32(x2, self.residual.w, Some(self.residual.b), res);
            let f = &mut fine[t * cf..(t + 1) * cf];
            for ((o, &a), &b) in f.iter_mut().zip(fused.iter()).zip(res.iter()) {
                *o = a + b;
            }
            if tr.wants_tensors() {
                // F_fused is not stored as a map, so it is traced cell by cell.
                let nm = trace::name("fused", Some(side), None);
                tr.tensor(
                    nm.as_str(),
                    TraceData::Token {
                        h: h8,
                        w: w8,
                        c: cf,
                        t,
                        data: fused,
                    },
                );
            }
        }
        if tr.wants_tensors() {
            let nm = trace::name("fine", Some(side), None);
            tr.tensor(
                nm.as_str(),
                TraceData::Hwc {
                    h: h8,
                    w: w8,
                    c: cf,
                    data: &fine[..h8 * w8 * cf],
                },
            );
        }
    }
}
