//! `refine_matches` on frames, points and parameters from the input (any floats, NaN and
//! infinities included, frames of any size down to empty): an error value or refined points,
//! never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sure_core::pipeline::refine::{refine_matches, Motion, RefineParams};
use sure_core::{Frame, Match};
use sure_fuzz::{pixels, Choices};

fn f32_of(c: &mut Choices, data: &[u8], k: usize) -> f32 {
    match c.below(6) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => -1.0e9,
        _ => {
            let i = (k * 4) % data.len().max(1);
            let mut b = [0u8; 4];
            for (j, v) in b.iter_mut().enumerate() {
                *v = data.get(i + j).copied().unwrap_or(0);
            }
            // Mostly plausible coordinates, sometimes raw bit patterns.
            if c.below(3) == 0 {
                f32::from_le_bytes(b)
            } else {
                (u16::from_le_bytes([b[0], b[1]]) % 80) as f32 + b[2] as f32 / 256.0
            }
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let mut c = Choices::new(data);
    let w = c.below(80) as usize;
    let h = c.below(64) as usize;
    let a = pixels(data, w, h, 0);
    let b = pixels(data, w, h, 5);
    let stride = if c.below(10) == 0 { usize::MAX } else { w };
    let fa = Frame::new(&a, w, h);
    let fb = Frame {
        stride,
        ..Frame::new(&b, w, h)
    };
    let mut ms: Vec<Match> = (0..c.below(12) as usize)
        .map(|k| Match {
            a: [f32_of(&mut c, data, 4 * k), f32_of(&mut c, data, 4 * k + 1)],
            b: [
                f32_of(&mut c, data, 4 * k + 2),
                f32_of(&mut c, data, 4 * k + 3),
            ],
            confidence: f32_of(&mut c, data, k + 50),
            aleatoric: f32_of(&mut c, data, k + 60),
            epistemic: f32_of(&mut c, data, k + 70),
            ..Match::default()
        })
        .collect();
    let params = RefineParams {
        motion: if c.below(2) == 0 {
            Motion::Affine
        } else {
            Motion::Translation
        },
        radius: c.below(9) as usize,
        gain_bias: c.below(2) == 0,
        max_iters: c.below(30) as u32,
        eps: f32_of(&mut c, data, 90),
        max_shift: f32_of(&mut c, data, 91),
        min_eigen: f32_of(&mut c, data, 92),
    };
    let _ = refine_matches(&fa, &fb, &mut ms, &params);
});
