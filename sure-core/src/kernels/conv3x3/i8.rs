//! int8 twin of `reference.rs`: the reference's argument order plus the requantization and
//! zero points; integer arithmetic only.

use crate::quant::Requant;

/// One int8 block's parameters for an output row, the arguments that every int8 twin shares:
/// `rq(bias + conv3x3(x - x_zp, pad 1, stride)) + y_zp`, saturated to `lo..=127` with
/// `lo = y_zp` when `relu` (the real zero) and -127 otherwise.
///
/// - `c_in`, `w_in`: the input rows' `[c_in][w_in]` shape; `stride` 1 or 2.
/// - `weight`: `[c_out][c_in][3][3]` int8, `bias`: `[c_out]` int32 at the accumulator scale,
///   `rq`: `[c_out]` requantization to the output scale.
/// - `zp = [x_zp, y_zp]`: the zero points of input and output (0 for symmetric tensors, -128
///   for the asymmetric ReLU outputs of the backbone; 0 for `u8` pixels).
#[derive(Clone, Copy, Debug)]
pub struct ConvRowI8<'a> {
    pub c_in: usize,
    pub w_in: usize,
    pub stride: usize,
    pub weight: &'a [i8],
    pub bias: &'a [i32],
    pub rq: &'a [Requant],
    pub zp: [i32; 2],
    pub relu: bool,
}

impl ConvRowI8<'_> {
    /// Output columns of a row: `(w_in - 1) / stride + 1`.
    pub const fn w_out(&self) -> usize {
        (self.w_in - 1) / self.stride + 1
    }
}

/// One output row of the block (`out`: `[c_out][w_out]`). Input values are `T` (int8
/// activations, or `u8` pixels: one channel, zero point 0); `rows` are the input rows
/// `y*stride - 1`, `y*stride`, `y*stride + 1`, each `[c_in][w_in]`, `None` a zero-padding row.
/// Padding is the real zero (the tap is skipped).
pub fn conv3x3_row_i8<T: Copy + Into<i32>>(
    rows: [Option<&[T]>; 3],
    l: &ConvRowI8<'_>,
    out: &mut [i8],
) {
    let (c_in, w_in, stride, weight) = (l.c_in, l.w_in, l.stride, l.weight);
    let w_out = l.w_out();
    let [x_zp, y_zp] = l.zp;
    let lo = if l.relu { y_zp } else { -127 };
    for (co, (&b, &r)) in l.bias.iter().zip(l.rq).enumerate() {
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
