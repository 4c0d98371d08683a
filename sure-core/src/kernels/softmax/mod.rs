//! Numerically stable softmax of one vector.

mod reference;
pub use reference::softmax_f32;

#[cfg(test)]
mod tests;
