"""The SURE reference model: reparameterization, attention padding, matching, head, budgets."""

import math

import numpy as np
import pytest
import torch
import torch.nn as nn

from sure_ref.config import SureConfig, paper, tiny
from sure_ref.model import (AggregatedAttentionLayer, RepVGGBlock, bin_centres, build_model,
                            count_macs, count_parameters, measure_macs, nig_from_raw,
                            select_coarse_matches, uncertainty_filter)


def randomize_bn(model: nn.Module, seed: int = 123) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
                n = m.num_features
                m.running_mean.copy_(torch.randn(n, generator=g) * 0.3)
                m.running_var.copy_(0.3 + torch.rand(n, generator=g) * 2)
                m.weight.copy_(0.5 + torch.rand(n, generator=g))
                m.bias.copy_(torch.randn(n, generator=g) * 0.2)


def frames(h, w, seed=0, c=1):
    g = torch.Generator().manual_seed(seed)
    return (torch.randint(0, 256, (1, c, h, w), generator=g).float(),
            torch.randint(0, 256, (1, c, h, w), generator=g).float())


def rel_err(a, b):
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))


# -- RepVGG -------------------------------------------------------------------------------------


@pytest.mark.parametrize("cin,cout,stride", [(8, 8, 1), (8, 16, 2), (1, 8, 2), (16, 16, 2), (4, 8, 1)])
def test_repvgg_block_fuses_to_one_conv(cin, cout, stride):
    torch.manual_seed(cin * 100 + cout + stride)
    blk = RepVGGBlock(cin, cout, stride)
    assert (blk.rbr_identity is not None) == (cin == cout and stride == 1)
    randomize_bn(blk, seed=cin + cout)
    blk.eval()
    x = torch.randn(2, cin, 17, 22)
    with torch.no_grad():
        ref = blk(x)
        blk.fuse()
        got = blk(x)
    assert blk.is_fused and not hasattr(blk, "rbr_dense")
    assert isinstance(blk.rbr_reparam, nn.Conv2d) and blk.rbr_reparam.kernel_size == (3, 3)
    assert (got - ref).abs().max().item() < 1e-5


def test_reparameterize_whole_model_equivalent_in_eval():
    model = build_model("tiny", seed=3)
    randomize_bn(model)
    model.eval()
    a, b = frames(120, 160, seed=1)
    with torch.no_grad():
        ref = model(a, b)
        model.reparameterize()
        got = model(a, b)
    for k in ("feat_2_a", "feat_4_b", "feat_8_a", "feat_8_b", "coarse_a", "fine_b"):
        assert (got[k] - ref[k]).abs().max().item() < 1e-5 * max(1.0, ref[k].abs().max().item()), k
    assert torch.equal(got["match_i"], ref["match_i"]) and torch.equal(got["match_j"], ref["match_j"])


def mini_paper() -> SureConfig:
    """The paper config's choices (BNs in the fusion residual and head, GELU, 17 bins, cosine
    attention, top-k, bidirectional, RGB) at tiny widths, to test them cheaply."""
    return paper().replace(widths=[8, 8, 16, 32], blocks=[1, 2, 1, 2], nhead=4,
                           layer_types=["self", "cross"], c_f=32, head_hidden=32)


@pytest.mark.parametrize("cfg_fn", [tiny, mini_paper])
def test_fuse_for_export_folds_every_bn(cfg_fn):
    cfg = cfg_fn()
    model = build_model(cfg, seed=4)
    randomize_bn(model, seed=9)
    model.eval()
    a, b = frames(96, 128, seed=2, c=cfg.in_channels)
    n = 40
    pairs = (torch.zeros(n, dtype=torch.long), torch.arange(n) * 3 % 192, torch.arange(n) * 7 % 192)
    with torch.no_grad():
        ref = model(a, b, pairs=pairs)
        model.fuse_for_export()
        got = model(a, b, pairs=pairs)
    assert not any(isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)) for m in model.modules())
    for k in ("sim", "fused_a", "fine_b", "head_x", "head_y", "psi", "u_a", "u_e", "pts_b"):
        assert rel_err(got[k], ref[k]) < 1e-5, k
    # P = exp(S - lse) amplifies the rounding of S (|S| ~ 1e2): compare it in absolute terms.
    assert (got["conf"] - ref["conf"]).abs().max().item() < 1e-4


# -- shapes and frame sizes ---------------------------------------------------------------------


@pytest.mark.parametrize("w,h", [(320, 240), (160, 120), (64, 40)])
def test_frame_sizes_and_stage_shapes(w, h):
    model = build_model("tiny", seed=0).eval()
    a, b = frames(h, w)
    with torch.no_grad():
        o = model(a, b)
    cfg = model.cfg
    assert o["feat_2_a"].shape == (1, cfg.widths[1], h // 2, w // 2)
    assert o["feat_4_a"].shape == (1, cfg.widths[2], h // 4, w // 4)
    assert o["feat_8_b"].shape == (1, cfg.d_model, h // 8, w // 8)
    L = (h // 8) * (w // 8)
    assert o["conf"].shape == (1, L, L)
    for l in range(len(cfg.layer_types)):
        assert o[f"coarse_a_{l}"].shape == (1, cfg.d_model, h // 8, w // 8)
    assert torch.isfinite(o["coarse_a"]).all() and torch.isfinite(o["conf"]).all()
    # Dual softmax: every row and every column of softmax sums to one, so P <= 1 and sums <= 1.
    assert float(o["conf"].sum(dim=2).max()) <= 1 + 1e-5


@pytest.mark.parametrize("w,h", [(100, 80), (160, 124), (4, 8)])
def test_bad_frame_size_is_a_clear_error(w, h):
    model = build_model("tiny", seed=0).eval()
    with pytest.raises(ValueError, match="multiples of 8"):
        model(*frames(h, w))


def test_wrong_channel_count_is_an_error():
    model = build_model("tiny", seed=0).eval()
    with pytest.raises(ValueError, match="1-channel"):
        model(*frames(120, 160, c=3))


# -- attention: an independent loop implementation of one layer --------------------------------


def naive_layer(layer: AggregatedAttentionLayer, x: torch.Tensor, src: torch.Tensor) -> torch.Tensor:
    """docs/MODEL.md step 3 written with explicit loops (float64), batch 1."""
    x64, s64 = x[0].double(), src[0].double()
    d, H, W = x64.shape
    a = layer.agg
    hq, wq = -(-H // a), -(-W // a)
    hk, wk = -(-src.shape[2] // a), -(-src.shape[3] // a)
    wagg = layer.aggregate.weight.detach().double()[:, 0]  # [d, a, a]
    q0 = torch.zeros(hq, wq, d, dtype=torch.float64)
    for r in range(hq):
        for c in range(wq):
            for u in range(a):
                for v in range(a):
                    y, xx = r * a + u, c * a + v
                    if y < H and xx < W:
                        q0[r, c] += wagg[:, u, v] * x64[:, y, xx]
    kv0 = torch.full((hk, wk, d), -math.inf, dtype=torch.float64)
    for r in range(hk):
        for c in range(wk):
            win = s64[:, r * a:(r + 1) * a, c * a:(c + 1) * a].reshape(d, -1)
            kv0[r, c] = win.max(dim=1).values

    def ln(t, norm):
        mu = t.mean(-1, keepdim=True)
        var = ((t - mu) ** 2).mean(-1, keepdim=True)
        return (t - mu) / torch.sqrt(var + norm.eps) * norm.weight.double() + norm.bias.double()

    def lin(t, mod):
        return t @ mod.weight.detach().double().T

    q0, kv0 = ln(q0, layer.norm1), ln(kv0, layer.norm1)
    q, k, v = lin(q0, layer.q_proj), lin(kv0, layer.k_proj), lin(kv0, layer.v_proj)
    if layer.use_rope:
        def rope(t):
            out = t.clone()
            hh, ww, _ = t.shape
            for r in range(hh):
                for c in range(ww):
                    for p in range(d // 2):
                        ch = 2 * p
                        om = math.exp(-(ch // 4) * math.log(10000.0) / (d // 4))
                        ang = (r + 1) * om if (ch // 2) % 2 == 0 else (c + 1) * om
                        cs, sn = math.cos(ang), math.sin(ang)
                        if layer.rope_fp16:
                            cs, sn = float(np.float16(cs)), float(np.float16(sn))
                        out[r, c, ch] = t[r, c, ch] * cs - t[r, c, ch + 1] * sn
                        out[r, c, ch + 1] = t[r, c, ch + 1] * cs + t[r, c, ch] * sn
            return out
        q, k = rope(q), rope(k)
    q, k, v = q.reshape(-1, d), k.reshape(-1, d), v.reshape(-1, d)
    dh = d // layer.nhead
    o = torch.zeros_like(q)
    for h in range(layer.nhead):
        sl = slice(h * dh, (h + 1) * dh)
        qh, kh = q[:, sl], k[:, sl]
        if layer.attention == "cosine":
            qh = qh / qh.norm(dim=1, keepdim=True)
            kh = kh / kh.norm(dim=1, keepdim=True)
            logits = layer.cosine_scale * qh @ kh.T
        else:
            logits = qh @ kh.T / math.sqrt(dh)
        o[:, sl] = torch.softmax(logits, dim=1) @ v[:, sl]
    m = lin(o, layer.merge).reshape(hq, wq, d)
    up = torch.zeros(H, W, d, dtype=torch.float64)
    for y in range(H):
        sy = max((y + 0.5) / a - 0.5, 0.0)
        y0 = int(math.floor(sy)); y1 = min(y0 + 1, hq - 1); ly = sy - y0
        for xx in range(W):
            sx = max((xx + 0.5) / a - 0.5, 0.0)
            x0 = int(math.floor(sx)); x1 = min(x0 + 1, wq - 1); lx = sx - x0
            up[y, xx] = ((1 - ly) * ((1 - lx) * m[y0, x0] + lx * m[y0, x1])
                         + ly * ((1 - lx) * m[y1, x0] + lx * m[y1, x1]))
    xt = x64.permute(1, 2, 0)
    hcat = torch.cat([xt, up], dim=-1)
    w1, w2 = layer.mlp[0].weight.detach().double(), layer.mlp[2].weight.detach().double()
    z = hcat @ w1.T
    z = torch.where(z > 0, z, z * layer.mlp[1].negative_slope)
    z = ln(z @ w2.T, layer.norm2)
    return (xt + z).permute(2, 0, 1)[None]


@pytest.mark.parametrize("grid", [(15, 20), (30, 40), (8, 8), (5, 7)])
@pytest.mark.parametrize("rope,attention,fp16", [(True, "softmax", False), (False, "softmax", False),
                                                  (True, "cosine", True)])
def test_attention_layer_matches_loop_reference(grid, rope, attention, fp16):
    cfg = tiny().replace(attention=attention, rope_fp16=fp16)
    torch.manual_seed(grid[0] * 31 + grid[1])
    layer = AggregatedAttentionLayer(cfg, use_rope=rope)
    with torch.no_grad():
        for p in layer.parameters():
            p.copy_(torch.randn_like(p) * (0.3 if p.dim() > 1 else 1.0))
    x = torch.randn(1, cfg.d_model, *grid)
    s = torch.randn(1, cfg.d_model, *grid)
    with torch.no_grad():
        got = layer(x, s)
    ref = naive_layer(layer, x, s)
    assert got.shape == x.shape
    assert (got.double() - ref).abs().max().item() < 2e-4 * max(1.0, ref.abs().max().item())


def test_cross_layers_update_sequentially():
    """B's cross update reads the already updated A (E-LoFTR's order)."""
    model = build_model(tiny().replace(layer_types=["cross"]), seed=5).eval()
    a, b = torch.randn(1, 32, 15, 20), torch.randn(1, 32, 15, 20)
    with torch.no_grad():
        na, nb, _ = model.coarse(a, b)
        layer = model.coarse.layers[0]
        assert torch.allclose(na, layer(a, b))
        assert torch.allclose(nb, layer(b, na))
        assert not torch.allclose(nb, layer(b, a))


# -- coarse matching ----------------------------------------------------------------------------


def test_mnn_selection_on_a_hand_made_matrix():
    cfg = tiny().replace(border_rm=1, tau_c=0.2)
    g = (4, 4)  # 16 cells; the border leaves cells 5, 6, 9, 10
    conf = torch.full((1, 16, 16), 0.01)
    conf[0, 5, 6] = 0.9  # mutual, inside: kept
    conf[0, 6, 5] = 0.5  # mutual, inside: kept
    conf[0, 9, 10] = 0.15  # mutual but below tau_c
    conf[0, 10, 9] = 0.6
    conf[0, 1, 9] = 0.7  # A cell 1 is on the border; it also steals column 9 from row 10
    conf[0, 0, 0] = 0.95  # border on both sides
    b, i, j = select_coarse_matches(conf, g, g, cfg)
    assert i.tolist() == [5, 6] and j.tolist() == [6, 5] and b.tolist() == [0, 0]
    cfg0 = cfg.replace(border_rm=0)
    _, i0, j0 = select_coarse_matches(conf, g, g, cfg0)
    assert list(zip(i0.tolist(), j0.tolist())) == [(0, 0), (1, 9), (5, 6), (6, 5)]


def test_the_coarse_threshold_falls_with_the_grid_above_tau_c_cells():
    from sure_ref.model import coarse_threshold
    cfg = tiny().replace(tau_c=0.2, tau_c_cells=4, border_rm=0)
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    assert coarse_threshold(cfg, 4) == coarse_threshold(cfg, 1) == f32(0.2)
    assert coarse_threshold(cfg, 8) == f32(f32(0.2) / 4)  # sure-core: f64 product, one rounding
    assert coarse_threshold(cfg, 7) == f32(f32(0.2) * (4 / 7) * (4 / 7))
    assert coarse_threshold(cfg.replace(tau_c_cells=0), 10 ** 6) == f32(0.2)
    # On a 4x4 grid (16 cells) the rule (0.2 / 16) admits a 0.1 match that a fixed 0.2 drops.
    conf = torch.full((1, 16, 16), 0.01)
    conf[0, 5, 6], conf[0, 9, 10] = 0.9, 0.1
    _, i, _ = select_coarse_matches(conf, (4, 4), (4, 4), cfg)
    assert i.tolist() == [5, 9]
    _, i, _ = select_coarse_matches(conf, (4, 4), (4, 4), cfg.replace(tau_c_cells=0))
    assert i.tolist() == [5]


def test_topk_selection_keeps_the_best_rows():
    cfg = tiny().replace(match_mode="topk", topk_ratio=0.125, border_rm=0, tau_c=0.2)  # k = 2 of 16
    conf = torch.full((1, 16, 16), 0.01)
    conf[0, 3, 4], conf[0, 7, 4], conf[0, 12, 1], conf[0, 2, 2] = 0.8, 0.9, 0.5, 0.3
    _, i, j = select_coarse_matches(conf, (4, 4), (4, 4), cfg)
    assert i.tolist() == [3, 7] and j.tolist() == [4, 4]  # not mutual for row 3, top-k keeps it


# -- head and filter ----------------------------------------------------------------------------


def test_nig_from_raw_formulas():
    cfg = tiny()
    raw = torch.randn(50, cfg.n_bins + 3, dtype=torch.float64) * 3
    raw[0, cfg.n_bins:] = torch.tensor([25.0, -30.0, 21.0], dtype=torch.float64)
    c = bin_centres(cfg).double()
    r = nig_from_raw(raw, c)
    for m in range(50):
        logits = raw[m, :cfg.n_bins].tolist()
        mx = max(logits)
        e = [math.exp(v - mx) for v in logits]
        psi = sum(ei * (-0.5 + (k + 0.5) / cfg.n_bins) for k, ei in enumerate(e)) / sum(e)

        def sp(v):
            return v if v > 20 else math.log1p(math.exp(v))
        # kappa - 1 is softplus(raw) exactly; (1 + softplus) - 1 would cancel at raw = -30.
        eta, kappa_m1, rho = sp(raw[m, 16].item()), sp(raw[m, 17].item()), sp(raw[m, 18].item())
        assert abs(r["psi"][m].item() - psi) < 1e-12
        assert abs(r["eta"][m].item() - eta) < 1e-12 * max(1, eta)
        assert abs(r["kappa"][m].item() - (1 + kappa_m1)) < 1e-12 * (1 + kappa_m1)
        assert abs(r["u_a"][m].item() - rho / kappa_m1) < 1e-9 * max(1, rho / kappa_m1)
        assert abs(r["u_e"][m].item() - rho / (eta * kappa_m1)) < 1e-9 * max(1, rho / (eta * kappa_m1))
    assert (r["psi"].abs() <= 0.5).all()


def test_nig_uncertainties_stay_finite_when_kappa_rounds_to_one():
    """A trained head drives kappa to 1 (tiny-v1: 1 + softplus(raw) == 1 in f32 for raw < -17);
    u_a and u_e must stay finite there, or the quantile filter keeps nothing."""
    cfg = tiny()
    raw = torch.zeros(3, cfg.n_bins + 3, dtype=torch.float32)
    raw[:, cfg.n_bins + 1] = torch.tensor([-18.0, -25.0, -40.0])
    r = nig_from_raw(raw, bin_centres(cfg))
    assert torch.isfinite(r["u_a"]).all() and torch.isfinite(r["u_e"]).all()
    assert (r["kappa"] == 1.0).all()  # the case that used to divide by zero


def test_bin_centres_layouts():
    assert torch.allclose(bin_centres(tiny()), torch.tensor([-0.5 + (k + 0.5) / 16 for k in range(16)]))
    p = bin_centres(paper())
    assert p.shape == (17,) and p[0].item() == -0.5 and p[-1].item() == 0.5 and abs(p[8].item()) < 1e-7


def test_uncertainty_filter_matches_numpy_quantiles():
    g = np.random.default_rng(0)
    ua, ue = g.exponential(size=101), g.exponential(size=101)
    b = np.r_[np.zeros(60, dtype=np.int64), np.ones(41, dtype=np.int64)]
    keep = uncertainty_filter(torch.from_numpy(ua).float(), torch.from_numpy(ue).float(), torch.from_numpy(b), 2,
                              0.95, 0.9).numpy()
    ua32, ue32 = ua.astype(np.float32).astype(np.float64), ue.astype(np.float32).astype(np.float64)
    exp = np.zeros(101, dtype=bool)
    for bi in (0, 1):
        s = b == bi
        exp[s] = (ua32[s] <= np.quantile(ua32[s], 0.95)) & (ue32[s] <= np.quantile(ue32[s], 0.9))
    assert (keep == exp).all() and 0 < keep.sum() < 101


def test_head_runs_on_given_pairs_and_outputs_points():
    model = build_model("tiny", seed=1).eval()
    a, b = frames(120, 160, seed=4)
    pairs = (torch.zeros(3, dtype=torch.long), torch.tensor([0, 21, 299]), torch.tensor([5, 21, 0]))
    with torch.no_grad():
        o = model(a, b, pairs=pairs)
    assert o["head_x"].shape == (3, 19) and o["psi"].shape == (3, 2)
    v = torch.cat([o["fine_a"][0].flatten(1)[:, 21], o["fine_b"][0].flatten(1)[:, 21]])
    assert torch.allclose(o["head_in"][1], v)
    assert torch.allclose(o["pts_a"][2], torch.tensor([8 * 19.5, 8 * 14.5]))
    assert torch.allclose(o["pts_b"][0], torch.tensor([8 * 5.5, 4.0]) + 8 * o["psi"][0])


def test_bidirectional_head_doubles_the_rows():
    model = build_model(mini_paper(), seed=2).eval()
    a, b = frames(96, 128, seed=3, c=3)
    pairs = (torch.zeros(4, dtype=torch.long), torch.tensor([10, 20, 30, 40]), torch.tensor([11, 21, 31, 41]))
    with torch.no_grad():
        o = model(a, b, pairs=pairs)
    assert o["psi"].shape == (8, 2) and o["pts_a"].shape == (8, 2)
    c = model.cfg.c_f
    assert torch.allclose(o["head_in"][4:, :c], o["head_in"][:4, c:])
    # The forward rows refine B, the backward rows refine A.
    assert torch.allclose(o["pts_a"][0], torch.tensor([8 * 10.5, 8 * 0.5]))
    assert torch.allclose(o["pts_b"][4], torch.tensor([8 * 11.5, 8 * 0.5]))


# -- budgets and the MAC counter ----------------------------------------------------------------


def test_tiny_budget():
    model = build_model("tiny", seed=0)
    assert count_parameters(model) <= 300_000
    model.fuse_for_export()
    r = measure_macs(model, 240, 320)
    assert r["total"] <= 300_000_000, r
    assert r["attention"] > 0 and r["similarity"] == 1200 * 1200 * 32


def test_mac_counter_counts_what_it_should():
    conv = nn.Sequential(nn.Conv2d(3, 5, 3, stride=2, padding=1), nn.Conv2d(5, 5, 3, padding=1, groups=5))
    lin = nn.Linear(7, 4)
    with count_macs(conv) as c1:
        conv(torch.zeros(1, 3, 10, 12))
    assert c1["conv"] == 5 * 5 * 6 * 3 * 9 + 5 * 5 * 6 * 1 * 9
    with count_macs(lin) as c2:
        lin(torch.zeros(6, 7))
    assert c2["linear"] == 6 * 4 * 7


def test_uncertainty_filter_drops_non_finite_alone():
    """inf / NaN uncertainties are dropped on their own; the finite matches keep their quantile."""
    inf, nan = float("inf"), float("nan")
    ua = torch.tensor([1.0, inf, 2.0, 3.0, inf, 4.0])
    ue = torch.tensor([1.0, 2.0, nan, 3.0, inf, 4.0])
    keep = uncertainty_filter(ua, ue, torch.zeros(6, dtype=torch.long), 1, 1.0, 1.0)
    assert keep.tolist() == [True, False, False, True, False, True]
    keep = uncertainty_filter(ua, ue, torch.zeros(6, dtype=torch.long), 1, 0.5, 0.5)
    # finite matches 1, 3, 4: the median is 3, so 1 and 3 stay.
    assert keep.tolist() == [True, False, False, True, False, False]


def test_conv_fusion_from_avg_checkpoint_is_the_same_function():
    from sure_ref.model import expand_avg_fusion
    avg = build_model(tiny(), seed=3).eval()
    conv = build_model(tiny().replace(fusion_pool="conv"), seed=4).eval()
    assert conv.fusion.proj2.weight.shape[-2:] == (4, 4) and conv.fusion.proj4.weight.shape[-2:] == (2, 2)
    conv.load_state_dict(expand_avg_fusion(avg.state_dict(), conv.cfg))
    g = torch.Generator().manual_seed(0)
    a = torch.rand(1, 1, 96, 128, generator=g) * 255
    b = torch.rand(1, 1, 96, 128, generator=g) * 255
    with torch.no_grad():
        o1, o2 = avg(a, b), conv(a, b)
    for k in ("fused_a", "fine_a", "fine_b", "psi", "u_a"):
        torch.testing.assert_close(o1[k], o2[k], rtol=1e-5, atol=1e-5)
    # The expanded taps are free parameters: a perturbed one changes the output.
    with torch.no_grad():
        conv.fusion.proj2.weight[:, :, 0, 0] += 0.5
        assert (conv(a, b)["fine_a"] - o1["fine_a"]).abs().max() > 1e-3
    # avg configs are untouched; conv needs the paper's residual path.
    assert expand_avg_fusion(avg.state_dict(), tiny()).keys() == avg.state_dict().keys()
    with pytest.raises(ValueError):
        tiny().replace(fusion_pool="conv", residual_bn_relu=True)
    with pytest.raises(ValueError):
        tiny().replace(fusion_pool="max")
