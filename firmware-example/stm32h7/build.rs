//! Puts the STM32H743 memory map where cortex-m-rt's `link.x` looks for `memory.x`, adds the
//! defmt linker script, and names the embedded int8 model (`SURE_MODEL`, a path relative to
//! firmware-example/stm32h7/ or absolute; default the shipped `models/sure-tiny-int8.sure`).
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy the memory map into OUT_DIR");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=-Tdefmt.x");
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    let model =
        env::var("SURE_MODEL").unwrap_or_else(|_| "../../models/sure-tiny-int8.sure".into());
    let dir = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let path = dir.join(&model);
    assert!(
        path.is_file(),
        "SURE_MODEL={model}: no such file ({})",
        path.display()
    );
    println!("cargo:rustc-env=SURE_MODEL_PATH={}", path.display());
    println!("cargo:rerun-if-env-changed=SURE_MODEL");
    println!("cargo:rerun-if-changed={}", path.display());
}
