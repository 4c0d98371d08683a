//! Arena planning: every byte the matcher needs, computed by `const fn`s from the config and
//! the frame size, and carved out of one caller-provided `&mut [u8]`.
//!
//! # Plan
//!
//! All regions are f32 arrays. Four *persistent* regions hold what outlives one image's
//! backbone; one *phase* area is reused by the stages in turn:
//!
//! | region | shape | live during | tiny, 320x240 | tiny, 160x120 |
//! | --- | --- | --- | --- | --- |
//! | `feat8[A]`, `feat8[B]` | `[N8][d]` F(1/8) tokens, attended in place | backbone → matching | 2 x 153,600 B | 2 x 38,400 B |
//! | `fine[A]`, `fine[B]` | `[N8][c_f]` F_f tokens | fusion → head | 2 x 153,600 B | 2 x 38,400 B |
//! | **persistent total** | | | **614,400 B** | **153,600 B** |
//! | *phase 1: backbone + fusion* (one image at a time) | | | **201,600 B** | **72,320 B** |
//! | `rings` | per block `[3][c_in][w_in]` input rows | backbone | 80,640 B | 40,320 B |
//! | `last_row` | `[d][W8]` last block's output row | backbone | 5,120 B | 2,560 B |
//! | `p2`, `p4` | `[N8][C1]`, `[N8][C2]` pooled F(1/2), F(1/4) | backbone → fusion | 38,400 + 76,800 B | 9,600 + 19,200 B |
//! | `fusion_tmp` | `[5 c_f]` | fusion | 640 B | 640 B |
//! | *phase 2: attention* | | | **206,016 B** | **52,176 B** |
//! | `key_copy` | `[N8][d]` keyframe features (keyframe mode) | attention → matching | 153,600 B | 38,400 B |
//! | `attn` | q, k, v, stage, msg `[Nr][d]` + scores `[Nr]` + `[7 d]` (`FloatScratch`) | one layer | 52,416 B | 13,776 B |
//! | *phase 3: matching + head + filter* | (with `key_copy`) | | **240,588 B** | **60,588 B** |
//! | `stats` | 10 x `[N8]` dual-softmax statistics and two rows | matching | 48,000 B | 12,000 B |
//! | `coarse` | `[N8][7]` (i, j, P, ψx, ψy, u_a, u_e) | matching → filter | 33,600 B | 8,400 B |
//! | `head_tmp` | `[2 c_f + hidden + N + 3]` | head | 588 B | 588 B |
//! | `sort_tmp` | `[N8]` | filter | 4,800 B | 1,200 B |
//! | **arena = persistent + largest phase** | | | **854,988 B** | **225,920 B** |
//!
//! N8 = (H/8)(W/8) coarse cells, Nr = ceil(H8/agg) ceil(W8/agg) reduced attention cells;
//! the `documented_sizes` test checks every number. The peak equals the largest live set: at
//! QVGA that is phase 3 in keyframe mode (persistent + `key_copy` + matching scratch), at
//! 160x120 phase 1 (the backbone of B while A's features are kept). No full-resolution map is
//! ever stored: the backbone streams rows (see `pipeline::backbone`), so F(1/2) at QVGA
//! (8 x 160 x 120 f32 = 614,400 B) never exists as a whole.
//!
//! `match_pair` computes A into `feat8[A]`/`fine[A]`, then B; `set_keyframe` computes the
//! keyframe into the A regions, and `match_to_keyframe` copies `feat8[A]` to `key_copy` before
//! attention so that the keyframe stays untouched (`match_pair` overwrites it).

use crate::config::Config;
use crate::error::Error;

/// f32 values per coarse match record: `i, j, P, psi_x, psi_y, u_a, u_e`.
pub const MATCH_FLOATS: usize = 7;
/// Arrays of `[N8]` in the matching statistics (see `kernels::similarity`).
pub const STATS_ARRAYS: usize = 10;
/// Largest frame side accepted (keeps every product far from overflow): 8192 px with a
/// 64-bit `usize`, 2048 px with a 32-bit one (a Cortex-M7), where an 8192 x 8192 plan of the
/// paper's widths (about 1.6 G floats) would wrap `usize`; at 2048 x 2048 every region is
/// below 2^28 floats for any config the blob parser accepts.
pub const MAX_SIDE: usize = if usize::BITS >= 64 { 8192 } else { 2048 };

/// A span of an arena: `len` elements from element `off`, in the arena's own elements (f32
/// for the reference matcher's [`ArenaPlan`], bytes for the quantized matcher's plan).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Span {
    pub off: usize,
    pub len: usize,
}

impl Span {
    pub(crate) const fn at(off: usize, len: usize) -> Span {
        Span { off, len }
    }
    pub(crate) const fn end(&self) -> usize {
        self.off + self.len
    }
}

/// The reference matcher's spans, in f32 elements.
pub type Region = Span;

/// The arena layout for one config and frame size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ArenaPlan {
    pub width: usize,
    pub height: usize,
    /// Coarse grid (H/8, W/8) and its cell count.
    pub h8: usize,
    pub w8: usize,
    pub n8: usize,
    /// Reduced attention grid (ceil(H8/agg), ceil(W8/agg)) and its cell count.
    pub hr: usize,
    pub wr: usize,
    pub nr: usize,
    pub feat8: [Region; 2],
    pub fine: [Region; 2],
    pub rings: Region,
    pub last_row: Region,
    pub p2: Region,
    pub p4: Region,
    pub fusion_tmp: Region,
    pub key_copy: Region,
    pub attn: Region,
    pub stats: Region,
    pub coarse: Region,
    pub head_tmp: Region,
    pub sort_tmp: Region,
    /// Total f32 elements.
    pub total: usize,
}

/// f32 elements of the backbone's row rings: for every block, three input rows `[c_in][w_in]`
/// (for the first block, the three frame rows converted to f32).
pub const fn rings_len(cfg: &Config, width: usize) -> usize {
    let mut total = 0;
    let mut w = width;
    let mut s = 0;
    while s < crate::config::N_STAGES {
        let mut b = 0;
        while b < cfg.blocks[s] {
            let (c_in, _, stride) = cfg.block_io(s, b);
            total += 3 * c_in * w;
            w = (w - 1) / stride + 1;
            b += 1;
        }
        s += 1;
    }
    total
}

/// f32 elements of one attention layer's scratch.
pub const fn attn_len(cfg: &Config, nr: usize) -> usize {
    5 * nr * cfg.d_model + nr + 7 * cfg.d_model
}

/// f32 elements of the evidential head's scratch.
pub const fn head_tmp_len(cfg: &Config) -> usize {
    cfg.fine_dim() + cfg.head_hidden + cfg.head_out()
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

impl ArenaPlan {
    /// The plan, or `BadDimensions` unless width and height are multiples of 8 in 24..=[`MAX_SIDE`].
    pub const fn new(cfg: &Config, width: usize, height: usize) -> Result<ArenaPlan, Error> {
        if !width.is_multiple_of(8)
            || !height.is_multiple_of(8)
            || width < 24
            || height < 24
            || width > MAX_SIDE
            || height > MAX_SIDE
        {
            return Err(Error::BadDimensions { width, height });
        }
        let (h8, w8) = (height / 8, width / 8);
        let n8 = h8 * w8;
        let agg = cfg.agg_size;
        let (hr, wr) = (h8.div_ceil(agg), w8.div_ceil(agg));
        let nr = hr * wr;
        let d = cfg.d_model;
        let cf = cfg.c_f;
        // Persistent regions.
        let feat8_a = Region::at(0, n8 * d);
        let fine_a = Region::at(feat8_a.end(), n8 * cf);
        let feat8_b = Region::at(fine_a.end(), n8 * d);
        let fine_b = Region::at(feat8_b.end(), n8 * cf);
        let base = fine_b.end();
        // Phase: backbone and fusion of one image.
        let rings = Region::at(base, rings_len(cfg, width));
        let last_row = Region::at(rings.end(), d * w8);
        let p2 = Region::at(last_row.end(), n8 * cfg.widths[1]);
        let p4 = Region::at(p2.end(), n8 * cfg.widths[2]);
        let fusion_tmp = Region::at(p4.end(), 5 * cf);
        // Phase: attention, then matching (both after the keyframe copy).
        let key_copy = Region::at(base, n8 * d);
        let attn = Region::at(key_copy.end(), attn_len(cfg, nr));
        let stats = Region::at(key_copy.end(), STATS_ARRAYS * n8);
        let coarse = Region::at(stats.end(), MATCH_FLOATS * n8);
        let head_tmp = Region::at(coarse.end(), head_tmp_len(cfg));
        let sort_tmp = Region::at(head_tmp.end(), n8);
        let total = max(fusion_tmp.end(), max(attn.end(), sort_tmp.end()));
        Ok(ArenaPlan {
            width,
            height,
            h8,
            w8,
            n8,
            hr,
            wr,
            nr,
            feat8: [feat8_a, feat8_b],
            fine: [fine_a, fine_b],
            rings,
            last_row,
            p2,
            p4,
            fusion_tmp,
            key_copy,
            attn,
            stats,
            coarse,
            head_tmp,
            sort_tmp,
            total,
        })
    }

    /// Exact arena bytes.
    pub const fn bytes(&self) -> usize {
        self.total * 4
    }

    /// Bytes of the persistent regions.
    pub const fn persistent_bytes(&self) -> usize {
        self.fine[1].end() * 4
    }

    /// Bytes of the backbone + fusion phase.
    pub const fn backbone_phase_bytes(&self) -> usize {
        (self.fusion_tmp.end() - self.rings.off) * 4
    }

    /// Bytes of the attention phase (keyframe copy included).
    pub const fn attention_phase_bytes(&self) -> usize {
        (self.attn.end() - self.key_copy.off) * 4
    }

    /// Bytes of the matching + head + filter phase (keyframe copy included).
    pub const fn matching_phase_bytes(&self) -> usize {
        (self.sort_tmp.end() - self.key_copy.off) * 4
    }
}

/// Exact arena bytes for `cfg` at `width` x `height`; 0 for sizes the matcher rejects (which
/// [`crate::Matcher::new`] reports as `BadDimensions`).
pub const fn arena_bytes(cfg: &Config, width: usize, height: usize) -> usize {
    match ArenaPlan::new(cfg, width, height) {
        Ok(p) => p.bytes(),
        Err(_) => 0,
    }
}

/// Disjoint mutable views of `N` spans of `arena`, in the order given (the f32 arena of the
/// reference matcher, the byte arena of the quantized one). Errors (never expected: a plan's
/// spans are in bounds and the requested ones disjoint) become `Error::Internal`.
pub fn carve<'b, T, const N: usize>(
    arena: &'b mut [T],
    spans: [Span; N],
) -> Result<[&'b mut [T]; N], Error> {
    let mut order = [0usize; N];
    for (k, o) in order.iter_mut().enumerate() {
        *o = k;
    }
    // Insertion sort by offset (N is small).
    for a in 1..N {
        let mut b = a;
        while b > 0 && spans[order[b - 1]].off > spans[order[b]].off {
            order.swap(b - 1, b);
            b -= 1;
        }
    }
    let mut out: [Option<&'b mut [T]>; N] = core::array::from_fn(|_| None);
    let mut rest: &'b mut [T] = arena;
    let mut pos = 0;
    for &k in order.iter() {
        let r = spans[k];
        if r.off < pos || r.end() - pos > rest.len() {
            return Err(Error::Internal { code: 1 });
        }
        let tail = core::mem::take(&mut rest).split_at_mut(r.off - pos).1;
        let (mine, tail) = tail.split_at_mut(r.len);
        out[k] = Some(mine);
        rest = tail;
        pos = r.end();
    }
    Ok(out.map(|o| o.unwrap_or_default()))
}

/// Viewing aligned bytes as f32 (`bytemuck`'s checked casts: alignment and length).
pub mod cast {
    /// `bytes` as f32 if it is 4-byte aligned and a multiple of 4 bytes long.
    pub fn f32_slice(bytes: &[u8]) -> Option<&[f32]> {
        bytemuck::try_cast_slice(bytes).ok()
    }

    /// `bytes` as mutable f32 if it is 4-byte aligned (the length is rounded down to 4 bytes).
    pub fn f32_slice_mut(bytes: &mut [u8]) -> Option<&mut [f32]> {
        let n = bytes.len() / 4 * 4;
        bytemuck::try_cast_slice_mut(&mut bytes[..n]).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_sizes() {
        let q = ArenaPlan::new(&Config::TINY, 320, 240).unwrap();
        assert_eq!(q.feat8[0].len * 4, 153_600);
        assert_eq!(q.persistent_bytes(), 614_400);
        assert_eq!(q.rings.len * 4, 80_640);
        assert_eq!(q.last_row.len * 4, 5_120);
        assert_eq!((q.p2.len * 4, q.p4.len * 4), (38_400, 76_800));
        assert_eq!(q.backbone_phase_bytes(), 201_600);
        assert_eq!(q.attn.len * 4, 52_416);
        assert_eq!(q.attention_phase_bytes(), 206_016);
        assert_eq!(
            (q.stats.len * 4, q.coarse.len * 4, q.head_tmp.len * 4),
            (48_000, 33_600, 588)
        );
        assert_eq!(q.matching_phase_bytes(), 240_588);
        assert_eq!(q.bytes(), 854_988);
        assert_eq!(arena_bytes(&Config::TINY, 320, 240), 854_988);
        let s = ArenaPlan::new(&Config::TINY, 160, 120).unwrap();
        assert_eq!(s.persistent_bytes(), 153_600);
        assert_eq!(s.rings.len * 4, 40_320);
        assert_eq!(s.backbone_phase_bytes(), 72_320);
        assert_eq!(s.attn.len * 4, 13_776);
        assert_eq!(s.attention_phase_bytes(), 52_176);
        assert_eq!(s.matching_phase_bytes(), 60_588);
        assert_eq!(s.bytes(), 225_920);
    }

    #[test]
    fn arena_growth_is_noticed() {
        // Threshold test (as TFLM's memory_arena_threshold_test): a change that grows the
        // arena fails here; update the budget and the table above together.
        assert!(arena_bytes(&Config::TINY, 320, 240) <= 855_000);
        assert!(arena_bytes(&Config::TINY, 160, 120) <= 226_000);
    }

    #[test]
    fn bad_sizes_are_rejected() {
        assert_eq!(arena_bytes(&Config::TINY, 321, 240), 0);
        assert_eq!(arena_bytes(&Config::TINY, 16, 240), 0);
        assert!(ArenaPlan::new(&Config::TINY, 0, 0).is_err());
    }

    #[test]
    fn carve_gives_disjoint_views() {
        let mut buf = [0.0f32; 10];
        let [a, b] = carve(&mut buf, [Region::at(6, 3), Region::at(1, 2)]).unwrap();
        a.fill(1.0);
        b.fill(2.0);
        assert_eq!(buf, [0.0, 2.0, 2.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]);
        assert!(carve(&mut buf, [Region::at(0, 3), Region::at(2, 2)]).is_err());
        assert!(carve(&mut buf, [Region::at(8, 3)]).is_err());
    }
}
