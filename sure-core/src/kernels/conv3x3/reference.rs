use crate::kernels::Weight;

/// One output row of `relu?(conv3x3(x, pad 1, stride) + bias)` (weights f32 or f16).
///
/// - `rows`: input rows `y*stride - 1`, `y*stride`, `y*stride + 1`, each `[c_in][w_in]`;
///   `None` is a zero-padding row.
/// - `weight`: `[c_out][c_in][3][3]`, `bias`: `[c_out]`.
/// - `out`: `[c_out][w_out]`, `w_out = (w_in - 1) / stride + 1`.
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_f32<W: Weight>(
    rows: [Option<&[f32]>; 3],
    c_in: usize,
    w_in: usize,
    stride: usize,
    weight: &[W],
    bias: &[W],
    relu: bool,
    out: &mut [f32],
) {
    let w_out = (w_in - 1) / stride + 1;
    let c_out = bias.len();
    for co in 0..c_out {
        let o = &mut out[co * w_out..(co + 1) * w_out];
        o.fill(bias[co].f32());
        for ci in 0..c_in {
            for (ky, row) in rows.iter().enumerate() {
                let Some(row) = row else { continue };
                let x = &row[ci * w_in..(ci + 1) * w_in];
                let k = &weight[((co * c_in + ci) * 3 + ky) * 3..][..3];
                tap_row(x, [k[0].f32(), k[1].f32(), k[2].f32()], stride, o);
            }
        }
        if relu {
            for v in o.iter_mut() {
                *v = v.max(0.0);
            }
        }
    }
}

/// `o[x] += k0 x[s x - 1] + k1 x[s x] + k2 x[s x + 1]` with zeros outside `x`.
#[inline]
fn tap_row(x: &[f32], k: [f32; 3], stride: usize, o: &mut [f32]) {
    let [k0, k1, k2] = k;
    let w_in = x.len();
    let w_out = o.len();
    // Left border (x = 0): the tap at -1 is padding.
    let mut acc = k1 * x[0];
    if w_in > 1 {
        acc += k2 * x[1];
    }
    o[0] += acc;
    // Interior: every tap inside the row.
    let mut last = w_out;
    while last > 1 && (last - 1) * stride + 1 >= w_in {
        last -= 1;
    }
    for (ox, ov) in o.iter_mut().enumerate().take(last).skip(1) {
        let c = ox * stride;
        *ov += k0 * x[c - 1] + k1 * x[c] + k2 * x[c + 1];
    }
    // Right border: the tap at w_in is padding.
    for (ox, ov) in o.iter_mut().enumerate().skip(last.max(1)) {
        let c = ox * stride;
        let mut acc = k0 * x[c - 1] + k1 * x[c];
        if c + 1 < w_in {
            acc += k2 * x[c + 1];
        }
        *ov += acc;
    }
}

/// The first backbone block on an 8-bit gray frame: input rows are `u8` pixels, converted to
/// `pixel / 255` (as `SureModel.preprocess`) into `tmp` (`[3][w_in]`) and convolved.
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_u8_f32<W: Weight>(
    rows: [Option<&[u8]>; 3],
    w_in: usize,
    stride: usize,
    weight: &[W],
    bias: &[W],
    relu: bool,
    tmp: &mut [f32],
    out: &mut [f32],
) {
    let (t0, rest) = tmp.split_at_mut(w_in);
    let (t1, t2) = rest.split_at_mut(w_in);
    let mut conv: [Option<&[f32]>; 3] = [None; 3];
    for ((src, dst), slot) in rows.iter().zip([t0, t1, t2]).zip(conv.iter_mut()) {
        if let Some(src) = src {
            for (d, &p) in dst.iter_mut().zip(src.iter()) {
                *d = p as f32 / 255.0;
            }
            *slot = Some(&*dst);
        }
    }
    conv3x3_row_f32(conv, 1, w_in, stride, weight, bias, relu, out);
}
