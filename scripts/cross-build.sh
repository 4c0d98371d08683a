#!/usr/bin/env bash
# Cross-build for the Cortex-M7 (thumbv7em-none-eabihf):
#   1. sure-core alone (cargo check), which proves it is no_std without alloc (the Debian route
#      builds only `core` from source, so any use of `alloc` or `std` fails to compile);
#   2. the firmware-example images (release), whose link has no global allocator either;
#   3. the STM32H743 board image, firmware-example/stm32h7 (release; its own workspace).
#
#   scripts/cross-build.sh [--core-only | --firmware-only | --stm32h7 | --clippy]
#
# --firmware-only builds the QEMU images alone, --stm32h7 the board image alone.
# --clippy runs clippy on firmware-example and stm32h7 instead of building (warnings are errors). The
# root's `cargo clippy --workspace` cannot reach the firmware (own workspace, thumb only), and
# rustup's clippy cannot check code for a build-std target, so the Debian route uses Debian's
# clippy-driver (package rust-web-clippy) as the workspace wrapper of Debian's rustc.
#
# Route, chosen automatically (force one with SURE_CROSS_ROUTE=rustup|debian):
# * rustup: the active rustup toolchain has the thumbv7em-none-eabihf target installed
#   (`rustup target add thumbv7em-none-eabihf`): its prebuilt core is used, no build-std.
# * debian: Debian's rustc-web (/usr/bin/rustc) with its library source (rust-web-src) builds
#   core itself (cargo's build-std, enabled by RUSTC_BOOTSTRAP=1 for this build only).
# Both link with arm-none-eabi-ld (binutils-arm-none-eabi). Missing apt packages are installed
# when run as root; otherwise the script says which command to run and exits 1.
# Output: firmware-example/target/thumbv7em-none-eabihf/release/<bin> (e.g. boot); sure-core
# alone is checked (cargo check) in target/cross/.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
triple=thumbv7em-none-eabihf
what="${1:-all}"
case "$what" in
  all | --core-only | --firmware-only | --stm32h7 | --clippy) ;;
  *) echo "usage: $0 [--core-only | --firmware-only | --stm32h7 | --clippy]" >&2; exit 2 ;;
esac

log() { echo "cross-build: $*" >&2; }

# ensure_packages PKG... : install the missing Debian packages (root) or explain (non-root).
ensure_packages() {
  local missing=() p
  for p in "$@"; do
    if [[ $(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true) != "install ok installed" ]]; then
      missing+=("$p")
    fi
  done
  ((${#missing[@]} == 0)) && return 0
  local cmd="apt-get install -y --no-install-recommends ${missing[*]}"
  if [[ $(id -u) -eq 0 ]] && command -v apt-get >/dev/null; then
    log "installing missing packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $cmd
  else
    log "missing Debian packages: ${missing[*]}"
    log "install them with:  sudo $cmd"
    exit 1
  fi
}

route="${SURE_CROSS_ROUTE:-}"
if [[ -z $route ]]; then
  route=debian
  if command -v rustup >/dev/null &&
    [[ $'\n'$(rustup target list --installed 2>/dev/null || true)$'\n' == *$'\n'"$triple"$'\n'* ]]; then
    route=rustup
  fi
fi

if ! command -v dpkg-query >/dev/null; then
  # Not Debian/Ubuntu: the tools must already be there.
  command -v arm-none-eabi-ld >/dev/null || { log "arm-none-eabi-ld (GNU binutils for arm-none-eabi) not found"; exit 1; }
elif [[ $route == debian ]]; then
  ensure_packages rustc-web rust-web-src binutils-arm-none-eabi
  [[ $what == --clippy ]] && ensure_packages rust-web-clippy
else
  ensure_packages binutils-arm-none-eabi
fi

# Cargo arguments per route, shared by both builds.
case "$route" in
  debian)
    export RUSTC_BOOTSTRAP=1 # lets stable cargo honour build-std; only for this script
    rustc=/usr/bin/rustc
    [[ -d /usr/lib/rustlib/src/rust/library/core ]] || { log "rust-web-src's library source is missing"; exit 1; }
    std_args=(--config 'unstable.build-std=["core"]')
    ;;
  rustup)
    unset RUSTC_BOOTSTRAP # without it cargo ignores firmware-example's [unstable] build-std
    rustc="$(rustup which rustc)"
    std_args=()
    ;;
  *) log "SURE_CROSS_ROUTE must be rustup or debian, not '$route'"; exit 2 ;;
esac
log "route: $route ($("$rustc" --version))"

if [[ $what == --clippy ]]; then
  out=""
  for dir in firmware-example firmware-example/stm32h7; do
    log "clippy on $dir (warnings are errors)"
    cd "$root/$dir"
    if [[ $route == debian ]]; then
      out+=$(RUSTC_WORKSPACE_WRAPPER=/usr/bin/clippy-driver cargo check --release --bins --config "build.rustc=\"$rustc\"" 2>&1) || {
        echo "$out"
        exit 1
      }
    else
      out+=$(cargo clippy --release --bins --config "build.rustc=\"$rustc\"" 2>&1) || {
        echo "$out"
        exit 1
      }
    fi
    out+=$'\n'
  done
  echo "$out"
  # Cargo replays cached diagnostics, so a warning shows up on every run until it is fixed.
  if grep -q '^warning' <<<"$out"; then
    log "clippy reported warnings"
    exit 1
  fi
  exit 0
fi

if [[ $what == all || $what == --core-only ]]; then
  log "sure-core alone for $triple (no_std, no alloc)"
  # A separate target dir: a different compiler must not evict the host builds in target/.
  # `check` type-checks every item as `build` does (a use of alloc or std fails the same way)
  # without code generation, which the firmware build below does anyway.
  (cd "$root" && RUSTC="$rustc" cargo check -p sure-core --release --target "$triple" \
    --target-dir target/cross "${std_args[@]}")
fi

if [[ $what == all || $what == --firmware-only ]]; then
  log "firmware-example images for $triple"
  # firmware-example/.cargo/config.toml is only read with the CWD inside firmware-example/.
  (cd "$root/firmware-example" && cargo build --release --bins --config "build.rustc=\"$rustc\"")
  log "ELF: firmware-example/target/$triple/release/boot"
fi

if [[ $what == all || $what == --stm32h7 ]]; then
  log "STM32H743 board image (firmware-example/stm32h7) for $triple"
  # Its .cargo/config.toml adds only the runner; the rest comes from firmware-example's.
  (cd "$root/firmware-example/stm32h7" && cargo build --release --bins --config "build.rustc=\"$rustc\"")
  log "ELF: firmware-example/stm32h7/target/$triple/release/sure-stm32h7"
fi
