#!/usr/bin/env bash
# The project's test command (README "Run the tests"; .ci/run calls it on a fresh machine).
#
#   scripts/test.sh              # everything, in this order, stopping at the first failure
#   scripts/test.sh qemu size    # only the named steps (names below)
#   scripts/test.sh --keep-going # run every step, report all failures at the end (CI)
#
# Steps:
#   fmt        cargo fmt --check (root workspace, firmware-example and firmware-example/stm32h7)
#   clippy     cargo clippy --workspace --all-targets -- -D warnings, and clippy on the firmware
#   host tests cargo test --workspace --no-fail-fast
#   python     tools/.venv/bin/python -m pytest tools/tests -q   (when tools/tests exists)
#   cross      scripts/cross-build.sh: sure-core alone, firmware-example (QEMU images) and the
#              STM32H743 board image (firmware-example/stm32h7) for thumbv7em-none-eabihf
#   qemu       the firmware under qemu-system-arm -machine mps2-an500 (tests/tests/firmware_*.rs)
#   size       scripts/size-report.sh against budgets/firmware.toml
#   size-h7    scripts/size-report-h7.sh: the board image's sections in the STM32H743's banks
#   size-qqvga the matcher built for the 160x120 fallback (SURE_FRAME=160x120, its own target
#              folder) against its own budget ([matcher_160x120])
#   fuzz       scripts/fuzz.sh: every cargo-fuzz target of fuzz/ for SURE_FUZZ_SECONDS (20) s
#
# Nothing is skipped: a missing tool is a failure with the command that installs it (.ci/run
# installs everything). The QEMU tests are #[ignore]d in a plain `cargo test`, so that they show
# as ignored where QEMU is absent; this script runs them with --ignored.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

missing=()
need() { # need COMMAND HOW-TO-INSTALL
  command -v "$1" >/dev/null || missing+=("  $1: $2")
}
need cargo "https://rustup.rs (rustup stable with rustfmt and clippy)"
need qemu-system-arm "apt-get install -y --no-install-recommends qemu-system-arm"
need arm-none-eabi-readelf "apt-get install -y --no-install-recommends binutils-arm-none-eabi"
need defmt-print "cargo install defmt-print --version 1.2.0 --locked"
need cargo-fuzz "cargo install cargo-fuzz --locked (and rustup toolchain install nightly)"
if [[ -d tools/tests ]]; then
  [[ -x tools/.venv/bin/python ]] ||
    missing+=("  tools/.venv: python3 -m venv tools/.venv && tools/.venv/bin/pip install -r tools/requirements.txt")
fi
if ((${#missing[@]})); then
  echo "scripts/test.sh: missing tools (or run .ci/run, which installs all of them):" >&2
  printf '%s\n' "${missing[@]}" >&2
  exit 1
fi

keep_going=0
only=()
for a in "$@"; do
  case "$a" in
    --keep-going) keep_going=1 ;;
    -*) echo "usage: $0 [--keep-going] [STEP...]" >&2; exit 2 ;;
    *) only+=("$a") ;;
  esac
done
summary=()
failed=()
step() { # step NAME COMMAND...
  local name="$1" t0=$SECONDS
  shift
  if ((${#only[@]})) && [[ " ${only[*]} " != *" $name "* ]]; then
    return 0
  fi
  echo
  echo "==> [$name] $*"
  if "$@"; then
    summary+=("$(printf '%-11s ok    %4d s' "$name" $((SECONDS - t0)))")
  else
    summary+=("$(printf '%-11s FAIL  %4d s' "$name" $((SECONDS - t0)))")
    failed+=("$name")
    if ((!keep_going)); then
      echo
      printf '%s\n' "${summary[@]}"
      echo "scripts/test.sh: FAILED at [$name]: $*" >&2
      exit 1
    fi
  fi
}

step fmt cargo fmt --all --check
step fmt-fw bash -c 'cd firmware-example && cargo fmt --check && cd stm32h7 && cargo fmt --check'
step clippy cargo clippy --workspace --all-targets -- -D warnings
step host-tests cargo test --workspace --no-fail-fast
if [[ -d tools/tests ]]; then
  step python tools/.venv/bin/python -m pytest tools/tests -q
elif ((${#only[@]} == 0)) || [[ " ${only[*]} " == *" python "* ]]; then
  echo "==> [python] no tools/tests yet: nothing to run"
fi
step cross scripts/cross-build.sh
step clippy-fw scripts/cross-build.sh --clippy
# Every tests/tests/firmware_*.rs is a QEMU test, #[ignore]d in a plain `cargo test`; run them
# all here (the other #[ignore]d tests in tests/ are slow measurements, not part of CI).
fw_tests=()
for f in tests/tests/firmware_*.rs; do
  [[ -f $f ]] && fw_tests+=(--test "$(basename "$f" .rs)")
done
step qemu cargo test -p sure-tests "${fw_tests[@]}" -- --ignored --nocapture --test-threads 1
step size scripts/size-report.sh
step size-h7 scripts/size-report-h7.sh
qqvga="$root/firmware-example/target/qqvga"
step size-qqvga bash -c "SURE_FRAME=160x120 CARGO_TARGET_DIR='$qqvga' scripts/cross-build.sh --firmware-only &&
  scripts/size-report.sh '$qqvga/thumbv7em-none-eabihf/release/matcher:matcher_160x120'"
step fuzz scripts/fuzz.sh "${SURE_FUZZ_SECONDS:-20}"

echo
printf '%s\n' "${summary[@]}"
if ((${#failed[@]})); then
  echo "scripts/test.sh: FAILED steps: ${failed[*]} ($SECONDS s)" >&2
  exit 1
fi
if ((${#only[@]})); then
  echo "scripts/test.sh: steps ${only[*]} passed in $SECONDS s (not the full suite)"
else
  echo "scripts/test.sh: all passed in $SECONDS s"
fi
