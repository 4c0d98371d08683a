"""Deterministic synthetic frame pairs related by a known homography (numpy only).

The texture is a continuous function T(x, y) (value noise over several octaves plus sharp-edged
discs), so frame B is rendered exactly as B(p) = T(H^-1 p) rather than by resampling A: the
homography H (A -> B pixel coordinates) is exact. Used for golden vectors and tests; it does
not depend on the data pool.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SyntheticPair:
    frame_a: np.ndarray  # [H, W] uint8
    frame_b: np.ndarray  # [H, W] uint8
    homography: np.ndarray  # [3, 3] float64, maps pixel (x, y, 1) of A to B
    seed: int


class _Texture:
    def __init__(self, rng: np.random.Generator, extent: float):
        self.octaves = []
        for cell, amp in ((48.0, 0.45), (20.0, 0.3), (8.0, 0.2), (3.5, 0.1)):
            n = int(1.6 * extent / cell) + 6
            off = rng.uniform(0, cell, size=2) + 0.3 * extent
            self.octaves.append((cell, amp, rng.uniform(-1.0, 1.0, size=(n, n)), off))
        k = 60
        self.discs = (rng.uniform(-0.25 * extent, 1.25 * extent, size=(k, 2)), rng.uniform(4.0, 22.0, size=k),
                      rng.uniform(-0.5, 0.5, size=k))

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        v = np.zeros_like(x)
        for cell, amp, grid, off in self.octaves:
            gx = (x + off[0]) / cell + 2.0
            gy = (y + off[1]) / cell + 2.0
            n = grid.shape[0]
            gx = np.clip(gx, 0, n - 1.001)
            gy = np.clip(gy, 0, n - 1.001)
            x0, y0 = np.floor(gx).astype(np.int64), np.floor(gy).astype(np.int64)
            fx, fy = gx - x0, gy - y0
            fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)  # smoothstep
            g00, g01 = grid[y0, x0], grid[y0, x0 + 1]
            g10, g11 = grid[y0 + 1, x0], grid[y0 + 1, x0 + 1]
            v += amp * ((g00 * (1 - fx) + g01 * fx) * (1 - fy) + (g10 * (1 - fx) + g11 * fx) * fy)
        centres, radii, levels = self.discs
        for (cx, cy), r, lv in zip(centres, radii, levels):
            inside = (x - cx) ** 2 + (y - cy) ** 2 < r * r
            v = np.where(inside, v + lv, v)
        return v


def random_homography(rng: np.random.Generator, width: int, height: int, strength: float = 1.0) -> np.ndarray:
    """A mild homography about the frame centre: rotation, scale, translation, perspective."""
    ang = np.deg2rad(rng.uniform(-6, 6) * strength)
    s = 1.0 + rng.uniform(-0.06, 0.06) * strength
    tx, ty = rng.uniform(-0.04, 0.04, size=2) * np.array([width, height]) * strength
    px, py = rng.uniform(-2e-4, 2e-4, size=2) * strength * 320.0 / max(width, height)
    c = np.array([[1, 0, -width / 2], [0, 1, -height / 2], [0, 0, 1]], dtype=np.float64)
    r = np.array([[s * np.cos(ang), -s * np.sin(ang), tx], [s * np.sin(ang), s * np.cos(ang), ty], [px, py, 1.0]])
    return np.linalg.inv(c) @ r @ c


def render(texture: _Texture, width: int, height: int, inv_h: np.ndarray) -> np.ndarray:
    """Frame whose pixel centre p = (x + 0.5, y + 0.5) shows T(inv_h p), 4x supersampled."""
    acc = np.zeros((height, width), dtype=np.float64)
    for sy in (0.125, 0.375, 0.625, 0.875):
        for sx in (0.125, 0.375, 0.625, 0.875):
            xs, ys = np.meshgrid(np.arange(width) + sx, np.arange(height) + sy)
            q = inv_h @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
            acc += texture(q[0] / q[2], q[1] / q[2]).reshape(height, width)
    acc /= 16.0
    return np.clip(128.0 + 150.0 * acc, 0, 255).round().astype(np.uint8)


def synthetic_pair(seed: int, width: int, height: int, strength: float = 1.0) -> SyntheticPair:
    rng = np.random.default_rng(seed)
    tex = _Texture(rng, float(max(width, height)))
    h = random_homography(rng, width, height, strength)
    a = render(tex, width, height, np.eye(3))
    b = render(tex, width, height, np.linalg.inv(h))
    return SyntheticPair(a, b, h, seed)


def coarse_targets(h: np.ndarray, width: int, height: int, border: int = 0):
    """For each A cell centre, the B cell that H maps it into (-1 if outside B) and the offset
    of the warped point from that B cell's centre in cell units (x, y), each in [-0.5, 0.5)."""
    h8, w8 = height // 8, width // 8
    ii = np.arange(h8 * w8)
    pa = np.stack([8.0 * (ii % w8 + 0.5), 8.0 * (ii // w8 + 0.5), np.ones(ii.size)])
    q = h @ pa
    xb, yb = q[0] / q[2], q[1] / q[2]
    cb, rb = np.floor(xb / 8.0).astype(np.int64), np.floor(yb / 8.0).astype(np.int64)
    ok = (cb >= border) & (cb < w8 - border) & (rb >= border) & (rb < h8 - border)
    j = np.where(ok, rb * w8 + cb, -1)
    off = np.stack([xb / 8.0 - (cb + 0.5), yb / 8.0 - (rb + 0.5)], axis=1)
    return j, off
