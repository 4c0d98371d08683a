//! f16-weight twin of `reference.rs`: weights stored as IEEE half (`half::f16`), converted
//! exactly to f32 on the fly; activations and accumulation in f32.

use half::f16;

/// One output row of `relu?(conv3x3(x, pad 1, stride) + bias)` with f16 weights; the layout
/// of [`super::conv3x3_row_f32`].
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_f16(
    rows: [Option<&[f32]>; 3],
    c_in: usize,
    w_in: usize,
    stride: usize,
    weight: &[f16],
    bias: &[f16],
    relu: bool,
    out: &mut [f32],
) {
    let w_out = (w_in - 1) / stride + 1;
    for (co, b) in bias.iter().enumerate() {
        let o = &mut out[co * w_out..(co + 1) * w_out];
        o.fill(b.to_f32());
        for ci in 0..c_in {
            for (ky, row) in rows.iter().enumerate() {
                let Some(row) = row else { continue };
                let x = &row[ci * w_in..(ci + 1) * w_in];
                let kk = &weight[((co * c_in + ci) * 3 + ky) * 3..][..3];
                let k = [kk[0].to_f32(), kk[1].to_f32(), kk[2].to_f32()];
                for (ox, ov) in o.iter_mut().enumerate() {
                    let c = ox * stride;
                    let mut acc = k[1] * x[c];
                    if c > 0 {
                        acc += k[0] * x[c - 1];
                    }
                    if c + 1 < w_in {
                        acc += k[2] * x[c + 1];
                    }
                    *ov += acc;
                }
            }
        }
        if relu {
            for v in o.iter_mut() {
                *v = v.max(0.0);
            }
        }
    }
}

/// The first block on an 8-bit gray frame (`pixel / 255` into `tmp` `[3][w_in]`).
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_row_u8_f16(
    rows: [Option<&[u8]>; 3],
    w_in: usize,
    stride: usize,
    weight: &[f16],
    bias: &[f16],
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
    conv3x3_row_f16(conv, 1, w_in, stride, weight, bias, relu, out);
}
