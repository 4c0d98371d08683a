#!/usr/bin/env bash
# Size report of the firmware images against the committed budget.
#
#   scripts/size-report.sh [ELF[:BUDGET_NAME]...]
#
# With no ELF, reports every image of firmware-example's release build (build it first with
# scripts/cross-build.sh). Prints flash (vector table + text + rodata + data initialisers) and
# static RAM (data + bss + uninit) per image and exits 1 when either exceeds the image's budget
# in budgets/firmware.toml (another file: SIZE_BUDGET=path/to/budget.toml): the [NAME] section
# of the image (its file name, or BUDGET_NAME), else the top-level keys. Below each image it
# lists the largest static-RAM symbols (SIZE_TOP_SYMBOLS=N of them, default 5).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
budget_file="${SIZE_BUDGET:-$root/budgets/firmware.toml}"
readelf=arm-none-eabi-readelf
if ! command -v "$readelf" >/dev/null; then
  echo "size-report: $readelf not found; install: apt-get install --no-install-recommends binutils-arm-none-eabi" >&2
  exit 2
fi

budget() { # budget KEY IMAGE -> the number after `KEY =` in [IMAGE], else at the top level
  local v
  v=$(awk -v key="$1" -v sect="$2" '
    { sub(/#.*/, "") }
    /^[ \t]*\[/ { s = $0; gsub(/[][ \t]/, "", s); cur = s; next }
    $1 == key && $2 == "=" { if (cur == sect) { own = $3 } else if (cur == "") { top = $3 } }
    END { print (own != "" ? own : top) }' "$budget_file")
  if [[ ! $v =~ ^[0-9]+$ ]]; then
    echo "size-report: no integer '$1 = BYTES' for $2 in $budget_file" >&2
    exit 2
  fi
  echo "$v"
}
[[ -f $budget_file ]] || { echo "size-report: budget file $budget_file not found" >&2; exit 2; }

elves=("$@")
if [[ ${#elves[@]} -eq 0 ]]; then
  dir="$root/firmware-example/target/thumbv7em-none-eabihf/release"
  for name in $(awk '/^\[\[bin\]\]/ { inbin = 1 } inbin && $1 == "name" { gsub(/"/, "", $3); print $3; inbin = 0 }' \
    "$root/firmware-example/Cargo.toml"); do
    elves+=("$dir/$name")
  done
fi

echo "budgets: ${budget_file#"$root"/}"
rc=0
for arg in "${elves[@]}"; do
  elf="${arg%%:*}"
  name="$(basename "$elf")"
  [[ $arg == *:* ]] && name="${arg#*:}"
  flash_budget=$(budget flash "$name")
  ram_budget=$(budget ram "$name")
  if [[ ! -f $elf ]]; then
    echo "size-report: $elf not found; build it with scripts/cross-build.sh" >&2
    exit 2
  fi
  # Classify the allocated sections of the ELF (section headers: Name Type Addr Off Size ES Flg).
  # RAM is at 0x2000_0000 (memory-an500.x); .uninit is NOLOAD and may lack the A flag.
  sections=$("$readelf" -S -W "$elf")
  read -r flash ram detail < <(sed -n 's/^ *\[ *[0-9]*\] //p' <<<"$sections" | awk '
    function hex(s,   i, n) { n = 0; s = tolower(s); for (i = 1; i <= length(s); i++) n = n * 16 + index("0123456789abcdef", substr(s, i, 1)) - 1; return n }
    { name = $1; type = $2; addr = hex($3); size = hex($5); flags = $7 }
    size == 0 || (flags !~ /A/ && name != ".uninit") { next }
    addr >= 536870912 { # 0x2000_0000
      ram += size
      if (type != "NOBITS" && name != ".uninit") { flash += size; d = d " " name "(flash+RAM)=" size }
      else { d = d " " name "(RAM)=" size }
      next
    }
    { flash += size; d = d " " name "=" size }
    END { print flash + 0, ram + 0, d }')
  printf '%s: flash %d B (%.1f%% of %d), RAM %d B (%.1f%% of %d) [%s ]\n' "$name" \
    "$flash" "$(awk -v a="$flash" -v b="$flash_budget" 'BEGIN { print 100 * a / b }')" "$flash_budget" \
    "$ram" "$(awk -v a="$ram" -v b="$ram_budget" 'BEGIN { print 100 * a / b }')" "$ram_budget" "$detail"
  # Where the static RAM goes: the largest RAM symbols (frame buffers, arena, ...).
  syms=$(arm-none-eabi-nm -S --size-sort -C "$elf" 2>/dev/null || true)
  awk '$3 ~ /^[bBdD]$/ { size = 0; h = tolower($2)
         for (i = 1; i <= length(h); i++) size = size * 16 + index("0123456789abcdef", substr(h, i, 1)) - 1
         $1 = $2 = $3 = ""; sub(/^ +/, ""); printf "    RAM %8d B  %s\n", size, $0 }' <<<"$syms" |
    sort -k2,2nr | head -n "${SIZE_TOP_SYMBOLS:-5}"
  if ((flash > flash_budget)); then
    echo "FAIL $name: flash $flash B > budget $flash_budget B"
    rc=1
  fi
  if ((ram > ram_budget)); then
    echo "FAIL $name: RAM $ram B > budget $ram_budget B"
    rc=1
  fi
done
if ((rc == 0)); then echo "size check: OK"; else echo "size check: FAILED"; fi
exit $rc
