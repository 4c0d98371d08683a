#!/usr/bin/env python3
"""OpenCV SIFT (and AKAZE, ORB) beside `sure` on a relative-pose set, through one estimator.

    tools/.venv/bin/python tools/compare_pose.py data/pose-val \\
        --sure "sure int8=models/sure-tiny-int8.sure" --short-side 240 \\
        --json models/eval-pose.json --markdown models/eval-pose.md

The data are a pairs file in glue-factory's MegaDepth-1500 layout (`pairs_calibrated.txt`:
`name0 name1 K0[9] K1[9] R[9] t[3]`; `tools/data.py pose` renders such a set) and the images.

Per pair:
1. both images are resized as `sure eval pose` does (image 0's shorter side to S, sides in
   multiples of 8; OpenCV with INTER_AREA);
2. classic matches as in `tools/compare_classic.py` (SIFT / AKAZE: 2-NN with Lowe's ratio 0.8;
   ORB: mutual nearest neighbours; the best 1000 by descriptor distance), mapped to the
   original pixels with centres at i + 0.5 (sure's convention) and written to one file per
   pair;
3. **the same estimator for every method**: `sure eval pose ROOT --matches DIR` (sure-geometry's
   eight-point LO-RANSAC with Sampson LM, 0.5 px) for the classic methods, `sure eval pose ROOT
   --model M` for `sure`; and, as a cross-check of the estimator, OpenCV's
   `findEssentialMat(RANSAC, prob 0.99999, 0.5 px / mean focal)` + `recoverPose` on the same
   matches (LoFTR's `estimate_pose`), the `sure` matches taken from `sure match --json`.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from compare_classic import (  # noqa: E402
    CLASSIC, error_auc, input_size, load_gray, make_classic, match_classic, run_sure_match)

REPO = Path(__file__).resolve().parents[1]
AUC_DEG = (5.0, 10.0, 20.0)


def read_pairs(root: Path) -> list[dict]:
    out = []
    for line in (root / "pairs_calibrated.txt").read_text().splitlines():
        c = line.split()
        if not c or c[0].startswith("#"):
            continue
        if len(c) != 32:
            raise SystemExit(f"{root}/pairs_calibrated.txt: {len(c)} columns, expected 32")
        v = np.array([float(x) for x in c[2:]])
        img = lambda n: root / "images" / n if (root / "images" / n).is_file() else root / n  # noqa: E731
        out.append(dict(name0=c[0], name1=c[1], img0=img(c[0]), img1=img(c[1]),
                        K0=v[0:9].reshape(3, 3), K1=v[9:18].reshape(3, 3),
                        R=v[18:27].reshape(3, 3), t=v[27:30]))
    return out


def match_file_name(p: dict) -> str:
    """`sure_host::pose_eval::match_file_name`."""
    clean = lambda s: s.replace("/", "_").replace("\\", "_")  # noqa: E731
    return f"{clean(p['name0'])}--{clean(p['name1'])}.txt"


def to_original(pts: np.ndarray, orig: tuple[int, int], in_size: tuple[int, int]) -> np.ndarray:
    """OpenCV keypoints in the resized image (centres at integers) to original pixels with
    centres at i + 0.5."""
    s = np.array([orig[0] / in_size[0], orig[1] / in_size[1]])
    return (pts + 0.5) * s


def pose_error(r_est, t_est, r_gt, t_gt) -> float:
    """LoFTR's `relative_pose_error`: max(rotation angle, translation angle folded to 90)."""
    cos = np.clip((np.trace(r_est.T @ r_gt) - 1) / 2, -1, 1)
    r_err = math.degrees(math.acos(cos))
    n = np.linalg.norm(t_est) * np.linalg.norm(t_gt)
    t_err = math.degrees(math.acos(np.clip(float(t_est @ t_gt) / n, -1, 1)))
    return max(r_err, min(t_err, 180 - t_err))


def opencv_pose(src: np.ndarray, dst: np.ndarray, k0, k1, thr_px: float) -> float:
    """LoFTR's `estimate_pose` (findEssentialMat + recoverPose) on original-pixel matches
    (centres at i + 0.5, shifted to OpenCV's integers); the pose error, inf on failure."""
    if len(src) < 5:
        return math.inf
    a = (src - 0.5 - k0[[0, 1], [2, 2]]) / k0[[0, 1], [0, 1]]
    b = (dst - 0.5 - k1[[0, 1], [2, 2]]) / k1[[0, 1], [0, 1]]
    thr = thr_px / np.mean([k0[0, 0], k1[1, 1], k0[0, 0], k1[1, 1]])
    try:
        e, mask = cv2.findEssentialMat(a, b, np.eye(3), threshold=thr, prob=0.99999, method=cv2.RANSAC)
    except cv2.error:
        return math.inf  # OpenCV's five-point solver refuses a degenerate sample set
    if e is None:
        return math.inf
    best = None
    for i in range(0, e.shape[0], 3):
        n, r, t, _ = cv2.recoverPose(e[i:i + 3], a, b, np.eye(3), 1e9, mask=mask)
        if best is None or n > best[0]:
            best = (n, r, t.ravel())
    return best[1], best[2]


def run_eval(sure_bin: Path, root: Path, extra: list[str], short_side: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r.json"
        cmd = [str(sure_bin), "eval", "pose", str(root), "--short-side", str(short_side),
               "--json", str(out), *extra]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr.strip()}")
        return json.loads(out.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", type=Path)
    ap.add_argument("--short-side", type=int, default=240)
    ap.add_argument("--methods", nargs="*", default=["sift"], choices=CLASSIC)
    ap.add_argument("--sure", action="append", default=[], metavar="NAME=MODEL[|ARG|ARG...]")
    ap.add_argument("--sure-bin", type=Path, default=REPO / "target" / "release" / "sure")
    ap.add_argument("--threshold-px", type=float, default=0.5)
    ap.add_argument("--matches-out", type=Path, default=None,
                    help="keep the classic methods' match files in DIR/<method>/ (the fixtures of "
                         "tests/data/pose-mini/sift-matches come from here)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    cv2.setRNGSeed(0)
    pairs = read_pairs(args.root)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for method in args.methods:
            det, norm = make_classic(method)
            d = (args.matches_out or tmp) / method
            d.mkdir(parents=True, exist_ok=True)
            cv_err, n_matches = [], []
            for p in pairs:
                a, b = load_gray(p["img0"]), load_gray(p["img1"])
                size = input_size(a.shape[1], a.shape[0], args.short_side)
                ra = cv2.resize(a, size, interpolation=cv2.INTER_AREA)
                rb = cv2.resize(b, size, interpolation=cv2.INTER_AREA)
                src, dst, _ = match_classic(method, det, norm, ra, rb)
                src = to_original(src, (a.shape[1], a.shape[0]), size)
                dst = to_original(dst, (b.shape[1], b.shape[0]), size)
                np.savetxt(d / match_file_name(p), np.c_[src, dst], fmt="%.4f")
                n_matches.append(len(src))
                est = opencv_pose(src, dst, p["K0"], p["K1"], args.threshold_px)
                cv_err.append(math.inf if est is math.inf else pose_error(est[0], est[1], p["R"], p["t"]))
            rep = run_eval(args.sure_bin, args.root, ["--matches", str(d), "--threshold-px",
                                                       str(args.threshold_px)], args.short_side)
            rows.append(dict(method=method.upper(), ours=rep["summary"],
                             opencv_auc=[100 * x for x in error_auc(cv_err, AUC_DEG)],
                             opencv_failed=sum(not math.isfinite(e) for e in cv_err)))
        for spec in args.sure:
            name, rest = spec.split("=", 1)
            model, *extra = rest.split("|")
            rep = run_eval(args.sure_bin, args.root, ["--model", model, "--threshold-px",
                                                       str(args.threshold_px), *extra], args.short_side)
            cv_err = []
            for i, p in enumerate(pairs):
                a = load_gray(p["img0"])
                size = input_size(a.shape[1], a.shape[0], args.short_side)
                j = run_sure_match(args.sure_bin, Path(model), p["img0"], p["img1"], size,
                                   tmp / f"m{i}.json", tuple(extra))
                src = np.asarray(j["keypoints0"], float).reshape(-1, 2)
                dst = np.asarray(j["keypoints1"], float).reshape(-1, 2)
                est = opencv_pose(src, dst, p["K0"], p["K1"], args.threshold_px)
                cv_err.append(math.inf if est is math.inf else pose_error(est[0], est[1], p["R"], p["t"]))
            rows.append(dict(method=name, ours=rep["summary"], uncertainty=rep.get("uncertainty"),
                             opencv_auc=[100 * x for x in error_auc(cv_err, AUC_DEG)],
                             opencv_failed=sum(not math.isfinite(e) for e in cv_err)))
    lines = [f"Relative pose on `{args.root}` ({len(pairs)} pairs), shorter side {args.short_side} px, "
             f"RANSAC {args.threshold_px} px.", "",
             "| method | AUC@5° | AUC@10° | AUC@20° | failed | precision % | matches | inliers "
             "| OpenCV AUC@5° | @10° | @20° | OpenCV failed |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        s, o = r["ours"], r["opencv_auc"]
        lines.append(f"| {r['method']} | {s['auc'][0]:.1f} | {s['auc'][1]:.1f} | {s['auc'][2]:.1f} | "
                     f"{s['n_failed']} | {s['precision']:.1f} | {s['mean_matches']:.1f} | "
                     f"{s['mean_inliers']:.1f} | {o[0]:.1f} | {o[1]:.1f} | {o[2]:.1f} | {r['opencv_failed']} |")
    md = "\n".join(lines) + "\n"
    print(md)
    if args.markdown:
        args.markdown.write_text(md)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
