#!/usr/bin/env python3
"""Re-score a `sure eval hpatches` run with OpenCV on the very same matches.

    sure eval hpatches ROOT --dump-matches /tmp/dump --json /tmp/report.json
    tools/.venv/bin/python tools/crosscheck_geometry.py /tmp/dump /tmp/report.json

For every pair dumped by `--dump-matches` (the kept matches in model-input pixels, the sizes, the
RANSAC threshold and the ground truth), this runs `cv2.findHomography(src, dst, cv2.RANSAC, thr,
maxIters=2000, confidence=0.995)`, maps the estimate to original pixels exactly as
sure-host/src/hpatches.rs does, takes the mean corner error, and computes the AUC@3/5/10 px with
LoFTR's `error_auc`. It prints sure's and OpenCV's numbers side by side and exits with status 1
when sure's AUC is below OpenCV's by more than --tol percentage points, or when the report's AUC
is not the AUC of its own pair errors. (RANSAC is random in both; with few inliers per pair
sure's estimate, which refits every new best hypothesis and refines the final one by
Levenberg-Marquardt, is often the better one, so only a shortfall is an error.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

THRESHOLDS = (3.0, 5.0, 10.0)


def error_auc(errors, thresholds=THRESHOLDS):
    """LoFTR's `error_auc`: area under the recall-vs-error curve up to each threshold / threshold."""
    errors = [0] + sorted(list(errors))
    recall = list(np.linspace(0, 1, len(errors)))
    aucs = []
    for thr in thresholds:
        last_index = np.searchsorted(errors, thr)
        y = recall[:last_index] + [recall[last_index - 1]]
        x = errors[:last_index] + [thr]
        aucs.append(float(np.trapezoid(y, x) / thr))
    return aucs


def warp(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ h.T
    return q[:, :2] / q[:, 2:]


def corner_error(h_gt: np.ndarray, h_est: np.ndarray, w: int, h: int) -> float:
    """Mean distance of the corners (0,0), (w-1,0), (0,h-1), (w-1,h-1) under both maps."""
    c = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    return float(np.linalg.norm(warp(h_gt, c) - warp(h_est, c), axis=1).mean())


def opencv_pair(d: dict) -> float:
    src, dst = np.array(d["src"], float).reshape(-1, 2), np.array(d["dst"], float).reshape(-1, 2)
    if len(src) < 4:
        return float("inf")
    h_in, _ = cv2.findHomography(src, dst, cv2.RANSAC, d["threshold"], maxIters=2000, confidence=0.995)
    if h_in is None:
        return float("inf")
    (iw, ih), (aw, ah), (bw, bh) = d["input"], d["a_size"], d["b_size"]
    sa = np.diag([aw / iw, ah / ih, 1.0])
    sb = np.diag([bw / iw, bh / ih, 1.0])
    h_orig = sb @ h_in @ np.linalg.inv(sa)
    return corner_error(np.array(d["h_gt"], float), h_orig, aw, ah)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dump", type=Path, help="folder written by --dump-matches")
    ap.add_argument("report", type=Path, nargs="?", help="the --json report (for its AUC)")
    ap.add_argument("--tol", type=float, default=2.0, help="largest AUC difference, percentage points")
    args = ap.parse_args()
    files = sorted(args.dump.glob("*.json"))
    if not files:
        print(f"error: no pair dumps in {args.dump}", file=sys.stderr)
        return 1
    ours, cv = [], []
    print(f"{'pair':<28} {'sure px':>10} {'opencv px':>10}")
    for f in files:
        d = json.loads(f.read_text())
        e_ours = d["corner_error"] if d["corner_error"] is not None else float("inf")
        e_cv = opencv_pair(d)
        ours.append(e_ours)
        cv.append(e_cv)
        print(f"{d['sequence'] + ' 1-' + str(d['k']):<28} {e_ours:>10.3f} {e_cv:>10.3f}")
    a_ours, a_cv = error_auc(ours), error_auc(cv)
    print("AUC@3/5/10 px  sure:   " + " ".join(f"{100 * a:.1f}" for a in a_ours))
    print("AUC@3/5/10 px  opencv: " + " ".join(f"{100 * a:.1f}" for a in a_cv))
    bad = max(y - x for x, y in zip(a_ours, a_cv)) * 100 > args.tol
    if args.report:
        rep = json.loads(args.report.read_text())
        reported = rep["summaries"][0]["auc"]
        print("AUC@3/5/10 px  report: " + " ".join(f"{a:.1f}" for a in reported))
        if max(abs(r - 100 * a) for r, a in zip(reported, a_ours)) > 1e-6:
            print("error: the report's AUC differs from the AUC of its own pair errors", file=sys.stderr)
            return 1
    if bad:
        print(f"error: sure's AUC is more than {args.tol} points below OpenCV's", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
