//! The attention softmax island against its textbook f32 form and against f64.

extern crate std;
use std::vec::Vec;

use super::softmax_i32_q15;
use crate::quant::testing::XorShift;

#[test]
fn softmax_island_is_its_table_expression_and_within_half_a_step_of_f64() {
    let mut rng = XorShift::new(31);
    for case in 0..500 {
        let n = rng.range_usize(1, 100);
        let spread = rng.range_i32(1, 20000);
        let acc: Vec<i32> = (0..n).map(|_| rng.range_i32(-spread, spread)).collect();
        let scale = rng.range_f32(1e-5, 1e-2);
        let mut got = std::vec![0u16; n];
        let tab = crate::math::ExpTable::new(scale);
        softmax_i32_q15(&acc, &tab, &mut got);
        let m = *acc.iter().max().unwrap();
        let e: Vec<f32> = acc.iter().map(|&v| tab.exp_neg((m - v) as u32)).collect();
        let mut sum = 0.0f32;
        for &x in &e {
            sum += x;
        }
        let r = 32767.0 / sum;
        let want: Vec<u16> = e
            .iter()
            .map(|&x| ((x * r + 0.5) as i32).clamp(0, 32767) as u16)
            .collect();
        assert_eq!(got, want, "case {case}");
        let ed: Vec<f64> = acc
            .iter()
            .map(|&v| ((v - m) as f64 * scale as f64).exp())
            .collect();
        let sd: f64 = ed.iter().sum();
        for (k, &g) in got.iter().enumerate() {
            // SOFTMAX_Q15_ROUNDING: half a step of 1/32767 (plus the table's 1e-6 and the sum error).
            assert!(
                (g as f64 - 32767.0 * ed[k] / sd).abs() <= 0.5 + 32767.0 * 2e-6,
                "case {case}: {g} vs {}",
                32767.0 * ed[k] / sd
            );
        }
    }
}
