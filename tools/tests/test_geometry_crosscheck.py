"""Cross-check `sure`'s homography estimation and AUC (sure-host/src/geometry.rs) with OpenCV.

The Rust side is reached through the hidden `sure debug geometry IN.json` command, which prints
the least-squares DLT (plain and Levenberg-Marquardt refined), the seeded RANSAC estimate with its
inlier mask, and the AUC of a list of errors. OpenCV's `cv2.findHomography` (method 0 = least
squares + LM refinement, and `cv2.RANSAC`) sees the same matches. The AUC is compared with
LoFTR's `error_auc` formula written out below in numpy.

Run: tools/.venv/bin/python -m pytest tools/tests/test_geometry_crosscheck.py
(builds `target/debug/sure` with cargo when it is missing; SURE_BIN overrides the binary).
"""

import json
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sure_bin() -> Path:
    env = os.environ.get("SURE_BIN")
    if env:
        return Path(env)
    path = ROOT / "target" / "debug" / "sure"
    subprocess.run(["cargo", "build", "-q", "-p", "sure-host", "--bin", "sure"], cwd=ROOT, check=True)
    assert path.is_file()
    return path


def run_sure(sure_bin: Path, tmp_path: Path, **payload) -> dict:
    f = tmp_path / "in.json"
    f.write_text(json.dumps(payload))
    out = subprocess.run([str(sure_bin), "debug", "geometry", str(f)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def random_h(rng: np.random.Generator) -> np.ndarray:
    a = np.deg2rad(rng.uniform(-20, 20))
    s = rng.uniform(0.8, 1.2)
    h = np.array([[s * np.cos(a), -s * np.sin(a), rng.uniform(-30, 30)],
                  [s * np.sin(a), s * np.cos(a), rng.uniform(-30, 30)],
                  [rng.uniform(-4e-4, 4e-4), rng.uniform(-4e-4, 4e-4), 1.0]])
    return h


def warp(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ h.T
    return q[:, :2] / q[:, 2:]


def corners_distance(h1: np.ndarray, h2: np.ndarray, w: int = 320, hgt: int = 240) -> float:
    c = np.array([[0, 0], [w - 1, 0], [0, hgt - 1], [w - 1, hgt - 1]], float)
    return float(np.linalg.norm(warp(h1, c) - warp(h2, c), axis=1).mean())


def loftr_error_auc(errors, thresholds):
    """LoFTR's `error_auc` (src/utils/metrics.py), the formula the Rust side reproduces."""
    errors = [0] + sorted(list(errors))
    recall = list(np.linspace(0, 1, len(errors)))
    aucs = []
    for thr in thresholds:
        last_index = np.searchsorted(errors, thr)
        y = recall[:last_index] + [recall[last_index - 1]]
        x = errors[:last_index] + [thr]
        aucs.append(np.trapezoid(y, x) / thr)
    return aucs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_dlt_equals_opencv(sure_bin, tmp_path, seed):
    rng = np.random.default_rng(seed)
    h = random_h(rng)
    src = rng.uniform([0, 0], [320, 240], size=(60, 2))
    dst = warp(h, src)
    r = run_sure(sure_bin, tmp_path, src=src.tolist(), dst=dst.tolist(), threshold=1.5)
    ours = np.array(r["dlt"])
    cv, _ = cv2.findHomography(src, dst, 0)
    # Noise-free: both recover the truth to far below a thousandth of a pixel at the corners.
    assert corners_distance(ours, h) < 1e-5
    assert corners_distance(cv, h) < 1e-3
    np.testing.assert_allclose(ours, cv, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("seed", [3, 4])
def test_noisy_least_squares_agrees_with_opencv(sure_bin, tmp_path, seed):
    rng = np.random.default_rng(seed)
    h = random_h(rng)
    src = rng.uniform([0, 0], [320, 240], size=(200, 2))
    dst = warp(h, src) + rng.normal(0, 0.7, size=(200, 2))
    r = run_sure(sure_bin, tmp_path, src=src.tolist(), dst=dst.tolist(), threshold=1.5)
    cv, _ = cv2.findHomography(src, dst, 0)
    # Both minimise the forward reprojection error after a linear start.
    assert corners_distance(np.array(r["dlt_refined"]), cv) < 0.02
    assert corners_distance(np.array(r["dlt"]), cv) < 0.3


@pytest.mark.parametrize("seed,outlier_ratio", [(5, 0.2), (6, 0.5), (7, 0.7)])
def test_ransac_agrees_with_opencv(sure_bin, tmp_path, seed, outlier_ratio):
    rng = np.random.default_rng(seed)
    h = random_h(rng)
    n = 400
    src = rng.uniform([0, 0], [320, 240], size=(n, 2))
    dst = warp(h, src) + rng.normal(0, 0.4, size=(n, 2))
    n_out = int(outlier_ratio * n)
    dst[:n_out] = rng.uniform([0, 0], [320, 240], size=(n_out, 2))
    thr = 1.5
    r = run_sure(sure_bin, tmp_path, src=src.tolist(), dst=dst.tolist(), threshold=thr, seed=11)
    ours = np.array(r["ransac"]["h"])
    mask_ours = np.array(r["ransac"]["inliers"])
    cv, mask_cv = cv2.findHomography(src, dst, cv2.RANSAC, thr, maxIters=2000, confidence=0.995)
    mask_cv = mask_cv.ravel().astype(bool)
    # Same inliers up to a few borderline points, and both close to the truth.
    assert (mask_ours == mask_cv).mean() > 0.97
    assert corners_distance(ours, h) < 0.6
    assert corners_distance(ours, cv) < 0.3
    # Seeded: a second run gives the identical estimate.
    again = run_sure(sure_bin, tmp_path, src=src.tolist(), dst=dst.tolist(), threshold=thr, seed=11)
    assert again["ransac"]["h"] == r["ransac"]["h"]


def test_ransac_needs_four_matches(sure_bin, tmp_path):
    r = run_sure(sure_bin, tmp_path, src=[[0, 0], [1, 0], [0, 1]], dst=[[0, 0], [1, 0], [0, 1]], threshold=1.0)
    assert r["ransac"] is None and r["dlt"] is None


def test_auc_equals_loftr_formula(sure_bin, tmp_path):
    rng = np.random.default_rng(8)
    errors = list(np.abs(rng.normal(0, 6, size=57))) + [float("inf")] * 3 + [3.0, 5.0]
    thresholds = [3, 5, 10]
    r = run_sure(sure_bin, tmp_path, src=[], dst=[], threshold=1.0,
                 errors=[float(e) if np.isfinite(e) else None for e in errors], thresholds=thresholds)
    np.testing.assert_allclose(r["auc"], loftr_error_auc(errors, thresholds), rtol=1e-12, atol=1e-12)


def test_eval_dump_rescored_by_opencv(sure_bin, tmp_path):
    """`sure eval hpatches --dump-matches` on the committed mini set, re-scored with OpenCV on the
    same matches (tools/crosscheck_geometry.py): the report's AUC is the AUC of its own pair
    errors; sure's homography has the inlier count it reports; and it keeps at least as many
    inliers as cv2.findHomography finds, up to RANSAC's randomness."""
    import sys
    sys.path.insert(0, str(ROOT / "tools"))
    import crosscheck_geometry as cg

    mini = ROOT / "tests" / "data" / "hpatches-mini"
    if not mini.is_dir():
        pytest.skip("tests/data/hpatches-mini is not in this checkout")
    dump, report = tmp_path / "dump", tmp_path / "r.json"
    # Pinned to the committed random-weight model, so that the test does not change with
    # whichever model is shipped in models/.
    model = ROOT / "tests" / "golden" / "tiny_random.safetensors"
    subprocess.run([str(sure_bin), "eval", "hpatches", str(mini), "--max-sequences", "1", "--short-side", "120",
                    "--model", str(model),
                    "--dump-matches", str(dump), "--json", str(report)], check=True, capture_output=True)
    dumps = [json.loads(f.read_text()) for f in sorted(dump.glob("*.json"))]
    assert len(dumps) == 5
    rep = json.loads(report.read_text())
    assert rep["ransac_threshold_px"] == 1.0
    ours = [d["corner_error"] if d["corner_error"] is not None else float("inf") for d in dumps]
    np.testing.assert_allclose(rep["summaries"][0]["auc"], [100 * a for a in cg.error_auc(ours)], atol=1e-9)
    compared = 0
    for d, p in zip(dumps, rep["pairs"]):
        src, dst = np.array(d["src"], float).reshape(-1, 2), np.array(d["dst"], float).reshape(-1, 2)
        assert d["n_inliers"] == p["n_inliers"]
        if d["h_input"] is None or len(src) < 8:
            continue
        thr = d["threshold"]
        err = np.linalg.norm(warp(np.array(d["h_input"]), src) - dst, axis=1)
        assert (err <= thr + 1e-9).sum() == d["n_inliers"]
        _, mask = cv2.findHomography(src, dst, cv2.RANSAC, thr, maxIters=2000, confidence=0.995)
        assert d["n_inliers"] >= int(mask.sum()) - 2, (d["sequence"], d["k"], d["n_inliers"], int(mask.sum()))
        compared += 1
    assert compared >= 3
