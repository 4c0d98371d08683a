"""Rebuild the demo pair `a.png`, `b.png` and their homography `H_a_b.txt`.

Source: `pixels-l.webp` from the Debian package `gnome-backgrounds` (43.1-1), CC BY-SA 3.0,
one of the packages the project trains on (docs: /work/shared/DESIGN.md, "Data"), so the demo
pair is in-distribution, not a held-out evaluation.

    apt-get download gnome-backgrounds && dpkg-deb -x gnome-backgrounds_*.deb x
    tools/.venv/bin/python assets/demo/make_demo.py x/usr/share/backgrounds/gnome/pixels-l.webp

`H_a_b.txt` maps pixel coordinates of `a.png` to `b.png` (3x3, row-major, `b ~ H a`).
"""

import sys
from pathlib import Path

import cv2
import numpy as np

OUT = Path(__file__).resolve().parent
W, H = 320, 240
# Crop of the 4096x4096 source (x0, y0, width, height), 4:3, where the icons are.
CROP = (1100, 1250, 2400, 1800)
# Ground truth in a.png pixels: a rotation of 8 degrees about the centre, a scale of 0.9,
# a shift and a mild perspective, like a camera moving over the scene.
ANGLE, SCALE, SHIFT, PERSP = 8.0, 0.9, (10.0, -6.0), (2.0e-4, -1.5e-4)


def homography() -> np.ndarray:
    c = cv2.getRotationMatrix2D((W / 2, H / 2), ANGLE, SCALE)
    h = np.eye(3)
    h[:2] = c
    h[0, 2] += SHIFT[0]
    h[1, 2] += SHIFT[1]
    p = np.eye(3)
    p[2, :2] = PERSP
    # Perspective about the centre so the image stays in view.
    t = np.array([[1, 0, -W / 2], [0, 1, -H / 2], [0, 0, 1]], float)
    h = np.linalg.inv(t) @ p @ t @ h
    return h / h[2, 2]


def main() -> None:
    src = cv2.imread(sys.argv[1], cv2.IMREAD_COLOR)
    if src is None:
        raise SystemExit(f"cannot read {sys.argv[1]}")
    x0, y0, cw, ch = CROP
    crop = src[y0 : y0 + ch, x0 : x0 + cw]
    a = cv2.resize(crop, (W, H), interpolation=cv2.INTER_AREA)
    h = homography()
    s = np.diag([W / cw, H / ch, 1.0])
    m_hr = np.linalg.inv(s) @ h @ s
    b_hr = cv2.warpPerspective(crop, m_hr, (cw, ch), flags=cv2.INTER_LINEAR, borderValue=(40, 40, 40))
    b = cv2.resize(b_hr, (W, H), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(OUT / "a.png"), a, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    cv2.imwrite(str(OUT / "b.png"), b, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    np.savetxt(OUT / "H_a_b.txt", h, fmt="%.10e")


if __name__ == "__main__":
    main()
