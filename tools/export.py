#!/usr/bin/env python3
"""Export a SURE model: fused, BN-folded weights (safetensors) and per-stage golden vectors.

Weights file (`docs/MODEL.md` names): every RepVGG block fused into one 3x3 conv with bias,
every BatchNorm folded, 1x1 convs stored as `[C_out, C_in]`, f32, metadata
`{"config": <SureConfig JSON>, "format": "sure-f32-v1"}`.

Golden file (one per input pair, `sure-golden-v1`): the two input frames (u8 `[H, W]`) and the
output of every stage of the fused model on them, batch dimension dropped, f32 unless noted
(indices i32, flags u8). The metadata says where it came from (version, seeds, homography,
torch/numpy versions, git commit, command, weights sha256).

Examples (from the repository root):

    # the committed random-weight goldens (random init + a short deterministic fit so that the
    # synthetic pairs have coarse matches)
    tools/.venv/bin/python tools/export.py golden --out-dir tests/golden --name tiny_random
    # a trained checkpoint
    tools/.venv/bin/python tools/export.py weights --checkpoint runs/x/last.pt --out model.safetensors
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import subprocess
import sys
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from safetensors import safe_open  # noqa: E402
from safetensors.torch import save_file  # noqa: E402

from sure_ref.config import SureConfig, get_config  # noqa: E402
from sure_ref.model import SureModel, build_model  # noqa: E402
from sure_ref.synthetic import coarse_targets, synthetic_pair  # noqa: E402

WEIGHTS_FORMAT = "sure-f32-v1"
GOLDEN_FORMAT = "sure-golden-v1"
GOLDEN_VERSION = 1

# ----------------------------------------------------------------------------------------------
# Weights
# ----------------------------------------------------------------------------------------------


def fused_copy(model: SureModel) -> SureModel:
    """A deep copy in eval mode with RepVGG fused and every BN folded."""
    m = copy.deepcopy(model).cpu()
    return m.fuse_for_export()


def _mat(w: torch.Tensor) -> torch.Tensor:
    """1x1 conv `[C_out, C_in, 1, 1]` -> `[C_out, C_in]`."""
    return w.reshape(w.shape[0], w.shape[1]).contiguous()


def export_tensors(model: SureModel) -> Dict[str, torch.Tensor]:
    """The exported name -> tensor map of a fused model (see docs/MODEL.md)."""
    if not model.is_fused:
        raise ValueError("export_tensors needs a fused model (call fuse_for_export first)")
    if any(isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)) for m in model.modules()):
        raise ValueError("export_tensors needs every BN folded (call fuse_for_export first)")
    out = {}
    for k, v in _named_targets(model).items():
        v = v.detach().float()
        if k.startswith("fusion.") and v.dim() == 4:
            v = _mat(v)
        out[k] = v.contiguous().clone()
    return out


def save_weights(model: SureModel, path: str) -> Dict[str, torch.Tensor]:
    """Fuse a copy of `model` and write its weights; returns the written tensors."""
    fused = fused_copy(model) if not _fully_folded(model) else model
    tensors = export_tensors(fused)
    save_file(tensors, path, metadata={"config": model.cfg.to_json(), "format": WEIGHTS_FORMAT})
    return tensors


def _fully_folded(model: SureModel) -> bool:
    try:
        export_tensors(model)
        return True
    except ValueError:
        return False


def load_exported(path: str) -> SureModel:
    """Rebuild a fused model from an exported weights file (strict: names and shapes)."""
    with safe_open(path, framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get("format") != WEIGHTS_FORMAT:
            raise ValueError(f"{path}: format {meta.get('format')!r}, expected {WEIGHTS_FORMAT!r}")
        cfg = SureConfig.from_json(meta["config"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    model = build_model(cfg, seed=0).fuse_for_export()
    targets = {k: v for k, v in _named_targets(model).items()}
    missing = sorted(set(targets) - set(tensors))
    extra = sorted(set(tensors) - set(targets))
    if missing or extra:
        raise ValueError(f"{path}: missing {missing[:5]}, unexpected {extra[:5]}")
    with torch.no_grad():
        for k, param in targets.items():
            v = tensors[k]
            if v.numel() != param.numel() or (v.dim() == param.dim() and tuple(v.shape) != tuple(param.shape)):
                raise ValueError(f"{path}: {k} has shape {tuple(v.shape)}, expected {tuple(param.shape)}")
            param.copy_(v.reshape(param.shape))
    return model


def _named_targets(model: SureModel) -> Dict[str, torch.nn.Parameter]:
    """Exported name -> the live parameter of a fused model (inverse of `export_tensors`)."""
    t: Dict[str, torch.nn.Parameter] = {}
    for s, stage in enumerate(model.backbone.stages()):
        for b, block in enumerate(stage):
            t[f"backbone.stage{s}.{b}.weight"] = block.rbr_reparam.weight
            t[f"backbone.stage{s}.{b}.bias"] = block.rbr_reparam.bias
    for l, layer in enumerate(model.coarse.layers):
        p = f"coarse.layers.{l}"
        if isinstance(layer.aggregate, torch.nn.Conv2d):
            t[f"{p}.aggregate.weight"] = layer.aggregate.weight
        for n in ("q_proj", "k_proj", "v_proj", "merge"):
            t[f"{p}.{n}.weight"] = getattr(layer, n).weight
        t[f"{p}.mlp.0.weight"] = layer.mlp[0].weight
        t[f"{p}.mlp.2.weight"] = layer.mlp[2].weight
        for n in ("norm1", "norm2"):
            t[f"{p}.{n}.weight"] = getattr(layer, n).weight
            t[f"{p}.{n}.bias"] = getattr(layer, n).bias
    for n in ("proj2", "proj4", "proj8", "merge", "residual"):
        conv = getattr(model.fusion, n)
        t[f"fusion.{n}.weight"] = conv.weight
        t[f"fusion.{n}.bias"] = conv.bias
    head = model.head
    for axis in ("x", "y"):
        h = getattr(head, axis)
        fc0 = h.fc0.c if model.cfg.head_type == "authors" else h.fc0
        t[f"head.{axis}.0.weight"], t[f"head.{axis}.0.bias"] = fc0.weight, fc0.bias
        t[f"head.{axis}.1.weight"], t[f"head.{axis}.1.bias"] = h.fc1.weight, h.fc1.bias
    if model.cfg.head_type == "authors":
        for name in ("query", "reference", "merge"):
            for n, m in enumerate(getattr(head, name)):
                t[f"head.{name}.{n}.weight"], t[f"head.{name}.{n}.bias"] = m.c.weight, m.c.bias
    return t


INFERENCE_ONLY = ("tau_c", "tau_c_cells", "quantile_a", "quantile_e", "border_rm")


def load_checkpoint(path: str, cfg_name: Optional[str], overrides: Optional[dict] = None) -> SureModel:
    """A training checkpoint: a state_dict, or a dict with `model` / `state_dict` and optionally
    `config` (a SureConfig dict or JSON). `overrides` replaces config fields that only steer
    inference (`INFERENCE_ONLY`: the coarse threshold, the filter quantiles, the border), which
    the weights do not depend on."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    cfg = None
    sd = ck
    if isinstance(ck, dict):
        for key in ("model", "state_dict", "model_state"):
            if key in ck and isinstance(ck[key], dict):
                sd = ck[key]
                break
        c = ck.get("config")
        if isinstance(c, str):
            cfg = SureConfig.from_json(c)
        elif isinstance(c, dict):
            cfg = SureConfig.from_dict(c)
        elif isinstance(c, SureConfig):
            cfg = c
    if cfg is None:
        if cfg_name is None:
            raise ValueError(f"{path} has no config; pass --config")
        cfg = get_config(cfg_name)
    if overrides:
        bad = sorted(set(overrides) - set(INFERENCE_ONLY))
        if bad:
            raise ValueError(f"cannot override {bad}: only {INFERENCE_ONLY} leave the weights valid")
        cfg = cfg.replace(**overrides)
    sd = {k[len("module."):] if k.startswith("module.") else k: v for k, v in sd.items()}
    model = build_model(cfg)
    model.load_state_dict(sd, strict=True)
    return model.eval()


# ----------------------------------------------------------------------------------------------
# Golden vectors
# ----------------------------------------------------------------------------------------------

# Stages written in full at every size, and those written only when the pair is small (so that
# the committed goldens stay under 2 MB; the 160x120 golden has every stage, the 320x240 one
# the last coarse layer, the coarse statistics and everything per match but head_in).
# The last coarse layer's output (`coarse_{a,b}_{L-1}`) is the coarse feature of the matching.
# B's F(1/2) and F(1/4) are left out (the same backbone as A; feat_8_b checks B's path).
ALWAYS: List[str] = []
SMALL_ONLY = ["feat_2_a", "feat_4_a", "feat_8_a", "feat_8_b", "fused_a", "fused_b", "fine_a", "fine_b"]
SMALL_PIXELS = 160 * 120


def golden_tensors(model: SureModel, frame_a: np.ndarray, frame_b: np.ndarray) -> Tuple[Dict[str, torch.Tensor], dict]:
    """Run the fused `model` on one u8 pair and collect every stage (batch dim dropped)."""
    h, w = frame_a.shape
    small = h * w <= SMALL_PIXELS
    a = torch.from_numpy(frame_a.copy())[None, None].float()
    b = torch.from_numpy(frame_b.copy())[None, None].float()
    model.eval()
    with torch.no_grad():
        o = model(a, b)
    t: Dict[str, torch.Tensor] = {
        "frame_a": torch.from_numpy(frame_a.copy()), "frame_b": torch.from_numpy(frame_b.copy()),
    }
    names = ALWAYS + (SMALL_ONLY if small else [])
    n_layers = len(model.coarse.layers)
    for l in range(n_layers):
        if small or l == n_layers - 1:
            names += [f"coarse_a_{l}", f"coarse_b_{l}"]
    for n in names:
        t[n] = o[n][0]
    sim, conf = o["sim"][0], o["conf"][0]
    t["sim_row_lse"] = torch.logsumexp(sim, dim=1)  # [L]: ln sum_j exp S[i, j]
    t["sim_col_lse"] = torch.logsumexp(sim, dim=0)  # [S]: ln sum_i exp S[i, j]
    rmax, rarg = conf.max(dim=1)
    cmax, carg = conf.max(dim=0)
    t["conf_row_max"], t["conf_row_argmax"] = rmax, rarg.int()
    t["conf_col_max"], t["conf_col_argmax"] = cmax, carg.int()
    if small:
        t["head_in"] = o["head_in"]
    t["match_i"], t["match_j"], t["match_conf"] = o["match_i"].int(), o["match_j"].int(), o["match_conf"]
    for n in ("head_x", "head_y", "psi", "eta", "kappa", "rho", "u_a", "u_e", "pts_a", "pts_b", "pts_conf"):
        t[n] = o[n]
    t["keep"] = o["keep"].to(torch.uint8)
    k = o["keep"]
    t["final_i"], t["final_j"] = o["head_i"][k].int(), o["head_j"][k].int()
    for n in ("pts_a", "pts_b", "pts_conf", "u_a", "u_e"):
        t[f"final_{n}"] = o[n][k]
    t = {n: v.detach().contiguous().clone() for n, v in t.items()}

    # Decision margins: how close the match set is to flipping under small numeric changes.
    cand = (conf.argmax(dim=0)[conf.argmax(dim=1)] == torch.arange(conf.shape[0]))
    rm = rmax[cand]
    margin_tau = float((rm - model.cfg.tau_c).abs().min()) if rm.numel() else float("nan")
    top2 = torch.topk(conf, 2, dim=1).values
    gap = (top2[:, 0] - top2[:, 1])[o["match_i"]]
    info = {
        "n_coarse_matches": int(o["match_i"].numel()),
        "n_final_matches": int(k.sum()),
        "min_abs_rowmax_minus_tau_c_over_mutual": margin_tau,
        "min_top2_gap_over_matched_rows": float(gap.min()) if gap.numel() else float("nan"),
    }
    return t, info


def _git_commit() -> str:
    try:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        c = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--", "tools"], capture_output=True, text=True).stdout.strip()
        return c + ("-dirty" if dirty else "")
    except Exception:  # noqa: BLE001 (no git is not an error for an export)
        return "unknown"


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read())
    return h.hexdigest()


def randomize_bn_stats(model: SureModel, seed: int) -> None:
    """Give every BN non-trivial running statistics and affine parameters (deterministic), so
    that folding is exercised by the goldens."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
                n = m.num_features
                m.running_mean.copy_((torch.rand(n, generator=g) - 0.5) * 0.2)
                m.running_var.copy_(0.5 + torch.rand(n, generator=g))
                m.weight.copy_(0.7 + 0.6 * torch.rand(n, generator=g))
                m.bias.copy_((torch.rand(n, generator=g) - 0.5) * 0.2)


def fit_on_pairs(model: SureModel, pairs, steps: int, lr: float = 3e-3, log=print) -> List[float]:
    """A short deterministic fit (eval-mode BN, Adam) so that random-init goldens have matches.

    Loss per pair: mean over A cells with a target of -ln P[i, j_gt] (the dual-softmax
    probability of the homography's cell) + mean |psi - offset_gt| on those cells. This is only
    to make the golden match sets non-trivial; training proper lives in `tools/train.py`.
    """
    model.eval()  # BN uses its (randomized) running statistics; gradients still flow
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    data = []
    for p in pairs:
        h, w = p.frame_a.shape
        j, off = coarse_targets(p.homography, w, h)
        ok = j >= 0
        data.append((torch.from_numpy(p.frame_a)[None, None].float(), torch.from_numpy(p.frame_b)[None, None].float(),
                     torch.from_numpy(np.nonzero(ok)[0]), torch.from_numpy(j[ok]), torch.from_numpy(off[ok]).float()))
    losses = []
    for step in range(steps):
        opt.zero_grad()
        total = 0.0
        for a, b, i_ids, j_ids, off in data:
            bz = torch.zeros_like(i_ids)
            o = model(a, b, pairs=(bz, i_ids, j_ids))
            pc = o["conf"][0, i_ids, j_ids].clamp_min(1e-6)
            loss = -pc.log().mean() + (o["psi"][: i_ids.numel()] - off).abs().mean()
            loss.backward()
            total += float(loss.detach())
        opt.step()
        losses.append(total)
        if step % 10 == 0 or step == steps - 1:
            log(f"fit step {step}: loss {total:.4f}")
    return losses


def write_golden(model_fused: SureModel, pair, path: str, meta_extra: dict) -> dict:
    t, info = golden_tensors(model_fused, pair.frame_a, pair.frame_b)
    h, w = pair.frame_a.shape
    meta = {
        "format": GOLDEN_FORMAT,
        "version": str(GOLDEN_VERSION),
        "config": model_fused.cfg.to_json(),
        "frame_size": f"{w}x{h}",
        "image_seed": str(pair.seed),
        "homography_a_to_b": json.dumps(pair.homography.tolist()),
        "info": json.dumps(info),
        "torch_version": torch.__version__,
        "numpy_version": np.__version__,
        "git_commit": _git_commit(),
        "layout": "batch dim dropped; features [C, h, w] row-major; tokens row-major r * W8 + c; "
                  "indices i32, keep u8; pts (x, y) pixels",
    }
    meta.update({k: str(v) for k, v in meta_extra.items()})
    save_file(t, path, metadata=meta)
    return info


def cmd_golden(args) -> None:
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes]
    pairs = [synthetic_pair(args.image_seed + k, w, h) for k, (w, h) in enumerate(sizes)]
    if args.checkpoint:
        # Trained weights: the goldens then cover the trained regime (tiny evidence eta, the
        # quantile filter on real uncertainty spreads), which random weights never reach.
        model = load_checkpoint(args.checkpoint, None, {"tau_c": args.tau_c} if args.tau_c is not None else None)
        losses = []
    else:
        cfg = get_config(args.config)
        if args.tau_c is not None:
            cfg = cfg.replace(tau_c=args.tau_c)
        model = build_model(cfg, seed=args.seed)
        randomize_bn_stats(model, args.seed + 1)
        losses = fit_on_pairs(model, pairs, args.fit_steps) if args.fit_steps > 0 else []
    fused = fused_copy(model)
    os.makedirs(args.out_dir, exist_ok=True)
    wpath = os.path.join(args.out_dir, f"{args.name}.safetensors")
    save_weights(fused, wpath)
    command = "tools/.venv/bin/python tools/export.py " + " ".join(args.argv)
    extra = {
        "weights_file": os.path.basename(wpath), "weights_sha256": _sha256(wpath), "model_seed": args.seed,
        "fit_steps": args.fit_steps, "fit_final_loss": losses[-1] if losses else "none", "command": command,
        "generator": (f"tools/export.py golden --checkpoint {args.checkpoint} (fused trained model)"
                      if args.checkpoint else
                      "tools/export.py golden (fused model; random init, BN stats randomized with seed + 1, "
                      "then the short fit of fit_on_pairs)"),
    }
    for pair, (w, h) in zip(pairs, sizes):
        gpath = os.path.join(args.out_dir, f"{args.name}_golden_{w}x{h}.safetensors")
        info = write_golden(fused, pair, gpath, extra)
        print(f"{gpath}: {os.path.getsize(gpath)} bytes, {info}")
    print(f"{wpath}: {os.path.getsize(wpath)} bytes")


def cmd_weights(args) -> None:
    over = {}
    for kv in args.set:
        k, sep, v = kv.partition("=")
        if not sep:
            raise SystemExit(f"--set {kv}: expected KEY=VALUE")
        over[k] = int(v) if k in ("border_rm", "tau_c_cells") else float(v)
    if args.tau_c is not None:
        over["tau_c"] = args.tau_c
    try:
        model = load_checkpoint(args.checkpoint, args.config, over)
    except ValueError as e:
        raise SystemExit(f"error: {e}")
    tensors = save_weights(model, args.out)
    print(f"{args.out}: {len(tensors)} tensors, {sum(v.numel() for v in tensors.values())} parameters")


def main(argv: Optional[List[str]] = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("golden", help="random-init model: weights + golden vectors on synthetic pairs")
    g.add_argument("--config", default="tiny")
    g.add_argument("--seed", type=int, default=0, help="model init seed")
    g.add_argument("--image-seed", type=int, default=1, help="seed of the first synthetic pair (+1 per size)")
    g.add_argument("--sizes", nargs="+", default=["160x120", "320x240"], help="WxH")
    g.add_argument("--fit-steps", type=int, default=60)
    g.add_argument("--tau-c", type=float, default=None, help="override tau_c (documented in the config JSON)")
    g.add_argument("--threads", type=int, default=1)
    g.add_argument("--out-dir", default="tests/golden")
    g.add_argument("--name", default="tiny_random")
    g.add_argument("--checkpoint", default="",
                   help="trained checkpoint instead of a random model (the fit is skipped)")
    w = sub.add_parser("weights", help="export a training checkpoint")
    w.add_argument("--checkpoint", required=True)
    w.add_argument("--config", default=None, help="config name if the checkpoint has none")
    w.add_argument("--out", required=True)
    w.add_argument("--tau-c", type=float, default=None,
                   help="override the coarse confidence threshold tau_c (written into the config JSON)")
    w.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an inference-only config field: tau_c, tau_c_cells, quantile_a, quantile_e, border_rm")
    args = ap.parse_args(argv)
    args.argv = argv
    if args.cmd == "golden":
        cmd_golden(args)
    else:
        cmd_weights(args)


if __name__ == "__main__":
    main()
