"""train.py: a 20-step smoke run whose loss decreases, resume, validation metrics, DDP (gloo)."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

TOOLS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOOLS))

import train as T  # noqa: E402
from sure_ref import data as D  # noqa: E402
from test_data import texture  # noqa: E402


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("train")
    files = []
    for i in range(4):
        f = d / f"img{i}.png"
        cv2.imwrite(str(f), texture(480, 640, seed=100 + i))
        files.append(f)
    D.write_hpatches(files[:2], d / "hp", 2, 128, 96, seed=3)
    return d, files


def args_for(d, files, out, steps, extra=()):
    return T.parse_args([
        "--out", str(out), "--train-files", *map(str, files), "--val-seqs", str(d / "hp"),
        "--size", "96x64", "--val-size", "128x96", "--batch", "4", "--steps", str(steps),
        "--warmup", "2", "--lr", "2e-3", "--ref-batch", "4", "--log-every", "5",
        "--val-every", "10", "--ckpt-every", "10", "--quiet", "--threads", "2", *extra])


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_smoke_20_steps_loss_decreases(workdir):
    d, files = workdir
    out = d / "run"
    hist = T.train(args_for(d, files, out, 20))
    loss = np.array(hist["loss"])
    assert len(loss) == 20 and np.isfinite(loss).all()
    first, last = loss[:5].mean(), loss[-5:].mean()
    print(f"smoke losses: first 5 mean {first:.3f}, last 5 mean {last:.3f}; all {np.round(loss, 3).tolist()}")
    assert last < 0.7 * first
    tr = rows(out / "log.csv")
    assert [int(r["step"]) for r in tr] == [5, 10, 15, 20]
    va = rows(out / "val.csv")
    assert [int(r["step"]) for r in va] == [10, 20]
    for r in va:
        for k in ("precision", "recall", "auc3", "auc5", "auc10"):
            assert 0.0 <= float(r[k]) <= 1.0
    assert (out / "curves.png").stat().st_size > 1000
    ck = torch.load(out / "latest.pt", weights_only=False)
    assert ck["step"] == 20 and "optimizer" in ck
    assert (out / "best.pt").exists()


def test_resume_continues_from_checkpoint(workdir):
    d, files = workdir
    out = d / "resume"
    T.train(args_for(d, files, out, 10))
    ck10 = torch.load(out / "latest.pt", weights_only=False)
    # The stored arguments are the defaults of a resumed run; --steps extends it.
    args = T.parse_args(["--out", str(out), "--resume", "--steps", "15"])
    assert args.size == (96, 64) and args.batch == 4 and args.ref_batch == 4 and args.quiet
    hist = T.train(args)
    assert len(hist["loss"]) == 5  # only steps 11..15 ran
    ck15 = torch.load(out / "latest.pt", weights_only=False)
    assert ck15["step"] == 15
    assert any(not torch.equal(ck10["model"][k], ck15["model"][k]) for k in ck10["model"])
    assert [int(r["step"]) for r in rows(out / "log.csv")] == [5, 10, 15]


def test_auc_and_scale_homography():
    assert T.auc([0.0, 0.0], [3])[0] == pytest.approx(1.0)
    assert T.auc([float("inf")] * 3, [3, 5])[0] == 0.0
    # Errors 1 and 6 px: recall 0.5 from 1 px on; AUC@3 = (2 * 0.5) / 3 (trapezoid from 0..1 adds 0.25/3).
    assert T.auc([1.0, 6.0], [3])[0] == pytest.approx((0.5 * 1 * 0.5 + 2 * 0.5) / 3)
    hm = np.array([[1.1, 0.05, 3], [-0.02, 0.95, -2], [1e-4, 2e-4, 1]])
    s = T.scale_homography(hm, 0.5, 0.5, 0.5, 0.5)
    p = np.array([[10.0, 20.0], [100.0, 50.0]])
    q = D.warp_points(hm, p)
    ps = (p + 0.5) * 0.5 - 0.5
    qs = (q + 0.5) * 0.5 - 0.5
    assert np.allclose(D.warp_points(s, ps), qs)


def test_validation_on_perfect_matches_scores_one(workdir, monkeypatch):
    """With a model replaced by one that outputs exact matches, precision and AUC are 1."""
    from sure_ref.gt import homography_gt

    d, _ = workdir
    pairs = T.load_val_pairs(d / "hp", (128, 96))

    class Oracle(torch.nn.Module):
        def forward(self, a, b):
            n, _, h, w = a.shape
            gt = homography_gt(self.hm, (h, w), (h, w))
            m = gt.b.numel()
            return {"match_b": gt.b, "match_i": gt.i, "match_j": gt.j, "pts_a": gt.pts_a,
                    "pts_b": gt.pts_b, "keep": torch.ones(m, dtype=torch.bool),
                    "pts_conf": torch.ones(m)}

    oracle = Oracle()
    orig = T.homography_gt

    def spy(hm, *a, **k):
        oracle.hm = hm
        return orig(hm, *a, **k)

    monkeypatch.setattr(T, "homography_gt", spy)
    v = T.validate(oracle, pairs, torch.device("cpu"))
    assert v["precision"] == pytest.approx(1.0) and v["recall"] == pytest.approx(1.0)
    assert v["epe_px"] < 1e-3 and v["auc3"] > 0.99


@pytest.mark.skipif(os.environ.get("SURE_SKIP_DDP") == "1", reason="SURE_SKIP_DDP=1")
def test_ddp_gloo_two_processes(workdir):
    d, files = workdir
    out = d / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
           str(TOOLS / "train.py"), "--out", str(out), "--train-files", *map(str, files), "--no-val",
           "--size", "64x64", "--batch", "2", "--steps", "3", "--log-every", "1", "--quiet", "--threads", "1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    tr = rows(out / "log.csv")
    assert [int(r["step"]) for r in tr] == [1, 2, 3]
    assert float(tr[0]["pairs_per_s"]) > 0
    assert torch.load(out / "latest.pt", weights_only=False)["args"]["batch"] == 2


def test_set_override_and_init_from_avg_fusion(workdir):
    d, files = workdir
    T.train(args_for(d, files, d / "avg", 2, ["--no-val"]))
    out = d / "conv"
    T.train(args_for(d, files, out, 2, ["--no-val", "--set", "fusion_pool=conv", "--set", "tau_c=0.3",
                                        "--init", str(d / "avg" / "latest.pt")]))
    ck = torch.load(out / "latest.pt", weights_only=False)
    cfg = T.SureConfig.from_json(ck["config"])
    assert cfg.fusion_pool == "conv" and cfg.tau_c == 0.3
    assert ck["model"]["fusion.proj2.weight"].shape[-2:] == (4, 4)
    with pytest.raises(SystemExit):
        T.train(args_for(d, files, d / "bad", 1, ["--no-val", "--set", "no_such_field=1"]))


def test_own_matches_term_runs_and_is_logged(workdir):
    d, files = workdir
    out = d / "own"
    hist = T.train(args_for(d, files, out, 10, ["--own-weight", "1.0", "--own-zeta", "0.05",
                                                "--set", "tau_c=0.0"]))
    assert np.isfinite(hist["loss"]).all()
    tr = rows(out / "log.csv")
    assert all(np.isfinite(float(r["loss_own"])) for r in tr)
    # tau_c = 0 admits every mutual nearest neighbour, so the head sees own matches.
    assert sum(float(r["n_own"]) for r in tr) > 0
    va = rows(out / "val.csv")
    for r in va:
        for k in ("sp_ue", "sp_ua", "sp_conf", "sp_ua_ue"):
            assert k in r


def test_spearman():
    x = [1.0, 2.0, 3.0, 4.0, 5.0]
    assert T.spearman(x, [10.0, 20.0, 30.0, 40.0, 50.0]) == pytest.approx(1.0)
    assert T.spearman(x, [5.0, 4.0, 3.0, 2.0, 1.0]) == pytest.approx(-1.0)
    # monotone but non-linear: still 1
    assert T.spearman(x, [1.0, 8.0, 27.0, 64.0, 125.0]) == pytest.approx(1.0)
    assert np.isnan(T.spearman([1.0, 2.0], [1.0, 2.0]))


def test_train_only_the_head_leaves_the_rest_bit_identical(workdir):
    d, files = workdir
    out = d / "headonly"
    T.train(args_for(d, files, out, 4, ["--own-weight", "1.0", "--set", "tau_c=0.0", "--no-val"]))
    before = torch.load(out / "latest.pt", weights_only=False)["model"]
    out2 = d / "headonly2"
    T.train(args_for(d, files, out2, 4, ["--init", str(out / "latest.pt"), "--own-weight", "1.0",
                                         "--set", "tau_c=0.0", "--train-only", "head.", "--no-val"]))
    after = torch.load(out2 / "latest.pt", weights_only=False)["model"]
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert changed and all(k.startswith("head.") for k in changed), changed


def test_mix_cycles_sizes_and_batches(workdir):
    """--mix: the steps cycle through --size and each WxH:BATCH; the ground-truth pairs per image
    follow the crop (a 128x96 crop has twice the cells of a 96x64 one)."""
    d, files = workdir
    out = d / "mix"
    hist = T.train(args_for(d, files, out, 6, ["--mix", "128x96:2", "--log-every", "1",
                                                "--no-val"]))
    assert len(hist["loss"]) == 6 and np.isfinite(hist["loss"]).all()
    n_gt = [float(r["n_gt"]) for r in rows(out / "log.csv")]
    # Steps 1, 3, 5 are 96x64 (96 cells per image), 2, 4, 6 are 128x96 (192 cells).
    assert max(n_gt[0::2]) < min(n_gt[1::2]), n_gt
    assert T.parse_mix("640x480:2") == (640, 480, 2)
    for bad in ("640x480", "640x480:0", "640x480:x"):
        with pytest.raises(SystemExit):
            T.parse_mix(bad)
