//! The stage drivers of [`super::QuantMatcher`]: for each precision, the arena regions every
//! stage works in (carved from the plan, `crate::arena::carve_regions`) and the stages called
//! in the paper's order, backbone → fusion (per image), coarse attention → coarse matching →
//! evidential head. The matcher's API, its checks and the filter are in `mod.rs`; the keyframe
//! mode (`keyframe.rs`) calls the per-image and the rest halves apart.

use super::arena::Span;
use super::{coarse_attention, Int8Net, QuantPlan};
#[cfg(any(feature = "f32", feature = "f16"))]
use super::{FloatNet, FloatWeight};
use crate::arena::carve_regions;
use crate::error::Error;
use crate::pipeline::trace::{Stage, Trace};
use crate::pipeline::Frame;

/// Backbone, fusion, attention, matching and head of a float model; returns the number of
/// coarse matches (in the `coarse` records, head outputs filled).
#[cfg(any(feature = "f32", feature = "f16"))]
pub(super) fn run_float<W: FloatWeight>(
    net: &FloatNet<'_, W>,
    p: &QuantPlan,
    arena: &mut [u32],
    matching: &crate::pipeline::coarse_matching::CoarseMatching,
    a: &Frame<'_>,
    b: &Frame<'_>,
    tr: &mut impl Trace,
) -> Result<usize, Error> {
    float_side(net, p, arena, 0, a, tr)?;
    float_side(net, p, arena, 1, b, tr)?;
    float_rest(net, p, arena, matching, p.feat8[0], tr)
}

/// Backbone and fusion of one frame into `feat8[side]` and `fine[side]` (float model).
#[cfg(any(feature = "f32", feature = "f16"))]
pub(super) fn float_side<W: FloatWeight>(
    net: &FloatNet<'_, W>,
    p: &QuantPlan,
    arena: &mut [u32],
    side: usize,
    frame: &Frame<'_>,
    tr: &mut impl Trace,
) -> Result<(), Error> {
    let [feat8, fine, rings, last, p2, p4, tmp] = carve_regions(
        arena,
        [
            p.feat8[side],
            p.fine[side],
            p.rings,
            p.last_row,
            p.p2,
            p.p4,
            p.tmp,
        ],
    )?;
    let (feat8, fine, p2, p4, tmp) = (feat8.f32(), fine.f32(), p2.f32(), p4.f32(), tmp.f32());
    tr.stage(Stage::Backbone);
    net.backbone
        .run(frame, side, rings.f32(), last.f32(), tmp, feat8, p2, p4, tr)?;
    tr.stage(Stage::Fusion);
    net.fusion
        .run(p2, p4, feat8, fine, tmp, (p.h8, p.w8, side), tr);
    Ok(())
}

/// Attention, matching and head of a float model on A's coarse features at `xa` (`feat8[A]`,
/// or the keyframe copy) and `feat8[B]`; returns the number of coarse matches.
#[cfg(any(feature = "f32", feature = "f16"))]
pub(super) fn float_rest<W: FloatWeight>(
    net: &FloatNet<'_, W>,
    p: &QuantPlan,
    arena: &mut [u32],
    matching: &crate::pipeline::coarse_matching::CoarseMatching,
    xa: Span,
    tr: &mut impl Trace,
) -> Result<usize, Error> {
    tr.stage(Stage::CoarseAttention);
    {
        let [xa, xb, q, k, v, stage, msg, scores, tok] = carve_regions(
            arena,
            [
                xa, p.feat8[1], p.q, p.k, p.v, p.stage, p.msg, p.scores, p.tok,
            ],
        )?;
        let mut s = coarse_attention::FloatScratch {
            q: q.f32(),
            k: k.f32(),
            v: v.f32(),
            stage: stage.f32(),
            msg: msg.f32(),
            scores: scores.f32(),
            tok: tok.f32(),
        };
        net.attention
            .run(xa.f32(), xb.f32(), p.h8, p.w8, &mut s, tr);
    }
    tr.stage(Stage::CoarseMatching);
    let [xa, xb, fa, fb, stats, coarse, head] = carve_regions(
        arena,
        [
            xa, p.feat8[1], p.fine[0], p.fine[1], p.stats, p.coarse, p.head_f32,
        ],
    )?;
    let coarse = coarse.coarse();
    let n = matching.run(xa.f32(), xb.f32(), p.h8, p.w8, stats.f32(), coarse, tr)?;
    tr.stage(Stage::EvidentialHead);
    net.head.run(fa.f32(), fb.f32(), coarse, n, head.f32(), tr);
    Ok(n)
}

/// The int8 model's stages; returns the number of coarse matches.
pub(super) fn run_int8(
    net: &Int8Net<'_>,
    p: &QuantPlan,
    arena: &mut [u32],
    a: &Frame<'_>,
    b: &Frame<'_>,
    tr: &mut impl Trace,
) -> Result<usize, Error> {
    int8_side(net, p, arena, 0, a, tr)?;
    int8_side(net, p, arena, 1, b, tr)?;
    int8_rest(net, p, arena, p.feat8[0], tr)
}

/// Backbone and fusion of one frame into `feat8[side]` and `fine[side]`.
pub(super) fn int8_side(
    net: &Int8Net<'_>,
    p: &QuantPlan,
    arena: &mut [u32],
    side: usize,
    frame: &Frame<'_>,
    tr: &mut impl Trace,
) -> Result<(), Error> {
    {
        let [feat8, rings, last, cols, p2acc, p4acc, p2, p4] = carve_regions(
            arena,
            [
                p.feat8[side],
                p.rings,
                p.last_row,
                p.cols,
                p.p2acc,
                p.p4acc,
                p.p2,
                p.p4,
            ],
        )?;
        tr.stage(Stage::Backbone);
        net.backbone.run(
            frame,
            rings.i8(),
            last.i8(),
            cols.words(),
            feat8.i8(),
            p2acc.i32(),
            p4acc.i32(),
            p2.i8(),
            p4.i8(),
        )?;
    }
    // The backbone's scratch is dead: the fusion's unpacked rows go over it.
    let [feat8, fine, fusion_w, p2, p4, tmp] = carve_regions(
        arena,
        [p.feat8[side], p.fine[side], p.fusion_w, p.p2, p.p4, p.tmp],
    )?;
    tr.stage(Stage::Fusion);
    net.fusion.run(
        p2.i8(),
        p4.i8(),
        feat8.i8(),
        fine.i8(),
        tmp.i8(),
        p.n8,
        // The aligned words of the span (all of it: the plan's offsets are 16-aligned); a
        // shorter view would only leave layers unprepared.
        fusion_w.words(),
    );
    Ok(())
}

/// Attention, matching and head on A's coarse features at `xa` (`feat8[A]`, or the keyframe
/// copy) and `feat8[B]`; returns the number of coarse matches.
pub(super) fn int8_rest(
    net: &Int8Net<'_>,
    p: &QuantPlan,
    arena: &mut [u32],
    xa: Span,
    tr: &mut impl Trace,
) -> Result<usize, Error> {
    {
        let [xa, xb, q, k, v, stage, msg, acc, scores, probs, tok, tok_acc, tok_scale, mproj] =
            carve_regions(
                arena,
                [
                    xa,
                    p.feat8[1],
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
                ],
            )?;
        let mut s = coarse_attention::Int8Scratch {
            q: q.i8(),
            k: k.i8(),
            v: v.i8(),
            stage: stage.i8(),
            msg: msg.i8(),
            acc: acc.i32(),
            scores: scores.i32(),
            probs: probs.u16(),
            tok: tok.i8(),
            tok_acc: tok_acc.i32(),
            tok_scale: tok_scale.f32(),
            mproj: mproj.i32(),
        };
        tr.stage(Stage::CoarseAttention);
        net.attention.run(xa.i8(), xb.i8(), p.h8, p.w8, &mut s);
    }
    tr.stage(Stage::CoarseMatching);
    {
        let [xa, xb, stats] = carve_regions(arena, [xa, p.feat8[1], p.stats])?;
        net.matching.scores(xa.i8(), xb.i8(), p.n8, stats.f32())?;
    }
    // The coarse records may lie over the keyframe copy, which the scores were the last to read.
    let [fa, fb, mut stats, coarse, head, head_f] = carve_regions(
        arena,
        [
            p.fine[0], p.fine[1], p.stats, p.coarse, p.head_tmp, p.head_f32,
        ],
    )?;
    let coarse = coarse.coarse();
    let n = net
        .matching
        .select(p.h8, p.w8, stats.reborrow().f32(), coarse)?;
    tr.stage(Stage::EvidentialHead);
    // The statistics are dead after the selection: the head's unpacked rows go over them.
    net.head.run(
        fa.i8(),
        fb.i8(),
        coarse,
        n,
        head.i8(),
        head_f.f32(),
        stats.words(),
    );
    Ok(n)
}
