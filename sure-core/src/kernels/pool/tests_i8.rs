//! Property suite of the int8 pooling, aggregation and upsampling.

extern crate std;
use std::vec::Vec;

use super::{
    aggregate_dw_f32, aggregate_dw_i8, avg_pool_accumulate_row_i8, bilinear_mix_add_i32,
    bilinear_source, bilinear_up_token_f32, bilinear_up_token_i8, max_pool_i8,
};
use crate::quant::div_round;
use crate::quant::testing::{
    close, f16_round, kernel_suite, quantize_rows, quantize_sym, KernelCase, Tolerance, XorShift,
};

#[derive(Debug)]
struct AggCase {
    h: usize,
    w: usize,
    d: usize,
    agg: usize,
    x: Vec<f32>,
    wt: Vec<f32>,
    xq: Vec<i8>,
    sx: f32,
    wq: Vec<i8>,
    sw: Vec<f32>,
}

impl AggCase {
    fn out_len(&self) -> usize {
        self.h.div_ceil(self.agg) * self.w.div_ceil(self.agg) * self.d
    }
}

impl KernelCase for AggCase {
    fn random(rng: &mut XorShift) -> Self {
        let [h, w, d, agg] = rng.usizes([(1, 9), (1, 9), (1, 8), (1, 4)]);
        let x = rng.f32s(h * w * d, -2.0, 2.0);
        let wt = rng.f32s(d * agg * agg, -1.0, 1.0);
        let (xq, sx) = quantize_sym(&x);
        let (wq, sw) = quantize_rows(&wt, d);
        AggCase {
            h,
            w,
            d,
            agg,
            x,
            wt,
            xq,
            sx,
            wq,
            sw,
        }
    }

    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>) {
        let mut got = std::vec![0i32; self.out_len()];
        aggregate_dw_i8(
            &self.xq, self.h, self.w, self.d, self.agg, &self.wq, &mut got,
        );
        let (hr, wr, a) = (
            self.h.div_ceil(self.agg),
            self.w.div_ceil(self.agg),
            self.agg,
        );
        let mut want = std::vec![0i64; self.out_len()];
        for r in 0..hr {
            for c in 0..wr {
                for ch in 0..self.d {
                    let mut acc = 0i64;
                    for ky in 0..a {
                        for kx in 0..a {
                            let (y, x) = (r * a + ky, c * a + kx);
                            if y < self.h && x < self.w {
                                acc += self.wq[(ch * a + ky) * a + kx] as i64
                                    * self.xq[(y * self.w + x) * self.d + ch] as i64;
                            }
                        }
                    }
                    want[(r * wr + c) * self.d + ch] = acc;
                }
            }
        }
        // Max pooling and average-pool sums on the same map, against plain loops.
        let mut mx = std::vec![0i8; self.out_len()];
        max_pool_i8(&self.xq, self.h, self.w, self.d, a, &mut mx);
        for r in 0..hr {
            for c in 0..wr {
                for ch in 0..self.d {
                    let mut m = i8::MIN;
                    for y in r * a..((r + 1) * a).min(self.h) {
                        for x in c * a..((c + 1) * a).min(self.w) {
                            m = m.max(self.xq[(y * self.w + x) * self.d + ch]);
                        }
                    }
                    assert_eq!(mx[(r * wr + c) * self.d + ch], m);
                }
            }
        }
        (got.iter().map(|&v| v as i64).collect(), want)
    }

    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        let mut acc = std::vec![0i32; self.out_len()];
        aggregate_dw_i8(
            &self.xq, self.h, self.w, self.d, self.agg, &self.wq, &mut acc,
        );
        let got = acc
            .iter()
            .enumerate()
            .map(|(k, &v)| v as f64 * self.sw[k % self.d] as f64 * self.sx as f64)
            .collect();
        let mut f = std::vec![0.0f32; self.out_len()];
        aggregate_dw_f32(&self.x, self.h, self.w, self.d, self.agg, &self.wt, &mut f);
        // AGG_I8_QUANT_BOUND: agg^2 products, each off by |w| s_x / 2 + |x| s_w / 2 + s_w s_x / 4.
        let swm = self.sw.iter().fold(0.0f32, |a, &v| a.max(v)) as f64;
        let sx = self.sx as f64;
        let bound =
            (self.agg * self.agg) as f64 * (sx / 2.0 + 2.0 * swm / 2.0 + swm * sx / 4.0) + 1e-5;
        (
            got,
            f.iter().map(|&v| v as f64).collect(),
            close(bound, 1e-6),
        )
    }
}

kernel_suite!(aggregate_dw_i8_suite, AggCase, 0xA6);

#[test]
fn bilinear_i8_is_exact_rational_rounding_and_close_to_f32() {
    let mut rng = XorShift::new(77);
    for _ in 0..300 {
        let [hr, wr, d, agg] = rng.usizes([(1, 5), (1, 5), (1, 6), (1, 5)]);
        let m: Vec<i8> = rng.i8s(hr * wr * d, -127, 127);
        let mf: Vec<f32> = m.iter().map(|&v| v as f32).collect();
        for y in 0..hr * agg {
            for x in 0..wr * agg {
                let mut got = std::vec![0i8; d];
                bilinear_up_token_i8(&m, hr, wr, d, agg, y, x, &mut got);
                // Integer reference: src = max(2 dst + 1 - agg, 0) / (2 agg) per axis.
                let den = 2 * agg as i64;
                let src = |dst: usize, n: usize| {
                    let num = (2 * dst as i64 + 1 - agg as i64).max(0);
                    let i0 = ((num / den) as usize).min(n - 1);
                    (i0, if i0 + 1 < n { i0 + 1 } else { i0 }, num % den)
                };
                let ((y0, y1, fy), (x0, x1, fx)) = (src(y, hr), src(x, wr));
                let t = |r: usize, c: usize, k: usize| m[(r * wr + c) * d + k] as i64;
                let mut f = std::vec![0.0f32; d];
                bilinear_up_token_f32(&mf, hr, wr, d, agg, y, x, &mut f);
                for k in 0..d {
                    let v = (den - fy) * ((den - fx) * t(y0, x0, k) + fx * t(y0, x1, k))
                        + fy * ((den - fx) * t(y1, x0, k) + fx * t(y1, x1, k));
                    assert_eq!(got[k] as i32, div_round(v as i32, (den * den) as i32));
                    // BILINEAR_I8_ROUNDING: one rounding of the exact value.
                    assert!(
                        (got[k] as f32 - f[k]).abs() <= 0.5 + 1e-3,
                        "{} vs {}",
                        got[k],
                        f[k]
                    );
                }
            }
        }
    }
}

#[test]
fn avg_pool_sums_and_f16_aggregation() {
    let mut rng = XorShift::new(8);
    for _ in 0..100 {
        let (c, w, f) = (
            rng.range_usize(1, 5),
            4 * rng.range_usize(1, 5),
            rng.range_usize(1, 4),
        );
        let w = w - w % f;
        let row: Vec<i8> = rng.i8s(c * w, -127, 127);
        let mut acc = std::vec![0i32; (w / f) * c];
        avg_pool_accumulate_row_i8(&row, c, w, f, &mut acc);
        for x in 0..w / f {
            for ch in 0..c {
                let s: i32 = (0..f).map(|k| row[ch * w + x * f + k] as i32).sum();
                assert_eq!(acc[x * c + ch], s);
            }
        }
        let [h, ww, d, agg] = rng.usizes([(1, 6), (1, 6), (1, 5), (1, 3)]);
        let x = rng.f32s(h * ww * d, -1.0, 1.0);
        let (wh, wf) = f16_round(&rng.f32s(d * agg * agg, -1.0, 1.0));
        let n = h.div_ceil(agg) * ww.div_ceil(agg) * d;
        let (mut a, mut b) = (std::vec![0.0; n], std::vec![0.0; n]);
        aggregate_dw_f32(&x, h, ww, d, agg, &wh, &mut a);
        aggregate_dw_f32(&x, h, ww, d, agg, &wf, &mut b);
        assert_eq!(a, b);
    }
}

/// The bilinear mix of four int32 vectors is the exact floor of `(sum w p + den2 / 2) / den2`
/// (power-of-two and other `den2`), added to what `out` held; and mixing the projections
/// `W m_t` of the four source tokens equals projecting the exactly upsampled token, so it is
/// within half a unit of `W up(m)` before any rounding, and within `sum |W| / 2 + 1/2` of `W`
/// applied to the int8-rounded `up(m)` (the form it replaces in the attention MLP).
#[test]
fn bilinear_mix_of_projections_is_the_projection_of_the_exact_upsampling() {
    let mut rng = XorShift::new(0xB11);
    for case in 0..300 {
        let [hr, wr, d, n_out, agg] = rng.usizes([(1, 4), (1, 4), (1, 8), (1, 9), (1, 5)]);
        let m: Vec<i8> = rng.i8s(hr * wr * d, -128, 127);
        let w: Vec<i8> = rng.i8s(n_out * d, -128, 127);
        // P_t = W m_t, [hr * wr][n_out].
        let proj: Vec<i32> = (0..hr * wr)
            .flat_map(|t| {
                let (m, w) = (&m, &w);
                (0..n_out).map(move |o| {
                    (0..d)
                        .map(|k| w[o * d + k] as i32 * m[t * d + k] as i32)
                        .sum::<i32>()
                })
            })
            .collect();
        let den = (2 * agg) as i32;
        for y in 0..hr * agg {
            for x in 0..wr * agg {
                let (y0, y1, fy) = bilinear_source(y, agg, hr);
                let (x0, x1, fx) = bilinear_source(x, agg, wr);
                let (gy, gx) = (den - fy, den - fx);
                let ws = [gy * gx, gy * fx, fy * gx, fy * fx];
                let pt = |r: usize, c: usize| &proj[(r * wr + c) * n_out..(r * wr + c + 1) * n_out];
                let start: Vec<i32> = (0..n_out).map(|_| rng.range_i32(-1000, 1000)).collect();
                let mut got = start.clone();
                bilinear_mix_add_i32(
                    [pt(y0, x0), pt(y0, x1), pt(y1, x0), pt(y1, x1)],
                    ws,
                    den * den,
                    &mut got,
                );
                let mut up8 = std::vec![0i8; d];
                bilinear_up_token_i8(&m, hr, wr, d, agg, y, x, &mut up8);
                let taps = [(y0, x0), (y0, x1), (y1, x0), (y1, x1)];
                for o in 0..n_out {
                    let v: i64 = (0..4)
                        .map(|k| ws[k] as i64 * pt(taps[k].0, taps[k].1)[o] as i64)
                        .sum();
                    let d2 = (den * den) as i64;
                    let want = (v + d2 / 2).div_euclid(d2);
                    assert_eq!(
                        (got[o] - start[o]) as i64,
                        want,
                        "case {case} ({y}, {x}) o {o}"
                    );
                    // W applied to the exactly upsampled token: v / den2 (rational).
                    let exact = v as f64 / d2 as f64;
                    assert!(((got[o] - start[o]) as f64 - exact).abs() <= 0.5);
                    let rounded: i64 = (0..d).map(|k| w[o * d + k] as i64 * up8[k] as i64).sum();
                    let wsum: i64 = (0..d).map(|k| (w[o * d + k] as i64).abs()).sum();
                    assert!(
                        ((got[o] - start[o]) as f64 - rounded as f64).abs()
                            <= 0.5 * wsum as f64 + 0.5,
                        "case {case}: mix {} vs rounded-up {rounded}",
                        got[o] - start[o]
                    );
                }
            }
        }
    }
}
