//! The int8 dual softmax against the f32 reference on the dequantized features.

extern crate std;
use std::vec;
use std::vec::Vec;

use super::tests::{run, Out};
use super::{
    dual_softmax_mnn_f32, dual_softmax_mnn_i8, dual_softmax_mnn_i8_fast, sim_row_i8,
    sim_row_i8_fast,
};
use crate::quant::testing::{kernel_suite, KernelCase, Tolerance, XorShift};

#[test]
fn dual_softmax_i8_equals_f32_on_dequantized_features() {
    let mut rng = XorShift::new(41);
    for _ in 0..100 {
        let [n, m, d] = rng.usizes([(1, 30), (1, 30), (1, 16)]);
        let a: Vec<i8> = rng.i8s(n * d, -127, 127);
        let b: Vec<i8> = rng.i8s(m * d, -127, 127);
        let s_x = rng.range_f32(0.001, 0.05);
        let scale = s_x * s_x * rng.range_f32(1.0, 30.0);
        let mut rows = Vec::new();
        let q = run(n, m, m, |s| {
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
        let f = run(n, m, m, |s| {
            dual_softmax_mnn_f32(&af, &bf, d, scale, s, |_, _, _| {})
        });
        // DUAL_SOFTMAX_I8_VS_F32: the same S; P differs by the f32 rounding of S and the
        // log-sum-exps (a few ulp of the largest |S|: `P = e^(2 S - lse_r - lse_c)`), exp_f32's
        // 4e-7, and the summation (column sums against G here, per column there).
        let smax = (0..n * m)
            .map(|k| {
                let (i, j) = (k / m, k % m);
                let dot: i32 = (0..d)
                    .map(|t| a[i * d + t] as i32 * b[j * d + t] as i32)
                    .sum();
                (dot as f32 * scale).abs()
            })
            .fold(0.0f32, f32::max);
        let tol = 1e-5 + 5e-7 * smax;
        for i in 0..n {
            assert!(
                (q.0[i] - f.0[i]).abs() <= tol,
                "{} vs {} (tol {tol})",
                q.0[i],
                f.0[i]
            );
        }
        for j in 0..m {
            assert!((q.2[j] - f.2[j]).abs() <= tol);
        }
    }
}

/// One row of S from the fast twin (and the reference twin, which it must equal bit for bit):
/// the dots and the row's largest, which the kernel returns (the last entry of the outputs).
#[derive(Debug)]
struct SimRowCase {
    a: Vec<i8>,
    b: Vec<i8>,
    m: usize,
}

impl SimRowCase {
    fn run(&self, fast: bool) -> Vec<i64> {
        let mut out = vec![i32::MAX; self.m];
        let top = if fast {
            sim_row_i8_fast(&self.a, &self.b, &mut out)
        } else {
            sim_row_i8(&self.a, &self.b, &mut out)
        };
        out.iter().chain([&top]).map(|&v| v as i64).collect()
    }

    fn exact(&self) -> Vec<i64> {
        let d = self.a.len();
        let dots: Vec<i64> = (0..self.m)
            .map(|j| {
                (0..d)
                    .map(|k| self.a[k] as i64 * self.b[j * d + k] as i64)
                    .sum()
            })
            .collect();
        let top = dots.iter().copied().max().unwrap_or(i32::MIN as i64);
        dots.into_iter().chain([top]).collect()
    }
}

impl KernelCase for SimRowCase {
    fn random(rng: &mut XorShift) -> Self {
        // d = 0, odd d (the portable tail) and multiples of 4 (the DSP path on the M7); m not
        // a multiple of 4 (the remainder rows), and empty rows.
        let d = [0, 1, 3, 4, 8, 17, 32, 64][rng.range_usize(0, 7)];
        let m = rng.range_usize(0, 23);
        let a = rng.i8s(d, -128, 127);
        let len = m * d + rng.range_usize(0, 5);
        let b = rng.i8s(len, -128, 127);
        SimRowCase { a, b, m }
    }

    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>) {
        let fast = self.run(true);
        assert_eq!(fast, self.run(false), "fast vs reference twin: {self:?}");
        (fast, self.exact())
    }

    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        // The dots are exact integers: the float reference is the same numbers.
        let got = self.run(true).iter().map(|&v| v as f64).collect();
        let want = self.exact().iter().map(|&v| v as f64).collect();
        (got, want, Tolerance::Close { abs: 0.0, rel: 0.0 })
    }
}

kernel_suite!(sim_row_i8_fast_suite, SimRowCase, 0x51_3F);

/// Two rows of S at once (the fast twin reads each row of B once for both; on the M7 the
/// `asm!` pairs of rows of B and an odd last row) equal two rows of the plain kernel.
#[test]
fn two_rows_of_s_equal_two_plain_rows() {
    use super::{sim_rows2_i8, sim_rows2_i8_fast};
    let mut rng = XorShift::new(0x2B0B);
    for case in 0..500 {
        let d = [0, 1, 4, 17, 32, 32, 64][case % 7];
        let m = rng.range_usize(0, 23);
        let row = |rng: &mut XorShift| -> Vec<i8> { rng.i8s(d, -128, 127) };
        let (a0, a1) = (row(&mut rng), row(&mut rng));
        let a: Vec<i8> = a0.iter().chain(&a1).copied().collect();
        let len = m * d + rng.range_usize(0, 5);
        let b: Vec<i8> = rng.i8s(len, -128, 127);
        let (mut w0, mut w1) = (vec![i32::MAX; m], vec![i32::MAX; m]);
        let want = (sim_row_i8(&a0, &b, &mut w0), sim_row_i8(&a1, &b, &mut w1));
        for f in [sim_rows2_i8, sim_rows2_i8_fast] {
            let (mut g0, mut g1) = (vec![i32::MIN; m], vec![i32::MIN; m]);
            let got = f(&a, &b, &mut g0, &mut g1);
            assert_eq!((got, &g0, &g1), (want, &w0, &w1), "case {case} d {d} m {m}");
        }
    }
}

/// Runs the reference twin (`fast == None`) or the fast one with `tau_c` and a candidate list
/// of `cap` entries (`p_row`'s length; `M` and more make one round).
fn run_twin(a: &[i8], b: &[i8], d: usize, scale: f32, fast: Option<(f32, usize)>) -> Out {
    let (n, m) = (a.len() / d, b.len() / d);
    run(n, m, fast.map_or(m, |f| f.1), |s| match fast {
        None => dual_softmax_mnn_i8(a, b, d, scale, s, false, |_, _, _| {}),
        Some((tau_c, _)) => dual_softmax_mnn_i8_fast(a, b, d, scale, tau_c, s),
    })
}

/// Mutual nearest neighbours with `P > tau_c`, as `quantized::coarse_matching` selects them.
fn selection(o: &Out, tau_c: f32) -> Vec<(usize, usize, u32)> {
    (0..o.0.len())
        .filter_map(|i| {
            let (p, j) = (o.0[i], o.1[i] as usize);
            (j < o.3.len() && o.3[j] as usize == i && p > tau_c).then_some((i, j, p.to_bits()))
        })
        .collect()
}

/// Random features with a few planted near-duplicates, so that rows have peaked, tied and
/// flat softmaxes.
fn planted(rng: &mut XorShift, n: usize, m: usize, d: usize) -> (Vec<i8>, Vec<i8>) {
    let a: Vec<i8> = rng.i8s(n * d, -127, 127);
    let mut b: Vec<i8> = rng.i8s(m * d, -127, 127);
    for _ in 0..n.min(m) / 2 + 1 {
        let (i, j) = (rng.range_usize(0, n - 1), rng.range_usize(0, m - 1));
        for k in 0..d {
            let v = a[i * d + k] as i32 + rng.range_i32(-6, 6);
            b[j * d + k] = v.clamp(-127, 127) as i8;
        }
    }
    (a, b)
}

#[test]
fn dual_softmax_i8_fast_selects_what_the_reference_twin_selects() {
    let mut rng = XorShift::new(43);
    let mut selected = 0;
    let mut rounds = 0;
    for case in 0..300 {
        let [n, m, d] = rng.usizes([(1, 40), (1, 40), (1, 30)]);
        let (a, b) = planted(&mut rng, n, m, d);
        // From flat softmaxes (many candidates per row) to peaked ones.
        let scale = [1e-5, 1e-4, 5e-4, 2e-3, 0.05][case % 5] * rng.range_f32(0.5, 2.0);
        let tau_c = [0.0, 0.01, 0.1, 0.2, 0.5, 0.9][rng.range_usize(0, 5)];
        // A short candidate list forces further rounds over the rows.
        let cap = if case % 3 == 0 {
            rng.range_usize(1, m)
        } else {
            m
        };
        let r = run_twin(&a, &b, d, scale, None);
        let f = run_twin(&a, &b, d, scale, Some((tau_c, cap)));
        let bits = |v: &Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // Pass 1 is shared: the log-sum-exps are the same bits.
        assert_eq!(bits(&r.4), bits(&f.4), "case {case}");
        assert_eq!(bits(&r.5), bits(&f.5), "case {case}");
        // Above tau_c the maxima and their arguments are the same bits.
        let sides = [
            ("row", n, [&r.0, &r.1, &f.0, &f.1]),
            ("col", m, [&r.2, &r.3, &f.2, &f.3]),
        ];
        for (side, len, [rb, ra, fb, fa]) in sides {
            for i in 0..len {
                if rb[i] > tau_c {
                    let (want, got) = ((rb[i].to_bits(), ra[i]), (fb[i].to_bits(), fa[i]));
                    assert_eq!(got, want, "case {case} {side} {i}");
                } else {
                    assert!(fb[i] <= rb[i], "case {case} {side} {i}");
                }
            }
        }
        let sel = selection(&r, tau_c);
        assert_eq!(sel, selection(&f, tau_c), "case {case}");
        selected += sel.len();
        rounds += usize::from(cap < m);
    }
    // The cases exercise what they claim to.
    assert!(
        selected > 300 && rounds > 50,
        "{selected} selected, {rounds} short lists"
    );
}

/// Against f64 on the dequantized features: the log-sum-exps, P at the selected matches, and
/// the selection away from ties; with scales up to 1, so that S spans thousands of nats and
/// most columns underflow against the largest row maximum (the exact recomputation).
#[test]
#[allow(clippy::needless_range_loop)] // i and j index several matrices at once
fn dual_softmax_i8_fast_equals_f64_at_every_spread() {
    let mut rng = XorShift::new(47);
    for case in 0..200 {
        let [n, m, d] = rng.usizes([(1, 30), (1, 30), (1, 24)]);
        let (a, b) = planted(&mut rng, n, m, d);
        let scale = [1e-4, 1e-3, 1e-2, 0.1, 1.0][case % 5];
        let tau_c = 0.2;
        let f = run_twin(&a, &b, d, scale, Some((tau_c, m)));
        let sim = |i: usize, j: usize| {
            (0..d)
                .map(|k| a[i * d + k] as f64 * b[j * d + k] as f64)
                .sum::<f64>()
                * scale as f64
        };
        let lse = |v: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = v.collect();
            let mx = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            mx + v.iter().map(|x| (x - mx).exp()).sum::<f64>().ln()
        };
        let lr: Vec<f64> = (0..n)
            .map(|i| lse(&mut (0..m).map(|j| sim(i, j))))
            .collect();
        let lc: Vec<f64> = (0..m)
            .map(|j| lse(&mut (0..n).map(|i| sim(i, j))))
            .collect();
        for (side, len, got, want) in [("row", n, &f.4, &lr), ("col", m, &f.5, &lc)] {
            for i in 0..len {
                let (g, w) = (got[i] as f64, want[i]);
                let ok = (g - w).abs() <= 1e-5 * w.abs().max(1.0);
                assert!(ok, "case {case} {side} {i}: {g} vs {w}");
            }
        }
        let p = |i: usize, j: usize| (2.0 * sim(i, j) - lr[i] - lc[j]).exp();
        // The f64 selection, keeping only the decisions that are clear of ties and of tau_c.
        for i in 0..n {
            let (j, pj) =
                (0..m)
                    .map(|j| (j, p(i, j)))
                    .fold((0, -1.0), |b, x| if x.1 > b.1 { x } else { b });
            let (ic, _) =
                (0..n)
                    .map(|k| (k, p(k, j)))
                    .fold((0, -1.0), |b, x| if x.1 > b.1 { x } else { b });
            let second_row = (0..m)
                .filter(|&k| k != j)
                .map(|k| p(i, k))
                .fold(0.0, f64::max);
            let second_col = (0..n)
                .filter(|&k| k != i)
                .map(|k| p(k, j))
                .fold(0.0, f64::max);
            let clear = (pj - tau_c as f64).abs() > 1e-4
                && pj - second_row > 1e-4
                && pj - second_col > 1e-4;
            if !clear {
                continue;
            }
            let want = ic == i && pj > tau_c as f64;
            let got = f.0[i] > tau_c && f.1[i] as usize == j && f.3[j] as usize == i;
            assert_eq!(got, want, "case {case} row {i}");
            if got {
                // f32 rounding of S and of the log-sum-exps (a few ulp of their magnitude).
                let tol = 1e-5 + 5e-7 * (2.0 * sim(i, j).abs() + lr[i].abs() + lc[j].abs());
                assert!(
                    (f.0[i] as f64 - pj).abs() <= tol,
                    "case {case} row {i}: {} vs {pj}",
                    f.0[i]
                );
            }
        }
    }
}
