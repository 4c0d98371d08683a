//! The int8 match loop of the example firmware (`firmware-example/src/bin/matcher.rs`) under
//! QEMU (`mps2-an500`, Cortex-M7) against sure-core's `QuantMatcher` on the host: same blob,
//! same committed frames (`tests/data/firmware/frames_320x240.raw`), bit-identical matches.
//!
//! The QEMU test needs the cross toolchain (`scripts/cross-build.sh`), `qemu-system-arm` and
//! `defmt-print`, so it is `#[ignore]`d like `firmware_qemu.rs`: a plain `cargo test` reports it
//! as *ignored*, never as passed. Run it with
//!
//! ```sh
//! cargo test --release -p sure-tests --test firmware_match -- --ignored --nocapture
//! ```
//!
//! (`scripts/test.sh` does). Run that way a missing tool is a failure with the install
//! command. The firmware is built by `scripts/cross-build.sh --firmware-only` with the default
//! `SURE_MODEL` and `SURE_FRAME` (so it embeds the committed regression blob at 320x240);
//! `SURE_FIRMWARE_MATCHER_ELF=path` runs an already built ELF instead (then `SURE_MODEL` must
//! name the blob it embeds, which the test checks by its FNV-1a hash).
//!
//! The host-only test (`keyframe_mode_equals_match_pair`) always runs: keyframe mode of the
//! int8 matcher gives the bits of `match_pair(keyframe, frame)`.

use std::path::{Path, PathBuf};
use std::process::Command;

use sure_core::quantized::{quant_arena_bytes, QuantMatcher, Stage};
use sure_core::{Frame, Match, Model};
use sure_host::engine::AlignedBytes;

const WIDTH: usize = 320;
const HEIGHT: usize = 240;
const FRAME_BYTES: usize = WIDTH * HEIGHT;
/// Re-key threshold given to the firmware: the committed stream's frame 3 (another scene)
/// gives fewer matches and becomes the keyframe of frame 4.
const MIN_MATCHES: usize = 300;
/// A healthy run takes about 30 s (10 G instructions on QEMU); slow CI machines get 10x.
const RUN_TIMEOUT_S: u32 = 300;

const SKIP: &str = "SKIPPED: needs qemu-system-arm, defmt-print and the thumbv7em cross \
                    toolchain; run scripts/test.sh or `cargo test -p sure-tests --test \
                    firmware_match -- --ignored`";

fn repo_root() -> PathBuf {
    sure_tests::root()
}

/// The blob the firmware embeds: `SURE_MODEL` (relative to firmware-example/, as build.rs
/// reads it) or the committed regression blob.
fn model_path() -> PathBuf {
    let fw = repo_root().join("firmware-example");
    match std::env::var_os("SURE_MODEL") {
        Some(p) => fw.join(p),
        None => fw.join("../tests/data/regression/tiny_random_int8.sure"),
    }
}

fn frames() -> Vec<Vec<u8>> {
    let path = repo_root().join("tests/data/firmware/frames_320x240.raw");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(
        bytes.len() % FRAME_BYTES,
        0,
        "{} is not whole frames",
        path.display()
    );
    bytes.chunks(FRAME_BYTES).map(<[u8]>::to_vec).collect()
}

/// Matches as bit patterns: (a.x, a.y, b.x, b.y, confidence, aleatoric, epistemic).
type Bits = [u32; 7];

fn bits(m: &Match) -> Bits {
    [
        m.a[0].to_bits(),
        m.a[1].to_bits(),
        m.b[0].to_bits(),
        m.b[1].to_bits(),
        m.confidence.to_bits(),
        m.aleatoric.to_bits(),
        m.epistemic.to_bits(),
    ]
}

fn fnv1a(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0x811c_9dc5u32, |h, &b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
}

/// The host's int8 matcher on the firmware's blob at QVGA.
struct Host {
    blob: AlignedBytes,
}

impl Host {
    fn load() -> Self {
        let path = model_path();
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        Host {
            blob: AlignedBytes::copy_from(&bytes),
        }
    }

    fn bytes(&self) -> &[u8] {
        self.blob.as_slice()
    }

    fn with_matcher<R>(&self, f: impl FnOnce(&mut QuantMatcher<'_, '_>) -> R) -> R {
        let model = Model::from_bytes(self.bytes()).expect("parse the int8 blob");
        let mut arena =
            AlignedBytes::zeroed(quant_arena_bytes(model.config(), WIDTH, HEIGHT, true));
        let mut m =
            QuantMatcher::new(&model, arena.as_mut_slice(), WIDTH, HEIGHT).expect("int8 matcher");
        f(&mut m)
    }
}

/// The host's run of the firmware's loop: frame 0 is the keyframe; each next frame is matched
/// to the keyframe (`match_pair(key, frame)`, the reference the firmware's keyframe mode must
/// equal) and becomes the keyframe when it gives fewer than `min_matches`. Returns
/// (key, frame, matches) per pair.
fn host_loop(host: &Host, frames: &[Vec<u8>], min_matches: usize) -> Vec<(u32, u32, Vec<Bits>)> {
    host.with_matcher(|m| {
        let mut out = vec![Match::default(); m.max_matches()];
        let mut key = 0usize;
        let mut pairs = Vec::new();
        for i in 1..frames.len() {
            let n = m
                .match_pair(
                    &Frame::new(&frames[key], WIDTH, HEIGHT),
                    &Frame::new(&frames[i], WIDTH, HEIGHT),
                    &mut out,
                )
                .expect("host match_pair");
            pairs.push((key as u32, i as u32, out[..n].iter().map(bits).collect()));
            if n < min_matches {
                key = i;
            }
        }
        pairs
    })
}

#[test]
fn keyframe_mode_equals_match_pair() {
    let host = Host::load();
    let frames = frames();
    let reference = host_loop(&host, &frames, MIN_MATCHES);
    let keyed = host.with_matcher(|m| {
        let mut out = vec![Match::default(); m.max_matches()];
        let frame = |i: usize| Frame::new(&frames[i], WIDTH, HEIGHT);
        // Before any keyframe: a clear error, not a panic.
        assert_eq!(
            m.match_to_keyframe(&frame(1), &mut out),
            Err(sure_core::Error::NoKeyframe)
        );
        m.set_keyframe(&frame(0)).expect("set_keyframe");
        let mut key = 0;
        let mut pairs = Vec::new();
        for i in 1..frames.len() {
            let mut stages = Vec::new();
            let got: Vec<Bits> = m
                .match_to_keyframe_in_arena(&frame(i), &mut |s: Stage| stages.push(s))
                .expect("match_to_keyframe_in_arena")
                .iter()
                .map(bits)
                .collect();
            assert_eq!(
                stages,
                [
                    Stage::Backbone,
                    Stage::Fusion,
                    Stage::Attention,
                    Stage::Matching,
                    Stage::Head,
                    Stage::Filter,
                    Stage::End
                ]
            );
            if i == 1 {
                // The copying variant gives the same matches (once: debug builds are slow).
                let n = m
                    .match_to_keyframe(&frame(i), &mut out)
                    .expect("match_to_keyframe");
                assert_eq!(out[..n].iter().map(bits).collect::<Vec<_>>(), got);
            }
            let short = got.len() < MIN_MATCHES;
            pairs.push((key, i as u32, got));
            if short {
                m.set_keyframe(&frame(i)).expect("re-key");
                key = i as u32;
            }
        }
        // match_pair reuses the keyframe's storage: keyframe mode must be set up again.
        m.match_pair(&frame(0), &frame(1), &mut out)
            .expect("match_pair");
        assert_eq!(
            m.match_to_keyframe(&frame(2), &mut out),
            Err(sure_core::Error::NoKeyframe)
        );
        pairs
    });
    assert_eq!(keyed.len(), reference.len());
    for (k, r) in keyed.iter().zip(&reference) {
        assert_eq!((k.0, k.1), (r.0, r.1), "keyframe sequence");
        assert!(
            k.2 == r.2,
            "frame {}: keyframe mode differs from match_pair",
            k.1
        );
    }
    // The committed stream exercises the re-key: frame 3 is another scene.
    let keys: Vec<u32> = reference.iter().map(|p| p.0).collect();
    assert_eq!(keys, [0, 0, 0, 3], "match counts: {:?}", counts(&reference));
}

fn counts(pairs: &[(u32, u32, Vec<Bits>)]) -> Vec<usize> {
    pairs.iter().map(|p| p.2.len()).collect()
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

fn matcher_elf() -> PathBuf {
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
    if let Some(elf) = std::env::var_os("SURE_FIRMWARE_MATCHER_ELF") {
        let elf = PathBuf::from(elf);
        assert!(
            elf.is_file(),
            "SURE_FIRMWARE_MATCHER_ELF={} is not a file",
            elf.display()
        );
        return elf;
    }
    let root = repo_root();
    let status = Command::new(root.join("scripts/cross-build.sh"))
        .arg("--firmware-only")
        .env_remove("SURE_FRAME")
        .status()
        .expect("run scripts/cross-build.sh");
    assert!(
        status.success(),
        "the firmware did not build: scripts/cross-build.sh --firmware-only failed ({status}); \
         its output is above"
    );
    root.join("firmware-example/target/thumbv7em-none-eabihf/release/matcher")
}

/// One results file of the firmware: (key, frame, matches).
fn read_results(path: &Path) -> (u32, u32, Vec<Bits>) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        b.len() >= 20 && &b[..8] == b"SUREFWM1",
        "{}: bad header",
        path.display()
    );
    let word = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let (key, frame, n) = (word(8), word(12), word(16) as usize);
    assert_eq!(b.len(), 20 + 28 * n, "{}: length", path.display());
    let matches = (0..n)
        .map(|k| std::array::from_fn(|f| word(20 + 28 * k + 4 * f)))
        .collect();
    (key, frame, matches)
}

/// The number after `key=` on the first log line containing `marker`.
fn field<'l>(log: &'l str, marker: &str, key: &str) -> &'l str {
    let line = log
        .lines()
        .find(|l| l.contains(marker))
        .unwrap_or_else(|| panic!("no log line with {marker:?} in:\n{log}"));
    let start = line
        .find(&format!("{key}="))
        .unwrap_or_else(|| panic!("no {key}= in {line:?}"))
        + key.len()
        + 1;
    line[start..].split_whitespace().next().unwrap_or("")
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn firmware_matches_are_bit_identical_to_the_host() {
    let elf = matcher_elf();
    let root = repo_root();
    let out_dir = std::env::temp_dir().join(format!("sure-firmware-match-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).expect("create the results directory");
    let frames_path = root.join("tests/data/firmware/frames_320x240.raw");
    let t0 = std::time::Instant::now();
    let out = Command::new("timeout")
        .arg("--kill-after=5")
        .arg(RUN_TIMEOUT_S.to_string())
        .arg(root.join("firmware-example/qemu-run.sh"))
        .arg(&elf)
        .arg(&frames_path)
        .arg(&out_dir)
        .arg(MIN_MATCHES.to_string())
        .current_dir(root.join("firmware-example"))
        .output()
        .expect("run timeout + firmware-example/qemu-run.sh");
    let log = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!(
        "--- qemu-run.sh matcher ({:.1} s): {}\n{log}{stderr}",
        t0.elapsed().as_secs_f64(),
        out.status
    );
    assert_ne!(
        out.status.code(),
        Some(124),
        "QEMU ran past {RUN_TIMEOUT_S} s"
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "the firmware must exit with success"
    );

    // The firmware embedded the blob that the host uses.
    let host = Host::load();
    let fnv = format!("{:#010x}", fnv1a(host.bytes()));
    assert_eq!(
        field(&log, "matcher: model", "fnv"),
        fnv,
        "the firmware embeds another blob than {} (set SURE_MODEL for both)",
        model_path().display()
    );

    let frames = frames();
    let expected = host_loop(&host, &frames, MIN_MATCHES);
    let mut got = Vec::new();
    for i in 1..frames.len() {
        got.push(read_results(&out_dir.join(format!("frame_{i:03}.bin"))));
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    for (g, e) in got.iter().zip(&expected) {
        assert_eq!((g.0, g.1), (e.0, e.1), "keyframe of frame {}", e.1);
        assert!(!e.2.is_empty(), "frame {}: the host found no matches", e.1);
        assert_eq!(g.2.len(), e.2.len(), "frame {}: match count", e.1);
        let differ = g.2.iter().zip(&e.2).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ, 0,
            "frame {}: {differ} matches differ in their bits",
            e.1
        );
        // The log agrees with the file.
        let marker = format!("pair key={} frame={}:", e.0, e.1);
        assert_eq!(field(&log, &marker, "matches"), e.2.len().to_string());
    }
    assert_eq!(
        got.iter().map(|p| p.0).collect::<Vec<_>>(),
        [0, 0, 0, 3],
        "the stream re-keys at frame 3"
    );
    assert!(
        log.contains("keyframe: frame=3 (match count below threshold)"),
        "{log}"
    );

    // Instruction counts are logged per stage and add up to the pair's total (each stage
    // boundary is one SysTick reading, so the sum is exact up to the readings themselves).
    let total: u64 = field(&log, "pair key=0 frame=1:", "insns")
        .parse()
        .expect("insns");
    let stages: u64 = [
        "backbone",
        "fusion",
        "attention",
        "matching",
        "head",
        "filter",
    ]
    .iter()
    .map(|s| {
        field(&log, &format!("stage match frame=1 {s}:"), "insns")
            .parse::<u64>()
            .expect("stage insns")
    })
    .sum();
    assert!(
        total >= stages && total - stages <= 4_000,
        "stages {stages} vs total {total}"
    );
    assert!(
        total > 100_000_000,
        "implausibly few instructions for a QVGA pair: {total}"
    );
}
