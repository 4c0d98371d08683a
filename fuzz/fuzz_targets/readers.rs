//! The host's readers of user files: images (`image_io::load_gray`: PNG, JPEG, PNM headers
//! and bodies) and homography text files (`hpatches::read_homography`), on arbitrary bytes
//! written to a per-process file: an error with a message or a value, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir();
    let pid = std::process::id();
    let img = dir.join(format!("sure-fuzz-{pid}.img"));
    let txt = dir.join(format!("sure-fuzz-{pid}.txt"));
    if std::fs::write(&img, data).is_ok() {
        let _ = sure_host::image_io::load_gray(&img);
    }
    if std::fs::write(&txt, data).is_ok() {
        let _ = sure_host::hpatches::read_homography(&txt);
    }
});
