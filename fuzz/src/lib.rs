//! Shared pieces of the fuzz targets: the models they run, aligned copies of byte strings,
//! and the structure-aware mutation of `.sure` blobs (mutate, then repair the CRC most of
//! the time, so that the parser's checks past the checksum are reached).
#![deny(unsafe_code)]

use std::sync::OnceLock;

use sure_core::Config;
use sure_host::engine::AlignedBytes;

/// The small config of the malformed-blob suite (`blob_writer::micro_config`).
pub fn micro() -> Config {
    sure_host::blob_writer::micro_config()
}

fn repo_file(rel: &str) -> Vec<u8> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The f32 micro blob (pseudo-random weights).
pub fn micro_f32() -> &'static AlignedBytes {
    static B: OnceLock<AlignedBytes> = OnceLock::new();
    B.get_or_init(|| {
        AlignedBytes::copy_from(&sure_host::blob_writer::random_blob(&micro(), 3).expect("micro"))
    })
}

/// The committed int8 regression blob (`tiny`, random weights quantized by `sure quantize`).
pub fn tiny_int8() -> &'static AlignedBytes {
    static B: OnceLock<AlignedBytes> = OnceLock::new();
    B.get_or_init(|| {
        AlignedBytes::copy_from(&repo_file("tests/data/regression/tiny_random_int8.sure"))
    })
}

/// The committed f16 regression blob.
pub fn tiny_f16() -> &'static AlignedBytes {
    static B: OnceLock<AlignedBytes> = OnceLock::new();
    B.get_or_init(|| {
        AlignedBytes::copy_from(&repo_file("tests/data/regression/tiny_random_f16.sure"))
    })
}

/// libFuzzer's own mutation, then the blob CRC repaired unless `seed % 10 == 0` (about 90 %
/// of the inputs get past the checksum).
pub fn mutate_blob(data: &mut [u8], size: usize, max_size: usize, seed: u32) -> usize {
    let n = libfuzzer_sys::fuzzer_mutate(data, size, max_size);
    if seed % 10 != 0 {
        sure_host::blob_writer::fix_crc(&mut data[..n]);
    }
    n
}

/// A SplitMix64 stream (`sure_geometry::SplitMix64`) over the input bytes' hash:
/// reproducible choices from a fuzz input.
pub struct Choices(sure_geometry::SplitMix64);

impl Choices {
    pub fn new(data: &[u8]) -> Self {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for &b in data.iter().take(64) {
            h = (h ^ u64::from(b)).wrapping_mul(0x1000_0000_01b3);
        }
        Choices(sure_geometry::SplitMix64(h))
    }

    pub fn next(&mut self) -> u64 {
        self.0.next_u64()
    }

    pub fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// Frame pixels of `w x h` from `data` (cycled; zeros when empty).
pub fn pixels(data: &[u8], w: usize, h: usize, phase: usize) -> Vec<u8> {
    if data.is_empty() {
        return vec![0; w * h];
    }
    (0..w * h)
        .map(|k| data[(k * 7 + phase) % data.len()])
        .collect()
}

/// One run of the `blob_parse` target: parse, then every tensor view and, for int8, the
/// accumulator bound.
pub fn blob_case(data: &[u8]) {
    use sure_core::quantized::{check_accumulators, Precision};

    let blob = AlignedBytes::copy_from(data);
    if let Ok(model) = sure_core::Model::from_bytes(blob.as_slice()) {
        for k in 0..model.n_tensors() {
            if let Some(t) = model.tensor_at(k) {
                let _ = t.as_f32();
                let _ = t.numel();
            }
        }
        if let Ok(p) = Precision::of(&model) {
            if p == Precision::I8 {
                let _ = check_accumulators(&model);
            }
        }
    }
}

/// One run of the `matcher` target.
pub fn matcher_case(data: &[u8]) {
    use sure_core::quantized::{quant_arena_bytes, Precision, QuantMatcher};
    use sure_core::refine::{refine_matches, RefineParams};
    use sure_core::{arena_bytes, Frame, Match, Matcher, Model};
    const SIZES: [(usize, usize); 4] = [(24, 24), (32, 24), (48, 32), (64, 48)];

    let mut c = Choices::new(data);
    // Mostly the micro model (cheap: about 100k runs in minutes), the `tiny` int8 and f16
    // regression models on the smallest frames.
    let pick = c.below(10);
    let base = match pick {
        0..=5 => micro_f32(),
        6..=8 => tiny_int8(),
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
    let n_sizes = if pick <= 5 { SIZES.len() } else { 2 };
    let (w, h) = SIZES[c.below(n_sizes as u64) as usize];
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
            // The firmware's call: network, refinement (the robot's budget) against the kept
            // keyframe pixels, final filter.
            let _ = m.match_to_keyframe_refined_in_arena(&fb, &RefineParams::ON_TARGET, &mut ());
        }
        n
    };
    if let Ok(n) = n {
        let n = n.min(out.len());
        let _ = refine_matches(
            &fa,
            &Frame::new(&b, w, h),
            &mut out[..n],
            // A budget that binds on half the matches (0, every match, when there are none).
            &RefineParams {
                max_matches: (n / 2) as u32,
                ..RefineParams::DEFAULT
            },
        );
    }
}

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

/// One run of the `refine` target.
pub fn refine_case(data: &[u8]) {
    use sure_core::refine::{refine_matches, Motion, RefineParams};
    use sure_core::{Frame, Match};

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
        max_matches: c.below(16) as u32,
    };
    let _ = refine_matches(&fa, &fb, &mut ms, &params);
}
