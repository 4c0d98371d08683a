//! The int8 dual softmax against the f32 reference on the dequantized features.

extern crate std;
use std::vec;
use std::vec::Vec;

use super::{dual_softmax_mnn_f32, dual_softmax_mnn_i8, DualSoftmaxScratch};
use crate::quant::testing::XorShift;

fn run<F: FnMut(&mut DualSoftmaxScratch<'_>)>(
    n: usize,
    m: usize,
    mut f: F,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut r = vec![vec![0.0f32; n]; 4];
    let mut c = vec![vec![0.0f32; m]; 6];
    let [r0, r1, r2, r3] = r.as_mut_slice() else {
        unreachable!()
    };
    let [c0, c1, c2, c3, c4, c5] = c.as_mut_slice() else {
        unreachable!()
    };
    let mut s = DualSoftmaxScratch {
        row_max: r0,
        row_sum: r1,
        row_best: r2,
        row_arg: r3,
        col_max: c0,
        col_sum: c1,
        col_best: c2,
        col_arg: c3,
        s_row: c4,
        p_row: c5,
    };
    f(&mut s);
    (
        s.row_best.to_vec(),
        s.row_arg.to_vec(),
        s.col_best.to_vec(),
        s.col_arg.to_vec(),
    )
}

#[test]
fn dual_softmax_i8_equals_f32_on_dequantized_features() {
    let mut rng = XorShift::new(41);
    for _ in 0..100 {
        let (n, m, d) = (
            rng.range_usize(1, 30),
            rng.range_usize(1, 30),
            rng.range_usize(1, 16),
        );
        let a: Vec<i8> = (0..n * d).map(|_| rng.range_i32(-127, 127) as i8).collect();
        let b: Vec<i8> = (0..m * d).map(|_| rng.range_i32(-127, 127) as i8).collect();
        let s_x = rng.range_f32(0.001, 0.05);
        let scale = s_x * s_x * rng.range_f32(1.0, 30.0);
        let mut rows = Vec::new();
        let q = run(n, m, |s| {
            dual_softmax_mnn_i8(&a, &b, d, scale, s, true, |i, srow, _| {
                // Bit-exact: each S[i, j] is the exact integer dot times the scale.
                for (j, &v) in srow.iter().enumerate() {
                    let dot: i32 = (0..d)
                        .map(|k| a[i * d + k] as i32 * b[j * d + k] as i32)
                        .sum();
                    assert_eq!(v, dot as f32 * scale);
                }
                rows.push(i);
            })
        });
        assert_eq!(rows, (0..n).collect::<Vec<_>>());
        // The f32 reference on features that carry the integers (scale applied in S only).
        let af: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        let bf: Vec<f32> = b.iter().map(|&v| v as f32).collect();
        let f = run(n, m, |s| {
            dual_softmax_mnn_f32(&af, &bf, d, scale, s, |_, _, _| {})
        });
        for i in 0..n {
            // DUAL_SOFTMAX_I8_VS_F32: the same S up to f32 summation order in the reference.
            assert!((q.0[i] - f.0[i]).abs() <= 1e-5, "{} vs {}", q.0[i], f.0[i]);
        }
        for j in 0..m {
            assert!((q.2[j] - f.2[j]).abs() <= 1e-5);
        }
    }
}
