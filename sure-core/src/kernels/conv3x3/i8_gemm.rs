//! im2col twins of `i8.rs`, for int8 rows and for the first block's `u8` pixels (bit-exact
//! with it; the property suite compares both with the same integer reference).
//!
//! Each output column's `3 x 3 x c_in` patch is gathered once into `cols` (`[w_out][9 c_in]`,
//! in the weights' `[ci][ky][kx]` order), and every output channel is then one dot product of
//! its weight row with the patch: [`crate::kernels::linear::dot4_i8_patches`], four output
//! channels per pass, which on a DSP Cortex-M is a register-blocked `SMLAD` loop (two
//! multiply-accumulates per instruction) where per-tap loops compile to one `SMLABB` per
//! multiply-accumulate. Taps outside the image (missing rows, the border
//! columns) hold the input zero point, so `sum k (x - x_zp)` over the nine taps is
//! `sum k x - x_zp sum k` with every weight in the sum: no border case remains.

use super::ConvRowI8;
use crate::kernels::linear::{dot4_i8_patches, dot_i8};
use crate::quant::{sat_i8_from, sat_i8_full as sat_i8, Requant};

/// Bytes of `cols` that [`conv3x3_row_i8_gemm`] needs for one output row.
pub const fn im2col_len(c_in: usize, w_in: usize, stride: usize) -> usize {
    9 * c_in * ((w_in - 1) / stride + 1)
}

/// im2col twin of [`super::conv3x3_row_i8`] on int8 rows (bit-identical output) with the patch
/// scratch `cols` ([`im2col_len`] bytes).
pub fn conv3x3_row_i8_gemm(
    rows: [Option<&[i8]>; 3],
    l: &ConvRowI8<'_>,
    cols: &mut [i8],
    out: &mut [i8],
) {
    let (c_in, w_in) = (l.c_in, l.w_in);
    let kk = 9 * c_in;
    // The zero point of an int8 grid is an int8 value (-128 or 0 here).
    let pad = l.zp[0].clamp(-128, 127) as i8;
    let cols = &mut cols[..kk * l.w_out()];
    let rows = rows.map(|r| r.map(|r| &r[..c_in * w_in]));
    im2col_row(rows, c_in, w_in, l.stride, pad, cols);
    gemm_patches(cols, kk, l, out);
}

/// Patch length of the pixel rows' im2col patches: their nine taps (one input channel) and
/// seven that the zero weights after them ignore, so that the dot takes the M7's `SMLAD` loop
/// of 16-byte patches.
pub const PIXEL_KK: usize = 16;

/// Output channels per pass of [`conv3x3_row_u8_i8_gemm`] (its padded weights live on the
/// stack).
const PIXEL_CO: usize = 16;

/// Bytes of `patches` that [`conv3x3_row_u8_i8_gemm`] needs for one output row.
pub const fn pixel_patches_len(w_in: usize, stride: usize) -> usize {
    PIXEL_KK * ((w_in - 1) / stride + 1)
}

/// im2col twin of [`super::conv3x3_row_i8`] on `u8` pixel rows (one channel, zero point 0;
/// bit-identical output), the backbone's first block: the pixels as int8 patches with zero
/// point -128 (`q = p - 128`, so `q - zp = p`: the pixel twin's sums, [`pixel_patches`]) and
/// the weights' rows of nine as rows of [`PIXEL_KK`], by [`gemm_patches`]; `patches` is
/// [`pixel_patches_len`] bytes of scratch.
pub fn conv3x3_row_u8_i8_gemm(
    rows: [Option<&[u8]>; 3],
    l: &ConvRowI8<'_>,
    patches: &mut [i8],
    out: &mut [i8],
) {
    let w_out = l.w_out();
    let patches = &mut patches[..PIXEL_KK * w_out];
    pixel_patches(rows, l.w_in, l.stride, patches);
    let patches: &[i8] = patches;
    let mut wpad = [0i8; PIXEL_KK * PIXEL_CO];
    let chunks = l.weight.chunks(9 * PIXEL_CO).zip(l.bias.chunks(PIXEL_CO));
    for (c, (wc, bias)) in chunks.enumerate() {
        let n = bias.len();
        for (dst, src) in wpad.chunks_exact_mut(PIXEL_KK).zip(wc.chunks_exact(9)) {
            dst[..9].copy_from_slice(src);
        }
        let co = c * PIXEL_CO;
        let chunk = ConvRowI8 {
            weight: &wpad[..PIXEL_KK * n],
            bias,
            rq: &l.rq[co..co + n],
            zp: [-128, l.zp[1]],
            ..*l
        };
        gemm_patches(
            patches,
            PIXEL_KK,
            &chunk,
            &mut out[co * w_out..(co + n) * w_out],
        );
    }
}

/// The pixel rows' im2col patches of one output row (`patches`: `w_out` of [`PIXEL_KK`]
/// bytes): the nine taps `p - 128` as int8 (`p ^ 0x80`), -128 (the zero point, so a tap
/// contributes nothing) outside the image, the rest of each patch 0.
fn pixel_patches(rows: [Option<&[u8]>; 3], w: usize, stride: usize, patches: &mut [i8]) {
    let q = |p: u8| (p ^ 0x80) as i8;
    for (x, patch) in patches.chunks_exact_mut(PIXEL_KK).enumerate() {
        let c = x * stride;
        for (taps, row) in patch.chunks_exact_mut(3).zip(rows) {
            let at = |x: Option<usize>| match (row, x) {
                (Some(r), Some(x)) if x < w => q(r[x]),
                _ => -128,
            };
            match row {
                Some(r) if c >= 1 && c + 1 < w => {
                    let t: &[u8; 3] = r[c - 1..c + 2].try_into().unwrap();
                    taps.copy_from_slice(&t.map(q));
                }
                _ => {
                    taps[0] = at(c.checked_sub(1));
                    taps[1] = at(Some(c));
                    taps[2] = at(Some(c + 1));
                }
            }
        }
        patch[9..].fill(0);
    }
}

/// The dots and requantization of [`conv3x3_row_i8_gemm`] on patches already gathered:
/// `cols` holds `w_out` patches of `kk` values (`out` is `[c_out][w_out]`), `l.weight` the
/// `[c_out][kk]` rows (taps that a patch pads beyond its nine per channel take weight 0, so
/// `sum k` is unchanged), `l.zp` the input zero point that the patches' missing taps hold and
/// the output's (`l`'s shape is not read).
pub fn gemm_patches(cols: &[i8], kk: usize, l: &ConvRowI8<'_>, out: &mut [i8]) {
    let (bias, rq) = (l.bias, l.rq);
    let [x_zp, y_zp] = l.zp;
    let lo = if l.relu { y_zp } else { -127 };
    let w_out = cols.len() / kk.max(1);
    let cols = &cols[..kk * w_out];
    let c_out = bias.len();
    let weight = &l.weight[..c_out * kk];
    // By value (`move`) and `sat_i8_from` rather than `clamp`: the output closure below then
    // reads its constants from its own captures, one load each, and has no `min <= max` check
    // per output (`lo` is at most 127: an int8 zero point or -127).
    let rq_out = move |acc: i32, r: Requant| sat_i8_from(r.apply(acc) + y_zp, lo);
    let bias_int = |co: usize| {
        let ksum: i32 = weight[co * kk..(co + 1) * kk]
            .iter()
            .map(|&k| i32::from(k))
            .sum();
        bias[co] - x_zp * ksum
    };
    let mut co = 0;
    while co + 4 <= c_out {
        let b = [
            bias_int(co),
            bias_int(co + 1),
            bias_int(co + 2),
            bias_int(co + 3),
        ];
        let w4 = &weight[co * kk..(co + 4) * kk];
        let r4 = [rq[co], rq[co + 1], rq[co + 2], rq[co + 3]];
        // The four output rows, split once; each run of sums requantized channel by channel.
        let (o0, rest) = out[co * w_out..(co + 4) * w_out].split_at_mut(w_out);
        let (o1, rest) = rest.split_at_mut(w_out);
        let (o2, o3) = rest.split_at_mut(w_out);
        let mut outs = [o0, o1, o2, o3];
        if let [Some(n0), Some(n1), Some(n2), Some(n3)] = r4.map(Requant::narrow) {
            // Every multiplier below 1/4 (the shipped models'): no test of the shift per
            // output; with the zero point -128 (every block's ReLU output but the last) the
            // saturation alone is the clamp.
            let n4 = [n0, n1, n2, n3];
            if lo == -128 {
                let put = move |r: usize, s: i32| sat_i8(n4[r].apply(b[r] + s) + y_zp);
                dot4_i8_patches(cols, kk, w4, &mut |x0, sums| {
                    requant_run(&mut outs, x0, sums, put)
                });
            } else {
                let put = move |r: usize, s: i32| sat_i8_from(n4[r].apply(b[r] + s) + y_zp, lo);
                dot4_i8_patches(cols, kk, w4, &mut |x0, sums| {
                    requant_run(&mut outs, x0, sums, put)
                });
            }
        } else {
            let put = move |r: usize, s: i32| rq_out(b[r] + s, r4[r]);
            dot4_i8_patches(cols, kk, w4, &mut |x0, sums| {
                requant_run(&mut outs, x0, sums, put)
            });
        }
        co += 4;
    }
    while co < c_out {
        let b = bias_int(co);
        let wr = &weight[co * kk..(co + 1) * kk];
        for (x, patch) in cols.chunks_exact(kk).enumerate() {
            out[co * w_out + x] = rq_out(b + dot_i8(wr, patch), rq[co]);
        }
        co += 1;
    }
}

/// `outs[r][x0 + i] = put(r, sums[i][r])` for the four output rows, channel by channel: `put`
/// by value, so that its constants stay in registers (the int8 stores could alias a borrowed
/// capture).
#[inline(always)]
fn requant_run(
    outs: &mut [&mut [i8]; 4],
    x0: usize,
    sums: &[[i32; 4]],
    put: impl Fn(usize, i32) -> i8 + Copy,
) {
    for (r, o) in outs.iter_mut().enumerate() {
        let o = &mut o[x0..x0 + sums.len()];
        for (v, s) in o.iter_mut().zip(sums) {
            *v = put(r, s[r]);
        }
    }
}

/// Every output column's patch of one row into `cols` (`[w_out][9 c_in]`, rows of `c_in
/// w_in` values): out of line, so that the gather's pointers and counters have the registers
/// to themselves.
#[inline(never)]
fn im2col_row(
    rows: [Option<&[i8]>; 3],
    c_in: usize,
    w_in: usize,
    stride: usize,
    pad: i8,
    cols: &mut [i8],
) {
    let kk = 9 * c_in;
    // Checked once per row: what `gather_interior` relies on.
    let full = rows.map(|r| r.filter(|r| c_in >= 1 && r.len() >= c_in * w_in));
    for (x, patch) in cols.chunks_exact_mut(kk).enumerate() {
        let c = x * stride;
        // The common case, an interior column with all three rows.
        if let ([Some(r0), Some(r1), Some(r2)], true) = (full, c >= 1 && c + 1 < w_in) {
            gather_interior([r0, r1, r2], c_in, w_in, c - 1, patch);
            continue;
        }
        for (ci, taps) in patch.chunks_exact_mut(9).enumerate() {
            for (ky, dst) in taps.chunks_exact_mut(3).enumerate() {
                match rows[ky] {
                    None => dst.fill(pad),
                    Some(r) => {
                        let row = &r[ci * w_in..(ci + 1) * w_in];
                        dst[0] = if c == 0 { pad } else { row[c - 1] };
                        dst[1] = row[c];
                        dst[2] = if c + 1 < w_in { row[c + 1] } else { pad };
                    }
                }
            }
        }
    }
}

/// The patch of an interior column whose three rows exist: for each input channel `ci` the
/// taps `rows[ky][ci w_in + at..][..3]` into `patch[9 ci + 3 ky..][..3]`. The caller
/// guarantees `c_in >= 1`, `at + 3 <= w_in`, rows of at least `c_in w_in` values and a patch
/// of `9 c_in`. Each tap row of the channels but the last goes as one unaligned 4-byte word
/// whose fourth byte the next write overwrites, the last channel's as three bytes (a fourth
/// would lie past its row and its patch): about 10 instructions per channel on the M7, where
/// the per-tap copies of three bytes with their bounds checks took 35 inside the backbone's
/// loop.
#[inline(always)]
#[allow(unsafe_code)]
fn gather_interior(rows: [&[i8]; 3], c_in: usize, w_in: usize, at: usize, patch: &mut [i8]) {
    debug_assert!(c_in >= 1 && at + 3 <= w_in && patch.len() == 9 * c_in);
    debug_assert!(rows.iter().all(|r| r.len() >= c_in * w_in));
    let [r0, r1, r2] = rows.map(|r| r.as_ptr());
    let mut d = patch.as_mut_ptr();
    let mut o = at;
    // SAFETY: channel `ci <= c_in - 2` reads bytes `ci w_in + at..+4`, which end at most at
    // `(c_in - 2) w_in + at + 4 <= (c_in - 1) w_in + 1 <= c_in w_in` (`at + 3 <= w_in`),
    // inside each row, and writes `9 ci..9 ci + 10 <= 9 c_in - 8`, inside `patch`; the last
    // channel reads `(c_in - 1) w_in + at..+3 <= c_in w_in` and writes `9 c_in - 9..9 c_in`.
    // Byte 3 of a channel's first write is overwritten by its second, byte 9 of its third by
    // the next channel's first: raw-pointer writes keep their order.
    unsafe {
        let word = |r: *const i8, o: usize| core::ptr::read_unaligned(r.add(o).cast::<u32>());
        for _ in 1..c_in {
            core::ptr::write_unaligned(d.cast::<u32>(), word(r0, o));
            core::ptr::write_unaligned(d.add(3).cast::<u32>(), word(r1, o));
            core::ptr::write_unaligned(d.add(6).cast::<u32>(), word(r2, o));
            o += w_in;
            d = d.add(9);
        }
        core::ptr::copy_nonoverlapping(r0.add(o), d, 3);
        core::ptr::copy_nonoverlapping(r1.add(o), d.add(3), 3);
        core::ptr::copy_nonoverlapping(r2.add(o), d.add(6), 3);
    }
}
