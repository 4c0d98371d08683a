//! Puts the board memory map where cortex-m-rt's `link.x` looks for `memory.x` and adds the
//! defmt linker script.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let memory = "memory-an500.x";
    fs::copy(memory, out.join("memory.x")).expect("copy the memory map into OUT_DIR");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=-Tdefmt.x");
    println!("cargo:rerun-if-changed={memory}");
    println!("cargo:rerun-if-changed=build.rs");
    matcher_inputs();
}

/// The `matcher` image's build-time choices (see docs/FIRMWARE.md): the int8 blob it embeds
/// (`SURE_MODEL`, a path relative to firmware-example/ or absolute; default the shipped
/// model, `models/sure-tiny-int8.sure`) and the frame size (`SURE_FRAME=WxH`, default 320x240).
fn matcher_inputs() {
    let model = env::var("SURE_MODEL").unwrap_or_else(|_| "../models/sure-tiny-int8.sure".into());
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
    let frame = env::var("SURE_FRAME").unwrap_or_else(|_| "320x240".into());
    let (w, h) = frame
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .unwrap_or_else(|| panic!("SURE_FRAME={frame}: expected WIDTHxHEIGHT, e.g. 320x240"));
    println!("cargo:rustc-env=SURE_FRAME_WIDTH={w}");
    println!("cargo:rustc-env=SURE_FRAME_HEIGHT={h}");
    println!("cargo:rerun-if-env-changed=SURE_FRAME");
}
