//! `Model::from_bytes` on arbitrary bytes (structure-aware: most mutants keep a valid CRC),
//! then, for what parses, every tensor view and the int8 accumulator bound: an error value or
//! a model, never a panic (`sure_fuzz::blob_case`).
#![no_main]

use libfuzzer_sys::{fuzz_mutator, fuzz_target};

fuzz_target!(|data: &[u8]| sure_fuzz::blob_case(data));

fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    sure_fuzz::mutate_blob(data, size, max_size, seed)
});
