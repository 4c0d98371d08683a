//! Full matcher runs on small frames: one of the f32 micro model, the int8 and the f16
//! regression models (optionally with a few weight bytes overwritten from the input, CRC
//! repaired), built with `Matcher::new` / `QuantMatcher::new_in`, then `match_pair`,
//! keyframe mode and the refinement on the output, with frames, strides and sizes from the
//! input. An error value is fine; a panic (overflow checks are on) is a finding.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sure_core::pipeline::refine::{refine_matches, RefineParams};
use sure_core::quantized::{quant_arena_bytes, Precision, QuantMatcher};
use sure_core::{arena_bytes, Frame, Match, Matcher, Model};
use sure_fuzz::{micro_f32, pixels, tiny_f16, tiny_int8, Choices};
use sure_host::engine::AlignedBytes;

const SIZES: [(usize, usize); 4] = [(24, 24), (32, 24), (48, 32), (64, 48)];

fuzz_target!(|data: &[u8]| {
    let mut c = Choices::new(data);
    let base = match c.below(3) {
        0 => micro_f32(),
        1 => tiny_int8(),
        _ => tiny_f16(),
    };
    let mut bytes = base.as_slice().to_vec();
    if c.below(4) == 0 && data.len() > 8 {
        // Overwrite a few weight bytes (past the table) with input bytes.
        for chunk in data.chunks(4).take(4) {
            let at = 4096 + c.below((bytes.len() - 4096) as u64) as usize;
            let n = chunk.len().min(bytes.len() - at);
            bytes[at..at + n].copy_from_slice(&chunk[..n]);
        }
        sure_host::blob_writer::fix_crc(&mut bytes);
    }
    let blob = AlignedBytes::copy_from(&bytes);
    let Ok(model) = Model::from_bytes(blob.as_slice()) else {
        return;
    };
    let (w, h) = SIZES[c.below(SIZES.len() as u64) as usize];
    let a = pixels(data, w, h, 0);
    let b = pixels(data, w, h, 13);
    let stride = if c.below(8) == 0 {
        [w, w + 3, usize::MAX, 1 << 40][c.below(4) as usize]
    } else {
        w
    };
    let fa = Frame::new(&a, w, h);
    let fb = Frame {
        stride,
        ..Frame::new(&b, w, h)
    };
    let mut out = vec![Match::default(); (w / 8) * (h / 8)];
    let Ok(p) = Precision::of(&model) else {
        return;
    };
    let n = if p == Precision::F32 && c.below(2) == 0 {
        let mut arena = AlignedBytes::zeroed(arena_bytes(model.config(), w, h));
        let Ok(mut m) = Matcher::new(&model, arena.as_mut_slice(), w, h) else {
            return;
        };
        let n = m.match_pair(&fa, &fb, &mut out);
        if m.set_keyframe(&fa).is_ok() {
            let _ = m.match_to_keyframe(&fb, &mut out);
        }
        n
    } else {
        let mut arena =
            AlignedBytes::zeroed(quant_arena_bytes(model.config(), w, h, p == Precision::I8));
        let mut slot = None;
        let Ok(m) = QuantMatcher::new_in(&mut slot, &model, arena.as_mut_slice(), w, h) else {
            return;
        };
        let n = m.match_pair(&fa, &fb, &mut out);
        if m.set_keyframe(&fa).is_ok() {
            let _ = m.match_to_keyframe(&fb, &mut out);
        }
        n
    };
    if let Ok(n) = n {
        let n = n.min(out.len());
        let _ = refine_matches(
            &fa,
            &Frame::new(&b, w, h),
            &mut out[..n],
            &RefineParams::default(),
        );
    }
});
