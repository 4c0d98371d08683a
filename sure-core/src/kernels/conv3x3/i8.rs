//! int8 twin of `reference.rs`: the reference's argument order plus the requantization and
//! zero points; integer arithmetic only.

use crate::quant::Requant;

/// One output row of `rq(bias + conv3x3(x - x_zp, pad 1, stride)) + y_zp`, saturated to
/// `lo..=127` with `lo = y_zp` when `relu` (the real zero) and -127 otherwise. Input values
/// are `T` (int8 activations, or `u8` pixels with zero point 0); `zp = [x_zp, y_zp]` are the
/// zero points of input and output (0 for symmetric tensors, -128 for the asymmetric ReLU
/// outputs of the backbone). Padding is the real zero (the tap is skipped).
///
/// - `rows`: input rows `y*stride - 1`, `y*stride`, `y*stride + 1`, each `[c_in][w_in]`;
///   `None` is a zero-padding row.
/// - `weight`: `[c_out][c_in][3][3]` int8, `bias`: `[c_out]` int32 at the accumulator scale,
///   `rq`: `[c_out]` requantization to the output scale.
/// - `out`: `[c_out][w_out]`, `w_out = (w_in - 1) / stride + 1`.
#[allow(clippy::too_many_arguments)]
fn conv3x3_row<T: Copy + Into<i32>>(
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
    for (co, (&b, &r)) in bias.iter().zip(rq).enumerate() {
        let o = &mut out[co * w_out..(co + 1) * w_out];
        for (ox, ov) in o.iter_mut().enumerate() {
            let c = ox * stride;
            // Taps kx = 0, 1, 2 read columns c - 1, c, c + 1; the ones outside are padding.
            let kx_lo = if c == 0 { 1 } else { 0 };
            let kx_hi = if c + 1 >= w_in { 2 } else { 3 };
            let mut acc = b;
            for ci in 0..c_in {
                for (ky, row) in rows.iter().enumerate() {
                    let Some(row) = row else { continue };
                    let x = &row[ci * w_in..(ci + 1) * w_in];
                    let k = &weight[((co * c_in + ci) * 3 + ky) * 3..][..3];
                    for kx in kx_lo..kx_hi {
                        acc += k[kx] as i32 * (x[c + kx - 1].into() - x_zp);
                    }
                }
            }
            *ov = (r.apply(acc) + y_zp).clamp(lo, 127) as i8;
        }
    }
}

/// int8 rows: see [`conv3x3_row`].
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_i8(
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
    conv3x3_row(rows, c_in, w_in, stride, weight, bias, rq, zp, relu, out);
}

/// The first block on an 8-bit gray frame: `u8` pixels are the int values of `pixel / 255`
/// (scale [`crate::quant::PIXEL_SCALE`], zero point 0), one input channel; `y_zp` is the
/// output's zero point.
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_u8_i8(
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
    conv3x3_row(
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
