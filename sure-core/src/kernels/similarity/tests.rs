use std::prelude::rust_2021::*;

use super::*;
use crate::quant::testing::lcg;

/// The full N x M computation, in f64, as the Python reference writes it.
fn dense(a: &[f32], b: &[f32], d: usize, scale: f32) -> Vec<Vec<f64>> {
    let (n, m) = (a.len() / d, b.len() / d);
    let s: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..m)
                .map(|j| {
                    (0..d)
                        .map(|k| a[i * d + k] as f64 * b[j * d + k] as f64)
                        .sum::<f64>()
                        * scale as f64
                })
                .collect()
        })
        .collect();
    let mut p = vec![vec![0.0; m]; n];
    for i in 0..n {
        let rm = s[i].iter().cloned().fold(f64::MIN, f64::max);
        let rs: f64 = s[i].iter().map(|v| (v - rm).exp()).sum();
        for j in 0..m {
            let cm = (0..n).map(|k| s[k][j]).fold(f64::MIN, f64::max);
            let cs: f64 = (0..n).map(|k| (s[k][j] - cm).exp()).sum();
            p[i][j] = ((s[i][j] - rm).exp() / rs) * ((s[i][j] - cm).exp() / cs);
        }
    }
    p
}

/// The outputs of one dual softmax: row_best, row_arg, col_best, col_arg, and the row and
/// column log-sum-exps (`row_max`, `col_max` after an int8 call).
pub(super) type Out = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);

/// Calls `f` on fresh scratch for `n` rows and `m` columns, `p_row` of `p_len` entries.
pub(super) fn run<F: FnMut(&mut DualSoftmaxScratch<'_>)>(
    n: usize,
    m: usize,
    p_len: usize,
    mut f: F,
) -> Out {
    let mut r = vec![vec![0.0f32; n]; 4];
    let mut c = vec![vec![0.0f32; m]; 5];
    let mut p_row = vec![0.0f32; p_len];
    let [r0, r1, r2, r3] = r.as_mut_slice() else {
        unreachable!()
    };
    let [c0, c1, c2, c3, c4] = c.as_mut_slice() else {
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
        p_row: &mut p_row,
    };
    f(&mut s);
    (
        s.row_best.to_vec(),
        s.row_arg.to_vec(),
        s.col_best.to_vec(),
        s.col_arg.to_vec(),
        s.row_max.to_vec(),
        s.col_max.to_vec(),
    )
}

#[test]
fn streaming_equals_dense_matrix() {
    let mut seed = 3;
    for &(n, m, d, scale) in &[
        (9usize, 7usize, 4usize, 3.0f32),
        (20, 25, 8, 10.0),
        (1, 5, 3, 1.0),
        (6, 1, 2, 0.5),
    ] {
        let a: Vec<f32> = (0..n * d).map(|_| lcg(&mut seed)).collect();
        let b: Vec<f32> = (0..m * d).map(|_| lcg(&mut seed)).collect();
        let want = dense(&a, &b, d, scale);
        let mut max_err = 0.0f64;
        let (row_best, row_arg, col_best, col_arg, _, _) = run(n, m, m, |s| {
            dual_softmax_mnn_f32(&a, &b, d, scale, s, |i, _srow, prow| {
                for j in 0..m {
                    max_err = max_err.max((prow[j] as f64 - want[i][j]).abs());
                }
            })
        });
        assert!(max_err < 1e-6, "{n}x{m}: {max_err}");
        // The first maximum of each row and column of P, and where it is.
        let best = |v: &mut dyn Iterator<Item = f64>| {
            v.enumerate()
                .fold((0, f64::MIN), |b, (k, x)| if x > b.1 { (k, x) } else { b })
        };
        for i in 0..n {
            let (bj, bv) = best(&mut (0..m).map(|j| want[i][j]));
            assert!((row_best[i] as f64 - bv).abs() < 1e-6);
            assert_eq!(row_arg[i] as usize, bj);
        }
        for j in 0..m {
            let (bi, bv) = best(&mut (0..n).map(|i| want[i][j]));
            assert!((col_best[j] as f64 - bv).abs() < 1e-6);
            assert_eq!(col_arg[j] as usize, bi);
        }
    }
}

#[test]
fn log_domain_pass_equals_full_pass() {
    let mut seed = 11;
    for &(n, m, d, scale) in &[
        (40usize, 33usize, 8usize, 12.0f32),
        (7, 9, 4, 2.0),
        (1, 1, 2, 1.0),
    ] {
        let a: Vec<f32> = (0..n * d).map(|_| lcg(&mut seed)).collect();
        let b: Vec<f32> = (0..m * d).map(|_| lcg(&mut seed)).collect();
        let pass = |want_rows: bool| {
            run(n, m, m, |s| {
                dual_softmax_mnn_traced_f32(&a, &b, d, scale, s, want_rows, |_, _, _| {})
            })
        };
        let (full, fast) = (pass(true), pass(false));
        assert_eq!(full.1, fast.1, "row argmax");
        assert_eq!(full.3, fast.3, "column argmax");
        assert_eq!(
            full.0, fast.0,
            "row maxima (same formula at the same cells)"
        );
        assert_eq!(full.2, fast.2, "column maxima");
    }
}
