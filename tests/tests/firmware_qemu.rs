//! The example firmware under QEMU (`mps2-an500`, Cortex-M7) against the host.
//!
//! These tests need the cross toolchain (see `scripts/cross-build.sh`), `qemu-system-arm` and
//! `defmt-print`. They are `#[ignore]`d so that a plain `cargo test --workspace` on a machine
//! without them reports them as *ignored* (skipped), never as passed. `scripts/test.sh` (and so
//! `.ci/run`) runs them explicitly:
//!
//! ```sh
//! cargo test -p sure-tests --test firmware_qemu -- --ignored
//! ```
//!
//! Run that way, a missing tool is a test failure with the install command in its message.
//! Each test first runs `scripts/cross-build.sh --firmware-only` (incremental, about a second)
//! so it never checks a stale ELF; `SURE_FIRMWARE_ELF=path` runs an already built ELF instead.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const SKIP: &str = "SKIPPED: needs qemu-system-arm, defmt-print and the thumbv7em cross \
                    toolchain; run scripts/test.sh or `cargo test -p sure-tests --test \
                    firmware_qemu -- --ignored`";

/// Frame size of the boot image (QVGA, 8-bit gray).
const WIDTH: usize = 320;
const HEIGHT: usize = 240;

/// Instructions per SysTick tick at `-icount shift=0` on mps2-an500 (25 MHz): the resolution
/// of the firmware's instruction counts.
const INSNS_PER_TICK: u64 = 40;

/// Wall-clock limit of one QEMU run (a healthy run takes well under a second).
const RUN_TIMEOUT_S: u32 = 60;

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lives in the repository root")
        .to_path_buf()
}

fn require_tool(tool: &str, install: &str) {
    let found = Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        found,
        "`{tool}` is not installed (install: {install}); {SKIP}"
    );
}

/// The firmware ELF, built once per test binary.
fn firmware_elf() -> &'static Path {
    static ELF: OnceLock<PathBuf> = OnceLock::new();
    ELF.get_or_init(|| {
        require_tool(
            "qemu-system-arm",
            "apt-get install --no-install-recommends qemu-system-arm",
        );
        require_tool(
            "arm-none-eabi-readelf",
            "apt-get install --no-install-recommends binutils-arm-none-eabi",
        );
        require_tool(
            "defmt-print",
            "cargo install defmt-print --version 1.2.0 --locked",
        );
        if let Some(elf) = std::env::var_os("SURE_FIRMWARE_ELF") {
            let elf = PathBuf::from(elf);
            assert!(
                elf.is_file(),
                "SURE_FIRMWARE_ELF={} is not a file",
                elf.display()
            );
            return elf;
        }
        let root = repo_root();
        let status = Command::new(root.join("scripts/cross-build.sh"))
            .arg("--firmware-only")
            .status()
            .expect("run scripts/cross-build.sh");
        assert!(
            status.success(),
            "the firmware did not build: scripts/cross-build.sh --firmware-only failed \
             ({status}); its output is above"
        );
        root.join("firmware-example/target/thumbv7em-none-eabihf/release/boot")
    })
}

/// One run of the boot image: its exit status and decoded defmt log.
struct Run {
    code: Option<i32>,
    log: String,
}

impl Run {
    /// The text after `key=` on the first log line that contains `marker`.
    fn field(&self, marker: &str, key: &str) -> &str {
        let line = self
            .log
            .lines()
            .find(|l| l.contains(marker))
            .unwrap_or_else(|| panic!("no log line with {marker:?} in:\n{}", self.log));
        let start = line
            .find(&format!("{key}="))
            .unwrap_or_else(|| panic!("no {key}= in {line:?}"))
            + key.len()
            + 1;
        line[start..].split_whitespace().next().unwrap_or("")
    }

    fn number(&self, marker: &str, key: &str) -> u64 {
        let text = self.field(marker, key);
        text.parse()
            .unwrap_or_else(|_| panic!("{key}={text:?} is not a number"))
    }

    /// The hex value after `key=` on every `result:` line that has one, in log order.
    fn results(&self, key: &str) -> Vec<u32> {
        let tag = format!("{key}=");
        self.log
            .lines()
            .filter(|l| l.contains("result:") && l.contains(&tag))
            .map(|l| {
                let text = l.rsplit(&tag).next().unwrap_or("").trim();
                u32::from_str_radix(text.trim_start_matches("0x"), 16)
                    .unwrap_or_else(|_| panic!("{key} in {l:?} is not hex"))
            })
            .collect()
    }

    fn checksums(&self) -> Vec<u32> {
        self.results("checksum")
    }

    fn stems(&self) -> Vec<u32> {
        self.results("stem")
    }
}

/// Runs the boot image under QEMU through the cargo runner `firmware-example/qemu-run.sh`,
/// with `args` as its semihosting command line.
fn run_boot(args: &[&str]) -> Run {
    let root = repo_root();
    // `timeout` signals the whole process group, so QEMU and defmt-print go down together.
    let out = Command::new("timeout")
        .arg("--kill-after=5")
        .arg(RUN_TIMEOUT_S.to_string())
        .arg(root.join("firmware-example/qemu-run.sh"))
        .arg(firmware_elf())
        .args(args)
        .current_dir(root.join("firmware-example"))
        .output()
        .expect("run timeout + firmware-example/qemu-run.sh");
    let log = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_ne!(
        out.status.code(),
        Some(124),
        "QEMU ran past {RUN_TIMEOUT_S} s; log so far:\n{log}\n{stderr}"
    );
    println!(
        "--- qemu-run.sh boot {args:?}: {}\n{log}{stderr}",
        out.status
    );
    Run {
        code: out.status.code(),
        log,
    }
}

/// The host twin of the firmware's `frame_checksum` region: FNV-1a over the frame bytes.
fn fnv1a(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0x811c_9dc5u32, |h, &b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
}

/// Output channels, stride and output size of the firmware's `backbone_stem` region.
const STEM_C_OUT: usize = sure_core::Config::TINY.widths[0];
const STEM_STRIDE: usize = 2;
const STEM_W_OUT: usize = (WIDTH - 1) / STEM_STRIDE + 1;
const STEM_H_OUT: usize = (HEIGHT - 1) / STEM_STRIDE + 1;

/// The host twin of the firmware's `backbone_stem` region: sure-core's first backbone block
/// with the same fixed weights (`stem_weights` in `firmware-example/src/bin/boot.rs`), FNV-1a
/// over the f32 bit patterns of its output. Equal values mean bit-identical f32 output.
fn stem_on_host(frame: &[u8]) -> u32 {
    let weight: Vec<f32> = (0..STEM_C_OUT * 9)
        .map(|i| ((i * 7) % 19) as f32 / 32.0 - 0.28125)
        .collect();
    let bias: Vec<f32> = (0..STEM_C_OUT).map(|c| c as f32 / 64.0 - 0.0625).collect();
    let mut tmp = vec![0f32; 3 * WIDTH];
    let mut out = vec![0f32; STEM_C_OUT * STEM_W_OUT];
    let row = |y: usize| frame.get(y * WIDTH..(y + 1) * WIDTH);
    let mut bytes = Vec::with_capacity(STEM_H_OUT * out.len() * 4);
    for y in 0..STEM_H_OUT {
        let cy = y * STEM_STRIDE;
        let rows = [cy.checked_sub(1).and_then(row), row(cy), row(cy + 1)];
        sure_core::kernels::conv3x3::conv3x3_row_u8_f32(
            rows,
            WIDTH,
            STEM_STRIDE,
            &weight,
            &bias,
            true,
            &mut tmp,
            &mut out,
        );
        bytes.extend(out.iter().flat_map(|v| v.to_bits().to_le_bytes()));
    }
    fnv1a(&bytes)
}

/// The boot image's built-in synthetic frame: `(x + 2 y) mod 256`.
fn synthetic_frame() -> Vec<u8> {
    (0..HEIGHT)
        .flat_map(|y| (0..WIDTH).map(move |x| (x + 2 * y) as u8))
        .collect()
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn boots_logs_and_counts_instructions() {
    let run = run_boot(&[]);
    assert_eq!(
        run.code,
        Some(0),
        "boot must exit with success:\n{}",
        run.log
    );
    assert!(
        run.log.contains("boot: firmware-example") && run.log.contains("mps2-an500"),
        "boot line missing:\n{}",
        run.log
    );
    assert!(run.log.contains("frame: 320x240 synthetic"), "{}", run.log);
    assert!(
        run.log.lines().any(|l| l.trim_end().ends_with("done")),
        "{}",
        run.log
    );

    // The firmware computed the same results as the host on the same frame, the sure-core
    // kernel's f32 output bit for bit.
    let frame = synthetic_frame();
    assert_eq!(run.checksums(), [fnv1a(&frame)]);
    assert_eq!(run.stems(), [stem_on_host(&frame)]);

    // The instruction count is real: bounded by the work (FNV-1a over 76 800 bytes needs at
    // least a load, an xor and a multiply per byte, and LLVM needs far fewer than 10), and
    // the same region measured twice agrees to the counter's resolution of one tick.
    let insns = run.number("region frame_checksum", "insns");
    let repeat = run.number("region frame_checksum", "repeat_insns");
    let bytes = (WIDTH * HEIGHT) as u64;
    assert!(
        (2 * bytes..10 * bytes).contains(&insns),
        "implausible instruction count {insns} for {bytes} bytes"
    );
    assert!(
        insns.abs_diff(repeat) <= INSNS_PER_TICK,
        "two measurements of one region: {insns} vs {repeat}"
    );
    assert_eq!(
        run.number("region frame_checksum", "ticks") * INSNS_PER_TICK,
        insns
    );

    // The backbone stem: 9 multiply-adds per output value; the f32 reference kernel needs
    // more than one instruction per MAC and, at -O3 with fat LTO, fewer than 40.
    let macs = (STEM_C_OUT * STEM_W_OUT * STEM_H_OUT * 9) as u64;
    let stem = run.number("region backbone_stem", "insns");
    let stem_repeat = run.number("region backbone_stem", "repeat_insns");
    assert!(
        (macs..40 * macs).contains(&stem),
        "implausible instruction count {stem} for {macs} MACs"
    );
    assert!(stem.abs_diff(stem_repeat) <= INSNS_PER_TICK);

    // Peak stack, measured by painting: the stem's row buffers (3.75 KiB + 5 KiB of f32) live
    // on the stack, and nothing else is large.
    let stack = run.number("stack:", "peak");
    assert!(
        (9 * 1024..64 * 1024).contains(&stack),
        "implausible peak stack {stack} B"
    );
    println!(
        "backbone_stem: {stem} instructions for {macs} MACs ({:.2} per MAC)",
        stem as f64 / macs as f64
    );
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn runs_are_deterministic() {
    let a = run_boot(&[]);
    let b = run_boot(&[]);
    assert_eq!(a.code, Some(0));
    assert_eq!(a.log, b.log, "two runs of the same image must log the same");
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn streams_frames_from_the_host_through_the_double_buffer() {
    let frames: Vec<Vec<u8>> = (0..3)
        .map(|k| {
            (0..WIDTH * HEIGHT)
                .map(|i| ((i * 7 + i / WIDTH * 3 + k * 50) % 251) as u8)
                .collect()
        })
        .collect();
    let path = temp_file("stream", &frames.concat());
    let run = run_boot(&[path.to_str().expect("temp path is UTF-8")]);
    let _ = std::fs::remove_file(&path);
    assert_eq!(run.code, Some(0), "{}", run.log);
    assert!(run.log.contains("(3 whole frames)"), "{}", run.log);
    assert!(run.log.contains("stream: 3 frames"), "{}", run.log);
    let expected: Vec<u32> = frames.iter().map(|f| fnv1a(f)).collect();
    assert_eq!(run.checksums(), expected);
    let expected: Vec<u32> = frames.iter().map(|f| stem_on_host(f)).collect();
    assert_eq!(run.stems(), expected);
}

fn temp_file(tag: &str, bytes: &[u8]) -> PathBuf {
    let path = std::env::temp_dir().join(format!("sure-firmware-{tag}-{}.raw", std::process::id()));
    std::fs::write(&path, bytes).expect("write a temporary frame file");
    path
}

/// Runs boot on a temporary frame file with `bytes` and returns the run.
fn run_on_file(tag: &str, bytes: &[u8]) -> Run {
    let path = temp_file(tag, bytes);
    let run = run_boot(&[path.to_str().expect("temp path is UTF-8")]);
    let _ = std::fs::remove_file(&path);
    run
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn failures_reach_the_exit_status() {
    let run = run_boot(&["panic"]);
    assert_eq!(
        run.code,
        Some(1),
        "a panic must exit with failure:\n{}",
        run.log
    );
    assert!(run.log.contains("panic requested"), "{}", run.log);

    let run = run_on_file("short", &[0u8; 100]);
    assert_eq!(run.code, Some(1), "{}", run.log);
    assert!(run.log.contains("ShortFrame { bytes: 100 }"), "{}", run.log);

    // One whole frame, then a partial one: the first is processed, then the run fails.
    let run = run_on_file("partial", &vec![5u8; WIDTH * HEIGHT + 100]);
    assert_eq!(run.code, Some(1), "{}", run.log);
    assert_eq!(run.checksums().len(), 1, "{}", run.log);
    assert!(run.log.contains("ShortFrame { bytes: 100 }"), "{}", run.log);

    let run = run_on_file("empty", &[]);
    assert_eq!(run.code, Some(1), "{}", run.log);
    assert!(run.log.contains("EndOfStream"), "{}", run.log);

    let run = run_boot(&["/nonexistent/frame.raw"]);
    assert_eq!(run.code, Some(1), "{}", run.log);
    assert!(
        run.log.contains("cannot open the frame file"),
        "{}",
        run.log
    );
}

/// The malformed-blob suite on the emulated Cortex-M7, whose `usize` is 32 bits: every blob
/// gives on the target the same verdict (ok, or the same error variant) as `Model::from_bytes`
/// on the 64-bit host, and none panics. Before the u64 bound, a tensor offset near 2^32
/// wrapped `offset + nbytes` and the parser panicked on the target while the host said
/// `TensorOutOfBounds`.
#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn malformed_blobs_are_errors_on_the_32_bit_target() {
    use sure_core::{Config, Model};
    use sure_host::blob_writer::{fix_crc, micro_config, random_blob};
    use sure_host::engine::AlignedBytes;
    let micro = micro_config();
    let good = random_blob(&micro, 5).expect("micro blob");
    let table = sure_core::blob::HEADER_LEN + sure_core::blob::CONFIG_LEN;
    let entry = |k: usize| table + k * sure_core::blob::ENTRY_LEN;
    let mut blobs: Vec<Vec<u8>> = vec![good.clone()];
    // Offsets (and byte counts) whose sum passes 2^32.
    for (k, field, value) in [
        (0, 68, 0xFFFF_FFF0u32),
        (3, 68, 0xFFFF_FF00),
        (7, 68, 0x8000_0000),
    ] {
        let mut b = good.clone();
        b[entry(k) + field..entry(k) + field + 4].copy_from_slice(&value.to_le_bytes());
        fix_crc(&mut b);
        blobs.push(b);
    }
    // Seeded byte flips with the checksum repaired, and truncations.
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    for _ in 0..24 {
        let mut b = good.clone();
        for _ in 0..3 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let at = (state >> 33) as usize % b.len();
            b[at] ^= (state >> 24) as u8 | 1;
        }
        fix_crc(&mut b);
        blobs.push(b);
    }
    for cut in [0, 17, 63, table + 5, good.len() - 1] {
        blobs.push(good[..cut].to_vec());
    }
    let dir = std::env::temp_dir().join(format!("sure-blobs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut list = String::new();
    let mut want = Vec::new();
    for (k, b) in blobs.iter().enumerate() {
        let p = dir.join(format!("{k}.sure"));
        std::fs::write(&p, b).unwrap();
        list.push_str(&format!("{}\n", p.display()));
        let aligned = AlignedBytes::copy_from(b);
        want.push(match Model::from_bytes(aligned.as_slice()) {
            Ok(_) => "ok".to_string(),
            Err(e) => {
                let d = format!("{e:?}");
                format!("error {}", d.split([' ', '(', '{']).next().unwrap_or(""))
            }
        });
    }
    let list_path = dir.join("list.txt");
    std::fs::write(&list_path, &list).unwrap();
    let run = run_boot(&["blobs", list_path.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(run.code, Some(0), "the firmware failed:\n{}", run.log);
    for (k, w) in want.iter().enumerate() {
        let tag = format!("blob {k}: ");
        let line = run
            .log
            .lines()
            .find(|l| l.contains(&tag))
            .unwrap_or_else(|| panic!("no {tag:?} in:\n{}", run.log));
        let got = &line[line.find(&tag).unwrap() + tag.len()..];
        let got_kind = if got.starts_with("ok") {
            "ok".to_string()
        } else {
            let e = got.trim_start_matches("error ");
            format!("error {}", e.split([' ', '(', '{']).next().unwrap_or(""))
        };
        assert_eq!(&got_kind, w, "blob {k}: target {got:?}");
    }
    assert!(want[1].contains("TensorOutOfBounds"), "{:?}", want[1]);
    assert!(run.log.contains(&format!("blobs: {} parsed", blobs.len())));
    // Arena plans: at 2048 px the same bytes as on the host; above, refused on the target
    // (MAX_SIDE is 2048 with a 32-bit usize) where the host (8192) plans them.
    let wide = Config {
        widths: [64, 64, 128, 256],
        d_model: 256,
        c_f: 256,
        head_hidden: 512,
        ..Config::TINY
    };
    for (name, cfg) in [("tiny", &Config::TINY), ("wide", &wide)] {
        for (w, h) in [(2048usize, 2048usize), (8192, 8192), (2048, 8192)] {
            let tag = format!("plan {name} {w}x{h}: ");
            let line = run
                .log
                .lines()
                .find(|l| l.contains(&tag))
                .unwrap_or_else(|| panic!("no {tag:?} in:\n{}", run.log));
            if w.max(h) <= 2048 {
                let host = sure_core::quantized::QuantPlan::new(cfg, w, h, 1)
                    .unwrap()
                    .bytes();
                assert!(
                    line.ends_with(&format!("bytes={host}")),
                    "{line} (host {host})"
                );
            } else {
                assert!(line.contains("error BadDimensions"), "{line}");
            }
        }
    }
}
