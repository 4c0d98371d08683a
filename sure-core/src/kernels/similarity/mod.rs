//! Coarse similarity, dual softmax and mutual nearest neighbours in O(N + M) memory.
//!
//! `S[i, j] = <a_i, b_j> * scale`, `P = softmax_over_i(S) * softmax_over_j(S)`. The N x M
//! matrices are never stored: pass 1 streams the rows of S, keeping each row's max and sum of
//! exponentials and running column maxima and sums (rescaled when a column's maximum grows, as
//! an online softmax); pass 2 recomputes each row, forms P and keeps the row and column argmax
//! of P (first index on ties). Memory: 8 scalars per row and column plus two rows of M.

mod reference;
pub use reference::{dual_softmax_mnn_f32, DualSoftmaxScratch};

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::dual_softmax_mnn_i8;
#[cfg(test)]
mod tests_i8;
