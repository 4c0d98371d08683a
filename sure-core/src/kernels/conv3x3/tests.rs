use std::prelude::rust_2021::*;

use super::tests_i8::{conv_sums, f64s};
use super::*;
use crate::quant::testing::lcg;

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
        // The textbook sums in f64, rounded to f32, then ReLU.
        let want: Vec<f32> = conv_sums(&f64s(&x), (c_in, h, w, stride), &f64s(&wt), &f64s(&b))
            .into_iter()
            .map(|acc| (acc as f32).max(0.0))
            .collect();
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
