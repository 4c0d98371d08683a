#!/usr/bin/env bash
# Cargo runner for thumbv7em-none-eabihf: runs an ELF on QEMU's mps2-an500 (Cortex-M7).
#
#   qemu-run.sh ELF [ARGS...]
#
# * ARGS become the semihosting command line (`cargo run --bin boot -- panic`).
# * `-icount shift=0` is always on: one guest instruction = 1 ns of virtual time, so SysTick
#   (25 MHz core clock) ticks once per 40 instructions and firmware_example::icount is exact
#   and repeatable. The firmware's ICOUNT_SHIFT must match QEMU_ICOUNT_SHIFT (default 0).
# * When the ELF contains a defmt logger (symbol _defmt_version_), QEMU's semihosting stdout is
#   piped into `defmt-print -e ELF` (override with DEFMT_PRINT=/path/to/defmt-print).
#   DEFMT_RAW=FILE additionally keeps the raw defmt byte stream in FILE.
# * The exit status is the firmware's semihosting exit status (0 = EXIT_SUCCESS); with defmt,
#   a decoder failure also fails the run.
# * QEMU_EXTRA adds QEMU options, e.g. QEMU_EXTRA="-d in_asm".
set -euo pipefail
if [[ $# -lt 1 ]]; then
  echo "usage: $0 ELF [ARGS...]" >&2
  exit 2
fi
elf="$1"
shift
for tool in qemu-system-arm arm-none-eabi-readelf; do
  if ! command -v "$tool" >/dev/null; then
    echo "$0: '$tool' not found; install: apt-get install --no-install-recommends qemu-system-arm binutils-arm-none-eabi" >&2
    exit 127
  fi
done

semi="enable=on,target=native,arg=$(basename "$elf")"
for a in "$@"; do semi+=",arg=${a//,/,,}"; done
shift_s="${QEMU_ICOUNT_SHIFT:-0}"
# QEMU_EXTRA is split into words on purpose.
# shellcheck disable=SC2206
qemu=(qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic -monitor none -serial none
  -icount "shift=$shift_s,align=off,sleep=off" -semihosting-config "$semi" ${QEMU_EXTRA:-} -kernel "$elf")

# Capture first: `readelf | grep -q` dies of SIGPIPE under pipefail.
syms=$(arm-none-eabi-readelf -s "$elf")
if [[ $syms != *"_defmt_version_"* ]]; then
  exec "${qemu[@]}"
fi

decoder="${DEFMT_PRINT:-defmt-print}"
if ! command -v "$decoder" >/dev/null; then
  echo "$0: '$decoder' not found; install: cargo install defmt-print --version 1.2.0 --locked" >&2
  exit 127
fi
if [[ -n ${DEFMT_RAW:-} ]]; then
  "${qemu[@]}" | tee "$DEFMT_RAW" | "$decoder" -e "$elf" ${DEFMT_PRINT_ARGS:-}
else
  "${qemu[@]}" | "$decoder" -e "$elf" ${DEFMT_PRINT_ARGS:-}
fi
