//! Fused RepVGG block: 3x3 convolution, padding 1, stride 1 or 2, bias, ReLU, one output row
//! at a time (the backbone streams rows through ring buffers).

mod reference;
pub use reference::{conv3x3_row_f32, conv3x3_row_u8_f32};

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::{conv3x3_row_i8, ConvRowI8};
mod i8_gemm;
pub use self::i8_gemm::{
    conv3x3_row_i8_gemm, conv3x3_row_u8_i8_gemm, gemm_patches, im2col_len, pixel_patches_len,
    PIXEL_KK,
};
mod i8_wino;
pub use self::i8_wino::{conv3x3_row_i8_wino, wino_serves, wino_words};
#[cfg(test)]
mod tests_i8;
