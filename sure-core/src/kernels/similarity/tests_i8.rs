//! The int8 dual softmax against the f32 reference on the dequantized features.

extern crate std;
use std::vec;
use std::vec::Vec;

use super::{
    dual_softmax_mnn_f32, dual_softmax_mnn_i8, dual_softmax_mnn_i8_fast, sim_row_i8,
    sim_row_i8_fast, DualSoftmaxScratch,
};
use crate::quant::testing::{kernel_suite, KernelCase, Tolerance, XorShift};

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

/// One row of S from the fast twin (and the reference twin, which it must equal bit for bit).
#[derive(Debug)]
struct SimRowCase {
    a: Vec<i8>,
    b: Vec<i8>,
    m: usize,
    scale: f32,
}

impl SimRowCase {
    fn run(&self, fast: bool) -> Vec<f32> {
        let mut out = vec![f32::NAN; self.m];
        if fast {
            sim_row_i8_fast(&self.a, &self.b, self.scale, &mut out);
        } else {
            sim_row_i8(&self.a, &self.b, self.scale, &mut out);
        }
        out
    }

    fn exact(&self) -> Vec<f32> {
        let d = self.a.len();
        (0..self.m)
            .map(|j| {
                let mut dot = 0i64;
                for k in 0..d {
                    dot += self.a[k] as i64 * self.b[j * d + k] as i64;
                }
                dot as f32 * self.scale
            })
            .collect()
    }
}

impl KernelCase for SimRowCase {
    fn random(rng: &mut XorShift) -> Self {
        // d = 0, odd d (the portable tail) and multiples of 4 (the DSP path on the M7); m not
        // a multiple of 4 (the remainder rows).
        let d = [0, 1, 3, 4, 8, 17, 32, 64][rng.range_usize(0, 7)];
        let m = rng.range_usize(1, 23);
        let a = (0..d).map(|_| rng.range_i32(-128, 127) as i8).collect();
        let b = (0..m * d + rng.range_usize(0, 5))
            .map(|_| rng.range_i32(-128, 127) as i8)
            .collect();
        let scale = rng.range_f32(-0.01, 0.05);
        SimRowCase { a, b, m, scale }
    }

    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>) {
        let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits() as i64).collect::<Vec<_>>();
        let fast = bits(self.run(true));
        assert_eq!(
            fast,
            bits(self.run(false)),
            "fast vs reference twin: {self:?}"
        );
        (fast, bits(self.exact()))
    }

    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        let d = self.a.len();
        let got = self.run(true).iter().map(|&v| v as f64).collect();
        let want = (0..self.m)
            .map(|j| {
                (0..d)
                    .map(|k| self.a[k] as f64 * self.b[j * d + k] as f64)
                    .sum::<f64>()
                    * self.scale as f64
            })
            .collect();
        // SIM_ROW_F32_PRODUCT: one f32 rounding of the exact dot times the scale.
        (
            got,
            want,
            Tolerance::Close {
                abs: 0.0,
                rel: 1e-7,
            },
        )
    }
}

kernel_suite!(sim_row_i8_fast_suite, SimRowCase, 0x51_3F);

#[test]
fn dual_softmax_i8_fast_is_bit_identical_with_the_reference_twin() {
    let mut rng = XorShift::new(43);
    for _ in 0..100 {
        let (n, m, d) = (
            rng.range_usize(1, 30),
            rng.range_usize(1, 30),
            rng.range_usize(1, 40),
        );
        let a: Vec<i8> = (0..n * d).map(|_| rng.range_i32(-127, 127) as i8).collect();
        let b: Vec<i8> = (0..m * d).map(|_| rng.range_i32(-127, 127) as i8).collect();
        let scale = rng.range_f32(1e-5, 0.05);
        for want_rows in [false, true] {
            let (mut rows_ref, mut rows_fast) = (Vec::new(), Vec::new());
            let r = run(n, m, |s| {
                dual_softmax_mnn_i8(&a, &b, d, scale, s, want_rows, |_, sr, pr| {
                    rows_ref.push((sr.to_vec(), pr.to_vec()))
                })
            });
            let f = run(n, m, |s| {
                dual_softmax_mnn_i8_fast(&a, &b, d, scale, s, want_rows, |_, sr, pr| {
                    rows_fast.push((sr.to_vec(), pr.to_vec()))
                })
            });
            let bits = |v: &Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&r.0), bits(&f.0));
            assert_eq!(bits(&r.1), bits(&f.1));
            assert_eq!(bits(&r.2), bits(&f.2));
            assert_eq!(bits(&r.3), bits(&f.3));
            assert_eq!(rows_ref.len(), rows_fast.len());
            for (x, y) in rows_ref.iter().zip(&rows_fast) {
                assert_eq!(bits(&x.0), bits(&y.0));
                assert_eq!(bits(&x.1), bits(&y.1));
            }
        }
    }
}
