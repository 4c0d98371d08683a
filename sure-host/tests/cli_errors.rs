//! The errors a new user meets, each through the built `sure` binary: one line on stderr that
//! starts with `error:` and says what is wrong, a non-zero exit, never a panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use image::{GrayImage, ImageBuffer, Luma, Rgb, RgbImage};

fn sure(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sure"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run sure")
}

fn demo(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/demo")
        .join(name)
        .display()
        .to_string()
}

/// Asserts a clean failure: exit status 1, one stderr line `error: …` containing `needle`, and
/// no panic message.
fn assert_clean_error(out: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "exit status; stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "panic: {stderr}");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "want one line, got: {stderr}");
    assert!(lines[0].starts_with("error: "), "{stderr}");
    assert!(lines[0].contains(needle), "want '{needle}' in: {stderr}");
}

fn tmp_file(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn missing_image() {
    let out = sure(&["match", "no/such/a.png", &demo("b.png")]);
    assert_clean_error(&out, "image 'no/such/a.png' does not exist");
}

#[test]
fn directory_instead_of_image() {
    let dir = tempfile::tempdir().unwrap();
    let out = sure(&["match", s(dir.path()), &demo("b.png")]);
    assert_clean_error(&out, "is a directory");
}

#[test]
fn not_an_image() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "notes.txt");
    std::fs::write(&p, "these are my notes, not a picture\n").unwrap();
    let out = sure(&["match", s(&p), &demo("b.png")]);
    assert_clean_error(&out, "is not a PNG, JPEG or PNM");
    // Named like a picture: the decoder says why it is not one.
    let p = tmp_file(&dir, "notes.png");
    std::fs::write(&p, "these are my notes, not a picture\n").unwrap();
    let out = sure(&["match", s(&p), &demo("b.png")]);
    assert_clean_error(&out, "Invalid PNG signature");
}

#[test]
fn truncated_png() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(demo("a.png")).unwrap();
    let p = tmp_file(&dir, "cut.png");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let out = sure(&["match", s(&p), &demo("b.png")]);
    assert_clean_error(&out, "cannot decode image");
}

#[test]
fn truncated_header() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(demo("a.png")).unwrap();
    let p = tmp_file(&dir, "cut.png");
    std::fs::write(&p, &bytes[..20]).unwrap();
    let out = sure(&["match", &demo("a.png"), s(&p)]);
    assert_clean_error(&out, "cannot decode image");
}

#[test]
fn image_smaller_than_one_cell() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "tiny.png");
    GrayImage::from_pixel(6, 40, Luma([9])).save(&p).unwrap();
    let out = sure(&["match", s(&p), &demo("b.png")]);
    assert_clean_error(&out, "6x40 px, smaller than one coarse cell (8x8 px)");
}

#[test]
fn huge_image_side_is_refused_before_decoding() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "wide.png");
    GrayImage::new(20_000, 8).save(&p).unwrap();
    let out = sure(&["match", s(&p), &demo("b.png")]);
    assert_clean_error(&out, "20000x8 px, above the limit of 16384 px per side");
}

#[test]
fn huge_image_area_is_refused_before_decoding() {
    // A PGM header claiming 9000x9000 (81 megapixels) with no pixels behind it: refused on its
    // header, so nothing is allocated or decoded.
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "big.pgm");
    std::fs::write(&p, b"P5\n9000 9000\n255\n\0\0\0\0").unwrap();
    let out = sure(&["match", s(&p), &demo("b.png")]);
    assert_clean_error(&out, "9000x9000 px, above the limit");
}

#[test]
fn missing_model() {
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--model",
        "models/nope.sure",
    ]);
    assert_clean_error(&out, "model 'models/nope.sure' does not exist");
}

#[test]
fn garbage_model() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "garbage.sure");
    std::fs::write(
        &p,
        (0..4096u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--model", s(&p)]);
    assert_clean_error(&out, "is not a valid .sure blob");
}

#[test]
fn empty_model() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "empty.sure");
    std::fs::write(&p, b"").unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--model", s(&p)]);
    assert_clean_error(&out, "is not a valid .sure blob");
}

#[test]
fn garbage_safetensors_model() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "weights.safetensors");
    std::fs::write(&p, b"\x10\0\0\0\0\0\0\0{not json at all").unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--model", s(&p)]);
    assert_clean_error(&out, "cannot import model");
}

#[test]
fn bad_input_size() {
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--size", "321x240"]);
    assert_clean_error(&out, "multiples of 8");
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--size", "16x16"]);
    assert_clean_error(&out, "too small");
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--max-side",
        "5000",
    ]);
    assert_clean_error(
        &out,
        "model input 5000x3752 is above the limit of 2048 px per side",
    );
}

#[test]
fn eval_missing_folder() {
    let out = sure(&["eval", "hpatches", "no/such/hpatches"]);
    assert_clean_error(&out, "HPatches folder 'no/such/hpatches' does not exist");
}

#[test]
fn eval_folder_without_sequences() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("empty_seq")).unwrap();
    let out = sure(&["eval", "hpatches", s(dir.path())]);
    assert_clean_error(&out, "no HPatches sequences under");
}

#[test]
fn eval_bad_homography_file() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("v_bad");
    std::fs::create_dir(&seq).unwrap();
    std::fs::copy(demo("a.png"), seq.join("1.png")).unwrap();
    std::fs::copy(demo("b.png"), seq.join("2.png")).unwrap();
    std::fs::write(seq.join("H_1_2"), "1 0 0\n0 1 0\n0 0 banana\n").unwrap();
    let out = sure(&["eval", "hpatches", s(dir.path())]);
    assert_clean_error(&out, "is not a number");
}

#[test]
fn import_missing_input() {
    let out = sure(&["import", "nope.safetensors", "/tmp/out.sure"]);
    assert_clean_error(&out, "'nope.safetensors' does not exist");
}

#[test]
fn bench_unknown_config() {
    let out = sure(&["bench", "--macs-only", "huge"]);
    assert_clean_error(&out, "unknown config 'huge'");
}

#[test]
fn usage_errors_exit_2() {
    let out = sure(&["match", &demo("a.png")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
}

/// Colour and 16-bit inputs are converted with a note, not refused.
#[test]
fn colour_and_16_bit_inputs_are_converted() {
    let dir = tempfile::tempdir().unwrap();
    let a = image::open(demo("a.png")).unwrap();
    let rgb: RgbImage = a.to_rgb8();
    let deep: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_fn(rgb.width(), rgb.height(), |x, y| {
            let Rgb([r, g, b]) = *rgb.get_pixel(x, y);
            Luma([(u16::from(r) + u16::from(g) + u16::from(b)) / 3 * 257])
        });
    let p16 = tmp_file(&dir, "deep.png");
    deep.save(&p16).unwrap();
    let out = sure(&["match", &demo("a.png"), s(&p16)]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("colour image converted to gray"),
        "{stdout}"
    );
    assert!(
        stdout.contains("16-bit samples converted to 8-bit"),
        "{stdout}"
    );
}

/// A real blob, imported from the committed random-weight export with `sure import`.
fn real_blob(dir: &tempfile::TempDir) -> Vec<u8> {
    let st = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/tiny_random.safetensors");
    let out = tmp_file(dir, "tiny.sure");
    let r = sure(&["import", st.to_str().unwrap(), s(&out)]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    std::fs::read(&out).unwrap()
}

#[test]
fn model_of_a_newer_version() {
    let dir = tempfile::tempdir().unwrap();
    let mut blob = real_blob(&dir);
    blob[8..10].copy_from_slice(&2u16.to_le_bytes());
    let p = tmp_file(&dir, "v2.sure");
    std::fs::write(&p, &blob).unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--model", s(&p)]);
    assert_clean_error(&out, "unsupported .sure version 2.0");
}

#[test]
fn truncated_model() {
    let dir = tempfile::tempdir().unwrap();
    let blob = real_blob(&dir);
    let p = tmp_file(&dir, "cut.sure");
    std::fs::write(&p, &blob[..blob.len() - 1000]).unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--model", s(&p)]);
    assert_clean_error(&out, "blob truncated");
}

#[test]
fn corrupt_model() {
    let dir = tempfile::tempdir().unwrap();
    let mut blob = real_blob(&dir);
    let n = blob.len();
    blob[n - 7] ^= 0x5a;
    let p = tmp_file(&dir, "flip.sure");
    std::fs::write(&p, &blob).unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--model", s(&p)]);
    assert_clean_error(&out, "checksum mismatch");
}

#[test]
fn imported_blob_matches_like_the_safetensors() {
    let dir = tempfile::tempdir().unwrap();
    let blob = real_blob(&dir);
    let p = tmp_file(&dir, "ok.sure");
    std::fs::write(&p, &blob).unwrap();
    let st = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/tiny_random.safetensors");
    let (j1, j2) = (tmp_file(&dir, "1.json"), tmp_file(&dir, "2.json"));
    for (m, j) in [(s(&p), &j1), (st.to_str().unwrap(), &j2)] {
        let out = sure(&[
            "match",
            &demo("a.png"),
            &demo("b.png"),
            "--model",
            m,
            "--json",
            s(j),
            "--size",
            "160x120",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&j1).unwrap()).unwrap();
    let v2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&j2).unwrap()).unwrap();
    assert_eq!(v1["keypoints0"], v2["keypoints0"]);
    assert_eq!(v1["epistemic_cells2"], v2["epistemic_cells2"]);
}

#[test]
fn closed_stdout_is_not_a_panic() {
    // `sure match … | head -1`: the reader goes away; sure must stop quietly, not panic.
    let mut child = Command::new(env!("CARGO_BIN_EXE_sure"))
        .args(["match", &demo("a.png"), &demo("b.png"), "--size", "160x120"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(out.status.success(), "{stderr}");
}

fn model(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name)
        .display()
        .to_string()
}

#[test]
fn max_side_below_the_smallest_input_is_refused() {
    // It used to become 24 px silently (and 0 matches).
    for v in ["0", "23"] {
        let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--max-side", v]);
        assert_clean_error(
            &out,
            &format!("--max-side {v} is below the smallest model input side (24 px)"),
        );
    }
    let out = sure(&["eval", "hpatches", "no/such/hpatches", "--short-side", "0"]);
    assert_clean_error(
        &out,
        "--short-side 0 is below the smallest model input side (24 px)",
    );
}

#[test]
fn oversized_homography_file_is_refused_unread() {
    let dir = tempfile::tempdir().unwrap();
    let p = tmp_file(&dir, "H_big.txt");
    std::fs::write(&p, "0 ".repeat(512 * 1024)).unwrap();
    let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--gt", s(&p)]);
    assert_clean_error(
        &out,
        &format!("homography '{}' is larger than 64 KiB", s(&p)),
    );
    // An endless file: refused after 64 KiB, not read to the end of memory.
    if Path::new("/dev/zero").exists() {
        let t0 = std::time::Instant::now();
        let out = sure(&["match", &demo("a.png"), &demo("b.png"), "--gt", "/dev/zero"]);
        assert_clean_error(&out, "homography '/dev/zero' is larger than 64 KiB");
        assert!(t0.elapsed().as_secs() < 10, "took {:?}", t0.elapsed());
    }
    // The same reader serves `sure eval`.
    let seq = dir.path().join("v_big");
    std::fs::create_dir(&seq).unwrap();
    std::fs::copy(demo("a.png"), seq.join("1.png")).unwrap();
    std::fs::copy(demo("b.png"), seq.join("2.png")).unwrap();
    std::fs::copy(&p, seq.join("H_1_2")).unwrap();
    let out = sure(&["eval", "hpatches", s(dir.path())]);
    assert_clean_error(&out, "is larger than 64 KiB");
}

#[test]
fn compare_refuses_models_of_the_wrong_precision() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(demo("a.png"), tmp_file(&dir, "a.png")).unwrap();
    std::fs::copy(demo("b.png"), tmp_file(&dir, "b.png")).unwrap();
    let pairs = s(dir.path());
    let (f32_blob, i8_blob, f16_blob) = (
        model("sure-tiny-f32.sure"),
        model("sure-tiny-int8.sure"),
        model("sure-tiny-f16.sure"),
    );
    for (first, got) in [(&i8_blob, "int8"), (&f16_blob, "f16")] {
        let out = sure(&["compare", first, &f32_blob, pairs, "--size", "160x120"]);
        assert_clean_error(
            &out,
            &format!(
                "the first model must be an f32 model (.sure f32 blob or .safetensors export); \
                 '{first}' is {got}"
            ),
        );
    }
    let st = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/tiny_random.safetensors");
    let out = sure(&["compare", s(&st), &f32_blob, pairs, "--size", "160x120"]);
    assert_clean_error(
        &out,
        &format!("the second model must be a quantized model (int8 or f16 .sure, from sure quantize); '{f32_blob}' is f32"),
    );
}

#[test]
fn output_paths_are_checked_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no/such");
    let j = missing.join("m.json");
    let no_dir = format!(
        "cannot write '{}': directory '{}' does not exist",
        s(&j),
        s(&missing)
    );
    let file = tmp_file(&dir, "notes.txt");
    std::fs::write(&file, "x").unwrap();
    let under_file = file.join("m.json");
    let st = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/tiny_random.safetensors");
    let st = s(&st);

    // match: refused before the images are read (image A is missing here).
    let out = sure(&["match", "no/such/a.png", &demo("b.png"), "--json", s(&j)]);
    assert_clean_error(&out, &no_dir);
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--viz",
        s(dir.path()),
    ]);
    assert_clean_error(
        &out,
        &format!("cannot write '{}': it is a directory", s(dir.path())),
    );
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--json",
        s(&under_file),
    ]);
    assert_clean_error(
        &out,
        &format!(
            "cannot write '{}': '{}' is not a directory",
            s(&under_file),
            s(&file)
        ),
    );
    // eval: before the folder is even looked at.
    let out = sure(&["eval", "hpatches", "no/such/hpatches", "--json", s(&j)]);
    assert_clean_error(&out, &no_dir);
    let out = sure(&["eval", "hpatches", "no/such/hpatches", "--markdown", s(&j)]);
    assert_clean_error(&out, &no_dir);
    // bench.
    let out = sure(&["bench", "--macs-only", "tiny", "--json", s(&j)]);
    assert_clean_error(&out, &no_dir);
    // compare: before the models are read (they do not exist here).
    for flag in ["--json", "--markdown"] {
        let out = sure(&["compare", "no/f.sure", "no/q.sure", "no/pairs", flag, s(&j)]);
        assert_clean_error(&out, &no_dir);
    }
    // import and quantize: their output blob.
    let out = sure(&["import", st, s(&j)]);
    assert_clean_error(&out, &no_dir);
    let out = sure(&["import", st, s(dir.path())]);
    assert_clean_error(&out, "it is a directory");
    let out = sure(&["quantize", st, "--dtype", "f16", "--out", s(&j)]);
    assert_clean_error(&out, &no_dir);
    let out = sure(&[
        "quantize",
        st,
        "--dtype",
        "f16",
        "--out",
        "x.sure",
        "--json",
        s(&j),
    ]);
    assert_clean_error(&out, &no_dir);
}

#[test]
fn model_that_is_a_directory_or_a_device() {
    let dir = tempfile::tempdir().unwrap();
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--model",
        s(dir.path()),
    ]);
    assert_clean_error(
        &out,
        &format!("model '{}' is a directory, not a model file", s(dir.path())),
    );
    if Path::new("/dev/null").exists() {
        let out = sure(&[
            "match",
            &demo("a.png"),
            &demo("b.png"),
            "--model",
            "/dev/null",
        ]);
        assert_clean_error(&out, "model '/dev/null' is not a regular file");
        let out = sure(&["import", "/dev/null", s(&tmp_file(&dir, "x.sure"))]);
        assert_clean_error(&out, "'/dev/null' is not a regular file");
    }
    let out = sure(&["import", s(dir.path()), s(&tmp_file(&dir, "x.sure"))]);
    assert_clean_error(
        &out,
        &format!("'{}' is a directory, not a safetensors file", s(dir.path())),
    );
}
