//! Winograd twin of `i8.rs` for stride-1 blocks on int8 inputs (bit-exact with it; the
//! property suite compares both with the same integer reference).
//!
//! One output row is the 1-D Winograd F(2, 3) along the row, per input channel and kernel
//! row: each pair of outputs `(2 t, 2 t + 1)` takes four multiplies per tap row where the
//! direct conv takes six, in exact integers. With `d = x[2 t - 1..2 t + 3]` one input row's
//! four values and `g` the kernel row's three weights,
//!
//! ```text
//! v = B^T d = (d0 - d2, d1 + d2, d2 - d1, d1 - d3)
//! u = 2 G g = (2 g0, g0 + g1 + g2, g0 - g1 + g2, 2 g2)
//! m_i = sum over (ci, ky) of u_i v_i
//! 2 y0 = m0 + m1 + m2,  2 y1 = m1 - m2 - m3
//! ```
//!
//! (Lavin and Gray's F(2, 3) with `G` scaled by 2, so that `u` is an integer; `2 y` is even
//! and the halving exact.) `v` lies in [-255, 255] and `u` in [-384, 384], int16 both, so each
//! `m_i` is a dot product of int16 pairs over `K = 3 c_in`: the `SMLAD` loop of
//! [`dot4_i16_patches`] for four output channels at a time. Taps outside the image hold the
//! input zero point, so the sum is `sum k x - x_zp sum k` as in the im2col twin.
//!
//! Scratch ([`wino_words`]): `v` of the whole row, `[4][T][K]` int16 (`T = w / 2` tiles), `u`
//! of one group of four output channels, `[4][K / 4][4][4]` int16, rebuilt per group and row,
//! and a row of the zero point for a missing input row. It serves input channels in eights up
//! to 32, output channels in fours, even rows of at least 8 and multipliers below 1/4
//! ([`wino_serves`], `Requant::narrow`: the shipped blocks) and says whether it wrote; other
//! blocks take the im2col twin. On the M7 the row's and the weights' transforms are `asm!`
//! loops (`transform_interior`, `transform_weights_row`); off it, value by value.

use super::ConvRowI8;
use crate::kernels::linear::dot4_i16_patches;
use crate::quant::{sat_i8_from, sat_i8_full as sat_i8, NarrowRequant, Requant};

/// Tiles of one Winograd pass over the sums (the rest of a row goes in further passes).
const RUN: usize = 20;

/// Most `K` (`3 c_in`) served: the M7's transform keeps a table of `K` row pointers on the
/// stack.
const K_MAX_ASM: usize = 96;

/// Whether [`conv3x3_row_i8_wino`] serves a block: input channels in eights up to 32 (`K = 3
/// c_in` a whole number of `SMLAD` passes, at most [`K_MAX_ASM`]), output channels in fours
/// and an even row of at least eight values (the shipped blocks'; others take the im2col
/// twin).
pub const fn wino_serves(c_in: usize, c_out: usize, w_in: usize) -> bool {
    c_in > 0
        && c_in.is_multiple_of(8)
        && 3 * c_in <= K_MAX_ASM
        && c_out > 0
        && c_out.is_multiple_of(4)
        && w_in >= 8
        && w_in.is_multiple_of(2)
}

/// Words of scratch that [`conv3x3_row_i8_wino`] needs for one output row.
pub const fn wino_words(c_in: usize, w_in: usize) -> usize {
    let kw = 3 * c_in / 2;
    // The padding row (w_in bytes) in whole 16-byte blocks, as the arena aligns its spans.
    kw * (4 * (w_in / 2) + 16) + 4 * w_in.div_ceil(16)
}

/// Winograd twin of [`super::conv3x3_row_i8`] on int8 rows at stride 1 (bit-identical output)
/// for the blocks it serves ([`wino_serves`], every multiplier below 1/4: `Requant::narrow`),
/// with the scratch `scratch` ([`wino_words`] words); true when it wrote the row. Another
/// block (stride 2 too) or a too-short `scratch` writes nothing and gives false (the backbone
/// then takes the im2col twin).
pub fn conv3x3_row_i8_wino(
    rows: [Option<&[i8]>; 3],
    l: &ConvRowI8<'_>,
    scratch: &mut [u32],
    out: &mut [i8],
) -> bool {
    let ConvRowI8 {
        c_in,
        w_in,
        stride,
        weight,
        bias,
        rq,
        zp,
        relu,
    } = *l;
    stride == 1 && row_stride1(rows, c_in, w_in, weight, bias, rq, zp, relu, scratch, out)
}

/// [`conv3x3_row_i8_wino`] at stride 1, its arguments as values: reading them through the
/// `ConvRowI8` reference in the body cost 606 B more of the M7 image's flash (the same code).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn row_stride1(
    rows: [Option<&[i8]>; 3],
    c_in: usize,
    w_in: usize,
    weight: &[i8],
    bias: &[i32],
    rq: &[Requant],
    zp: [i32; 2],
    relu: bool,
    scratch: &mut [u32],
    out: &mut [i8],
) -> bool {
    let c_out = bias.len();
    let (w, kk) = (w_in, 9 * c_in);
    let narrow = rq.len() >= c_out && rq[..c_out].iter().all(|r| r.narrow().is_some());
    if scratch.len() < wino_words(c_in, w) || !wino_serves(c_in, c_out, w) || !narrow {
        return false;
    }
    let [x_zp, y_zp] = zp;
    let lo = if relu { y_zp } else { -127 };
    // The zero point of an int8 grid is an int8 value (-128 or 0 here).
    let pad = x_zp.clamp(-128, 127) as i16;
    let rows = rows.map(|r| r.map(|r| &r[..c_in * w]));
    let weight = &weight[..c_out * kk];
    let out = &mut out[..c_out * w];
    let (tiles, kp) = (w / 2, 3 * c_in);
    let kw = kp / 2;
    let (vw, rest) = scratch[..wino_words(c_in, w)].split_at_mut(4 * tiles * kw);
    let (uw, padrow) = rest.split_at_mut(16 * kw);
    transform_row(rows, c_in, w, pad, kp, vw, bytemuck::cast_slice_mut(padrow));
    let mut m = [[[0i32; 4]; RUN]; 4];
    let mut co = 0;
    while co + 4 <= c_out {
        // `sum k` over the nine taps of every input channel is `sum u1` over the rows `K`.
        let ksum = transform_weights(&weight[co * kk..(co + 4) * kk], c_in, kp, uw);
        let b: [i32; 4] = core::array::from_fn(|r| bias[co + r] - x_zp * ksum[r]);
        let r4 = [rq[co], rq[co + 1], rq[co + 2], rq[co + 3]];
        let (o0, rest) = out[co * w..(co + 4) * w].split_at_mut(w);
        let (o1, rest) = rest.split_at_mut(w);
        let (o2, o3) = rest.split_at_mut(w);
        let mut outs = [o0, o1, o2, o3];
        let plan = Tiles {
            v: vw,
            u: uw,
            tiles,
            kw,
        };
        // Every multiplier below 1/4 (checked above: `Requant::narrow`).
        let n4 = r4.map(|r| r.narrow().unwrap_or(NarrowRequant::ZERO));
        if lo == -128 {
            // The zero point -128 (the shipped models' ReLU blocks but the last): the
            // saturation alone is the clamp, as in the im2col twin.
            let put = move |r: usize, s: i32| sat_i8(n4[r].apply(b[r] + s) + y_zp);
            plan.group(&mut m, &mut outs, put);
        } else {
            let put = move |r: usize, s: i32| sat_i8_from(n4[r].apply(b[r] + s) + y_zp, lo);
            plan.group(&mut m, &mut outs, put);
        }
        co += 4;
    }
    true
}

/// The transforms of one row (`v`: `[4][tiles][2 kw]` int16 as words; `u`: one group's
/// `4 x 4 kw` words).
#[derive(Clone, Copy)]
struct Tiles<'a> {
    v: &'a [u32],
    u: &'a [u32],
    tiles: usize,
    kw: usize,
}

impl Tiles<'_> {
    /// The group's four output rows: per run of [`RUN`] tiles the four positions' sums
    /// ([`dot4_i16_patches`]), then each tile's two outputs through `put(row, sum)` (by value,
    /// so that its constants stay in registers).
    #[inline(always)]
    fn group(
        self,
        m: &mut [[[i32; 4]; RUN]; 4],
        outs: &mut [&mut [i8]; 4],
        put: impl Fn(usize, i32) -> i8 + Copy,
    ) {
        let Tiles { v, u, tiles, kw } = self;
        let mut t0 = 0;
        while t0 < tiles {
            let n = RUN.min(tiles - t0);
            for (i, mi) in m.iter_mut().enumerate() {
                let vi = &v[(i * tiles + t0) * kw..(i * tiles + t0 + n) * kw];
                dot4_i16_patches(vi, kw, &u[i * 4 * kw..(i + 1) * 4 * kw], &mut mi[..n]);
            }
            let [m0, m1, m2, m3] = &*m;
            for (r, o) in outs.iter_mut().enumerate() {
                let o = &mut o[2 * t0..2 * (t0 + n)];
                for ((((pair, a), b), c), d) in
                    o.chunks_exact_mut(2).zip(m0).zip(m1).zip(m2).zip(m3)
                {
                    let (y0, y1) = outputs([a[r], b[r], c[r], d[r]]);
                    pair[0] = put(r, y0);
                    pair[1] = put(r, y1);
                }
            }
            t0 += n;
        }
    }
}

/// The two outputs of a tile from its four sums (`2 y` is even: the halving is exact).
#[inline(always)]
fn outputs(m: [i32; 4]) -> (i32, i32) {
    ((m[0] + m[1] + m[2]) >> 1, (m[1] - m[2] - m[3]) >> 1)
}

/// `v = B^T d` of every tile of the row into `v` (words of `[4][tiles][kp]` int16, `K = 3 ci +
/// ky`; the halves past `3 c_in` zero); a missing row is `padrow` (`w` values, filled with
/// the zero point here). The interior tiles `1..tiles - 1` (all four columns inside the row)
/// take [`transform_interior`] (on the M7 one `asm!` loop), the two edge tiles
/// [`transform_edges`].
fn transform_row(
    rows: [Option<&[i8]>; 3],
    c_in: usize,
    w: usize,
    pad: i16,
    kp: usize,
    v: &mut [u32],
    padrow: &mut [i8],
) {
    let tiles = w / 2;
    let padrow = &mut padrow[..w];
    if rows.iter().any(Option::is_none) {
        padrow.fill(pad as i8);
    }
    let padrow: &[i8] = padrow;
    let row = |k: usize| match rows[k % 3] {
        Some(r) => &r[(k / 3) * w..(k / 3 + 1) * w],
        None => padrow,
    };
    let v: &mut [i16] = bytemuck::cast_slice_mut(&mut v[..2 * tiles * kp]);
    let (v0, rest) = v.split_at_mut(tiles * kp);
    let (v1, rest) = rest.split_at_mut(tiles * kp);
    let (v2, v3) = rest.split_at_mut(tiles * kp);
    let mut planes = [v0, v1, v2, v3];
    transform_interior(&row, c_in, w, kp, &mut planes);
    transform_edges(&row, c_in, w, pad, kp, &mut planes);
}

/// The four values `v` of one tile from its four columns.
#[inline(always)]
fn winograd_v(d: [i16; 4]) -> [i16; 4] {
    [d[0] - d[2], d[1] + d[2], d[2] - d[1], d[1] - d[3]]
}

/// [`transform_row`] of the tiles `0` and `tiles - 1` (`w >= 4`), whose outer columns are
/// padding.
fn transform_edges<'r>(
    row: &impl Fn(usize) -> &'r [i8],
    c_in: usize,
    w: usize,
    pad: i16,
    kp: usize,
    planes: &mut [&mut [i16]; 4],
) {
    let last = (w / 2 - 1) * kp;
    for k in 0..3 * c_in {
        let r: &[i8; 3] = row(k)[..3].try_into().unwrap();
        let e: &[i8; 3] = row(k)[w - 3..w].try_into().unwrap();
        let first = winograd_v([pad, r[0].into(), r[1].into(), r[2].into()]);
        let end = winograd_v([e[0].into(), e[1].into(), e[2].into(), pad]);
        for ((p, a), z) in planes.iter_mut().zip(first).zip(end) {
            p[k] = a;
            p[last + k] = z;
        }
    }
}

/// [`transform_row`] of the interior tiles `1..tiles - 1`, value by value (off the M7).
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
fn transform_interior<'r>(
    row: &impl Fn(usize) -> &'r [i8],
    c_in: usize,
    w: usize,
    kp: usize,
    planes: &mut [&mut [i16]; 4],
) {
    let tiles = w / 2;
    for k in 0..3 * c_in {
        let r = row(k);
        for t in 1..tiles.saturating_sub(1) {
            let d: &[i8; 4] = r[2 * t - 1..2 * t + 3].try_into().unwrap();
            for (p, x) in planes.iter_mut().zip(winograd_v(d.map(i16::from))) {
                p[t * kp + k] = x;
            }
        }
    }
}

/// One pair of rows `K, K + 1` of [`transform_interior`]: their base pointers from the table
/// (`r0`), one unaligned word of each at the tile's offset (`r2`), their even and odd columns
/// by `SXTB16`, the pairs `(d_j of K, d_j of K + 1)` by `PKHBT`/`PKHTB`, and `v` by
/// `SSUB16`/`SADD16` into the four planes (`r4`, `r5`, `r8`, `r9`).
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
macro_rules! row_pair_v {
    () => {
        concat!(
            "ldrd r10, r11, [r0], #8\n",
            "ldr r10, [r10, r2]\n",
            "ldr r11, [r11, r2]\n",
            "sxtb16 r12, r10, ror #8\n",
            "sxtb16 r10, r10\n",
            "sxtb16 lr, r11, ror #8\n",
            "sxtb16 r11, r11\n",
            "pkhbt r1, r10, r11, lsl #16\n",
            "pkhtb r11, r11, r10, asr #16\n",
            "pkhbt r3, r12, lr, lsl #16\n",
            "pkhtb lr, lr, r12, asr #16\n",
            "ssub16 r1, r1, r11\n",
            "str r1, [r4], #4\n",
            "sadd16 r10, r3, r11\n",
            "str r10, [r5], #4\n",
            "ssub16 r11, r11, r3\n",
            "str r11, [r8], #4\n",
            "ssub16 r3, r3, lr\n",
            "str r3, [r9], #4\n",
        )
    };
}

/// One pair of rows `K, K + 1` of [`transform_weights_row`]: the word at `$w` and the halfword
/// at `$h` bytes from the weights' pointer (six weights), `SXTB16` and `PKHBT` into the pairs
/// `(g_j of K, g_j of K + 1)`, `u` by `SADD16`/`SSUB16`, `u1` into the channel's sum by two
/// `SXTAH`, and the four words stored with the post-increment `$step`.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[rustfmt::skip]
macro_rules! row_pair_u {
    ($w:literal, $h:literal, $step:literal) => {
        concat!(
            "ldr {a}, [{wp}, #", $w, "]\n",
            "ldrh {c}, [{wp}, #", $h, "]\n",
            "sxtb16 {b}, {a}, ror #8\n",
            "sxtb16 {a}, {a}\n",
            "sxtb16 {d}, {c}, ror #8\n",
            "sxtb16 {c}, {c}\n",
            "pkhbt {x}, {b}, {c}, lsl #16\n",
            "pkhbt {c}, {a}, {b}\n",
            "lsr {b}, {a}, #16\n",
            "pkhbt {a}, {b}, {d}, lsl #16\n",
            "sadd16 {b}, {c}, {c}\n",
            "sadd16 {d}, {a}, {a}\n",
            "sadd16 {c}, {c}, {a}\n",
            "sadd16 {a}, {c}, {x}\n",
            "ssub16 {c}, {c}, {x}\n",
            "sxtah {ks}, {ks}, {a}\n",
            "sxtah {ks}, {ks}, {a}, ror #16\n",
            "str {b}, [{p0}], #", $step, "\n",
            "str {a}, [{p1}], #", $step, "\n",
            "str {c}, [{p2}], #", $step, "\n",
            "str {d}, [{p3}], #", $step, "\n",
        )
    };
}

/// [`transform_row`] of the interior tiles on the M7, for the shapes served (`K = 3 c_in =
/// kp` even, at most [`K_MAX_ASM`], rows of at least four tiles): per pair of rows `K, K + 1` one unaligned
/// word of each, `SXTB16` into their even and odd columns, `PKHBT`/`PKHTB` into the pairs `(d_j
/// of K, d_j of K + 1)` and one `SSUB16`/`SADD16` per position, stored as the pair's word in
/// each of the four planes: two pairs per pass, 41 instructions per four rows of a tile, where
/// the value-by-value loop takes about 50 per row.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[allow(unsafe_code)]
fn transform_interior<'r>(
    row: &impl Fn(usize) -> &'r [i8],
    c_in: usize,
    w: usize,
    kp: usize,
    planes: &mut [&mut [i16]; 4],
) {
    let tiles = w / 2;
    let ok = kp == 3 * c_in
        && kp % 4 == 0
        && (4..=K_MAX_ASM).contains(&kp)
        && tiles >= 4
        && planes.iter().all(|p| p.len() >= tiles * kp);
    if !ok {
        return; // not a served shape (`wino_serves`, checked by the caller)
    }
    // Row K's first value (each `row(K)` holds `w` values).
    let mut table = [core::ptr::null::<i8>(); K_MAX_ASM];
    for (k, p) in table[..kp].iter_mut().enumerate() {
        *p = row(k)[..w].as_ptr();
    }
    let tbl = table[..kp].as_ptr_range();
    let [v0, v1, v2, v3] = planes;
    // SAFETY: the block lowers `sp` by 16 bytes (a multiple of 8) and restores it; its frame
    // holds the table's end at [sp], its start at [sp + 4] and the last offset at [sp + 8].
    // For tile t in 1..tiles - 1 (the offset `2 t - 1` in r2, from 1 to `2 tiles - 5`,
    // stepping by 2) it reads, for each of the `kp` rows (the table: each row holds `w =
    // 2 tiles` values), the bytes `2 t - 1..2 t + 3 <= 2 tiles - 1 < w`; the table by `LDRD`
    // (4-byte aligned pointers), two pairs per pass (`kp` a multiple of 4, so the table's end
    // is a pass boundary). It writes one word (two halves) per pair of rows into each
    // plane, from half `kp` (tile 1) on, `(tiles - 2) kp` halves in all, inside each plane's
    // `tiles kp` halves (4-byte aligned: `kp` is even and the planes are word slices cut at
    // multiples of `tiles kp` halves), by post-increment. Every register it names is an
    // operand, clobbered; no flags survive.
    unsafe {
        core::arch::asm!(
            "sub sp, sp, #16",
            "str r1, [sp, #0]",
            "str r0, [sp, #4]",
            "str r3, [sp, #8]",
            "3:",
            "ldr r0, [sp, #4]",
            "2:",
            row_pair_v!(),
            row_pair_v!(),
            "ldr r1, [sp, #0]",
            "cmp r0, r1",
            "bne 2b",
            "adds r2, r2, #2",
            "ldr r1, [sp, #8]",
            "cmp r2, r1",
            "bne 3b",
            "add sp, sp, #16",
            inout("r0") tbl.start => _,
            inout("r1") tbl.end => _,
            inout("r2") 1usize => _,
            inout("r3") 2 * tiles - 3 => _,
            inout("r4") v0[kp..].as_mut_ptr() => _,
            inout("r5") v1[kp..].as_mut_ptr() => _,
            inout("r8") v2[kp..].as_mut_ptr() => _,
            inout("r9") v3[kp..].as_mut_ptr() => _,
            out("r10") _,
            out("r11") _,
            out("r12") _,
            out("lr") _,
        );
    }
}

/// `u = 2 G g` of four output channels' weights `w4` (`[4][c_in][3][3]`) into `u` (words: per
/// position `i`, `4 kw` words laid out as [`dot4_i16_patches`] reads its rows: per pass of
/// four `K`, the four rows' four halves in turn); returns each channel's `sum k` (the sum of
/// its `u1`). Out of line: one copy for all requantization paths. Off the M7, value by value.
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
#[inline(never)]
fn transform_weights(w4: &[i8], c_in: usize, kp: usize, u: &mut [u32]) -> [i32; 4] {
    let u: &mut [i16] = bytemuck::cast_slice_mut(&mut u[..8 * kp]);
    let (u0, rest) = u.split_at_mut(4 * kp);
    let (u1, rest) = rest.split_at_mut(4 * kp);
    let (u2, u3) = rest.split_at_mut(4 * kp);
    let mut ksum = [0i32; 4];
    for (r, (k, sum)) in w4.chunks_exact(9 * c_in).zip(&mut ksum).enumerate() {
        // Row K of channel r goes to half 16 (K / 4) + 4 r + K % 4 of each position's block.
        for (kr, g) in k.chunks_exact(3).enumerate() {
            let x = winograd_u(g);
            let at = 16 * (kr / 4) + 4 * r + kr % 4;
            u0[at] = x[0];
            u1[at] = x[1];
            u2[at] = x[2];
            u3[at] = x[3];
            *sum += i32::from(x[1]);
        }
    }
    ksum
}

/// [`transform_weights`] on the M7: one `asm!` loop per channel ([`transform_weights_row`]).
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(never)]
fn transform_weights(w4: &[i8], _c_in: usize, kp: usize, u: &mut [u32]) -> [i32; 4] {
    let (u0, rest) = u[..8 * kp].split_at_mut(2 * kp);
    let (u1, rest) = rest.split_at_mut(2 * kp);
    let (u2, u3) = rest.split_at_mut(2 * kp);
    let mut planes = [u0, u1, u2, u3];
    let w4 = &w4[..(12 * kp).min(w4.len())];
    core::array::from_fn(|r| match w4.get(r * 3 * kp..(r + 1) * 3 * kp) {
        Some(k) => transform_weights_row(k, r, &mut planes),
        None => 0,
    })
}

/// [`transform_weights`] of channel `r` (`k`: its `3 kp` weights, `kp` a multiple of 4) on
/// the M7: per two rows `K, K + 1` (six weights) one unaligned word and one halfword,
/// `SXTB16` and `PKHBT` into the pairs `(g_j of K, g_j of K + 1)`, `SADD16`/`SSUB16` into the
/// four `u` pairs, each stored as one word of its plane (`planes[i]`: `2 kp` words), and `u1`
/// added into the channel's `sum k` by two `SXTAH`: 23 instructions per two rows.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[allow(unsafe_code)]
#[inline(never)]
fn transform_weights_row(k: &[i8], r: usize, planes: &mut [&mut [u32]; 4]) -> i32 {
    let kp = k.len() / 3;
    if kp < 4 || kp % 4 != 0 || r >= 4 || planes.iter().any(|p| p.len() < 2 * kp) {
        return 0;
    }
    let [p0, p1, p2, p3] = planes;
    let mut ksum = 0i32;
    // SAFETY: pass s (of `kp / 4 >= 1`) reads bytes `12 s..12 s + 12` of `k` (a word at `12 s`
    // and `12 s + 6`, a halfword at `12 s + 4` and `12 s + 10`: the last ends at `3 kp`), by
    // immediate offsets from the pointer it then advances by 12, and writes words `2 r + 8 s`
    // and `2 r + 8 s + 1` of each plane (at most `2 kp - 1`, inside the `2 kp` words; 4-byte
    // aligned), by post-increment. Only register operands are written; no stack.
    unsafe {
        core::arch::asm!(
            "2:",
            row_pair_u!("0", "4", "4"),
            row_pair_u!("6", "10", "28"),
            "adds {wp}, {wp}, #12",
            "subs {n}, {n}, #1",
            "bne 2b",
            wp = inout(reg) k.as_ptr() => _,
            n = inout(reg) kp / 4 => _,
            p0 = inout(reg) p0[2 * r..].as_mut_ptr() => _,
            p1 = inout(reg) p1[2 * r..].as_mut_ptr() => _,
            p2 = inout(reg) p2[2 * r..].as_mut_ptr() => _,
            p3 = inout(reg) p3[2 * r..].as_mut_ptr() => _,
            ks = inout(reg) ksum,
            a = out(reg) _,
            b = out(reg) _,
            c = out(reg) _,
            d = out(reg) _,
            x = out(reg) _,
            options(nostack),
        );
    }
    ksum
}

/// `2 G g` of one kernel row (the M7's `asm!` twin is in `transform_weights_row`).
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
#[inline(always)]
fn winograd_u(g: &[i8]) -> [i16; 4] {
    let (g0, g1, g2) = (i16::from(g[0]), i16::from(g[1]), i16::from(g[2]));
    [2 * g0, g0 + g1 + g2, g0 - g1 + g2, 2 * g2]
}
