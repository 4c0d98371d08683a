//! Fast portable twin of `i8.rs` (bit-exact with it; the property suite compares both with
//! the same integer reference).
//!
//! What changes against the reference:
//! - the zero point leaves the inner loop: on interior columns every tap of a present row is
//!   read, so `sum k (x - x_zp) = sum k x - x_zp sum k`, with `sum k` per output channel over
//!   the present rows computed once per call;
//! - four outputs per pass: per (input channel, kernel row) the three weights are loaded once
//!   and a window of 6 (stride 1) or 9 (stride 2) inputs feeds 12 multiply-accumulates;
//! - exact-size array windows, so the inner loop has one bounds check per window;
//! - the two border columns (and short rows) go through the reference's per-tap loop.

use crate::quant::{sat_i8_from, Requant};

/// The reference's per-tap formula for one output column `c` (any column, border included).
#[inline]
fn one_output<T: Copy + Into<i32>>(
    present: &[(&[T], usize)],
    c_in: usize,
    w_in: usize,
    c: usize,
    k: &[i8],
    x_zp: i32,
) -> i32 {
    let kx_lo = if c == 0 { 1 } else { 0 };
    let kx_hi = if c + 1 >= w_in { 2 } else { 3 };
    let mut acc = 0;
    for ci in 0..c_in {
        for &(row, ky) in present {
            let x = &row[ci * w_in..(ci + 1) * w_in];
            let kk = &k[(ci * 3 + ky) * 3..][..3];
            for kx in kx_lo..kx_hi {
                acc += kk[kx] as i32 * (x[c + kx - 1].into() - x_zp);
            }
        }
    }
    acc
}

/// `sum k x` for four interior outputs starting at column `c0` (all taps inside the row).
#[inline(always)]
fn four_outputs<T: Copy + Into<i32>, const S: usize>(
    present: &[(&[T], usize)],
    c_in: usize,
    w_in: usize,
    c0: usize,
    k: &[i8],
) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    for (ci, kc) in k.chunks_exact(9).enumerate().take(c_in) {
        for &(row, ky) in present {
            let kk: &[i8; 3] = kc[ky * 3..ky * 3 + 3].try_into().unwrap();
            let (k0, k1, k2) = (kk[0] as i32, kk[1] as i32, kk[2] as i32);
            let base = ci * w_in + c0 - 1;
            if S == 1 {
                let x: &[T; 6] = row[base..base + 6].try_into().unwrap();
                let x = x.map(Into::into);
                a0 += k0 * x[0] + k1 * x[1] + k2 * x[2];
                a1 += k0 * x[1] + k1 * x[2] + k2 * x[3];
                a2 += k0 * x[2] + k1 * x[3] + k2 * x[4];
                a3 += k0 * x[3] + k1 * x[4] + k2 * x[5];
            } else {
                let x: &[T; 9] = row[base..base + 9].try_into().unwrap();
                let x = x.map(Into::into);
                a0 += k0 * x[0] + k1 * x[1] + k2 * x[2];
                a1 += k0 * x[2] + k1 * x[3] + k2 * x[4];
                a2 += k0 * x[4] + k1 * x[5] + k2 * x[6];
                a3 += k0 * x[6] + k1 * x[7] + k2 * x[8];
            }
        }
    }
    [a0, a1, a2, a3]
}

/// `sum k x` for one interior output at column `c`.
#[inline(always)]
fn interior_output<T: Copy + Into<i32>>(
    present: &[(&[T], usize)],
    c_in: usize,
    w_in: usize,
    c: usize,
    k: &[i8],
) -> i32 {
    let mut acc = 0i32;
    for (ci, kc) in k.chunks_exact(9).enumerate().take(c_in) {
        for &(row, ky) in present {
            let kk: &[i8; 3] = kc[ky * 3..ky * 3 + 3].try_into().unwrap();
            let base = ci * w_in + c - 1;
            let x: &[T; 3] = row[base..base + 3].try_into().unwrap();
            acc += kk[0] as i32 * x[0].into()
                + kk[1] as i32 * x[1].into()
                + kk[2] as i32 * x[2].into();
        }
    }
    acc
}

#[allow(clippy::too_many_arguments)]
fn conv3x3_row_fast<T: Copy + Into<i32>>(
    rows: [Option<&[T]>; 3],
    c_in: usize,
    w_in: usize,
    stride: usize,
    weight: &[i8],
    bias: &[i32],
    rq: &[Requant],
    zp: [i32; 2],
    relu: bool,
    out: &mut [i8],
) {
    let w_out = (w_in - 1) / stride + 1;
    let [x_zp, y_zp] = zp;
    let lo = if relu { y_zp } else { -127 };
    // The present rows with their kernel row, each cut to exactly `[c_in][w_in]`.
    let mut present: [(&[T], usize); 3] = [(&[], 0); 3];
    let mut np = 0;
    for (ky, row) in rows.iter().enumerate() {
        if let Some(row) = row {
            present[np] = (&row[..c_in * w_in], ky);
            np += 1;
        }
    }
    let present = &present[..np];
    // Interior outputs: columns c = ox stride with c >= 1 and c + 1 < w_in.
    let ox_hi = if w_in >= 2 {
        (w_in - 2) / stride + 1
    } else {
        0
    };
    let ox_lo = 1.min(ox_hi);
    let rq_out = |acc: i32, r: Requant| sat_i8_from(r.apply(acc) + y_zp, lo);
    let per_co = c_in * 9;
    for (co, (&b, &r)) in bias.iter().zip(rq).enumerate() {
        let k = &weight[co * per_co..(co + 1) * per_co];
        let o = &mut out[co * w_out..(co + 1) * w_out];
        // x_zp times the sum of the weights of the present rows (all three taps each).
        let mut ksum = 0i32;
        for kc in k.chunks_exact(9) {
            for &(_, ky) in present {
                ksum += kc[ky * 3] as i32 + kc[ky * 3 + 1] as i32 + kc[ky * 3 + 2] as i32;
            }
        }
        let bias_int = b - x_zp * ksum;
        for ox in (0..ox_lo).chain(ox_hi..w_out) {
            let acc = b + one_output(present, c_in, w_in, ox * stride, k, x_zp);
            o[ox] = rq_out(acc, r);
        }
        let mut ox = ox_lo;
        while stride <= 2 && ox + 4 <= ox_hi {
            let acc = if stride == 1 {
                four_outputs::<T, 1>(present, c_in, w_in, ox, k)
            } else {
                four_outputs::<T, 2>(present, c_in, w_in, ox * stride, k)
            };
            for (j, &a) in acc.iter().enumerate() {
                o[ox + j] = rq_out(bias_int + a, r);
            }
            ox += 4;
        }
        while ox < ox_hi {
            let acc = bias_int + interior_output(present, c_in, w_in, ox * stride, k);
            o[ox] = rq_out(acc, r);
            ox += 1;
        }
    }
}

/// Fast twin of [`super::conv3x3_row_i8`] (same arguments, bit-identical output).
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_i8_fast(
    rows: [Option<&[i8]>; 3],
    c_in: usize,
    w_in: usize,
    stride: usize,
    weight: &[i8],
    bias: &[i32],
    rq: &[Requant],
    zp: [i32; 2],
    relu: bool,
    out: &mut [i8],
) {
    conv3x3_row_fast(rows, c_in, w_in, stride, weight, bias, rq, zp, relu, out);
}

/// Fast twin of [`super::conv3x3_row_u8_i8`] (same arguments, bit-identical output).
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_u8_i8_fast(
    rows: [Option<&[u8]>; 3],
    w_in: usize,
    stride: usize,
    weight: &[i8],
    bias: &[i32],
    rq: &[Requant],
    y_zp: i32,
    relu: bool,
    out: &mut [i8],
) {
    conv3x3_row_fast(
        rows,
        1,
        w_in,
        stride,
        weight,
        bias,
        rq,
        [0, y_zp],
        relu,
        out,
    );
}
