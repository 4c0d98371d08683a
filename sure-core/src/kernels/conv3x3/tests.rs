use std::prelude::rust_2021::*;

use super::*;

/// Plain full-image convolution, the textbook formula.
fn conv_full(
    x: &[f32],
    c_in: usize,
    h: usize,
    w: usize,
    stride: usize,
    wt: &[f32],
    b: &[f32],
) -> Vec<f32> {
    let c_out = b.len();
    let (ho, wo) = ((h - 1) / stride + 1, (w - 1) / stride + 1);
    let mut out = vec![0.0; c_out * ho * wo];
    for co in 0..c_out {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut acc = b[co] as f64;
                for ci in 0..c_in {
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let iy = (oy * stride + ky) as isize - 1;
                            let ix = (ox * stride + kx) as isize - 1;
                            if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                continue;
                            }
                            acc += wt[((co * c_in + ci) * 3 + ky) * 3 + kx] as f64
                                * x[(ci * h + iy as usize) * w + ix as usize] as f64;
                        }
                    }
                }
                out[(co * ho + oy) * wo + ox] = (acc as f32).max(0.0);
            }
        }
    }
    out
}

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
}

#[test]
fn row_kernel_equals_full_conv() {
    let mut seed = 7;
    for &(c_in, c_out, h, w, stride) in &[
        (3, 4, 6, 8, 1),
        (3, 5, 6, 8, 2),
        (2, 2, 1, 1, 1),
        (1, 3, 5, 7, 2),
        (4, 2, 4, 2, 2),
    ] {
        let x: Vec<f32> = (0..c_in * h * w).map(|_| lcg(&mut seed)).collect();
        let wt: Vec<f32> = (0..c_out * c_in * 9).map(|_| lcg(&mut seed)).collect();
        let b: Vec<f32> = (0..c_out).map(|_| lcg(&mut seed)).collect();
        let want = conv_full(&x, c_in, h, w, stride, &wt, &b);
        let (ho, wo) = ((h - 1) / stride + 1, (w - 1) / stride + 1);
        // Rows in [c][w] layout.
        let rows: Vec<Vec<f32>> = (0..h)
            .map(|y| {
                (0..c_in)
                    .flat_map(|c| x[(c * h + y) * w..(c * h + y + 1) * w].to_vec())
                    .collect()
            })
            .collect();
        for oy in 0..ho {
            let pick = |r: isize| -> Option<&[f32]> {
                (r >= 0 && (r as usize) < h).then(|| rows[r as usize].as_slice())
            };
            let c = (oy * stride) as isize;
            let mut out = vec![0.0; c_out * wo];
            conv3x3_row_f32(
                [pick(c - 1), pick(c), pick(c + 1)],
                c_in,
                w,
                stride,
                &wt,
                &b,
                true,
                &mut out,
            );
            for co in 0..c_out {
                for ox in 0..wo {
                    let (g, e) = (out[co * wo + ox], want[(co * ho + oy) * wo + ox]);
                    assert!(
                        (g - e).abs() <= 1e-5,
                        "{c_in}->{c_out} {h}x{w}/{stride} at {co},{oy},{ox}: {g} vs {e}"
                    );
                }
            }
        }
    }
}

#[test]
fn u8_rows_are_scaled_by_255() {
    let px: Vec<u8> = (0..8).map(|v| (v * 37) as u8).collect();
    let wt = [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    let mut tmp = vec![0.0; 24];
    let mut out = vec![0.0; 8];
    conv3x3_row_u8_f32(
        [None, Some(&px), None],
        8,
        1,
        &wt,
        &[0.0],
        false,
        &mut tmp,
        &mut out,
    );
    for (o, &p) in out.iter().zip(&px) {
        assert_eq!(*o, p as f32 / 255.0);
    }
}
