#!/usr/bin/env bash
# Where a firmware image spends its instructions, per function, under QEMU.
#
#   scripts/profile-firmware.sh [ELF [STREAM [FRAMES]]]
#
# Defaults: the QEMU matcher image of firmware-example's release build (build it first with
# scripts/cross-build.sh --firmware-only), the first FRAMES (default 2) frames of
# tests/data/firmware/frames_320x240.raw, so one keyframe and one matched pair. Pass the
# 160x120 image (firmware-example/target/qqvga/...) with tests/data/firmware/frames_160x120.raw
# for the small one.
#
# How: QEMU logs every translated block's instructions (`-d in_asm`) and every executed block
# (`-d exec,nochain`, chaining off so that each execution is logged) with its function's
# symbol; awk multiplies each block's executions by its instruction count and sums per symbol,
# on the fly (the log is gigabytes and never written). The total equals the -icount
# instructions of the run, set-up included (the stage figures in the log are exact per stage;
# this splits them into functions). QVGA: about 3 minutes on the 2-core build machine.
# Output: the top PROFILE_TOP (default 40) functions, instructions and share, and the total;
# PROFILE_BLOCKS=FILE also writes every block (PC, executions, instructions, symbol).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
elf="${1:-$root/firmware-example/target/thumbv7em-none-eabihf/release/matcher}"
stream="${2:-$root/tests/data/firmware/frames_320x240.raw}"
frames="${3:-2}"
for tool in qemu-system-arm arm-none-eabi-readelf mawk; do
  if ! command -v "$tool" >/dev/null; then
    echo "profile-firmware: '$tool' not found; install: apt-get install --no-install-recommends qemu-system-arm binutils-arm-none-eabi mawk" >&2
    exit 127
  fi
done
[[ -f $elf ]] || { echo "profile-firmware: no ELF at $elf (scripts/cross-build.sh --firmware-only)" >&2; exit 2; }
[[ -f $stream ]] || { echo "profile-firmware: no stream at $stream" >&2; exit 2; }
elf=$(realpath "$elf")
stream=$(realpath "$stream")

# The frame size from the image's name is not known here: take FRAMES frames of the stream's
# own size, which the firmware checks (frames_WxH.raw).
size=$(basename "$stream" | sed -n 's/.*_\([0-9]*\)x\([0-9]*\)\.raw$/\1 \2/p')
[[ -n $size ]] || { echo "profile-firmware: the stream's name must end in _WxH.raw" >&2; exit 2; }
read -r w h <<<"$size"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cut_stream="$tmp/frames_${w}x${h}.raw"
head -c $((w * h * frames)) "$stream" >"$cut_stream"
mkdir -p "$tmp/out"

blocks="${PROFILE_BLOCKS:-/dev/null}"
cd "$root/firmware-example"
QEMU_EXTRA="-d in_asm,exec,nochain -D /dev/stderr" ./qemu-run.sh "$elf" "$cut_stream" "$tmp/out" 0 2>&1 >/dev/null |
  mawk -v blocks="$blocks" '
    /^IN:/ { intb = 1; pc = ""; n = 0; next }
    intb && /^0x[0-9a-f]+:/ { if (pc == "") pc = substr($1, 3, 8); n++; next }
    intb && /^$/ { if (pc != "") ninsn[pc] = n; intb = 0; next }
    /^Trace/ { split($4, a, "/"); p = a[2]; c[p]++; sym[p] = $5; next }
    END {
      for (p in c) {
        t = c[p] * ninsn[p]; tot[sym[p]] += t; all += t
        print p, c[p], ninsn[p], sym[p] > blocks
      }
      for (s in tot) printf "%13d %6.2f%%  %s\n", tot[s], 100 * tot[s] / all, s
      printf "%13d total\n", all
    }' | sort -rn | head -n "${PROFILE_TOP:-40}"
