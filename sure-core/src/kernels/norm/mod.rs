//! LayerNorm over the channels of one token.

mod reference;
pub use reference::layer_norm_f32;

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::layer_norm_i32_i8;
#[cfg(test)]
mod tests_i8;
