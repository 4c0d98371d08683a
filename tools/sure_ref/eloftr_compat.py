"""Initialise the `paper` backbone and coarse attention from an E-LoFTR checkpoint.

The paper trains SURE from E-LoFTR's weights. E-LoFTR (zju3dv/EfficientLoFTR, and the PyPI
package `efficientloftr-inference`) names its modules

    backbone.layer0.{rbr_dense,rbr_1x1}.{conv,bn}.*          one block (stage 0)
    backbone.layer{1,2,3}.{b}.{rbr_dense,rbr_1x1,rbr_identity}...
    loftr_coarse.layers.{l}.{aggregate,q_proj,k_proj,v_proj,merge,mlp.0,mlp.2,norm1,norm2}.*

(optionally under a `matcher.` prefix, as Lightning checkpoints store them). Ours are
`backbone.stage{s}.{b}.*` and `coarse.layers.{l}.*` with the same leaf names, so the map is a
rename. Keys of E-LoFTR's fine stage (`fine_preprocess.*`) have no counterpart and are skipped.

RGB: E-LoFTR's first conv takes one gray channel (x / 255). For an `rgb_imagenet` model the
weights are spread over the three channels as w_c = w std_c / 3, and the BN running means of
the first block absorb the constant -sum(w) mean(mean_c); a gray frame then gives E-LoFTR's
features exactly, except at the zero-padded border of the first conv.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional

import torch

from .model import IMAGENET_MEAN, IMAGENET_STD, SureModel

_BACKBONE0 = re.compile(r"^backbone\.layer0\.(.+)$")
_BACKBONE = re.compile(r"^backbone\.layer([123])\.(\d+)\.(.+)$")
_COARSE = re.compile(r"^loftr_coarse\.layers\.(\d+)\.(.+)$")


def eloftr_to_sure_key(key: str) -> Optional[str]:
    """Our name for an E-LoFTR state_dict key, or None when it has no counterpart."""
    if key.startswith("matcher."):
        key = key[len("matcher."):]
    m = _BACKBONE0.match(key)
    if m:
        return f"backbone.stage0.0.{m.group(1)}"
    m = _BACKBONE.match(key)
    if m:
        return f"backbone.stage{m.group(1)}.{m.group(2)}.{m.group(3)}"
    m = _COARSE.match(key)
    if m:
        if m.group(2).startswith("rope_pos_enc."):
            return None
        return f"coarse.layers.{m.group(1)}.{m.group(2)}"
    return None


@dataclass
class LoadReport:
    loaded: List[str] = field(default_factory=list)
    skipped: List[str] = field(default_factory=list)  # checkpoint keys without a counterpart
    missing: List[str] = field(default_factory=list)  # our backbone/coarse keys not in the checkpoint


@torch.no_grad()
def load_eloftr_state_dict(model: SureModel, state_dict: Mapping[str, torch.Tensor],
                           strict: bool = True) -> LoadReport:
    """Copy E-LoFTR's backbone and coarse attention into `model` (in place).

    A deploy-form checkpoint (`rbr_reparam`) needs the model reparameterized first; this is
    done here. With `strict`, every backbone/coarse tensor of ours must be provided and every
    shape must agree (ValueError otherwise).
    """
    if "state_dict" in state_dict and isinstance(state_dict["state_dict"], Mapping):
        state_dict = state_dict["state_dict"]
    if any("rbr_reparam" in k for k in state_dict) and not model.is_fused:
        model.reparameterize()
    ours = model.state_dict()
    rep = LoadReport()
    mapped: Dict[str, torch.Tensor] = {}
    for k, v in state_dict.items():
        nk = eloftr_to_sure_key(k)
        if nk is None:
            rep.skipped.append(k)
            continue
        if nk not in ours:
            raise ValueError(f"E-LoFTR key {k} -> {nk}: not in this model (config {model.cfg.name})")
        mapped[nk] = v
    # RGB spread of the one-channel first conv.
    first = "backbone.stage0.0"
    mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
    for branch in ("rbr_dense", "rbr_1x1", "rbr_reparam"):
        wk = f"{first}.{branch}.weight" if branch == "rbr_reparam" else f"{first}.{branch}.conv.weight"
        if wk not in mapped or wk not in ours:
            continue
        w = mapped[wk].float()
        if w.shape[1] == 1 and ours[wk].shape[1] == 3:
            mapped[wk] = (w * std.view(1, 3, 1, 1) / 3.0).to(ours[wk].dtype)
            delta = w.sum(dim=(1, 2, 3)) * mean.mean()
            if branch == "rbr_reparam":
                mapped[f"{first}.rbr_reparam.bias"] = mapped[f"{first}.rbr_reparam.bias"] + delta
            else:
                rm = f"{first}.{branch}.bn.running_mean"
                mapped[rm] = mapped[rm] - delta
    for nk, v in mapped.items():
        if tuple(ours[nk].shape) != tuple(v.shape):
            raise ValueError(f"{nk}: shape {tuple(v.shape)} in the checkpoint, {tuple(ours[nk].shape)} here")
        ours[nk].copy_(v)
        rep.loaded.append(nk)
    rep.missing = sorted(k for k in ours if (k.startswith("backbone.") or k.startswith("coarse."))
                         and k not in mapped)
    if strict and rep.missing:
        raise ValueError(f"{len(rep.missing)} backbone/coarse tensors missing, e.g. {rep.missing[:5]}")
    return rep


def load_eloftr_checkpoint(model: SureModel, path: str, strict: bool = True) -> LoadReport:
    """Load an official E-LoFTR `.ckpt` file (e.g. `eloftr_outdoor.ckpt`) into `model`."""
    sd = torch.load(path, map_location="cpu", weights_only=False)
    return load_eloftr_state_dict(model, sd, strict=strict)


# ----------------------------------------------------------------------------------------------
# The authors' SURE code (GitHub LSC-ALAN/SURE): `paper` state_dicts in their names.
# ----------------------------------------------------------------------------------------------
#
# Their module tree: `backbone.layer{0..3}` (E-LoFTR's RepVGG, first conv on RGB),
# `loftr_coarse.layers.{l}`, `FPN.{reduce_convs.{0,1,2}, fuse_conv.{0,1}, detail_path.{0,1}}`
# (1x1 convs at full resolution, BN), `fine_matching.{query_encoder, reference_encoder,
# merge_qr}.{0,1}.{c,bn}` and `fine_matching.{x,y}_head.{0.c, 0.bn, 1}` (1-D convs of kernel 1,
# weights `[C_out, C_in, 1]`). No SURE checkpoint has been released; this map is written from
# their model code, and `to_authors_state_dict` / `load_authors_state_dict` are inverse.

_AUTHORS_RULES = [
    (re.compile(r"^backbone\.stage0\.0\.(.+)$"), r"backbone.layer0.\1"),
    (re.compile(r"^backbone\.stage([123])\.(\d+)\.(.+)$"), r"backbone.layer\1.\2.\3"),
    (re.compile(r"^coarse\.layers\.(.+)$"), r"loftr_coarse.layers.\1"),
    (re.compile(r"^fusion\.proj2\.(.+)$"), r"FPN.reduce_convs.0.\1"),
    (re.compile(r"^fusion\.proj4\.(.+)$"), r"FPN.reduce_convs.1.\1"),
    (re.compile(r"^fusion\.proj8\.(.+)$"), r"FPN.reduce_convs.2.\1"),
    (re.compile(r"^fusion\.merge\.(.+)$"), r"FPN.fuse_conv.0.\1"),
    (re.compile(r"^fusion\.merge_bn\.(.+)$"), r"FPN.fuse_conv.1.\1"),
    (re.compile(r"^fusion\.residual\.(.+)$"), r"FPN.detail_path.0.\1"),
    (re.compile(r"^fusion\.residual_bn\.(.+)$"), r"FPN.detail_path.1.\1"),
    (re.compile(r"^head\.query\.(.+)$"), r"fine_matching.query_encoder.\1"),
    (re.compile(r"^head\.reference\.(.+)$"), r"fine_matching.reference_encoder.\1"),
    (re.compile(r"^head\.merge\.(.+)$"), r"fine_matching.merge_qr.\1"),
    (re.compile(r"^head\.([xy])\.fc0\.(.+)$"), r"fine_matching.\1_head.0.\2"),
    (re.compile(r"^head\.([xy])\.fc1\.(.+)$"), r"fine_matching.\1_head.1.\2"),
]


def sure_to_authors_key(key: str) -> str:
    for pat, rep in _AUTHORS_RULES:
        if pat.match(key):
            return pat.sub(rep, key)
    raise KeyError(f"{key}: no counterpart in the authors' SURE code")


def _is_conv1d_weight(authors_key: str) -> bool:
    return authors_key.startswith("fine_matching.") and authors_key.endswith("weight") and ".bn." not in authors_key


def _check_authors_model(model: SureModel) -> None:
    cfg = model.cfg
    if cfg.head_type != "authors" or not cfg.residual_bn_relu or model.is_fused:
        raise ValueError("the authors' names need the training-form `paper` model (head_type authors, "
                         "residual_bn_relu)")


def to_authors_state_dict(model: SureModel) -> Dict[str, torch.Tensor]:
    """Our training-form `paper` state_dict renamed (and reshaped) as the authors' code has it."""
    _check_authors_model(model)
    out = {}
    for k, v in model.state_dict().items():
        ak = sure_to_authors_key(k)
        out[ak] = v.unsqueeze(-1) if (_is_conv1d_weight(ak) and v.dim() == 2) else v
    return out


@torch.no_grad()
def load_authors_state_dict(model: SureModel, state_dict: Mapping[str, torch.Tensor]) -> None:
    """Load a state_dict of the authors' SURE code strictly: every key of theirs maps to one of
    ours and back, with equal shapes (ValueError otherwise). A `matcher.` prefix is dropped."""
    _check_authors_model(model)
    if "state_dict" in state_dict and isinstance(state_dict["state_dict"], Mapping):
        state_dict = state_dict["state_dict"]
    theirs = {(k[len("matcher."):] if k.startswith("matcher.") else k): v for k, v in state_dict.items()}
    ours = model.state_dict()
    expect = {sure_to_authors_key(k): k for k in ours}
    missing = sorted(set(expect) - set(theirs))
    extra = sorted(set(theirs) - set(expect))
    if missing or extra:
        raise ValueError(f"authors' state_dict: missing {missing[:5]} ({len(missing)}), "
                         f"unexpected {extra[:5]} ({len(extra)})")
    for ak, k in expect.items():
        v = theirs[ak]
        if _is_conv1d_weight(ak) and v.dim() == 3 and v.shape[-1] == 1:
            v = v[..., 0]
        if tuple(v.shape) != tuple(ours[k].shape):
            raise ValueError(f"{ak}: shape {tuple(v.shape)}, expected {tuple(ours[k].shape)}")
        ours[k].copy_(v)
