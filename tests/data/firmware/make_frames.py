"""Writes the firmware test's frame stream: 320x240 8-bit gray frames back to back (raw),
and the same stream at 160x120 (frames_160x120.raw).

    tools/.venv/bin/python tests/data/firmware/make_frames.py

Frame 0 is tests/data/regression/synth_011_a.png; frames 1 and 2 are it seen through the small
homographies H1, H2 below (a camera drifting); frame 3 is another scene (synth_013_a.png: the
match count drops, so the firmware re-keys); frame 4 is frame 3 through H4. Warps: OpenCV
bilinear, border replicated, rounded to u8. Deterministic: same OpenCV, same bytes (the
committed .raw file is what the tests use; this script documents how it was made).
"""

from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
REG = HERE.parent / "regression"
W, H = 320, 240


def homography(tx, ty, deg, scale, px=0.0, py=0.0):
    """Rotation by `deg` and scaling about the centre, then a shift, then a slight tilt."""
    c = np.array([[1, 0, W / 2], [0, 1, H / 2], [0, 0, 1]], dtype=np.float64)
    r = np.deg2rad(deg)
    rs = np.array(
        [[scale * np.cos(r), -scale * np.sin(r), 0], [scale * np.sin(r), scale * np.cos(r), 0], [0, 0, 1]]
    )
    t = np.array([[1, 0, tx], [0, 1, ty], [0, 0, 1]], dtype=np.float64)
    p = np.array([[1, 0, 0], [0, 1, 0], [px, py, 1]], dtype=np.float64)
    return p @ t @ c @ rs @ np.linalg.inv(c)


def gray(name):
    img = cv2.imread(str(REG / name), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (H, W), name
    return img


def warp(img, m):
    return cv2.warpPerspective(img, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


# H maps pixels of the key frame to pixels of the warped frame.
H1 = homography(6.0, -4.0, 2.0, 1.02)
H2 = homography(14.0, -9.0, 4.5, 1.05, 2e-5, -1e-5)
H4 = homography(-8.0, 5.0, -3.0, 0.98)


def main():
    k0 = gray("synth_011_a.png")
    k1 = gray("synth_013_a.png")
    frames = [k0, warp(k0, H1), warp(k0, H2), k1, warp(k1, H4)]
    out = HERE / "frames_320x240.raw"
    out.write_bytes(b"".join(f.tobytes() for f in frames))
    # The 160x120 stream (SURE_FRAME=160x120, the small-RAM fallback): the same frames,
    # area-averaged 2x2.
    small = HERE / "frames_160x120.raw"
    small.write_bytes(
        b"".join(cv2.resize(f, (W // 2, H // 2), interpolation=cv2.INTER_AREA).tobytes() for f in frames)
    )
    with open(HERE / "homographies.txt", "w") as f:
        f.write("# H mapping pixels of the frame's keyframe to the frame (frames 1, 2: key 0; 4: key 3)\n")
        for i, m in ((1, H1), (2, H2), (4, H4)):
            f.write(f"frame {i}: " + " ".join(f"{v:.10e}" for v in m.ravel()) + "\n")
    print(f"{out}: {len(frames)} frames, {out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
