//! RepVGG backbone (fused 3x3 conv + bias + ReLU per block) of the quantized matcher: whole
//! block outputs `[h][c][w]` ping-pong between two arena maps; the taps pool F(1/2) by 4 and
//! F(1/4) by 2 to 1/8 and write F(1/8) as tokens `[N8][d]`.

use crate::blob::{TensorKey, TensorKind};
use crate::config::{Config, MAX_BLOCKS_PER_STAGE, N_STAGES};
use crate::error::Error;
use crate::kernels::conv3x3::{conv3x3_row_i8_fast, conv3x3_row_u8_i8_fast};
use crate::kernels::pool::{avg_pool_accumulate_row_f32, avg_pool_accumulate_row_i8};
use crate::pipeline::Frame;
use crate::quant::div_round;
use crate::quantized::sites::zero_point;
use crate::quantized::{FloatWeight, Observer, QWeight, Resolver, Site};

/// Most backbone blocks.
pub const MAX_BLOCKS: usize = N_STAGES * MAX_BLOCKS_PER_STAGE;

/// One block's geometry.
#[derive(Clone, Copy, Default, Debug)]
pub struct BlockGeom {
    pub c_in: usize,
    pub c_out: usize,
    pub stride: usize,
    pub w_in: usize,
    pub h_in: usize,
    /// `Some(s)` for the last block of stage `s`.
    pub ends_stage: Option<usize>,
}

impl BlockGeom {
    /// No block (the fill of unused entries).
    pub const EMPTY: BlockGeom = BlockGeom {
        c_in: 0,
        c_out: 0,
        stride: 1,
        w_in: 0,
        h_in: 0,
        ends_stage: None,
    };

    pub fn w_out(&self) -> usize {
        (self.w_in - 1) / self.stride + 1
    }
    pub fn h_out(&self) -> usize {
        (self.h_in - 1) / self.stride + 1
    }
}

/// Every block's geometry for one frame size.
#[derive(Clone, Copy, Debug)]
pub struct Geometry {
    pub blocks: [BlockGeom; MAX_BLOCKS],
    pub n: usize,
    pub c2: usize,
    pub c4: usize,
    pub d: usize,
}

impl Geometry {
    /// No blocks (the start of [`Geometry::fill`]).
    pub const EMPTY: Geometry = Geometry {
        blocks: [BlockGeom::EMPTY; MAX_BLOCKS],
        n: 0,
        c2: 0,
        c4: 0,
        d: 0,
    };

    pub fn new(cfg: &Config, width: usize, height: usize) -> Self {
        let mut g = Geometry::EMPTY;
        g.fill(cfg, width, height);
        g
    }

    /// Sets `self` to [`Geometry::new`]`(cfg, width, height)` in place (no by-value copy of
    /// the block table, which matters on a small stack).
    pub fn fill(&mut self, cfg: &Config, width: usize, height: usize) {
        self.blocks.fill(BlockGeom::EMPTY);
        let (mut n, mut w, mut h) = (0, width, height);
        for s in 0..N_STAGES {
            for b in 0..cfg.blocks[s] {
                let (c_in, c_out, stride) = cfg.block_io(s, b);
                let g = BlockGeom {
                    c_in,
                    c_out,
                    stride,
                    w_in: w,
                    h_in: h,
                    ends_stage: (b + 1 == cfg.blocks[s]).then_some(s),
                };
                w = g.w_out();
                h = g.h_out();
                self.blocks[n] = g;
                n += 1;
            }
        }
        self.n = n;
        self.c2 = cfg.widths[1];
        self.c4 = cfg.widths[2];
        self.d = cfg.d_model;
    }
}

/// Input rows of one output row: frame pixels (first block) or a map's rows.
enum Rows<'r, T> {
    Frame([Option<&'r [u8]>; 3]),
    Map([Option<&'r [T]>; 3]),
}

/// Runs every block over the frame: `conv(l, rows, out_row)` computes output row `y` of block
/// `l`, then `tap(l, y, out_row)` sees it.
fn drive<T: Copy>(
    geo: &Geometry,
    frame: &Frame<'_>,
    maps: [&mut [T]; 2],
    mut conv: impl FnMut(usize, Rows<'_, T>, &mut [T]),
    mut tap: impl FnMut(usize, usize, &mut [T]),
) {
    let [m0, m1] = maps;
    for l in 0..geo.n {
        let b = geo.blocks[l];
        let (src, dst): (&[T], &mut [T]) = if l % 2 == 0 {
            (&*m1, &mut *m0)
        } else {
            (&*m0, &mut *m1)
        };
        let (row_in, row_out) = (b.c_in * b.w_in, b.c_out * b.w_out());
        for y in 0..b.h_out() {
            let c = (y * b.stride) as isize;
            let ok = |r: isize| r >= 0 && (r as usize) < b.h_in;
            let pick = [c - 1, c, c + 1];
            let rows =
                if l == 0 {
                    Rows::Frame(pick.map(|r| {
                        ok(r).then(|| {
                            &frame.data
                                [r as usize * frame.stride..r as usize * frame.stride + frame.width]
                        })
                    }))
                } else {
                    Rows::Map(pick.map(|r| {
                        ok(r).then(|| &src[r as usize * row_in..(r as usize + 1) * row_in])
                    }))
                };
            let out = &mut dst[y * row_out..(y + 1) * row_out];
            conv(l, rows, out);
            tap(l, y, out);
        }
    }
}

/// Writes row `y` (`[d][w8]`) of F(1/8) into the tokens `feat8` `[N8][d]`.
fn tokens<T: Copy>(row: &[T], d: usize, w8: usize, y: usize, feat8: &mut [T]) {
    for x in 0..w8 {
        for ch in 0..d {
            feat8[(y * w8 + x) * d + ch] = row[ch * w8 + x];
        }
    }
}

/// The float backbone (f32 or f16 weights).
pub struct FloatBackbone<'w, W: FloatWeight> {
    geo: Geometry,
    weights: [(&'w [W], &'w [W]); MAX_BLOCKS],
}

impl<'w, W: FloatWeight> FloatBackbone<'w, W> {
    /// Nothing resolved yet (the start of [`FloatBackbone::init`]).
    pub(crate) const EMPTY: FloatBackbone<'w, W> = FloatBackbone {
        geo: Geometry::EMPTY,
        weights: [(&[], &[]); MAX_BLOCKS],
    };

    /// Resolves every block's weights for `width x height` frames into `self`, in place.
    pub(crate) fn init(
        &mut self,
        r: &Resolver<'_, 'w>,
        width: usize,
        height: usize,
    ) -> Result<(), Error> {
        let cfg = r.model.config();
        self.geo.fill(cfg, width, height);
        self.weights.fill((&[], &[]));
        let mut n = 0;
        for s in 0..N_STAGES {
            for b in 0..cfg.blocks[s] {
                self.weights[n] = (
                    r.float(TensorKey::new(TensorKind::BackboneWeight, s, b))?,
                    r.float(TensorKey::new(TensorKind::BackboneBias, s, b))?,
                );
                n += 1;
            }
        }
        Ok(())
    }

    /// F(1/8) tokens into `feat8`, pooled F(1/2), F(1/4) into `p2`, `p4` (`[N8][C]`);
    /// `tmp` holds `3 W` f32.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        frame: &Frame<'_>,
        maps: [&mut [f32]; 2],
        tmp: &mut [f32],
        feat8: &mut [f32],
        p2: &mut [f32],
        p4: &mut [f32],
        obs: &mut impl Observer,
    ) {
        let geo = &self.geo;
        p2.fill(0.0);
        p4.fill(0.0);
        let conv = |l: usize, rows: Rows<'_, f32>, out: &mut [f32]| {
            let (b, (w, bias)) = (&geo.blocks[l], self.weights[l]);
            match rows {
                Rows::Frame(r) => W::conv3x3_row_u8(
                    r,
                    b.w_in,
                    b.stride,
                    w,
                    bias,
                    true,
                    &mut tmp[..3 * b.w_in],
                    out,
                ),
                Rows::Map(r) => W::conv3x3_row(r, b.c_in, b.w_in, b.stride, w, bias, true, out),
            }
        };
        let tap = |l: usize, y: usize, row: &mut [f32]| {
            let b = &geo.blocks[l];
            if obs.wants() {
                obs.observe(Site::Block(l), row);
            }
            let row = &*row;
            let w = b.w_out();
            match b.ends_stage {
                Some(1) => avg_pool_accumulate_row_f32(
                    row,
                    geo.c2,
                    w,
                    4,
                    &mut p2[(y / 4) * (w / 4) * geo.c2..][..(w / 4) * geo.c2],
                ),
                Some(2) => avg_pool_accumulate_row_f32(
                    row,
                    geo.c4,
                    w,
                    2,
                    &mut p4[(y / 2) * (w / 2) * geo.c4..][..(w / 2) * geo.c4],
                ),
                Some(3) => tokens(row, geo.d, w, y, feat8),
                _ => {}
            }
        };
        drive(geo, frame, maps, conv, tap);
        for v in p2.iter_mut() {
            *v *= 1.0 / 16.0;
        }
        for v in p4.iter_mut() {
            *v *= 1.0 / 4.0;
        }
    }
}

/// The int8 backbone.
pub struct Int8Backbone<'w> {
    geo: Geometry,
    blocks: [QWeight<'w>; MAX_BLOCKS],
    /// `[input, output]` zero points of each block (`sites::zero_point`).
    zp: [[i32; 2]; MAX_BLOCKS],
}

impl<'w> Int8Backbone<'w> {
    /// Nothing resolved yet (the start of [`Int8Backbone::init`]).
    pub(crate) const EMPTY: Int8Backbone<'w> = Int8Backbone {
        geo: Geometry::EMPTY,
        blocks: [QWeight::EMPTY; MAX_BLOCKS],
        zp: [[0; 2]; MAX_BLOCKS],
    };

    /// Resolves every block's weights for `width x height` frames into `self`, in place: the
    /// backbone is the largest part of the int8 network (4.9 KB on a 32-bit target), and
    /// building it by value cost its size again on the stack for every move.
    pub(crate) fn init(
        &mut self,
        r: &Resolver<'_, 'w>,
        width: usize,
        height: usize,
    ) -> Result<(), Error> {
        let cfg = r.model.config();
        self.geo.fill(cfg, width, height);
        self.blocks.fill(QWeight::EMPTY);
        self.zp.fill([0; 2]);
        let mut n = 0;
        for s in 0..N_STAGES {
            for b in 0..cfg.blocks[s] {
                let key = TensorKey::new(TensorKind::BackboneWeight, s, b);
                let bias = TensorKey::new(TensorKind::BackboneBias, s, b);
                self.blocks[n] = r.qweight(key, Some(bias), true, false)?;
                let x_zp = n
                    .checked_sub(1)
                    .map_or(0, |p| zero_point(cfg, Site::Block(p)));
                self.zp[n] = [x_zp, zero_point(cfg, Site::Block(n))];
                n += 1;
            }
        }
        Ok(())
    }

    /// As the float backbone, in int8: `p2acc`, `p4acc` are the int32 pooling sums, `p2`, `p4`
    /// their rounded means (the scales and zero points of the stage outputs: the mean of
    /// `q` is the `q` of the mean).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        frame: &Frame<'_>,
        maps: [&mut [i8]; 2],
        feat8: &mut [i8],
        p2acc: &mut [i32],
        p4acc: &mut [i32],
        p2: &mut [i8],
        p4: &mut [i8],
    ) {
        let geo = &self.geo;
        p2acc.fill(0);
        p4acc.fill(0);
        let conv = |l: usize, rows: Rows<'_, i8>, out: &mut [i8]| {
            let (b, q) = (&geo.blocks[l], &self.blocks[l]);
            let bias = q.b.unwrap_or_default();
            match rows {
                Rows::Frame(r) => conv3x3_row_u8_i8_fast(
                    r,
                    b.w_in,
                    b.stride,
                    q.w,
                    bias,
                    q.rq,
                    self.zp[l][1],
                    true,
                    out,
                ),
                Rows::Map(r) => conv3x3_row_i8_fast(
                    r, b.c_in, b.w_in, b.stride, q.w, bias, q.rq, self.zp[l], true, out,
                ),
            }
        };
        let tap = |l: usize, y: usize, row: &mut [i8]| {
            let row = &*row;
            let b = &geo.blocks[l];
            let w = b.w_out();
            match b.ends_stage {
                Some(1) => avg_pool_accumulate_row_i8(
                    row,
                    geo.c2,
                    w,
                    4,
                    &mut p2acc[(y / 4) * (w / 4) * geo.c2..][..(w / 4) * geo.c2],
                ),
                Some(2) => avg_pool_accumulate_row_i8(
                    row,
                    geo.c4,
                    w,
                    2,
                    &mut p4acc[(y / 2) * (w / 2) * geo.c4..][..(w / 2) * geo.c4],
                ),
                Some(3) => tokens(row, geo.d, w, y, feat8),
                _ => {}
            }
        };
        drive(geo, frame, maps, conv, tap);
        for (q, &s) in p2.iter_mut().zip(p2acc.iter()) {
            *q = div_round(s, 16) as i8;
        }
        for (q, &s) in p4.iter_mut().zip(p4acc.iter()) {
            *q = div_round(s, 4) as i8;
        }
    }
}
