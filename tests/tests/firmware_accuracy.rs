//! Accuracy of the int8 matcher on held-out val images with known homographies, on the host
//! and in the firmware under QEMU (issue 14, item 4).
//!
//! The stream `tests/data/firmware/val_320x240.raw` is five 320x240 frames of one sequence of
//! the held-out val split (`data/hpatches-val`, made by `tools/data.py`), resized as `sure eval
//! hpatches --short-side 240` resizes them, and `val_320x240_homographies.txt` holds the true
//! homography from frame 0 to each frame k = 1..4 in those pixels. Both are committed, so no test
//! needs `data/`; `tests/examples/make_val_stream.rs` wrote them (its doc names the sequence
//! and why).
//!
//! Per pair (frame 0, frame k) the figures are (`sure_tests::firmware::figures`, the conventions
//! of `sure eval hpatches`): the match count, the median end-point error `|b - H a|` in px, the
//! share of matches within 1 px, and the corner error of the homography fitted by the protocol's
//! RANSAC (1.5 px, seed 0) on the host.
//!
//! * `host_figures_on_val_stream` (always runs) computes them for the host reference of the
//!   firmware, `engine::run_pair` with the shipped model, the firmware's refinement
//!   (`RefineParams::ON_TARGET`) and `--filter final` (and, for the report, the network's matches without refinement, `--filter network`
//!   with the head's u, as the firmware's `refine=off` gives them), prints a table,
//!   and checks them against `val_320x240_expected.txt` within [`TOLERANCE`] and against the
//!   absolute floors of [`check_floors`].
//! * `firmware_accuracy_on_val_stream` (`#[ignore]`d: QEMU, `defmt-print` and the cross
//!   toolchain) runs the `matcher` image on the stream with `MIN_MATCHES = 0` (frames 1..4 all
//!   matched to frame 0), reads its results files, and checks that the firmware's matches are
//!   the host reference's bits and that its figures equal the host's within the same tolerance
//!   (each drifted figure is named). Run it with
//!
//! ```sh
//! cargo test -p sure-tests --release --test firmware_accuracy -- --ignored --nocapture
//! ```
//!
//! (`scripts/test.sh` runs every `tests/tests/firmware_*.rs` that way).
//! `SURE_FIRMWARE_MATCHER_ELF=path` runs an already built ELF; `SURE_MODEL` names another blob
//! for both sides (the expected figures are the shipped model's).
//!
//! After a change that moves the figures on purpose, rewrite the expected file from a real run
//! with `cargo run -p sure-tests --release --example make_val_stream -- --expected-only`.

use sure_core::refine::{RefineParams, Refinement};
use sure_core::Match;
use sure_host::engine::{self, PairMatcher};
use sure_host::geometry::Mat3;
use sure_host::image_io::InputSize;
use sure_tests::firmware::{self, Bits, ExpectedLine, Figures, MODES, QVGA};

const SKIP: &str = "SKIPPED: needs qemu-system-arm, defmt-print and the thumbv7em cross \
                    toolchain; run scripts/test.sh or `cargo test -p sure-tests --release \
                    --test firmware_accuracy -- --ignored`";

/// A healthy QEMU run (one keyframe and four refined QVGA pairs, 5.5 G instructions) takes about
/// 20 s; slow CI machines get more than 10x.
const RUN_TIMEOUT_S: u32 = 300;

/// How far a figure may move from the committed expectation (host) or from the host's figure
/// (firmware) before the test fails. Not zero, so that a harmless change (a different rounding
/// in the refinement, one match more or less) does not need a new expected file, but far below
/// what separates the refined matches from the network's (median EPE 0.05-0.15 px against
/// 1.0-1.6 px, corner error 0.05-0.15 px against 0.4-1.9 px on this stream).
#[derive(Clone, Copy, Debug)]
struct Tolerance {
    /// Match count: this share of the expected count, at least [`Tolerance::matches_min`].
    matches_rel: f64,
    matches_min: usize,
    /// Median end-point error, px.
    median_epe: f64,
    /// Share within 1 px.
    within_1px: f64,
    /// Corner error, px.
    corner_error: f64,
}

const TOLERANCE: Tolerance = Tolerance {
    matches_rel: 0.03,
    matches_min: 5,
    median_epe: 0.05,
    within_1px: 0.02,
    corner_error: 0.25,
};

/// The figures that moved from `want` by more than [`TOLERANCE`], each in words.
fn drift(what: &str, got: &Figures, want: &Figures) -> Vec<String> {
    let t = TOLERANCE;
    let mut out = Vec::new();
    let max_d = (want.matches as f64 * t.matches_rel).max(t.matches_min as f64);
    if (got.matches as f64 - want.matches as f64).abs() > max_d {
        out.push(format!(
            "{what}: match count {} vs {} (tolerance {max_d:.0})",
            got.matches, want.matches
        ));
    }
    let mut num = |name: &str, g: f64, w: f64, tol: f64| {
        // Both infinite (no homography) is no drift.
        if !(g == w || (g - w).abs() <= tol) {
            out.push(format!("{what}: {name} {g:.4} vs {w:.4} (tolerance {tol})"));
        }
    };
    num(
        "median EPE px",
        got.median_epe,
        want.median_epe,
        t.median_epe,
    );
    num(
        "share within 1 px",
        got.within_1px,
        want.within_1px,
        t.within_1px,
    );
    num(
        "corner error px",
        got.corner_error,
        want.corner_error,
        t.corner_error,
    );
    out
}

/// Absolute floors of the refined figures, per pair, from the first real run (the expected
/// file) with a margin of about 2x: median EPE at most 0.3 px (measured 0.053-0.148), at least
/// 85 % within 1 px (89.1-100 %), corner error at most 0.5 px (0.051-0.147), and the
/// refinement at least halves the network's median EPE (measured: 11-19x smaller). The counts
/// are held against the robot's refinement budget (`RefineParams::ON_TARGET`, 400 matches,
/// which caps the output): at least 85 % of it out and 80 % of it within 1 px (measured
/// 366-379 and 340-379; 504-783 matches before the budget, when the floor was 400 of each).
/// They hold whatever the expected file says, so a re-blessed regression is still caught.
fn check_floors(k: usize, refined: &Figures, network: &Figures) -> Vec<String> {
    let mut out = Vec::new();
    let mut check = |ok: bool, msg: String| {
        if !ok {
            out.push(format!("frame {k}: {msg}"));
        }
    };
    check(
        refined.median_epe <= 0.3,
        format!(
            "refined median EPE {:.4} px above the floor 0.3 px",
            refined.median_epe
        ),
    );
    check(
        refined.within_1px >= 0.85,
        format!(
            "refined share within 1 px {:.4} below the floor 0.85",
            refined.within_1px
        ),
    );
    // A lower coarse threshold trades the share for more matches (docs/MODEL.md, "Coarse
    // threshold": at 0.02 frame 4 had 82 % of 595 within 1 px against 89 % of 504): the count
    // of good matches has its own floor.
    let budget = RefineParams::ON_TARGET.max_matches as f64;
    let good = refined.within_1px * refined.matches as f64;
    check(
        good >= 0.8 * budget,
        format!(
            "{good:.0} refined matches within 1 px, below the floor {:.0}",
            0.8 * budget
        ),
    );
    check(
        refined.corner_error <= 0.5,
        format!(
            "refined corner error {:.4} px above the floor 0.5 px",
            refined.corner_error
        ),
    );
    check(
        refined.matches as f64 >= 0.85 * budget,
        format!(
            "{} refined matches, below the floor {:.0}",
            refined.matches,
            0.85 * budget
        ),
    );
    check(
        refined.median_epe <= 0.5 * network.median_epe,
        format!(
            "the refinement no longer halves the median EPE: {:.4} px refined vs {:.4} px network",
            refined.median_epe, network.median_epe
        ),
    );
    out
}

/// The committed val stream and its true homographies `(k, H_0k)`.
fn val_stream() -> (Vec<Vec<u8>>, Vec<(usize, Mat3)>) {
    let root = sure_tests::root();
    let frames = firmware::read_frames(&root.join(firmware::VAL_STREAM), QVGA.0, QVGA.1);
    let hs = firmware::read_homographies(&root.join(firmware::VAL_HOMOGRAPHIES));
    assert_eq!(frames.len(), 5, "{}: 5 frames", firmware::VAL_STREAM);
    assert_eq!(
        hs.iter().map(|h| h.0).collect::<Vec<_>>(),
        [1, 2, 3, 4],
        "{}: frames 1..4",
        firmware::VAL_HOMOGRAPHIES
    );
    (frames, hs)
}

/// The host reference on each pair (frame 0, frame k): per k, the refined matches (what the
/// firmware must output) and the network's.
struct HostRun {
    k: usize,
    h: Mat3,
    refined: Vec<Match>,
    network: Vec<Match>,
}

impl HostRun {
    fn figures(&self, mode: usize) -> Figures {
        let m = if mode == 0 {
            &self.refined
        } else {
            &self.network
        };
        firmware::figures(m, &self.h, QVGA.0, QVGA.1)
    }
}

fn host_runs(frames: &[Vec<u8>], hs: &[(usize, Mat3)]) -> Vec<HostRun> {
    let model = engine::load_model(Some(&firmware::model_path())).expect("load the model");
    let input = InputSize::new(QVGA.0 as u32, QVGA.1 as u32).expect("QVGA");
    let mut matcher = engine::open_matcher(&model, input).expect("open the matcher");
    let m: &mut dyn PairMatcher = &mut *matcher;
    let params = RefineParams::ON_TARGET;
    hs.iter()
        .map(|&(k, h)| HostRun {
            k,
            h,
            refined: firmware::host_matches(
                m,
                &frames[0],
                &frames[k],
                QVGA.0,
                QVGA.1,
                Some(&params),
            ),
            network: firmware::host_matches(m, &frames[0], &frames[k], QVGA.0, QVGA.1, None),
        })
        .collect()
}

fn expected() -> Vec<ExpectedLine> {
    firmware::read_expected(&sure_tests::root().join(firmware::VAL_EXPECTED))
}

fn expected_of(lines: &[ExpectedLine], mode: usize, k: usize) -> Figures {
    lines
        .iter()
        .find(|l| l.mode == mode && l.frame == k)
        .unwrap_or_else(|| panic!("{}: no line {} {k}", firmware::VAL_EXPECTED, MODES[mode]))
        .figures
}

fn row(label: &str, k: usize, f: &Figures) -> String {
    format!(
        "{label:<16} {k:>5} {:>7} {:>7} {:>10.4} {:>9.4} {:>10.4}",
        f.matches, f.inliers, f.median_epe, f.within_1px, f.corner_error
    )
}

fn header() -> String {
    format!(
        "{:<16} {:>5} {:>7} {:>7} {:>10} {:>9} {:>10}",
        "figures", "frame", "matches", "inliers", "medEPE px", "<=1px", "corner px"
    )
}

/// Checks the host's figures against the expected file and the floors; returns the failures.
fn host_failures(runs: &[HostRun], exp: &[ExpectedLine]) -> Vec<String> {
    let mut failures = Vec::new();
    for r in runs {
        let (refined, network) = (r.figures(0), r.figures(1));
        for (mode, got) in [(0, &refined), (1, &network)] {
            let what = format!("host {} frame {}", MODES[mode], r.k);
            failures.extend(drift(&what, got, &expected_of(exp, mode, r.k)));
        }
        failures.extend(check_floors(r.k, &refined, &network));
    }
    failures
}

#[test]
fn host_figures_on_val_stream() {
    let (frames, hs) = val_stream();
    let runs = host_runs(&frames, &hs);
    let exp = expected();
    println!("{}", header());
    for (mode, name) in MODES.iter().enumerate() {
        for r in &runs {
            let label = format!("host {name}");
            println!("{}", row(&label, r.k, &r.figures(mode)));
            println!("{}", row("  expected", r.k, &expected_of(&exp, mode, r.k)));
        }
    }
    // The refined output is refined: most matches moved by the refinement.
    for r in &runs {
        let moved = r
            .refined
            .iter()
            .filter(|m| m.refine == Refinement::REFINED)
            .count();
        assert!(
            2 * moved > r.refined.len(),
            "frame {}: only {moved} of {} matches refined",
            r.k,
            r.refined.len()
        );
    }
    let failures = host_failures(&runs, &exp);
    assert!(
        failures.is_empty(),
        "the host's figures on the val stream drifted:\n  {}\n(after an intended change: \
         cargo run -p sure-tests --release --example make_val_stream -- --expected-only)",
        failures.join("\n  ")
    );
}

/// Refinement codes and their counts, for a message.
fn refine_codes(matches: &[Bits]) -> String {
    let mut counts = std::collections::BTreeMap::new();
    for m in matches {
        *counts.entry(m[7]).or_insert(0usize) += 1;
    }
    counts
        .iter()
        .map(|(&c, n)| format!("{} {n}", Refinement(c).name()))
        .collect::<Vec<_>>()
        .join(", ")
}

#[test]
#[ignore = "SKIPPED: needs qemu-system-arm, defmt-print and the cross toolchain; run scripts/test.sh"]
fn firmware_accuracy_on_val_stream() {
    let elf = firmware::matcher_elf(SKIP);
    let root = sure_tests::root();
    let (frames, hs) = val_stream();
    let runs = host_runs(&frames, &hs);
    let blob = std::fs::read(firmware::model_path()).expect("read the model");

    let out_dir =
        std::env::temp_dir().join(format!("sure-firmware-accuracy-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    std::fs::create_dir_all(&out_dir).expect("create the results directory");
    let stream = root.join(firmware::VAL_STREAM);
    let run = firmware::run_qemu(
        &elf,
        &[stream.as_os_str(), out_dir.as_os_str(), "0".as_ref()],
        RUN_TIMEOUT_S,
    );
    println!(
        "--- qemu-run.sh matcher {} {} 0 ({:.1} s): exit {:?}\n{}{}",
        firmware::VAL_STREAM,
        out_dir.display(),
        run.seconds,
        run.code,
        run.log,
        run.stderr
    );
    assert_ne!(run.code, Some(124), "QEMU ran past {RUN_TIMEOUT_S} s");
    assert_eq!(run.code, Some(0), "the firmware must exit with success");
    assert_eq!(
        firmware::field(&run.log, "matcher: model", "fnv"),
        format!("{:#010x}", firmware::fnv1a(&blob)),
        "the firmware embeds another blob than {} (set SURE_MODEL for both)",
        firmware::model_path().display()
    );
    assert_eq!(
        firmware::field(&run.log, "matcher: model", "min_matches"),
        "0"
    );
    assert!(
        run.log.contains("frame 320x240"),
        "the firmware was built for another SURE_FRAME"
    );
    assert!(
        run.log.contains("camera: 5 whole frames"),
        "the firmware read another stream"
    );

    let mut written: Vec<String> = std::fs::read_dir(&out_dir)
        .expect("read the results directory")
        .map(|e| {
            e.expect("an entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    written.sort();
    assert_eq!(
        written,
        [
            "frame_001.bin",
            "frame_002.bin",
            "frame_003.bin",
            "frame_004.bin"
        ],
        "results files (MIN_MATCHES = 0: one per frame, never a re-key)"
    );
    let got: Vec<firmware::Results> = runs
        .iter()
        .map(|r| firmware::read_results(&out_dir.join(format!("frame_{:03}.bin", r.k))))
        .collect();
    let _ = std::fs::remove_dir_all(&out_dir);

    // The table: the firmware's figures beside the host's.
    let mut failures = Vec::new();
    println!("{}", header());
    for (r, g) in runs.iter().zip(&got) {
        assert_eq!(
            (g.key, g.frame),
            (0, r.k as u32),
            "frame_{:03}.bin: keyframe and frame",
            r.k
        );
        let fw: Vec<Match> = g.matches.iter().map(firmware::from_bits).collect();
        let fw_fig = firmware::figures(&fw, &r.h, QVGA.0, QVGA.1);
        let (refined, network) = (r.figures(0), r.figures(1));
        println!("{}", row("firmware", r.k, &fw_fig));
        println!("{}", row("  host refined", r.k, &refined));
        println!("{}", row("  host network", r.k, &network));

        // (a) bit identity with the host reference.
        let want: Vec<Bits> = r.refined.iter().map(firmware::bits).collect();
        if g.matches != want {
            let differ = g.matches.iter().zip(&want).filter(|(a, b)| a != b).count();
            let net: Vec<Bits> = r.network.iter().map(firmware::bits).collect();
            let hint = if g.matches == net {
                " (they are the host's unrefined network matches: the firmware does not \
                 refine)"
            } else {
                ""
            };
            failures.push(format!(
                "frame {}: the firmware's matches are not the host reference's bits: {} vs {} \
                 matches, {differ} of the common ones differ; refinement codes firmware [{}], \
                 host [{}]{hint}",
                r.k,
                g.matches.len(),
                want.len(),
                refine_codes(&g.matches),
                refine_codes(&want)
            ));
        }
        // The log agrees with the file.
        let logged = firmware::field(&run.log, &format!("pair key=0 frame={}:", r.k), "matches");
        if logged != g.matches.len().to_string() {
            failures.push(format!(
                "frame {}: the log says matches={logged}, the file holds {}",
                r.k,
                g.matches.len()
            ));
        }
        // (b) the figures equal the host's.
        failures.extend(drift(&format!("firmware frame {}", r.k), &fw_fig, &refined));
    }
    // The network's own matches on target (`refine=off`): the bits of the host's unrefined
    // run, and its figures beside them.
    std::fs::create_dir_all(&out_dir).expect("create the results directory");
    let run_net = firmware::run_qemu(
        &elf,
        &[
            stream.as_os_str(),
            out_dir.as_os_str(),
            "0".as_ref(),
            "refine=off".as_ref(),
        ],
        RUN_TIMEOUT_S,
    );
    assert_eq!(
        run_net.code,
        Some(0),
        "the firmware with refine=off must exit with success:\n{}{}",
        run_net.log,
        run_net.stderr
    );
    assert_eq!(
        firmware::field(&run_net.log, "matcher: model", "refine"),
        "false"
    );
    println!("{}", header());
    for r in &runs {
        let g = firmware::read_results(&out_dir.join(format!("frame_{:03}.bin", r.k)));
        let fw: Vec<Match> = g.matches.iter().map(firmware::from_bits).collect();
        let fw_fig = firmware::figures(&fw, &r.h, QVGA.0, QVGA.1);
        println!("{}", row("firmware network", r.k, &fw_fig));
        let want: Vec<Bits> = r.network.iter().map(firmware::bits).collect();
        if (g.key, g.frame) != (0, r.k as u32) || g.matches != want {
            failures.push(format!(
                "frame {}: with refine=off the firmware's matches are not the host's network \
                 matches ({} vs {})",
                r.k,
                g.matches.len(),
                want.len()
            ));
        }
        failures.extend(drift(
            &format!("firmware network frame {}", r.k),
            &fw_fig,
            &r.figures(1),
        ));
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    // The host side itself (as the host test checks it), so a failure here is told apart.
    let host = host_failures(&runs, &expected());
    if !host.is_empty() {
        failures.push(format!(
            "(the host's own figures also drifted from {}: {})",
            firmware::VAL_EXPECTED,
            host.join("; ")
        ));
    }
    assert!(
        failures.is_empty(),
        "the firmware's accuracy on the val stream differs from the host's:\n  {}",
        failures.join("\n  ")
    );
}
