//! Evidential regression head (paper section III-D; `EvidentialHead`, `nig_from_raw`):
//! per coarse match `v = [F_f^A[i], F_f^B[j]]`; per axis `o = W1 act(W0 v + b0) + b1`
//! (`n_bins + 3` outputs); `psi = sum_k softmax(o[..N])_k c_k`, `eta = softplus(o[N])`,
//! `kappa = 1 + softplus(o[N+1])`, `rho = softplus(o[N+2])`, `u_a = rho / (kappa - 1)`,
//! `u_e = rho / (eta (kappa - 1))`, averaged over the axes.

use crate::blob::Model;
use crate::error::Error;
use crate::pipeline::trace::Trace;
use crate::quantized::evidential_head::FloatHead;
use crate::quantized::Resolver;

/// The reference's head: the quantized matcher's float head ([`FloatHead`]`<f32>`, one
/// implementation for f32 and f16 weights).
pub struct EvidentialHead<'w> {
    inner: FloatHead<'w, f32>,
    /// `2 c_f + hidden + n_bins + 3`, the scratch `run` needs.
    tmp_len: usize,
}

impl<'w> EvidentialHead<'w> {
    pub fn new(model: &Model<'w>) -> Result<Self, Error> {
        let cfg = model.config();
        Ok(EvidentialHead {
            inner: FloatHead::new(&Resolver { model })?,
            tmp_len: 2 * cfg.c_f + cfg.head_hidden + cfg.n_bins + 3,
        })
    }

    /// Fills fields 3..7 (`psi_x, psi_y, u_a, u_e`) of the first `n_matches` records of
    /// `coarse` from `fine_a`, `fine_b` (`[N8][c_f]`); `tmp` is `arena::head_tmp_len`.
    pub fn run(
        &self,
        fine_a: &[f32],
        fine_b: &[f32],
        coarse: &mut [f32],
        n_matches: usize,
        tmp: &mut [f32],
        tr: &mut impl Trace,
    ) -> Result<(), Error> {
        if tmp.len() < self.tmp_len {
            return Err(Error::Internal { code: 40 });
        }
        self.inner.run(fine_a, fine_b, coarse, n_matches, tmp, tr);
        Ok(())
    }
}
