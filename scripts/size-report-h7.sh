#!/usr/bin/env bash
# Memory map of the STM32H743 image against the chip's banks.
#
#   scripts/size-report-h7.sh [ELF]
#
# ELF defaults to firmware-example/stm32h7's release build (scripts/cross-build.sh --stm32h7).
# Every allocated section is placed in the bank that holds its address (flash, DTCM, AXI SRAM,
# SRAM1, SRAM2; memory.x), and each bank's use is checked against its size and against the
# budget in budgets/firmware.toml, section [stm32h743] (keys flash, dtcm, axisram, sram1,
# sram2: bytes). DTCM holds .data, .bss and the stack: the report adds the stack reserve
# (key dtcm_stack, the QEMU image's measured peak with a margin) to the statics there.
# Exits 1 when a section lies outside every bank or a bank is over its budget.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
elf="${1:-$root/firmware-example/stm32h7/target/thumbv7em-none-eabihf/release/sure-stm32h7}"
budget_file="${SIZE_BUDGET:-$root/budgets/firmware.toml}"
readelf=arm-none-eabi-readelf
command -v "$readelf" >/dev/null || {
  echo "size-report-h7: $readelf not found; install: apt-get install --no-install-recommends binutils-arm-none-eabi" >&2
  exit 2
}
[[ -f $elf ]] || { echo "size-report-h7: $elf not found; build it with scripts/cross-build.sh --stm32h7" >&2; exit 2; }

budget() { # budget KEY -> the integer after `KEY =` in [stm32h743]
  local v
  v=$(awk -v key="$1" '
    { sub(/#.*/, "") }
    /^[ \t]*\[/ { s = $0; gsub(/[][ \t]/, "", s); cur = s; next }
    cur == "stm32h743" && $1 == key && $2 == "=" { print $3 }' "$budget_file")
  [[ $v =~ ^[0-9]+$ ]] || { echo "size-report-h7: no integer '$1 = BYTES' in [stm32h743] of $budget_file" >&2; exit 2; }
  echo "$v"
}

# bank name, origin, size (RM0433 memory map; the same as memory.x)
banks="flash 0x08000000 2097152
dtcm 0x20000000 131072
axisram 0x24000000 524288
sram1 0x30000000 131072
sram2 0x30020000 131072"
budgets="flash=$(budget flash) dtcm=$(budget dtcm) axisram=$(budget axisram) sram1=$(budget sram1) sram2=$(budget sram2) dtcm_stack=$(budget dtcm_stack)"

echo "budgets: ${budget_file#"$root"/} [stm32h743]"
sed -n 's/^ *\[ *[0-9]*\] //p' < <("$readelf" -S -W "$elf") | awk -v banks="$banks" -v budgets="$budgets" '
  function hex(s,   i, n) { s = tolower(s); sub(/^0x/, "", s); n = 0
    for (i = 1; i <= length(s); i++) n = n * 16 + index("0123456789abcdef", substr(s, i, 1)) - 1; return n }
  BEGIN {
    nb = split(banks, lines, "\n")
    for (i = 1; i <= nb; i++) { split(lines[i], f, " "); name[i] = f[1]; org[i] = hex(f[2]); len[i] = f[3] + 0 }
    n = split(budgets, kv, " "); for (i = 1; i <= n; i++) { split(kv[i], p, "="); bud[p[1]] = p[2] + 0 }
  }
  { sec = $1; type = $2; addr = hex($3); size = hex($5); flags = $7 }
  size == 0 || (flags !~ /A/ && sec != ".uninit") { next }
  {
    placed = 0
    for (i = 1; i <= nb; i++) if (addr >= org[i] && addr + size <= org[i] + len[i]) {
      use[i] += size; detail[i] = detail[i] " " sec "=" size; placed = 1
      # initialised RAM data is also stored in flash (its load image)
      if (name[i] != "flash" && type != "NOBITS") { use[1] += size; detail[1] = detail[1] " " sec "(load)=" size }
    }
    if (!placed) { printf "FAIL section %s at 0x%x (%d B) lies in no bank\n", sec, addr, size; bad = 1 }
  }
  END {
    for (i = 1; i <= nb; i++) {
      u = use[i] + 0; extra = ""
      if (name[i] == "dtcm") { extra = sprintf(" + stack reserve %d", bud["dtcm_stack"]); u += bud["dtcm_stack"] }
      b = bud[name[i]]
      printf "%-8s %9d B of %8d B bank (%5.1f%%), budget %8d B, margin %8d B%s [%s ]\n", name[i], u, len[i], 100 * u / len[i], b, b - u, extra, detail[i]
      if (u > b) { printf "FAIL %s: %d B > budget %d B\n", name[i], u, b; bad = 1 }
      if (b > len[i]) { printf "FAIL %s: budget %d B > bank %d B\n", name[i], b, len[i]; bad = 1 }
    }
    if (bad) { print "size check (stm32h743): FAILED"; exit 1 }
    print "size check (stm32h743): OK"
  }'
