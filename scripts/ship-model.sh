#!/usr/bin/env bash
# Ship a trained `tiny` checkpoint: export -> import -> quantize (int8 calibrated on the TRAIN
# split, f16) -> `sure compare` against float on the VAL sequences -> evaluation against
# OpenCV SIFT / ORB / AKAZE -> models/MODEL_CARD.md.
#
#   scripts/ship-model.sh                       # runs/tiny-v1/best.pt -> models/
#   CKPT=runs/tiny-v1/latest.pt scripts/ship-model.sh
#   CLASSIC=1 scripts/ship-model.sh             # also re-run the classic baselines
#
# Environment: RUN (runs/tiny-v1), CKPT ($RUN/best.pt), OUT (models), VAL (data/hpatches-val,
# written by `tools/data.py hpatches` from the pool's val split), POOL (data/pool), PAIRS (128
# calibration pairs, drawn from $POOL/train only), SIDES ("120 240 480"), CLASSIC (0: reuse
# $OUT/eval-classic-baselines.json when it exists; the classic numbers do not depend on the
# model), STEP (all; `card` only rewrites MODEL_CARD.md and README.md's accuracy block from the
# reports already in $OUT), README_BLOCK (1: with OUT=models, rewrite README.md's accuracy block),
# TAU_C (empty: the checkpoint's; else the exported coarse confidence threshold, noted in the
# card with TAU_C_WHY), CRITERION (auto: `sure quantize` picks the int8 clipping criterion on
# the coordinates of held-out train pairs; or max, p99.99, mse), TAU_C_CELLS (empty: the checkpoint's; else the grid, in cells per image,
# above which the threshold falls as tau_c * (TAU_C_CELLS / cells)^2; docs/MODEL.md).
#
# Quantization targets (docs/QUANTIZATION.md): on the network's matches at 320x240, int8 median
# coordinate difference <= 0.25 px, p95 <= 0.75 px, coarse Jaccard >= 0.80 and u ratios within
# 0.1; f16 median <= 0.01 px, p95 <= 0.05 px, Jaccard >= 0.97 (INT8_GATE, F16_GATE). The AUC@5
# drop is reported (mean of SEEDS RANSAC seeds, with one seed's range), not gated: RANSAC alone
# moves it by most of a point. A missed target does not stop the script: `sure compare` writes
# the numbers, the card states the verdict.
set -euo pipefail
cd "$(dirname "$0")/.."

RUN=${RUN:-runs/tiny-v1}
CKPT=${CKPT:-$RUN/best.pt}
OUT=${OUT:-models}
VAL=${VAL:-data/hpatches-val}
POOL=${POOL:-data/pool}
PAIRS=${PAIRS:-128}
SIDES=${SIDES:-120 240 480}
CLASSIC=${CLASSIC:-0}
TAU_C=${TAU_C:-}
TAU_C_WHY=${TAU_C_WHY:-}
TAU_C_CELLS=${TAU_C_CELLS:-}
INT8_GATE=${INT8_GATE:---max-median-px 0.25 --max-p95-px 0.75 --min-jaccard 0.80 --max-u-ratio-dev 0.1}
F16_GATE=${F16_GATE:---max-median-px 0.01 --max-p95-px 0.05 --min-jaccard 0.97}
SEEDS=${SEEDS:-10}
CRITERION=${CRITERION:-auto}
STEP=${STEP:-all}
PY=tools/.venv/bin/python
SURE=target/release/sure
CONTRIB=data/cache/opencv-contrib

say() { printf '\n== %s\n' "$*"; }
die() { printf 'error: %s\n' "$*" >&2; exit 1; }

[ -f "$CKPT" ] || die "no checkpoint $CKPT"
[ -x "$PY" ] || die "no Python venv: python3 -m venv tools/.venv && tools/.venv/bin/pip install -r tools/requirements.txt"
[ -d "$POOL/train" ] || die "no $POOL/train: tools/.venv/bin/python tools/data.py build"
[ -d "$VAL" ] || die "no $VAL: tools/.venv/bin/python tools/data.py hpatches"
[ "$PAIRS" -ge 100 ] || die "PAIRS=$PAIRS: use at least 100 calibration pairs"
mkdir -p "$OUT"

if [ "$STEP" != card ]; then
say "build the sure binary (release)"
cargo build --release -q --bin sure
# Work on a private copy: another build in the shared target/ must not swap the binary mid-run.
SURE=$(mktemp "${TMPDIR:-/tmp}/sure-ship.XXXXXX")
trap 'rm -f "$SURE"' EXIT
cp target/release/sure "$SURE" && chmod 755 "$SURE"
# Provenance of the binary that quantizes and evaluates (the card quotes it).
{ echo "commit $(git rev-parse --short HEAD)"; echo "built $(date -u '+%Y-%m-%d %H:%M:%S') UTC";
  git status --porcelain -- sure-core sure-host tools/sure_ref tools/export.py | sed 's/^/dirty /'
} > "$OUT/build-info.txt"

# AKAZE lives in opencv-contrib's xfeatures2d since OpenCV 5; install the contrib build of the
# same version beside the venv (not into it) and put it first on PYTHONPATH for the comparison.
if ! "$PY" -c 'import cv2, sys; sys.exit(0 if hasattr(cv2, "AKAZE_create") else 1)'; then
    if ! PYTHONPATH=$CONTRIB "$PY" -c 'import cv2; cv2.xfeatures2d.AKAZE_create()' 2>/dev/null; then
        ver=$("$PY" -c 'import importlib.metadata as m; print(m.version("opencv-python-headless"))')
        say "install opencv-contrib-python-headless==$ver into $CONTRIB (for AKAZE)"
        "$PY" -m pip install -q --no-deps --target "$CONTRIB" "opencv-contrib-python-headless==$ver"
    fi
    export PYTHONPATH=$CONTRIB${PYTHONPATH:+:$PYTHONPATH}
fi

F32_ST=$OUT/sure-tiny-f32.safetensors
F32=$OUT/sure-tiny-f32.sure
F16=$OUT/sure-tiny-f16.sure
INT8=$OUT/sure-tiny-int8.sure

say "export $CKPT -> $F32_ST${TAU_C:+ (tau_c $TAU_C)}${TAU_C_CELLS:+ (tau_c_cells $TAU_C_CELLS)}"
"$PY" tools/export.py weights --checkpoint "$CKPT" --out "$F32_ST" ${TAU_C:+--tau-c "$TAU_C"} \
    ${TAU_C_CELLS:+--set "tau_c_cells=$TAU_C_CELLS"}
if [ "$CRITERION" != auto ]; then
  echo "note int8 clipping criterion given: $CRITERION (CRITERION; not chosen by sure quantize --criterion auto). ${CRITERION_WHY:-}" >> "$OUT/build-info.txt"
fi
if [ -n "$TAU_C_CELLS" ]; then
  echo "note Exported with tau_c_cells = $TAU_C_CELLS: the coarse threshold is tau_c up to $TAU_C_CELLS cells per image and tau_c * ($TAU_C_CELLS / cells)^2 above (docs/MODEL.md, \"Coarse threshold\")." >> "$OUT/build-info.txt"
fi
if [ -n "$TAU_C" ]; then
  echo "note Exported with tau_c = $TAU_C (the coarse confidence threshold; the training config has $("$PY" -c 'import sys, torch; import json; c = torch.load(sys.argv[1], map_location="cpu", weights_only=False); print(json.loads(c["config"])["tau_c"])' "$CKPT")). ${TAU_C_WHY:-}" >> "$OUT/build-info.txt"
fi
say "import -> $F32"
"$SURE" import "$F32_ST" "$F32"

say "quantize int8: $PAIRS calibration pairs from $POOL/train (criterion $CRITERION; auto: chosen on other train pairs)"
"$SURE" quantize "$F32" "$POOL/train" --dtype int8 --out "$INT8" --pairs "$PAIRS" --size 320x240 --criterion "$CRITERION" \
    --json "$OUT/quantize-int8.json" --markdown "$OUT/quantize-int8.md"
say "quantize f16 (rounding, no calibration)"
"$SURE" quantize "$F32" "$POOL/train" --dtype f16 --out "$F16" | tee "$OUT/quantize-f16.txt"

say "compare int8 and f16 with float on $VAL (320x240)"
set +e
# shellcheck disable=SC2086 # the gates are lists of flags
"$SURE" compare "$F32" "$INT8" "$VAL" --size 320x240 --seeds "$SEEDS" $INT8_GATE \
    --json "$OUT/compare-int8.json" --markdown "$OUT/compare-int8.md" > "$OUT/compare-int8.txt"
echo "int8 compare exit status $?" | tee -a "$OUT/compare-int8.txt"
# shellcheck disable=SC2086
"$SURE" compare "$F32" "$F16" "$VAL" --size 320x240 --seeds "$SEEDS" $F16_GATE \
    --json "$OUT/compare-f16.json" --markdown "$OUT/compare-f16.md" > "$OUT/compare-f16.txt"
echo "f16 compare exit status $?" | tee -a "$OUT/compare-f16.txt"
set -e
tail -n 4 "$OUT/compare-int8.txt" "$OUT/compare-f16.txt"

read -r -a sides <<< "$SIDES"
if [ "$CLASSIC" = 1 ] || [ ! -f "$OUT/eval-classic-baselines.json" ]; then
    say "classic baselines (SIFT, ORB, AKAZE) on $VAL at ${sides[*]}"
    "$PY" tools/compare_classic.py "$VAL" --sides "${sides[@]}" --pool "$POOL" \
        --title "Classic baselines" \
        --json "$OUT/eval-classic-baselines.json" --markdown "$OUT/eval-classic-baselines.md"
fi
say "sure int8 (with and without the sub-pixel refinement) and f32 through the same protocol; cross-check with sure eval hpatches at 240"
"$PY" tools/compare_classic.py "$VAL" --sides "${sides[@]}" --pool "$POOL" --sure-bin "$SURE" --methods \
    --sure "sure-tiny int8=$INT8" --sure "sure-tiny int8, network only=$INT8|--refine|none" \
    --sure "sure-tiny f32=$F32" \
    --include "$OUT/eval-classic-baselines.json" --crosscheck-eval 240 \
    --title "sure-tiny vs classic matchers, HPatches protocol on the val sequences" \
    --json "$OUT/eval-classic.json" --markdown "$OUT/eval-classic.md"

fi

say "model card"
MACS=$(cd tools && .venv/bin/python -m sure_ref.model --report --config tiny --size 160x120 320x240 640x480)
export RUN CKPT OUT VAL POOL PAIRS MACS TAU_C TAU_C_CELLS CRITERION
"$PY" - <<'EOF'
import csv, json, os, subprocess
from pathlib import Path

import torch

run, out, ckpt = Path(os.environ["RUN"]), Path(os.environ["OUT"]), Path(os.environ["CKPT"])
rj = json.loads((run / "run.json").read_text())
man = json.loads(Path("data/manifest.json").read_text())
ck = torch.load(ckpt, map_location="cpu", weights_only=False)
log = list(csv.DictReader(open(run / "log.csv")))
val = list(csv.DictReader(open(run / "val.csv")))
q8 = json.loads((out / "quantize-int8.json").read_text())
c8 = json.loads((out / "compare-int8.json").read_text())
c16 = json.loads((out / "compare-f16.json").read_text())
ev = json.loads((out / "eval-classic.json").read_text())
cross = {c["name"]: c for c in ev["crosscheck_eval"]}
size = lambda p: (out / p).stat().st_size

counts = {}
for im in man["images"]:
    c = counts.setdefault(im["package"], {"train": 0, "val": 0})
    c[im["split"]] += 1
last = log[-1]
best = max(val, key=lambda r: float(r["auc5"]))
cfg = rj["config"]
a = rj["args"]


def lineage(run_dir: Path):
    """The run and the runs its weights came from (run.json `args.init`, followed back)."""
    chain, seen = [], set()
    d = run_dir
    while d is not None and (d / "run.json").exists() and d.resolve() not in seen:
        seen.add(d.resolve())
        j = json.loads((d / "run.json").read_text())
        lg = list(csv.DictReader(open(d / "log.csv"))) if (d / "log.csv").exists() else []
        vl = list(csv.DictReader(open(d / "val.csv"))) if (d / "val.csv").exists() else []
        chain.append((d, j, lg, vl))
        init = j["args"].get("init")
        d = Path(init).parent if init else None
    return chain[::-1]


chain = lineage(run)
sizes = sorted({tuple(j["args"]["size"]) for _, j, _, _ in chain}, key=lambda t: t[0] * t[1])
hours = sum(float(lg[-1]["time_s"]) for _, _, lg, _ in chain if lg) / 3600
steps_total = sum(int(float(lg[-1]["step"])) for _, _, lg, _ in chain if lg)


def md_table(rows, head):
    return "\n".join(["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
                     + ["| " + " | ".join(str(x) for x in r) + " |" for r in rows])


TOL_TEXT = {"max_median_px": "median <= {} px", "max_p95_px": "p95 <= {} px", "min_jaccard": "Jaccard >= {}",
            "max_u_ratio_dev": "u ratio <= {}", "max_auc5_drop": "AUC@5 drop <= {}",
            "min_spearman_ua": "Spearman u_a >= {}", "min_spearman_ue": "Spearman u_e >= {}"}


def verdict(c):
    """AUC@5 drop, the gate `sure compare` checked (from its JSON) and whether it held."""
    drop = c["auc_float"][1] - c["auc_quant"][1]
    gate = ", ".join(TOL_TEXT[k].format(v) for k, v in c["tolerances"].items() if v is not None)
    return drop, gate, "met" if not c["violations"] else "NOT met (" + "; ".join(c["violations"]) + ")"


def drop_text(c):
    lo, hi = c.get("auc5_drop_range") or (float("nan"), float("nan"))
    return f"{c['auc_float'][1] - c['auc_quant'][1]:+.2f} ({lo:+.2f} to {hi:+.2f})"


info = (out / "build-info.txt").read_text().splitlines()
field = lambda k: [l.split(" ", 1)[1] for l in info if l.startswith(k + " ")]
head = (field("commit") or ["?"])[0]
date = (field("built") or ["?"])[0]
dirty = ("; uncommitted changes in the working tree then: "
         + ", ".join(f"`{l[3:]}`" for l in field("dirty"))) if field("dirty") else ""
notes = field("note")
d8, g8, v8 = verdict(c8)
d16, g16, v16 = verdict(c16)
L = []
def _best_auc5(vl):
    return max((100 * float(r["auc5"]) for r in vl), default=float("nan"))


lineage_table = md_table(
    [(f"`{d}`", f"{j['args']['size'][0]}x{j['args']['size'][1]}", j["args"]["batch"], j.get("peak_lr"),
      lg[-1]["step"] if lg else "?", f"{float(lg[-1]['time_s']) / 3600:.2f}" if lg else "?",
      j["args"].get("zeta", 1.0), ", ".join(j["args"].get("set") or []) or "-",
      f"`{j['args']['init']}`" if j["args"].get("init") else "random", f"{_best_auc5(vl):.1f}")
     for d, j, lg, vl in chain],
    ["run", "crop", "batch", "peak lr", "steps", "hours", "zeta", "config overrides", "init",
     "best val AUC@5 (train.py)"])
L.append(f"""# Model card: sure-tiny

The default model of `sure`: the `tiny` configuration of the SURE matcher (docs/MODEL.md),
trained on the project's Debian photo pool, shipped as float (`sure-tiny-f32.safetensors`,
`sure-tiny-f32.sure`), fp16 (`sure-tiny-f16.sure`) and int8 (`sure-tiny-int8.sure`, the one
`sure match` picks by default). Everything below is regenerated by `scripts/ship-model.sh`.

The `sure` binary that quantized and evaluated was built from commit `{head}` on {date}{dirty}.
{"".join(chr(10) + "* " + n for n in notes)}

## Files

| file | bytes | what |
| --- | ---: | --- |
| `sure-tiny-f32.safetensors` | {size('sure-tiny-f32.safetensors')} | fused, BN-folded float weights (`tools/export.py weights`) |
| `sure-tiny-f32.sure` | {size('sure-tiny-f32.sure')} | the same as a `.sure` blob (`sure import`) |
| `sure-tiny-f16.sure` | {size('sure-tiny-f16.sure')} | every tensor rounded to IEEE half (`sure quantize --dtype f16`) |
| `sure-tiny-int8.sure` | {size('sure-tiny-int8.sure')} | int8 weights/activations, calibrated (`sure quantize --dtype int8`, criterion `{q8.get('chosen', '?')}`) |

## Data

Debian packages, screened and de-duplicated by `tools/data.py build` (manifest
`data/manifest.json`, format `{man['format']}`, longest side {man['max_side']} px, {man['val_percent']} % of
the images to the val split by hash): {man['counts']['train']} train and {man['counts']['val']} val images.

""")
L.append(md_table([(p, man["packages"][p].get("deb", ""), counts.get(p, {}).get("train", 0),
                    counts.get(p, {}).get("val", 0)) for p in sorted(man["packages"])],
                  ["package", "deb", "train images", "val images"]))
L.append(f"""

Training pairs: each train image warped by a random homography (strength {a['strength']}) and
photometric changes, at {a['size'][0]}x{a['size'][1]} (`tools/train.py`; the run saw
{rj.get('train_images')} train images). Validation: {ev['pairs']} pairs of
{ev['sequences']} HPatches-format sequences that `tools/data.py hpatches` wrote from the val split
(640x480, five synthetic homographies per sequence, `{os.environ['VAL']}`); `--pool` checks that
every sequence's SOURCE image is a val image.

## Training

`{run}/run.json`: config `{cfg['name']}`, batch {a['batch']}, peak learning rate {rj.get('peak_lr')},
warm-up {rj.get('warmup')} steps, weight decay {a['weight_decay']}, gradient clip {a['clip']},
{a['steps']} steps planned, seed {a['seed']}, torch {rj.get('torch')} on {rj.get('device')}
({a['threads']} thread). Log: `{run}/log.csv`, validation: `{run}/val.csv`, curves:
`{run}/curves.png`.

* Logged: step {last['step']} after {float(last['time_s']) / 3600:.2f} h of training wall time.
* Weights history ({len(chain)} run(s), each started from the previous one's checkpoint with
  `--init`; {steps_total} steps and {hours:.2f} h of training in all):

{lineage_table}

* Shipped checkpoint: `{ckpt}`, step {ck.get('step')} (best validation AUC@5 {100 * float(ck.get('best_auc5', 0)):.1f} %
  at 320x240 in train.py's own validation, which uses the torch model).
* Best validation row in val.csv: step {best['step']}, AUC@3/5/10 {100 * float(best['auc3']):.1f} /
  {100 * float(best['auc5']):.1f} / {100 * float(best['auc10']):.1f}, {float(best['matches']):.0f} matches.

Config: widths {cfg['widths']}, blocks {cfg['blocks']}, strides {cfg['strides']}, d_model {cfg['d_model']},
{cfg['nhead']} heads, layers {cfg['layer_types']}, RoPE {cfg['rope']}, aggregation {cfg['agg_size']},
match mode {cfg['match_mode']} (tau {cfg['tau']}), fine features c_f {cfg['c_f']}, head
{cfg['head_type']} ({cfg['head_hidden']} hidden, {cfg['n_bins']} bins).

Parameters and MACs (`cd tools && .venv/bin/python -m sure_ref.model --report`):

```
{os.environ['MACS'].strip()}
```

## Evaluation (val sequences, HPatches protocol)

`tools/compare_classic.py` (see its docstring for the protocol): resize so the shorter side is
S, top 1000 matches, `cv2.findHomography` RANSAC at max(1, 3 S / 480) px, mean corner error in
original pixels, AUC@3/5/10 px in percent.

""")
L.append(Path(out / "eval-classic.md").read_text())
L.append("""
`sure eval hpatches` (Rust: seeded MSAC-scored RANSAC with local optimisation and LM refinement) at S = 240,
the same matches (per-pair counts identical to the table's):

| model | AUC@3 | AUC@5 | AUC@10 | matches | failed | ms/pair | Spearman(error, u_a) | Spearman(error, u_e) | Spearman(error, 1 − conf.) | Spearman(u_a, u_e) | mean error, all → 50 % most certain by u_e (px) |
| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |
""")
fmt = lambda v: "n/a" if v is None else f"{v:.3f}"
def half(u):
    sp = u.get("sparsification_epistemic")
    if not sp:
        return "n/a"
    row = [r for r in sp["rows"] if abs(r["dropped"] - 0.5) < 1e-9][0]
    return f"{sp['mean_epe']:.2f} → {row['mean_epe']:.2f}"
for name, c in cross.items():
    s, u = c["rust_summary"], c["rust_uncertainty"]
    L.append(f"| {name} | {s['auc'][0]:.1f} | {s['auc'][1]:.1f} | {s['auc'][2]:.1f} | {s['mean_matches']:.0f} | "
             f"{s['n_failed']}/{s['n_pairs']} | {s['mean_match_ms']:.1f} | {fmt(u['spearman_epe_aleatoric'])} | "
             f"{fmt(u['spearman_epe_epistemic'])} | {fmt(u.get('spearman_epe_one_minus_confidence'))} | "
             f"{fmt(u.get('spearman_aleatoric_epistemic'))} | {half(u)} |\n")
L.append("""
Uncertainties pooled over all output matches (errors in original pixels). With the refinement
the uncertainty is the output point's (the refinement's covariance, the epistemic part over
the coarse confidence; `sure-core/src/refine/`, `point_uncertainty`) and the filter
runs after the refinement on it; network only, it is the head's u_a and its u_e over the
coarse confidence (what `point_uncertainty` gives a point the refinement leaves) plus the
variance of the match's disagreement with its neighbours' affine motion
(`sure_core::pipeline::consistency`). Per-pair
medians, sparsification tables and AUSE: `sure eval hpatches` (docs/MODEL.md, "Uncertainty
of the output point").
""")
L.append("""
## Quantization (`sure compare` against float, val sequences, 320x240)

| model | bytes | Jaccard | median px | p95 px | Spearman u_a | Spearman u_e | median \\|u_q / u_f − 1\\| (u_a / u_e) | AUC@3/5/10 float | AUC@3/5/10 quantized | AUC@5 drop (one seed's range) | target |
| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | ---: | --- |
""")
for name, c, d, v, tgt in (("int8", c8, d8, v8, g8), ("f16", c16, d16, v16, g16)):
    f = "/".join(f"{x:.2f}" for x in c["auc_float"])
    qq = "/".join(f"{x:.2f}" for x in c["auc_quant"])
    L.append(f"| {name} | {size('sure-tiny-' + name + '.sure')} | {c['jaccard']:.3f} | {c['median_px']:.3f} | "
             f"{c['p95_px']:.3f} | {c['spearman_ua']:.3f} | {c['spearman_ue']:.3f} | "
             f"{fmt(c.get('median_ratio_dev_ua'))} / {fmt(c.get('median_ratio_dev_ue'))} | {f} | {qq} | "
             f"{drop_text(c)} | {tgt}: **{v}** |\n")
L.append(f"""
The AUCs are the mean over {c8.get('auc_seeds', 5)} RANSAC seeds (`sure compare --seeds`), on the
network's matches (`sure compare` does not refine); the drop is reported, not gated.
AUC@5 drop = float minus quantized (negative: the quantized model scored higher). With
{c8['n_pairs']} pairs one pair crossing a threshold moves an AUC by up to {100 / c8['n_pairs']:.2f} points, and
RANSAC on a few hundred matches flips pairs for sub-pixel changes: the f16 model, whose
matches differ from float by {c16['median_px']:.4f} px (median), still moves AUC@5 by {abs(d16):.2f} points.
The coordinate and Jaccard columns are the sharper measure of quantization error.

int8 calibration: {q8['config']['pairs']} pairs from `{os.environ['POOL']}/train` at
{q8['config']['input'][0]}x{q8['config']['input'][1]}, criterion chosen on {q8['config']['eval_pairs']} other train pairs
(`quantize-int8.md`). Per-pair numbers: `compare-int8.md`, `compare-f16.md`.
""")
rows = {(r["method"], r["short_side"]): r for r in ev["summary"]}
sift = rows.get(("sift", 240))
ours = rows.get(("sure-tiny int8", 240))
py_rust = [(n, c["python"]["auc5"], c["rust"]["auc5"]) for n, c in cross.items()]
gain = sum(r - p for _, p, r in py_rust) / max(1, len(py_rust))
trained_at = ", ".join(f"{w}x{h}" for w, h in sizes)
precision = ""
if sift and ours and "within1px" in sift and "within1px" in ours:
    precision = (f" At S = 240 SIFT gives {sift['matches']:.0f} matches per pair, {sift['within1px']:.0f} of them "
                 f"within 1 px of the truth ({100 * sift['within1px'] / max(1, sift['matches']):.0f} %); "
                 f"sure-tiny int8 gives {ours['matches']:.0f}, {ours['within1px']:.0f} within 1 px "
                 f"({100 * ours['within1px'] / max(1, ours['matches']):.0f} %) and {ours['within3px']:.0f} within 3 px.")
    net = rows.get(("sure-tiny int8, network only", 240))
    if net and "within1px" in net:
        precision += (f" Those sure numbers include the sub-pixel refinement that `sure match` runs after "
                      f"the network (`--refine affine`: affine Lucas-Kanade with gain and bias, not in the "
                      f"paper); the network alone (`--refine none`) has {net['within1px']:.0f} of "
                      f"{net['matches']:.0f} matches within 1 px and AUC@5 {net['auc5']:.1f}. Its fine stage "
                      "regresses the offset inside an 8 px cell from one 1/8-resolution fused feature per "
                      "image: it finds the right cells (few failed pairs), the refinement the right pixels.")
r480 = rows.get(("sure-tiny int8", 480))
L.append(f"""
## Limits, read before trusting the numbers

* **In-distribution validation.** The val images come from the same Debian packages as the
  training images (a hash split of one pool: game textures, wallpapers, sky maps), not from
  another source. The numbers say how well the model learned this pool, not how it does on
  real drone or rover frames.
* **Synthetic homographies.** The val sequences are single images warped by random
  homographies with photometric changes: no parallax, no real illumination change, no sensor
  noise model. This is HPatches' protocol on generated data, not HPatches.
* **CPU-starved training.** {steps_total} steps ({hours:.2f} h) on one CPU thread of a shared
  2-core machine, at {trained_at}; the paper trains 30 epochs at 832x832 on 4 GPUs. The model is
  far from converged by the paper's standards.
* **Match precision.**{precision or " (run compare_classic.py with the within-1-px columns to see it)"}
* **Which AUC.** The table uses OpenCV's plain RANSAC for every method, as the issue's
  protocol asks. `sure eval hpatches` (seeded MSAC-scored RANSAC with local optimisation and
  Levenberg-Marquardt refinement) scores the very same sure matches {abs(gain):.1f} AUC@5 points
  {"higher" if gain >= 0 else "lower"} on average, most of it on the network's own matches, whose inlier ratio is
  far below SIFT's (the refined matches' is about SIFT's): a better estimator recovers more
  from them. The classic methods were not run through that estimator. `tools/train.py`'s own
  validation (val.csv: the torch network without the refinement) reads higher than the
  network-only rows, because it measures the corner error in 320x240 model-input pixels with
  a 3 px RANSAC threshold, not in the 640x480 originals with max(1, 3 S / 480) px.
* **Resolution.** Trained at {trained_at}.{f" At S = 480 the int8 model gives {r480['matches']:.0f} matches per pair and fails on {r480['failed']}/{r480['pairs']} pairs." if r480 else ""}
* **Timings** are single-threaded on that shared, loaded machine (the `machine` record in
  `eval-classic*.json` has the load average); compare them within one table only.
""")
Path(out / "MODEL_CARD.md").write_text("".join(L))
print(f"wrote {out / 'MODEL_CARD.md'}")
EOF
if [ "$OUT" = models ] && [ "${README_BLOCK:-1}" = 1 ]; then
say "README accuracy block (between <!-- accuracy:begin --> and <!-- accuracy:end -->)"
"$PY" - <<'EOF'
import json, os, re
from pathlib import Path

run, out = Path(os.environ["RUN"]), Path(os.environ["OUT"])
tau = "".join(f" {k}={os.environ[k]}" for k in ("TAU_C", "TAU_C_CELLS", "CRITERION")
              if os.environ.get(k) and not (k == "CRITERION" and os.environ[k] == "auto"))
ev = json.loads((out / "eval-classic.json").read_text())
c8 = json.loads((out / "compare-int8.json").read_text())
c16 = json.loads((out / "compare-f16.json").read_text())
rows = {(r["method"], r["short_side"]): r for r in ev["summary"]}
cross = {c["name"]: c for c in ev.get("crosscheck_eval", [])}
table = "\n".join(l for l in (out / "eval-classic.md").read_text().splitlines() if l.startswith("|"))
sift, ours = rows[("sift", 240)], rows[("sure-tiny int8", 240)]
met = ours["auc5"] > sift["auc5"]
size = lambda p: (out / p).stat().st_size
lines = [
    "## Accuracy of the shipped model", "",
    f"`sure-tiny` (weights from `{run}`, shipped in `models/`, details and training history in",
    "`models/MODEL_CARD.md`) against OpenCV's classic matchers, through one HPatches-protocol",
    f"evaluation on the {ev['pairs']} validation pairs ({ev['sequences']} sequences that `tools/data.py hpatches` generates",
    "from the pool's val split): resize so the shorter side is S, keep the top 1000 matches,",
    "`cv2.findHomography` RANSAC at max(1, 3 S / 480) px, mean corner error in original pixels, AUC",
    "in percent. SIFT and AKAZE use Lowe's ratio test at 0.8, ORB (5000 features) cross-checked",
    "nearest neighbours. `sure-tiny` rows run `sure match` as shipped: the network, then the",
    "sub-pixel refinement of the matches (`--refine affine`: affine Lucas-Kanade with gain and bias,",
    "15x15 window, not part of the paper);",
    "\"network only\" is `--refine none`, the paper's output.",
    "≤1 px and ≤3 px: how many of the matches lie that close to the ground truth",
    "(original pixels). Time per pair: feature extraction and matching of both images on one core",
    "(no file reading, resizing or RANSAC).", "", table, "",
]
if met:
    lines.append(f"**Target met.** sure-tiny int8 at S = 240 reaches AUC@5 {ours['auc5']:.1f} against SIFT's {sift['auc5']:.1f}, "
                 f"with {ours['within1px']:.0f} of its {ours['matches']:.0f} matches per pair within 1 px of the truth "
                 f"(SIFT: {sift['within1px']:.0f} of {sift['matches']:.0f}) and {ours['failed']}/{ours['pairs']} failed pairs "
                 f"(SIFT: {sift['failed']}/{sift['pairs']}).")
    net = rows.get(("sure-tiny int8, network only", 240))
    if net:
        lines += ["", f"The sub-pixel refinement after the network is what meets it: the network alone "
                  f"(`--refine none`, the paper's output) reaches AUC@5 {net['auc5']:.1f} with "
                  f"{net['within1px']:.0f} of {net['matches']:.0f} matches within 1 px. The refinement runs by "
                  "default in `sure match` and `sure eval`, and the firmware's keyframe mode runs it on "
                  "target with the same bits (docs/FIRMWARE.md)."]
else:
    lines += [
        f"**Target not met.** sure-tiny int8 at S = 240 reaches AUC@5 {ours['auc5']:.1f} against SIFT's "
        f"{sift['auc5']:.1f}. It finds the right cells ({ours['failed']}/{ours['pairs']} failed pairs against SIFT's "
        f"{sift['failed']}/{sift['pairs']}) but not the right pixels: {ours['within1px']:.0f} of its "
        f"{ours['matches']:.0f} matches per pair lie within 1 px of the truth, against {sift['within1px']:.0f} of "
        f"SIFT's {sift['matches']:.0f}. The fine stage regresses the offset inside an 8 px cell from one "
        "1/8-resolution fused feature per image, and at this size and training budget that does not "
        "reach SIFT's sub-pixel keypoints.",
    ]
    net = rows.get(("sure-tiny int8, network only", 240))
    if net:
        lines += ["", f"The sub-pixel refinement is what brings it this far: the network alone reaches AUC@5 "
                  f"{net['auc5']:.1f} with {net['within1px']:.0f} of {net['matches']:.0f} matches within 1 px."]
if "sure-tiny int8" in cross:
    r = cross["sure-tiny int8"]["rust"]
    lines += ["", f"`sure eval hpatches`, whose RANSAC scores by truncated squared error (MSAC) and adds local optimisation and Levenberg-Marquardt "
              f"refinement, scores the same int8 matches {r['auc3']:.1f} / {r['auc5']:.1f} / {r['auc10']:.1f} "
              "(AUC@3/5/10); the classic methods were not run through it."]
lines += ["", "Quantized against float with `sure compare` (val pairs, 320x240, the network's matches without",
          "the refinement; AUC from sure's RANSAC, mean over " + str(c8.get("auc_seeds", 5)) + " seeds):", "",
          "| model | bytes | coarse Jaccard | median px | p95 px | AUC@5 float | AUC@5 quantized | target |",
          "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
          f"| f32 | {size('sure-tiny-f32.sure')} | 1 | 0 | 0 | {c8['auc_float'][1]:.2f} | {c8['auc_float'][1]:.2f} | reference |"]
texts = {"max_median_px": "median <= {} px", "max_p95_px": "p95 <= {} px", "min_jaccard": "Jaccard >= {}",
         "max_u_ratio_dev": "u ratio <= {}", "max_auc5_drop": "AUC@5 drop <= {}"}
for name, c in (("f16", c16), ("int8", c8)):
    tgt = ", ".join(texts.get(k, k + " {}").format(v) for k, v in c["tolerances"].items() if v is not None)
    lines.append(f"| {name} | {size('sure-tiny-' + name + '.sure')} | {c['jaccard']:.3f} | {c['median_px']:.3f} | "
                 f"{c['p95_px']:.3f} | {c['auc_float'][1]:.2f} | {c['auc_quant'][1]:.2f} | {tgt}: "
                 f"{'NOT met' if c['violations'] else 'met'} |")
lines += ["", f"(The gate is on the coordinates; the AUC@5 drop is a report: with {c8['n_pairs']} pairs one pair moves an AUC by up to",
          f"{100 / c8['n_pairs']:.2f} points, and one RANSAC seed's int8 drop ranges "
          f"{(c8.get('auc5_drop_range') or [float('nan')] * 2)[0]:+.2f} to {(c8.get('auc5_drop_range') or [float('nan')] * 2)[1]:+.2f}.)", "",
          "Reproduce (20 to 30 minutes on two cores; it rewrites this section):", "", "```sh",
          f"RUN={run}{tau} scripts/ship-model.sh               # export, import, quantize, compare, evaluate, card, README",
          f"RUN={run}{tau} CLASSIC=1 scripts/ship-model.sh     # also re-run the SIFT/ORB/AKAZE baselines",
          "PYTHONPATH=data/cache/opencv-contrib tools/.venv/bin/python tools/compare_classic.py data/hpatches-val \\",
          "    --sure \"sure-tiny int8=models/sure-tiny-int8.sure\" --sides 240 --crosscheck-eval 240", "```", "",
          "AKAZE is in opencv-contrib's `xfeatures2d` since OpenCV 5; `scripts/ship-model.sh` installs",
          "`opencv-contrib-python-headless` (same version as the venv's OpenCV) into",
          "`data/cache/opencv-contrib`, beside the venv. Read the numbers with their limits: the val",
          "images come from the same Debian packages as the training images, the homographies are",
          "synthetic, and the timings come from a shared, loaded 2-core machine",
          "(`models/eval-classic*.json` record the load; the sure rows ran on one private copy of the",
          "binary)."]
readme = Path("README.md")
text = readme.read_text()
block = "<!-- accuracy:begin -->\n" + "\n".join(lines) + "\n<!-- accuracy:end -->"
new, n = re.subn(r"<!-- accuracy:begin -->.*?<!-- accuracy:end -->", lambda m: block, text, flags=re.S)
if n != 1:
    raise SystemExit("README.md: no accuracy block markers")
readme.write_text(new)
print("rewrote the accuracy block of README.md")
EOF
fi
say "done: $(ls -l "$OUT" | wc -l) files in $OUT"
ls -l "$OUT"
