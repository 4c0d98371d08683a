"""tools/compare_classic.py: protocol pieces, the classic matchers on a known homography, the
`sure match` path through a stand-in binary (top-1000 by confidence, coordinates), split check.

Run: tools/.venv/bin/python -m pytest tools/tests/test_compare_classic.py (a few seconds).
"""

import json
import math
import os
import stat
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import compare_classic as cc

H = np.array([[0.9, 0.08, 20.0], [-0.05, 0.95, 12.0], [1e-4, -5e-5, 1.0]])


def textured(w: int, h: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 8, w // 8), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    for _ in range(60):
        c = tuple(int(v) for v in rng.integers(0, [w, h]))
        cv2.circle(img, c, int(rng.integers(3, 20)), int(rng.integers(0, 255)), -1)
        p = tuple(int(v) for v in rng.integers(0, [w, h]))
        cv2.rectangle(img, c, p, int(rng.integers(0, 255)), 2)
    return img


def write_sequence(root: Path, name: str, w=320, h=240, blank=False) -> Path:
    d = root / name
    d.mkdir(parents=True)
    a = np.full((h, w), 128, np.uint8) if blank else textured(w, h)
    cv2.imwrite(str(d / "1.png"), a)
    cv2.imwrite(str(d / "2.png"), cv2.warpPerspective(a, H, (w, h)))
    np.savetxt(d / "H_1_2", H)
    return d


def test_input_size_matches_fit_shorter():
    assert cc.input_size(640, 480, 120) == (160, 120)
    assert cc.input_size(640, 480, 240) == (320, 240)
    assert cc.input_size(640, 480, 480) == (640, 480)
    assert cc.input_size(480, 640, 240) == (240, 320)
    # 1000 * 0.5 = 500 = 62.5 cells -> 63 (half away from zero, as Rust's round) -> 504.
    assert cc.input_size(1000, 480, 240) == (504, 240)
    # 100 is the shorter side: 100 -> 240, 480 * 2.4 = 1152.
    assert cc.input_size(100, 480, 240) == (240, 1152)
    # 330 * 0.48 = 158.4 = 19.8 cells -> 20 -> 160.
    assert cc.input_size(330, 250, 120) == (160, 120)
    assert cc.input_size(40, 40, 8) == (32, 32)  # at least 32
    with pytest.raises(ValueError):
        cc.input_size(640, 480, 0)


def test_threshold_and_auc():
    assert cc.ransac_threshold(480) == 3.0
    assert cc.ransac_threshold(240) == 1.5
    assert cc.ransac_threshold(120) == 1.0
    assert cc.error_auc([0.0, 0.0]) == pytest.approx([1.0, 1.0, 1.0])
    assert cc.error_auc([math.inf]) == pytest.approx([0.0, 0.0, 0.0])
    # errors {0, 1}: recall 0 -> 1 at 1 px, then flat: (0.5 + (t - 1)) / t
    assert cc.error_auc([1.0]) == pytest.approx([2.5 / 3, 4.5 / 5, 9.5 / 10])


def test_corner_error_and_score_scaling():
    assert cc.corner_error(H, H, 320, 240) == pytest.approx(0.0)
    shifted = np.array([[1.0, 0, 2.0], [0, 1, 0], [0, 0, 1]]) @ H  # 2 px right in image 2
    assert cc.corner_error(H, shifted, 320, 240) == pytest.approx(2.0)
    # Exact matches in a half-size input: the estimate scaled back must be the original H.
    rng = np.random.default_rng(1)
    a = rng.uniform(0, [320, 240], (50, 2))
    b = cc.warp(H, a)
    err, n_in = cc.score(a / 2, b / 2, H, (320, 240), (320, 240), (160, 120), 120)
    assert err < 1e-3 and n_in == 50
    assert cc.score(a[:3], b[:3], H, (320, 240), (320, 240), (320, 240), 240) == (math.inf, 0)


@pytest.mark.parametrize("method", ["sift", "orb", "akaze"])
def test_classic_recovers_known_homography(tmp_path, method):
    if method == "akaze":
        try:
            cc.akaze_create()
        except RuntimeError as e:
            pytest.skip(f"SKIPPED: {e}")
    write_sequence(tmp_path, "s0")
    write_sequence(tmp_path, "s1_blank", blank=True)
    seqs = cc.discover(tmp_path)
    assert [s.name for s in seqs] == ["s0", "s1_blank"]
    res = {r.short_side: r for r in cc.evaluate(seqs, [method], {}, [240], None, 1, progress=False)}
    r = res[240].summary()
    assert r["pairs"] == 2 and r["failed"] == 1  # the blank pair has no features
    assert res[240].errors[0] < 2.0, res[240].errors
    assert 4 <= r["matches"] <= cc.TOP_K


def fake_sure(tmp_path: Path, n_good: int, n_bad: int, report_size=None) -> Path:
    """A stand-in for `sure match`: n_good exact matches under H (confidence 0.9..0.5) and
    n_bad garbage matches of confidence 0.1, in original pixels."""
    script = tmp_path / "fake_sure.py"
    script.write_text(f"""#!{sys.executable}
import json, sys
import numpy as np
args = sys.argv[1:]
out = args[args.index("--json") + 1]
w, h = map(int, args[args.index("--size") + 1].split("x"))
H = np.array({H.tolist()})
rng = np.random.default_rng(0)
a = rng.uniform(0, [320, 240], ({n_good + n_bad}, 2))
q = np.c_[a, np.ones(len(a))] @ H.T
b = q[:, :2] / q[:, 2:]
b[{n_good}:] = rng.uniform(0, [320, 240], ({n_bad}, 2))
conf = np.r_[np.linspace(0.9, 0.5, {n_good}), np.full({n_bad}, 0.1)]
size = {report_size!r} or [w, h]
json.dump(dict(keypoints0=a.tolist(), keypoints1=b.tolist(), confidence=conf.tolist(),
               image0_size=[320, 240], image1_size=[320, 240], model_input=size), open(out, "w"))
print("matches: %d in 12.5 ms" % len(a))
""")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def test_sure_path_keeps_top_1000_by_confidence(tmp_path):
    write_sequence(tmp_path / "seq", "s0")
    model = tmp_path / "m.sure"
    model.write_bytes(b"x")
    # 1000 exact matches outrank 400 garbage ones: the cut must keep exactly the exact ones.
    binary = fake_sure(tmp_path, 1000, 400)
    seqs = cc.discover(tmp_path / "seq")
    (r,) = cc.evaluate(seqs, [], {"fake": (model, ())}, [120], binary, 1, progress=False)
    assert r.matches == [1000]
    assert r.inliers == [1000]
    assert r.errors[0] < 1e-3
    assert r.ms == [12.5]
    assert r.within1 == [1000] and r.within3 == [1000]  # exact matches, garbage cut


def test_sure_path_rejects_wrong_input_size(tmp_path):
    write_sequence(tmp_path / "seq", "s0")
    model = tmp_path / "m.sure"
    model.write_bytes(b"x")
    binary = fake_sure(tmp_path, 10, 0, report_size=[320, 240])
    with pytest.raises(RuntimeError, match="sure ran at"):
        cc.evaluate(cc.discover(tmp_path / "seq"), [], {"fake": (model, ())}, [120], binary, 1,
                    progress=False)


def test_split_check(tmp_path):
    pool = tmp_path / "pool"
    (pool / "val").mkdir(parents=True)
    (pool / "train").mkdir()
    (pool / "val" / "v.png").write_bytes(b"")
    (pool / "train" / "t.png").write_bytes(b"")
    d = write_sequence(tmp_path / "seqs", "s0")
    (d / "SOURCE").write_text("v.png\nseed 1\n")
    cc.check_split(cc.discover(tmp_path / "seqs"), pool)
    (d / "SOURCE").write_text("t.png\n")
    with pytest.raises(ValueError, match="not \\(only\\) in"):
        cc.check_split(cc.discover(tmp_path / "seqs"), pool)
    (d / "SOURCE").unlink()
    with pytest.raises(ValueError, match="no SOURCE"):
        cc.check_split(cc.discover(tmp_path / "seqs"), pool)


def test_cli_errors_are_clean(tmp_path, capsys):
    assert cc.main([str(tmp_path / "missing")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cc.main([str(tmp_path / "empty"), "--methods", "sift"]) == 2
    assert "no sequences" in capsys.readouterr().err
    write_sequence(tmp_path / "seq", "s0")
    out = tmp_path / "r.json"
    assert cc.main([str(tmp_path / "seq"), "--methods", "sift", "orb", "--sides", "120",
                    "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert {s["method"] for s in rep["summary"]} == {"sift", "orb"}
    assert os.path.getsize(out) > 0


def test_match_residuals_in_original_pixels():
    # Image 1 640x480, image 2 320x240, model input 320x240: a point of image 1 at input (10, 20)
    # is (20, 40) in the original; H_gt moves it by (+4, -2) and halves it: true image (12, 19).
    h_gt = np.array([[0.5, 0, 2], [0, 0.5, -1], [0, 0, 1]], float)
    src = np.array([[10.0, 20.0], [10.0, 20.0], [10.0, 20.0]])
    dst = np.array([[12.0, 19.0], [12.6, 19.8], [15.0, 23.0]])  # exact, 1 px off, 5 px off
    res = cc.match_residuals(src, dst, h_gt, (640, 480), (320, 240), (320, 240))
    np.testing.assert_allclose(res, [0.0, 1.0, 5.0], atol=1e-12)
    assert cc.match_residuals(np.zeros((0, 2)), np.zeros((0, 2)), h_gt, (640, 480), (320, 240),
                              (320, 240)).shape == (0,)
    # A report without the columns (written before they existed) prints n/a, not an error.
    row = {"method": "sift", "short_side": 240, "auc3": 1, "auc5": 2, "auc10": 3, "matches": 4,
           "inliers": 2, "failed": 0, "pairs": 1, "ms_per_pair": 1.0}
    assert "| n/a | n/a |" in cc.markdown([row], [240], "t")


def test_parse_sure_with_extra_arguments(tmp_path):
    m = tmp_path / "m.sure"
    m.write_bytes(b"x")
    assert cc.parse_sure(f"a b={m}") == ("a b", (m, ()))
    assert cc.parse_sure(f"net only={m}|--refine|none") == ("net only", (m, ("--refine", "none")))
    assert cc.parse_sure(str(m)) == ("m", (m, ()))
    with pytest.raises(Exception, match="no model file"):
        cc.parse_sure(f"x={tmp_path / 'nope.sure'}|--refine|none")
