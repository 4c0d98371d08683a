//! Quantiles with linear interpolation (numpy's default method), as `torch.quantile` in f64;
//! [`rank`], order statistics without a buffer.

pub mod rank;
mod reference;
pub use reference::quantile_linear_f64;

#[cfg(test)]
mod tests;
