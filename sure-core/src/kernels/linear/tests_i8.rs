//! Property suite of the int8 and f16 linear layers (see `crate::quant::testing`).

extern crate std;
use std::vec::Vec;

use super::{
    dots_cols_i8, dots_cols_i8_fast, leaky_rq_i8, linear_f32, linear_i8, linear_i8_fast,
    linear_leaky_i8, linear_leaky_i8_fast, linear_rq_i8, linear_rq_i8_fast,
};
use crate::quant::testing::{
    close, f16_round, kernel_suite, quantize_rows, quantize_sym, requant_exact, rq, KernelCase,
    Tolerance, XorShift,
};
use crate::quant::Requant;

type LeakyFn = fn(&[i8], &[i8], &[Requant], &[Requant], &mut [i8]);
type RqFn = fn(&[i8], &[i8], Option<&[i32]>, &[Requant], bool, &mut [i8]);

#[derive(Debug)]
struct LinearCase {
    n_in: usize,
    n_out: usize,
    /// 0: plain, 1: ReLU, 2: LeakyReLU (no bias).
    act: usize,
    slope: f64,
    x: Vec<f32>,
    w: Vec<f32>,
    b: Option<Vec<f32>>,
    xq: Vec<i8>,
    sx: f32,
    wq: Vec<i8>,
    sw: Vec<f32>,
    bq: Option<Vec<i32>>,
    sy: f32,
    rq: Vec<Requant>,
    rqn: Vec<Requant>,
}

impl LinearCase {
    fn float_out(&self) -> Vec<f64> {
        (0..self.n_out)
            .map(|o| {
                let mut acc: f64 = (0..self.n_in)
                    .map(|i| self.w[o * self.n_in + i] as f64 * self.x[i] as f64)
                    .sum();
                if let Some(b) = &self.b {
                    acc += b[o] as f64;
                }
                match self.act {
                    1 => acc.max(0.0),
                    2 if acc < 0.0 => acc * self.slope,
                    _ => acc,
                }
            })
            .collect()
    }

    fn run(&self) -> Vec<i8> {
        self.run_twin(false)
    }

    /// The reference twin, or the fast one.
    fn run_twin(&self, fast: bool) -> Vec<i8> {
        let mut out = std::vec![0i8; self.n_out];
        let (leaky, rq) = if fast {
            (linear_leaky_i8_fast as LeakyFn, linear_rq_i8_fast as RqFn)
        } else {
            (linear_leaky_i8 as LeakyFn, linear_rq_i8 as RqFn)
        };
        if self.act == 2 {
            leaky(&self.xq, &self.wq, &self.rq, &self.rqn, &mut out);
        } else {
            rq(
                &self.xq,
                &self.wq,
                self.bq.as_deref(),
                &self.rq,
                self.act == 1,
                &mut out,
            );
        }
        out
    }
}

impl KernelCase for LinearCase {
    fn random(rng: &mut XorShift) -> Self {
        let [n_in, n_out, act] = rng.usizes([(1, 64), (1, 9), (0, 2)]);
        let slope = rng.range_f64(0.0, 0.3);
        let amp = rng.range_f32(0.01, 8.0);
        let x = rng.f32s(n_in, -amp, amp);
        let w = rng.f32s(n_out * n_in, -1.0, 1.0);
        let b = (act != 2 && rng.range_usize(0, 1) == 1).then(|| rng.f32s(n_out, -amp, amp));
        let (xq, sx) = quantize_sym(&x);
        let (wq, sw) = quantize_rows(&w, n_out);
        let bq = b.as_ref().map(|b| {
            (0..n_out)
                .map(|o| libm::round(b[o] as f64 / (sw[o] as f64 * sx as f64)) as i32)
                .collect()
        });
        let mut c = LinearCase {
            n_in,
            n_out,
            act,
            slope,
            x,
            w,
            b,
            xq,
            sx,
            wq,
            sw,
            bq,
            sy: 1.0,
            rq: Vec::new(),
            rqn: Vec::new(),
        };
        let m = c.float_out().iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        c.sy = if m > 0.0 { (m / 127.0) as f32 } else { 1.0 };
        c.rq = (0..n_out)
            .map(|o| rq(c.sw[o] as f64 * sx as f64 / c.sy as f64))
            .collect();
        c.rqn = (0..n_out)
            .map(|o| rq(c.sw[o] as f64 * sx as f64 / c.sy as f64 * slope))
            .collect();
        c
    }

    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>) {
        let got = self.run().iter().map(|&v| v as i64).collect();
        let want = (0..self.n_out)
            .map(|o| {
                let mut acc: i64 = (0..self.n_in)
                    .map(|i| self.wq[o * self.n_in + i] as i64 * self.xq[i] as i64)
                    .sum();
                if let Some(b) = &self.bq {
                    acc += b[o] as i64;
                }
                let r = if self.act == 2 && acc < 0 {
                    self.rqn[o]
                } else {
                    self.rq[o]
                };
                requant_exact(acc, r, if self.act == 1 { 0 } else { -127 }, 127)
            })
            .collect();
        // The raw accumulators too.
        let mut acc = std::vec![0i32; self.n_out];
        linear_i8(&self.xq, &self.wq, self.bq.as_deref(), &mut acc);
        for o in 0..self.n_out {
            let mut a: i64 = (0..self.n_in)
                .map(|i| self.wq[o * self.n_in + i] as i64 * self.xq[i] as i64)
                .sum();
            a += self.bq.as_ref().map_or(0, |b| b[o] as i64);
            assert_eq!(acc[o] as i64, a);
        }
        (got, want)
    }

    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        let got = self
            .run()
            .iter()
            .map(|&v| v as f64 * self.sy as f64)
            .collect();
        // LINEAR_I8_QUANT_BOUND: n_in products, each off by |w| s_x / 2 + |x| s_w / 2 +
        // s_w s_x / 4, the bias by s_w s_x / 2, the output by s_y / 2.
        let xmax = self.x.iter().fold(0.0f32, |a, &v| a.max(v.abs())) as f64;
        let swm = self.sw.iter().fold(0.0f32, |a, &v| a.max(v)) as f64;
        let sx = self.sx as f64;
        let bound = self.n_in as f64 * (sx / 2.0 + xmax * swm / 2.0 + swm * sx / 4.0)
            + swm * sx / 2.0
            + self.sy as f64 * 0.501;
        (got, self.float_out(), close(bound, 1e-6))
    }
}

kernel_suite!(linear_rq_i8_suite, LinearCase, 0x11_AE);

/// The fast twins on the same cases: against the integer reference, and bit for bit against
/// the reference twins (requantized outputs and raw accumulators).
#[derive(Debug)]
struct LinearCaseFast(LinearCase);

impl KernelCase for LinearCaseFast {
    fn random(rng: &mut XorShift) -> Self {
        LinearCaseFast(LinearCase::random(rng))
    }

    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>) {
        let c = &self.0;
        let (_, want) = c.kernel_and_integer_reference();
        let fast = c.run_twin(true);
        assert_eq!(fast, c.run_twin(false), "fast vs reference twin: {c:?}");
        let (mut a, mut b) = (std::vec![0i32; c.n_out], std::vec![0i32; c.n_out]);
        linear_i8(&c.xq, &c.wq, c.bq.as_deref(), &mut a);
        linear_i8_fast(&c.xq, &c.wq, c.bq.as_deref(), &mut b);
        assert_eq!(a, b, "fast vs reference accumulators: {c:?}");
        (fast.iter().map(|&v| v as i64).collect(), want)
    }

    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        self.0.dequantized_and_float()
    }
}

kernel_suite!(linear_i8_fast_suite, LinearCaseFast, 0x11_AF);

#[test]
fn linear_with_f16_weights_is_within_half_precision_of_f32() {
    let mut rng = XorShift::new(9);
    for _ in 0..300 {
        let (n_in, n_out) = (rng.range_usize(1, 70), rng.range_usize(1, 6));
        let x = rng.f32s(n_in, -3.0, 3.0);
        let w = rng.f32s(n_in * n_out, -1.0, 1.0);
        let b = rng.f32s(n_out, -1.0, 1.0);
        let ((wh, wr), (bh, br)) = (f16_round(&w), f16_round(&b));
        let (mut got, mut same, mut orig) = (
            std::vec![0.0; n_out],
            std::vec![0.0; n_out],
            std::vec![0.0; n_out],
        );
        linear_f32(&x, &wh, Some(&bh), &mut got);
        linear_f32(&x, &wr, Some(&br), &mut same);
        linear_f32(&x, &w, Some(&b), &mut orig);
        // The f16 weights are the rounded f32 ones, exactly (one generic kernel).
        assert_eq!(got, same);
        // F16_LINEAR_WEIGHT_ROUNDING: n_in |x| <= 3 terms each off by half an f16 ulp (2^-11 rel).
        let g: Vec<f64> = got.iter().map(|&v| v as f64).collect();
        let o: Vec<f64> = orig.iter().map(|&v| v as f64).collect();
        close(n_in as f64 * 3.0 / 2048.0 + 1.0 / 2048.0 + 1e-5, 0.0).assert_all("f16", &g, &o);
    }
}

/// The dispatching `dot4_i8` (SSE2 on an x86-64 host, SMLAD on the M7, else the portable loop)
/// equals four plain `dot_i8` on every length up to 300 (every 16 / 8 / 1-byte remainder) with
/// random and extreme values, rows longer than `a` included.
#[test]
fn dot4_equals_four_plain_dots_at_every_length() {
    use super::{dot4_i8, dot4_i8_patches, dot4_i8_portable, dot4_i8_rows, dot_i8, dot_i8_rows};
    let mut rng = XorShift::new(0xD074);
    for d in 0..=300 {
        for trial in 0..4 {
            let extra = rng.range_usize(0, 20);
            let mut v = |n: usize| -> Vec<i8> {
                (0..n)
                    .map(|_| match trial {
                        0 => -128,
                        1 => 127,
                        _ => rng.range_usize(0, 256) as i32 as u8 as i8,
                    })
                    .collect()
            };
            let a = v(d);
            let rows: Vec<Vec<i8>> = (0..4).map(|_| v(d + extra)).collect();
            let b = [&rows[0][..], &rows[1][..], &rows[2][..], &rows[3][..]];
            let want = b.map(|r| dot_i8(&a, &r[..d]));
            assert_eq!(dot4_i8(&a, b), want, "d = {d}, trial {trial}");
            assert_eq!(dot4_i8_portable(&a, b), want, "d = {d}, trial {trial}");
            // The same rows back to back (the layout of weights and of S's columns; on the
            // M7, d = 32 and 64 take the immediate-offset blocks), with values after them.
            let packed: Vec<i8> = rows
                .iter()
                .flat_map(|r| r[..d].iter().copied())
                .chain(v(extra))
                .collect();
            assert_eq!(
                dot4_i8_rows(&a, &packed),
                want,
                "rows, d = {d}, trial {trial}"
            );
            // The 3x3 convs' path: the four rows prepared once, one patch.
            let mut patch = None;
            dot4_i8_patches(&a, d, &packed, &mut |x, sums| {
                patch = Some((x, sums.to_vec()))
            });
            let patch_want = (d > 0).then(|| (0, std::vec![want]));
            assert_eq!(patch, patch_want, "patch, d = {d}, trial {trial}");
            // A whole row of S (any count of columns; on the M7, d = 32 takes the asm loop).
            let m = rng.range_usize(0, 11);
            let many: Vec<i8> = (0..m * d + extra)
                .map(|_| rng.range_usize(0, 256) as u8 as i8)
                .collect();
            let mut got = std::vec![i32::MAX; m];
            dot_i8_rows(&a, &many, &mut got);
            let want: Vec<i32> = (0..m)
                .map(|j| dot_i8(&a, &many[j * d..(j + 1) * d]))
                .collect();
            assert_eq!(got, want, "row of {m}, d = {d}, trial {trial}");
        }
    }
}

/// The column-range dots (one part of a dense layer's input), fast twin against the reference
/// twin bit for bit and both against the i64 textbook sum: random shapes, strides and first
/// columns, plus the attention MLP's halves (32 columns of 64-wide rows, the M7's
/// immediate-offset block). And `leaky_rq_i8` of those accumulators is `linear_leaky_i8` when
/// the part is the whole row.
/// The attention heads' scores at head width 8: every key's dot at its stride and column, the
/// extremes of int8 included, against the plain dot.
#[test]
fn strided_head_dots_equal_plain_dots() {
    use super::{dot8_rows_strided, dot_i8};
    let mut rng = XorShift::new(0xD8);
    for trial in 0..200 {
        let (n, stride) = (rng.range_usize(0, 90), rng.range_usize(8, 40));
        let at = rng.range_usize(0, stride - 8);
        let mut v = || match rng.range_usize(0, 9) {
            0 => -128i8,
            1 => 127,
            _ => rng.range_usize(0, 255) as u8 as i8,
        };
        let q: [i8; 8] = core::array::from_fn(|_| v());
        let keys: Vec<i8> = (0..n.max(1) * stride).map(|_| v()).collect();
        let mut got = std::vec![i32::MIN; n];
        dot8_rows_strided(&q, &keys[at..], stride, &mut got);
        let want: Vec<i32> = (0..n)
            .map(|j| dot_i8(&q, &keys[j * stride + at..j * stride + at + 8]))
            .collect();
        assert_eq!(
            got, want,
            "trial {trial}: n {n}, stride {stride}, column {at}"
        );
    }
}

#[test]
fn dots_cols_fast_equals_reference_and_textbook() {
    let mut rng = XorShift::new(0xC015);
    for case in 0..400 {
        let (n, n_out) = if case % 4 == 0 {
            (32, rng.range_usize(1, 12))
        } else {
            (rng.range_usize(1, 40), rng.range_usize(1, 12))
        };
        let stride = if case % 4 == 0 {
            64
        } else {
            n + rng.range_usize(0, 9)
        };
        let first = rng.range_usize(0, stride - n);
        let w: Vec<i8> = rng.i8s(n_out * stride, -128, 127);
        let x: Vec<i8> = rng.i8s(n, -128, 127);
        let (mut a, mut b) = (std::vec![0i32; n_out], std::vec![0i32; n_out]);
        dots_cols_i8(&x, &w[first..], stride, &mut a);
        dots_cols_i8_fast(&x, &w[first..], stride, &mut b);
        for o in 0..n_out {
            let want: i64 = (0..n)
                .map(|k| x[k] as i64 * w[o * stride + first + k] as i64)
                .sum();
            assert_eq!(a[o] as i64, want, "case {case} o {o}");
            assert_eq!(b[o], a[o], "case {case} o {o}: fast twin");
        }
        if first == 0 && stride == n {
            let (rq, rqn): (Vec<_>, Vec<_>) = (0..n_out)
                .map(|_| {
                    let m = rng.range_f64(1e-5, 0.01);
                    (
                        crate::quant::testing::rq(m),
                        crate::quant::testing::rq(m * 0.1),
                    )
                })
                .unzip();
            let (mut y0, mut y1) = (std::vec![0i8; n_out], std::vec![0i8; n_out]);
            leaky_rq_i8(&a, &rq, &rqn, &mut y0);
            linear_leaky_i8(&x, &w, &rq, &rqn, &mut y1);
            assert_eq!(y0, y1, "case {case}");
        }
    }
}

/// The separable mix fused with the LeakyReLU requantization (`mix2_i32` along the column, then
/// `mix2_leaky_rq_i8_fast` along the row) is `bilinear_mix_add_i32` of the four projections
/// followed by `leaky_rq_i8`, bit for bit, for power-of-two and other weight denominators,
/// every position of the upsampling and requantizations with all shift paths; and so is
/// `mix2_leaky_rq_i8_narrow` where it applies (agg 4, every multiplier below 1/4).
#[test]
fn separable_mix_then_leaky_rq_is_the_four_way_mix_then_leaky_rq() {
    use super::{mix2_leaky_rq_i8_fast, mix2_leaky_rq_i8_narrow};
    use crate::kernels::pool::{bilinear_mix_add_i32, bilinear_source, mix2_i32};
    let mut rng = XorShift::new(0x5E9A);
    let mut narrow_cases = 0;
    for case in 0..300 {
        let agg = [2usize, 3, 4, 4, 5][case % 5];
        let (hr, wr) = (rng.range_usize(1, 4), rng.range_usize(1, 5));
        let n = rng.range_usize(1, 80);
        let mag = [1 << 8, 1 << 16, 1 << 22][case % 3];
        let proj: Vec<i32> = (0..hr * wr * n).map(|_| rng.range_i32(-mag, mag)).collect();
        let pt = |r: usize, c: usize| &proj[(r * wr + c) * n..(r * wr + c + 1) * n];
        // Multipliers above and below 1 reach every branch of `Requant::apply`; every other
        // case keeps them below 1/4, where the narrow form applies.
        let top = if case % 2 == 0 { 0.5 } else { -0.7 };
        let (rq, rqn): (Vec<_>, Vec<_>) = (0..n)
            .map(|_| {
                let m = libm::pow(10.0, rng.range_f64(-7.0, top));
                (rq(m), rq(m * 0.01))
            })
            .unzip();
        let den = (2 * agg) as i32;
        let y = rng.range_usize(0, hr * agg);
        let (y0, y1, fy) = bilinear_source(y, agg, hr);
        let gy = den - fy;
        for x in 0..wr * agg {
            let (x0, x1, fx) = bilinear_source(x, agg, wr);
            let gx = den - fx;
            let start: Vec<i32> = (0..n).map(|_| rng.range_i32(-mag, mag)).collect();
            let mut acc = start.clone();
            bilinear_mix_add_i32(
                [pt(y0, x0), pt(y0, x1), pt(y1, x0), pt(y1, x1)],
                [gy * gx, gy * fx, fy * gx, fy * fx],
                den * den,
                &mut acc,
            );
            let mut want = std::vec![0i8; n];
            leaky_rq_i8(&acc, &rq, &rqn, &mut want);
            let (mut c0, mut c1) = (std::vec![0i32; n], std::vec![0i32; n]);
            mix2_i32(pt(y0, x0), pt(y1, x0), [gy, fy], &mut c0);
            mix2_i32(pt(y0, x1), pt(y1, x1), [gy, fy], &mut c1);
            let mut got = std::vec![0i8; n];
            mix2_leaky_rq_i8_fast(&start, [&c0, &c1], [gx, fx], den * den, &rq, &rqn, &mut got);
            assert_eq!(got, want, "case {case} agg {agg} ({y}, {x})");
            // The narrow form where it applies (agg 4, every multiplier below 1/4).
            let pairs: Option<Vec<_>> = rq
                .iter()
                .zip(&rqn)
                .map(|(p, q)| Some([p.narrow()?, q.narrow()?]))
                .collect();
            if let (4, Some(pairs)) = (agg, pairs) {
                narrow_cases += 1;
                let mut got = std::vec![0i8; n];
                mix2_leaky_rq_i8_narrow(&start, [&c0, &c1], [gx, fx], &pairs, &mut got);
                assert_eq!(got, want, "narrow, case {case} ({y}, {x})");
            }
        }
    }
    assert!(narrow_cases > 100, "{narrow_cases} narrow cases");
}

/// `PreparedRows::dots` is `dots_cols_i8` of the prepared rows, for the shapes the M7 unpacks
/// (4 x k rows of 8 x k columns, the attention MLP's 64 x 32 and 32 x 64) and others, with and
/// without a stride beyond the row, and when the input or output length does not match the
/// prepared shape (the fallback).
#[test]
fn prepared_rows_equal_the_plain_dots() {
    use super::PreparedRows;
    let mut rng = XorShift::new(0x93E9);
    for case in 0..300 {
        let (n_in, n_out) = [(32, 64), (64, 32), (8, 4), (16, 12), (24, 7), (5, 8)][case % 6];
        let stride = n_in + [0, 32, 3][case % 3];
        let w: Vec<i8> = rng.i8s((n_out - 1) * stride + n_in, -128, 127);
        let x: Vec<i8> = rng.i8s(n_in, -128, 127);
        let mut p = PreparedRows::new();
        p.prepare(&w, stride, n_in, n_out);
        let (mut want, mut got) = (std::vec![0i32; n_out], std::vec![i32::MIN; n_out]);
        dots_cols_i8(&x, &w, stride, &mut want);
        p.dots(&x, &w, stride, &mut got);
        assert_eq!(got, want, "case {case} {n_out} x {n_in}, stride {stride}");
        // A shorter output than prepared takes the fallback.
        let mut short = std::vec![0i32; n_out - 1];
        p.dots(&x, &w, stride, &mut short);
        assert_eq!(short[..], want[..n_out - 1], "case {case}: fallback");
    }
}
