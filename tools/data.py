#!/usr/bin/env python3
"""Builds the SURE training pool from Debian packages and writes HPatches-format sequences.

    python tools/data.py build                  # fetch + unpack + screen -> data/pool, data/manifest.json
    python tools/data.py hpatches               # val sequences -> data/hpatches-val (640x480)
    python tools/data.py hpatches --n 4 --size 320x240 --out tests/data/hpatches-mini
    python tools/data.py preview --out /tmp/pairs.png   # a sheet of sampled training pairs
    python tools/data.py pose                   # rendered non-planar pairs -> data/pose-val (640x480)
    python tools/data.py pose --n 6 --out tests/data/pose-mini --seed 77

Everything is cached: the .deb files in data/cache, the unpacked images in
data/cache/unpacked/<package>; rerunning `build` only re-screens. See `sure_ref/data.py`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sure_ref import data as D  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def parse_size(s: str):
    w, h = s.lower().split("x")
    return int(w), int(h)


def cmd_build(args) -> None:
    root = Path(args.root)
    t0 = time.time()
    for pkg in args.packages:
        if pkg not in D.PACKAGES:
            raise SystemExit(f"package {pkg!r} is not one of the allowed {D.PACKAGES}")
        size = D.package_size(pkg)
        print(f"{pkg}: download size {size / 1e6:.1f} MB")
    man = D.build_pool(root, args.packages, max_side=args.max_side, val_percent=args.val_percent)
    out = root / "manifest.json"
    out.write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    print(f"wrote {out} in {time.time() - t0:.0f} s")
    print(f"{'package':28s} {'files':>6s} {'kept':>5s}  rejected")
    for pkg, info in man["packages"].items():
        rej = ", ".join(f"{k} {v}" for k, v in sorted(info["rejected"].items()))
        print(f"{pkg:28s} {info['images']:6d} {info['kept']:5d}  {rej}")
    print(f"train {man['counts']['train']}  val {man['counts']['val']}")


def cmd_hpatches(args) -> None:
    root = Path(args.root)
    w, h = parse_size(args.size)
    files = D.pool_files(root, args.split)
    # Prefer the sources that cover the frame with the least upsampling (largest first).
    cover = {f: (lambda im: min(im.shape[0] / h, im.shape[1] / w))(D.load_gray(f)) for f in files}
    files = sorted(files, key=lambda f: (-cover[f], f.name))[:args.n]
    print(f"{sum(cover[f] >= 1 for f in files)} of the {len(files)} sources cover {w}x{h} unscaled")
    seqs = D.write_hpatches(files, Path(args.out), args.n, w, h, seed=args.seed)
    print(f"wrote {len(seqs)} sequences at {w}x{h} to {args.out}")


def cmd_pose(args) -> None:
    from sure_ref import render

    w, h = parse_size(args.size)
    files = D.pool_files(Path(args.root), args.split)
    n = render.write_pose_set(files, Path(args.out), args.n, w, h, seed=args.seed)
    print(f"wrote {n} rendered pairs at {w}x{h} (textures: {len(files)} {args.split} images) to {args.out}")


def cmd_preview(args) -> None:
    import cv2
    import numpy as np

    w, h = parse_size(args.size)
    sampler = D.PairSampler(D.pool_files(Path(args.root), args.split), w, h,
                            strength=args.strength, seed=args.seed)
    rows = []
    for _ in range(args.n):
        p = sampler.sample()
        # Draw a few A points and their images in B.
        a = cv2.cvtColor(p.a, cv2.COLOR_GRAY2BGR)
        b = cv2.cvtColor(p.b, cv2.COLOR_GRAY2BGR)
        pts = np.array([[x, y] for x in np.linspace(w * 0.2, w * 0.8, 4)
                        for y in np.linspace(h * 0.2, h * 0.8, 3)])
        q = D.warp_points(p.h_ab, pts)
        for (x, y), (u, v) in zip(pts, q):
            cv2.circle(a, (int(x), int(y)), 3, (0, 0, 255), -1)
            cv2.circle(b, (int(round(u)), int(round(v))), 3, (0, 0, 255), -1)
        rows.append(np.concatenate([a, b], axis=1))
    cv2.imwrite(args.out, np.concatenate(rows, axis=0))
    print(f"wrote {args.out}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--root", default=str(ROOT / "data"), help="data folder (default: data/)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="fetch, unpack, screen, dedupe, split; write manifest.json")
    b.add_argument("--packages", nargs="+", default=list(D.PACKAGES))
    b.add_argument("--max-side", type=int, default=1280)
    b.add_argument("--val-percent", type=int, default=10)
    b.set_defaults(fn=cmd_build)
    hp = sub.add_parser("hpatches", help="write HPatches-format sequences from a pool split")
    hp.add_argument("--out", default=str(ROOT / "data" / "hpatches-val"))
    hp.add_argument("--split", default="val")
    hp.add_argument("--n", type=int, default=30)
    hp.add_argument("--size", default="640x480")
    hp.add_argument("--seed", type=int, default=1234)
    hp.set_defaults(fn=cmd_hpatches)
    po = sub.add_parser("pose", help="render non-planar scenes with exact relative poses "
                        "(glue-factory's MegaDepth-1500 layout) from a pool split's textures")
    po.add_argument("--out", default=str(ROOT / "data" / "pose-val"))
    po.add_argument("--split", default="val")
    po.add_argument("--n", type=int, default=60)
    po.add_argument("--size", default="640x480")
    po.add_argument("--seed", type=int, default=4321)
    po.set_defaults(fn=cmd_pose)
    pv = sub.add_parser("preview", help="a PNG sheet of sampled pairs with warped points")
    pv.add_argument("--out", default="/tmp/sure-pairs.png")
    pv.add_argument("--split", default="train")
    pv.add_argument("--n", type=int, default=6)
    pv.add_argument("--size", default="320x240")
    pv.add_argument("--strength", type=float, default=0.6)
    pv.add_argument("--seed", type=int, default=0)
    pv.set_defaults(fn=cmd_preview)
    args = ap.parse_args(argv)
    args.fn(args)


if __name__ == "__main__":
    main()
