//! LayerNorm over the channels of one token.

mod reference;
pub use reference::layer_norm_f32;

#[cfg(test)]
mod tests;
