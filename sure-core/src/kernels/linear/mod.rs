//! Dense layers on one token: `nn.Linear` and 1x1 convolutions (`[C_out, C_in]` weights).

mod reference;
pub use reference::{dot_f32, linear_f32};

#[cfg(test)]
mod tests;
