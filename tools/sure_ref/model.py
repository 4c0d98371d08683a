"""The SURE network (paper section III) as the float reference of `sure`.

This module is the definition that `docs/MODEL.md` points to. Every formula that the Rust core
(`sure-core`) must reproduce is written in the docstring of the function that computes it.
Pipeline, for a frame pair (A, B) of size H x W (multiples of 8):

1. `Backbone`            RepVGG stages -> F(1/2), F(1/4), F(1/8) per image.
2. `CoarseTransformer`   E-LoFTR's aggregated self/cross attention on F(1/8).
3. `coarse_similarity`, `dual_softmax`, `select_coarse_matches`
                         S = <a/sqrt(d), b/sqrt(d)> / tau, P = softmax_row * softmax_col, MNN.
4. `SpatialFusion`       F_f = relu(BN(merge(cat(proj(pool(F_s)))))) + residual(pool(F(1/2))).
5. `EvidentialHead`      per coarse match, per axis: N bin logits + (eta, kappa, rho) of a NIG.
6. `matches_from_head`, `uncertainty_filter`
                         pixel coordinates, u_a, u_e, quantile filter.

Run `python -m sure_ref.model --report` (from `tools/`) to print parameter counts and MACs.
Measured (2026-12-13): `tiny` 80,134 parameters (77,630 fused), 219.3 M MACs per pair at
320x240 and 45.6 M at 160x120 (head counted on 0.35 of the cells); `paper` 16,480,680
(15,505,576 fused), 37.8 G MACs per pair at 320x240.

Known difference from the authors' code that no config switch covers: their match points are
the cells' top-left corners (8 c, 8 r); ours (and the contract's) are the centres 8 (c + 0.5).
"""

from __future__ import annotations

import argparse
import math
from contextlib import contextmanager
from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import SureConfig, coarse_grid, get_config

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# ----------------------------------------------------------------------------------------------
# MAC counting (attention matmuls count themselves; conv/linear are counted by hooks).
# ----------------------------------------------------------------------------------------------

_MAC_COUNTER: Optional[Dict[str, int]] = None


def _count_macs(kind: str, n: int) -> None:
    if _MAC_COUNTER is not None:
        _MAC_COUNTER[kind] = _MAC_COUNTER.get(kind, 0) + int(n)


@contextmanager
def count_macs(model: nn.Module):
    """Count multiply-accumulates of every Conv2d/Linear (hooks) and attention/similarity matmul.

    Yields a dict {kind: MACs}; kinds are `conv`, `linear`, `attention` (q.k and A.v) and
    `similarity` (the coarse S matrix). Softmax, norms, pooling and interpolation are not MACs.
    """
    global _MAC_COUNTER
    counter: Dict[str, int] = {}
    handles = []

    def conv_hook(mod: nn.Conv2d, inp, out):
        kh, kw = mod.kernel_size
        _count_macs("conv", out.numel() * (mod.in_channels // mod.groups) * kh * kw)

    def linear_hook(mod: nn.Linear, inp, out):
        _count_macs("linear", out.numel() * mod.in_features)

    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            handles.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(linear_hook))
    prev = _MAC_COUNTER
    _MAC_COUNTER = counter
    try:
        yield counter
    finally:
        _MAC_COUNTER = prev
        for h in handles:
            h.remove()


# ----------------------------------------------------------------------------------------------
# 1. RepVGG backbone
# ----------------------------------------------------------------------------------------------


def _conv_bn(cin: int, cout: int, k: int, stride: int, pad: int) -> nn.Sequential:
    seq = nn.Sequential()
    seq.add_module("conv", nn.Conv2d(cin, cout, k, stride, pad, bias=False))
    seq.add_module("bn", nn.BatchNorm2d(cout))
    return seq


def _fold_bn(weight: torch.Tensor, bias: Optional[torch.Tensor], bn: nn.BatchNorm2d | nn.BatchNorm1d):
    """Fold an eval-mode BatchNorm after a linear op: w' = w * g/s, b' = (b - mean) * g/s + beta,
    s = sqrt(running_var + eps). Computed in float64, returned in float32."""
    w = weight.detach().double()
    b = torch.zeros(w.shape[0], dtype=torch.float64) if bias is None else bias.detach().double()
    std = (bn.running_var.double() + bn.eps).sqrt()
    t = bn.weight.detach().double() / std
    w = w * t.reshape(-1, *([1] * (w.dim() - 1)))
    b = (b - bn.running_mean.double()) * t + bn.bias.detach().double()
    return w.float(), b.float()


class RepVGGBlock(nn.Module):
    """One RepVGG block: relu(BN(conv3x3(x)) + BN(conv1x1(x)) + BN(x)) at training time.

    The identity branch exists only when C_in == C_out and stride == 1. After `fuse()` the
    block is `relu(conv3x3(x, W, b, padding 1, stride))` with
    W = fold(W3, bn3) + pad1(fold(W1, bn1)) + fold(I, bn_id), b = sum of the folded biases.
    Module names follow E-LoFTR (`rbr_dense`, `rbr_1x1`, `rbr_identity`, `rbr_reparam`).
    """

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.cin, self.cout, self.stride = cin, cout, stride
        self.rbr_dense = _conv_bn(cin, cout, 3, stride, 1)
        self.rbr_1x1 = _conv_bn(cin, cout, 1, stride, 0)
        self.rbr_identity = nn.BatchNorm2d(cin) if (cin == cout and stride == 1) else None
        self.rbr_reparam: Optional[nn.Conv2d] = None

    @property
    def is_fused(self) -> bool:
        return self.rbr_reparam is not None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.rbr_reparam is not None:
            return F.relu(self.rbr_reparam(x))
        out = self.rbr_dense(x) + self.rbr_1x1(x)
        if self.rbr_identity is not None:
            out = out + self.rbr_identity(x)
        return F.relu(out)

    def equivalent_kernel_bias(self) -> Tuple[torch.Tensor, torch.Tensor]:
        w3, b3 = _fold_bn(self.rbr_dense.conv.weight, None, self.rbr_dense.bn)
        w1, b1 = _fold_bn(self.rbr_1x1.conv.weight, None, self.rbr_1x1.bn)
        w = w3.double() + F.pad(w1.double(), [1, 1, 1, 1])
        b = b3.double() + b1.double()
        if self.rbr_identity is not None:
            ident = torch.zeros(self.cin, self.cin, 3, 3, dtype=torch.float64)
            ident[torch.arange(self.cin), torch.arange(self.cin), 1, 1] = 1.0
            wi, bi = _fold_bn(ident, None, self.rbr_identity)
            w = w + wi.double()
            b = b + bi.double()
        return w.float(), b.float()

    @torch.no_grad()
    def fuse(self) -> None:
        if self.is_fused:
            return
        w, b = self.equivalent_kernel_bias()
        dev = self.rbr_dense.conv.weight.device
        conv = nn.Conv2d(self.cin, self.cout, 3, self.stride, 1, bias=True).to(dev)
        conv.weight.copy_(w)
        conv.bias.copy_(b)
        self.rbr_reparam = conv
        del self.rbr_dense
        del self.rbr_1x1
        self.rbr_identity = None


class Backbone(nn.Module):
    """RepVGG stages `stage0..stage3` (each an nn.ModuleList of blocks).

    Returns F(1/2) = output of stage 1, F(1/4) = stage 2, F(1/8) = stage 3.
    """

    def __init__(self, cfg: SureConfig):
        super().__init__()
        cin = cfg.in_channels
        for s in range(4):
            blocks = []
            for b in range(cfg.blocks[s]):
                blocks.append(RepVGGBlock(cin, cfg.widths[s], cfg.strides[s] if b == 0 else 1))
                cin = cfg.widths[s]
            setattr(self, f"stage{s}", nn.ModuleList(blocks))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def stages(self) -> List[nn.ModuleList]:
        return [self.stage0, self.stage1, self.stage2, self.stage3]

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        outs = []
        for stage in self.stages():
            for block in stage:
                x = block(x)
            outs.append(x)
        return outs[1], outs[2], outs[3]

    def fuse(self) -> None:
        for stage in self.stages():
            for block in stage:
                block.fuse()


# ----------------------------------------------------------------------------------------------
# 2. Coarse attention (E-LoFTR's AG_RoPE_EncoderLayer)
# ----------------------------------------------------------------------------------------------


def rope_tables(h: int, w: int, d: int, fp16: bool, device=None) -> Tuple[torch.Tensor, torch.Tensor]:
    """RoPE cos/sin tables `[h, w, d]` for a token grid (E-LoFTR's RoPEPositionEncodingSine).

    Positions are 1-based: row r -> p_y = r + 1, column c -> p_x = c + 1. For channel
    ch in 0..d: k = ch // 4 (frequency index), omega_k = exp(-k * ln(10000) / (d / 4)) (float32),
    the angle is p_y * omega_k when (ch // 2) is even and p_x * omega_k when it is odd.
    cos/sin are evaluated in float32 (rounded to float16 and back when `fp16`, as E-LoFTR's
    default `ropefp16=True` stores them).
    """
    k = torch.arange(0, d // 4, 1, device=device).float()
    omega = torch.exp(k * (-math.log(10000.0) / (d // 4)))  # [d/4]
    py = torch.arange(1, h + 1, device=device).float()[:, None, None].expand(h, w, 1)
    px = torch.arange(1, w + 1, device=device).float()[None, :, None].expand(h, w, 1)
    ang = torch.empty(h, w, d // 2, device=device)
    ang[:, :, 0::2] = py * omega
    ang[:, :, 1::2] = px * omega
    cos, sin = torch.cos(ang), torch.sin(ang)
    if fp16:
        cos, sin = cos.half().float(), sin.half().float()
    return cos.repeat_interleave(2, dim=-1), sin.repeat_interleave(2, dim=-1)


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """x `[N, h, w, d]`: for each channel pair (2p, 2p+1), with the angle of channel 2p,
    y[2p] = x[2p] cos - x[2p+1] sin, y[2p+1] = x[2p+1] cos + x[2p] sin."""
    pairs = x.unflatten(-1, (-1, 2))
    rot = torch.stack((-pairs[..., 1], pairs[..., 0]), dim=-1).flatten(-2)
    return x * cos + rot * sin


class AggregatedAttentionLayer(nn.Module):
    """E-LoFTR's aggregated attention layer, `x <- x + norm2(mlp(cat(x, up(merge(attn)))))`.

    For x `[N, d, H, W]` (the tokens being updated) and source `[N, d, H', W']`:

    1. Pad x at the bottom/right with zeros and source with -inf to multiples of `agg`.
    2. q0 = norm1(dwconv_agg(x_pad)) (depth-wise agg x agg conv, stride agg, no bias),
       kv0 = norm1(maxpool_agg(source_pad)); tokens in row-major order of the reduced grid.
    3. q = q0 Wq^T, k = kv0 Wk^T, v = kv0 Wv^T; in self layers (rope) q and k get RoPE
       (`rope_tables` on the reduced grid, over the full d channels before the head split).
    4. Per head (d_head = d / nhead, head h takes channels h*d_head..(h+1)*d_head):
       `softmax`: A = softmax_k(q.k / sqrt(d_head));
       `cosine`:  A = softmax_k(20 * q^.k^) with q^, k^ L2-normalised per head (eps 1e-12).
       o = A v, heads concatenated, m = o Wmerge^T.
    5. m is reshaped to the reduced grid, upsampled bilinearly by `agg` (align_corners=False:
       src = (dst + 0.5) / agg - 0.5, clamped below at 0, neighbours clamped at the edge) and
       cropped to H x W.
    6. out = x + norm2(W2 leaky_relu(W1 cat(x, m), slope 0.01)) per token (LayerNorm eps 1e-5).
    """

    def __init__(self, cfg: SureConfig, use_rope: bool):
        super().__init__()
        d = cfg.d_model
        self.d, self.nhead, self.agg = d, cfg.nhead, cfg.agg_size
        self.dh = d // cfg.nhead
        self.use_rope = use_rope
        self.rope_fp16 = cfg.rope_fp16
        self.attention = cfg.attention
        self.cosine_scale = cfg.cosine_scale
        self.aggregate = (
            nn.Conv2d(d, d, self.agg, stride=self.agg, padding=0, groups=d, bias=False)
            if self.agg > 1 else nn.Identity()
        )
        self.q_proj = nn.Linear(d, d, bias=False)
        self.k_proj = nn.Linear(d, d, bias=False)
        self.v_proj = nn.Linear(d, d, bias=False)
        self.merge = nn.Linear(d, d, bias=False)
        self.mlp = nn.Sequential(
            nn.Linear(2 * d, 2 * d, bias=False),
            nn.LeakyReLU(cfg.mlp_slope),
            nn.Linear(2 * d, d, bias=False),
        )
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)

    def _pad(self, x: torch.Tensor, value: float) -> torch.Tensor:
        a = self.agg
        ph, pw = (-x.shape[2]) % a, (-x.shape[3]) % a
        if ph == 0 and pw == 0:
            return x
        return F.pad(x, (0, pw, 0, ph), value=value)

    def attend(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """q `[N, L, d]`, k/v `[N, S, d]` -> `[N, L, d]` (multi-head, see the class doc)."""
        n, lq, _ = q.shape
        ls = k.shape[1]
        q = q.reshape(n, lq, self.nhead, self.dh).transpose(1, 2)  # [N, h, L, dh]
        k = k.reshape(n, ls, self.nhead, self.dh).transpose(1, 2)
        v = v.reshape(n, ls, self.nhead, self.dh).transpose(1, 2)
        if self.attention == "cosine":
            q = F.normalize(q, dim=-1)
            k = F.normalize(k, dim=-1)
            logits = self.cosine_scale * (q @ k.transpose(-1, -2))
        else:
            logits = (q @ k.transpose(-1, -2)) * (1.0 / math.sqrt(self.dh))
        a = torch.softmax(logits, dim=-1)
        o = a @ v  # [N, h, L, dh]
        _count_macs("attention", 2 * n * self.nhead * lq * ls * self.dh)
        return o.transpose(1, 2).reshape(n, lq, self.d)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        n, d, h, w = x.shape
        q0 = self.aggregate(self._pad(x, 0.0))
        kv0 = source
        if self.agg > 1:
            kv0 = F.max_pool2d(self._pad(source, float("-inf")), self.agg, self.agg)
        hq, wq = q0.shape[2:]
        hk, wk = kv0.shape[2:]
        q0 = self.norm1(q0.permute(0, 2, 3, 1))  # [N, hq, wq, d]
        kv0 = self.norm1(kv0.permute(0, 2, 3, 1))
        q, k, v = self.q_proj(q0), self.k_proj(kv0), self.v_proj(kv0)
        if self.use_rope:
            cq, sq = rope_tables(hq, wq, d, self.rope_fp16, q.device)
            ck, sk = (cq, sq) if (hk, wk) == (hq, wq) else rope_tables(hk, wk, d, self.rope_fp16, q.device)
            q = apply_rope(q, cq, sq)
            k = apply_rope(k, ck, sk)
        m = self.attend(q.reshape(n, hq * wq, d), k.reshape(n, hk * wk, d), v.reshape(n, hk * wk, d))
        m = self.merge(m)
        m = m.reshape(n, hq, wq, d).permute(0, 3, 1, 2)
        if self.agg > 1:
            m = F.interpolate(m, scale_factor=self.agg, mode="bilinear", align_corners=False)
        m = m[:, :, :h, :w]
        y = self.mlp(torch.cat([x, m], dim=1).permute(0, 2, 3, 1))
        y = self.norm2(y).permute(0, 3, 1, 2)
        return x + y


class CoarseTransformer(nn.Module):
    """`layers.{l}`: self layers update A from A and B from B; cross layers update
    A <- layer(A, B) and then B <- layer(B, A_new) (sequential, exactly as E-LoFTR's
    LocalFeatureTransformer: B's cross update reads the already updated A)."""

    def __init__(self, cfg: SureConfig):
        super().__init__()
        self.layer_types = list(cfg.layer_types)
        self.layers = nn.ModuleList(
            [AggregatedAttentionLayer(cfg, use_rope=(t == "self" and cfg.rope)) for t in self.layer_types]
        )
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, List[Tuple[torch.Tensor, torch.Tensor]]]:
        per_layer = []
        for t, layer in zip(self.layer_types, self.layers):
            if t == "self":
                a, b = layer(a, a), layer(b, b)
            else:
                a = layer(a, b)
                b = layer(b, a)
            per_layer.append((a, b))
        return a, b, per_layer


# ----------------------------------------------------------------------------------------------
# 3. Coarse matching
# ----------------------------------------------------------------------------------------------


def coarse_similarity(fa: torch.Tensor, fb: torch.Tensor, tau: float) -> torch.Tensor:
    """fa `[N, L, d]`, fb `[N, S, d]` -> S `[N, L, S]`, S = <fa/sqrt(d), fb/sqrt(d)> / tau.

    (E-LoFTR divides each side by sqrt(d) before the product; the result is <a, b> / (d tau).)
    """
    d = fa.shape[-1]
    s = torch.einsum("nlc,nsc->nls", fa / d ** 0.5, fb / d ** 0.5) / tau
    _count_macs("similarity", fa.shape[0] * fa.shape[1] * fb.shape[1] * d)
    return s


def dual_softmax(sim: torch.Tensor) -> torch.Tensor:
    """P[i, j] = softmax over i (column-wise, axis 1) * softmax over j (row-wise, axis 2)."""
    return F.softmax(sim, dim=1) * F.softmax(sim, dim=2)


def border_mask(h: int, w: int, border: int, device=None) -> torch.Tensor:
    """[h * w] bool: True where the cell (r, c) has border <= r < h - border and the same for c."""
    r = torch.arange(h, device=device)[:, None].expand(h, w)
    c = torch.arange(w, device=device)[None, :].expand(h, w)
    ok = (r >= border) & (r < h - border) & (c >= border) & (c < w - border)
    return ok.reshape(-1)


def coarse_threshold(cfg: SureConfig, cells: int) -> float:
    """The coarse threshold on a grid of `cells` cells per image: `tau_c` up to `tau_c_cells`
    cells (or at every grid when `tau_c_cells` is 0), `tau_c * (tau_c_cells / cells) ** 2` above, with
    `tau_c` taken as float32 and the product rounded once to float32 (as sure-core computes it)."""
    def f32(x: float) -> float:
        return torch.tensor(x, dtype=torch.float32).item()

    tau = f32(cfg.tau_c)
    if cfg.tau_c_cells <= 0 or cells <= cfg.tau_c_cells:
        return tau
    r = cfg.tau_c_cells / cells
    return f32(tau * r * r)


@torch.no_grad()
def select_coarse_matches(conf: torch.Tensor, grid_a: Tuple[int, int], grid_b: Tuple[int, int],
                          cfg: SureConfig) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Coarse matches (b, i, j) from P `[N, L, S]`, ordered by batch then A cell index i.

    `mnn`: j*(i) = argmax_j P[i, j] and i*(j) = argmax_i P[i, j] (first index on ties);
    (i, j*(i)) is a match iff i*(j*(i)) == i, P[i, j*(i)] > tau (`coarse_threshold` of the
    A grid's L cells: tau_c, lowered above tau_c_cells) and neither cell lies within
    `border_rm` cells of its grid border.
    `topk`: k = floor(topk_ratio * L) rows with the largest row maxima, j = j*(i); kept iff
    P > tau_c and off the border (the authors' code then sorts nothing; we sort by i).
    """
    n, L, S = conf.shape
    ok_a = border_mask(*grid_a, cfg.border_rm, conf.device)
    ok_b = border_mask(*grid_b, cfg.border_rm, conf.device)
    row_max, j_star = conf.max(dim=2)  # [N, L]
    i_star = conf.argmax(dim=1)  # [N, S]
    if cfg.match_mode == "mnn":
        mutual = torch.gather(i_star, 1, j_star) == torch.arange(L, device=conf.device)[None]
        keep = mutual
    else:
        k = max(0, min(L, int(math.floor(cfg.topk_ratio * L))))
        keep = torch.zeros(n, L, dtype=torch.bool, device=conf.device)
        top = torch.topk(row_max, k, dim=1).indices
        keep.scatter_(1, top, True)
    keep = keep & (row_max > coarse_threshold(cfg, L)) & ok_a[None] & ok_b[j_star]
    b_ids, i_ids = torch.nonzero(keep, as_tuple=True)
    return b_ids, i_ids, j_star[b_ids, i_ids]


# ----------------------------------------------------------------------------------------------
# 4. Spatial fusion
# ----------------------------------------------------------------------------------------------


class SpatialFusion(nn.Module):
    """Multi-scale fusion to 1/8 (paper eq. 4).

    p2 = avgpool4(F(1/2)), p4 = avgpool2(F(1/4)) (average pooling commutes with a 1x1 conv, so
    pooling comes first; `adaptive_avg_pool2d` to (H/8, W/8) is exactly this for multiples of 8),
    F_fused = relu(BN(merge(cat(proj2(p2), proj4(p4), proj8(F(1/8)))))), channel order of the
    concatenation 2, 4, 8;
    F_f = F_fused + residual(p2). With `residual_bn_relu` (authors' code) the residual path is
    avgpool4(relu(BN(residual(F(1/2))))) instead (conv at 1/2, then pooling).
    All convs are 1x1 with bias. After `fold_bn()`, `merge` (and `residual`) hold the BN.
    """

    def __init__(self, cfg: SureConfig):
        super().__init__()
        c2, c4, c8, cf = cfg.widths[1], cfg.widths[2], cfg.widths[3], cfg.c_f
        self.residual_bn_relu = cfg.residual_bn_relu
        self.pool = cfg.fusion_pool
        k2, k4 = (4, 2) if self.pool == "conv" else (1, 1)
        self.proj2 = nn.Conv2d(c2, cf, k2, stride=k2)
        self.proj4 = nn.Conv2d(c4, cf, k4, stride=k4)
        self.proj8 = nn.Conv2d(c8, cf, 1)
        self.merge = nn.Conv2d(3 * cf, cf, 1)
        self.merge_bn: nn.Module = nn.BatchNorm2d(cf)
        self.residual = nn.Conv2d(c2, cf, k2, stride=k2)
        self.residual_bn: nn.Module = nn.BatchNorm2d(cf) if cfg.residual_bn_relu else nn.Identity()

    def forward(self, f2: torch.Tensor, f4: torch.Tensor, f8: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h8, w8 = f8.shape[2:]
        if self.pool == "conv":
            cat = torch.cat([self.proj2(f2), self.proj4(f4), self.proj8(f8)], dim=1)
            fused = F.relu(self.merge_bn(self.merge(cat)))
            return fused, fused + self.residual(f2)
        p2 = F.adaptive_avg_pool2d(f2, (h8, w8))
        p4 = F.adaptive_avg_pool2d(f4, (h8, w8))
        cat = torch.cat([self.proj2(p2), self.proj4(p4), self.proj8(f8)], dim=1)
        fused = F.relu(self.merge_bn(self.merge(cat)))
        if self.residual_bn_relu:
            res = F.adaptive_avg_pool2d(F.relu(self.residual_bn(self.residual(f2))), (h8, w8))
        else:
            res = self.residual(p2)
        return fused, fused + res

    @torch.no_grad()
    def fold_bn(self) -> None:
        for conv_name, bn_name in (("merge", "merge_bn"), ("residual", "residual_bn")):
            conv, bn = getattr(self, conv_name), getattr(self, bn_name)
            if isinstance(bn, nn.BatchNorm2d):
                w, b = _fold_bn(conv.weight, conv.bias, bn)
                conv.weight.copy_(w)
                conv.bias.copy_(b)
                setattr(self, bn_name, nn.Identity())


# ----------------------------------------------------------------------------------------------
# 5. Evidential head
# ----------------------------------------------------------------------------------------------


def expand_avg_fusion(state: Dict[str, torch.Tensor], cfg: SureConfig) -> Dict[str, torch.Tensor]:
    """A state dict of an `avg`-fusion model, rewritten for `cfg` with `fusion_pool = conv`: each
    1x1 projection of a pooled map becomes a k x k stride-k convolution whose taps are all the
    1x1 weight / k^2, which computes the very same function (average pooling then 1x1 conv)."""
    if cfg.fusion_pool != "conv":
        return dict(state)
    out = dict(state)
    for name, k in (("proj2", 4), ("proj4", 2), ("residual", 4)):
        key = f"fusion.{name}.weight"
        w = state[key]
        if w.shape[-1] == 1:
            out[key] = (w / (k * k)).expand(-1, -1, k, k).contiguous()
    return out


class AxisHead(nn.Module):
    """One axis: o = fc1(act(BN(fc0(v)))) with `n_bins + 3` outputs (two 1-D convs of kernel 1).

    Exported as `head.{axis}.0` (fc0, BN folded) and `head.{axis}.1` (fc1).
    """

    def __init__(self, cfg: SureConfig):
        super().__init__()
        self.fc0 = nn.Linear(cfg.fine_dim, cfg.head_hidden)
        self.bn: nn.Module = nn.BatchNorm1d(cfg.head_hidden) if cfg.head_bn else nn.Identity()
        self.act = nn.ReLU() if cfg.head_act == "relu" else nn.GELU()
        self.fc1 = nn.Linear(cfg.head_hidden, cfg.n_bins + 3)

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        h = self.fc0(v)
        if isinstance(self.bn, nn.BatchNorm1d) and self.training and h.shape[0] < 2:
            h = F.batch_norm(h, self.bn.running_mean, self.bn.running_var, self.bn.weight, self.bn.bias,
                             training=False, eps=self.bn.eps)
        else:
            h = self.bn(h)
        return self.fc1(self.act(h))

    @torch.no_grad()
    def fold_bn(self) -> None:
        if isinstance(self.bn, nn.BatchNorm1d):
            w, b = _fold_bn(self.fc0.weight, self.fc0.bias, self.bn)
            self.fc0.weight.copy_(w)
            self.fc0.bias.copy_(b)
            self.bn = nn.Identity()


def bin_centres(cfg: SureConfig, device=None) -> torch.Tensor:
    """`mid`: c_k = -0.5 + (k + 0.5) / N; `endpoints` (authors, N = 17): c_k = k / (N - 1) - 0.5."""
    k = torch.arange(cfg.n_bins, device=device, dtype=torch.float32)
    if cfg.bin_layout == "mid":
        return -0.5 + (k + 0.5) / cfg.n_bins
    return k / (cfg.n_bins - 1) - 0.5


def nig_from_raw(raw: torch.Tensor, centres: torch.Tensor) -> Dict[str, torch.Tensor]:
    """raw `[M, N + 3]` of one axis -> psi, eta, kappa, rho, u_a, u_e (each `[M]`).

    psi = sum_k softmax(raw[:N])_k c_k; eta = softplus(raw[N]); kappa = 1 + softplus(raw[N+1]);
    rho = softplus(raw[N+2]); u_a = rho / (kappa - 1); u_e = rho / (eta (kappa - 1)).
    softplus(x) = log(1 + exp(x)), and = x for x > 20 (PyTorch's threshold).
    `kappa - 1` is taken as `softplus(raw[N+1])` itself, not as `(1 + softplus) - 1`: a trained
    head drives kappa towards 1, where the subtraction cancels to exactly 0 in f32 and u_a, u_e
    become inf (seen on tiny-v1 checkpoints), which then breaks the quantile filter.
    """
    n = centres.shape[0]
    psi = (torch.softmax(raw[:, :n], dim=1) * centres[None]).sum(dim=1)
    eta = F.softplus(raw[:, n])
    kappa_m1 = F.softplus(raw[:, n + 1])
    kappa = 1.0 + kappa_m1
    rho = F.softplus(raw[:, n + 2])
    u_a = rho / kappa_m1
    u_e = rho / (eta * kappa_m1)
    return {"psi": psi, "eta": eta, "kappa": kappa, "rho": rho, "u_a": u_a, "u_e": u_e}


class LinearBNAct(nn.Module):
    """act(BN(W v)) without bias: the authors' `Conv1d_BN_Act` (kernel 1) on `[M, C]` rows."""

    def __init__(self, cin: int, cout: int, act: str):
        super().__init__()
        self.c = nn.Linear(cin, cout, bias=False)
        self.bn: nn.Module = nn.BatchNorm1d(cout)
        self.act = nn.GELU() if act == "gelu" else nn.ReLU()

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        h = self.c(v)
        if isinstance(self.bn, nn.BatchNorm1d) and self.training and h.shape[0] < 2:
            h = F.batch_norm(h, self.bn.running_mean, self.bn.running_var, self.bn.weight, self.bn.bias,
                             training=False, eps=self.bn.eps)
        else:
            h = self.bn(h)
        return self.act(h)

    @torch.no_grad()
    def fold_bn(self) -> None:
        if isinstance(self.bn, nn.BatchNorm1d):
            w, b = _fold_bn(self.c.weight, None, self.bn)
            lin = nn.Linear(self.c.in_features, self.c.out_features, bias=True).to(w.device)
            lin.weight.copy_(w)
            lin.bias.copy_(b)
            self.c = lin
            self.bn = nn.Identity()


class AuthorsAxisHead(nn.Module):
    """The authors' x/y head: fc1(LinearBNAct(u)), u the merged `[M, 2 c_f]` vector."""

    def __init__(self, cfg: SureConfig):
        super().__init__()
        self.fc0 = LinearBNAct(2 * cfg.c_f, cfg.head_hidden, cfg.head_act)
        self.fc1 = nn.Linear(cfg.head_hidden, cfg.n_bins + 3)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return self.fc1(self.fc0(u))

    def fold_bn(self) -> None:
        self.fc0.fold_bn()


class EvidentialHead(nn.Module):
    """Two independent axis heads `x` and `y` on v = cat(fine_A[i], fine_B[j]) (2 c_f).

    `fused_plus_coarse` (authors): fine_X = F_f^X + coarse^X (the last coarse attention output).
    `head_type == "authors"`: q = query(v[:c_f]), r = reference(v[c_f:]) (two LinearBNAct each
    at c_f), u = merge(cat(q, r)) (two LinearBNAct at 2 c_f), then x(u), y(u).
    """

    def __init__(self, cfg: SureConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.head_type == "authors":
            c, a = cfg.c_f, cfg.head_act
            self.query = nn.Sequential(LinearBNAct(c, c, a), LinearBNAct(c, c, a))
            self.reference = nn.Sequential(LinearBNAct(c, c, a), LinearBNAct(c, c, a))
            self.merge = nn.Sequential(LinearBNAct(2 * c, 2 * c, a), LinearBNAct(2 * c, 2 * c, a))
            self.x = AuthorsAxisHead(cfg)
            self.y = AuthorsAxisHead(cfg)
        else:
            self.x = AxisHead(cfg)
            self.y = AxisHead(cfg)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)

    def forward(self, v: torch.Tensor) -> Dict[str, torch.Tensor]:
        if self.cfg.head_type == "authors":
            c = self.cfg.c_f
            v = self.merge(torch.cat([self.query(v[:, :c]), self.reference(v[:, c:])], dim=1))
        raw_x, raw_y = self.x(v), self.y(v)
        c = bin_centres(self.cfg, v.device)
        px, py = nig_from_raw(raw_x, c), nig_from_raw(raw_y, c)
        out = {"head_x": raw_x, "head_y": raw_y}
        for k in ("psi", "eta", "kappa", "rho"):
            out[k] = torch.stack([px[k], py[k]], dim=1)  # [M, 2] (x, y)
        out["u_a"] = 0.5 * (px["u_a"] + py["u_a"])
        out["u_e"] = 0.5 * (px["u_e"] + py["u_e"])
        return out

    def fold_bn(self) -> None:
        self.x.fold_bn()
        self.y.fold_bn()
        if self.cfg.head_type == "authors":
            for seq in (self.query, self.reference, self.merge):
                for m in seq:
                    m.fold_bn()


# ----------------------------------------------------------------------------------------------
# 6. Outputs and filtering
# ----------------------------------------------------------------------------------------------


def cell_centres(idx: torch.Tensor, w8: int) -> torch.Tensor:
    """Cell index i (row-major on a grid of width w8) -> pixel centre 8 * (i % w8 + 0.5, i // w8 + 0.5)."""
    return 8.0 * torch.stack([(idx % w8).float() + 0.5, torch.div(idx, w8, rounding_mode="floor").float() + 0.5], dim=1)


@torch.no_grad()
def uncertainty_filter(u_a: torch.Tensor, u_e: torch.Tensor, b_ids: torch.Tensor, n_batch: int,
                       qa: float, qe: float) -> torch.Tensor:
    """keep = (u_a <= quantile(u_a, qa)) & (u_e <= quantile(u_e, qe)), quantiles per batch item
    over that item's matches, with linear interpolation (numpy's default): for sorted values
    v_0..v_{M-1}, pos = q (M - 1), quantile = v_lo + (pos - lo)(v_hi - v_lo), lo = floor(pos).
    A match with a non-finite u_a or u_e is never kept, and the quantiles are taken over the
    finite matches only (one inf would otherwise make a threshold inf or NaN)."""
    keep = torch.zeros_like(u_a, dtype=torch.bool)
    finite = torch.isfinite(u_a) & torch.isfinite(u_e)
    for bi in range(n_batch):
        sel = (b_ids == bi) & finite
        if not bool(sel.any()):
            continue
        ta = torch.quantile(u_a[sel].double(), qa)
        te = torch.quantile(u_e[sel].double(), qe)
        keep[sel] = (u_a[sel].double() <= ta) & (u_e[sel].double() <= te)
    return keep


# ----------------------------------------------------------------------------------------------
# The model
# ----------------------------------------------------------------------------------------------


class SureModel(nn.Module):
    """SURE: `backbone`, `coarse` (layers), `fusion`, `head` (x, y).

    forward(img_a, img_b, pairs=None) with images `[N, C, H, W]` holding pixel values in
    [0, 255] (float or uint8; C = 1 for `gray255`, 3 for `rgb_imagenet`). `pairs = (b, i, j)`
    runs the head on the given coarse pairs (e.g. ground truth during training, as LoFTR does)
    instead of the predicted matches. Returns a dict with every stage (see `forward`).
    """

    def __init__(self, cfg: SureConfig):
        super().__init__()
        self.cfg = cfg.validate()
        self.backbone = Backbone(cfg)
        self.coarse = CoarseTransformer(cfg)
        self.fusion = SpatialFusion(cfg)
        self.head = EvidentialHead(cfg)
        self.register_buffer("_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    # -- preprocessing ---------------------------------------------------------------------
    def preprocess(self, img: torch.Tensor) -> torch.Tensor:
        """`gray255`: x / 255. `rgb_imagenet`: (x / 255 - mean) / std (a gray frame is repeated)."""
        if img.dim() != 4:
            raise ValueError(f"image must be [N, C, H, W], got {tuple(img.shape)}")
        coarse_grid(img.shape[2], img.shape[3])
        x = img.float() / 255.0
        if self.cfg.input == "gray255":
            if x.shape[1] != 1:
                raise ValueError(f"config {self.cfg.name} takes 1-channel frames, got {x.shape[1]}")
            return x
        if x.shape[1] == 1:
            x = x.expand(-1, 3, -1, -1)
        if x.shape[1] != 3:
            raise ValueError(f"config {self.cfg.name} takes RGB frames, got {x.shape[1]} channels")
        return (x - self._mean) / self._std

    # -- stages -----------------------------------------------------------------------------
    def extract(self, xa: torch.Tensor, xb: torch.Tensor):
        if xa.shape == xb.shape:  # one batch: the BN statistics see both images, as E-LoFTR
            f2, f4, f8 = self.backbone(torch.cat([xa, xb], dim=0))
            n = xa.shape[0]
            return (f2[:n], f4[:n], f8[:n]), (f2[n:], f4[n:], f8[n:])
        return self.backbone(xa), self.backbone(xb)

    def fine_vectors(self, out: Dict[str, torch.Tensor], b: torch.Tensor, i: torch.Tensor,
                     j: torch.Tensor) -> torch.Tensor:
        """v = cat(fine_A[b, :, i], fine_B[b, :, j]) `[M, 2 c_f]` (see `EvidentialHead`)."""
        fa = out["fine_a"].flatten(2)
        fb = out["fine_b"].flatten(2)
        if self.cfg.fine_input == "fused_plus_coarse":
            fa = fa + out["coarse_a"].flatten(2)
            fb = fb + out["coarse_b"].flatten(2)
        return torch.cat([fa[b, :, i], fb[b, :, j]], dim=1)

    def refine(self, out: Dict[str, torch.Tensor], b: torch.Tensor, i: torch.Tensor,
               j: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Head outputs for the coarse pairs (b, i, j) of a forward output (A -> B direction;
        with `bidirectional` the B -> A rows follow, from v' = cat(fine_B[j], fine_A[i]))."""
        v = self.fine_vectors(out, b, i, j)
        if self.cfg.bidirectional:
            c = self.cfg.c_f
            v = torch.cat([v, torch.cat([v[:, c:], v[:, :c]], dim=1)], dim=0)
        res = self.head(v)
        res["head_in"] = v
        return res

    def forward(self, img_a: torch.Tensor, img_b: torch.Tensor,
                pairs: Optional[Tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = None) -> Dict[str, torch.Tensor]:
        """Keys (N = batch, L = S = H8 W8, M = number of refined matches):

        feat_{2,4,8}_{a,b}: backbone F(1/2), F(1/4), F(1/8) `[N, C, h, w]`;
        coarse_{a,b}_{l}: output of coarse layer l `[N, d, H8, W8]`; coarse_{a,b}: last one;
        sim `[N, L, S]`, conf `[N, L, S]` (dual softmax P);
        match_b, match_i, match_j, match_conf: predicted coarse matches (MNN / top-k);
        fused_{a,b} (F_fused), fine_{a,b} (F_f) `[N, c_f, H8, W8]`;
        head_b, head_i, head_j: the pairs given to the head (predicted or `pairs`);
        head_in `[M, 2 c_f]`, head_x, head_y `[M, N_bins + 3]`, psi, eta, kappa, rho `[M, 2]`,
        u_a, u_e `[M]`; pts_a, pts_b `[M, 2]` pixel (x, y), pts_conf `[M]`, pts_b_ids `[M]`;
        keep `[M]` bool (uncertainty filter).
        """
        cfg = self.cfg
        xa, xb = self.preprocess(img_a), self.preprocess(img_b)
        (f2a, f4a, f8a), (f2b, f4b, f8b) = self.extract(xa, xb)
        out: Dict[str, torch.Tensor] = {
            "feat_2_a": f2a, "feat_4_a": f4a, "feat_8_a": f8a,
            "feat_2_b": f2b, "feat_4_b": f4b, "feat_8_b": f8b,
        }
        ca, cb, per_layer = self.coarse(f8a, f8b)
        for l, (la, lb) in enumerate(per_layer):
            out[f"coarse_a_{l}"], out[f"coarse_b_{l}"] = la, lb
        out["coarse_a"], out["coarse_b"] = ca, cb
        grid_a, grid_b = tuple(ca.shape[2:]), tuple(cb.shape[2:])
        sim = coarse_similarity(ca.flatten(2).transpose(1, 2), cb.flatten(2).transpose(1, 2), cfg.tau)
        conf = dual_softmax(sim)
        out["sim"], out["conf"] = sim, conf
        mb, mi, mj = select_coarse_matches(conf.detach(), grid_a, grid_b, cfg)
        out["match_b"], out["match_i"], out["match_j"] = mb, mi, mj
        out["match_conf"] = conf[mb, mi, mj]

        out["fused_a"], out["fine_a"] = self.fusion(f2a, f4a, f8a)
        out["fused_b"], out["fine_b"] = self.fusion(f2b, f4b, f8b)

        hb, hi, hj = (mb, mi, mj) if pairs is None else pairs
        out["head_b"], out["head_i"], out["head_j"] = hb, hi, hj
        out.update(self.refine(out, hb, hi, hj))

        psi = out["psi"]
        m = hb.shape[0]
        pa, pb = cell_centres(hi, grid_a[1]), cell_centres(hj, grid_b[1])
        if cfg.bidirectional:
            pts_a = torch.cat([pa, pa + 8.0 * psi[m:]], dim=0)
            pts_b = torch.cat([pb + 8.0 * psi[:m], pb], dim=0)
            b_ids = torch.cat([hb, hb])
            pconf = torch.cat([conf[hb, hi, hj]] * 2)
        else:
            pts_a, pts_b, b_ids, pconf = pa, pb + 8.0 * psi, hb, conf[hb, hi, hj]
        out["pts_a"], out["pts_b"], out["pts_b_ids"], out["pts_conf"] = pts_a, pts_b, b_ids, pconf
        out["keep"] = uncertainty_filter(out["u_a"].detach(), out["u_e"].detach(), b_ids, img_a.shape[0],
                                         cfg.quantile_a, cfg.quantile_e)
        return out

    # -- deployment -------------------------------------------------------------------------
    def reparameterize(self) -> "SureModel":
        """Fuse every RepVGG block into one 3x3 conv with bias (in place)."""
        self.backbone.fuse()
        return self

    def fuse_for_export(self) -> "SureModel":
        """RepVGG fusion plus every BatchNorm folded (fusion merge/residual, head); eval mode."""
        self.eval()
        self.reparameterize()
        self.fusion.fold_bn()
        self.head.fold_bn()
        return self

    @property
    def is_fused(self) -> bool:
        return all(b.is_fused for s in self.backbone.stages() for b in s)


def build_model(cfg: SureConfig | str, seed: Optional[int] = None) -> SureModel:
    if isinstance(cfg, str):
        cfg = get_config(cfg)
    if seed is not None:
        torch.manual_seed(seed)
    return SureModel(cfg)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@torch.no_grad()
def measure_macs(model: SureModel, height: int, width: int, n_matches: Optional[int] = None) -> Dict[str, int]:
    """MACs of one frame pair (batch 1) at height x width, from random frames.

    The head runs on `n_matches` pairs (default: 0.35 of the coarse cells, a dense upper
    estimate; per-match head cost is also reported as `head_per_match`).
    """
    was_training = model.training
    model.eval()
    g = torch.Generator().manual_seed(0)
    c = model.cfg.in_channels
    dev = next(model.parameters()).device
    a = torch.randint(0, 256, (1, c, height, width), generator=g).float().to(dev)
    b = torch.randint(0, 256, (1, c, height, width), generator=g).float().to(dev)
    h8, w8 = coarse_grid(height, width)
    m = n_matches if n_matches is not None else int(0.35 * h8 * w8)
    ids = (torch.arange(m) % (h8 * w8)).to(dev)
    pairs = (torch.zeros(m, dtype=torch.long, device=dev), ids, ids)
    with count_macs(model) as cnt:
        model(a, b, pairs=pairs)
    with count_macs(model) as one:
        zf = {"fine": model.cfg.c_f, "coarse": model.cfg.d_model}
        out = {f"{k}_{s}": torch.zeros(1, c, 1, 1, device=dev) for k, c in zf.items() for s in ("a", "b")}
        z = torch.zeros(1, dtype=torch.long, device=dev)
        model.refine(out, z, z, z)
    res = dict(cnt)
    res["head_per_match"] = one.get("linear", 0)
    res["n_matches"] = m
    res["total"] = sum(v for k, v in cnt.items())
    model.train(was_training)
    return res


def report(names: Sequence[str], sizes: Sequence[Tuple[int, int]]) -> str:
    lines = []
    for name in names:
        model = build_model(name, seed=0)
        n_train = count_parameters(model)
        model.fuse_for_export()
        n_fused = count_parameters(model)
        lines.append(f"{name}: {n_train} parameters (training form), {n_fused} (fused, BN folded)")
        for (w, h) in sizes:
            r = measure_macs(model, h, w)
            parts = ", ".join(f"{k} {r.get(k, 0) / 1e6:.2f} M" for k in ("conv", "linear", "attention", "similarity"))
            lines.append(f"  {w}x{h}: {r['total'] / 1e6:.1f} M MACs per pair ({parts}; "
                         f"head on {r['n_matches']} matches, {r['head_per_match']} MACs per match)")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description="SURE reference model facts")
    ap.add_argument("--report", action="store_true", help="print parameter counts and MACs")
    ap.add_argument("--config", nargs="*", default=["tiny", "paper"])
    ap.add_argument("--size", nargs="*", default=["320x240", "160x120"], help="WxH")
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.size]
    torch.set_num_threads(max(1, torch.get_num_threads()))
    print(report(args.config, sizes))


if __name__ == "__main__":
    main()
