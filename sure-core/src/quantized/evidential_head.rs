//! Evidential regression head (paper section III-D; `EvidentialHead`, `nig_from_raw` in
//! `tools/sure_ref/model.py`) for float weights (the f32 reference's too) and for int8:
//! per coarse match `v = [F_f^A[i], F_f^B[j]]`; per axis `o = W1 act(W0 v + b0) + b1`
//! (`n_bins + 3` outputs); `psi = sum_k softmax(o[..N])_k c_k`, `eta = softplus(o[N])`,
//! `kappa = 1 + softplus(o[N+1])`, `rho = softplus(o[N+2])`, `u_a = rho / (kappa - 1)`,
//! `u_e = rho / (eta (kappa - 1))`, averaged over the axes.
//!
//! int8: `v = [F_f^A[i], F_f^B[j]]` (int8, the fine scale); `h = relu(W0 v + b0)` requantized
//! to the head's hidden scale; `o = W1 h + b1` (int32), then an f32 island: `o * s_w1 s_h`,
//! soft-argmax over the bins (`psi`), softplus for `eta`, `kappa`, `rho`, and
//! `u_a = rho / (kappa - 1)`, `u_e = rho / (eta (kappa - 1))`, averaged over the axes.

use crate::blob::{TensorKey, TensorKind};
use crate::config::{BinLayout, Config, HeadAct, MAX_BINS};
use crate::error::Error;
use crate::kernels::linear::{linear_f32, linear_i8_fast, PreparedIn};
use crate::kernels::softmax::softmax_f32;
use crate::math;
use crate::pipeline::coarse_matching::CoarseMatch;
use crate::pipeline::trace::{Trace, TraceData};
use crate::quantized::{FloatWeight, QWeight, Resolver, Site};

/// Most hidden units whose first layer takes the prepared rows (the shipped model has 64).
const MAX_HIDDEN: usize = 128;

/// Bin centres and widths shared by both forms.
#[derive(Clone, Copy)]
struct Common {
    c_f: usize,
    hidden: usize,
    n_bins: usize,
    act: HeadAct,
    centres: [f32; MAX_BINS],
}

impl Common {
    const EMPTY: Common = Common {
        c_f: 0,
        hidden: 0,
        n_bins: 0,
        act: HeadAct::Relu,
        centres: [0.0; MAX_BINS],
    };

    fn of(cfg: &Config) -> Common {
        let n = cfg.n_bins;
        let mut centres = [0.0f32; MAX_BINS];
        for (k, c) in centres.iter_mut().enumerate().take(n) {
            let kf = k as f32;
            *c = match cfg.bin_layout {
                BinLayout::Mid => -0.5 + (kf + 0.5) / n as f32,
                BinLayout::Endpoints => kf / (n - 1) as f32 - 0.5,
            };
        }
        Common {
            c_f: cfg.c_f,
            hidden: cfg.head_hidden,
            n_bins: n,
            act: cfg.head_act,
            centres,
        }
    }

    /// `(psi, u_a, u_e)` of one axis from the raw outputs `o` (overwritten).
    fn nig(&self, o: &mut [f32]) -> (f32, f32, f32) {
        let (psi, eta, kappa_m1, rho) = self.nig_raw(o);
        (psi, rho / kappa_m1, rho / (eta * kappa_m1))
    }

    /// [`Common::nig`] with every part (the goldens trace them).
    fn nig_parts(&self, o: &mut [f32]) -> Nig {
        let (psi, eta, kappa_m1, rho) = self.nig_raw(o);
        Nig {
            psi,
            eta,
            kappa: 1.0 + kappa_m1,
            rho,
            u_a: rho / kappa_m1,
            u_e: rho / (eta * kappa_m1),
        }
    }

    /// `nig_from_raw` for one axis: `(psi, eta, kappa - 1, rho)`; `o` is overwritten (the
    /// softmax of the bin logits).
    fn nig_raw(&self, o: &mut [f32]) -> (f32, f32, f32, f32) {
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
        (psi, eta, kappa_m1, math::softplus(rho_raw))
    }
}

/// The Normal-Inverse-Gamma parameters of one axis and its uncertainties.
#[derive(Clone, Copy, Debug, Default)]
struct Nig {
    psi: f32,
    eta: f32,
    kappa: f32,
    rho: f32,
    u_a: f32,
    u_e: f32,
}

/// The head's outputs `(psi, u_a, u_e)` of both axes into `rec` (the uncertainties averaged).
fn store(rec: &mut CoarseMatch, axes: [(f32, f32, f32); 2]) {
    rec.psi = [axes[0].0, axes[1].0];
    rec.u_a = 0.5 * (axes[0].1 + axes[1].1);
    rec.u_e = 0.5 * (axes[0].2 + axes[1].2);
}

/// The float head (f32 or f16 weights): per axis `[w0, b0, w1, b1]`.
pub struct FloatHead<'w, W: FloatWeight> {
    axes: [[&'w [W]; 4]; 2],
    c: Common,
}

impl<'w, W: FloatWeight> FloatHead<'w, W> {
    /// Nothing resolved yet.
    pub(crate) const EMPTY: FloatHead<'w, W> = FloatHead {
        axes: [[&[]; 4]; 2],
        c: Common::EMPTY,
    };

    pub(crate) fn new(r: &Resolver<'_, 'w>) -> Result<Self, Error> {
        use TensorKind::*;
        let axis = |a: usize| -> Result<[&'w [W]; 4], Error> {
            let t = |kind| r.float::<W>(TensorKey::new(kind, a, 0));
            Ok([
                t(Head0Weight)?,
                t(Head0Bias)?,
                t(Head1Weight)?,
                t(Head1Bias)?,
            ])
        };
        Ok(FloatHead {
            axes: [axis(0)?, axis(1)?],
            c: Common::of(r.model.config()),
        })
    }

    /// Fills `psi`, `u_a`, `u_e` of the first `n` records of `coarse` from
    /// `fine_a`, `fine_b` (`[N8][c_f]`); `tmp` holds `2 c_f + hidden + n_bins + 3`
    /// (`QuantPlan::head_f32`). Traces the goldens' head tensors and the hidden-layer sites.
    pub fn run(
        &self,
        fine_a: &[f32],
        fine_b: &[f32],
        coarse: &mut [CoarseMatch],
        n: usize,
        tmp: &mut [f32],
        tr: &mut impl Trace,
    ) {
        let (cf, hh) = (self.c.c_f, self.c.hidden);
        let (v, rest) = tmp.split_at_mut(2 * cf);
        let (h, rest) = rest.split_at_mut(hh);
        let o = &mut rest[..self.c.n_bins + 3];
        for (k, rec) in coarse[..n].iter_mut().enumerate() {
            let (i, j) = (rec.i as usize, rec.j as usize);
            v[..cf].copy_from_slice(&fine_a[i * cf..(i + 1) * cf]);
            v[cf..].copy_from_slice(&fine_b[j * cf..(j + 1) * cf]);
            if tr.wants_tensors() {
                tr.tensor("head_in", TraceData::MatchRow { k, data: v });
            }
            let mut nig = [Nig::default(); 2];
            for (a, [w0, b0, w1, b1]) in self.axes.iter().enumerate() {
                linear_f32(v, w0, Some(b0), h);
                for hv in h.iter_mut() {
                    *hv = match self.c.act {
                        HeadAct::Relu => hv.max(0.0),
                        HeadAct::Gelu => math::gelu(*hv),
                    };
                }
                if tr.wants_sites() {
                    tr.observe(Site::HeadHidden(a), h);
                }
                linear_f32(h, w1, Some(b1), o);
                if tr.wants_tensors() {
                    let name = if a == 0 { "head_x" } else { "head_y" };
                    tr.tensor(name, TraceData::MatchRow { k, data: o });
                }
                nig[a] = self.c.nig_parts(o);
            }
            let [x, y] = nig;
            store(rec, [(x.psi, x.u_a, x.u_e), (y.psi, y.u_a, y.u_e)]);
            if tr.wants_tensors() {
                for (name, data) in [
                    ("psi", &[x.psi, y.psi][..]),
                    ("eta", &[x.eta, y.eta][..]),
                    ("kappa", &[x.kappa, y.kappa][..]),
                    ("rho", &[x.rho, y.rho][..]),
                    ("u_a", &[rec.u_a][..]),
                    ("u_e", &[rec.u_e][..]),
                ] {
                    tr.tensor(name, TraceData::MatchRow { k, data });
                }
            }
        }
    }
}

/// The int8 head.
pub struct Int8Head<'w> {
    axes: [(QWeight<'w>, QWeight<'w>); 2],
    /// Hidden scale of each axis.
    s_h: [f32; 2],
    c: Common,
}

impl<'w> Int8Head<'w> {
    /// Nothing resolved yet.
    pub(crate) const EMPTY: Int8Head<'w> = Int8Head {
        axes: [(QWeight::EMPTY, QWeight::EMPTY); 2],
        s_h: [0.0; 2],
        c: Common::EMPTY,
    };

    pub(crate) fn new(r: &Resolver<'_, 'w>, scales: &[f32]) -> Result<Self, Error> {
        use TensorKind::*;
        let cfg = r.model.config();
        let axis = |a: usize| -> Result<(QWeight<'w>, QWeight<'w>), Error> {
            let k = |kind| TensorKey::new(kind, a, 0);
            Ok((
                r.qweight(k(Head0Weight), Some(k(Head0Bias)), true, false)?,
                r.qweight(k(Head1Weight), Some(k(Head1Bias)), false, false)?,
            ))
        };
        let s_h = [
            scales[Site::HeadHidden(0).index(cfg)],
            scales[Site::HeadHidden(1).index(cfg)],
        ];
        Ok(Int8Head {
            axes: [axis(0)?, axis(1)?],
            s_h,
            c: Common::of(cfg),
        })
    }

    /// Fills fields 3..7 of the first `n` records; `tmp` holds `2 c_f + hidden` bytes and
    /// `tmp_f` `n_bins + 3` f32 (with `hidden` i32 words before them). `words` (dead arena
    /// scratch: the matching's statistics) takes the two axes' first layers unpacked once for
    /// the `n` records where it is long enough (on the M7; the same bits: [`PreparedIn`]).
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        fine_a: &[i8],
        fine_b: &[i8],
        coarse: &mut [CoarseMatch],
        n: usize,
        tmp: &mut [i8],
        tmp_f: &mut [f32],
        mut words: &mut [u32],
    ) {
        let (cf, hh, no) = (self.c.c_f, self.c.hidden, self.c.n_bins + 3);
        let (v, rest) = tmp.split_at_mut(2 * cf);
        let h = &mut rest[..hh];
        let o = &mut tmp_f[..no];
        let mut acc = [0i32; MAX_BINS + 3];
        let prepared = self
            .axes
            .each_ref()
            .map(|(q0, _)| PreparedIn::prepare(&mut words, q0.w, 2 * cf, 2 * cf, hh));
        let mut hacc = [0i32; MAX_HIDDEN];
        for rec in coarse[..n].iter_mut() {
            let (i, j) = (rec.i as usize, rec.j as usize);
            v[..cf].copy_from_slice(&fine_a[i * cf..(i + 1) * cf]);
            v[cf..].copy_from_slice(&fine_b[j * cf..(j + 1) * cf]);
            let mut axes = [(0.0, 0.0, 0.0); 2];
            for (a, ((q0, q1), p0)) in self.axes.iter().zip(&prepared).enumerate() {
                p0.linear_rq(v, q0.w, q0.b, q0.rq, true, h, &mut hacc);
                linear_i8_fast(h, q1.w, q1.b, &mut acc[..no]);
                for ((ov, &av), &ws) in o.iter_mut().zip(acc.iter()).zip(q1.wscale) {
                    *ov = av as f32 * (ws * self.s_h[a]);
                }
                axes[a] = self.c.nig(o);
            }
            store(rec, axes);
        }
    }
}
