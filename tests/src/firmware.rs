//! Helpers of the firmware tests (`tests/tests/firmware_*.rs`): the matcher image (finding or
//! building its ELF, running it under QEMU, reading its results files and its defmt log), and
//! the accuracy figures of a pair's matches against a known homography, computed as `sure eval
//! hpatches` computes them.
//!
//! The QEMU side needs `qemu-system-arm`, `arm-none-eabi-readelf`, `defmt-print` and the cross
//! toolchain (`scripts/cross-build.sh`); [`matcher_elf`] fails with the install command when one
//! is missing. Everything else here is plain host code.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use sure_core::refine::{RefineParams, Refinement};
use sure_core::Match;
use sure_host::engine::{self, FilterMode, PairMatcher};
use sure_host::geometry::{self, Mat3, RansacParams};
use sure_host::hpatches::{EvalConfig, TOP_K};
use sure_host::image_io::GrayInput;

use crate::root;

/// Frame size of the default firmware build (`SURE_FRAME` unset): QVGA.
pub const QVGA: (usize, usize) = (320, 240);

/// The held-out val stream (`tests/examples/make_val_stream.rs` writes it): five 320x240 8-bit
/// gray frames back to back.
pub const VAL_STREAM: &str = "tests/data/firmware/val_320x240.raw";
/// The true homographies of [`VAL_STREAM`], frame 0 to frame k (k = 1..4), in its pixels.
pub const VAL_HOMOGRAPHIES: &str = "tests/data/firmware/val_320x240_homographies.txt";
/// The host's figures on [`VAL_STREAM`], as the last real run measured them.
pub const VAL_EXPECTED: &str = "tests/data/firmware/val_320x240_expected.txt";

/// The environment variable that names an already built matcher ELF (skips the build).
pub const MATCHER_ELF_ENV: &str = "SURE_FIRMWARE_MATCHER_ELF";

/// The blob that the firmware embeds: `SURE_MODEL` (relative to `firmware-example/`, as its
/// build.rs reads it) or the shipped model `models/sure-tiny-int8.sure`.
pub fn model_path() -> PathBuf {
    let fw = root().join("firmware-example");
    match std::env::var_os("SURE_MODEL") {
        Some(p) => fw.join(p),
        None => fw.join("../models/sure-tiny-int8.sure"),
    }
}

/// FNV-1a (32 bit) of `bytes`: the hash that the firmware logs of its embedded blob (`fnv=`).
pub fn fnv1a(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0x811c_9dc5u32, |h, &b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
}

/// A match as the firmware writes it: the bit patterns of a.x, a.y, b.x, b.y, confidence,
/// aleatoric, epistemic, then the refinement code.
pub type Bits = [u32; 8];

/// The [`Bits`] of a match.
pub fn bits(m: &Match) -> Bits {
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

/// The match whose [`Bits`] these are (the inverse of [`bits`]; the results file does not
/// carry the network's own u, which come back NaN).
pub fn from_bits(b: &Bits) -> Match {
    Match {
        a: [f32::from_bits(b[0]), f32::from_bits(b[1])],
        b: [f32::from_bits(b[2]), f32::from_bits(b[3])],
        confidence: f32::from_bits(b[4]),
        aleatoric: f32::from_bits(b[5]),
        epistemic: f32::from_bits(b[6]),
        refine: Refinement(b[7]),
        net_aleatoric: f32::NAN,
        net_epistemic: f32::NAN,
    }
}

/// One results file of the matcher image (`OUT_DIR/frame_NNN.bin`).
#[derive(Clone, Debug)]
pub struct Results {
    /// Stream index of the keyframe the frame was matched to.
    pub key: u32,
    /// Stream index of the frame.
    pub frame: u32,
    /// The matches, in the firmware's order.
    pub matches: Vec<Bits>,
    /// The homography block: status (0 fitted, 1 not run, 2 + error variant), inliers,
    /// iterations, the bits of H row-major.
    pub homography: [u32; 12],
    /// The pose block: status (0 fitted, 1 not run, 2 + error code), inliers, in front,
    /// iterations, the bits of R (row-major) and t.
    pub pose: [u32; 16],
}

/// The matches as the firmware's homography fit reads them (`sure_match_loop::MatchPoints`):
/// A points to B points, weighted by `1 / (u_a + u_e)` when `weighted`. Restated here on
/// purpose, not shared: the loop crate links only into firmware (its logs need a defmt
/// logger), and this is the host's independent statement of the contract that
/// `firmware_match` holds the firmware to, bit for bit.
struct MatchPoints<'m> {
    matches: &'m [Match],
    weighted: bool,
}

impl sure_geometry::homography::Correspondences<f32> for MatchPoints<'_> {
    fn len(&self) -> usize {
        self.matches.len()
    }
    fn src(&self, i: usize) -> [f32; 2] {
        self.matches[i].a
    }
    fn dst(&self, i: usize) -> [f32; 2] {
        self.matches[i].b
    }
    fn weight(&self, i: usize) -> f32 {
        weight(&self.matches[i], self.weighted)
    }
}

/// `sure_match_loop::MAX_POSE_MATCHES`: the most matches the firmware's pose fit reads.
pub const POSE_FIT_MATCHES: usize = 320;

/// The matches as the firmware's pose fit reads them (`sure_match_loop::SpreadMatches`): at
/// most `limit`, correspondence `i` being match `i n / limit` of the `n` when there are more.
struct SpreadMatches<'m> {
    matches: &'m [Match],
    weighted: bool,
    limit: usize,
}

impl SpreadMatches<'_> {
    fn at(&self, i: usize) -> &Match {
        let n = self.matches.len();
        if n <= self.limit {
            &self.matches[i]
        } else {
            &self.matches[i * n / self.limit]
        }
    }
}

impl sure_geometry::homography::Correspondences<f32> for SpreadMatches<'_> {
    fn len(&self) -> usize {
        self.matches.len().min(self.limit)
    }
    fn src(&self, i: usize) -> [f32; 2] {
        self.at(i).a
    }
    fn dst(&self, i: usize) -> [f32; 2] {
        self.at(i).b
    }
    fn weight(&self, i: usize) -> f32 {
        weight(self.at(i), self.weighted)
    }
}

fn weight(m: &Match, weighted: bool) -> f32 {
    use sure_geometry::homography as hg;
    if weighted {
        hg::inverse_variance_weight(m.aleatoric + m.epistemic, hg::MATCH_VARIANCE_FLOOR)
    } else {
        1.0
    }
}

/// The homography block the firmware writes for `matches` of a `width x height` frame pair,
/// computed here in f32 with the firmware's settings (`sure_match_loop::HomographyConfig::new`:
/// threshold `max(1, 3 S / 480)` px, seed 0, at most 500 hypotheses, the crate's defaults
/// otherwise).
pub fn host_homography_block(
    matches: &[Match],
    weighted: bool,
    width: usize,
    height: usize,
) -> [u32; 12] {
    use sure_geometry::homography as hg;
    let s = width.min(height) as f32;
    let params = hg::RansacParams {
        threshold: (3.0 * s / 480.0).max(1.0),
        seed: 0,
        max_iterations: 500,
        ..hg::RansacParams::default()
    };
    let c = MatchPoints { matches, weighted };
    let mut block = [0u32; 12];
    match hg::ransac(&c, &params, None) {
        Ok(fit) => {
            block[1] = fit.n_inliers as u32;
            block[2] = fit.iterations as u32;
            for (o, v) in block[3..].iter_mut().zip(fit.h.iter().flatten()) {
                *o = v.to_bits();
            }
        }
        Err(e) => block[0] = 2 + e.code(),
    }
    block
}

/// The pose block the firmware writes for `matches` with the camera `k` (`[fx, fy, cx, cy]`,
/// centres at integers), computed here in f32 with the firmware's settings
/// (`sure_match_loop::PoseConfig::new`: 0.5 px over the focal length, seed 0, at most 300
/// hypotheses, 100 for the planar start's homography, 10 LM steps, at most
/// [`POSE_FIT_MATCHES`] matches spread evenly, the matches' coordinates shifted by half a
/// pixel to the camera's convention):
/// status (0 fitted, 2 + error code), inliers, in front, iterations, R bits, t bits.
pub fn host_pose_block(matches: &[Match], weighted: bool, k: [f32; 4]) -> [u32; 16] {
    use sure_geometry::pose;
    let ki = pose::Intrinsics::new(k[0], k[1], k[2], k[3]).expect("valid intrinsics");
    let params = pose::PoseParams {
        threshold: pose::threshold_from_pixels(0.5, &ki, &ki),
        seed: 0,
        max_iterations: 300,
        planar_iterations: 100,
        lm_iterations: 10,
        ..pose::PoseParams::default()
    };
    let shifted = ki.for_half_pixel_centres();
    let c = SpreadMatches {
        matches,
        weighted,
        limit: POSE_FIT_MATCHES,
    };
    let mut block = [0u32; 16];
    match pose::ransac(&pose::Calibrated::new(&c, shifted, shifted), &params, None) {
        Ok(p) => {
            block[1] = p.n_inliers as u32;
            block[2] = p.n_in_front as u32;
            block[3] = p.iterations as u32;
            for (o, v) in block[4..]
                .iter_mut()
                .zip(p.r.iter().flatten().chain(p.t.iter()))
            {
                *o = v.to_bits();
            }
        }
        Err(e) => block[0] = 2 + e.code(),
    }
    block
}

/// The rotation and translation of a fitted pose block (`None` unless its status is 0).
pub fn pose_of_block(b: &[u32; 16]) -> Option<([[f32; 3]; 3], [f32; 3])> {
    (b[0] == 0).then(|| {
        let f = |i: usize| f32::from_bits(b[4 + i]);
        (
            [[f(0), f(1), f(2)], [f(3), f(4), f(5)], [f(6), f(7), f(8)]],
            [f(9), f(10), f(11)],
        )
    })
}

/// Reads a results file: magic `SUREFWM4`, u32 LE key, frame and count, then `count` x 8 u32
/// LE ([`Bits`]), then the 12 u32 LE of the homography block and the 16 of the pose block.
/// Panics with the path on a malformed file.
pub fn read_results(path: &Path) -> Results {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        b.len() >= 20 && &b[..8] == b"SUREFWM4",
        "{}: bad header",
        path.display()
    );
    let word = |o: usize| u32::from_le_bytes(b[o..o + 4].try_into().expect("4 bytes"));
    let (key, frame, n) = (word(8), word(12), word(16) as usize);
    assert_eq!(b.len(), 20 + 32 * n + 48 + 64, "{}: length", path.display());
    let matches = (0..n)
        .map(|k| std::array::from_fn(|f| word(20 + 32 * k + 4 * f)))
        .collect();
    let homography = std::array::from_fn(|f| word(20 + 32 * n + 4 * f));
    let pose = std::array::from_fn(|f| word(20 + 32 * n + 48 + 4 * f));
    Results {
        key,
        frame,
        matches,
        homography,
        pose,
    }
}

/// Reads a stream of `w x h` 8-bit gray frames stored back to back (the firmware's frame file).
pub fn read_frames(path: &Path, w: usize, h: usize) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let n = w * h;
    assert!(
        !bytes.is_empty() && bytes.len().is_multiple_of(n),
        "{} is not whole {w}x{h} frames",
        path.display()
    );
    bytes.chunks(n).map(<[u8]>::to_vec).collect()
}

/// Fails, with the install command and `skip` (how to run the test), when `tool` is not on
/// the `PATH`.
pub fn require_tool(tool: &str, install: &str, skip: &str) {
    let found = Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {tool}"))
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    assert!(
        found,
        "`{tool}` is not installed (install: {install}); {skip}"
    );
}

/// The matcher ELF: checks the QEMU tools, then returns `SURE_FIRMWARE_MATCHER_ELF` when it is
/// set, otherwise builds the firmware with `scripts/cross-build.sh --firmware-only` at its
/// default 320x240 (`SURE_FRAME` cleared; incremental, so the test never runs a stale ELF) and
/// returns `firmware-example/target/thumbv7em-none-eabihf/release/matcher`. `skip` says how to
/// run the test (in the message of a missing tool).
pub fn matcher_elf(skip: &str) -> PathBuf {
    require_tool(
        "qemu-system-arm",
        "apt-get install --no-install-recommends qemu-system-arm",
        skip,
    );
    require_tool(
        "arm-none-eabi-readelf",
        "apt-get install --no-install-recommends binutils-arm-none-eabi",
        skip,
    );
    require_tool(
        "defmt-print",
        "cargo install defmt-print --version 1.2.0 --locked",
        skip,
    );
    if let Some(elf) = std::env::var_os(MATCHER_ELF_ENV) {
        let elf = PathBuf::from(elf);
        assert!(
            elf.is_file(),
            "{MATCHER_ELF_ENV}={} is not a file",
            elf.display()
        );
        return elf;
    }
    let root = root();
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

/// What one QEMU run of an image gave.
#[derive(Clone, Debug)]
pub struct QemuRun {
    /// Exit status of `timeout` + `qemu-run.sh` (the firmware's semihosting exit status;
    /// 124 when it ran past the limit; `None` when killed by a signal).
    pub code: Option<i32>,
    /// The decoded defmt log (stdout).
    pub log: String,
    /// QEMU's and the decoder's stderr.
    pub stderr: String,
    /// Wall-clock seconds of the run.
    pub seconds: f64,
}

/// Runs `elf` under QEMU (`firmware-example/qemu-run.sh ELF ARGS...`, from
/// `firmware-example/`), killed after `timeout_s` seconds (`timeout --kill-after=5`).
pub fn run_qemu<S: AsRef<OsStr>>(elf: &Path, args: &[S], timeout_s: u32) -> QemuRun {
    let root = root();
    let t0 = Instant::now();
    let out = Command::new("timeout")
        .arg("--kill-after=5")
        .arg(timeout_s.to_string())
        .arg(root.join("firmware-example/qemu-run.sh"))
        .arg(elf)
        .args(args)
        .current_dir(root.join("firmware-example"))
        .output()
        .expect("run timeout + firmware-example/qemu-run.sh");
    QemuRun {
        code: out.status.code(),
        log: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        seconds: t0.elapsed().as_secs_f64(),
    }
}

/// The value after `key=` (up to the next space or comma) on the first log line containing
/// `marker`; panics with the log when there is no such line or key.
pub fn field<'l>(log: &'l str, marker: &str, key: &str) -> &'l str {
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
        .split(|c: char| c.is_whitespace() || c == ',')
        .next()
        .unwrap_or("")
}

/// Reads a homographies file: `#` comments, and one line `frame K: h00 h01 h02 h10 ... h22`
/// per frame (row-major, mapping pixels of the keyframe to frame K). Returns `(K, H)` in file
/// order.
pub fn read_homographies(path: &Path) -> Vec<(usize, Mat3)> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let bad = || -> ! { panic!("{}: bad line {l:?}", path.display()) };
            let (head, rest) = l.split_once(':').unwrap_or_else(|| bad());
            let k: usize = head
                .strip_prefix("frame ")
                .and_then(|k| k.trim().parse().ok())
                .unwrap_or_else(|| bad());
            let v: Vec<f64> = rest
                .split_whitespace()
                .map(|t| t.parse().unwrap_or_else(|_| bad()))
                .collect();
            if v.len() != 9 {
                bad();
            }
            (
                k,
                [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]],
            )
        })
        .collect()
}

/// Writes `h` as [`read_homographies`] reads it (nine numbers that read back to the same bits).
pub fn homography_line(k: usize, h: &Mat3) -> String {
    let nums: Vec<String> = h.iter().flatten().map(|v| format!("{v:e}")).collect();
    format!("frame {k}: {}", nums.join(" "))
}

/// The shorter side of the model input at which the val stream was made and is scored: the
/// 640x480 val images at `sure eval hpatches --short-side 240`, i.e. 320x240.
pub const EVAL_SHORT_SIDE: u32 = 240;

/// The settings of `sure eval hpatches` with its defaults at [`EVAL_SHORT_SIDE`] (top 1000
/// matches by confidence, RANSAC seed 0, the protocol's threshold `max(1, 3 S / 480)` = 1.5 px).
pub fn eval_config() -> EvalConfig {
    EvalConfig {
        short_side: EVAL_SHORT_SIDE,
        top_k: TOP_K,
        seed: 0,
        max_sequences: None,
        refine: "affine".to_string(),
        dump_dir: None,
        weights: sure_host::hpatches::Weighting::None,
    }
}

/// The accuracy of one pair's matches against its true homography.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Figures {
    /// Matches scored (the top [`TOP_K`] by confidence, as `sure eval hpatches` keeps).
    pub matches: usize,
    /// RANSAC inliers of the fitted homography (0 when none was found).
    pub inliers: usize,
    /// Median end-point error `|b - H a|` over the scored matches, in pixels of the frames.
    pub median_epe: f64,
    /// Share of the scored matches with an end-point error of at most 1 px.
    pub within_1px: f64,
    /// Mean corner error of the homography fitted on the host by RANSAC, in pixels of the
    /// frames; infinite when no homography was found.
    pub corner_error: f64,
}

/// The [`Figures`] of `matches` (pixels of two `width x height` frames, centres at `i + 0.5`)
/// against `h_gt` (the same pixels), as `sure eval hpatches` scores a pair whose images already
/// have the model's input size: the matches sorted by confidence and the top [`TOP_K`] kept;
/// the end-point error `|b - H_gt a|` of each; a homography fitted to them by the protocol's
/// seeded RANSAC ([`eval_config`]); its corner error against `h_gt` at the frame size
/// (`geometry::corner_error`). A pair without matches has infinite median EPE.
pub fn figures(matches: &[Match], h_gt: &Mat3, width: usize, height: usize) -> Figures {
    let cfg = eval_config();
    let mut kept = matches.to_vec();
    kept.sort_by(|x, y| y.confidence.total_cmp(&x.confidence));
    kept.truncate(cfg.top_k);
    let src: Vec<[f64; 2]> = kept
        .iter()
        .map(|m| [f64::from(m.a[0]), f64::from(m.a[1])])
        .collect();
    let dst: Vec<[f64; 2]> = kept
        .iter()
        .map(|m| [f64::from(m.b[0]), f64::from(m.b[1])])
        .collect();
    let params = RansacParams {
        threshold: cfg.ransac_threshold(),
        seed: cfg.seed,
        ..RansacParams::default()
    };
    let (inliers, corner_error) = match geometry::ransac_homography(&src, &dst, &params) {
        Some(r) => (
            r.n_inliers(),
            geometry::corner_error(h_gt, &r.h, width, height),
        ),
        None => (0, f64::INFINITY),
    };
    let mut epe: Vec<f64> = src
        .iter()
        .zip(&dst)
        .map(|(a, b)| {
            geometry::apply(h_gt, *a).map_or(f64::INFINITY, |g| (g[0] - b[0]).hypot(g[1] - b[1]))
        })
        .collect();
    let within = epe.iter().filter(|&&e| e <= 1.0).count();
    epe.sort_by(f64::total_cmp);
    let n = epe.len();
    let median_epe = match n {
        0 => f64::INFINITY,
        _ if n % 2 == 1 => epe[n / 2],
        _ => (epe[n / 2 - 1] + epe[n / 2]) / 2.0,
    };
    Figures {
        matches: n,
        inliers,
        median_epe,
        within_1px: if n == 0 {
            0.0
        } else {
            within as f64 / n as f64
        },
        corner_error,
    }
}

/// The host reference of the firmware's matches on one pair of `width x height` frames:
/// `sure match`'s engine (`engine::run_pair`) on frames already at the matcher's size, with
/// the refinement (`refine = Some(&RefineParams::ON_TARGET)`, the firmware's output, `sure
/// match --refine-max-matches 400`; `--filter final`) or without (`None`: the network's matches as the firmware's `refine=off`
/// gives them, the paper's pipeline: `--filter network` and the head's own u, which
/// `sure match --refine none` keeps as `network_*` beside its output u). Returns sure-core
/// matches.
pub fn host_matches(
    matcher: &mut dyn PairMatcher,
    a: &[u8],
    b: &[u8],
    width: usize,
    height: usize,
    refine: Option<&RefineParams>,
) -> Vec<Match> {
    let gray = |name: &str, px: &[u8]| GrayInput {
        path: name.into(),
        gray: image::GrayImage::from_raw(width as u32, height as u32, px.to_vec())
            .expect("a whole frame"),
        notes: Vec::new(),
    };
    let filter = if refine.is_some() {
        FilterMode::Final
    } else {
        FilterMode::Network
    };
    let r =
        engine::run_pair(matcher, &gray("a", a), &gray("b", b), refine, filter).expect("run_pair");
    r.matches
        .iter()
        .map(|m| {
            let mut c = *m;
            if refine.is_none() {
                (c.aleatoric, c.epistemic) = (m.net_aleatoric, m.net_epistemic);
            }
            c
        })
        .collect()
}

/// The two modes of the host reference, as the expected-figures file names them.
pub const MODES: [&str; 2] = ["refined", "network"];

/// One line of the expected-figures file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpectedLine {
    /// Index into [`MODES`].
    pub mode: usize,
    /// Frame k of the stream (matched to frame 0).
    pub frame: usize,
    /// The figures.
    pub figures: Figures,
}

/// The column header of the expected-figures file.
pub const EXPECTED_COLUMNS: &str =
    "# mode frame matches inliers median_epe_px within_1px corner_error_px";

/// One line of the expected-figures file (see [`EXPECTED_COLUMNS`]).
pub fn expected_line(mode: usize, frame: usize, f: &Figures) -> String {
    format!(
        "{} {frame} {} {} {:.4} {:.4} {:.4}",
        MODES[mode], f.matches, f.inliers, f.median_epe, f.within_1px, f.corner_error
    )
}

/// Reads the expected-figures file: `#` comments and [`expected_line`]s.
pub fn read_expected(path: &Path) -> Vec<ExpectedLine> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let bad = || -> ! { panic!("{}: bad line {l:?}", path.display()) };
            let w: Vec<&str> = l.split_whitespace().collect();
            if w.len() != 7 {
                bad();
            }
            let mode = MODES
                .iter()
                .position(|&m| m == w[0])
                .unwrap_or_else(|| bad());
            let int = |s: &str| -> usize { s.parse().unwrap_or_else(|_| bad()) };
            let num = |s: &str| -> f64 { s.parse().unwrap_or_else(|_| bad()) };
            ExpectedLine {
                mode,
                frame: int(w[1]),
                figures: Figures {
                    matches: int(w[2]),
                    inliers: int(w[3]),
                    median_epe: num(w[4]),
                    within_1px: num(w[5]),
                    corner_error: num(w[6]),
                },
            }
        })
        .collect()
}
