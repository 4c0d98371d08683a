//! RepVGG backbone (fused 3x3 conv + bias + ReLU per block), float (the f32 reference's too)
//! and int8, streamed row by row: every block after the
//! first owns a ring of its last three input rows `[3][c_in][w_in]`, and a row travels depth
//! first through the blocks as soon as the next block has what one of its output rows needs,
//! so no whole block output is ever stored (at QVGA the rings are 19,200 activations where the
//! two whole maps were 307,200). The taps pool F(1/2) by 4 and F(1/4) by 2 to 1/8 and write
//! F(1/8) as tokens `[N8][d]`; the int8 pooling sums are kept for one band of 1/8 rows only.
//!
//! `drive_whole` (tests only) is the former whole-map driver, kept as the reference the
//! streamed one is tested against bit for bit.

use crate::blob::{TensorKey, TensorKind};
use crate::config::{Config, MAX_BLOCKS_PER_STAGE, N_STAGES};
use crate::error::Error;
use crate::kernels::conv3x3::{
    conv3x3_row_f32, conv3x3_row_i8_gemm, conv3x3_row_i8_wino, conv3x3_row_u8_f32,
    conv3x3_row_u8_i8_gemm, im2col_len, pixel_patches_len, wino_serves, wino_words, ConvRowI8,
};
use crate::kernels::pool::{avg_pool_accumulate_row_f32, avg_pool_accumulate_row_i8};
use crate::pipeline::trace::Trace;
use crate::pipeline::Frame;
use crate::quant::div_round;
use crate::quantized::sites::zero_point;
use crate::quantized::{FloatWeight, QWeight, Resolver, Site};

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
    /// Offset (elements) of this block's input ring in the rings region (0 for the first
    /// block, which reads the frame).
    pub ring_off: usize,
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
        ring_off: 0,
    };

    pub fn w_out(&self) -> usize {
        (self.w_in - 1) / self.stride + 1
    }
    pub fn h_out(&self) -> usize {
        (self.h_in - 1) / self.stride + 1
    }
    /// Elements of this block's input ring (none for the first block).
    fn ring_len(&self, first: bool) -> usize {
        if first {
            0
        } else {
            3 * self.c_in * self.w_in
        }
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

    /// End (elements) of the last block's ring: what `drive` needs of the rings region.
    pub fn rings_end(&self) -> usize {
        match self.n.checked_sub(1) {
            Some(l) => self.blocks[l].ring_off + self.blocks[l].ring_len(l == 0),
            None => 0,
        }
    }

    /// Elements of one output row of the last block: what `drive` needs of `last`.
    pub fn last_row(&self) -> usize {
        match self.n.checked_sub(1) {
            Some(l) => self.blocks[l].c_out * self.blocks[l].w_out(),
            None => 0,
        }
    }

    pub fn new(cfg: &Config, width: usize, height: usize) -> Self {
        let mut g = Geometry::EMPTY;
        g.fill(cfg, width, height);
        g
    }

    /// Sets `self` to [`Geometry::new`]`(cfg, width, height)` in place (no by-value copy of
    /// the block table, which matters on a small stack).
    pub fn fill(&mut self, cfg: &Config, width: usize, height: usize) {
        self.blocks.fill(BlockGeom::EMPTY);
        let (mut n, mut w, mut h, mut ring_off) = (0, width, height, 0);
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
                    ring_off,
                };
                ring_off += g.ring_len(n == 0);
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

/// Elements of the streamed backbone's rings: three input rows `[c_in][w_in]` of every block
/// but the first (the arena plan's `rings` region, in activations).
pub const fn ring_elems(cfg: &Config, width: usize) -> usize {
    backbone_sizes(cfg, width).0
}

/// Bytes of the int8 backbone's conv scratch (a whole number of words): the largest block's,
/// the Winograd transforms of a stride-1 block (`kernels::conv3x3::wino_words`), or the
/// im2col patch row `9 c_in w_out` (`kernels::conv3x3::im2col_len`) of another, for the
/// first block with its three input rows as int8.
pub const fn conv_scratch_bytes(cfg: &Config, width: usize) -> usize {
    backbone_sizes(cfg, width).1
}

/// [`ring_elems`] and [`conv_scratch_bytes`], from one walk over the blocks.
const fn backbone_sizes(cfg: &Config, width: usize) -> (usize, usize) {
    let (mut rings, mut most, mut w, mut first) = (0, 0, width, true);
    let mut s = 0;
    while s < N_STAGES {
        let mut b = 0;
        while b < cfg.blocks[s] {
            let (c_in, c_out, stride) = cfg.block_io(s, b);
            let n = if first {
                first_scratch_bytes(c_in, w, stride)
            } else {
                rings += 3 * c_in * w;
                block_scratch_bytes(c_in, c_out, w, stride)
            };
            if n > most {
                most = n;
            }
            first = false;
            w = (w - 1) / stride + 1;
            b += 1;
        }
        s += 1;
    }
    (rings, most)
}

/// The three input rows `c - 1, c, c + 1` (`c = y * stride`) of output row `y` of block `b`
/// (`None` outside the image: zero padding), taken by `get`.
fn pick<'r, R>(b: &BlockGeom, y: usize, get: impl Fn(usize) -> &'r R) -> [Option<&'r R>; 3]
where
    R: ?Sized + 'r,
{
    let c = (y * b.stride) as isize;
    [c - 1, c, c + 1].map(|r| (r >= 0 && (r as usize) < b.h_in).then(|| get(r as usize)))
}

/// The streaming order: calls `step(l, y)` for output row `y` of block `l` in the order
/// [`drive`] computes them, and returns whether every block emitted all its rows (which
/// depends on the geometry alone: [`Geometry::check_schedule`] proves it once, in `init`). A
/// block runs as soon as its next output row's inputs are in its ring (depth first), and a
/// ring slot is overwritten only when no later output row of its block needs it: with three
/// slots, row `r` lives in slot `r % 3`, and output row `y` needs rows `y s - 1 ..= y s + 1`,
/// all received before row `y s + 2` arrives.
fn schedule(geo: &Geometry, mut step: impl FnMut(usize, usize)) -> bool {
    let n = geo.n;
    if n == 0 {
        return false;
    }
    let mut received = [0usize; MAX_BLOCKS];
    let mut emitted = [0usize; MAX_BLOCKS];
    received[0] = geo.blocks[0].h_in; // the frame is random access
    let mut l = 0;
    loop {
        let b = geo.blocks[l];
        let y = emitted[l];
        let need = (y * b.stride + 1).min(b.h_in - 1);
        if y < b.h_out() && received[l] > need {
            step(l, y);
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
    emitted[n - 1] == geo.blocks[n - 1].h_out()
}

impl Geometry {
    /// That the streaming order emits every row of every block for this geometry (`init`
    /// calls it, so [`drive`] need not check it per frame).
    pub fn check_schedule(&self) -> Result<(), Error> {
        if schedule(self, |_, _| {}) {
            Ok(())
        } else {
            Err(Error::Internal { code: 11 })
        }
    }
}

/// Runs every block over the frame in the order of [`schedule`]: `conv(l, rows, out_row)`
/// computes output row `y` of block `l` into the next block's ring (or `last` for the last
/// block), then `tap(l, y, out_row)` sees it. `rings` holds [`ring_elems`] activations,
/// `last` one output row of the last block (`BufferTooSmall` otherwise).
fn drive<T: Copy>(
    geo: &Geometry,
    frame: &Frame<'_>,
    rings: &mut [T],
    last: &mut [T],
    mut conv: impl FnMut(usize, Rows<'_, T>, &mut [T]),
    mut tap: impl FnMut(usize, usize, &mut [T]),
) -> Result<(), Error> {
    let n = geo.n;
    if n == 0 || rings.len() < geo.rings_end() || last.len() < geo.last_row() {
        return Err(Error::BufferTooSmall {
            needed: geo.rings_end().max(1),
            got: rings.len(),
        });
    }
    // The schedule's rows are the geometry's: the frame must be its size.
    frame.check(geo.blocks[0].w_in, geo.blocks[0].h_in)?;
    schedule(geo, |l, y| {
        let b = geo.blocks[l];
        let row_out = b.c_out * b.w_out();
        let split = if l + 1 < n {
            geo.blocks[l + 1].ring_off
        } else {
            rings.len()
        };
        let (mine, next) = rings.split_at_mut(split);
        let out: &mut [T] = if l + 1 < n {
            &mut next[(y % 3) * row_out..(y % 3 + 1) * row_out]
        } else {
            &mut last[..row_out]
        };
        let rows = if l == 0 {
            Rows::Frame(pick(&b, y, |r| frame.row(r)))
        } else {
            let row_in = b.c_in * b.w_in;
            let ring = &mine[b.ring_off..b.ring_off + 3 * row_in];
            Rows::Map(pick(&b, y, |r| {
                &ring[(r % 3) * row_in..(r % 3 + 1) * row_in]
            }))
        };
        conv(l, rows, out);
        tap(l, y, out);
    });
    Ok(())
}

/// The former whole-map driver: every block's whole output `[h][c][w]` ping-pongs between two
/// maps. The reference that [`drive`] is tested against.
#[cfg(test)]
fn drive_whole<T: Copy>(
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
            let rows = if l == 0 {
                Rows::Frame(pick(&b, y, |r| frame.row(r)))
            } else {
                Rows::Map(pick(&b, y, |r| &src[r * row_in..(r + 1) * row_in]))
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
        self.geo.check_schedule()?;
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

    /// F(1/8) tokens into `feat8`, pooled F(1/2), F(1/4) into `p2`, `p4` (`[N8][C]`) of
    /// image `side`; `rings` holds [`ring_elems`] f32, `last` one row of F(1/8) (`[d][W8]`),
    /// `tmp` `3 W` f32. Traces `feat_2`, `feat_4`, `feat_8` row by row (the goldens' names)
    /// and every block's output rows as sites.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        frame: &Frame<'_>,
        side: usize,
        rings: &mut [f32],
        last: &mut [f32],
        tmp: &mut [f32],
        feat8: &mut [f32],
        p2: &mut [f32],
        p4: &mut [f32],
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        let geo = &self.geo;
        p2.fill(0.0);
        p4.fill(0.0);
        let conv = |l: usize, rows: Rows<'_, f32>, out: &mut [f32]| {
            let (b, (w, bias)) = (&geo.blocks[l], self.weights[l]);
            match rows {
                Rows::Frame(r) => conv3x3_row_u8_f32(
                    r,
                    b.w_in,
                    b.stride,
                    w,
                    bias,
                    true,
                    &mut tmp[..3 * b.w_in],
                    out,
                ),
                Rows::Map(r) => conv3x3_row_f32(r, b.c_in, b.w_in, b.stride, w, bias, true, out),
            }
        };
        let tap = |l: usize, y: usize, row: &mut [f32]| {
            let b = &geo.blocks[l];
            if tr.wants_sites() {
                tr.observe(Site::Block(l), row);
            }
            let traced = match b.ends_stage {
                Some(1) => Some("feat_2"),
                Some(2) => Some("feat_4"),
                Some(3) => Some("feat_8"),
                _ => None,
            };
            if let (Some(base), true) = (traced, tr.wants_tensors()) {
                let nm = crate::pipeline::trace::name(base, Some(side), None);
                let data = crate::pipeline::trace::TraceData::ChwRow {
                    c: b.c_out,
                    h: b.h_out(),
                    w: b.w_out(),
                    y,
                    data: row,
                };
                tr.tensor(nm.as_str(), data);
            }
            stage_tap(geo, b, y, row, feat8, p2, p4, avg_pool_accumulate_row_f32);
        };
        drive(geo, frame, rings, last, conv, tap)?;
        scale_pools(p2, p4);
        Ok(())
    }
}

/// The tap of the whole-frame pooling (the float backbone's; the int8 one pools band by band):
/// the end of stage 1 (2) summed into `p2` (`p4`) by `pool` over 4 (2) columns and rows, stage
/// 3's rows as tokens into `feat8`.
#[allow(clippy::too_many_arguments)]
fn stage_tap<T: Copy, A>(
    geo: &Geometry,
    b: &BlockGeom,
    y: usize,
    row: &[T],
    feat8: &mut [T],
    p2: &mut [A],
    p4: &mut [A],
    pool: impl Fn(&[T], usize, usize, usize, &mut [A]),
) {
    let w = b.w_out();
    let (c, f, p) = match b.ends_stage {
        Some(1) => (geo.c2, 4, p2),
        Some(2) => (geo.c4, 2, p4),
        Some(3) => return tokens(row, geo.d, w, y, feat8),
        _ => return,
    };
    pool(row, c, w, f, &mut p[(y / f) * (w / f) * c..][..(w / f) * c]);
}

/// The pooling sums to means.
fn scale_pools(p2: &mut [f32], p4: &mut [f32]) {
    for v in p2.iter_mut() {
        *v *= 1.0 / 16.0;
    }
    for v in p4.iter_mut() {
        *v *= 1.0 / 4.0;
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
    /// Nothing resolved yet (the start of [`Int8Backbone::init`]), built at run time: the
    /// tables are filled by loops instead of being copied from a constant image of the empty
    /// network in flash (`black_box` keeps the compiler from folding them back into one).
    #[inline(always)]
    pub(crate) fn empty() -> Int8Backbone<'w> {
        let (g, q) = core::hint::black_box((BlockGeom::EMPTY, QWeight::EMPTY));
        Int8Backbone {
            geo: Geometry {
                blocks: [g; MAX_BLOCKS],
                n: 0,
                c2: 0,
                c4: 0,
                d: 0,
            },
            blocks: [q; MAX_BLOCKS],
            zp: [[0; 2]; MAX_BLOCKS],
        }
    }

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
        self.geo.check_schedule()?;
        self.blocks.fill(QWeight::EMPTY);
        self.zp.fill([0; 2]);
        let mut n: usize = 0;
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

    /// As the float backbone, in int8: `rings` holds [`ring_elems`] int8, `last` one row of
    /// F(1/8), `cols` the conv scratch ([`conv_scratch_bytes`] / 4 words); `p2acc`, `p4acc` are the int32
    /// pooling sums of one band of 1/8 rows (`[W8][C]`), `p2`, `p4` their rounded means,
    /// written band by band (the scales and zero points of the stage outputs: the mean of `q`
    /// is the `q` of the mean).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        frame: &Frame<'_>,
        rings: &mut [i8],
        last: &mut [i8],
        cols: &mut [u32],
        feat8: &mut [i8],
        p2acc: &mut [i32],
        p4acc: &mut [i32],
        p2: &mut [i8],
        p4: &mut [i8],
    ) -> Result<(), Error> {
        let geo = &self.geo;
        let w8 = frame.width / 8;
        if p2acc.len() < w8 * geo.c2 || p4acc.len() < w8 * geo.c4 {
            return Err(Error::BufferTooSmall {
                needed: w8 * geo.c2.max(geo.c4),
                got: p2acc.len().min(p4acc.len()),
            });
        }
        let (p2acc, p4acc) = (&mut p2acc[..w8 * geo.c2], &mut p4acc[..w8 * geo.c4]);
        p2acc.fill(0);
        p4acc.fill(0);
        // Written out: as `Error::check_buffer(..)?` the M7's backbone took 190,720 more
        // instructions per frame (LLVM compiles the row loop below differently).
        if 4 * cols.len() < self.cols_needed() {
            return Err(Error::BufferTooSmall {
                needed: self.cols_needed(),
                got: 4 * cols.len(),
            });
        }
        let conv = |l: usize, rows: Rows<'_, i8>, out: &mut [i8]| self.conv(l, rows, cols, out);
        let tap = |l: usize, y: usize, row: &mut [i8]| {
            let b = &geo.blocks[l];
            let w = b.w_out();
            match b.ends_stage {
                Some(1) => pool_band(row, geo.c2, w, y, 4, p2acc, p2),
                Some(2) => pool_band(row, geo.c4, w, y, 2, p4acc, p4),
                Some(3) => tokens(row, geo.d, w, y, feat8),
                _ => {}
            }
        };
        drive(geo, frame, rings, last, conv, tap)
    }

    /// The conv scratch the blocks need, in bytes.
    fn cols_needed(&self) -> usize {
        let g = &self.geo;
        (0..g.n)
            .map(|l| {
                let b = &g.blocks[l];
                if l == 0 {
                    first_scratch_bytes(b.c_in, b.w_in, b.stride)
                } else {
                    block_scratch_bytes(b.c_in, b.c_out, b.w_in, b.stride)
                }
            })
            .max()
            .unwrap_or(0)
    }

    /// Output row of block `l` from its input `rows` (`cols`: the conv scratch): the first
    /// block on the frame's pixels by the im2col twin's 16-byte patches
    /// (`conv3x3_row_u8_i8_gemm`), the others by the Winograd twin at stride 1 on the target
    /// ([`WINOGRAD`]) and the im2col twin otherwise (bit-identical all to the reference
    /// twins).
    fn conv(&self, l: usize, rows: Rows<'_, i8>, cols: &mut [u32], out: &mut [i8]) {
        let (b, q) = (&self.geo.blocks[l], &self.blocks[l]);
        let layer = ConvRowI8 {
            c_in: b.c_in,
            w_in: b.w_in,
            stride: b.stride,
            weight: q.w,
            bias: q.b.unwrap_or_default(),
            rq: q.rq,
            zp: self.zp[l],
            relu: true,
        };
        match rows {
            Rows::Frame(r) => {
                let patches: &mut [i8] = bytemuck::cast_slice_mut(cols);
                // Pixels: the reference's zero point 0 (the twin's patches carry -128).
                let pixels = ConvRowI8 {
                    zp: [0, layer.zp[1]],
                    ..layer
                };
                conv3x3_row_u8_i8_gemm(r, &pixels, patches, out);
            }
            Rows::Map(r) => {
                let wino = uses_winograd(b.c_in, b.c_out, b.w_in, b.stride)
                    && conv3x3_row_i8_wino(r, &layer, cols, out);
                if !wino {
                    conv3x3_row_i8_gemm(r, &layer, bytemuck::cast_slice_mut(cols), out);
                }
            }
        }
    }
}

/// Whether the stride-1 blocks after the first take the Winograd twin: on a DSP Cortex-M,
/// where its `SMLAD` loop over int16 pairs and its `asm!` transform make a QVGA frame's
/// backbone cheaper (docs/FIRMWARE.md); the host keeps the im2col twin, whose SSE2 dot is
/// faster there. Both are bit-identical to the reference twin (`conv3x3` property suites), so
/// host and target give the same bits either way.
const WINOGRAD: bool = cfg!(all(target_arch = "arm", target_feature = "dsp"));

/// Whether a block after the first takes the Winograd twin ([`WINOGRAD`], stride 1, a shape
/// that it serves).
const fn uses_winograd(c_in: usize, c_out: usize, w_in: usize, stride: usize) -> bool {
    WINOGRAD && stride == 1 && wino_serves(c_in, c_out, w_in)
}

/// Bytes of conv scratch of the first block: its im2col patch row of `PIXEL_KK` bytes per
/// output column (one input channel: the frame's), in whole words.
const fn first_scratch_bytes(_c_in: usize, w_in: usize, stride: usize) -> usize {
    pixel_patches_len(w_in, stride).div_ceil(4) * 4
}

/// Bytes of conv scratch of one block after the first (see [`conv_scratch_bytes`]): what the
/// Winograd twin needs for a stride-1 block it serves (on every target, so that the plan is
/// the same on the host and the M7), the im2col patch row otherwise.
const fn block_scratch_bytes(c_in: usize, c_out: usize, w_in: usize, stride: usize) -> usize {
    if stride == 1 && wino_serves(c_in, c_out, w_in) {
        4 * wino_words(c_in, w_in)
    } else {
        im2col_len(c_in, w_in, stride).div_ceil(4) * 4
    }
}

/// Adds row `y` (`[c][w]`) to the band sums `acc` (`[w / f][c]`) of the `f x f` pool; after
/// the band's last row, writes the rounded means to band `y / f` of `p` (`[H8][W8][c]`) and
/// clears `acc`.
fn pool_band(row: &[i8], c: usize, w: usize, y: usize, f: usize, acc: &mut [i32], p: &mut [i8]) {
    let w8 = w / f;
    let acc = &mut acc[..w8 * c];
    avg_pool_accumulate_row_i8(row, c, w, f, acc);
    if y % f == f - 1 {
        let band = &mut p[(y / f) * w8 * c..(y / f + 1) * w8 * c];
        let n = (f * f) as i32;
        for (q, s) in band.iter_mut().zip(acc.iter_mut()) {
            *q = div_round(*s, n) as i8;
            *s = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quant::Requant;

    /// A random int8 block stack at `cfg`'s widths for `w x h` frames, run by both drivers
    /// with the same conv: every block's rows, the pooled taps and the tokens agree bit for
    /// bit.
    fn streamed_equals_whole(cfg: &Config, w: usize, h: usize, seed: u64) {
        let geo = Geometry::new(cfg, w, h);
        let mut next = crate::quant::testing::xorshift(seed);
        let mut weights = std::vec::Vec::new();
        let mut biases = std::vec::Vec::new();
        let mut rqs = std::vec::Vec::new();
        for l in 0..geo.n {
            let b = geo.blocks[l];
            weights.push(
                (0..b.c_out * b.c_in * 9)
                    .map(|_| (next() % 255) as i32 as i8)
                    .collect::<std::vec::Vec<i8>>(),
            );
            biases.push(
                (0..b.c_out)
                    .map(|_| (next() % 20_001) as i32 - 10_000)
                    .collect::<std::vec::Vec<i32>>(),
            );
            rqs.push(
                (0..b.c_out)
                    .map(|_| Requant::from_real(0.001 + (next() % 1000) as f64 * 1e-5).unwrap())
                    .collect::<std::vec::Vec<Requant>>(),
            );
        }
        let mut bb = Int8Backbone::empty();
        bb.geo = geo;
        for l in 0..geo.n {
            let q = QWeight {
                w: &weights[l],
                b: Some(&biases[l]),
                rq: &rqs[l],
                ..QWeight::EMPTY
            };
            bb.blocks[l] = q;
            bb.zp[l] = [if l == 0 { 0 } else { -128 }, -128];
        }
        let pixels: std::vec::Vec<u8> = (0..w * h).map(|_| next() as u8).collect();
        let frame = Frame::new(&pixels, w, h);
        let (n8, w8, d) = ((w / 8) * (h / 8), w / 8, cfg.d_model);
        let (c2, c4) = (cfg.widths[1], cfg.widths[2]);

        // Streamed, through `run`.
        let mut rings = std::vec![0i8; ring_elems(cfg, w)];
        let mut last = std::vec![0i8; d * w8];
        let (mut feat8, mut p2, mut p4) = (
            std::vec![0i8; n8 * d],
            std::vec![0i8; n8 * c2],
            std::vec![0i8; n8 * c4],
        );
        let (mut p2acc, mut p4acc) = (std::vec![0i32; w8 * c2], std::vec![0i32; w8 * c4]);
        let mut cols = std::vec![0u32; conv_scratch_bytes(cfg, w) / 4];
        bb.run(
            &frame, &mut rings, &mut last, &mut cols, &mut feat8, &mut p2acc, &mut p4acc, &mut p2,
            &mut p4,
        )
        .unwrap();

        // Every row of every block, streamed and whole.
        let mut rows_s = std::vec::Vec::new();
        let mut rings2 = std::vec![0i8; ring_elems(cfg, w)];
        drive(
            &geo,
            &frame,
            &mut rings2,
            &mut last,
            |l, r, o| bb.conv(l, r, &mut cols, o),
            |l, y, o| rows_s.push((l, y, o.to_vec())),
        )
        .unwrap();
        let mm = (0..geo.n)
            .map(|l| geo.blocks[l].c_out * geo.blocks[l].w_out() * geo.blocks[l].h_out())
            .max()
            .unwrap();
        let (mut m0, mut m1) = (std::vec![0i8; mm], std::vec![0i8; mm]);
        let mut rows_w = std::vec::Vec::new();
        // Whole maps with whole-frame pooling sums, as the former backbone.
        let (mut feat8_w, mut s2, mut s4) = (
            std::vec![0i8; n8 * d],
            std::vec![0i32; n8 * c2],
            std::vec![0i32; n8 * c4],
        );
        drive_whole(
            &geo,
            &frame,
            [&mut m0, &mut m1],
            |l, r, o| bb.conv(l, r, &mut cols, o),
            |l, y, o| {
                rows_w.push((l, y, o.to_vec()));
                let b = &geo.blocks[l];
                stage_tap(
                    &geo,
                    b,
                    y,
                    o,
                    &mut feat8_w,
                    &mut s2,
                    &mut s4,
                    avg_pool_accumulate_row_i8,
                );
            },
        );
        rows_s.sort_by_key(|(l, y, _)| (*l, *y));
        assert_eq!(rows_s.len(), rows_w.len());
        assert!(rows_s == rows_w, "a block row differs");
        assert_eq!(feat8, feat8_w);
        let p2_w: std::vec::Vec<i8> = s2.iter().map(|&s| div_round(s, 16) as i8).collect();
        let p4_w: std::vec::Vec<i8> = s4.iter().map(|&s| div_round(s, 4) as i8).collect();
        assert_eq!(p2, p2_w);
        assert_eq!(p4, p4_w);
        assert!(
            feat8.iter().any(|&v| v != feat8[0]),
            "degenerate test input"
        );
    }

    #[test]
    fn streamed_backbone_is_bit_identical_to_whole_maps() {
        streamed_equals_whole(&Config::TINY, 320, 240, 1);
        streamed_equals_whole(&Config::TINY, 160, 120, 2);
        streamed_equals_whole(&Config::TINY, 24, 40, 3);
        let mut deep = Config::TINY;
        deep.blocks = [2, 3, 3, 2];
        streamed_equals_whole(&deep, 64, 48, 4);
    }

    #[test]
    fn too_small_rings_are_an_error() {
        let geo = Geometry::new(&Config::TINY, 64, 48);
        let pixels = [0u8; 64 * 48];
        let frame = Frame::new(&pixels, 64, 48);
        let mut rings = std::vec![0i8; ring_elems(&Config::TINY, 64) - 1];
        let mut last = [0i8; 32 * 8];
        let r = drive(
            &geo,
            &frame,
            &mut rings,
            &mut last,
            |_, _, _| {},
            |_, _, _| {},
        );
        assert_eq!(
            r,
            Err(Error::BufferTooSmall {
                needed: rings.len() + 1,
                got: rings.len()
            })
        );
        let mut rings = std::vec![0i8; ring_elems(&Config::TINY, 64)];
        let r = drive(
            &geo,
            &frame,
            &mut rings,
            &mut last[..32 * 8 - 1],
            |_, _, _| {},
            |_, _, _| {},
        );
        assert!(matches!(r, Err(Error::BufferTooSmall { .. })));
    }
}
