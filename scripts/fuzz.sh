#!/usr/bin/env bash
# Runs every fuzz target of fuzz/ (cargo-fuzz, libFuzzer, nightly) for SECONDS each, with
# overflow checks and debug assertions on (fuzz/Cargo.toml), and fails on the first crash.
#
#   scripts/fuzz.sh 60                  # each target 60 s
#   scripts/fuzz.sh 600 blob_parse      # one target
#
# Seed corpus: the shipped blobs (models/*.sure) and the regression blobs
# (tests/data/regression/*.sure) for blob_parse; the regression images and homographies for
# readers. The corpus grows in fuzz/corpus/TARGET (not committed). A crash leaves its input in
# fuzz/artifacts/TARGET/: add it to tests (tests/tests/malformed_blob.rs and friends) as a
# regression case, then fix the code. Installs cargo-fuzz when missing (needs the nightly
# toolchain, which rustup provides).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
secs=${1:?usage: scripts/fuzz.sh SECONDS [TARGET...]}
shift
targets=("$@")
((${#targets[@]})) || targets=(blob_parse matcher refine readers)
export PATH="$HOME/.cargo/bin:$PATH"
if ! rustup run nightly rustc --version >/dev/null 2>&1; then
  echo "fuzz.sh: the nightly toolchain is missing: rustup toolchain install nightly" >&2
  exit 1
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz.sh: cargo install cargo-fuzz --locked"
  cargo install cargo-fuzz --locked
fi
seed() {
  local t=$1 dir=fuzz/corpus/$1
  mkdir -p "$dir"
  case $t in
    blob_parse | matcher) cp -n models/*.sure tests/data/regression/*.sure "$dir"/ 2>/dev/null || true ;;
    readers)
      cp -n tests/data/regression/*.png tests/data/regression/*_H.txt "$dir"/ 2>/dev/null || true
      # sure eval pose's pairs file and a match file.
      cp -n tests/data/pose-mini/pairs_calibrated.txt "$dir"/seed_pairs 2>/dev/null || true
      cp -n "tests/data/pose-mini/sift-matches/000_0.png--000_1.png.txt" "$dir"/seed_matches 2>/dev/null || true
      ;;
    refine) [ -n "$(ls -A "$dir")" ] || printf 'sure refine seed %s' "$(seq 1 64)" > "$dir/seed" ;;
  esac
}
status=0
summary=()
for t in "${targets[@]}"; do
  seed "$t"
  maxlen=4096
  [ "$t" = blob_parse ] && maxlen=200000
  [ "$t" = readers ] && maxlen=65536
  log=$(mktemp "${TMPDIR:-/tmp}/sure-fuzz-$t.XXXXXX")
  echo "==> fuzz $t for ${secs} s (max_len $maxlen)"
  if (cd fuzz && cargo +nightly fuzz run --release --sanitizer none "$t" "corpus/$t" -- \
        -max_total_time="$secs" -max_len="$maxlen" -rss_limit_mb=4096 -timeout=30 \
        -print_final_stats=1) >"$log" 2>&1; then
    runs=$(grep -o 'Done [0-9]* runs' "$log" | tail -1 || true)
    summary+=("$(printf '%-11s ok    %s in %s s' "$t" "${runs:-?}" "$secs")")
  else
    tail -n 60 "$log"
    summary+=("$(printf '%-11s CRASH (input in fuzz/artifacts/%s/)' "$t" "$t")")
    status=1
  fi
  rm -f "$log"
done
printf '%s\n' "${summary[@]}"
exit $status
