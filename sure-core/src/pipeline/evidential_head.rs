//! Evidential regression head (paper section III-D; `EvidentialHead`, `nig_from_raw`):
//! per coarse match `v = [F_f^A[i], F_f^B[j]]`; per axis `o = W1 act(W0 v + b0) + b1`
//! (`n_bins + 3` outputs); `psi = sum_k softmax(o[..N])_k c_k`, `eta = softplus(o[N])`,
//! `kappa = 1 + softplus(o[N+1])`, `rho = softplus(o[N+2])`, `u_a = rho / (kappa - 1)`,
//! `u_e = rho / (eta (kappa - 1))`, averaged over the axes.

use crate::arena::MATCH_FLOATS;
use crate::blob::{Model, TensorKey, TensorKind};
use crate::config::{BinLayout, HeadAct, MAX_BINS};
use crate::error::Error;
use crate::kernels::linear::linear_f32;
use crate::kernels::softmax::softmax_f32;
use crate::math;
use crate::pipeline::trace::{Trace, TraceData};

#[derive(Clone, Copy)]
struct AxisHead<'w> {
    /// `[hidden][2 c_f]`, `[hidden]`.
    w0: &'w [f32],
    b0: &'w [f32],
    /// `[n_bins + 3][hidden]`, `[n_bins + 3]`.
    w1: &'w [f32],
    b1: &'w [f32],
}

/// NIG parameters of one axis.
#[derive(Clone, Copy, Debug, Default)]
struct Nig {
    psi: f32,
    eta: f32,
    kappa: f32,
    rho: f32,
    u_a: f32,
    u_e: f32,
}

pub struct EvidentialHead<'w> {
    axes: [AxisHead<'w>; 2],
    c_f: usize,
    hidden: usize,
    n_bins: usize,
    act: HeadAct,
    /// Bin centres `c_k`.
    centres: [f32; MAX_BINS],
}

impl<'w> EvidentialHead<'w> {
    pub fn new(model: &Model<'w>) -> Result<Self, Error> {
        use TensorKind::*;
        let cfg = model.config();
        let axis = |a: usize| -> Result<AxisHead<'w>, Error> {
            let t = |kind| model.f32(TensorKey::new(kind, a, 0));
            Ok(AxisHead {
                w0: t(Head0Weight)?,
                b0: t(Head0Bias)?,
                w1: t(Head1Weight)?,
                b1: t(Head1Bias)?,
            })
        };
        let n = cfg.n_bins;
        let mut centres = [0.0f32; MAX_BINS];
        for (k, c) in centres.iter_mut().enumerate().take(n) {
            let kf = k as f32;
            *c = match cfg.bin_layout {
                BinLayout::Mid => -0.5 + (kf + 0.5) / n as f32,
                BinLayout::Endpoints => kf / (n - 1) as f32 - 0.5,
            };
        }
        Ok(EvidentialHead {
            axes: [axis(0)?, axis(1)?],
            c_f: cfg.c_f,
            hidden: cfg.head_hidden,
            n_bins: n,
            act: cfg.head_act,
            centres,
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
        let (cf, hh, no) = (self.c_f, self.hidden, self.n_bins + 3);
        if tmp.len() < 2 * cf + hh + no {
            return Err(Error::Internal { code: 40 });
        }
        let (v, rest) = tmp.split_at_mut(2 * cf);
        let (h, rest) = rest.split_at_mut(hh);
        let o = &mut rest[..no];
        for k in 0..n_matches {
            let rec = &mut coarse[k * MATCH_FLOATS..(k + 1) * MATCH_FLOATS];
            let (i, j) = (rec[0] as usize, rec[1] as usize);
            v[..cf].copy_from_slice(&fine_a[i * cf..(i + 1) * cf]);
            v[cf..].copy_from_slice(&fine_b[j * cf..(j + 1) * cf]);
            if tr.wants_tensors() {
                tr.tensor("head_in", TraceData::MatchRow { k, data: v });
            }
            let mut nig = [Nig::default(); 2];
            for (a, ax) in self.axes.iter().enumerate() {
                linear_f32(v, ax.w0, Some(ax.b0), h);
                for hv in h.iter_mut() {
                    *hv = match self.act {
                        HeadAct::Relu => hv.max(0.0),
                        HeadAct::Gelu => math::gelu(*hv),
                    };
                }
                linear_f32(h, ax.w1, Some(ax.b1), o);
                if tr.wants_tensors() {
                    tr.tensor(
                        if a == 0 { "head_x" } else { "head_y" },
                        TraceData::MatchRow { k, data: o },
                    );
                }
                nig[a] = self.nig(o);
            }
            if tr.wants_tensors() {
                let [x, y] = nig;
                for (name, pair) in [
                    ("psi", [x.psi, y.psi]),
                    ("eta", [x.eta, y.eta]),
                    ("kappa", [x.kappa, y.kappa]),
                    ("rho", [x.rho, y.rho]),
                ] {
                    tr.tensor(name, TraceData::MatchRow { k, data: &pair });
                }
            }
            rec[3] = nig[0].psi;
            rec[4] = nig[1].psi;
            rec[5] = 0.5 * (nig[0].u_a + nig[1].u_a);
            rec[6] = 0.5 * (nig[0].u_e + nig[1].u_e);
            if tr.wants_tensors() {
                tr.tensor(
                    "u_a",
                    TraceData::MatchRow {
                        k,
                        data: &rec[5..6],
                    },
                );
                tr.tensor(
                    "u_e",
                    TraceData::MatchRow {
                        k,
                        data: &rec[6..7],
                    },
                );
            }
        }
        Ok(())
    }

    /// `nig_from_raw` for one axis; `o` is overwritten (the softmax of the bin logits).
    fn nig(&self, o: &mut [f32]) -> Nig {
        let n = self.n_bins;
        let (eta_raw, kappa_raw, rho_raw) = (o[n], o[n + 1], o[n + 2]);
        let bins = &mut o[..n];
        softmax_f32(bins);
        let psi = bins
            .iter()
            .zip(&self.centres[..n])
            .map(|(&p, &c)| p * c)
            .sum::<f32>();
        let eta = math::softplus(eta_raw);
        // `kappa - 1` is the softplus itself, never `(1 + softplus) - 1`: a trained head drives
        // kappa towards 1, where that subtraction cancels to 0 and u_a, u_e become inf.
        let kappa_m1 = math::softplus(kappa_raw);
        let kappa = 1.0 + kappa_m1;
        let rho = math::softplus(rho_raw);
        let u_a = rho / kappa_m1;
        let u_e = rho / (eta * kappa_m1);
        Nig {
            psi,
            eta,
            kappa,
            rho,
            u_a,
            u_e,
        }
    }
}
