//! Pooling and resampling: average pooling of streamed rows (fusion), depth-wise aggregation
//! and max pooling of token maps (attention), bilinear upsampling of one token.

mod reference;
pub use reference::{
    aggregate_dw_f32, avg_pool_accumulate_row_f32, bilinear_up_token_f32, max_pool_f32,
};

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::{
    aggregate_dw_i8, avg_pool_accumulate_row_i8, bilinear_mix_add_i32, bilinear_source,
    bilinear_up_token_i8, max_pool_i8, mix2_i32,
};
#[cfg(test)]
mod tests_i8;
