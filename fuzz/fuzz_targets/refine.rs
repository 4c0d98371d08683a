//! `refine_matches` on frames, points and parameters from the input (any floats, NaN and
//! infinities included, frames of any size down to empty): an error value or refined points,
//! never a panic (`sure_fuzz::refine_case`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| sure_fuzz::refine_case(data));
