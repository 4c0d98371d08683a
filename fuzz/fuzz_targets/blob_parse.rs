//! `Model::from_bytes` on arbitrary bytes (structure-aware: most mutants keep a valid CRC),
//! then, for what parses, every tensor view and the int8 accumulator bound: an error value or
//! a model, never a panic.
#![no_main]

use libfuzzer_sys::{fuzz_mutator, fuzz_target};
use sure_core::quantized::{check_accumulators, Precision};
use sure_host::engine::AlignedBytes;

fuzz_target!(|data: &[u8]| {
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
});

fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    sure_fuzz::mutate_blob(data, size, max_size, seed)
});
