//! The int8 match loop of the example firmware (`firmware-example/src/bin/matcher.rs`) under
//! QEMU (`mps2-an500`, Cortex-M7) against sure-core's `QuantMatcher` on the host: same blob,
//! same committed frames (`tests/data/firmware/frames_320x240.raw`), bit-identical matches,
//! the same keyframe sequence. The re-key threshold is derived from the host's match counts
//! (see `host_loop`) and handed to the firmware on its command line. The QEMU test also
//! checks the whole RAM: static RAM of the ELF plus the deeper of the stack peaks the firmware
//! measures (matcher construction, match loop) must fit `ram` of `budgets/firmware.toml`.
//!
//! The QEMU test needs the cross toolchain (`scripts/cross-build.sh`), `qemu-system-arm` and
//! `defmt-print`, so it is `#[ignore]`d like `firmware_qemu.rs`: a plain `cargo test` reports it
//! as *ignored*, never as passed. Run it with
//!
//! ```sh
//! cargo test -p sure-tests --test firmware_match -- --ignored --nocapture
//! ```
//!
//! (`scripts/test.sh` does). Run that way a missing tool is a failure with the install
//! command. The firmware is built by `scripts/cross-build.sh --firmware-only` at 320x240
//! (`SURE_FRAME` is cleared) with the blob that `SURE_MODEL` names (default: the committed
//! regression blob), and the host loads the same file; the test checks by FNV-1a hash that both
//! use the same bytes. `SURE_FIRMWARE_MATCHER_ELF=path` runs an already built ELF instead.
//!
//! `firmware_survives_capture_faults` runs the same image on a 20-frame stream (the committed
//! frames, repeated with small shifts) with an injected capture fault on every 3rd capture
//! (`faults=3`): the firmware must exit 0, log and count each fault, and write for every good
//! frame the bits that the host gives when it drops the same frames (see `host_loop_with_faults`).
//!
//! The host-only test (`keyframe_mode_equals_match_pair`, on the 160x120 stream) always runs:
//! keyframe mode of the int8 matcher gives the bits of `match_pair(keyframe, frame)`.

use std::path::{Path, PathBuf};
use std::process::Command;

use sure_core::pipeline::filter::filter_matches;
use sure_core::quantized::{quant_arena_bytes, QuantMatcher, Stage};
use sure_core::refine::{refine_matches, RefineParams};
use sure_core::{Frame, Match, Model};
use sure_host::engine::AlignedBytes;

/// Frame size of the default firmware build (`SURE_FRAME` unset) and of the QEMU test.
const QVGA: Size = Size { w: 320, h: 240 };
/// The host-only keyframe test runs on the same stream at 160x120 (a debug build of the
/// matcher is slow; the keyframe logic does not depend on the size).
const QQVGA: Size = Size { w: 160, h: 120 };

#[derive(Clone, Copy)]
struct Size {
    w: usize,
    h: usize,
}

/// A healthy run takes about 30 s (10 G instructions on QEMU); slow CI machines get 10x.
const RUN_TIMEOUT_S: u32 = 300;
/// The 20-frame run with faults: 13 pairs and 8 keyframes, about 4x the instructions.
const FAULT_RUN_TIMEOUT_S: u32 = 1_200;

/// Frames of the fault test's stream and its fault period (`faults=3` on the command line).
const FAULT_STREAM_FRAMES: usize = 20;
const FAULT_PERIOD: usize = 3;
/// The firmware's fault classes in the order it cycles through them (`sure_camera::dma::Fault::ALL`
/// and its `name`s).
const FAULT_CLASSES: [&str; 5] = ["timeout", "short", "torn", "dma", "abort"];
/// The firmware drops its keyframe after this many capture faults in a row (`REKEY_AFTER_FAULTS`
/// in matcher.rs).
const REKEY_AFTER_FAULTS: usize = 3;

const SKIP: &str = "SKIPPED: needs qemu-system-arm, defmt-print and the thumbv7em cross \
                    toolchain; run scripts/test.sh or `cargo test -p sure-tests --test \
                    firmware_match -- --ignored`";

fn repo_root() -> PathBuf {
    sure_tests::root()
}

/// The blob the firmware embeds: `SURE_MODEL` (relative to firmware-example/, as build.rs
/// reads it) or the shipped model.
fn model_path() -> PathBuf {
    let fw = repo_root().join("firmware-example");
    match std::env::var_os("SURE_MODEL") {
        Some(p) => fw.join(p),
        None => fw.join("../models/sure-tiny-int8.sure"),
    }
}

/// The committed stream at `size` (`tests/data/firmware/frames_WxH.raw`, see make_frames.py).
fn frames(size: Size) -> Vec<Vec<u8>> {
    let path = frames_path(size);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = size.w * size.h;
    assert!(
        !bytes.is_empty() && bytes.len().is_multiple_of(n),
        "{} is not whole frames",
        path.display()
    );
    let frames: Vec<Vec<u8>> = bytes.chunks(n).map(<[u8]>::to_vec).collect();
    assert!(
        frames.len() >= 5,
        "{}: the stream has 5 frames",
        path.display()
    );
    frames
}

fn frames_path(size: Size) -> PathBuf {
    repo_root().join(format!(
        "tests/data/firmware/frames_{}x{}.raw",
        size.w, size.h
    ))
}

/// Matches as bit patterns: (a.x, a.y, b.x, b.y, confidence, aleatoric, epistemic) and the
/// refinement code.
type Bits = [u32; 8];

fn bits(m: &Match) -> Bits {
    [
        m.a[0].to_bits(),
        m.a[1].to_bits(),
        m.b[0].to_bits(),
        m.b[1].to_bits(),
        m.confidence.to_bits(),
        m.aleatoric.to_bits(),
        m.epistemic.to_bits(),
        m.refine.0,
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

    fn with_matcher<R>(&self, size: Size, f: impl FnOnce(&mut QuantMatcher<'_, '_>) -> R) -> R {
        let model = Model::from_bytes(self.bytes()).expect("parse the int8 blob");
        let mut arena =
            AlignedBytes::zeroed(quant_arena_bytes(model.config(), size.w, size.h, true));
        let mut m =
            QuantMatcher::new(&model, arena.as_mut_slice(), size.w, size.h).expect("int8 matcher");
        f(&mut m)
    }
}

/// One matched pair: (keyframe, frame, matches).
type Pair = (u32, u32, Vec<Bits>);

/// The host's run of the firmware's loop, and the re-key threshold that it chose.
///
/// The stream is frame 0, two views of the same scene (1, 2), another scene (3) and a view of
/// it (4). The threshold is taken from the data, halfway between frame 3's match count and the
/// smaller of frames 1 and 2 (so that a regenerated blob does not silently stop re-keying), and
/// the premise, that the other scene gives fewer matches, is checked. Then, as the firmware:
/// frame 0 is the keyframe, each next frame is matched to the keyframe (`match_pair(key,
/// frame)`, the reference that the firmware's keyframe mode must equal), and a frame with
/// fewer matches than the threshold becomes the keyframe.
fn host_loop(host: &Host, size: Size, frames: &[Vec<u8>]) -> (usize, Vec<Pair>) {
    host_loop_with_faults(host, size, frames, |_| false)
}

/// [`host_loop`] on a stream in which the frames that `dropped` names never reach the matcher,
/// as the firmware drops a frame whose capture failed. The threshold comes from frames 0..=3
/// as in [`host_loop`] (they must be the committed stream's). Then, as the firmware: a dropped
/// frame is skipped (after [`REKEY_AFTER_FAULTS`] in a row the keyframe is dropped); while there
/// is no keyframe the next good frame becomes it; otherwise the frame is matched to the
/// keyframe and becomes the keyframe when it gives fewer matches than the threshold. Frames
/// keep their stream index.
fn host_loop_with_faults(
    host: &Host,
    size: Size,
    frames: &[Vec<u8>],
    dropped: impl Fn(usize) -> bool,
) -> (usize, Vec<Pair>) {
    host.with_matcher(size, |m| {
        let mut out = vec![Match::default(); m.max_matches()];
        let mut memo = std::collections::HashMap::new();
        let mut pair = |k: usize, i: usize| -> Vec<Bits> {
            memo.entry((k, i))
                .or_insert_with(|| {
                    let (a, b) = (
                        Frame::new(&frames[k], size.w, size.h),
                        Frame::new(&frames[i], size.w, size.h),
                    );
                    host_refined(m, &a, &b, &mut out, &RefineParams::ON_TARGET)
                        .iter()
                        .map(bits)
                        .collect::<Vec<_>>()
                })
                .clone()
        };
        let first: Vec<usize> = (1..=3).map(|i| pair(0, i).len()).collect();
        let same = first[0].min(first[1]);
        let other = first[2];
        assert!(
            other + 2 <= same,
            "the other scene (frame 3) must give fewer matches than the same scene: {} {} {other}",
            first[0],
            first[1]
        );
        let threshold = other + 1 + (same - other - 1) / 2;
        let mut key: Option<usize> = None;
        let mut in_a_row = 0;
        let mut pairs = Vec::new();
        for i in 0..frames.len() {
            if dropped(i) {
                in_a_row += 1;
                if in_a_row >= REKEY_AFTER_FAULTS {
                    key = None;
                }
                continue;
            }
            in_a_row = 0;
            let Some(k) = key else {
                key = Some(i);
                continue;
            };
            let matches = pair(k, i);
            let short = matches.len() < threshold;
            pairs.push((k as u32, i as u32, matches));
            if short {
                key = Some(i);
            }
        }
        (threshold, pairs)
    })
}

/// What `sure match` does to one pair at the matcher's size (refinement on, `--filter
/// final`), in sure-core's pieces: `match_pair` with the network's filter off, the default
/// refinement on the two frames, the filter on the final uncertainties with the model's
/// quantiles. The firmware's refined keyframe mode must give these bits. With a budget
/// (`params.max_matches`) the skipped matches are dropped before the filter, as both do.
fn host_refined<'o>(
    m: &mut QuantMatcher<'_, '_>,
    a: &Frame<'_>,
    b: &Frame<'_>,
    out: &'o mut [Match],
    params: &RefineParams,
) -> &'o [Match] {
    let (qa, qe) = model_quantiles(m);
    m.set_quantiles(1.0, 1.0).expect("quantiles");
    let n = m.match_pair(a, b, out).expect("host match_pair");
    m.set_quantiles(qa, qe).expect("quantiles");
    refine_matches(a, b, &mut out[..n], params).expect("refine");
    let n = sure_core::refine::drop_skipped(&mut out[..n]);
    let mut scratch = vec![0.0f32; n];
    let kept = filter_matches(&mut out[..n], qa, qe, &mut scratch).expect("filter");
    &out[..kept]
}

/// The quantiles the matcher filters with (the model's: the tests never change them).
fn model_quantiles(m: &QuantMatcher<'_, '_>) -> (f64, f64) {
    m.quantiles()
}

#[test]
fn keyframe_mode_equals_match_pair() {
    let host = Host::load();
    let size = QQVGA;
    let frames = frames(size);
    let (threshold, reference) = host_loop(&host, size, &frames);
    let params = RefineParams::ON_TARGET;
    let keyed = host.with_matcher(size, |m| {
        let mut out = vec![Match::default(); m.max_matches()];
        let mut plain = vec![Match::default(); m.max_matches()];
        let frame = |i: usize| Frame::new(&frames[i], size.w, size.h);
        // Before any keyframe: a clear error, not a panic.
        assert_eq!(
            m.match_to_keyframe(&frame(1), &mut out),
            Err(sure_core::Error::NoKeyframe)
        );
        assert_eq!(
            m.match_to_keyframe_refined_in_arena(&frame(1), &params, &mut ())
                .map(|r| r.0.len()),
            Err(sure_core::Error::NoKeyframe)
        );
        m.set_keyframe(&frame(0)).expect("set_keyframe");
        let mut key = 0;
        let mut pairs = Vec::new();
        for i in 1..frames.len() {
            // The network's own matches (the paper's filter): match_pair's bits.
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
                    Stage::CoarseAttention,
                    Stage::CoarseMatching,
                    Stage::EvidentialHead,
                    Stage::Filter,
                    Stage::Done
                ]
            );
            let n = m
                .match_pair(&frame(key as usize), &frame(i), &mut plain)
                .expect("match_pair");
            assert!(
                plain[..n].iter().map(bits).collect::<Vec<_>>() == got,
                "frame {i}: keyframe mode differs from match_pair"
            );
            // match_pair reused the keyframe's storage.
            m.set_keyframe(&frame(key as usize)).expect("set_keyframe");
            if i == 1 {
                // The copying variant gives the same matches (once: debug builds are slow).
                let n = m
                    .match_to_keyframe(&frame(i), &mut out)
                    .expect("match_to_keyframe");
                assert_eq!(out[..n].iter().map(bits).collect::<Vec<_>>(), got);
            }
            // The refined output, what the firmware writes.
            let mut stages = Vec::new();
            let (refined, stats) = m
                .match_to_keyframe_refined_in_arena(&frame(i), &params, &mut |s: Stage| {
                    stages.push(s)
                })
                .expect("refined keyframe mode");
            let refined: Vec<Bits> = refined.iter().map(bits).collect();
            assert_eq!(
                stages,
                [
                    Stage::Backbone,
                    Stage::Fusion,
                    Stage::CoarseAttention,
                    Stage::CoarseMatching,
                    Stage::EvidentialHead,
                    Stage::Refine,
                    Stage::Filter,
                    Stage::Done
                ]
            );
            assert!(stats.refined > 0, "frame {i}: nothing refined: {stats:?}");
            let short = refined.len() < threshold;
            pairs.push((key, i as u32, refined));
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
            "frame {}: refined keyframe mode differs from match_pair + refine + filter",
            k.1
        );
    }
    // The committed stream exercises the re-key: frame 3 is another scene.
    let keys: Vec<u32> = reference.iter().map(|p| p.0).collect();
    assert_eq!(keys, [0, 0, 0, 3], "match counts: {:?}", counts(&reference));
}

/// The bridge to the command line: `sure match`'s engine (`run_pair`, default refinement,
/// `--filter final`) on two frames of the stream at their own size gives the bits of
/// [`host_refined`], the reference of the firmware.
#[test]
fn host_reference_is_what_sure_match_outputs() {
    use sure_host::engine::{self, FilterMode};
    use sure_host::image_io::{GrayInput, InputSize};
    let size = QQVGA;
    let frames = frames(size);
    let host = Host::load();
    let reference: Vec<Bits> = host.with_matcher(size, |m| {
        let mut out = vec![Match::default(); m.max_matches()];
        let (a, b) = (
            Frame::new(&frames[0], size.w, size.h),
            Frame::new(&frames[1], size.w, size.h),
        );
        host_refined(m, &a, &b, &mut out, &RefineParams::ON_TARGET)
            .iter()
            .map(bits)
            .collect()
    });
    let model = engine::load_model(Some(&model_path())).expect("load the model");
    let input = InputSize {
        width: size.w as u32,
        height: size.h as u32,
    };
    let mut matcher = engine::open_matcher(&model, input).expect("open the matcher");
    let gray = |i: usize| GrayInput {
        path: format!("frame{i}").into(),
        gray: image::GrayImage::from_raw(size.w as u32, size.h as u32, frames[i].clone())
            .expect("frame"),
        notes: Vec::new(),
    };
    let r = engine::run_pair(
        &mut *matcher,
        &gray(0),
        &gray(1),
        Some(&RefineParams::ON_TARGET),
        FilterMode::Final,
    )
    .expect("run_pair");
    let got: Vec<Bits> = r.matches.iter().map(bits).collect();
    assert!(!got.is_empty());
    assert!(
        got == reference,
        "sure match's engine differs from the firmware's reference"
    );
}

fn counts(pairs: &[Pair]) -> Vec<usize> {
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

/// One results file of the firmware: (key, frame, matches), through the shared reader
/// (`sure_tests::firmware::read_results`, which also checks the homography block's length).
fn read_results(path: &Path) -> Pair {
    let r = sure_tests::firmware::read_results(path);
    (r.key, r.frame, r.matches)
}

/// Static RAM of `elf` as `scripts/size-report.sh` counts it (`.data` + `.bss` + `.uninit`).
fn static_ram(elf: &Path) -> usize {
    let out = Command::new(repo_root().join("scripts/size-report.sh"))
        .arg(elf)
        .output()
        .expect("run scripts/size-report.sh");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find(|l| l.starts_with("matcher: flash"))
        .unwrap_or_else(|| panic!("no `matcher: flash` line in the size report:\n{text}"));
    let ram = line
        .split(", RAM ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok());
    ram.unwrap_or_else(|| panic!("no static RAM in {line:?}"))
}

/// `ram = BYTES` of budgets/firmware.toml (or of the file `SIZE_BUDGET` names, as for
/// scripts/size-report.sh).
fn ram_budget() -> usize {
    let path = std::env::var_os("SIZE_BUDGET")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("budgets/firmware.toml"));
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    // `ram` of the [matcher] section (as scripts/size-report.sh reads it).
    let mut section = String::new();
    text.lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .find_map(|l| {
            if let Some(name) = l.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
                section = name.trim().to_string();
                return None;
            }
            let (k, v) = l.split_once('=')?;
            (section == "matcher" && k.trim() == "ram").then(|| v.trim().parse().ok())?
        })
        .unwrap_or_else(|| {
            panic!(
                "no integer `ram = BYTES` in [matcher] of {}",
                path.display()
            )
        })
}

/// The whole RAM the firmware used fits the budget: static RAM (from the ELF) plus the deeper
/// of the two stack peaks it measured by painting (construction of the matcher, the loop).
/// The size report alone checks only the static part.
fn ram_fits_the_budget(elf: &Path, log: &str) {
    let num = |key: &str| -> usize {
        field(log, "ram: arena=", key)
            .parse()
            .unwrap_or_else(|_| panic!("ram: {key}= is not a number"))
    };
    let (arena, frames) = (num("arena"), num("frames"));
    let (setup, looped) = (num("stack_peak_setup"), num("stack_peak_loop"));
    let statics = static_ram(elf);
    let budget = ram_budget();
    let total = statics + setup.max(looped);
    println!(
        "ram: static {statics} B (arena {arena} + frames {frames} + {} other), stack peak \
         set-up {setup} B / loop {looped} B; static + deepest stack {total} B of {budget} B \
         ({:.1} %)",
        statics.saturating_sub(arena + frames),
        100.0 * total as f64 / budget as f64
    );
    assert!(
        arena + frames <= statics,
        "the arena and frames ({}) must be part of the static RAM ({statics})",
        arena + frames
    );
    assert!(
        setup > 0 && looped > 0,
        "stack peaks must be measured: {setup} {looped}"
    );
    assert!(
        total <= budget,
        "RAM over budget: static {statics} B + stack peak {} B (set-up {setup}, loop {looped}) \
         = {total} B > {budget} B (`ram` of the budget file)",
        setup.max(looped)
    );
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
    line[start..]
        .split_whitespace()
        .next()
        .unwrap_or("")
        .trim_end_matches(',')
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn firmware_matches_are_bit_identical_to_the_host() {
    let elf = matcher_elf();
    let root = repo_root();
    // The host side first: it picks the re-key threshold that the firmware gets.
    let host = Host::load();
    let frames = frames(QVGA);
    let (threshold, expected) = host_loop(&host, QVGA, &frames);
    println!(
        "host: match counts {:?}, re-key threshold {threshold}",
        counts(&expected)
    );
    let out_dir = std::env::temp_dir().join(format!("sure-firmware-match-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).expect("create the results directory");
    let frames_path = frames_path(QVGA);
    let t0 = std::time::Instant::now();
    let out = Command::new("timeout")
        .arg("--kill-after=5")
        .arg(RUN_TIMEOUT_S.to_string())
        .arg(root.join("firmware-example/qemu-run.sh"))
        .arg(&elf)
        .arg(&frames_path)
        .arg(&out_dir)
        .arg(threshold.to_string())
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

    // The firmware embedded the blob that the host uses, and got the threshold.
    let fnv = format!("{:#010x}", fnv1a(host.bytes()));
    assert_eq!(
        field(&log, "matcher: model", "fnv"),
        fnv,
        "the firmware embeds another blob than {} (set SURE_MODEL for both)",
        model_path().display()
    );

    assert_eq!(
        field(&log, "matcher: model", "min_matches"),
        threshold.to_string()
    );
    // The robot's default refinement budget, and on frame 1 (852 matches before it) it binds.
    let budget = RefineParams::ON_TARGET.max_matches as usize;
    assert_eq!(
        field(&log, "matcher: model", "refine_max"),
        budget.to_string()
    );
    let count = |key: &str| -> usize { field(&log, "refine frame=1:", key).parse().expect(key) };
    let tried: usize = ["refined", "flat", "border", "diverged"]
        .map(count)
        .iter()
        .sum();
    assert_eq!(
        tried, budget,
        "refine frame=1: the matches the refinement ran on"
    );
    assert!(count("skipped") > 0, "the budget must bind on frame 1");
    assert!(
        log.contains("frame 320x240"),
        "the firmware was built for another SURE_FRAME"
    );
    let mut got = Vec::new();
    for i in 1..frames.len() {
        got.push(read_results(&out_dir.join(format!("frame_{i:03}.bin"))));
    }
    assert_eq!(got.len(), expected.len());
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
        // The on-target homography (weighted f32 RANSAC on the output matches) is the host's
        // f32 fit of the same matches, bit for bit.
        let path = out_dir.join(format!("frame_{:03}.bin", e.1));
        let block = sure_tests::firmware::read_results(&path).homography;
        let ms: Vec<Match> = e.2.iter().map(sure_tests::firmware::from_bits).collect();
        let want = sure_tests::firmware::host_homography_block(&ms, true, 320, 240);
        assert_eq!(
            block[0], 0,
            "frame {}: the firmware fitted no homography",
            e.1
        );
        assert_eq!(
            block, want,
            "frame {}: homography block (status, inliers, iterations, H bits)",
            e.1
        );
        let hmark = format!("homography frame={} key={}:", e.1, e.0);
        assert_eq!(field(&log, &hmark, "inliers"), block[1].to_string());
        assert_eq!(field(&log, &hmark, "iterations"), block[2].to_string());
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    assert_eq!(
        got.iter().map(|p| p.0).collect::<Vec<_>>(),
        [0, 0, 0, 3],
        "the stream re-keys at frame 3"
    );
    assert!(
        log.contains("keyframe: frame=3 (match count below threshold)"),
        "{log}"
    );

    ram_fits_the_budget(&elf, &log);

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
        "refine",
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
    instructions_within_bounds(&log, host.bytes());
}

/// The committed upper bounds of `budgets/instructions.toml` (`key = value` lines; `model_fnv`
/// names the blob they were measured with).
fn instruction_bounds() -> (u32, Vec<(String, u64)>) {
    let path = repo_root().join("budgets/instructions.toml");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let mut fnv = None;
    let mut bounds = Vec::new();
    for l in text
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
    {
        let Some((k, v)) = l.split_once('=') else {
            continue;
        };
        let (k, v) = (k.trim(), v.trim());
        if k == "model_fnv" {
            let hex = v.trim_start_matches("0x");
            fnv = Some(u32::from_str_radix(hex, 16).expect("model_fnv is hex"));
        } else {
            bounds.push((k.to_string(), v.parse().expect("a bound is an integer")));
        }
    }
    (fnv.expect("model_fnv in budgets/instructions.toml"), bounds)
}

/// Frame 1's stages and pair cost no more than the committed bounds (when the firmware embeds
/// the model they were measured with).
fn instructions_within_bounds(log: &str, blob: &[u8]) {
    let (fnv, bounds) = instruction_bounds();
    assert!(
        bounds.len() >= 9,
        "budgets/instructions.toml: every stage, the pair and the homography fit"
    );
    if fnv1a(blob) != fnv {
        println!(
            "instruction bounds not applied: they were measured with the blob {fnv:#010x}, this \
             run embeds {:#010x}",
            fnv1a(blob)
        );
        return;
    }
    let mut over = Vec::new();
    for (stage, bound) in &bounds {
        if stage == "pose" {
            continue; // needs intrinsics: firmware_pose checks it on the rendered pose stream
        }
        let got: u64 = if stage == "pair" {
            field(log, "pair key=0 frame=1:", "insns")
                .parse()
                .expect("insns")
        } else if stage == "homography" {
            field(log, "homography frame=1 key=0:", "insns")
                .parse()
                .expect("homography insns")
        } else {
            field(log, &format!("stage match frame=1 {stage}:"), "insns")
                .parse()
                .expect("stage insns")
        };
        println!("instructions frame 1 {stage}: {got} (bound {bound})");
        if got > *bound {
            over.push(format!("{stage}: {got} > {bound}"));
        }
    }
    assert!(
        over.is_empty(),
        "slower than budgets/instructions.toml allows: {}",
        over.join(", ")
    );
    stage_table_is_the_measurement(log);
}

/// docs/FIRMWARE.md's stage table (*Instructions per stage*): its last column is this tree, so
/// each of its figures is within 1 % of what frame 1 measures now (a compiler's drift passes, a
/// step that the table does not show fails).
fn stage_table_is_the_measurement(log: &str) {
    let path = repo_root().join("docs/FIRMWARE.md");
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let table: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("| stage | before |"))
        .skip(2)
        .take_while(|l| l.starts_with('|'))
        .collect();
    let mut stale = Vec::new();
    let mut seen = 0;
    for row in table {
        let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
        let stage = cells[0].trim_matches('*');
        let Some(doc) = cells
            .last()
            .and_then(|c| c.trim_matches('*').replace(',', "").parse::<u64>().ok())
        else {
            continue;
        };
        let key = if stage == "pair" {
            "pair key=0 frame=1:".to_string()
        } else if stage.starts_with("keyframe") {
            continue; // frame 0's cost, logged as the keyframe's stages
        } else {
            format!("stage match frame=1 {stage}:")
        };
        let got: u64 = field(log, &key, "insns").parse().expect("insns");
        seen += 1;
        if got.abs_diff(doc) * 100 > got {
            stale.push(format!(
                "{stage}: the table says {doc}, frame 1 measures {got}"
            ));
        }
    }
    assert!(
        seen >= 8,
        "docs/FIRMWARE.md's stage table: {seen} stages found"
    );
    assert!(
        stale.is_empty(),
        "docs/FIRMWARE.md's stage table is stale (update its last column): {}",
        stale.join("; ")
    );
}

/// Refining every match (`refine=all` on the matcher, `sure match`'s default; the robot's
/// default is the budget of [`RefineParams::ON_TARGET`], which
/// `firmware_matches_are_bit_identical_to_the_host` holds): the host's bits too, and on frame 1
/// (852 matches) more than the budget refines.
#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn refining_every_match_is_bit_identical_to_the_host() {
    let elf = matcher_elf();
    let root = repo_root();
    let host = Host::load();
    let frames = frames(QVGA);
    let params = RefineParams::DEFAULT;
    // Every frame against frame 0 (MIN_MATCHES 0: no re-key).
    let expected: Vec<Vec<Bits>> = host.with_matcher(QVGA, |m| {
        let mut out = vec![Match::default(); m.max_matches()];
        let key = Frame::new(&frames[0], QVGA.w, QVGA.h);
        (1..frames.len())
            .map(|i| {
                let f = Frame::new(&frames[i], QVGA.w, QVGA.h);
                host_refined(m, &key, &f, &mut out, &params)
                    .iter()
                    .map(bits)
                    .collect()
            })
            .collect()
    });
    let out_dir = std::env::temp_dir().join(format!("sure-firmware-all-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).expect("create the results directory");
    let out = Command::new("timeout")
        .arg("--kill-after=5")
        .arg(RUN_TIMEOUT_S.to_string())
        .arg(root.join("firmware-example/qemu-run.sh"))
        .arg(&elf)
        .arg(frames_path(QVGA))
        .arg(&out_dir)
        .arg("0")
        .arg("refine=all")
        .current_dir(root.join("firmware-example"))
        .output()
        .expect("run timeout + firmware-example/qemu-run.sh");
    let log = String::from_utf8_lossy(&out.stdout).into_owned();
    println!(
        "--- qemu-run.sh matcher refine=all: {}\n{log}{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "the firmware must exit with success"
    );
    assert_eq!(field(&log, "matcher: model", "refine_max"), "0");
    for (i, e) in (1..frames.len()).zip(&expected) {
        let got = read_results(&out_dir.join(format!("frame_{i:03}.bin")));
        assert_eq!((got.0, got.1), (0, i as u32), "keyframe of frame {i}");
        assert_eq!(got.2.len(), e.len(), "frame {i}: match count");
        assert!(got.2 == *e, "frame {i}: the matches differ in their bits");
    }
    let marker = "refine frame=1:";
    let count = |key: &str| -> usize { field(&log, marker, key).parse().expect(key) };
    let tried = ["refined", "flat", "border", "diverged"]
        .map(count)
        .iter()
        .sum::<usize>();
    assert_eq!(count("skipped"), 0, "{marker} nothing skipped");
    assert!(
        tried > RefineParams::ON_TARGET.max_matches as usize,
        "{marker} frame 1 has more matches than the robot's budget: {tried}"
    );
    let _ = std::fs::remove_dir_all(&out_dir);
}

/// `f` (a `size` frame) moved by `(dx, dy)` pixels, the border replicated: a camera drifting,
/// as the committed stream's warps (an integer shift needs no interpolation).
fn shifted(f: &[u8], size: Size, dx: isize, dy: isize) -> Vec<u8> {
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let mut out = Vec::with_capacity(f.len());
    for y in 0..size.h as isize {
        let sy = clamp(y - dy, size.h);
        for x in 0..size.w as isize {
            out.push(f[sy * size.w + clamp(x - dx, size.w)]);
        }
    }
    out
}

/// The fault test's stream: the committed frames, then the same frames again shifted by
/// 1, 2, 3 pixels right and down, until [`FAULT_STREAM_FRAMES`] frames. The first frames are
/// the committed ones, so the re-key threshold is the one of [`host_loop`].
fn fault_stream(committed: &[Vec<u8>], size: Size) -> Vec<Vec<u8>> {
    (0..FAULT_STREAM_FRAMES)
        .map(|i| {
            let (round, f) = (i / committed.len(), &committed[i % committed.len()]);
            match round {
                0 => f.clone(),
                r => shifted(f, size, r as isize, r as isize),
            }
        })
        .collect()
}

/// The fault class of capture `i` under `faults=FAULT_PERIOD` (`FaultPlan::Every`), if any.
fn fault_of(i: usize) -> Option<&'static str> {
    (i + 1)
        .is_multiple_of(FAULT_PERIOD)
        .then(|| FAULT_CLASSES[(i / FAULT_PERIOD) % FAULT_CLASSES.len()])
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn firmware_survives_capture_faults() {
    let elf = matcher_elf();
    let root = repo_root();
    let host = Host::load();
    let stream = fault_stream(&frames(QVGA), QVGA);
    let dropped: Vec<usize> = (0..stream.len())
        .filter(|&i| fault_of(i).is_some())
        .collect();
    assert_eq!(dropped, [2, 5, 8, 11, 14, 17]);
    let (threshold, expected) =
        host_loop_with_faults(&host, QVGA, &stream, |i| fault_of(i).is_some());
    let host_rekeys = expected.windows(2).filter(|w| w[0].0 != w[1].0).count();
    println!(
        "host: frames {} dropped {dropped:?}, pairs {:?}, match counts {:?}, threshold {threshold}, \
         {host_rekeys} re-keys",
        stream.len(),
        expected.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>(),
        counts(&expected)
    );

    let work = std::env::temp_dir().join(format!("sure-firmware-faults-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    let out_dir = work.join("out");
    std::fs::create_dir_all(&out_dir).expect("create the results directory");
    let frames_path = work.join("frames_320x240_x20.raw");
    std::fs::write(&frames_path, stream.concat()).expect("write the 20-frame stream");
    let t0 = std::time::Instant::now();
    let out = Command::new("timeout")
        .arg("--kill-after=5")
        .arg(FAULT_RUN_TIMEOUT_S.to_string())
        .arg(root.join("firmware-example/qemu-run.sh"))
        .arg(&elf)
        .arg(&frames_path)
        .arg(&out_dir)
        .arg(threshold.to_string())
        .arg(format!("faults={FAULT_PERIOD}"))
        .current_dir(root.join("firmware-example"))
        .output()
        .expect("run timeout + firmware-example/qemu-run.sh");
    let log = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!(
        "--- qemu-run.sh matcher faults={FAULT_PERIOD} ({:.1} s): {}\n{log}{stderr}",
        t0.elapsed().as_secs_f64(),
        out.status
    );
    assert_ne!(
        out.status.code(),
        Some(124),
        "QEMU ran past {FAULT_RUN_TIMEOUT_S} s"
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "capture faults must not make the firmware fail"
    );
    assert_eq!(
        field(&log, "matcher: model", "fnv"),
        format!("{:#010x}", fnv1a(host.bytes())),
        "the firmware embeds another blob than {}",
        model_path().display()
    );
    assert_eq!(
        field(&log, "matcher: model", "min_matches"),
        threshold.to_string()
    );
    assert!(
        log.contains("frame 320x240"),
        "the firmware was built for another SURE_FRAME"
    );
    assert!(
        log.contains(&format!("camera: {} whole frames", stream.len())),
        "the firmware read another stream"
    );

    // Each injected fault is logged once, with its frame and class, and no other.
    let fault_lines: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("fault: frame="))
        .collect();
    assert_eq!(fault_lines.len(), dropped.len(), "{fault_lines:#?}");
    for &i in &dropped {
        let kind = fault_of(i).expect("a dropped frame");
        assert_eq!(
            field(&log, &format!("fault: frame={i} "), "kind"),
            kind,
            "the fault of capture {i}"
        );
    }
    let count = |key: &str| -> u32 {
        field(&log, "faults: total=", key)
            .parse()
            .unwrap_or_else(|_| panic!("faults: {key}= is not a number"))
    };
    assert_eq!(count("total"), dropped.len() as u32);
    assert_eq!(count("injected"), dropped.len() as u32);
    for kind in FAULT_CLASSES {
        let n = dropped
            .iter()
            .filter(|&&i| fault_of(i) == Some(kind))
            .count();
        assert_eq!(count(kind), n as u32, "faults of class {kind}");
    }
    assert_eq!(
        count("keys_dropped"),
        0,
        "no {REKEY_AFTER_FAULTS} faults in a row"
    );

    // Every good frame's results file holds the host's bits, and a dropped frame has none.
    let mut written: Vec<String> = std::fs::read_dir(&out_dir)
        .expect("read the results directory")
        .map(|e| {
            e.expect("a directory entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    written.sort();
    let want: Vec<String> = expected
        .iter()
        .map(|p| format!("frame_{:03}.bin", p.1))
        .collect();
    assert_eq!(written, want, "results files");
    for e in &expected {
        let g = read_results(&out_dir.join(format!("frame_{:03}.bin", e.1)));
        assert_eq!((g.0, g.1), (e.0, e.1), "keyframe of frame {}", e.1);
        assert!(!e.2.is_empty(), "frame {}: the host found no matches", e.1);
        assert_eq!(g.2.len(), e.2.len(), "frame {}: match count", e.1);
        let differ = g.2.iter().zip(&e.2).filter(|(a, b)| a != b).count();
        assert_eq!(
            differ, 0,
            "frame {}: {differ} matches differ in their bits",
            e.1
        );
        let marker = format!("pair key={} frame={}:", e.0, e.1);
        assert_eq!(field(&log, &marker, "matches"), e.2.len().to_string());
    }
    let _ = std::fs::remove_dir_all(&work);

    // The totals: pairs and re-keys as on the host, faults and captures as planned.
    let done = log
        .lines()
        .find(|l| l.contains("done: "))
        .unwrap_or_else(|| panic!("no done: line in:\n{log}"));
    let head = format!(
        "done: {} pairs, {host_rekeys} re-keys, {} faults in {} captures,",
        expected.len(),
        dropped.len(),
        stream.len()
    );
    assert!(done.contains(&head), "{done:?} should contain {head:?}");
    assert!(
        host_rekeys >= 2,
        "the stream re-keys: {:?}",
        counts(&expected)
    );
    println!(
        "faults: {} dropped of {} captures, {} pairs, {host_rekeys} re-keys, QEMU {:.1} s",
        dropped.len(),
        stream.len(),
        expected.len(),
        t0.elapsed().as_secs_f64()
    );

    ram_fits_the_budget(&elf, &log);
}
