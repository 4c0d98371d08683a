//! Pooling and resampling: average pooling of streamed rows (fusion), depth-wise aggregation
//! and max pooling of token maps (attention), bilinear upsampling of one token.

mod reference;
pub use reference::{
    aggregate_dw_f32, avg_pool_accumulate_row_f32, bilinear_up_token_f32, max_pool_f32,
};

#[cfg(test)]
mod tests;
