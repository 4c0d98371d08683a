//! Full matcher runs on small frames: one of the f32 micro model, the int8 and the f16
//! regression models (optionally with a few weight bytes overwritten from the input, CRC
//! repaired), built with `Matcher::new` / `QuantMatcher::new_in`, then `match_pair`,
//! keyframe mode and the refinement on the output, with frames, strides and sizes from the
//! input (`sure_fuzz::matcher_case`). An error value is fine; a panic (overflow checks are
//! on) is a finding.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| sure_fuzz::matcher_case(data));
