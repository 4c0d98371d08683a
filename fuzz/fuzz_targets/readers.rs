//! The host's readers of user files: images (`image_io::load_gray`: PNG, JPEG, PNM headers
//! and bodies), homography text files (`hpatches::read_homography`), and `sure eval pose`'s
//! pairs files (`pose_eval::read_pairs`, with a file `a.png` in the data folder so that a
//! well-formed line gets past the name check; the reader does not open images) and match files (`pose_eval::read_match_file`),
//! on arbitrary bytes written to a per-process file: an error with a message or a value, never
//! a panic.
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
        let _ = sure_host::pose_eval::read_match_file(&txt);
        let root = dir.join(format!("sure-fuzz-{pid}-pose"));
        let png = root.join("a.png");
        if png.is_file()
            || (std::fs::create_dir_all(&root).is_ok() && std::fs::write(&png, b"x").is_ok())
        {
            let _ = sure_host::pose_eval::read_pairs(&root, Some(&txt));
        }
    }
});
