"""export.py: names and shapes of the weights file, round trip, and the committed goldens."""

import hashlib
import json
import re

import numpy as np
import pytest
import torch
from safetensors import safe_open

import export
from sure_ref.config import SureConfig, tiny
from sure_ref.model import build_model
from sure_ref.synthetic import coarse_targets, synthetic_pair

from test_model import mini_paper, randomize_bn


def expected_shapes(cfg: SureConfig):
    """docs/MODEL.md's name scheme, written independently of export.py."""
    d, cf, N = cfg.d_model, cfg.c_f, cfg.n_bins
    shapes = {}
    cin = cfg.in_channels
    for s in range(4):
        for b in range(cfg.blocks[s]):
            shapes[f"backbone.stage{s}.{b}.weight"] = (cfg.widths[s], cin, 3, 3)
            shapes[f"backbone.stage{s}.{b}.bias"] = (cfg.widths[s],)
            cin = cfg.widths[s]
    for l in range(len(cfg.layer_types)):
        p = f"coarse.layers.{l}"
        shapes[f"{p}.aggregate.weight"] = (d, 1, cfg.agg_size, cfg.agg_size)
        for n in ("q_proj", "k_proj", "v_proj", "merge"):
            shapes[f"{p}.{n}.weight"] = (d, d)
        shapes[f"{p}.mlp.0.weight"] = (2 * d, 2 * d)
        shapes[f"{p}.mlp.2.weight"] = (d, 2 * d)
        for n in ("norm1", "norm2"):
            shapes[f"{p}.{n}.weight"] = (d,)
            shapes[f"{p}.{n}.bias"] = (d,)
    c2, c4, c8 = cfg.widths[1], cfg.widths[2], cfg.widths[3]
    for n, c in (("proj2", c2), ("proj4", c4), ("proj8", c8), ("merge", 3 * cf), ("residual", c2)):
        shapes[f"fusion.{n}.weight"] = (cf, c)
        shapes[f"fusion.{n}.bias"] = (cf,)
    for a in ("x", "y"):
        shapes[f"head.{a}.0.weight"] = (cfg.head_hidden, 2 * cf)
        shapes[f"head.{a}.0.bias"] = (cfg.head_hidden,)
        shapes[f"head.{a}.1.weight"] = (N + 3, cfg.head_hidden)
        shapes[f"head.{a}.1.bias"] = (N + 3,)
    if cfg.head_type == "authors":
        for name, c in (("query", cf), ("reference", cf), ("merge", 2 * cf)):
            for n in range(2):
                shapes[f"head.{name}.{n}.weight"] = (c, c)
                shapes[f"head.{name}.{n}.bias"] = (c,)
    return shapes


@pytest.mark.parametrize("cfg_fn", [tiny, mini_paper])
def test_weights_file_names_shapes_metadata(tmp_path, cfg_fn):
    cfg = cfg_fn()
    model = build_model(cfg, seed=7)
    path = tmp_path / "w.safetensors"
    export.save_weights(model, str(path))
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        got = {k: tuple(f.get_tensor(k).shape) for k in f.keys()}
        dtypes = {f.get_tensor(k).dtype for k in f.keys()}
    assert got == expected_shapes(cfg)
    assert dtypes == {torch.float32}
    assert meta["format"] == "sure-f32-v1"
    assert SureConfig.from_json(meta["config"]) == cfg
    assert set(json.loads(meta["config"])) >= {"widths", "blocks", "d_model", "nhead", "tau", "tau_c", "n_bins"}


@pytest.mark.parametrize("cfg_fn", [tiny, mini_paper])
def test_export_round_trip(tmp_path, cfg_fn):
    cfg = cfg_fn()
    model = build_model(cfg, seed=8)
    randomize_bn(model, seed=3)
    model.eval()
    path = tmp_path / "w.safetensors"
    export.save_weights(model, str(path))
    back = export.load_exported(str(path))
    assert back.is_fused
    g = torch.Generator().manual_seed(5)
    a = torch.randint(0, 256, (1, cfg.in_channels, 96, 128), generator=g).float()
    b = torch.randint(0, 256, (1, cfg.in_channels, 96, 128), generator=g).float()
    pairs = (torch.zeros(20, dtype=torch.long), torch.arange(20) * 5, torch.arange(20) * 5 + 1)
    with torch.no_grad():
        ref = model(a, b, pairs=pairs)  # the multi-branch model with BNs
        got = back(a, b, pairs=pairs)
    for k in ("feat_2_a", "feat_8_b", "coarse_a", "coarse_b", "sim", "fine_a", "head_x", "psi", "u_a", "u_e"):
        # Random weights can drive softplus(eta) to 0 and u_e to inf: the same entries must be.
        fin = torch.isfinite(ref[k])
        assert torch.equal(fin, torch.isfinite(got[k])), k
        r, g_ = ref[k][fin], got[k][fin]
        if k in ("u_a", "u_e"):
            # Uncertainties span many decades (rho / softplus(raw) with raw << 0 on random
            # weights): compare them relatively, entry by entry, in the log domain, where a
            # head-output difference d moves ln u by at most about d.
            err = (g_.log() - r.log()).abs().max().item()
            assert err <= 1e-4, (k, err)
            continue
        err = (g_ - r).abs().max().item()
        assert err <= 1e-5 * max(1.0, r.abs().max().item()), (k, err)


def test_load_exported_rejects_bad_files(tmp_path):
    from safetensors.torch import save_file
    model = build_model("tiny", seed=1)
    good = tmp_path / "good.safetensors"
    tensors = export.save_weights(model, str(good))
    meta = {"config": model.cfg.to_json(), "format": "sure-f32-v1"}
    bad = dict(tensors)
    bad.pop("head.x.1.bias")
    save_file(bad, str(tmp_path / "missing.safetensors"), metadata=meta)
    with pytest.raises(ValueError, match="missing"):
        export.load_exported(str(tmp_path / "missing.safetensors"))
    bad = dict(tensors)
    bad["fusion.merge.weight"] = torch.zeros(3, 3)
    save_file(bad, str(tmp_path / "shape.safetensors"), metadata=meta)
    with pytest.raises(ValueError, match="shape"):
        export.load_exported(str(tmp_path / "shape.safetensors"))
    save_file(tensors, str(tmp_path / "fmt.safetensors"), metadata={"config": meta["config"], "format": "other"})
    with pytest.raises(ValueError, match="format"):
        export.load_exported(str(tmp_path / "fmt.safetensors"))


def test_synthetic_pair_is_deterministic_and_exact():
    p1, p2 = synthetic_pair(11, 160, 120), synthetic_pair(11, 160, 120)
    assert np.array_equal(p1.frame_a, p2.frame_a) and np.array_equal(p1.frame_b, p2.frame_b)
    assert not np.array_equal(p1.frame_a, synthetic_pair(12, 160, 120).frame_a)
    assert p1.frame_a.std() > 20
    # B is A seen through H: sampling A at H^-1 of B's pixel centres reproduces B (up to the
    # bilinear resampling error of a smooth texture).
    import cv2
    warped = cv2.warpPerspective(p1.frame_a.astype(np.float32), p1.homography, (160, 120),
                                 flags=cv2.INTER_LINEAR, borderValue=-1)
    inside = warped >= 0
    inside[:4], inside[-4:], inside[:, :4], inside[:, -4:] = False, False, False, False
    err = np.abs(warped - p1.frame_b.astype(np.float32))[inside]
    assert inside.mean() > 0.7 and np.median(err) < 6.0
    j, off = coarse_targets(p1.homography, 160, 120)
    assert (j >= 0).mean() > 0.8 and np.all(np.abs(off[j >= 0]) <= 0.5 + 1e-9)


GOLDEN_SIZES = ["160x120", "320x240"]


def _load(path):
    with safe_open(str(path), framework="pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}, f.metadata()


@pytest.mark.parametrize("size", GOLDEN_SIZES)
def test_committed_goldens_reproduce(golden_dir, size):
    wpath = golden_dir / "tiny_random.safetensors"
    gold, meta = _load(golden_dir / f"tiny_random_golden_{size}.safetensors")
    assert meta["format"] == "sure-golden-v1"
    assert meta["weights_sha256"] == hashlib.sha256(wpath.read_bytes()).hexdigest()
    model = export.load_exported(str(wpath))
    assert SureConfig.from_json(meta["config"]) == model.cfg
    w, h = (int(v) for v in size.split("x"))
    assert tuple(gold["frame_a"].shape) == (h, w) and gold["frame_a"].dtype == torch.uint8
    got, info = export.golden_tensors(model, gold["frame_a"].numpy(), gold["frame_b"].numpy())
    assert set(got) == set(gold)
    ref_info = json.loads(meta["info"])
    assert set(info) == set(ref_info)
    for k, v in ref_info.items():
        assert info[k] == v if isinstance(v, int) else abs(info[k] - v) < 1e-5, k
    # A meaningful match set: the golden pair is matched, and mostly correctly.
    assert info["n_coarse_matches"] >= 100
    hom = np.array(json.loads(meta["homography_a_to_b"]))
    j_gt, _ = coarse_targets(hom, w, h)
    mi, mj = gold["match_i"].numpy(), gold["match_j"].numpy()
    assert (j_gt[mi] == mj).mean() > 0.8
    for k, ref in gold.items():
        g = got[k]
        assert g.shape == ref.shape and g.dtype == ref.dtype, k
        if ref.dtype in (torch.int32, torch.uint8):
            assert torch.equal(g, ref), k
        else:
            tol = 1e-4 * max(1.0, ref.abs().max().item()) if ref.numel() else 0
            assert (g - ref).abs().max().item() <= tol if ref.numel() else True, k
    # Reconstruct P from the stored statistics and the last coarse layer (docs in the README).
    last = max(int(m.group(1)) for k in gold if (m := re.match(r"coarse_a_(\d+)$", k)))
    fa = gold[f"coarse_a_{last}"].flatten(1).T
    fb = gold[f"coarse_b_{last}"].flatten(1).T
    s = (fa / fa.shape[1] ** 0.5) @ (fb / fb.shape[1] ** 0.5).T / model.cfg.tau
    p = torch.exp(s[mi, mj] - gold["sim_col_lse"][mj]) * torch.exp(s[mi, mj] - gold["sim_row_lse"][mi])
    assert torch.allclose(p, gold["match_conf"], atol=1e-5)


def test_weights_inference_only_overrides(tmp_path):
    import json

    import torch
    from safetensors import safe_open
    model = build_model(tiny(), seed=0)
    ck = tmp_path / "ck.pt"
    torch.save({"model": model.state_dict(), "config": model.cfg.to_json()}, ck)
    out = tmp_path / "w.safetensors"
    export.main(["weights", "--checkpoint", str(ck), "--out", str(out), "--tau-c", "0.3",
                 "--set", "quantile_a=1", "--set", "border_rm=2"])
    with safe_open(str(out), "pt") as f:
        cfg = json.loads(f.metadata()["config"])
    assert (cfg["tau_c"], cfg["quantile_a"], cfg["quantile_e"], cfg["border_rm"]) == (0.3, 1.0, 0.95, 2)
    # A field the weights depend on cannot be overridden.
    with pytest.raises(SystemExit, match="cannot override"):
        export.main(["weights", "--checkpoint", str(ck), "--out", str(out), "--set", "c_f=16"])
