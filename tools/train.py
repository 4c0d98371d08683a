#!/usr/bin/env python3
"""Trains the SURE reference model on homography pairs from the Debian photo pool.

    python tools/train.py --config tiny --out runs/tiny-v1 --size 160x120 --batch 8 --steps 20000
    python tools/train.py --out runs/tiny-v1 --resume          # continue from runs/tiny-v1/latest.pt
    torchrun --nproc_per_node 2 tools/train.py ...              # DDP (gloo on CPU, nccl on CUDA)

Optimiser and schedule (paper section IV-A, E-LoFTR's conventions): AdamW, weight decay 1e-4,
lr = 2e-3 * (global batch / --ref-batch) (LoFTR/E-LoFTR scale the canonical lr linearly by
the true batch size against CANONICAL_BS = 64; the SURE paper quotes 2e-3 at its batch of
16, so `--ref-batch 16` reproduces the paper's lr per sample), linear warm-up, then cosine
decay to 2 % of the peak; gradient-norm clipping 0.5 (LoFTR's default).

Supervision: the head runs on the ground-truth coarse pairs (LoFTR/E-LoFTR train the fine
level on ground-truth matches) and, with `--own-weight W > 0`, also on the matcher's own coarse
matches of the step (mutual nearest neighbours above tau_c, as at inference), whose targets
come from the true homography and lie outside the cell for a wrong match (`gt.match_targets`,
clipped to `--own-clip` cells): the head then sees the mistakes it will be asked to doubt, and
the NIG loss raises rho / lowers eta there. That term is `W * lambda_f * L_f(own)` with its own
regulariser weight `--own-zeta`. Losses in `sure_ref/losses.py`, ground truth in
`sure_ref/gt.py`. Training pairs are random crops (`--size`) at random scale of a pool image
and its homography-warped view (`sure_ref/data.py`, `--strength`).

Outputs in --out: `log.csv` (training, every --log-every steps), `val.csv` (validation every
--val-every steps: coarse precision/recall, fine end-point error, homography AUC@3/5/10 px on
the HPatches-format val sequences), `curves.png`, `latest.pt` (every --ckpt-every steps or
--ckpt-minutes, and at the end) and `best.pt` (best val AUC@5). Checkpoints hold the model,
optimiser, step, RNG states, config JSON and the arguments.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch
import torch.distributed as dist

sys.path.insert(0, str(Path(__file__).resolve().parent))

from sure_ref import data as D  # noqa: E402
from sure_ref.config import SureConfig, get_config  # noqa: E402
from sure_ref.gt import homography_gt, match_targets, warp  # noqa: E402
from sure_ref.losses import LossWeights, fine_loss, sure_loss  # noqa: E402
from sure_ref.model import build_model, count_parameters, expand_avg_fusion  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TRAIN_FIELDS = ["step", "time_s", "lr", "loss", "loss_c", "loss_fx", "loss_fy", "fine_l1",
                "loss_own", "n_own", "n_gt", "step_s", "pairs_per_s"]
VAL_FIELDS = ["step", "time_s", "precision", "recall", "epe_px", "epe_px_filtered", "auc3",
              "auc5", "auc10", "matches", "pairs", "sp_ue", "sp_ua", "sp_conf", "sp_ua_ue",
              "val_s"]


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation (average ranks for ties); NaN for fewer than 3 values."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if len(x) < 3:
        return float("nan")

    def ranks(v):
        order = np.argsort(v, kind="stable")
        r = np.empty(len(v))
        r[order] = np.arange(len(v), dtype=np.float64)
        # average ranks of ties
        _, inv, cnt = np.unique(v, return_inverse=True, return_counts=True)
        sums = np.bincount(inv, weights=r)
        return sums[inv] / cnt[inv]

    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float((rx * rx).sum() * (ry * ry).sum()))
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


def parse_mix(s: str) -> Tuple[int, int, int]:
    """`WxH:BATCH` -> (w, h, batch)."""
    size, sep, batch = s.partition(":")
    if not sep or not batch.isdigit() or int(batch) < 1:
        raise SystemExit(f"--mix {s!r}: expected WxH:BATCH, e.g. 640x480:2")
    w, h = parse_size(size)
    return w, h, int(batch)


def parse_size(s: str) -> Tuple[int, int]:
    w, h = (int(v) for v in s.lower().split("x"))
    if w % 8 or h % 8:
        raise argparse.ArgumentTypeError(f"size {s}: width and height must be multiples of 8")
    return w, h


# --------------------------------------------------------------------------------------------
# Schedule


def lr_at(step: int, peak: float, warmup: int, total: int, final_ratio: float = 0.02) -> float:
    """Linear warm-up from 10 % to the peak over `warmup` steps, then cosine to final_ratio."""
    if step < warmup:
        return peak * (0.1 + 0.9 * step / max(1, warmup))
    t = min(1.0, (step - warmup) / max(1, total - warmup))
    return peak * (final_ratio + (1 - final_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


# --------------------------------------------------------------------------------------------
# Validation


def scale_homography(hm: np.ndarray, sx_a: float, sy_a: float, sx_b: float, sy_b: float) -> np.ndarray:
    """H between images resized by (sx, sy), OpenCV pixel convention (x' = s (x + .5) - .5)."""
    def m(sx, sy):
        return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
    out = m(sx_b, sy_b) @ hm @ np.linalg.inv(m(sx_a, sy_a))
    return out / out[2, 2]


def load_val_pairs(folder: Path, size: Tuple[int, int], max_seq: Optional[int] = None):
    """(img1, img_k, H_1_k) for every sequence in `folder`, resized to `size` (w, h)."""
    seqs = sorted(p for p in folder.iterdir() if p.is_dir())
    if max_seq:
        seqs = seqs[:max_seq]
    if not seqs:
        raise FileNotFoundError(f"no HPatches sequences in {folder}")
    w, h = size
    pairs = []
    for s in seqs:
        imgs, hs = D.read_hpatches_seq(s)
        r = [cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in imgs]
        for k in range(5):
            ha, wa = imgs[0].shape
            hb, wb = imgs[k + 1].shape
            hm = scale_homography(hs[k], w / wa, h / ha, w / wb, h / hb)
            pairs.append((r[0], r[k + 1], hm))
    return pairs


def corner_error(h_est: Optional[np.ndarray], h_gt: np.ndarray, w: int, h: int) -> float:
    if h_est is None:
        return float("inf")
    c = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
    return float(np.linalg.norm(D.warp_points(h_est, c) - D.warp_points(h_gt, c), axis=1).mean())


def auc(errors: Sequence[float], thresholds: Sequence[float]) -> List[float]:
    """Area under the recall-vs-error curve up to each threshold, normalised (LoFTR's)."""
    e = np.sort(np.asarray(errors, dtype=np.float64))
    recall = (np.arange(len(e)) + 1) / len(e)
    e = np.r_[0.0, e]
    recall = np.r_[0.0, recall]
    out = []
    for t in thresholds:
        last = np.searchsorted(e, t)
        x = np.r_[e[:last], t]
        y = np.r_[recall[:last], recall[last - 1]]
        out.append(float(np.trapezoid(y, x) / t))
    return out


@torch.no_grad()
def validate(model, pairs, device, batch: int = 8, ransac_px: float = 3.0, max_matches: int = 1000
             ) -> Dict[str, float]:
    """Coarse precision/recall, fine EPE and homography AUC on (A, B, H) pairs of one size."""
    was_training = model.training
    model.eval()
    t0 = time.time()
    n_pred = n_correct = n_gt = 0
    epe_all: List[float] = []
    epe_keep: List[float] = []
    errors: List[float] = []
    n_matches = 0
    # Every predicted match (right or wrong coarse cell): its end-point error against the
    # truth and its uncertainties, for the Spearman correlations.
    all_err: List[float] = []
    all_ua: List[float] = []
    all_ue: List[float] = []
    all_conf: List[float] = []
    for s in range(0, len(pairs), batch):
        chunk = pairs[s:s + batch]
        a = torch.from_numpy(np.stack([p[0] for p in chunk]))[:, None].to(device)
        b = torch.from_numpy(np.stack([p[1] for p in chunk]))[:, None].to(device)
        hm = torch.from_numpy(np.stack([p[2] for p in chunk]))
        h, w = a.shape[2:]
        gt = homography_gt(hm, (h, w), (h, w))
        out = model(a.float(), b.float())
        mb, mi, mj = (out["match_b"].cpu(), out["match_i"].cpu(), out["match_j"].cpu())
        w8 = w // 8
        # True image in B of each predicted A cell centre; correct if it lies in cell j.
        pa = out["pts_a"].cpu().double()
        q = torch.cat([warp(hm[bi:bi + 1], pa[mb == bi], 0.5)[0] for bi in range(len(chunk))]) \
            if len(mb) else torch.zeros(0, 2, dtype=torch.float64)
        # Points are grouped by batch index already (ordered by b, then i).
        cell_ok = ((torch.floor(q[:, 0] / 8) == (mj % w8).double())
                   & (torch.floor(q[:, 1] / 8) == torch.div(mj, w8, rounding_mode="floor").double()))
        n_pred += len(mb)
        n_correct += int(cell_ok.sum())
        n_gt += int(gt.b.numel())
        pb = out["pts_b"].cpu().double()
        err = (pb - q).norm(dim=1)
        keep = out["keep"].cpu()
        epe_all += err[cell_ok].tolist()
        if "u_a" in out and "u_e" in out:  # (a stand-in model may give no uncertainties)
            all_err += err.tolist()
            all_ua += out["u_a"].cpu().double().tolist()
            all_ue += out["u_e"].cpu().double().tolist()
            all_conf += out["pts_conf"].cpu().double().tolist()
        epe_keep += err[cell_ok & keep].tolist()
        for bi in range(len(chunk)):
            sel = (mb == bi) & keep
            src = pa[sel].numpy() - 0.5  # model -> OpenCV pixel coordinates
            dst = pb[sel].numpy() - 0.5
            conf = out["pts_conf"].cpu()[sel].numpy()
            if len(src) > max_matches:
                top = np.argsort(-conf)[:max_matches]
                src, dst = src[top], dst[top]
            n_matches += len(src)
            h_est = None
            if len(src) >= 4:
                h_est, _ = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px)
            errors.append(corner_error(h_est, chunk[bi][2], w, h))
    a3, a5, a10 = auc(errors, (3, 5, 10))
    model.train(was_training)
    return {
        "precision": n_correct / max(1, n_pred), "recall": n_correct / max(1, n_gt),
        "epe_px": float(np.mean(epe_all)) if epe_all else float("nan"),
        "epe_px_filtered": float(np.mean(epe_keep)) if epe_keep else float("nan"),
        "auc3": a3, "auc5": a5, "auc10": a10, "matches": n_matches / max(1, len(pairs)),
        "pairs": len(pairs), "sp_ue": spearman(all_err, all_ue), "sp_ua": spearman(all_err, all_ua),
        "sp_conf": spearman(all_err, [-c for c in all_conf]), "sp_ua_ue": spearman(all_ua, all_ue),
        "val_s": time.time() - t0,
    }


def apply_freeze(model, only: Sequence[str]) -> None:
    """With `only` (parameter-name prefixes, e.g. `head.`), trains those parameters alone: the
    others stop taking gradients and their modules run in eval mode (BatchNorm keeps its
    running statistics), so the frozen part of the network stays exactly as it was."""
    if not only:
        return
    for name, p in model.named_parameters():
        p.requires_grad_(any(name.startswith(o) for o in only))
    for name, m in model.named_modules():
        if name and not any(name.startswith(o) or o.startswith(name + ".") for o in only):
            m.eval()


def parse_override(kv: str, cfg: SureConfig):
    """`KEY=VALUE` for --set, VALUE parsed as JSON where it can be (numbers, booleans, lists)."""
    key, sep, value = kv.partition("=")
    if not sep or not hasattr(cfg, key):
        raise SystemExit(f"--set {kv}: expected KEY=VALUE with KEY a config field")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


# --------------------------------------------------------------------------------------------
# Logging


def append_csv(path: Path, fields: List[str], row: Dict[str, float]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=fields)
        if new:
            wr.writeheader()
        wr.writerow({k: (f"{row[k]:.6g}" if isinstance(row[k], float) else row[k]) for k in fields})


def read_csv(path: Path) -> List[Dict[str, float]]:
    if not path.exists():
        return []
    with open(path) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def truncate_csv(path: Path, max_step: int) -> None:
    """Drops rows written after the checkpoint we resume from (a run killed mid-way)."""
    if not path.exists():
        return
    with open(path) as f:
        rows = list(csv.DictReader(f))
        fields = rows[0].keys() if rows else None
    if fields is None:
        return
    with open(path, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(fields))
        wr.writeheader()
        for r in rows:
            if float(r["step"]) <= max_step:
                wr.writerow(r)


def plot_curves(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr, va = read_csv(out / "log.csv"), read_csv(out / "val.csv")
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    if tr:
        st = np.array([r["step"] for r in tr])

        def smooth(k):
            v = np.array([r[k] for r in tr])
            n = max(1, len(v) // 50)
            return np.convolve(v, np.ones(n) / n, mode="valid"), st[n - 1:]

        for k in ("loss", "loss_c"):
            v, s = smooth(k)
            ax[0, 0].plot(s, v, label=k)
        ax[0, 0].set_yscale("log")
        ax[0, 0].legend()
        ax[0, 0].set_title("training loss")
        for k in ("loss_fx", "loss_fy"):
            v, s = smooth(k)
            ax[0, 1].plot(s, v, label=k)
        v, s = smooth("fine_l1")
        ax2 = ax[0, 1].twinx()
        ax2.plot(s, v, "k:", label="|y - psi| (cells)")
        ax2.legend(loc="upper right")
        ax[0, 1].legend(loc="upper left")
        ax[0, 1].set_title("fine (NIG) loss per axis")
    if va:
        st = [r["step"] for r in va]
        for k in ("auc3", "auc5", "auc10"):
            ax[1, 0].plot(st, [r[k] for r in va], "o-", label=k)
        ax[1, 0].legend()
        ax[1, 0].set_title("val homography AUC (corner error, px)")
        ax[1, 1].plot(st, [r["precision"] for r in va], "o-", label="coarse precision")
        ax[1, 1].plot(st, [r["recall"] for r in va], "o-", label="coarse recall")
        ax[1, 1].set_ylim(0, 1)
        ax3 = ax[1, 1].twinx()
        ax3.plot(st, [r["epe_px"] for r in va], "k^:", label="fine EPE (px)")
        ax3.legend(loc="lower right")
        ax[1, 1].legend(loc="upper left")
        ax[1, 1].set_title("val coarse precision / recall, fine EPE")
    for a in ax.flat:
        a.set_xlabel("step")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Checkpoints


def save_checkpoint(path: Path, model, opt, step: int, sampler: D.PairSampler, args, cfg: SureConfig,
                    best: float, extra: Optional[dict] = None) -> None:
    state = {
        "model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
        "config": cfg.to_json(), "args": {k: v for k, v in vars(args).items() if k[0] != "_"},
        "best_auc5": best,
        "numpy_rng": sampler.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
        "format": "sure-train-v1", "elapsed_s": getattr(args, "_elapsed", lambda: 0.0)(),
    }
    if extra:
        state.update(extra)
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def model_only(path: Path, dest: Path) -> None:
    """A small copy (model + config + step) of a checkpoint, e.g. for committing."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    torch.save({k: ck[k] for k in ("model", "config", "step", "best_auc5", "format", "args")}, dest)


# --------------------------------------------------------------------------------------------
# Main loop


def setup_ddp():
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
        rank, world = dist.get_rank(), dist.get_world_size()
        local = int(os.environ.get("LOCAL_RANK", 0))
        if torch.cuda.is_available():
            torch.cuda.set_device(local)
        return rank, world, local
    return 0, 1, 0


def parse_args(argv=None):
    """Parses the CLI. With --resume, the arguments stored in --out/latest.pt are the defaults,
    so `train.py --out DIR --resume` continues the run as it was started (flags given on the
    command line, such as a larger --steps, still win)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    ck = Path(args.out) / "latest.pt"
    if args.resume and ck.exists():
        saved = torch.load(ck, map_location="cpu", weights_only=False).get("args", {})
        known = {a.dest for a in ap._actions}
        keep = {"out", "resume"}
        ap.set_defaults(**{k: (tuple(v) if k in ("size", "val_size") else v)
                           for k, v in saved.items() if k in known and k not in keep})
        args = ap.parse_args(argv)
    return args


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--data", default=str(ROOT / "data"), help="folder with pool/{train,val}")
    ap.add_argument("--val-seqs", default=str(ROOT / "data" / "hpatches-val"),
                    help="HPatches-format val sequences (tools/data.py hpatches)")
    ap.add_argument("--out", default=str(ROOT / "runs" / "tiny-v1"))
    ap.add_argument("--size", type=parse_size, default=(160, 120), help="training crop WxH")
    ap.add_argument("--mix", action="append", default=[], metavar="WxH:BATCH",
                    help="multi-scale training: the steps cycle through --size (at --batch) and each "
                         "--mix crop at its own batch (repeatable; e.g. --mix 640x480:2 makes every "
                         "other step a 640x480 batch of 2); the lr schedule counts every step")
    ap.add_argument("--val-size", type=parse_size, default=(320, 240))
    ap.add_argument("--val-max-seq", type=int, default=0, help="0: all sequences")
    ap.add_argument("--batch", type=int, default=8, help="per process")
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--lr", type=float, default=2e-3, help="lr at --ref-batch")
    ap.add_argument("--ref-batch", type=int, default=64, help="batch the lr refers to (E-LoFTR: 64)")
    ap.add_argument("--weight-decay", type=float, default=1e-4)
    ap.add_argument("--warmup", type=int, default=-1, help="warm-up steps (-1: 5 %% of --steps)")
    ap.add_argument("--clip", type=float, default=0.5)
    ap.add_argument("--strength", type=float, default=0.6, help="homography/photometric strength")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--log-every", type=int, default=10)
    ap.add_argument("--val-every", type=int, default=500)
    ap.add_argument("--ckpt-every", type=int, default=250)
    ap.add_argument("--ckpt-minutes", type=float, default=5.0)
    ap.add_argument("--resume", action="store_true", help="continue from --out/latest.pt")
    ap.add_argument("--init", default="", help="start from this checkpoint's weights")
    ap.add_argument("--zeta", type=float, default=1.0,
                    help="weight of the evidential regulariser L_reg in L_f (paper: 1; Deep Evidential "
                         "Regression uses 0.01 to 0.1)")
    ap.add_argument("--own-weight", type=float, default=0.0,
                    help="weight of the fine loss on the matcher's own coarse matches (0: ground-truth "
                         "pairs only, as LoFTR)")
    ap.add_argument("--own-zeta", type=float, default=None,
                    help="regulariser weight on the own matches (default: --zeta)")
    ap.add_argument("--train-only", nargs="*", default=[], metavar="PREFIX",
                    help="train only the parameters under these name prefixes (e.g. head.); the rest "
                         "is frozen, BatchNorm included")
    ap.add_argument("--own-clip", type=float, default=4.0,
                    help="clip of the own matches' targets, in cells per axis")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override one config field (repeatable; e.g. fusion_pool=conv); the run's "
                         "config, with the override, goes into run.json and every checkpoint")
    ap.add_argument("--train-files", nargs="*", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--no-val", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    return ap


def train(args) -> Dict[str, list]:
    rank, world, local = setup_ddp()
    torch.set_num_threads(args.threads)
    if args.device == "auto":
        device = torch.device(f"cuda:{local}" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = get_config(args.config)
    if args.set:
        cfg = cfg.replace(**dict(parse_override(kv, cfg) for kv in args.set))
    start_step, best = 0, -1.0
    ck = None
    if args.resume:
        path = out / "latest.pt"
        if not path.exists():
            raise SystemExit(f"--resume: {path} does not exist")
        ck = torch.load(path, map_location="cpu", weights_only=False)
        cfg = SureConfig.from_json(ck["config"])
        start_step, best = ck["step"], ck.get("best_auc5", -1.0)
    torch.manual_seed(args.seed + rank)
    model = build_model(cfg).to(device)
    if ck is not None:
        model.load_state_dict(ck["model"])
    elif args.init:
        init = torch.load(args.init, map_location="cpu", weights_only=False)["model"]
        model.load_state_dict(expand_avg_fusion(init, cfg))
    n_params = count_parameters(model)
    global_batch = args.batch * world
    peak = args.lr * global_batch / args.ref_batch
    warmup = args.warmup if args.warmup >= 0 else max(1, args.steps // 20)
    if args.train_only:
        apply_freeze(model, args.train_only)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=peak, weight_decay=args.weight_decay)
    if ck is not None:
        opt.load_state_dict(ck["optimizer"])
    ddp_model = model
    if world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[local] if device.type == "cuda" else None, find_unused_parameters=True)

    files = [Path(f) for f in args.train_files] if args.train_files else D.pool_files(Path(args.data), "train")
    w, h = args.size
    sampler = D.PairSampler(files, w, h, strength=args.strength, seed=args.seed * 1000 + rank)
    # One sampler per scale: (sampler, batch). The first is --size; its RNG state is the one the
    # checkpoint stores; the --mix samplers are re-seeded from the step on resume.
    scales = [(sampler, args.batch)]
    for k, spec in enumerate(args.mix):
        mw, mh, mbatch = parse_mix(spec)
        scales.append((D.PairSampler(files, mw, mh, strength=args.strength,
                                     seed=args.seed * 1000 + rank + 104729 * (k + 1) + 7919 * start_step),
                       mbatch))
    if ck is not None and rank == 0 and "numpy_rng" in ck:
        sampler.rng.bit_generator.state = ck["numpy_rng"]
    elif ck is not None:
        sampler.rng = np.random.default_rng(args.seed * 1000 + rank + 7919 * start_step)
    if ck is not None:
        truncate_csv(out / "log.csv", start_step)
        truncate_csv(out / "val.csv", start_step)
    val_pairs = None
    if rank == 0 and not args.no_val:
        val_pairs = load_val_pairs(Path(args.val_seqs), args.val_size, args.val_max_seq or None)
    if rank == 0:
        (out / "run.json").write_text(json.dumps({
            "config": cfg.to_dict(), "args": {k: v for k, v in vars(args).items() if k[0] != "_"}, "params": n_params, "world": world,
            "global_batch": global_batch, "peak_lr": peak, "warmup": warmup,
            "train_images": len(files), "val_pairs": len(val_pairs) if val_pairs else 0,
            "torch": torch.__version__, "device": str(device),
        }, indent=1, default=str) + "\n")
    weights = LossWeights(zeta=args.zeta)
    history: Dict[str, list] = {"loss": [], "loss_c": [], "fine_l1": []}
    bar = None
    if rank == 0 and not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=args.steps, initial=start_step, dynamic_ncols=True,
                   mininterval=1.0 if sys.stderr.isatty() else 30.0)
    t_start = time.time() - (ck.get("elapsed_s", 0.0) if ck is not None else 0.0)
    args._elapsed = lambda: time.time() - t_start  # wall time of the run over all sittings
    last_ckpt = time.time()
    acc: Dict[str, float] = {}
    t_log = time.time()
    n_acc = 0
    model.train()
    apply_freeze(model, args.train_only)
    step = start_step
    while step < args.steps:
        lr = lr_at(step, peak, warmup, args.steps)
        for g in opt.param_groups:
            g["lr"] = lr
        t0 = time.time()
        scale_sampler, batch = scales[step % len(scales)]
        h, w = scale_sampler.h, scale_sampler.w
        a, b, hm = scale_sampler.batch(batch)
        ta = torch.from_numpy(a)[:, None].to(device).float()
        tb = torch.from_numpy(b)[:, None].to(device).float()
        gt = homography_gt(torch.from_numpy(hm), (h, w), (h, w))
        gt_conf, gt_fine = gt.conf.to(device), gt.fine.to(device)
        gt_idx = (gt.b.to(device), gt.i.to(device), gt.j.to(device))
        res = ddp_model(ta, tb, pairs=gt_idx)
        losses = sure_loss(res, gt_conf, gt_fine, weights, gt_idx)
        n_own = 0
        losses["loss_own"] = torch.zeros(())
        if args.own_weight > 0:
            mb, mi, mj = res["match_b"], res["match_i"], res["match_j"]
            y_own, ok = match_targets(torch.from_numpy(hm), mb.cpu(), mi.cpu(), mj.cpu(), (h, w), (h, w),
                                      clip=args.own_clip)
            ok = ok.to(device)
            if bool(ok.any()):
                own = model.refine(res, mb[ok], mi[ok], mj[ok])
                zeta_own = args.zeta if args.own_zeta is None else args.own_zeta
                lf = fine_loss(y_own.to(device)[ok], own["psi"], own["eta"], own["kappa"], own["rho"], zeta_own)
                losses["loss_own"] = lf[0] + lf[1]
                losses["loss"] = losses["loss"] + args.own_weight * weights.lambda_f * losses["loss_own"]
                n_own = int(ok.sum())
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip) if args.clip > 0 else None
        finite = torch.isfinite(losses["loss"]) and (gnorm is None or torch.isfinite(gnorm))
        if finite:
            opt.step()
        step += 1
        for k in ("loss", "loss_c", "loss_fx", "loss_fy", "fine_l1", "loss_own"):
            acc[k] = acc.get(k, 0.0) + float(losses[k].detach())
        acc["n_own"] = acc.get("n_own", 0.0) + n_own / batch
        acc["n_gt"] = acc.get("n_gt", 0.0) + gt.b.numel() / batch
        n_acc += 1
        for k in history:
            history[k].append(float(losses[k].detach()))
        if bar is not None:
            bar.update(1)
        if rank == 0 and (step % args.log_every == 0 or step == args.steps):
            dt = (time.time() - t_log) / n_acc
            row = {k: v / n_acc for k, v in acc.items()}
            row.update(step=step, time_s=time.time() - t_start, lr=lr, step_s=dt,
                       pairs_per_s=global_batch / dt)
            append_csv(out / "log.csv", TRAIN_FIELDS, row)
            if bar is not None:
                bar.set_postfix(loss=f"{row['loss']:.3f}", c=f"{row['loss_c']:.3f}",
                                fx=f"{row['loss_fx']:.2f}", l1=f"{row['fine_l1']:.3f}",
                                pps=f"{row['pairs_per_s']:.1f}", refresh=False)
            acc, n_acc, t_log = {}, 0, time.time()
        if rank == 0 and val_pairs is not None and (step % args.val_every == 0 or step == args.steps):
            v = validate(model, val_pairs, device)
            apply_freeze(model, args.train_only)
            v.update(step=step, time_s=time.time() - t_start)
            append_csv(out / "val.csv", VAL_FIELDS, v)
            if not args.quiet:
                print(f"\nval step {step}: " + " ".join(f"{k} {v[k]:.4g}" for k in VAL_FIELDS[2:]),
                      flush=True)
            if v["auc5"] > best:
                best = v["auc5"]
                save_checkpoint(out / "best.pt", model, opt, step, sampler, args, cfg, best, {"val": v})
            plot_curves(out)
        if rank == 0 and (step % args.ckpt_every == 0 or time.time() - last_ckpt > 60 * args.ckpt_minutes
                          or step == args.steps):
            save_checkpoint(out / "latest.pt", model, opt, step, sampler, args, cfg, best)
            last_ckpt = time.time()
    if bar is not None:
        bar.close()
    if rank == 0:
        plot_curves(out)
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return history


def main(argv=None) -> None:
    train(parse_args(argv))


if __name__ == "__main__":
    main()
