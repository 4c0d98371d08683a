//! The relative-pose benchmark as LoFTR, E-LoFTR and the SURE paper report it (MegaDepth-1500,
//! ScanNet-1500): pose AUC@5/10/20 degrees from calibrated matches.
//!
//! **Layouts read** (the pairs file is found in `ROOT` or given with `--pairs`):
//! * glue-factory's MegaDepth-1500 (`pairs_calibrated.txt`, 32 columns per line): `name0
//!   name1 K0[9] K1[9] R[9] t[3]`; `tools/data.py pose` writes the project's rendered set in
//!   this layout;
//! * SuperGlue's pairs with ground truth (ScanNet-1500's `scannet_test_pairs_with_gt.txt`, 38
//!   columns): `name0 name1 rot0 rot1 K0[9] K1[9] T_0to1[16]`; the EXIF rotations must be 0.
//!
//! LoFTR's own MegaDepth-1500 release (`megadepth_test_1500_scene_info/*.npz`) stores its pairs
//! as pickled NumPy objects, which only Python reads; glue-factory's text file lists the same
//! 1,500 pairs.
//!
//! Matrices are row-major; `[R | t]` maps camera 0's frame to camera 1's (`X1 = R X0 + t`).
//! Images are looked up as `ROOT/images/NAME`, then `ROOT/NAME`. The intrinsics are taken
//! with pixel centres at integer coordinates (OpenCV's convention, that of ScanNet and of the
//! rendered set; sure's coordinates put them at `i + 0.5` and are shifted by half a pixel
//! before the calibration; MegaDepth's COLMAP intrinsics put them at `i + 0.5` as well, a
//! difference of half a pixel, inside the 0.5 px threshold).
//!
//! **Protocol**, per pair:
//! 1. both images are resized to the input size that gives image 0's shorter side `S` (as in
//!    `sure eval hpatches`), matched, and the matches mapped back to original pixels;
//! 2. the relative pose is estimated by `sure_geometry::pose::ransac` (f64, seeded) with the
//!    paper's threshold, 0.5 px over the mean focal length of the original images, on all
//!    matches;
//! 3. the error is `max(rotation error, translation-direction error)` in degrees (LoFTR's
//!    `relative_pose_error`, the translation angle folded to `[0, 90]`); a pair with fewer than
//!    eight matches or no pose counts as a failure (infinite error);
//! 4. over all pairs: AUC of that error at 5, 10 and 20 degrees, the matching precision
//!    (share of matches within `5e-4` of their ground-truth epipolar lines, symmetric epipolar
//!    distance in normalised coordinates, as LoFTR reports), matches and inliers per pair.
//!
//! Matches can also come from files (`--matches DIR`, one `x0 y0 x1 y1` line per match in
//! original pixels with centres at `i + 0.5`, file name [`match_file_name`]), so that another
//! method (SIFT through `tools/compare_pose.py`) goes through this same estimator and metric.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use sure_geometry::homography::Slices;
use sure_geometry::pose::{self, Calibrated, Intrinsics, PoseParams};

use crate::engine::{Match, PairResult};
use crate::geometry::{self, Mat3};
use crate::hpatches::{read_small_text, PairRunner, Weighting};
use crate::image_io::{self, GrayInput, InputSize};

/// AUC thresholds, degrees.
pub const AUC_THRESHOLDS_DEG: [f64; 3] = [5.0, 10.0, 20.0];
/// The paper's RANSAC threshold, pixels of the original images.
pub const THRESHOLD_PX: f64 = 0.5;
/// Most RANSAC hypotheses by default: the eight-point sample needs `log(0.001) / log(1 -
/// p^8)` of them at inlier ratio `p`, 1,765 at `p = 0.5` (the rendered set's sure matches at
/// 0.5 px have `p` from 0.07 to 0.95; at 1,000 the AUC@5 of `tests/data/pose-mini` was 44.0,
/// at 10,000 73.1, the same as OpenCV's five-point `findEssentialMat` on the same matches).
pub const MAX_ITERATIONS: usize = 10_000;
/// LoFTR's matching-precision threshold on the symmetric epipolar distance (normalised).
pub const PRECISION_THRESHOLD: f64 = 5e-4;
/// Largest pairs file read.
pub const MAX_PAIRS_BYTES: u64 = 16 * 1024 * 1024;
/// Pairs-file names tried in `ROOT` when `--pairs` is not given.
pub const PAIRS_FILES: [&str; 3] = [
    "pairs_calibrated.txt",
    "scannet_test_pairs_with_gt.txt",
    "pairs_with_gt.txt",
];

/// One calibrated pair with its ground-truth relative pose.
#[derive(Clone, Debug, Serialize)]
pub struct PosePair {
    /// Names as in the pairs file.
    pub name0: String,
    /// Second image's name.
    pub name1: String,
    /// Resolved image paths.
    #[serde(skip)]
    pub image0: PathBuf,
    /// Second image's path.
    #[serde(skip)]
    pub image1: PathBuf,
    /// Camera matrices.
    pub k0: Mat3,
    /// Second camera matrix.
    pub k1: Mat3,
    /// Rotation camera 0 -> camera 1.
    pub r: Mat3,
    /// Translation camera 0 -> camera 1.
    pub t: [f64; 3],
}

fn mat3(v: &[f64]) -> Mat3 {
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

fn resolve(root: &Path, name: &str) -> Option<PathBuf> {
    [root.join("images").join(name), root.join(name)]
        .into_iter()
        .find(|p| p.is_file())
}

/// Reads the pairs of `root` (or of `pairs`, names relative to `root`). Errors name the line.
pub fn read_pairs(root: &Path, pairs: Option<&Path>) -> Result<Vec<PosePair>> {
    if !root.is_dir() {
        bail!(
            "pose data folder '{}' does not exist or is not a folder",
            root.display()
        );
    }
    let file = match pairs {
        Some(p) => p.to_path_buf(),
        None => PAIRS_FILES
            .iter()
            .map(|n| root.join(n))
            .find(|p| p.is_file())
            .with_context(|| {
                format!(
                    "no pairs file in '{}' (looked for {}); give one with --pairs",
                    root.display(),
                    PAIRS_FILES.join(", ")
                )
            })?,
    };
    let text = read_small_text(&file, "pairs file", MAX_PAIRS_BYTES)?;
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = || format!("'{}' line {}", file.display(), ln + 1);
        let cols: Vec<&str> = line.split_whitespace().collect();
        let nums = |from: usize| -> Result<Vec<f64>> {
            cols[from..]
                .iter()
                .map(|c| {
                    c.parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .with_context(|| format!("{}: '{c}' is not a finite number", at()))
                })
                .collect()
        };
        let (k0, k1, r, t) = match cols.len() {
            32 => {
                let v = nums(2)?;
                (mat3(&v[0..9]), mat3(&v[9..18]), mat3(&v[18..27]), [v[27], v[28], v[29]])
            }
            38 => {
                let v = nums(2)?;
                if v[0] != 0.0 || v[1] != 0.0 {
                    bail!("{}: EXIF rotations {} {} are not supported (only 0)", at(), v[0], v[1]);
                }
                let m = &v[20..36];
                (
                    mat3(&v[2..11]),
                    mat3(&v[11..20]),
                    [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]],
                    [m[3], m[7], m[11]],
                )
            }
            n => bail!(
                "{}: {n} columns; expected 32 (name0 name1 K0[9] K1[9] R[9] t[3]) or 38 (name0 name1 rot0 rot1 K0[9] K1[9] T_0to1[16])",
                at()
            ),
        };
        for k in [&k0, &k1] {
            Intrinsics::from_matrix(k).map_err(|e| {
                anyhow::anyhow!("{}: camera matrix {k:?} is not a pinhole K ({e:?})", at())
            })?;
        }
        let (name0, name1) = (cols[0].to_string(), cols[1].to_string());
        let find = |n: &str| {
            resolve(root, n).with_context(|| {
                format!(
                    "{}: image '{n}' is not in '{}' nor its images/",
                    at(),
                    root.display()
                )
            })
        };
        out.push(PosePair {
            image0: find(&name0)?,
            image1: find(&name1)?,
            name0,
            name1,
            k0,
            k1,
            r,
            t,
        });
    }
    if out.is_empty() {
        bail!("'{}' lists no pairs", file.display());
    }
    Ok(out)
}

/// The file `--matches DIR` holds for a pair: both names with `/` as `_`, joined by `--`.
pub fn match_file_name(p: &PosePair) -> String {
    let clean = |s: &str| s.replace(['/', '\\'], "_");
    format!("{}--{}.txt", clean(&p.name0), clean(&p.name1))
}

/// Where a pair's matches come from.
pub enum MatchSource<'a> {
    /// The model (through `sure eval hpatches`'s runner).
    Model(&'a mut dyn PairRunner),
    /// Files written by another method, in original pixels (module doc).
    Files(PathBuf),
}

/// Reads a match file (module doc: one `x0 y0 x1 y1` line per match, `#` comments); errors
/// name the line.
pub fn read_match_file(path: &Path) -> Result<Vec<Match>> {
    let text = read_small_text(path, "match file", 64 * 1024 * 1024)?;
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f32> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()
            .filter(|v: &Vec<f32>| v.len() == 4 && v.iter().all(|x| x.is_finite()))
            .with_context(|| {
                format!(
                    "'{}' line {}: expected four numbers x0 y0 x1 y1",
                    path.display(),
                    ln + 1
                )
            })?;
        out.push(crate::engine::external_match([v[0], v[1]], [v[2], v[3]]));
    }
    Ok(out)
}

/// Settings of a pose evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct PoseConfig {
    /// Shorter side of the model input (S).
    pub short_side: u32,
    /// RANSAC threshold, pixels of the original images.
    pub threshold_px: f64,
    /// RANSAC seed.
    pub seed: u64,
    /// Most RANSAC hypotheses (the adaptive stop usually ends far sooner).
    pub max_iterations: usize,
    /// RANSAC's guided draws (`PoseParams::guided`).
    pub guided: bool,
    /// Least-squares weights of the pose fit.
    pub weights: Weighting,
    /// Evaluate at most this many pairs.
    pub max_pairs: Option<usize>,
    /// The refinement the runner applies, in words; or the match files' folder.
    pub matches: String,
}

/// The outcome of one pair.
#[derive(Clone, Debug, Serialize)]
pub struct PoseOutcome {
    /// First image's name.
    pub name0: String,
    /// Second image's name.
    pub name1: String,
    /// Matches used.
    pub n_matches: usize,
    /// RANSAC inliers.
    pub n_inliers: usize,
    /// Rotation error, degrees (`None`: no pose).
    pub rotation_error_deg: Option<f64>,
    /// Translation-direction error, degrees.
    pub translation_error_deg: Option<f64>,
    /// Share of matches within [`PRECISION_THRESHOLD`] of the true epipolar line.
    pub precision: Option<f64>,
    /// Matcher time.
    pub match_seconds: f64,
    /// Pose estimation time.
    pub pose_seconds: f64,
}

impl PoseOutcome {
    /// `max(rotation, translation)` error; infinite for a failure.
    pub fn error(&self) -> f64 {
        match (self.rotation_error_deg, self.translation_error_deg) {
            (Some(r), Some(t)) => r.max(t),
            _ => f64::INFINITY,
        }
    }
}

/// The summary over all pairs.
#[derive(Clone, Debug, Serialize)]
pub struct PoseSummary {
    /// Pairs evaluated.
    pub n_pairs: usize,
    /// AUC@5/10/20 degrees, percent.
    pub auc: [f64; 3],
    /// Pairs without a pose.
    pub n_failed: usize,
    /// Mean matching precision, percent.
    pub precision: f64,
    /// Mean matches per pair.
    pub mean_matches: f64,
    /// Mean inliers per pair.
    pub mean_inliers: f64,
    /// Mean matcher time, ms.
    pub mean_match_ms: f64,
    /// Mean pose-estimation time, ms.
    pub mean_pose_ms: f64,
}

/// Uncertainty against error on the pose set: the error of a match is its Sampson distance
/// to the ground-truth epipolar geometry (pixels, mean focal length).
#[derive(Clone, Debug, Serialize)]
pub struct PoseUncertainty {
    /// Matches pooled.
    pub n_matches: usize,
    /// Spearman(Sampson px, u_e).
    pub spearman_error_epistemic: Option<f64>,
    /// Spearman(Sampson px, u_a).
    pub spearman_error_aleatoric: Option<f64>,
    /// Spearman(Sampson px, 1 - confidence).
    pub spearman_error_one_minus_confidence: Option<f64>,
}

/// The full report.
#[derive(Clone, Debug, Serialize)]
pub struct PoseReport {
    /// Model or match source.
    pub source: String,
    /// Data folder.
    pub root: String,
    /// Settings.
    pub config: PoseConfig,
    /// Summary.
    pub summary: PoseSummary,
    /// Uncertainty analysis (model matches only).
    pub uncertainty: Option<PoseUncertainty>,
    /// Every pair.
    pub pairs: Vec<PoseOutcome>,
}

fn intrinsics(k: &Mat3) -> Result<Intrinsics<f64>> {
    Intrinsics::from_matrix(k).map_err(|e| anyhow::anyhow!("camera matrix {k:?}: {e:?}"))
}

/// The symmetric epipolar distance of normalised points under `e` (LoFTR's precision measure).
fn symmetric_epipolar(e: &Mat3, x0: [f64; 2], x1: [f64; 2]) -> f64 {
    let (p, q) = ([x0[0], x0[1], 1.0], [x1[0], x1[1], 1.0]);
    let l: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| e[i][j] * p[j]).sum());
    let lt: [f64; 3] = std::array::from_fn(|j| (0..3).map(|i| e[i][j] * q[i]).sum());
    let num: f64 = (0..3).map(|i| q[i] * l[i]).sum();
    num * num * (1.0 / (l[0] * l[0] + l[1] * l[1]) + 1.0 / (lt[0] * lt[0] + lt[1] * lt[1]))
}

/// What [`score`] finds: inliers, `(rotation, translation)` errors (`None`: no pose), precision.
type Scored = (usize, Option<(f64, f64)>, Option<f64>);

/// Scores one pair's matches (original pixels, centres at `i + 0.5`).
fn score(
    pair: &PosePair,
    matches: &[Match],
    cfg: &PoseConfig,
    pool: &mut Vec<[f64; 4]>,
) -> Result<Scored> {
    let (k0, k1) = (intrinsics(&pair.k0)?, intrinsics(&pair.k1)?);
    let mean_focal = (k0.fx + k0.fy + k1.fx + k1.fy) / 4.0;
    // The matches put pixel centres at i + 0.5, the pairs' intrinsics at i.
    let (k0, k1) = (k0.for_half_pixel_centres(), k1.for_half_pixel_centres());
    let (src, dst) = crate::engine::point_pairs(matches);
    let e_gt = pose::essential_from_pose(&pair.r, &pair.t);
    let mut good = 0usize;
    for (i, m) in matches.iter().enumerate() {
        let (x0, x1) = (k0.normalize(src[i]), k1.normalize(dst[i]));
        if symmetric_epipolar(&e_gt, x0, x1) < PRECISION_THRESHOLD {
            good += 1;
        }
        let sampson_px = pose::sampson_error_sq(&e_gt, x0, x1).sqrt() * mean_focal;
        pool.push([
            sampson_px,
            f64::from(m.epistemic),
            f64::from(m.aleatoric),
            1.0 - f64::from(m.confidence),
        ]);
    }
    let precision = (!matches.is_empty()).then(|| good as f64 / matches.len() as f64);
    let weights = cfg.weights.of(matches);
    let px = Slices::new(&src, &dst, weights.as_deref())
        .map_err(|e| anyhow::anyhow!("matches: {e:?}"))?;
    let params = PoseParams {
        threshold: pose::threshold_from_pixels(cfg.threshold_px, &k0, &k1),
        seed: cfg.seed,
        max_iterations: cfg.max_iterations,
        guided: cfg.guided,
        ..PoseParams::default()
    };
    Ok(
        match pose::ransac(&Calibrated::new(&px, k0, k1), &params, None) {
            Ok(p) => (
                p.n_inliers,
                Some((
                    pose::rotation_error_deg(&p.r, &pair.r),
                    pose::translation_error_deg(&p.t, &pair.t),
                )),
                precision,
            ),
            Err(_) => (0, None, precision),
        },
    )
}

/// Evaluates the matches of `source` on `pairs`; `progress(done, total, last)` after each.
pub fn evaluate(
    pairs: &[PosePair],
    source: &mut MatchSource,
    cfg: &PoseConfig,
    name: &str,
    root: &Path,
    progress: &mut dyn FnMut(usize, usize, &PoseOutcome),
) -> Result<PoseReport> {
    let pairs = &pairs[..cfg.max_pairs.unwrap_or(pairs.len()).min(pairs.len())];
    let mut out = Vec::with_capacity(pairs.len());
    let mut pool = Vec::new();
    for pair in pairs {
        let label = format!("pair {} {}", pair.name0, pair.name1);
        let (matches, match_time) = match source {
            MatchSource::Model(runner) => {
                let a: GrayInput = image_io::load_gray(&pair.image0)?;
                let b = image_io::load_gray(&pair.image1)?;
                let input = InputSize::fit_shorter(a.size().0, a.size().1, cfg.short_side)?;
                let PairResult {
                    matches,
                    match_time,
                    ..
                } = runner.run(&a, &b, input).with_context(|| label.clone())?;
                (matches, match_time)
            }
            MatchSource::Files(dir) => (
                read_match_file(&dir.join(match_file_name(pair))).with_context(|| label.clone())?,
                Duration::ZERO,
            ),
        };
        let t0 = Instant::now();
        let (n_inliers, errs, precision) =
            score(pair, &matches, cfg, &mut pool).with_context(|| label.clone())?;
        out.push(PoseOutcome {
            name0: pair.name0.clone(),
            name1: pair.name1.clone(),
            n_matches: matches.len(),
            n_inliers,
            rotation_error_deg: errs.map(|e| e.0),
            translation_error_deg: errs.map(|e| e.1),
            precision,
            match_seconds: match_time.as_secs_f64(),
            pose_seconds: t0.elapsed().as_secs_f64(),
        });
        progress(out.len(), pairs.len(), out.last().expect("just pushed"));
    }
    let n = out.len().max(1) as f64;
    let errors: Vec<f64> = out.iter().map(PoseOutcome::error).collect();
    let auc = geometry::error_auc(&errors, &AUC_THRESHOLDS_DEG);
    let summary = PoseSummary {
        n_pairs: out.len(),
        auc: [auc[0] * 100.0, auc[1] * 100.0, auc[2] * 100.0],
        n_failed: out
            .iter()
            .filter(|p| p.rotation_error_deg.is_none())
            .count(),
        precision: out.iter().filter_map(|p| p.precision).sum::<f64>() / n * 100.0,
        mean_matches: out.iter().map(|p| p.n_matches as f64).sum::<f64>() / n,
        mean_inliers: out.iter().map(|p| p.n_inliers as f64).sum::<f64>() / n,
        mean_match_ms: out.iter().map(|p| p.match_seconds).sum::<f64>() / n * 1e3,
        mean_pose_ms: out.iter().map(|p| p.pose_seconds).sum::<f64>() / n * 1e3,
    };
    let uncertainty = matches!(source, MatchSource::Model(_)).then(|| {
        let col = |k: usize| pool.iter().map(|r| r[k]).collect::<Vec<f64>>();
        let err = col(0);
        PoseUncertainty {
            n_matches: pool.len(),
            spearman_error_epistemic: geometry::spearman(&err, &col(1)),
            spearman_error_aleatoric: geometry::spearman(&err, &col(2)),
            spearman_error_one_minus_confidence: geometry::spearman(&err, &col(3)),
        }
    });
    Ok(PoseReport {
        source: name.to_string(),
        root: root.display().to_string(),
        config: cfg.clone(),
        summary,
        uncertainty,
        pairs: out,
    })
}

/// The report as markdown.
pub fn markdown(r: &PoseReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "## Relative pose estimation\n");
    let _ = writeln!(s, "Matches: `{}`  ", r.source);
    let _ = writeln!(s, "Data: `{}`  ", r.root);
    let _ = writeln!(
        s,
        "Protocol: shorter side {} px, essential matrix by sure-geometry (eight-point LO-RANSAC, Sampson LM; f64) at {} px over the mean focal length, weights {:?}, {} sampling, seed {}; error max(R, t) in degrees.\n",
        r.config.short_side,
        r.config.threshold_px,
        r.config.weights,
        if r.config.guided { "guided" } else { "uniform" },
        r.config.seed
    );
    let x = &r.summary;
    let _ = writeln!(
        s,
        "| pairs | AUC@5° | AUC@10° | AUC@20° | failed | precision % | matches | inliers | match ms/pair | pose ms/pair |"
    );
    let _ = writeln!(
        s,
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    let _ = writeln!(
        s,
        "| {} | {:.1} | {:.1} | {:.1} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
        x.n_pairs,
        x.auc[0],
        x.auc[1],
        x.auc[2],
        x.n_failed,
        x.precision,
        x.mean_matches,
        x.mean_inliers,
        x.mean_match_ms,
        x.mean_pose_ms
    );
    if let Some(u) = &r.uncertainty {
        let f = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.3}"));
        let _ = writeln!(
            s,
            "\nUncertainty ({} matches; error = Sampson distance to the true epipolar geometry, px): Spearman(error, u_e) {}, (error, u_a) {}, (error, 1 − confidence) {}.",
            u.n_matches,
            f(u.spearman_error_epistemic),
            f(u.spearman_error_aleatoric),
            f(u.spearman_error_one_minus_confidence)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use sure_geometry::pose::essential_from_pose;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sure-pose-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("images")).unwrap();
        d
    }

    const K: &str = "500 0 159.5 0 500 119.5 0 0 1";

    #[test]
    fn reads_both_layouts_and_refuses_bad_lines() {
        let d = tmp("layouts");
        for n in ["a.png", "b.png"] {
            image::GrayImage::new(64, 48)
                .save(d.join("images").join(n))
                .unwrap();
        }
        let gf = format!("a.png b.png {K} {K} 1 0 0 0 1 0 0 0 1 0.5 0 0\n");
        write(&d, "pairs_calibrated.txt", &gf);
        let p = read_pairs(&d, None).unwrap();
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].t, [0.5, 0.0, 0.0]);
        let sg = format!("a.png b.png 0 0 {K} {K} 1 0 0 0.5 0 1 0 0 0 0 1 0 0 0 0 1\n");
        let f = write(&d, "sg.txt", &sg);
        let q = read_pairs(&d, Some(&f)).unwrap();
        assert_eq!(q[0].t, [0.5, 0.0, 0.0]);
        assert_eq!(q[0].r, p[0].r);
        for (bad, says) in [
            ("a.png b.png 1 2 3\n", "columns"),
            (&gf.replace("0.5", "nan")[..], "finite"),
            (&gf.replace("a.png", "missing.png")[..], "missing.png"),
            (&sg.replace("b.png 0 0", "b.png 90 0")[..], "EXIF"),
            (
                &gf.replace(K, "500 3 159.5 0 500 119.5 0 0 1")[..],
                "pinhole",
            ),
        ] {
            let f = write(&d, "bad.txt", bad);
            let e = format!("{:#}", read_pairs(&d, Some(&f)).unwrap_err());
            assert!(e.contains(says), "{e}");
        }
        assert!(read_pairs(&d.join("nope"), None).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    /// Exact matches of a synthetic scene through the files source: zero error, all
    /// precise; a pair with three matches is a failure, not an error.
    #[test]
    fn exact_matches_from_files_score_zero_error() {
        let d = tmp("exact");
        let r: Mat3 = [
            [0.9950041652780258, 0.0, 0.09983341664682815],
            [0.0, 1.0, 0.0],
            [-0.09983341664682815, 0.0, 0.9950041652780258],
        ];
        let t = [0.6, 0.05, 0.1];
        let mut lines = String::new();
        let mut seed = 1u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            let z = 4.0 + 6.0 * next();
            let (x, y) = ((next() - 0.5) * z * 0.6, (next() - 0.5) * z * 0.45);
            let q = [
                r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0],
                r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1],
                r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2],
            ];
            let (u0, v0) = (500.0 * x / z + 159.5 + 0.5, 500.0 * y / z + 119.5 + 0.5);
            let (u1, v1) = (
                500.0 * q[0] / q[2] + 159.5 + 0.5,
                500.0 * q[1] / q[2] + 119.5 + 0.5,
            );
            lines += &format!("{u0} {v0} {u1} {v1}\n");
        }
        let rs: Vec<String> = r.iter().flatten().map(|v| format!("{v}")).collect();
        let pairs = format!(
            "a.png b.png {K} {K} {} {} {} {}\nc.png d.png {K} {K} {} 1 0 0\n",
            rs.join(" "),
            t[0],
            t[1],
            t[2],
            rs.join(" ")
        );
        for n in ["a.png", "b.png", "c.png", "d.png"] {
            image::GrayImage::new(64, 48)
                .save(d.join("images").join(n))
                .unwrap();
        }
        write(&d, "pairs_calibrated.txt", &pairs);
        let m = d.join("m");
        std::fs::create_dir_all(&m).unwrap();
        write(&m, "a.png--b.png.txt", &lines);
        write(&m, "c.png--d.png.txt", "1 1 2 2\n3 3 4 4\n5 5 6 7\n");
        let p = read_pairs(&d, None).unwrap();
        let cfg = PoseConfig {
            short_side: 240,
            threshold_px: THRESHOLD_PX,
            seed: 0,
            max_iterations: MAX_ITERATIONS,
            guided: true,
            weights: Weighting::None,
            max_pairs: None,
            matches: "files".into(),
        };
        let rep = evaluate(
            &p,
            &mut MatchSource::Files(m),
            &cfg,
            "t",
            &d,
            &mut |_, _, _| {},
        )
        .unwrap();
        let a = &rep.pairs[0];
        assert!(a.error() < 1e-3, "{a:?}");
        assert_eq!(a.n_inliers, 200);
        assert_eq!(a.precision, Some(1.0));
        assert!(rep.pairs[1].rotation_error_deg.is_none());
        assert_eq!(rep.summary.n_failed, 1);
        // AUC over two pairs, one exact (error below 1e-3 degrees) and one failed: 50 % at every
        // threshold, less the exact pair's rounding.
        assert!(
            (rep.summary.auc[0] - 50.0).abs() < 1e-2,
            "{:?}",
            rep.summary.auc
        );
        assert!(rep.uncertainty.is_none());
        let e = essential_from_pose(&r, &t);
        assert!(e.iter().flatten().all(|v| v.is_finite()));
        let _ = std::fs::remove_dir_all(&d);
    }
}
