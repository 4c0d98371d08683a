//! Shared pieces of the fuzz targets: the models they run, aligned copies of byte strings,
//! and the structure-aware mutation of `.sure` blobs (mutate, then repair the CRC most of
//! the time, so that the parser's checks past the checksum are reached).

use std::sync::OnceLock;

use sure_core::config::{LayerType, MAX_LAYERS};
use sure_core::Config;
use sure_host::engine::AlignedBytes;

/// A small config (every code path of `tiny`, few bytes).
pub fn micro() -> Config {
    let mut layer_types = [LayerType::SelfAttention; MAX_LAYERS];
    layer_types[1] = LayerType::Cross;
    Config {
        widths: [4, 4, 4, 8],
        blocks: [1, 1, 1, 1],
        d_model: 8,
        nhead: 2,
        n_layers: 2,
        layer_types,
        c_f: 8,
        head_hidden: 8,
        n_bins: 4,
        ..Config::TINY
    }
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

/// A splitmix64 stream over the input bytes' hash: reproducible choices from a fuzz input.
pub struct Choices(u64);

impl Choices {
    pub fn new(data: &[u8]) -> Self {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for &b in data.iter().take(64) {
            h = (h ^ u64::from(b)).wrapping_mul(0x1000_0000_01b3);
        }
        Choices(h)
    }

    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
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
