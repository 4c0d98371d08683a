"""SURE training losses (paper section III-E).

Total: L = lambda_c * L_c + lambda_f * (L_f(x) + L_f(y)), lambda_c = 1, lambda_f = 0.25.

Coarse, the dual-direction focal loss of JamMa/SURE: with the similarity S `[N, L, S]`,
P_AB = softmax over B cells (rows), P_BA = softmax over A cells (columns), and the ground
truth matches G, L_c = FL(G, P_AB) + FL(G, P_BA). Each FL is computed as LoFTR/E-LoFTR do on
a probability matrix: positives -alpha (1 - p)^gamma log p (mean over G), negatives
-alpha p^gamma log(1 - p) (mean over the rest), weighted pos_weight / neg_weight (1, 1 as
E-LoFTR's config); alpha = 0.25, gamma = 2. log p comes from log_softmax and log(1 - p) from
log(1 - p) with p clamped to 1 - 1e-6, so extreme logits stay finite.

Fine, per axis (the NIG of Deep Evidential Regression, Amini et al. 2020, paper eq. evi-loss,
with psi = gamma, eta = nu, kappa = alpha, rho = beta, Theta = 2 rho (1 + eta)):

  L_evi = 0.5 log(pi / eta) - kappa log(Theta) + (kappa + 0.5) log((y - psi)^2 eta + Theta)
          + log Gamma(kappa) - log Gamma(kappa + 0.5)
  L_reg = |y - psi| (2 eta + kappa)
  L_f   = mean over matches of (L_evi + zeta L_reg), zeta = 1 (the paper's value, the default
          here; `tools/train.py --zeta`). The shipped tiny model is fine-tuned with zeta = 0.01,
          Deep Evidential Regression's own range: at zeta = 1 the regulariser drives kappa to 1
          for every match and u_a, u_e stop ranking the errors (docs/MODEL.md, "Loss").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import torch
import torch.nn.functional as F

EPS = 1e-6


@dataclass
class LossWeights:
    lambda_c: float = 1.0
    lambda_f: float = 0.25
    alpha: float = 0.25
    gamma: float = 2.0
    pos_weight: float = 1.0
    neg_weight: float = 1.0
    zeta: float = 1.0


def focal_from_log(logp: torch.Tensor, gt: torch.Tensor, alpha: float, gamma: float,
                   pos_weight: float = 1.0, neg_weight: float = 1.0,
                   pos_idx: Optional[Tuple[torch.Tensor, ...]] = None) -> torch.Tensor:
    """Focal loss of one probability matrix given as log p `[N, L, S]` and bool targets.

    `pos_idx` (the (b, i, j) index tensors of the True entries of `gt`) avoids a search of the
    mask. The negatives are summed densely with the positives masked out (no boolean
    indexing: at 320x240 and batch 8 the matrices hold 11.5 M entries)."""
    if pos_idx is None:
        pos_idx = gt.nonzero(as_tuple=True)
    n_pos = pos_idx[0].numel()
    n_neg = gt.numel() - n_pos
    zero = logp.sum() * 0.0
    if n_pos:
        lp = logp[pos_idx]
        loss_pos = (-alpha * (1.0 - lp.exp()).pow(gamma) * lp).mean()
    else:
        loss_pos = zero
    if n_neg and neg_weight > 0:
        p = logp.exp().clamp(max=1.0 - EPS)
        pg = p * p if gamma == 2.0 else p.pow(gamma)
        # log(1 - p) rather than log1p(-p): vectorised on CPU; where they differ (p < 1e-7)
        # the term is below p^2 * 1e-7 anyway.
        loss_neg = (pg * torch.log(1.0 - p)).masked_fill(gt, 0.0).sum() * (-alpha / n_neg)
    else:
        loss_neg = zero
    return pos_weight * loss_pos + neg_weight * loss_neg


def dual_focal_loss(sim: torch.Tensor, gt: torch.Tensor, w: LossWeights = LossWeights(),
                    pos_idx: Optional[Tuple[torch.Tensor, ...]] = None) -> torch.Tensor:
    """L_c = FL(G, softmax_rows(S)) + FL(G, softmax_cols(S)) for S `[N, L, S]`."""
    if sim.shape != gt.shape:
        raise ValueError(f"sim {tuple(sim.shape)} and gt {tuple(gt.shape)} differ")
    sim = sim.float()
    if pos_idx is None:
        pos_idx = gt.nonzero(as_tuple=True)
    args = (gt, w.alpha, w.gamma, w.pos_weight, w.neg_weight, pos_idx)
    return focal_from_log(F.log_softmax(sim, dim=2), *args) + focal_from_log(F.log_softmax(sim, dim=1), *args)


def nig_nll(y: torch.Tensor, psi: torch.Tensor, eta: torch.Tensor, kappa: torch.Tensor,
            rho: torch.Tensor) -> torch.Tensor:
    """Element-wise L_evi (module doc). eta, rho are clamped to >= 1e-6 and kappa to
    >= 1 + 1e-6 so that a softplus output that underflowed to 0 gives a finite loss."""
    eta = eta.clamp(min=EPS)
    rho = rho.clamp(min=EPS)
    kappa = kappa.clamp(min=1.0 + EPS)
    theta = 2.0 * rho * (1.0 + eta)
    return (0.5 * (math.log(math.pi) - torch.log(eta))
            - kappa * torch.log(theta)
            + (kappa + 0.5) * torch.log((y - psi) ** 2 * eta + theta)
            + torch.lgamma(kappa) - torch.lgamma(kappa + 0.5))


def nig_reg(y: torch.Tensor, psi: torch.Tensor, eta: torch.Tensor, kappa: torch.Tensor) -> torch.Tensor:
    """Element-wise L_reg = |y - psi| (2 eta + kappa)."""
    return (y - psi).abs() * (2.0 * eta + kappa)


def fine_loss(y: torch.Tensor, psi: torch.Tensor, eta: torch.Tensor, kappa: torch.Tensor,
              rho: torch.Tensor, zeta: float = 1.0) -> torch.Tensor:
    """L_f per axis: tensors `[M, 2]` (x, y) -> `[2]` (mean over M); zeros when M = 0."""
    if y.shape[0] == 0:
        return psi.sum(dim=0) * 0.0
    per = nig_nll(y, psi, eta, kappa, rho) + zeta * nig_reg(y, psi, eta, kappa)
    return per.mean(dim=0)


def sure_loss(out: Dict[str, torch.Tensor], gt_conf: torch.Tensor, gt_fine: torch.Tensor,
              w: LossWeights = LossWeights(),
              gt_idx: Optional[Tuple[torch.Tensor, ...]] = None) -> Dict[str, torch.Tensor]:
    """Total loss of a model output whose head ran on the ground-truth pairs (same order as
    gt_fine; `gt_idx` = their (b, i, j), the True entries of gt_conf). Returns loss, loss_c,
    loss_fx, loss_fy and the fine L1 error (no gradient)."""
    loss_c = dual_focal_loss(out["sim"], gt_conf, w, gt_idx)
    m = gt_fine.shape[0]
    psi, eta, kappa, rho = (out[k][:m] for k in ("psi", "eta", "kappa", "rho"))
    lf = fine_loss(gt_fine, psi, eta, kappa, rho, w.zeta)
    loss = w.lambda_c * loss_c + w.lambda_f * (lf[0] + lf[1])
    with torch.no_grad():
        l1 = (gt_fine - psi).abs().mean() if m else torch.zeros(())
    return {"loss": loss, "loss_c": loss_c, "loss_fx": lf[0], "loss_fy": lf[1], "fine_l1": l1}
