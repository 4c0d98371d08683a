"""tools/sure_ref/render.py: the rendered pose pairs' ground truth is exact (depth reprojected
with the relative pose lands where the second view sees the same surface), the layout is what
`sure eval pose` reads, and the committed `tests/data/pose-mini` follows it.

Run: tools/.venv/bin/python -m pytest tools/tests/test_render.py (about 20 s).
"""

from pathlib import Path

import cv2
import numpy as np

from sure_ref import render as R

REPO = Path(__file__).resolve().parents[2]


def textures(n=4, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = cv2.resize(rng.integers(0, 255, (40, 60), dtype=np.uint8), (480, 320),
                       interpolation=cv2.INTER_CUBIC)
        out.append(t)
    return out


def test_depth_reprojects_consistently_with_the_relative_pose():
    rng = np.random.default_rng(3)
    img0, img1, k, r, t, d0, d1 = R.sample_pair(textures(), rng, 160, 120)
    assert img0.shape == img1.shape == (120, 160)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and abs(np.linalg.det(r) - 1) < 1e-9
    assert np.isfinite(d0).all() and np.isfinite(d1).all()
    v, u = np.mgrid[4:116:6, 4:156:6]
    z = d0[v, u]
    p = np.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z], -1).reshape(-1, 3)
    q = p @ r.T + t
    x = k[0, 0] * q[:, 0] / q[:, 2] + k[0, 2]
    y = k[1, 1] * q[:, 1] / q[:, 2] + k[1, 2]
    inside = (q[:, 2] > 0) & (x >= 1) & (x <= 158) & (y >= 1) & (y <= 118)
    seen = d1[np.rint(y[inside]).astype(int), np.rint(x[inside]).astype(int)]
    rel = np.abs(seen - q[inside, 2]) / q[inside, 2]
    # Visible points agree to the rounding of the pixel; occluded ones (another surface in
    # front in view 1) are closer, never farther.
    assert inside.sum() > 100
    # (True pose: 0.97 here; the rotation off by 3 degrees: 0.70.)
    assert np.mean(rel < 0.03) > 0.9, np.mean(rel < 0.03)


def test_write_pose_set_layout(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for i, t in enumerate(textures(3, seed=1)):
        cv2.imwrite(str(src / f"t{i}.png"), t)
    n = R.write_pose_set(sorted(src.glob("*.png")), tmp_path / "out", 2, 160, 120, seed=5)
    assert n == 2
    lines = (tmp_path / "out" / "pairs_calibrated.txt").read_text().splitlines()
    assert len(lines) == 2
    for line in lines:
        c = line.split()
        assert len(c) == 32
        assert (tmp_path / "out" / "images" / c[0]).is_file()
        v = np.array([float(x) for x in c[2:]])
        rot = v[18:27].reshape(3, 3)
        assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-9)


def test_committed_pose_mini_is_in_the_layout():
    root = REPO / "tests" / "data" / "pose-mini"
    lines = (root / "pairs_calibrated.txt").read_text().splitlines()
    assert len(lines) == 6
    for line in lines:
        c = line.split()
        assert len(c) == 32
        for name in c[:2]:
            img = cv2.imread(str(root / "images" / name), cv2.IMREAD_GRAYSCALE)
            assert img is not None and img.shape == (240, 320)
