#!/usr/bin/env python3
"""Ablation of the sub-pixel refinement (sure-core/src/refine/) on HPatches-format
sequences, and a cross-check of its Rust implementation against a NumPy one.

    tools/.venv/bin/python tools/data.py hpatches --split train --seed 7 --n 30 --out /tmp/hp-train
    tools/.venv/bin/python tools/refine_ablation.py /tmp/hp-train --short-side 240 \\
        --model models/sure-tiny-int8.sure --json /tmp/refine-ablation.json

Per pair, `sure match --refine none --json` gives the network's matches (the README protocol's
resizing: OpenCV INTER_AREA to the input size, which `sure` is then told with `--size`, so it does
not resize again). The NumPy refinement below runs every variant on those matches: translation
or affine inverse-compositional Lucas-Kanade, with or without the gain-and-bias normalisation of
the B window, at several window radii. Each variant goes through the protocol of
`compare_classic.py` (OpenCV RANSAC, corner error in original pixels, AUC@3/5/10, matches within
1 px). The Rust refinement (`sure match --refine translation|affine`) runs on the same pairs;
the script reports its AUCs and how far its points lie from the NumPy ones (the two implement
one algorithm; they differ where a warped window reaches a frame border, which Rust refuses and
NumPy clamps).

Use the train-derived sequences to choose parameters and keep the val sequences for the
README's table.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import compare_classic as cc  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------
# The refinement, vectorised over the matches of one pair


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`img` sampled at index-space positions (pixel centres at integers), clamped to the frame."""
    h, w = img.shape
    u = np.clip(u, 0, w - 1.001)
    v = np.clip(v, 0, h - 1.001)
    x0 = np.floor(u).astype(np.int64)
    y0 = np.floor(v).astype(np.int64)
    fx, fy = u - x0, v - y0
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def inside(shape, p: np.ndarray, r: float) -> np.ndarray:
    """Whether the window of radius r around continuous points p (centres at i + 0.5) samples."""
    h, w = shape
    u, v = p[:, 0] - 0.5, p[:, 1] - 0.5
    return (u - r >= 0) & (v - r >= 0) & (u + r <= w - 2) & (v + r <= h - 2)


@dataclass(frozen=True)
class Variant:
    affine: bool = True
    gain_bias: bool = True
    radius: int = 7
    iters: int = 20
    eps: float = 0.01
    max_shift: float = 4.0
    min_eigen: float = 0.5

    @property
    def name(self) -> str:
        kind = "affine" if self.affine else "translation"
        gb = " + gain/bias" if self.gain_bias else ""
        return f"{kind}{gb}, r {self.radius}"


def refine(a: np.ndarray, b: np.ndarray, pa: np.ndarray, pb: np.ndarray, var: Variant):
    """Refined B points (continuous pixel coordinates, centres at i + 0.5) and a status per
    match: 0 refined, 1 flat, 2 outside, 3 diverged (the last three keep the network's point)."""
    n, r = len(pa), var.radius
    pa = np.asarray(pa, np.float64).reshape(-1, 2)
    pb = np.asarray(pb, np.float64).reshape(-1, 2)
    if n == 0:
        return pb.copy(), np.zeros(0, int)
    o = np.arange(-r - 1, r + 2, dtype=np.float64)
    ox, oy = np.meshgrid(o, o)
    t = bilinear(a, pa[:, 0, None, None] - 0.5 + ox, pa[:, 1, None, None] - 0.5 + oy)
    gx = 0.5 * (t[:, 1:-1, 2:] - t[:, 1:-1, :-2])
    gy = 0.5 * (t[:, 2:, 1:-1] - t[:, :-2, 1:-1])
    k = (2 * r + 1) ** 2
    t = t[:, 1:-1, 1:-1].reshape(n, k)
    gx, gy = gx.reshape(n, k), gy.reshape(n, k)
    xw, yw = ox[1:-1, 1:-1].ravel(), oy[1:-1, 1:-1].ravel()
    t_mean = t.mean(1, keepdims=True)
    t_std = t.std(1, keepdims=True)
    hxx, hxy, hyy = (gx * gx).sum(1), (gx * gy).sum(1), (gy * gy).sum(1)
    lam = (0.5 * (hxx + hyy) - np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy ** 2)) / k
    flat = (lam < var.min_eigen) | (hxx * hyy - hxy * hxy <= 0)
    sd = (np.stack([gx * xw, gx * yw, gy * xw, gy * yw, gx, gy], -1) if var.affine
          else np.stack([gx, gy], -1))
    hess = np.einsum("nkp,nkq->npq", sd, sd) + 1e-6 * np.eye(sd.shape[-1])
    hinv = np.linalg.inv(hess)
    m = np.tile(np.eye(2), (n, 1, 1))
    p = pb.copy()
    active = ~flat
    bad = np.zeros(n, bool)
    for _ in range(var.iters):
        qx = p[:, 0, None] - 0.5 + m[:, 0, 0, None] * xw + m[:, 0, 1, None] * yw
        qy = p[:, 1, None] - 0.5 + m[:, 1, 0, None] * xw + m[:, 1, 1, None] * yw
        win = bilinear(b, qx, qy)
        if var.gain_bias:
            b_mean = win.mean(1, keepdims=True)
            b_std = win.std(1, keepdims=True)
            bad |= active & (b_std[:, 0] <= 1e-3)
            win = (win - b_mean) * (t_std / np.maximum(b_std, 1e-3)) + t_mean
        d = np.einsum("npq,nq->np", hinv, np.einsum("nkp,nk->np", sd, win - t))
        if var.affine:
            lin = np.empty((n, 2, 2))
            lin[:, 0, 0], lin[:, 0, 1] = 1 + d[:, 0], d[:, 1]
            lin[:, 1, 0], lin[:, 1, 1] = d[:, 2], 1 + d[:, 3]
            lin_inv = np.linalg.inv(lin)
            t_inv = -np.einsum("npq,nq->np", lin_inv, d[:, 4:6])
            step = np.einsum("npq,nq->np", m, t_inv)
            m = np.where(active[:, None, None], m @ lin_inv, m)
        else:
            step = -d
        p = np.where(active[:, None], p + step, p)
        active &= np.linalg.norm(step, axis=1) >= var.eps
        if not active.any():
            break
    status = np.zeros(n, int)
    det = np.linalg.det(m)
    implausible = ~np.isfinite(det) | (np.abs(det) < 0.25) | (np.abs(det) > 4)
    far = ~(np.linalg.norm(p - pb, axis=1) <= var.max_shift)
    status[far | implausible | bad | ~inside(b.shape, p, r)] = 3
    status[~inside(b.shape, pb, r)] = 2
    status[~inside(a.shape, pa, r + 1)] = 2
    status[flat] = 1
    return np.where((status == 0)[:, None], p, pb), status


# ---------------------------------------------------------------------------------------------
# Data and protocol


@dataclass
class Pair:
    name: str
    h_gt: np.ndarray
    a_size: tuple
    b_size: tuple
    in_size: tuple
    a: np.ndarray  # model-input frames, float
    b: np.ndarray
    net: tuple  # (src, dst) in model-input pixels, the network's matches
    rust: dict  # mode -> (src, dst)


def collect(root: Path, sure_bin: Path, model: Path, side: int, rust_modes, max_seq=None):
    pairs = []
    seqs = cc.discover(root)[:max_seq] if max_seq else cc.discover(root)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        out = tmp / "m.json"
        for seq in seqs:
            a_full = cc.load_gray(seq.reference)
            ah, aw = a_full.shape
            ins = cc.input_size(aw, ah, side)
            a = cv2.resize(a_full, ins, interpolation=cv2.INTER_AREA)
            pa_path = tmp / "a.png"
            cv2.imwrite(str(pa_path), a)
            for k, bpath, hfile in seq.targets:
                b_full = cc.load_gray(bpath)
                bh, bw = b_full.shape
                b = cv2.resize(b_full, ins, interpolation=cv2.INTER_AREA)
                pb_path = tmp / "b.png"
                cv2.imwrite(str(pb_path), b)
                got = {}
                for mode in ("none", *rust_modes):
                    d = cc.run_sure_match(sure_bin, model, pa_path, pb_path, ins, out, ("--refine", mode))
                    got[mode] = cc.sure_to_input(d, ins)
                pairs.append(Pair(f"{seq.name}/1-{k}", cc.read_homography(hfile), (aw, ah), (bw, bh),
                                  ins, a.astype(np.float64), b.astype(np.float64), got.pop("none"), got))
            print(f"  {seq.name}", file=sys.stderr, flush=True)
    return pairs


def score(pairs, dsts, side: int) -> dict:
    cv2.setRNGSeed(0)
    errs, within1, n = [], [], []
    for pr, dst in zip(pairs, dsts):
        src = pr.net[0]
        e, _ = cc.score(src, dst, pr.h_gt, pr.a_size, pr.b_size, pr.in_size, side)
        res = cc.match_residuals(src, dst, pr.h_gt, pr.a_size, pr.b_size, pr.in_size)
        errs.append(e), within1.append(int((res <= 1).sum())), n.append(len(src))
    a3, a5, a10 = cc.error_auc(errs)
    return {"auc3": 100 * a3, "auc5": 100 * a5, "auc10": 100 * a10,
            "within1px": float(np.mean(within1)), "matches": float(np.mean(n)),
            "failed": int(sum(not math.isfinite(e) for e in errs))}


def default_variants(radii) -> list[Variant]:
    vs = [Variant(affine=aff, gain_bias=gb) for aff in (False, True) for gb in (False, True)]
    vs += [Variant(radius=r) for r in radii if r != 7]
    return vs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path, help="HPatches-format sequences (use train-derived ones)")
    ap.add_argument("--short-side", type=int, default=240)
    ap.add_argument("--model", type=Path, default=REPO / "models/sure-tiny-int8.sure")
    ap.add_argument("--sure-bin", type=Path, default=REPO / "target/release/sure")
    ap.add_argument("--radii", type=int, nargs="*", default=[5, 7])
    ap.add_argument("--max-sequences", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if not args.sure_bin.is_file():
        raise SystemExit(f"{args.sure_bin}: build it with `cargo build --release --bin sure`")
    rust_modes = ("translation", "affine")
    pairs = collect(args.root, args.sure_bin, args.model, args.short_side, rust_modes, args.max_sequences)
    rows = [{"variant": "network only (--refine none)", **score(pairs, [p.net[1] for p in pairs], args.short_side)}]
    numpy_out = {}
    for var in default_variants(args.radii):
        dsts = [refine(p.a, p.b, p.net[0], p.net[1], var)[0] for p in pairs]
        numpy_out[var] = dsts
        rows.append({"variant": f"NumPy {var.name}", **score(pairs, dsts, args.short_side)})
        print(f"{rows[-1]['variant']}: AUC@5 {rows[-1]['auc5']:.1f}", file=sys.stderr, flush=True)
    cross = []
    for mode in rust_modes:
        dsts = [p.rust[mode][1] for p in pairs]
        rows.append({"variant": f"Rust --refine {mode}", **score(pairs, dsts, args.short_side)})
        ref = numpy_out[Variant(affine=mode == "affine", gain_bias=True)]
        diff = np.concatenate([np.linalg.norm(x - y, axis=1) for x, y in zip(dsts, ref)])
        cross.append({"mode": mode, "median_px": float(np.median(diff)),
                      "p90_px": float(np.percentile(diff, 90)),
                      "share_over_0.1px": float((diff > 0.1).mean())})
    print(f"\n{len(pairs)} pairs from {args.root}, S = {args.short_side}, {args.model}\n")
    print("| variant | AUC@3 | AUC@5 | AUC@10 | ≤1 px | matches | failed |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['variant']} | {r['auc3']:.1f} | {r['auc5']:.1f} | {r['auc10']:.1f} | "
              f"{r['within1px']:.0f} | {r['matches']:.0f} | {r['failed']}/{len(pairs)} |")
    print()
    for c in cross:
        print(f"Rust vs NumPy, {c['mode']} with gain/bias: median {c['median_px']:.4f} px, "
              f"p90 {c['p90_px']:.4f} px, {100 * c['share_over_0.1px']:.1f} % over 0.1 px")
    if args.json:
        args.json.write_text(json.dumps({"root": str(args.root), "short_side": args.short_side,
                                         "model": str(args.model), "pairs": len(pairs),
                                         "rows": rows, "rust_vs_numpy": cross}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
