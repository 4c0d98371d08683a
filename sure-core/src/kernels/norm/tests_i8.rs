//! The int8 layer norm (an f32 island) against its textbook f32 form (bit for bit: the island
//! *is* that expression, so host and target agree) and against f64 within the quantization.

extern crate std;
use std::vec::Vec;

use super::{layer_norm_f32, layer_norm_i32_i8};
use crate::quant::quantize_f32;
use crate::quant::testing::{close, f16_round, XorShift};

#[test]
fn layer_norm_island_is_its_f32_expression_and_within_quantization_of_f64() {
    let mut rng = XorShift::new(21);
    for case in 0..400 {
        let n = rng.range_usize(2, 80);
        let acc: Vec<i32> = (0..n).map(|_| rng.range_i32(-20000, 20000)).collect();
        let per_channel = rng.range_usize(0, 1) == 1;
        let in_scale: Vec<f32> = if per_channel {
            rng.f32s(n, 1e-4, 1e-2)
        } else {
            std::vec![rng.range_f32(1e-4, 1e-2)]
        };
        let gamma = rng.f32s(n, -2.0, 2.0);
        let beta = rng.f32s(n, -1.0, 1.0);
        let res: Vec<i8> = rng.i8s(n, -127, 127);
        let with_res = rng.range_usize(0, 1) == 1;
        let (rs, out_scale, eps) = (
            rng.range_f32(0.001, 0.05),
            rng.range_f32(0.01, 0.1),
            1e-5f32,
        );
        let mut got = std::vec![0i8; n];
        let residual = with_res.then_some((res.as_slice(), rs));
        layer_norm_i32_i8(
            &acc, &in_scale, &gamma, &beta, eps, residual, out_scale, &mut got,
        );
        // The textbook f32 expression, written out.
        let sc = |k: usize| {
            if per_channel {
                in_scale[k]
            } else {
                in_scale[0]
            }
        };
        let v: Vec<f32> = (0..n).map(|k| acc[k] as f32 * sc(k)).collect();
        let mut sum = 0.0f32;
        for &x in &v {
            sum += x;
        }
        let mean = sum / n as f32;
        let mut ss = 0.0f32;
        for &x in &v {
            ss += (x - mean) * (x - mean);
        }
        let r = 1.0 / libm::sqrtf(ss / n as f32 + eps);
        let want: Vec<i8> = (0..n)
            .map(|k| {
                let mut y = (v[k] - mean) * r * gamma[k] + beta[k];
                if with_res {
                    y += res[k] as f32 * rs;
                }
                quantize_f32(y, 1.0 / out_scale)
            })
            .collect();
        assert_eq!(got, want, "case {case}");
        // Against the f32 reference kernel (f64-free, the pipeline's float path).
        let mut f = v.clone();
        layer_norm_f32(&mut f, &gamma, &beta, eps);
        let g: Vec<f64> = got.iter().map(|&q| q as f64 * out_scale as f64).collect();
        let w: Vec<f64> = (0..n)
            .map(|k| {
                (f[k] + if with_res { res[k] as f32 * rs } else { 0.0 })
                    .clamp(-127.0 * out_scale, 127.0 * out_scale) as f64
            })
            .collect();
        // LN_I8_OUTPUT_ROUNDING: half an output step (plus f32 rounding of the sums).
        close(out_scale as f64 * 0.5 + 1e-5, 1e-5).assert_all("ln", &g, &w);
    }
}

#[test]
fn layer_norm_with_f16_parameters_equals_f32_on_rounded_ones() {
    let mut rng = XorShift::new(4);
    for _ in 0..100 {
        let n = rng.range_usize(2, 64);
        let x = rng.f32s(n, -5.0, 5.0);
        let (g, gf) = f16_round(&rng.f32s(n, -2.0, 2.0));
        let (b, bf) = f16_round(&rng.f32s(n, -2.0, 2.0));
        let (mut a, mut c) = (x.clone(), x.clone());
        layer_norm_f32(&mut a, &g, &b, 1e-5);
        layer_norm_f32(&mut c, &gf, &bf, 1e-5);
        assert_eq!(a, c);
    }
}
