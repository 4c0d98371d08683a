//! Coarse similarity, dual softmax and mutual nearest neighbours in O(N + M) memory.
//!
//! `S[i, j] = <a_i, b_j> * scale`, `P = softmax_over_i(S) * softmax_over_j(S)`. The N x M
//! matrices are never stored: pass 1 streams the rows of S, keeping each row's max and sum of
//! exponentials and running column maxima and sums (rescaled when a column's maximum grows, as
//! an online softmax), giving the row and column log-sum-exps; pass 2 recomputes each row and
//! keeps the row and column argmax of P (first index on ties) in the log domain, where
//! `P[i, j] = exp(2 S[i, j] - lse_row_i - lse_col_j)`, so P is evaluated only at the maxima.
//! Memory: 10 arrays of N or M (statistics, results, two rows).

mod reference;
pub use reference::{dual_softmax_mnn_f32, dual_softmax_mnn_traced_f32, DualSoftmaxScratch};

#[cfg(test)]
mod tests;

mod i8;
pub use self::i8::{dual_softmax_mnn_i8, sim_row_i8, sim_rows2_i8};
mod i8_fast;
pub use self::i8_fast::{dual_softmax_mnn_i8_fast, sim_row_i8_fast, sim_rows2_i8_fast};
#[cfg(test)]
mod tests_i8;
