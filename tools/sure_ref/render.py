"""Rendered non-planar scenes with exact relative poses, for `sure eval pose`.

Each scene is a textured "yard": a ground plane, a back wall, two side walls turned towards the
camera and three to five boxes standing on the ground at different depths, every face textured
with a crop of a pool image. Two pinhole cameras look at it from poses that differ by a
rotation of 4 to 18 degrees and a translation of 4 to 12 % of the scene depth in a random
direction (sideways, vertical and forward motion all occur). Each view is ray-cast at twice the
output resolution (nearest face, bilinear texture lookup) and reduced by area averaging, so
that edges are antialiased; depth is exact.

Conventions (those of `sure_geometry::pose` and of MegaDepth-1500 as glue-factory publishes
it): a world point X is `R_i X + t_i` in camera i (x right, y down, z forward); the relative
pose maps camera 0 to camera 1, `R = R_1 R_0^T`, `t = t_1 - R t_0`; pixel centres sit at
integers (`K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`, `cx = (w - 1) / 2`).

Written layout (glue-factory's `megadepth1500`): `images/<name>.png` and
`pairs_calibrated.txt`, one line per pair: `name0 name1 K0[9] K1[9] R[9] t[3]`, row-major.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Sequence, Tuple

import cv2
import numpy as np


@dataclass
class Face:
    """A textured rectangle: `origin + a e1 + b e2` for `a` in [0, w], `b` in [0, h]."""

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    w: float
    h: float
    texture: np.ndarray  # float32 gray, 0..255


def rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    r, _ = cv2.Rodrigues(a * np.deg2rad(deg))
    return r


def texture_crop(img: np.ndarray, aspect: float, rng: np.random.Generator,
                 min_side: int = 160) -> np.ndarray:
    """A random crop of `img` with the face's aspect (w / h), at least `min_side` px tall."""
    ih, iw = img.shape[:2]
    h = int(rng.uniform(0.5, 1.0) * ih)
    w = int(h * aspect)
    if w > iw:
        w = iw
        h = max(8, int(w / aspect))
    y = int(rng.integers(0, ih - h + 1))
    x = int(rng.integers(0, iw - w + 1))
    crop = img[y:y + h, x:x + w].astype(np.float32)
    if crop.shape[0] < min_side:
        s = min_side / crop.shape[0]
        crop = cv2.resize(crop, (max(2, int(crop.shape[1] * s)), min_side), interpolation=cv2.INTER_CUBIC)
    return crop


def box_faces(centre: np.ndarray, size: np.ndarray, yaw: float, textures, rng) -> List[Face]:
    """The four sides and the top of a box standing on the ground (y is down)."""
    r = rotation([0, 1, 0], yaw)
    sx, sy, sz = size
    # Corners in the box frame: x right, y down (0 at the ground, -sy at the top), z forward.
    def p(x, y, z):
        return centre + r @ np.array([x, y, z], float)
    faces = []
    quads = [  # origin, e1 end, e2 end (e1 along the width, e2 downwards)
        (p(-sx / 2, -sy, -sz / 2), p(sx / 2, -sy, -sz / 2), p(-sx / 2, 0, -sz / 2)),   # front
        (p(sx / 2, -sy, sz / 2), p(-sx / 2, -sy, sz / 2), p(sx / 2, 0, sz / 2)),       # back
        (p(-sx / 2, -sy, sz / 2), p(-sx / 2, -sy, -sz / 2), p(-sx / 2, 0, sz / 2)),    # left
        (p(sx / 2, -sy, -sz / 2), p(sx / 2, -sy, sz / 2), p(sx / 2, 0, -sz / 2)),      # right
        (p(-sx / 2, -sy, sz / 2), p(sx / 2, -sy, sz / 2), p(-sx / 2, -sy, -sz / 2)),   # top
    ]
    for o, a, b in quads:
        e1, e2 = a - o, b - o
        w, h = np.linalg.norm(e1), np.linalg.norm(e2)
        tex = texture_crop(textures[int(rng.integers(len(textures)))], w / h, rng)
        faces.append(Face(o, e1 / w, e2 / h, w, h, tex))
    return faces


def make_scene(textures: Sequence[np.ndarray], rng: np.random.Generator) -> List[Face]:
    faces: List[Face] = []

    def quad(o, e1, e2, w, h):
        e1 = np.asarray(e1, float) / np.linalg.norm(e1)
        e2 = np.asarray(e2, float) / np.linalg.norm(e2)
        tex = texture_crop(textures[int(rng.integers(len(textures)))], w / h, rng, min_side=320)
        faces.append(Face(np.asarray(o, float), e1, e2, w, h, tex))

    ground = rng.uniform(1.2, 1.8)      # camera height above the ground
    back = rng.uniform(11.0, 15.0)      # distance of the back wall
    top = ground - rng.uniform(6.0, 8.0)
    quad([-12, ground, 0.5], [1, 0, 0], [0, 0, 1], 24, back - 0.5)            # ground
    quad([-12, top, back], [1, 0, 0], [0, 1, 0], 24, ground - top)             # back wall
    for side in (-1, 1):                                                       # side walls
        x0 = side * rng.uniform(4.5, 6.5)
        turn = side * rng.uniform(25, 50)
        d = rotation([0, 1, 0], turn) @ np.array([0, 0, 1.0])
        length = back / max(d[2], 0.3)
        o = np.array([x0, top, 1.0])
        quad(o, d, [0, 1, 0], length, ground - top)
    for _ in range(int(rng.integers(3, 6))):
        z = rng.uniform(4.0, 9.0)
        x = rng.uniform(-0.45, 0.45) * z
        size = np.array([rng.uniform(0.8, 2.2), rng.uniform(0.8, 2.5), rng.uniform(0.8, 2.2)])
        faces += box_faces(np.array([x, ground, z]), size, rng.uniform(-40, 40), textures, rng)
    return faces


def cast(faces: Sequence[Face], k: np.ndarray, r: np.ndarray, t: np.ndarray, w: int, h: int
         ) -> Tuple[np.ndarray, np.ndarray]:
    """Ray-casts `faces` into a `w` x `h` view of camera `(k, r, t)`: gray image and depth."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
    d = rays @ r  # world directions (R^T ray), per pixel
    c = -r.T @ t
    best = np.full((h, w), np.inf)
    image = np.zeros((h, w), np.float32)
    for f in faces:
        n = np.cross(f.e1, f.e2)
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = ((f.origin - c) @ n) / denom
        x = c + d * lam[..., None]
        a = (x - f.origin) @ f.e1
        b = (x - f.origin) @ f.e2
        hit = (lam > 1e-6) & (a >= 0) & (a <= f.w) & (b >= 0) & (b <= f.h) & (lam < best)
        if not hit.any():
            continue
        th, tw = f.texture.shape[:2]
        mx = (a / f.w * (tw - 1)).astype(np.float32)
        my = (b / f.h * (th - 1)).astype(np.float32)
        val = cv2.remap(f.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        image[hit] = val[hit]
        best[hit] = lam[hit]
    depth = best  # rays have z = 1 in the camera: lambda is the depth
    return image, depth


def render(faces, k: np.ndarray, r: np.ndarray, t: np.ndarray, w: int, h: int, ss: int = 2):
    """`cast` at `ss` times the resolution, reduced by area averaging (antialiased)."""
    kk = k.copy()
    kk[0, 0] *= ss
    kk[1, 1] *= ss
    kk[0, 2] = (k[0, 2] + 0.5) * ss - 0.5
    kk[1, 2] = (k[1, 2] + 0.5) * ss - 0.5
    img, depth = cast(faces, kk, r, t, w * ss, h * ss)
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    depth = depth.reshape(h, ss, w, ss).min(axis=(1, 3))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), depth


def covisible(depth0: np.ndarray, k: np.ndarray, r: np.ndarray, t: np.ndarray, step: int = 8) -> float:
    """Fraction of view 0's pixels (on a grid) that land inside view 1."""
    h, w = depth0.shape
    v, u = np.mgrid[0:h:step, 0:w:step]
    z = depth0[v, u]
    ok = np.isfinite(z)
    p = np.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z], -1)[ok]
    q = p @ r.T + t
    front = q[:, 2] > 0.1
    x = k[0, 0] * q[:, 0] / np.maximum(q[:, 2], 1e-9) + k[0, 2]
    y = k[1, 1] * q[:, 1] / np.maximum(q[:, 2], 1e-9) + k[1, 2]
    inside = front & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    return float(inside.sum()) / max(1, u.size)


def sample_pair(textures, rng: np.random.Generator, w: int, h: int, focal_ratio: float = 0.8):
    """One scene and two views: (image0, image1, K, R, t, depth0, depth1), the relative pose
    0 -> 1 and both views' exact depths."""
    f = focal_ratio * w
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], float)
    while True:
        faces = make_scene(textures, rng)
        # Camera 0 near the origin, looking slightly down and to a side.
        r0 = rotation([0, 1, 0], rng.uniform(-10, 10)) @ rotation([1, 0, 0], rng.uniform(-14, 0))
        r0 = r0.T
        c0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), 0.0])
        t0 = -r0 @ c0
        axis = rng.normal(size=3)
        axis[1] *= 2.0  # mostly yaw
        dr = rotation(axis, rng.uniform(4, 18))
        r1 = dr @ r0
        move = rng.normal(size=3)
        move /= np.linalg.norm(move)
        c1 = c0 + move * rng.uniform(0.4, 1.2)
        t1 = -r1 @ c1
        img0, depth0 = render(faces, k, r0, t0, w, h)
        r = r1 @ r0.T
        t = t1 - r @ t0
        if not np.isfinite(depth0).all():
            continue  # a ray left the yard (sky): render again
        if covisible(depth0, k, r, t) < 0.4:
            continue
        img1, depth1 = render(faces, k, r1, t1, w, h)
        if not np.isfinite(depth1).all():
            continue
        return img0, img1, k, r, t, depth0, depth1


def write_pose_set(files: Sequence[Path], out: Path, n: int, w: int, h: int, seed: int) -> int:
    from .data import load_gray

    rng = np.random.default_rng(seed)
    textures = [load_gray(f) for f in files]
    (out / "images").mkdir(parents=True, exist_ok=True)
    lines = []
    for i in range(n):
        img0, img1, k, r, t, _, _ = sample_pair(textures, rng, w, h)
        names = (f"{i:03d}_0.png", f"{i:03d}_1.png")
        cv2.imwrite(str(out / "images" / names[0]), img0)
        cv2.imwrite(str(out / "images" / names[1]), img1)
        nums = np.concatenate([k.ravel(), k.ravel(), r.ravel(), t.ravel()])
        lines.append(" ".join(names) + " " + " ".join(f"{v:.12g}" for v in nums))
    (out / "pairs_calibrated.txt").write_text("\n".join(lines) + "\n")
    return n
