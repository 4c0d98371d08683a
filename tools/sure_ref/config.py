"""Model configurations of the SURE reference (`tiny`, the product default, and `paper`).

Every difference between the paper's text and the authors' code (GitHub LSC-ALAN/SURE) is a
field here. The table in `docs/MODEL.md` is the contract; this file is its executable form.
The JSON written into exported safetensors metadata is `SureConfig.to_json()`.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import List, Tuple

INPUT_MODES = ("gray255", "rgb_imagenet")
ATTENTION_MODES = ("softmax", "cosine")
MATCH_MODES = ("mnn", "topk")
FINE_INPUTS = ("fused", "fused_plus_coarse")
BIN_LAYOUTS = ("mid", "endpoints")
HEAD_TYPES = ("mlp", "authors")
ACTIVATIONS = ("relu", "gelu")
FUSION_POOLS = ("avg", "conv")


@dataclass
class SureConfig:
    """All hyper-parameters that change the forward pass (and so the exported blob)."""

    name: str = "tiny"
    # Input normalisation: `gray255` is x / 255 on one channel; `rgb_imagenet` is
    # (x / 255 - mean) / std per RGB channel with the ImageNet statistics.
    input: str = "gray255"
    # RepVGG backbone: stage s has `blocks[s]` blocks of width `widths[s]`; the first block of
    # stage s has stride `strides[s]`, the others stride 1.
    widths: List[int] = field(default_factory=lambda: [8, 8, 16, 32])
    blocks: List[int] = field(default_factory=lambda: [1, 1, 2, 2])
    strides: List[int] = field(default_factory=lambda: [2, 1, 2, 2])
    # Coarse attention (E-LoFTR's AG_RoPE_EncoderLayer).
    nhead: int = 4
    layer_types: List[str] = field(default_factory=lambda: ["self", "cross", "self", "cross"])
    agg_size: int = 4
    rope: bool = True
    # E-LoFTR stores its RoPE sin/cos tables in float16; `paper` keeps that for checkpoint
    # equality, `tiny` uses float32 tables.
    rope_fp16: bool = False
    attention: str = "softmax"
    cosine_scale: float = 20.0
    mlp_slope: float = 0.01
    # Coarse matching.
    tau: float = 0.1
    tau_c: float = 0.2
    # The grid (cells per image) up to which `tau_c` holds; above it the threshold falls as
    # tau_c * (tau_c_cells / cells) ** 2, a fixed multiple of the dual softmax's uniform level
    # 1 / cells ** 2: it spreads each row's and column's mass over more cells (docs/MODEL.md,
    # "Coarse threshold"). 0 keeps `tau_c` at every grid. `coarse_threshold` computes it.
    tau_c_cells: int = 0
    match_mode: str = "mnn"
    topk_ratio: float = 0.35
    border_rm: int = 1
    # Fusion and head.
    c_f: int = 32
    residual_bn_relu: bool = False
    # `avg` (paper eq. 4): F(1/2) and F(1/4) are average-pooled to 1/8 before their 1x1
    # projections. `conv` (experiment, PyTorch only): the pooling and the projection become one
    # learned convolution of kernel = stride = 4 (F(1/2)) or 2 (F(1/4)), so the fused feature
    # keeps where inside the 8 px cell each detail lies. `conv` with every tap equal to the 1x1
    # weight / taps is exactly `avg` (`expand_avg_fusion` in model.py).
    fusion_pool: str = "avg"
    fine_input: str = "fused"
    # `mlp`: per axis fc0 -> act -> fc1 on v (the paper's two 1-D convs). `authors`: the
    # authors' FineMatching (query/reference encoders, merge, then the x/y heads).
    head_type: str = "mlp"
    head_hidden: int = 64
    head_bn: bool = False
    head_act: str = "relu"
    n_bins: int = 16
    bin_layout: str = "mid"
    bidirectional: bool = False
    quantile_a: float = 0.95
    quantile_e: float = 0.95

    @property
    def d_model(self) -> int:
        return self.widths[3]

    @property
    def in_channels(self) -> int:
        return 1 if self.input == "gray255" else 3

    @property
    def fine_dim(self) -> int:
        return 2 * self.c_f

    def validate(self) -> "SureConfig":
        def need(cond: bool, msg: str) -> None:
            if not cond:
                raise ValueError(f"invalid SureConfig {self.name!r}: {msg}")

        need(self.input in INPUT_MODES, f"input must be one of {INPUT_MODES}")
        need(len(self.widths) == 4 and len(self.blocks) == 4 and len(self.strides) == 4,
             "widths, blocks and strides need 4 stages")
        need(list(self.strides) == [2, 1, 2, 2], "strides must be 2, 1, 2, 2 (1/2, 1/2, 1/4, 1/8)")
        need(all(b >= 1 for b in self.blocks), "every stage needs at least one block")
        need(self.d_model % self.nhead == 0, "d_model must be a multiple of nhead")
        need(self.d_model % 4 == 0, "d_model must be a multiple of 4 (RoPE)")
        need(all(t in ("self", "cross") for t in self.layer_types), "layer types: self or cross")
        need(self.agg_size >= 1, "agg_size >= 1")
        need(self.attention in ATTENTION_MODES, f"attention must be one of {ATTENTION_MODES}")
        need(self.match_mode in MATCH_MODES, f"match_mode must be one of {MATCH_MODES}")
        need(self.fine_input in FINE_INPUTS, f"fine_input must be one of {FINE_INPUTS}")
        need(self.fine_input == "fused" or self.c_f == self.d_model,
             "fused_plus_coarse needs c_f == d_model")
        need(self.fusion_pool in FUSION_POOLS, f"fusion_pool must be one of {FUSION_POOLS}")
        need(self.fusion_pool == "avg" or not self.residual_bn_relu, "fusion_pool conv needs residual_bn_relu off")
        need(self.bin_layout in BIN_LAYOUTS, f"bin_layout must be one of {BIN_LAYOUTS}")
        need(self.head_act in ACTIVATIONS, f"head_act must be one of {ACTIVATIONS}")
        need(self.head_type in HEAD_TYPES, f"head_type must be one of {HEAD_TYPES}")
        need(self.n_bins >= 2, "n_bins >= 2")
        need(0.0 < self.tau, "tau > 0")
        need(0.0 <= self.quantile_a <= 1.0 and 0.0 <= self.quantile_e <= 1.0, "quantiles in [0, 1]")
        return self

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["d_model"] = self.d_model
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "SureConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names - {"d_model"}
        if unknown:
            raise ValueError(f"unknown config keys: {sorted(unknown)}")
        cfg = cls(**{k: v for k, v in d.items() if k in names})
        if "d_model" in d and d["d_model"] != cfg.d_model:
            raise ValueError(f"d_model {d['d_model']} != widths[3] {cfg.d_model}")
        return cfg.validate()

    @classmethod
    def from_json(cls, s: str) -> "SureConfig":
        return cls.from_dict(json.loads(s))

    def replace(self, **kw) -> "SureConfig":
        return dataclasses.replace(self, **kw).validate()


def tiny() -> SureConfig:
    """Microcontroller default: the paper's choices at widths 8/8/16/32, d = 32."""
    return SureConfig().validate()


def paper() -> SureConfig:
    """Full-size model with the authors' code's choices (E-LoFTR backbone and attention)."""
    return SureConfig(
        name="paper",
        input="rgb_imagenet",
        widths=[64, 64, 128, 256],
        blocks=[1, 2, 4, 14],
        strides=[2, 1, 2, 2],
        nhead=8,
        layer_types=["self", "cross"] * 4,
        agg_size=4,
        rope=True,
        rope_fp16=True,
        attention="cosine",
        tau=0.1,
        tau_c=0.2,
        match_mode="topk",
        topk_ratio=0.35,
        border_rm=1,
        c_f=256,
        residual_bn_relu=True,
        fine_input="fused_plus_coarse",
        head_type="authors",
        head_hidden=512,
        head_bn=True,
        head_act="gelu",
        n_bins=17,
        bin_layout="endpoints",
        bidirectional=True,
        quantile_a=0.95,
        quantile_e=0.95,
    ).validate()


CONFIGS = {"tiny": tiny, "paper": paper}


def get_config(name: str) -> SureConfig:
    if name not in CONFIGS:
        raise ValueError(f"unknown config {name!r}; known: {sorted(CONFIGS)}")
    return CONFIGS[name]()


def coarse_grid(height: int, width: int) -> Tuple[int, int]:
    """(H/8, W/8) for a frame whose sides are multiples of 8; ValueError otherwise."""
    if height % 8 or width % 8 or height < 8 or width < 8:
        raise ValueError(f"frame {width}x{height}: width and height must be positive multiples of 8")
    return height // 8, width // 8
