"""Ground truth for SURE from a known homography (paper section III-E, with H instead of depth).

Coordinates. The model reports cell centres as `8 * (j + 0.5)` (docs/MODEL.md), i.e. in the
"continuous" convention where pixel k covers [k, k + 1). Homographies in this project (the
data sampler, cv2.warpPerspective, HPatches files) use OpenCV's convention, pixel centres at
integers. A point p in model coordinates is `p - offset` in H's coordinates, offset = 0.5 by
default; pass offset = 0 for an H that is already in model coordinates.

Targets, for the cells of A (grid h_a x w_a, row-major index i = r * w_a + c) and B:

* q_i = H(p_i) with p_i the centre of A cell i (model coordinates, via the offset);
  j(i) = the B cell that contains q_i. (i, j(i)) is a coarse match iff q_i lies inside B and
  the centre of B cell j(i), warped back by H^-1, lies inside A cell i (mutual).
* the fine target of that match is y = (q_i - centre(j(i))) / cell, per axis, in [-0.5, 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import torch


def grid_centres(h8: int, w8: int, cell: int = 8, device=None) -> torch.Tensor:
    """[h8 * w8, 2] (x, y) centres `cell * (c + 0.5, r + 0.5)` in row-major cell order."""
    r = torch.arange(h8, device=device, dtype=torch.float64)
    c = torch.arange(w8, device=device, dtype=torch.float64)
    rr, cc = torch.meshgrid(r, c, indexing="ij")
    return cell * torch.stack([cc.reshape(-1) + 0.5, rr.reshape(-1) + 0.5], dim=1)


def warp(hm: torch.Tensor, pts: torch.Tensor, offset: float = 0.5) -> torch.Tensor:
    """Applies H `[N, 3, 3]` (in coordinates shifted by -offset) to pts `[N, P, 2]` or `[P, 2]`
    given in model coordinates; returns `[N, P, 2]` in model coordinates. Points that map to
    or behind infinity (w <= 1e-9) come back as NaN."""
    hm = hm.to(torch.float64)
    if pts.dim() == 2:
        pts = pts[None].expand(hm.shape[0], -1, -1)
    p = pts.to(torch.float64) - offset
    ph = torch.cat([p, torch.ones_like(p[..., :1])], dim=-1) @ hm.transpose(1, 2)
    w = ph[..., 2:3]
    out = ph[..., :2] / w + offset
    return torch.where(w > 1e-9, out, torch.full_like(out, float("nan")))


@dataclass
class GroundTruth:
    conf: torch.Tensor  # [N, L, S] bool, the coarse matches
    b: torch.Tensor  # [M] batch index of each match (ordered by batch, then A cell)
    i: torch.Tensor  # [M] A cell index
    j: torch.Tensor  # [M] B cell index
    fine: torch.Tensor  # [M, 2] float32 target offset (x, y) in cell units, in [-0.5, 0.5)
    pts_a: torch.Tensor  # [M, 2] model coordinates of the A cell centre
    pts_b: torch.Tensor  # [M, 2] model coordinates of its exact image in B


def homography_gt(h_ab: torch.Tensor, size_a: Tuple[int, int], size_b: Tuple[int, int],
                  cell: int = 8, offset: float = 0.5) -> GroundTruth:
    """Coarse and fine targets for H_ab `[N, 3, 3]` (A pixel -> B pixel); sizes are (H, W)."""
    if h_ab.dim() != 3 or h_ab.shape[1:] != (3, 3):
        raise ValueError(f"h_ab must be [N, 3, 3], got {tuple(h_ab.shape)}")
    (ha, wa), (hb, wb) = size_a, size_b
    if ha % cell or wa % cell or hb % cell or wb % cell:
        raise ValueError(f"image sizes {size_a}, {size_b} must be multiples of {cell}")
    n, dev = h_ab.shape[0], h_ab.device
    h8a, w8a, h8b, w8b = ha // cell, wa // cell, hb // cell, wb // cell
    ca = grid_centres(h8a, w8a, cell, dev)  # [L, 2]
    q = warp(h_ab, ca, offset)  # [N, L, 2]
    inside = ((q[..., 0] >= 0) & (q[..., 0] < wb) & (q[..., 1] >= 0) & (q[..., 1] < hb)
              & torch.isfinite(q).all(dim=-1))
    qs = torch.nan_to_num(q, nan=-1.0)
    jc = torch.floor(qs[..., 0] / cell).clamp(0, w8b - 1).long()
    jr = torch.floor(qs[..., 1] / cell).clamp(0, h8b - 1).long()
    j = jr * w8b + jc  # [N, L]
    cb = grid_centres(h8b, w8b, cell, dev)[j]  # [N, L, 2] centre of the B cell
    back = warp(torch.linalg.inv(h_ab.to(torch.float64)), cb, offset)  # [N, L, 2]
    backs = torch.nan_to_num(back, nan=-1e9)
    ic = torch.floor(backs[..., 0] / cell)
    ir = torch.floor(backs[..., 1] / cell)
    cols = torch.arange(w8a, device=dev).repeat(h8a)
    rows = torch.arange(h8a, device=dev).repeat_interleave(w8a)
    mutual = (ic == cols[None]) & (ir == rows[None])
    valid = inside & mutual  # [N, L]
    b_ids, i_ids = torch.nonzero(valid, as_tuple=True)
    j_ids = j[b_ids, i_ids]
    conf = torch.zeros(n, h8a * w8a, h8b * w8b, dtype=torch.bool, device=dev)
    conf[b_ids, i_ids, j_ids] = True
    fine = ((q[b_ids, i_ids] - cb[b_ids, i_ids]) / cell).to(torch.float32)
    return GroundTruth(conf, b_ids, i_ids, j_ids, fine, ca[i_ids].to(torch.float32),
                       q[b_ids, i_ids].to(torch.float32))


def match_targets(h_ab: torch.Tensor, b: torch.Tensor, i: torch.Tensor, j: torch.Tensor,
                  size_a: Tuple[int, int], size_b: Tuple[int, int], cell: int = 8,
                  offset: float = 0.5, clip: float = 4.0) -> Tuple[torch.Tensor, torch.Tensor]:
    """Fine targets for arbitrary coarse pairs (b, i, j), e.g. the matcher's own matches.

    y = (H(centre of A cell i) - centre of B cell j) / cell per axis (x, y), in cell units,
    like `homography_gt`'s `fine`, but for a wrong coarse match it lies outside [-0.5, 0.5):
    a match one cell off has |y| about 1. Each axis is clipped to [-clip, clip] so that a
    match to the far side of the frame does not dominate a batch. Returns (y `[M, 2]`
    float32, valid `[M]` bool: False where the A centre maps to or behind infinity)."""
    (_, wa), (_, wb) = size_a, size_b
    w8a, w8b = wa // cell, wb // cell
    if b.numel() == 0:
        return torch.zeros(0, 2), torch.zeros(0, dtype=torch.bool)
    ca = cell * torch.stack([(i % w8a).double() + 0.5, torch.div(i, w8a, rounding_mode="floor").double() + 0.5], 1)
    cb = cell * torch.stack([(j % w8b).double() + 0.5, torch.div(j, w8b, rounding_mode="floor").double() + 0.5], 1)
    hb = h_ab.to(torch.float64)[b]  # [M, 3, 3]
    q = warp(hb, ca[:, None], offset)[:, 0]  # [M, 2]
    valid = torch.isfinite(q).all(dim=1)
    y = ((torch.nan_to_num(q, nan=0.0) - cb) / cell).clamp(-clip, clip)
    return y.to(torch.float32), valid
