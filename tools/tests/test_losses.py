"""SURE losses: the NIG loss against a direct evaluation of the formula, focal loss, finiteness."""

import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sure_ref.losses import (LossWeights, dual_focal_loss, fine_loss, nig_nll,  # noqa: E402
                             nig_reg, sure_loss)


def nig_direct(y, psi, eta, kappa, rho):
    """The paper's eq. (evi-loss) written out with math.* on Python floats."""
    theta = 2 * rho * (1 + eta)
    return (0.5 * math.log(math.pi / eta) - kappa * math.log(theta)
            + (kappa + 0.5) * math.log((y - psi) ** 2 * eta + theta)
            + math.log(math.gamma(kappa) / math.gamma(kappa + 0.5)))


def test_nig_matches_direct_formula():
    cases = [(0.1, -0.2, 0.5, 1.5, 0.3), (0.0, 0.0, 2.0, 3.0, 1.0), (-0.4, 0.45, 0.01, 1.01, 0.02),
             (0.3, 0.29, 10.0, 20.0, 5.0), (0.49, -0.49, 1e-3, 1.2, 1e-3)]
    for y, psi, eta, kappa, rho in cases:
        got = nig_nll(*(torch.tensor(v, dtype=torch.float64) for v in (y, psi, eta, kappa, rho)))
        assert abs(got.item() - nig_direct(y, psi, eta, kappa, rho)) < 1e-9, (y, psi, eta, kappa, rho)
        reg = nig_reg(*(torch.tensor(v, dtype=torch.float64) for v in (y, psi, eta, kappa)))
        assert abs(reg.item() - abs(y - psi) * (2 * eta + kappa)) < 1e-12


def test_nig_is_student_t_negative_log_likelihood():
    # Marginal of the NIG is St(y; psi, rho (1 + eta) / (eta kappa), 2 kappa).
    from torch.distributions import StudentT

    y, psi, eta, kappa, rho = 0.2, -0.1, 0.7, 2.5, 0.4
    scale = math.sqrt(rho * (1 + eta) / (eta * kappa))
    ref = -StudentT(2 * kappa, psi, scale).log_prob(torch.tensor(y, dtype=torch.float64)).item()
    got = nig_nll(*(torch.tensor(v, dtype=torch.float64) for v in (y, psi, eta, kappa, rho))).item()
    assert abs(got - ref) < 1e-6  # torch.distributions evaluates parts in float32


def test_fine_loss_mean_and_zeta():
    torch.manual_seed(0)
    m = 7
    y = torch.rand(m, 2) - 0.5
    psi = torch.rand(m, 2) - 0.5
    eta, kappa, rho = torch.rand(m, 2) + 0.1, torch.rand(m, 2) + 1.1, torch.rand(m, 2) + 0.1
    lf = fine_loss(y, psi, eta, kappa, rho, zeta=1.0)
    expect = [sum(nig_direct(*(float(t[k, a]) for t in (y, psi, eta, kappa, rho)))
                  + abs(float(y[k, a] - psi[k, a])) * (2 * float(eta[k, a]) + float(kappa[k, a]))
                  for k in range(m)) / m for a in range(2)]
    assert torch.allclose(lf, torch.tensor(expect), atol=1e-4)
    lf0 = fine_loss(y, psi, eta, kappa, rho, zeta=0.0)
    assert (lf0 < lf).all()
    assert fine_loss(y[:0], psi[:0], eta[:0], kappa[:0], rho[:0]).abs().sum() == 0


def test_gradients_finite_at_extreme_inputs():
    from sure_ref.model import bin_centres, nig_from_raw
    from sure_ref.config import tiny

    c = bin_centres(tiny())
    for scale in (0.0, 1.0, 30.0, 100.0, 1e4):
        raw = (torch.randn(64, 19) * scale).requires_grad_(True)
        raw2 = torch.cat([raw[:, :16], raw[:, 16:] - 1e4 * (scale > 100)], 1)  # softplus -> 0
        for r in (raw, raw2):
            p = nig_from_raw(r, c)
            y = torch.rand(64) - 0.5
            loss = (nig_nll(y, p["psi"], p["eta"], p["kappa"], p["rho"])
                    + nig_reg(y, p["psi"], p["eta"], p["kappa"])).mean()
            (g,) = torch.autograd.grad(loss, raw)
            assert torch.isfinite(loss), scale
            assert torch.isfinite(g).all(), scale


def test_focal_loss_direct_and_finite():
    torch.manual_seed(0)
    sim = torch.randn(2, 6, 5, dtype=torch.float64)
    gt = torch.zeros(2, 6, 5, dtype=torch.bool)
    gt[0, 1, 2] = gt[0, 3, 4] = gt[1, 0, 0] = True
    got = dual_focal_loss(sim, gt).item()
    a, g = 0.25, 2.0
    expect = 0.0
    for p in (torch.softmax(sim, 2), torch.softmax(sim, 1)):
        pos = [-a * (1 - v) ** g * math.log(v) for v in p[gt].tolist()]
        neg = [-a * v ** g * math.log(1 - v) for v in p[~gt].tolist()]
        expect += sum(pos) / len(pos) + sum(neg) / len(neg)
    assert abs(got - expect) < 1e-6
    # Extreme logits: the positive at -inf-like or the negatives saturating at p = 1.
    for s in (1e3, 1e6):
        x = (torch.randn(1, 20, 20) * s).requires_grad_(True)
        gt = torch.zeros(1, 20, 20, dtype=torch.bool)
        gt[0, torch.arange(20), torch.arange(20)] = True
        loss = dual_focal_loss(x, gt)
        (gr,) = torch.autograd.grad(loss, x)
        assert torch.isfinite(loss) and torch.isfinite(gr).all()
    # No positive at all: still finite and differentiable.
    x = torch.randn(1, 4, 4, requires_grad=True)
    dual_focal_loss(x, torch.zeros(1, 4, 4, dtype=torch.bool)).backward()
    assert torch.isfinite(x.grad).all()


def test_focal_loss_rewards_correct_similarity():
    gt = torch.eye(8, dtype=torch.bool)[None]
    good = dual_focal_loss(torch.eye(8)[None] * 10, gt)
    bad = dual_focal_loss(torch.roll(torch.eye(8), 1, 1)[None] * 10, gt)
    assert good < 0.01 * bad


def test_sure_loss_weights():
    torch.manual_seed(1)
    m = 5
    out = {"sim": torch.randn(1, 4, 4), "psi": torch.rand(m, 2) - 0.5, "eta": torch.rand(m, 2) + 0.1,
           "kappa": torch.rand(m, 2) + 1.1, "rho": torch.rand(m, 2) + 0.1}
    gt = torch.eye(4, dtype=torch.bool)[None]
    y = torch.rand(m, 2) - 0.5
    r = sure_loss(out, gt, y, LossWeights())
    assert torch.allclose(r["loss"], r["loss_c"] + 0.25 * (r["loss_fx"] + r["loss_fy"]))
