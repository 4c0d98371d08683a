//! Arena plan of the quantized matcher, in bytes, for int8 (1-byte activations) or f16/f32
//! models (4-byte f32 activations), and the typed views of its regions.
//!
//! | region | shape | live during |
//! | --- | --- | --- |
//! | `feat8[A]`, `feat8[B]` | `[N8][d]` act | backbone → matching (attended in place) |
//! | `fine[A]`, `fine[B]` | `[N8][c_f]` act | fusion → head |
//! | `key_pixels` | `[H][W]` u8 | keyframe mode: the keyframe's pixels, for the refinement |
//! | **phase: backbone + fusion** (one image at a time) | | |
//! | `rings` | every block but the first: `[3][c_in][w_in]` act | backbone (streamed rows) |
//! | `last_row` | `[d][W8]` act | backbone: one row of F(1/8) |
//! | `cols` | words: the Winograd transforms `[4][T][Kp]` + `[4][Kp/4][4][4]` int16 (stride 1) or the im2col patches `[w_out][9 c_in]` int8 (stride 2), the largest block after the first; int8 only | int8 backbone: one output row's conv scratch |
//! | `p2acc`, `p4acc` | `[W8][C1]`, `[W8][C2]` i32 | int8: pooling sums of one 1/8 band |
//! | `p2`, `p4` | `[N8][C1]`, `[N8][C2]` act | pooled F(1/2), F(1/4) → fusion |
//! | `tmp` | `[max(3 W, 5 c_f)]` f32 | first conv (f32 pixels), fusion |
//! | `fusion_w` | the fusion's five layers unpacked, `c_f (2 c2 + c4 + d + 3 c_f) / 2` u32, over `rings` .. `p4acc` (int8 only; empty where it does not fit there) | fusion |
//! | `key_copy` | `[N8][d]` act | keyframe mode: attention → matching (the keyframe's `feat8[A]` stays) |
//! | **phase: attention** | | |
//! | `q`, `k`, `v`, `stage`, `msg` | `[Nr][d]` act each | one layer |
//! | `acc` | `[max(Nr, 4)][d]` i32 | aggregation accumulators; int8 MLP update: two column mixes `[2][2 d]` |
//! | `scores` | `[Nr]` i32/f32, `probs` `[Nr]` u16 (Q15) | one query and head |
//! | `tok` | `[7 d]` act + `[2 d]` i32 + `[2 d]` f32 | one cell |
//! | `mproj` | `[2][Wr][2 d]` i32 (int8 only) | two rows of message tokens through the MLP's message half |
//! | **phase: matching + head + filter + refinement** | | |
//! | `stats` | 10 x `[N8]` f32 | matching |
//! | `matches` | `[N8]` `Match` (40 B), over `stats` | filter → the caller (keyframe mode: returned in place) |
//! | `coarse` | `[N8]` `CoarseMatch` (28 B), over `key_copy` for int8 when `28 <= d` | matching → filter |
//! | `head_tmp` | `[2 c_f + hidden + N + 3]` act + as many f32 | head |
//! | `sort_tmp` | `[N8]` f32 | filters |
//!
//! The backbone streams rows through per-block rings (as the f32 reference): no whole block
//! output is stored. `matches` lies over `stats`, which the dual softmax leaves dead (a `Match`
//! is 40 B, as the statistics per cell), and `coarse` over `key_copy`, which the dual
//! softmax reads last. Every region starts on a 16-byte boundary.

use crate::arena::STATS_ARRAYS;
use crate::config::Config;
use crate::error::Error;
use crate::pipeline::coarse_matching::CoarseMatch;
use crate::pipeline::Match;
use crate::quantized::backbone::{conv_scratch_bytes, ring_elems};

/// Bytes of one coarse record ([`CoarseMatch`]: two u32 cells and five f32).
const COARSE_BYTES: usize = core::mem::size_of::<CoarseMatch>();
const _: () = assert!(COARSE_BYTES == 28 && core::mem::align_of::<CoarseMatch>() == 4);

/// Bytes of one [`Match`] (nine f32 and the u32 refinement code).
const MATCH_BYTES: usize = 40;
const _: () =
    assert!(core::mem::size_of::<Match>() == MATCH_BYTES && core::mem::align_of::<Match>() == 4);
// `matches` lies over `stats`.
const _: () = assert!(MATCH_BYTES <= STATS_ARRAYS * 4);

pub use crate::arena::Span;

const fn align16(x: usize) -> usize {
    x.div_ceil(16) * 16
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

/// Bump allocation of spans from `at`.
struct Bump(usize);

impl Bump {
    const fn take(&mut self, len: usize) -> Span {
        let s = Span { off: self.0, len };
        self.0 = align16(self.0 + len);
        s
    }
}

/// The quantized matcher's arena layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QuantPlan {
    pub width: usize,
    pub height: usize,
    pub h8: usize,
    pub w8: usize,
    pub n8: usize,
    pub hr: usize,
    pub wr: usize,
    pub nr: usize,
    /// Bytes per activation (1 for int8, 4 for f32).
    pub act: usize,
    pub feat8: [Span; 2],
    pub fine: [Span; 2],
    /// Keyframe mode: the keyframe's pixels (`[H][W]`), which the refinement reads.
    pub key_pixels: Span,
    /// The backbone's row rings.
    pub rings: Span,
    /// One row of F(1/8), the last block's output.
    pub last_row: Span,
    /// The int8 backbone's conv scratch (one output row's Winograd transforms or im2col
    /// patches).
    pub cols: Span,
    /// int8: the fusion's unpacked weight rows, over the backbone's dead scratch (`rings`
    /// to `p4acc`); empty for float models or when they do not fit there.
    pub fusion_w: Span,
    pub p2acc: Span,
    pub p4acc: Span,
    pub p2: Span,
    pub p4: Span,
    pub tmp: Span,
    pub q: Span,
    pub k: Span,
    pub v: Span,
    pub stage: Span,
    pub msg: Span,
    pub acc: Span,
    pub scores: Span,
    pub probs: Span,
    pub tok: Span,
    pub tok_acc: Span,
    pub tok_scale: Span,
    /// int8: the message half of the attention MLP's first layer on two token rows.
    pub mproj: Span,
    pub stats: Span,
    pub coarse: Span,
    pub head_tmp: Span,
    pub head_f32: Span,
    pub sort_tmp: Span,
    /// Keyframe mode: the attended copy of the keyframe's `feat8[A]`.
    pub key_copy: Span,
    /// Keyframe mode: the filtered matches.
    pub matches: Span,
    pub total: usize,
}

impl QuantPlan {
    /// The plan for activations of `act` bytes (1 or 4), or `BadDimensions`.
    pub const fn new(
        cfg: &Config,
        width: usize,
        height: usize,
        act: usize,
    ) -> Result<QuantPlan, Error> {
        if !width.is_multiple_of(8)
            || !height.is_multiple_of(8)
            || width < 24
            || height < 24
            || width > crate::arena::MAX_SIDE
            || height > crate::arena::MAX_SIDE
        {
            return Err(Error::BadDimensions { width, height });
        }
        let (h8, w8) = (height / 8, width / 8);
        let n8 = h8 * w8;
        let (hr, wr) = (h8.div_ceil(cfg.agg_size), w8.div_ceil(cfg.agg_size));
        let nr = hr * wr;
        let (d, cf) = (cfg.d_model, cfg.c_f);
        let mut b = Bump(0);
        let feat8_a = b.take(n8 * d * act); // [N8][d] act
        let fine_a = b.take(n8 * cf * act); // [N8][c_f] act
        let feat8_b = b.take(n8 * d * act); // [N8][d] act
        let fine_b = b.take(n8 * cf * act); // [N8][c_f] act
        let key_pixels = b.take(width * height); // [H][W] u8
        let base = b.0;
        // Backbone + fusion.
        let rings = b.take(ring_elems(cfg, width) * act); // per block > 0: [3][c_in][w_in] act
        let last_row = b.take(d * w8 * act); // [d][W8] act
                                             // The int8 blocks' conv scratch (the float backbone has none), the largest block's.
        let cols = b.take(if act == 1 {
            conv_scratch_bytes(cfg, width)
        } else {
            0
        });
        let p2acc = b.take(w8 * cfg.widths[1] * 4); // [W8][C1] i32
        let p4acc = b.take(w8 * cfg.widths[2] * 4); // [W8][C2] i32
        let p2 = b.take(n8 * cfg.widths[1] * act); // [N8][C1] act
        let p4 = b.take(n8 * cfg.widths[2] * act); // [N8][C2] act
        let tmp = b.take(max(3 * width, 5 * cf) * 4); // [max(3 W, 5 c_f)] f32
        let end_backbone = b.0;
        // The fusion's rows unpacked (two halfword pairs per 4 weights): over what the backbone
        // leaves dead (rings, last row, conv scratch, band sums), never over p2, p4 or tmp.
        let fusion_w_len = cf * (2 * cfg.widths[1] + cfg.widths[2] + d + 3 * cf) * 2;
        let fusion_w = Span {
            off: rings.off,
            len: if act == 1 && rings.off + fusion_w_len <= p2.off {
                fusion_w_len
            } else {
                0
            },
        };
        // Keyframe mode: the copy of the keyframe's coarse features that attention and matching
        // work on, at the start of both phases.
        let key_copy = Span {
            off: base,
            len: n8 * d * act,
        };
        let after_key = align16(key_copy.end());
        // Attention.
        let mut b = Bump(after_key);
        let q = b.take(nr * d * act); // [Nr][d] act, as k, v, stage, msg
        let k = b.take(nr * d * act);
        let v = b.take(nr * d * act);
        let stage = b.take(nr * d * act);
        let msg = b.take(nr * d * act);
        // [Nr][d] i32; the int8 MLP update reuses it for two column mixes `[2][2 d]` i32 (hence
        // at least 4 rows of `d` on grids with fewer than 4 tokens).
        let acc = b.take(max(nr, 4) * d * 4);
        let scores = b.take(nr * 4); // [Nr] i32 / f32
        let probs = b.take(2 * nr); // [Nr] u16 (Q15)
        let tok = b.take(7 * d * act); // [7 d] act
        let tok_acc = b.take(2 * d * 4); // [2 d] i32
        let tok_scale = b.take(2 * d * 4); // [2 d] f32
        let mproj = b.take(if act == 1 { 2 * wr * 2 * d * 4 } else { 0 }); // [2][Wr][2 d] i32
        let end_attention = b.0;
        // Matching, head, filter (and the keyframe mode's in-arena matches).
        let mut b = Bump(after_key);
        let stats = b.take(STATS_ARRAYS * n8 * 4); // 10 x [N8] f32
                                                   // The coarse records lie over `key_copy` when they fit: the matching's scores read the
                                                   // features before the records are written (`Int8Matching::scores`, then `select`), and
                                                   // only the keyframe mode uses `key_copy` at all.
                                                   // [N8] CoarseMatch.
                                                   // (int8 only: the float matching reads the features and writes the records in one call.)
        let coarse = if act == 1 && COARSE_BYTES <= d * act {
            Span {
                off: key_copy.off,
                len: COARSE_BYTES * n8,
            }
        } else {
            b.take(COARSE_BYTES * n8)
        };
        let head_len = cfg.fine_dim() + cfg.head_hidden + cfg.head_out();
        let head_tmp = b.take(head_len * act); // [2 c_f + hidden + N + 3] act
        let head_f32 = b.take(head_len * 4); // as many f32
        let sort_tmp = b.take(n8 * 4); // [N8] f32
                                       // [N8] Match (40 B), over `stats`.
        let matches = Span {
            off: stats.off,
            len: n8 * MATCH_BYTES,
        };
        let total = max(end_backbone, max(end_attention, b.0));
        Ok(QuantPlan {
            width,
            height,
            h8,
            w8,
            n8,
            hr,
            wr,
            nr,
            act,
            feat8: [feat8_a, feat8_b],
            fine: [fine_a, fine_b],
            key_pixels,
            rings,
            last_row,
            cols,
            fusion_w,
            p2acc,
            p4acc,
            p2,
            p4,
            tmp,
            q,
            k,
            v,
            stage,
            msg,
            acc,
            scores,
            probs,
            tok,
            tok_acc,
            tok_scale,
            mproj,
            stats,
            coarse,
            head_tmp,
            head_f32,
            sort_tmp,
            key_copy,
            matches,
            total,
        })
    }

    /// Exact arena bytes.
    pub const fn bytes(&self) -> usize {
        self.total
    }
}

/// Exact arena bytes of the quantized matcher (`int8`: 1-byte activations, else 4); 0 for
/// frame sizes it rejects.
pub const fn quant_arena_bytes(cfg: &Config, width: usize, height: usize, int8: bool) -> usize {
    match QuantPlan::new(cfg, width, height, if int8 { 1 } else { 4 }) {
        Ok(p) => p.bytes(),
        Err(_) => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every span of the plan.
    fn spans(p: &QuantPlan) -> [Span; 35] {
        [
            p.feat8[0],
            p.feat8[1],
            p.fine[0],
            p.fine[1],
            p.key_pixels,
            p.rings,
            p.last_row,
            p.cols,
            p.fusion_w,
            p.p2acc,
            p.p4acc,
            p.p2,
            p.p4,
            p.tmp,
            p.q,
            p.k,
            p.v,
            p.stage,
            p.msg,
            p.acc,
            p.scores,
            p.probs,
            p.tok,
            p.tok_acc,
            p.tok_scale,
            p.mproj,
            p.stats,
            p.coarse,
            p.head_tmp,
            p.head_f32,
            p.sort_tmp,
            p.key_copy,
            p.matches,
            Span {
                off: 0,
                len: p.total,
            },
            Span {
                off: p.total,
                len: 0,
            },
        ]
    }

    #[test]
    fn every_span_is_16_aligned_and_inside() {
        // The word arena's regions (`crate::arena::carve_regions`) take `off / 4`: every
        // offset must be a multiple of 4 bytes (the plan keeps 16), and the words of every
        // span, rounded up, must end inside the arena (a multiple of 16 bytes).
        for (w, h) in [
            (24, 24),
            (160, 120),
            (320, 240),
            (328, 248),
            (640, 480),
            (1000, 8),
        ] {
            for act in [1, 4] {
                let Ok(p) = QuantPlan::new(&Config::TINY, w, h, act) else {
                    assert_eq!((w, h), (1000, 8));
                    continue;
                };
                assert_eq!(p.total % 16, 0);
                for s in spans(&p) {
                    assert_eq!(s.off % 16, 0, "{w}x{h} act {act}: {s:?}");
                    assert!(s.off + s.len.div_ceil(4) * 4 <= p.total, "{w}x{h}: {s:?}");
                }
            }
        }
    }

    #[test]
    fn documented_sizes() {
        // int8 at QVGA: persistent 4 x 38,400 B + 76,800 (keyframe pixels); the largest
        // phase is matching: key_copy 38,400 (the coarse records lie over it) + stats 48,000
        // (the matches lie over them) + head 160 + 592 + sort 4,800. The backbone phase is
        // rings 5 x 3,840 + last row 1,280 + conv scratch 18,480 (the Winograd transforms of
        // the 32-channel block: 48 words x (4 x 20 tiles + 16) + a padding row of 12 words) +
        // band sums 1,280 + 2,560 + pooled 9,600 + 19,200 + tmp 3,840 = 75,440 B.
        let persistent = 4 * 38_400 + 76_800;
        assert_eq!(
            quant_arena_bytes(&Config::TINY, 320, 240, true),
            persistent + 38_400 + 48_000 + 160 + 592 + 4_800
        );
        let p = QuantPlan::new(&Config::TINY, 320, 240, 1).unwrap();
        assert_eq!(
            p.last_row.off + p.last_row.len - p.rings.off,
            19_200 + 1_280
        );
        assert_eq!(p.cols.len, 18_480);
        assert_eq!(p.tmp.off + p.tmp.len - p.rings.off, 75_440);
        assert_eq!(
            (p.matches.off, p.matches.len, p.stats.len),
            (p.stats.off, 48_000, 48_000)
        );
        assert_eq!((p.coarse.off, p.coarse.len), (p.key_copy.off, 33_600));
        // The fusion's unpacked rows (32 x (8 + 16 + 32 + 96 + 8) weights, two per word) over
        // the backbone's dead scratch, short of the pooled maps the fusion reads; none for
        // float activations.
        assert_eq!((p.fusion_w.off, p.fusion_w.len), (p.rings.off, 10_240));
        assert!(p.fusion_w.end() <= p.p2.off);
        let q = QuantPlan::new(&Config::TINY, 160, 120, 1).unwrap();
        assert_eq!(
            (q.fusion_w.len, q.fusion_w.end() <= q.p2.off),
            (10_240, true)
        );
        assert_eq!(
            QuantPlan::new(&Config::TINY, 320, 240, 4)
                .unwrap()
                .fusion_w
                .len,
            0
        );
        // 160 x 120: a quarter of the cells; the backbone phase is the largest there (rings
        // 5 x 1,920, last row 640, conv scratch 10,784: 48 words x (4 x 10 tiles + 16) + 8, band
        // sums 640 + 1,280, pooled 2,400 + 4,800, tmp 1,920).
        assert_eq!(
            quant_arena_bytes(&Config::TINY, 160, 120, true),
            4 * 9_600 + 19_200 + 9_600 + 640 + 10_784 + 640 + 1_280 + 2_400 + 4_800 + 1_920
        );
        // f16/f32 activations (the reference matcher's arena too): four times the activation
        // regions; the matching phase is the largest (key_copy 153,600, stats 48,000, the
        // coarse records 33,600 apart from key_copy, since the float matching reads the
        // features and writes the records in one call, head 2 x 592, sort 4,800).
        assert_eq!(
            quant_arena_bytes(&Config::TINY, 320, 240, false),
            4 * 153_600 + 76_800 + 153_600 + 48_000 + 33_600 + 592 + 592 + 4_800
        );
        assert_eq!(quant_arena_bytes(&Config::TINY, 321, 240, true), 0);
    }
}
