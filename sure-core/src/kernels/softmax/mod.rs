//! Numerically stable softmax of one vector.

mod reference;
pub use reference::softmax_f32;

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::softmax_i32_q15;
#[cfg(test)]
mod tests_i8;
