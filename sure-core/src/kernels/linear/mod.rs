//! Dense layers on one token: `nn.Linear` and 1x1 convolutions (`[C_out, C_in]` weights).

mod reference;
pub use reference::{dot_f32, linear_f32};

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::{dot_i8, dots_cols_i8, leaky_rq_i8, linear_i8, linear_leaky_i8, linear_rq_i8};
mod i8_fast;
pub use self::i8_fast::{
    dot4_i16_patches, dot4_i8, dot4_i8_patches, dot4_i8_portable, dot4_i8_rows, dot8_rows_strided,
    dot_i8_rows, dot_i8_rows2, dots_cols_i8_fast, linear_i8_fast, linear_leaky_i8_fast,
    linear_rq_i8_fast, mix2_leaky_rq_i8_fast, mix2_leaky_rq_i8_narrow, PreparedIn, PreparedRows,
};
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
mod i8_dsp;
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
pub(crate) use i8_dsp::{sat_from, ssat8};
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
mod i8_sse2;
#[cfg(test)]
mod tests_i8;
