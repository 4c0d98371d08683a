//! RepVGG backbone (fused: one 3x3 conv + bias + ReLU per block), streamed row by row.
//!
//! Each block owns a ring of its last three input rows (`[3][c_in][w_in]`). The rows travel
//! depth first: as soon as a block has the rows one output row needs, it computes that row
//! straight into the next block's ring and the next block runs before the current one goes on,
//! so no full-resolution map is ever stored. Taps on the way: F(1/2) (the last block of stage 1)
//! and F(1/4) (stage 2) are average-pooled to 1/8 as they pass (`p2`, `p4`); F(1/8) (stage 3)
//! is written as tokens `[N8][d]`.

use crate::blob::{Model, TensorKey, TensorKind};
use crate::config::{Config, MAX_BLOCKS_PER_STAGE, N_STAGES};
use crate::error::Error;
use crate::kernels::conv3x3::{conv3x3_row_f32, conv3x3_row_u8_f32};
use crate::kernels::pool::avg_pool_accumulate_row_f32;
use crate::pipeline::trace::{self, Trace, TraceData};
use crate::pipeline::Frame;

/// Most backbone blocks.
pub const MAX_BLOCKS: usize = N_STAGES * MAX_BLOCKS_PER_STAGE;

/// One fused block's weights and geometry.
#[derive(Clone, Copy, Default)]
struct Block<'w> {
    /// `[c_out][c_in][3][3]`.
    weight: &'w [f32],
    /// `[c_out]`.
    bias: &'w [f32],
    c_in: usize,
    c_out: usize,
    stride: usize,
    w_in: usize,
    h_in: usize,
    /// Offset of this block's ring inside the `rings` region.
    ring_off: usize,
    /// Stage whose output this block ends (`Some(s)` for the last block of stage s).
    ends_stage: Option<usize>,
}

impl Block<'_> {
    fn w_out(&self) -> usize {
        (self.w_in - 1) / self.stride + 1
    }
    fn h_out(&self) -> usize {
        (self.h_in - 1) / self.stride + 1
    }
    fn ring_len(&self) -> usize {
        3 * self.c_in * self.w_in
    }
}

/// The backbone's weights, resolved once.
pub struct Backbone<'w> {
    blocks: [Block<'w>; MAX_BLOCKS],
    n: usize,
    c2: usize,
    c4: usize,
    d: usize,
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
        let cfg: &Config = model.config();
        let mut blocks = [Block::default(); MAX_BLOCKS];
        let mut n = 0;
        let (mut w, mut h, mut ring_off) = (width, height, 0);
        for s in 0..N_STAGES {
            for b in 0..cfg.blocks[s] {
                let (c_in, c_out, stride) = cfg.block_io(s, b);
                let blk = Block {
                    weight: model.f32(TensorKey::new(TensorKind::BackboneWeight, s, b))?,
                    bias: model.f32(TensorKey::new(TensorKind::BackboneBias, s, b))?,
                    c_in,
                    c_out,
                    stride,
                    w_in: w,
                    h_in: h,
                    ring_off,
                    ends_stage: (b + 1 == cfg.blocks[s]).then_some(s),
                };
                ring_off += blk.ring_len();
                w = blk.w_out();
                h = blk.h_out();
                blocks[n] = blk;
                n += 1;
            }
        }
        if ring_off != crate::arena::rings_len(cfg, width) || w * 8 != width || h * 8 != height {
            return Err(Error::Internal { code: 10 });
        }
        Ok(Backbone {
            blocks,
            n,
            c2: cfg.widths[1],
            c4: cfg.widths[2],
            d: cfg.d_model,
        })
    }

    /// Runs the backbone on `frame`: `rings` (`arena::rings_len`) and `last_row` (`[d][W8]`)
    /// are scratch; the results go to `out`. Traces `feat_2`, `feat_4`, `feat_8` row by row.
    pub fn run(
        &self,
        frame: &Frame<'_>,
        side: usize,
        rings: &mut [f32],
        last_row: &mut [f32],
        out: &mut BackboneOut<'_>,
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        let n = self.n;
        let mut received = [0usize; MAX_BLOCKS];
        let mut emitted = [0usize; MAX_BLOCKS];
        received[0] = frame.height; // the frame is random access
        out.p2.fill(0.0);
        out.p4.fill(0.0);
        let mut l = 0;
        loop {
            let b = &self.blocks[l];
            let e = emitted[l];
            let need = (e * b.stride + 1).min(b.h_in - 1);
            if e < b.h_out() && received[l] > need {
                self.emit(l, e, frame, rings, last_row, out, side, tr)?;
                emitted[l] += 1;
                if l + 1 < n {
                    received[l + 1] += 1;
                    l += 1;
                }
            } else if l == 0 {
                break;
            } else {
                l -= 1;
            }
        }
        if emitted[n - 1] != self.blocks[n - 1].h_out() {
            return Err(Error::Internal { code: 11 });
        }
        Ok(())
    }

    /// Computes output row `y` of block `l` into the next block's ring (or `last_row`), then
    /// taps it.
    #[allow(clippy::too_many_arguments)]
    fn emit(
        &self,
        l: usize,
        y: usize,
        frame: &Frame<'_>,
        rings: &mut [f32],
        last_row: &mut [f32],
        out: &mut BackboneOut<'_>,
        side: usize,
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        let b = &self.blocks[l];
        let last = l + 1 == self.n;
        let split = if last {
            rings.len()
        } else {
            self.blocks[l + 1].ring_off
        };
        let (lo, hi) = rings.split_at_mut(split);
        let ring = &mut lo[b.ring_off..b.ring_off + b.ring_len()];
        let row_len_out = b.c_out * b.w_out();
        let dst: &mut [f32] = if last {
            &mut last_row[..row_len_out]
        } else {
            &mut hi[(y % 3) * row_len_out..(y % 3 + 1) * row_len_out]
        };
        let c = (y * b.stride) as isize;
        let in_range = |r: isize| r >= 0 && (r as usize) < b.h_in;
        if l == 0 {
            let rows = [c - 1, c, c + 1].map(|r| in_range(r).then(|| frame.row(r as usize)));
            if b.c_in != 1 {
                return Err(Error::Unsupported {
                    what: "multi-channel input",
                });
            }
            conv3x3_row_u8_f32(rows, b.w_in, b.stride, b.weight, b.bias, true, ring, dst);
        } else {
            let row_len_in = b.c_in * b.w_in;
            let ring = &*ring;
            let rows = [c - 1, c, c + 1].map(|r| {
                in_range(r).then(|| {
                    let slot = r as usize % 3;
                    &ring[slot * row_len_in..(slot + 1) * row_len_in]
                })
            });
            conv3x3_row_f32(rows, b.c_in, b.w_in, b.stride, b.weight, b.bias, true, dst);
        }
        let dst = &*dst;
        let (w_out, h_out) = (b.w_out(), b.h_out());
        match b.ends_stage {
            Some(1) => {
                self.pool(dst, self.c2, w_out, y, 4, out.p2);
                if tr.wants_tensors() {
                    let nm = trace::name("feat_2", Some(side), None);
                    let data = TraceData::ChwRow {
                        c: self.c2,
                        h: h_out,
                        w: w_out,
                        y,
                        data: dst,
                    };
                    tr.tensor(nm.as_str(), data);
                }
            }
            Some(2) => {
                self.pool(dst, self.c4, w_out, y, 2, out.p4);
                if tr.wants_tensors() {
                    let nm = trace::name("feat_4", Some(side), None);
                    let data = TraceData::ChwRow {
                        c: self.c4,
                        h: h_out,
                        w: w_out,
                        y,
                        data: dst,
                    };
                    tr.tensor(nm.as_str(), data);
                }
            }
            Some(3) => {
                let d = self.d;
                for x in 0..w_out {
                    let tok = &mut out.feat8[(y * w_out + x) * d..(y * w_out + x + 1) * d];
                    for (ch, t) in tok.iter_mut().enumerate() {
                        *t = dst[ch * w_out + x];
                    }
                }
                if tr.wants_tensors() {
                    let nm = trace::name("feat_8", Some(side), None);
                    let data = TraceData::ChwRow {
                        c: d,
                        h: h_out,
                        w: w_out,
                        y,
                        data: dst,
                    };
                    tr.tensor(nm.as_str(), data);
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Adds row `y` (`[c][w]`) to the `f x f` average pool `p` (`[H8][W8][c]`).
    fn pool(&self, row: &[f32], c: usize, w: usize, y: usize, f: usize, p: &mut [f32]) {
        let w8 = w / f;
        let pr = &mut p[(y / f) * w8 * c..(y / f + 1) * w8 * c];
        avg_pool_accumulate_row_f32(row, c, w, f, pr);
        if y % f == f - 1 {
            let r = 1.0 / (f * f) as f32;
            for v in pr.iter_mut() {
                *v *= r;
            }
        }
    }
}
