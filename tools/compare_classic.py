#!/usr/bin/env python3
"""Put OpenCV SIFT, ORB, AKAZE and `sure` through one HPatches-protocol homography evaluation.

    tools/.venv/bin/python tools/compare_classic.py data/hpatches-val \\
        --sure "sure int8=models/sure-tiny-int8.sure" --sure "sure f32=models/sure-tiny-f32.sure" \\
        --sides 120 240 480 --pool data/pool --json models/eval-classic.json \\
        --markdown models/eval-classic.md --crosscheck-eval 240

Protocol, per pair (1, k) of every sequence (the same as `sure eval hpatches`,
sure-host/src/hpatches.rs):

1. Both images are resized to image 1's size scaled so that its shorter side is S, both sides
   rounded to multiples of 8 (the model is fully convolutional; its input sides must be
   multiples of 8). OpenCV resizes with INTER_AREA (anti-aliased), `sure` with its own
   triangle filter.
2. Matches: SIFT and AKAZE by brute force, 2-NN, Lowe's ratio test at 0.8 (L2 for SIFT, Hamming
   for AKAZE's binary MLDB descriptor); ORB (up to 5000 keypoints) by brute-force Hamming with
   cross-check (mutual nearest neighbours, no ratio test). `sure` through
   `sure match A B --model M --size WxH --json OUT` (the release binary). The top 1000 matches
   are kept: by descriptor distance for the classic methods, by confidence for `sure`.
3. A homography in model-input pixels by `cv2.findHomography(src, dst, cv2.RANSAC, thr,
   maxIters=2000, confidence=0.995)` with thr = max(1, 3 * S / 480) px (OpenCV's RNG seeded once
   per run), then scaled to the original pixels of both images.
4. The error is the mean distance of image 1's four corners mapped by the estimate and by the
   ground truth (original pixels); fewer than 4 matches or no homography is a failure (infinite
   error).
5. Over all pairs: AUC of the corner error at 3/5/10 px (LoFTR's `error_auc`), mean match count
   (before RANSAC, after the top-1000 cut), the mean count of those matches that lie within 1 px
   and within 3 px of the ground truth (end-point error in image 2's original pixels: how
   precise the matches are, independent of RANSAC), mean time per pair. The time is feature extraction
   of both images plus matching, without file reading, resizing and RANSAC; for `sure` it is
   the matcher time `sure match` prints (same scope), and the wall time of the whole process
   is recorded too. OpenCV runs on --threads threads (default 1; `sure` is single-threaded).

`--crosscheck-eval S` also runs `sure eval hpatches ROOT --short-side S` (the Rust evaluation,
its own seeded RANSAC with local optimisation) for every `sure` model and compares: the mean
match count must be identical, the AUCs are printed side by side (they differ only through the
RANSAC implementation). `--pool DIR` refuses sequences whose SOURCE image is not in DIR/val.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

THRESHOLDS = (3.0, 5.0, 10.0)
TOP_K = 1000
CELL = 8
MIN_INPUT_SIDE = 32
RATIO = 0.8
ORB_FEATURES = 5000
IMAGE_EXTENSIONS = ("ppm", "png", "pgm", "jpg", "jpeg", "JPG")
CLASSIC = ("sift", "orb", "akaze")
REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------
# Protocol pieces (each mirrors sure-host/src/hpatches.rs / image_io.rs)


def error_auc(errors, thresholds=THRESHOLDS) -> list[float]:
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


def input_size(w: int, h: int, short_side: int) -> tuple[int, int]:
    """Model-input size: (w, h) scaled so that min(w, h) becomes `short_side`, sides rounded to
    multiples of 8 (at least 32), as `InputSize::fit_shorter` does."""
    if short_side <= 0 or w <= 0 or h <= 0:
        raise ValueError(f"bad size {w}x{h} / short side {short_side}")
    s = short_side / min(w, h)

    def rnd(v: int) -> int:
        # Rust's f64::round rounds half away from zero; Python's round() is banker's.
        return max(int(math.floor(v * s / CELL + 0.5)) * CELL, MIN_INPUT_SIDE)

    return rnd(w), rnd(h)


def ransac_threshold(short_side: int) -> float:
    """3 px at S = 480, scaled, at least 1 px (model-input pixels)."""
    return max(1.0, 3.0 * short_side / 480.0)


def warp(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ h.T
    return q[:, :2] / q[:, 2:]


def corner_error(h_gt: np.ndarray, h_est: np.ndarray, w: int, h: int) -> float:
    """Mean distance of the corners (0,0), (w-1,0), (0,h-1), (w-1,h-1) under both maps."""
    c = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    e = float(np.linalg.norm(warp(h_gt, c) - warp(h_est, c), axis=1).mean())
    return e if math.isfinite(e) else math.inf


def score(src_in, dst_in, h_gt, a_size, b_size, in_size, short_side) -> tuple[float, int]:
    """RANSAC on matches in model-input pixels, corner error in original pixels.
    Returns (error, inliers); error is inf for a failure."""
    src = np.asarray(src_in, np.float64).reshape(-1, 2)
    dst = np.asarray(dst_in, np.float64).reshape(-1, 2)
    if len(src) < 4:
        return math.inf, 0
    h_in, mask = cv2.findHomography(src, dst, cv2.RANSAC, ransac_threshold(short_side),
                                    maxIters=2000, confidence=0.995)
    if h_in is None:
        return math.inf, 0
    (iw, ih), (aw, ah), (bw, bh) = in_size, a_size, b_size
    sa = np.diag([aw / iw, ah / ih, 1.0])
    sb = np.diag([bw / iw, bh / ih, 1.0])
    h_orig = sb @ h_in @ np.linalg.inv(sa)
    return corner_error(np.asarray(h_gt, float), h_orig, aw, ah), int(mask.sum())


def match_residuals(src_in, dst_in, h_gt, a_size, b_size, in_size) -> np.ndarray:
    """Ground-truth end-point error of every match in original pixels of image 2: the distance
    of its point in image 2 from the true image of its point in image 1 (both scaled from
    model-input to original pixels the way `score` scales the homography)."""
    src = np.asarray(src_in, np.float64).reshape(-1, 2)
    dst = np.asarray(dst_in, np.float64).reshape(-1, 2)
    if len(src) == 0:
        return np.zeros(0)
    (iw, ih), (aw, ah), (bw, bh) = in_size, a_size, b_size
    q = warp(np.asarray(h_gt, float), src * [aw / iw, ah / ih])
    return np.linalg.norm(dst * [bw / iw, bh / ih] - q, axis=1)


# ---------------------------------------------------------------------------------------------
# Data


@dataclass
class Sequence:
    name: str
    reference: Path
    targets: list[tuple[int, Path, Path]]  # (k, image k, H_1_k)


def find_image(d: Path, index: int) -> Path | None:
    for ext in IMAGE_EXTENSIONS:
        p = d / f"{index}.{ext}"
        if p.is_file():
            return p
    return None


def read_sequence(d: Path) -> Sequence | None:
    ref = find_image(d, 1)
    if ref is None:
        return None
    targets = []
    for k in range(2, 7):
        img, hf = find_image(d, k), d / f"H_1_{k}"
        if img is not None and hf.is_file():
            targets.append((k, img, hf))
    return Sequence(d.name, ref, targets) if targets else None


def discover(root: Path) -> list[Sequence]:
    """`root` is a folder of sequences, or one sequence."""
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: not a folder")
    one = read_sequence(root)
    if one is not None:
        return [one]
    seqs = [s for d in sorted(root.iterdir()) if d.is_dir() and (s := read_sequence(d)) is not None]
    if not seqs:
        raise FileNotFoundError(f"{root}: no sequences (DIR/1.png ... with H_1_k files)")
    return seqs


def read_homography(path: Path) -> np.ndarray:
    h = np.array([float(v) for v in path.read_text().split()], float)
    if h.size != 9 or not np.all(np.isfinite(h)):
        raise ValueError(f"{path}: expected 9 finite numbers, got {h.size}")
    return h.reshape(3, 3)


def check_split(seqs: list[Sequence], pool: Path) -> None:
    """Every sequence must name (first word of SOURCE) an image of the pool's val split."""
    val, train = pool / "val", pool / "train"
    for s in seqs:
        src = s.reference.parent / "SOURCE"
        if not src.is_file():
            raise ValueError(f"{s.name}: no SOURCE file, cannot check that it comes from {val}")
        name = src.read_text().split()[0]
        if not (val / name).is_file() or (train / name).is_file():
            raise ValueError(f"{s.name}: source {name} is not (only) in {val}")


def load_gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"{path}: cannot read image")
    return img


# ---------------------------------------------------------------------------------------------
# Matchers: each returns (src, dst, seconds) with src/dst in model-input pixels, best first.


CONTRIB_HINT = ("AKAZE is not in this OpenCV build: OpenCV 5 moved it to opencv-contrib's "
                "xfeatures2d. Install it beside the venv without touching it, e.g. "
                "`tools/.venv/bin/pip install --no-deps --target data/cache/opencv-contrib "
                "opencv-contrib-python-headless==VERSION` (VERSION = the installed opencv-python-headless) "
                "and run with PYTHONPATH=data/cache/opencv-contrib (scripts/ship-model.sh does both)")


def akaze_create():
    """cv2.AKAZE_create (OpenCV 4) or cv2.xfeatures2d.AKAZE_create (OpenCV 5 + contrib)."""
    if hasattr(cv2, "AKAZE_create"):
        return cv2.AKAZE_create()
    x = getattr(cv2, "xfeatures2d", None)
    if x is not None and hasattr(x, "AKAZE_create"):
        return x.AKAZE_create()
    raise RuntimeError(CONTRIB_HINT)


def make_classic(method: str):
    if method == "sift":
        return cv2.SIFT_create(), cv2.NORM_L2
    if method == "orb":
        return cv2.ORB_create(nfeatures=ORB_FEATURES), cv2.NORM_HAMMING
    if method == "akaze":
        return akaze_create(), cv2.NORM_HAMMING
    raise ValueError(f"unknown method {method!r}")


def match_classic(method: str, det, norm, a: np.ndarray, b: np.ndarray):
    t0 = time.perf_counter()
    ka, da = det.detectAndCompute(a, None)
    kb, db = det.detectAndCompute(b, None)
    good = []
    if da is not None and db is not None and len(ka) >= 2 and len(kb) >= 2:
        if method == "orb":
            good = list(cv2.BFMatcher(norm, crossCheck=True).match(da, db))
        else:
            for pair in cv2.BFMatcher(norm).knnMatch(da, db, k=2):
                if len(pair) == 2 and pair[0].distance < RATIO * pair[1].distance:
                    good.append(pair[0])
    dt = time.perf_counter() - t0
    good.sort(key=lambda m: m.distance)
    good = good[:TOP_K]
    src = np.array([ka[m.queryIdx].pt for m in good], float).reshape(-1, 2)
    dst = np.array([kb[m.trainIdx].pt for m in good], float).reshape(-1, 2)
    return src, dst, dt


MATCH_TIME = re.compile(r"matches:\s+(\d+) in ([0-9.]+) ms")


def run_sure_match(sure_bin: Path, model: Path, a: Path, b: Path, in_size, out: Path,
                   extra: tuple[str, ...] = ()) -> dict:
    """`sure match --json`; returns the JSON with `match_ms` (the printed matcher time) and
    `wall_ms` (the whole process) added."""
    cmd = [str(sure_bin), "match", str(a), str(b), "--model", str(model),
           "--size", f"{in_size[0]}x{in_size[1]}", "--json", str(out), *extra]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr.strip()}")
    d = json.loads(out.read_text())
    m = MATCH_TIME.search(p.stdout)
    if m is None:
        raise RuntimeError(f"no 'matches: N in T ms' line in the output of {' '.join(cmd)}")
    if list(d.get("model_input", [])) != list(in_size):
        raise RuntimeError(f"sure ran at {d.get('model_input')}, asked {in_size}")
    d["match_ms"] = float(m.group(2))
    d["wall_ms"] = wall * 1e3
    return d


def sure_to_input(d: dict, in_size) -> tuple[np.ndarray, np.ndarray]:
    """Top-1000 by confidence, coordinates from original to model-input pixels."""
    k0 = np.asarray(d["keypoints0"], float).reshape(-1, 2)
    k1 = np.asarray(d["keypoints1"], float).reshape(-1, 2)
    conf = np.asarray(d["confidence"], float).reshape(-1)
    if not (len(k0) == len(k1) == len(conf)):
        raise ValueError("sure JSON: keypoints0, keypoints1 and confidence differ in length")
    order = np.argsort(-conf, kind="stable")[:TOP_K]
    (aw, ah), (bw, bh) = d["image0_size"], d["image1_size"]
    iw, ih = in_size
    src = k0[order] / [aw / iw, ah / ih]
    dst = k1[order] / [bw / iw, bh / ih]
    return src, dst


# ---------------------------------------------------------------------------------------------
# Evaluation


@dataclass
class Result:
    method: str
    short_side: int
    errors: list[float] = field(default_factory=list)
    matches: list[int] = field(default_factory=list)
    inliers: list[int] = field(default_factory=list)
    within1: list[int] = field(default_factory=list)  # matches within 1 px of the truth
    within3: list[int] = field(default_factory=list)  # ... within 3 px
    ms: list[float] = field(default_factory=list)
    wall_ms: list[float] = field(default_factory=list)
    pairs: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        a3, a5, a10 = error_auc(self.errors)
        fin = [e for e in self.errors if math.isfinite(e)]
        out = {
            "method": self.method, "short_side": self.short_side, "pairs": len(self.errors),
            "auc3": 100 * a3, "auc5": 100 * a5, "auc10": 100 * a10,
            "failed": len(self.errors) - len(fin),
            "median_corner_error": float(np.median(self.errors)) if self.errors else None,
            "matches": float(np.mean(self.matches)) if self.matches else 0.0,
            "inliers": float(np.mean(self.inliers)) if self.inliers else 0.0,
            "within1px": float(np.mean(self.within1)) if self.within1 else 0.0,
            "within3px": float(np.mean(self.within3)) if self.within3 else 0.0,
            "ms_per_pair": float(np.mean(self.ms)) if self.ms else 0.0,
        }
        if self.wall_ms:
            out["wall_ms_per_pair"] = float(np.mean(self.wall_ms))
        return out


def evaluate(seqs, methods, sures, sides, sure_bin, threads, progress=True) -> list[Result]:
    cv2.setNumThreads(threads)
    cv2.setRNGSeed(0)
    detectors = {m: make_classic(m) for m in methods}
    results = {(m, s): Result(m, s) for s in sides for m in [*methods, *sures]}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "m.json"
        for si, seq in enumerate(seqs):
            a_full = load_gray(seq.reference)
            ah, aw = a_full.shape
            for k, bpath, hfile in seq.targets:
                h_gt = read_homography(hfile)
                b_full = load_gray(bpath)
                bh, bw = b_full.shape
                for s in sides:
                    in_size = input_size(aw, ah, s)
                    a = cv2.resize(a_full, in_size, interpolation=cv2.INTER_AREA)
                    b = cv2.resize(b_full, in_size, interpolation=cv2.INTER_AREA)
                    for m in methods:
                        det, norm = detectors[m]
                        src, dst, dt = match_classic(m, det, norm, a, b)
                        e, n_in = score(src, dst, h_gt, (aw, ah), (bw, bh), in_size, s)
                        r = results[(m, s)]
                        r.errors.append(e), r.matches.append(len(src)), r.inliers.append(n_in)
                        res = match_residuals(src, dst, h_gt, (aw, ah), (bw, bh), in_size)
                        r.within1.append(int((res <= 1).sum())), r.within3.append(int((res <= 3).sum()))
                        r.ms.append(dt * 1e3), r.pairs.append(f"{seq.name}/1-{k}")
                    for name, (model, extra) in sures.items():
                        d = run_sure_match(sure_bin, model, seq.reference, bpath, in_size, out, extra)
                        src, dst = sure_to_input(d, in_size)
                        e, n_in = score(src, dst, h_gt, (aw, ah), (bw, bh), in_size, s)
                        r = results[(name, s)]
                        r.errors.append(e), r.matches.append(len(src)), r.inliers.append(n_in)
                        res = match_residuals(src, dst, h_gt, (aw, ah), (bw, bh), in_size)
                        r.within1.append(int((res <= 1).sum())), r.within3.append(int((res <= 3).sum()))
                        r.ms.append(d["match_ms"]), r.wall_ms.append(d["wall_ms"])
                        r.pairs.append(f"{seq.name}/1-{k}")
            if progress:
                print(f"[{si + 1}/{len(seqs)}] {seq.name}", file=sys.stderr, flush=True)
    return list(results.values())


def crosscheck_eval(root: Path, sure_bin: Path, model: Path, side: int, ours: Result,
                    max_sequences: int | None, extra: tuple[str, ...] = ()) -> dict:
    """Runs `sure eval hpatches` for one model and side and compares it with our numbers."""
    with tempfile.TemporaryDirectory() as tmp:
        js = Path(tmp) / "eval.json"
        cmd = [str(sure_bin), "eval", "hpatches", str(root), "--short-side", str(side),
               "--model", str(model), "--json", str(js), *extra]
        if max_sequences:
            cmd += ["--max-sequences", str(max_sequences)]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr.strip()}")
        rep = json.loads(js.read_text())
    rust_err = [math.inf if q["corner_error"] is None else q["corner_error"] for q in rep["pairs"]]
    if len(rust_err) != len(ours.errors):
        raise RuntimeError(f"sure eval scored {len(rust_err)} pairs, this script {len(ours.errors)}")
    rust_matches = [q["n_matches"] for q in rep["pairs"]]
    r3, r5, r10 = error_auc(rust_err)
    mine = ours.summary()
    return {
        "model": str(model), "short_side": side, "pairs": len(rust_err),
        "rust": {"auc3": 100 * r3, "auc5": 100 * r5, "auc10": 100 * r10,
                 "matches": float(np.mean(rust_matches)),
                 "ms_per_pair": float(np.mean([q["match_seconds"] for q in rep["pairs"]])) * 1e3,
                 "pair_matches": rust_matches},
        "python": {k: mine[k] for k in ("auc3", "auc5", "auc10", "matches", "ms_per_pair")},
        "rust_summary": rep["summaries"][0], "rust_uncertainty": rep["uncertainty"],
        "pair_matches_equal": rust_matches == ours.matches,
    }


# ---------------------------------------------------------------------------------------------
# Reports


def opt(r: dict, key: str) -> str:
    """A count column that reports written before it existed lack."""
    return f"{r[key]:.0f}" if key in r else "n/a"


def markdown(summaries: list[dict], sides, title: str) -> str:
    lines = [f"### {title}", "",
             "| method | S | AUC@3 | AUC@5 | AUC@10 | matches | ≤1 px | ≤3 px | inliers | failed | ms/pair |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    def rank(r):
        m = r["method"]
        return (CLASSIC.index(m), "") if m in CLASSIC else (len(CLASSIC), m)

    for s in sides:
        for r in sorted((x for x in summaries if x["short_side"] == s), key=rank):
            name = r["method"].upper() if r["method"] in CLASSIC else r["method"]
            lines.append(f"| {name} | {s} | {r['auc3']:.1f} | {r['auc5']:.1f} | "
                         f"{r['auc10']:.1f} | {r['matches']:.0f} | {opt(r, 'within1px')} | "
                         f"{opt(r, 'within3px')} | {r['inliers']:.0f} | "
                         f"{r['failed']}/{r['pairs']} | {r['ms_per_pair']:.1f} |")
    return "\n".join(lines) + "\n"


def parse_sure(spec: str) -> tuple[str, tuple[Path, tuple[str, ...]]]:
    """`NAME=MODEL` or `NAME=MODEL|ARG|ARG...`: extra arguments for `sure match` (e.g.
    `|--refine|none` for the network's positions without the sub-pixel refinement)."""
    name, sep, rest = spec.partition("=")
    if not sep:
        rest, name = spec, Path(spec.split("|")[0]).stem
    path, *extra = rest.split("|")
    p = Path(path)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"--sure {spec}: no model file {p}")
    return name, (p, tuple(extra))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", type=Path, help="HPatches-format sequences (tools/data.py hpatches)")
    ap.add_argument("--sides", type=int, nargs="+", default=[120, 240, 480])
    ap.add_argument("--methods", nargs="*", default=list(CLASSIC), choices=CLASSIC)
    ap.add_argument("--sure", action="append", default=[], type=parse_sure, metavar="NAME=MODEL",
                    help="a sure model to evaluate (repeatable)")
    ap.add_argument("--sure-bin", type=Path, default=REPO / "target" / "release" / "sure")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads")
    ap.add_argument("--max-sequences", type=int, default=None)
    ap.add_argument("--pool", type=Path, default=None,
                    help="image pool: refuse sequences whose SOURCE is not in POOL/val")
    ap.add_argument("--crosscheck-eval", type=int, default=None, metavar="S",
                    help="also run `sure eval hpatches --short-side S` per sure model and compare")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--markdown", type=Path, default=None)
    ap.add_argument("--title", default="HPatches-protocol homography estimation")
    ap.add_argument("--include", type=Path, action="append", default=[], metavar="REPORT.json",
                    help="add the rows of an earlier report of this script on the same ROOT "
                         "(e.g. the classic baselines, which do not depend on the model)")
    args = ap.parse_args(argv)

    try:
        seqs = discover(args.root)
        if args.max_sequences:
            seqs = seqs[: args.max_sequences]
        if args.pool is not None:
            check_split(seqs, args.pool)
        sures = dict(args.sure)
        if sures and not args.sure_bin.is_file():
            raise FileNotFoundError(f"{args.sure_bin}: no sure binary (cargo build --release --bin sure)")
        if args.crosscheck_eval is not None and args.crosscheck_eval not in args.sides:
            raise ValueError(f"--crosscheck-eval {args.crosscheck_eval} is not one of --sides")
        included = [json.loads(p.read_text()) for p in args.include]
        for p, inc in zip(args.include, included):
            if inc["root"] != str(args.root) or inc["pairs"] != sum(len(s.targets) for s in seqs):
                raise ValueError(f"--include {p}: made on {inc['root']} ({inc['pairs']} pairs), "
                                 f"not on this ROOT")
        load0 = os.getloadavg()
        t0 = time.time()
        results = evaluate(seqs, args.methods, sures, args.sides, args.sure_bin, args.threads)
        load1 = os.getloadavg()
        summaries = [r.summary() for r in results]
        details = [{"method": r.method, "short_side": r.short_side, "pairs": r.pairs,
                    "corner_error": [e if math.isfinite(e) else None for e in r.errors],
                    "matches": r.matches, "within1px": r.within1, "within3px": r.within3,
                    "ms": r.ms} for r in results]
        for inc in included:
            summaries += [x for x in inc["summary"] if x["short_side"] in args.sides]
            details += [x for x in inc["pairs_detail"] if x["short_side"] in args.sides]
        report = {
            "root": str(args.root), "sequences": len(seqs), "pairs": sum(len(s.targets) for s in seqs),
            "protocol": {"top_k": TOP_K, "ratio": RATIO, "orb": f"cross-check, {ORB_FEATURES} features",
                         "ransac": "cv2.findHomography RANSAC maxIters=2000 confidence=0.995",
                         "threshold_px": {str(s): ransac_threshold(s) for s in args.sides},
                         "opencv": cv2.__version__, "threads": args.threads},
            "machine": {"cpus": os.cpu_count(), "loadavg_start": load0, "loadavg_end": load1,
                        "wall_s": time.time() - t0,
                        "date": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())},
            "summary": summaries,
            "included": [str(p) for p in args.include],
            "pairs_detail": details,
        }
        rc = 0
        if args.crosscheck_eval is not None:
            cc = []
            for name, (model, extra) in sures.items():
                ours = next(r for r in results if r.method == name and r.short_side == args.crosscheck_eval)
                c = crosscheck_eval(args.root, args.sure_bin, model, args.crosscheck_eval, ours,
                                    args.max_sequences, extra)
                c["name"] = name
                cc.append(c)
                if not c["pair_matches_equal"]:
                    print(f"error: {name}: per-pair match counts of `sure match` and `sure eval` "
                          f"differ (mean {c['python']['matches']:.2f} vs {c['rust']['matches']:.2f})",
                          file=sys.stderr)
                    rc = 1
            report["crosscheck_eval"] = cc
        md = markdown(summaries, args.sides, args.title)
        md += (f"\n{len(seqs)} sequences, {report['pairs']} pairs; top {TOP_K} matches; "
               f"SIFT/AKAZE ratio {RATIO}, ORB cross-check ({ORB_FEATURES} features); "
               f"RANSAC threshold max(1, 3*S/480) px; OpenCV {cv2.__version__} on {args.threads} "
               f"thread(s); ms/pair = extraction + matching of both images.\n")
        for c in report.get("crosscheck_eval", []):
            md += (f"\nCross-check `sure eval hpatches` (Rust RANSAC) vs this script (OpenCV RANSAC), "
                   f"{c['name']} at S = {c['short_side']}: AUC@3/5/10 "
                   f"{c['rust']['auc3']:.1f}/{c['rust']['auc5']:.1f}/{c['rust']['auc10']:.1f} vs "
                   f"{c['python']['auc3']:.1f}/{c['python']['auc5']:.1f}/{c['python']['auc10']:.1f}, "
                   f"mean matches {c['rust']['matches']:.2f} vs {c['python']['matches']:.2f} "
                   f"(per pair {'identical' if c['pair_matches_equal'] else 'DIFFERENT'}).\n")
        print(md)
        if args.json:
            args.json.write_text(json.dumps(report, indent=1) + "\n")
        if args.markdown:
            args.markdown.write_text(md)
        return rc
    except (OSError, ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
