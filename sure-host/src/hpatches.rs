//! The HPatches homography benchmark as LoFTR and E-LoFTR report it, plus SURE's uncertainty
//! analysis.
//!
//! Layout: `ROOT/<sequence>/{1..6}.<ext>` with `H_1_k` (3x3 text, mapping pixels of image 1 to
//! image k), as the HPatches release ships it (`.ppm`) and as the project's data tools generate
//! it (`.png`). `ROOT` may also be one sequence folder. Sequences whose names start with `i_`
//! and `v_` are also summarised apart (illumination and viewpoint changes).
//!
//! Protocol, per pair (1, k):
//! 1. Each image is resized so that the shorter side of image 1 becomes `S` (`--short-side`),
//!    keeping image 1's aspect, both sides rounded to multiples of 8; image k is resized to the
//!    same input size (the matcher runs both frames at one size).
//! 2. The matches are sorted by confidence and the top 1000 kept.
//! 3. A homography is estimated by RANSAC (seeded, see [`crate::geometry`]) in model-input
//!    pixels with an inlier threshold of `max(1, 3 * S / 480)` pixels, then scaled to the
//!    original pixels of both images.
//! 4. The error is the mean distance of the four corners of image 1 (original pixels) mapped by
//!    the estimate and by the ground truth, in original pixels of image k; a pair with fewer
//!    than four matches, or no consistent homography, counts as a failure (infinite error).
//! 5. Over all pairs: AUC of the corner error at 3, 5 and 10 px (LoFTR's `error_auc`), the mean
//!    number of matches, the mean time per pair.
//!
//! Uncertainty analysis: for every kept match the end-point error `|b - H_gt a|` (original
//! pixels of image k) and the Spearman rank correlation, over all kept matches of all pairs,
//! between that error and u_a, u_e (and the confidence, expected negative).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::engine::{
    self, FilterMode, Match, ModelFile, PairMatcher, PairResult, RefineParams, ThresholdOverride,
};
use crate::geometry::{self, Mat3, RansacParams};
use crate::image_io::{self, GrayInput, InputSize};
use crate::uncertainty::{median_group_spearman, sparsification, Sparsification};

/// Extensions tried for the images of a sequence, in order.
pub const IMAGE_EXTENSIONS: [&str; 6] = ["ppm", "png", "pgm", "jpg", "jpeg", "JPG"];
/// Matches kept per pair, by confidence.
pub const TOP_K: usize = 1000;
/// AUC thresholds, in pixels.
pub const AUC_THRESHOLDS: [f64; 3] = [3.0, 5.0, 10.0];

/// One sequence: a reference image and the images with a ground-truth homography to it.
#[derive(Clone, Debug)]
pub struct Sequence {
    /// Folder name (`i_ajuntament`, `v_boat`, `seq_000`…).
    pub name: String,
    /// Image 1.
    pub reference: PathBuf,
    /// `(k, image k, H_1_k file)`.
    pub targets: Vec<(usize, PathBuf, PathBuf)>,
}

fn find_image(dir: &Path, index: usize) -> Option<PathBuf> {
    IMAGE_EXTENSIONS
        .iter()
        .map(|e| dir.join(format!("{index}.{e}")))
        .find(|p| p.is_file())
}

fn read_sequence(dir: &Path) -> Result<Option<Sequence>> {
    let Some(reference) = find_image(dir, 1) else {
        return Ok(None);
    };
    let mut targets = Vec::new();
    for k in 2..=99 {
        let hfile = dir.join(format!("H_1_{k}"));
        let image = find_image(dir, k);
        match (image, hfile.is_file()) {
            (Some(img), true) => {
                // Read it now, so that a bad file stops the run before any matching.
                read_homography(&hfile)?;
                targets.push((k, img, hfile));
            }
            (None, true) => bail!(
                "'{}' exists but image {k} of '{}' does not",
                hfile.display(),
                dir.display()
            ),
            (Some(_), false) | (None, false) => {}
        }
    }
    if targets.is_empty() {
        return Ok(None);
    }
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    Ok(Some(Sequence {
        name,
        reference,
        targets,
    }))
}

/// Finds the sequences under `root` (sorted by name), or `root` itself when it is one.
pub fn discover(root: &Path) -> Result<Vec<Sequence>> {
    if !root.exists() {
        bail!("HPatches folder '{}' does not exist", root.display());
    }
    if !root.is_dir() {
        bail!(
            "'{}' is not a folder (expected the HPatches sequences folder)",
            root.display()
        );
    }
    if let Some(seq) = read_sequence(root)? {
        return Ok(vec![seq]);
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("cannot list '{}'", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    let mut seqs = Vec::new();
    for d in dirs {
        if let Some(s) = read_sequence(&d)? {
            seqs.push(s);
        }
    }
    if seqs.is_empty() {
        bail!("no HPatches sequences under '{}' (expected folders holding 1.ppm or 1.png, 2.ppm… and H_1_2…)", root.display());
    }
    Ok(seqs)
}

/// Largest homography file read, in bytes: nine numbers in text are far below it, and a wrong
/// path (`/dev/zero`, a video) is refused without reading more than this.
pub const MAX_HOMOGRAPHY_BYTES: u64 = 64 * 1024;

/// Reads at most `limit` bytes of the small text file `path` (`what` names it in errors), and
/// refuses a larger file without reading the rest.
pub fn read_small_text(path: &Path, what: &str, limit: u64) -> Result<String> {
    use std::io::Read as _;
    let shown = path.display();
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot read {what} '{shown}'"))?;
    let mut bytes = Vec::new();
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("cannot read {what} '{shown}'"))?;
    if bytes.len() as u64 > limit {
        bail!(
            "{what} '{shown}' is larger than {} KiB; it should be a small text file",
            limit / 1024
        );
    }
    String::from_utf8(bytes).map_err(|_| anyhow::anyhow!("{what} '{shown}' is not a text file"))
}

/// Reads a 3x3 homography written as nine whitespace-separated numbers (a file of at most
/// [`MAX_HOMOGRAPHY_BYTES`]).
pub fn read_homography(path: &Path) -> Result<Mat3> {
    let text = read_small_text(path, "homography", MAX_HOMOGRAPHY_BYTES)?;
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| {
            format!(
                "homography '{}' holds something that is not a number",
                path.display()
            )
        })?;
    if v.len() != 9 || !v.iter().all(|x| x.is_finite()) {
        bail!(
            "homography '{}' must hold nine finite numbers, found {}",
            path.display(),
            v.len()
        );
    }
    Ok([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]])
}

/// Runs one pair at a given input size: the model, or a stand-in in tests.
pub trait PairRunner {
    /// Matches `a` against `b` at `size`; coordinates in original pixels.
    fn run(&mut self, a: &GrayInput, b: &GrayInput, size: InputSize) -> Result<PairResult>;
}

/// The model as a [`PairRunner`], with one planned matcher per input size.
pub struct ModelRunner<'m> {
    model: &'m ModelFile,
    matchers: HashMap<InputSize, Box<dyn PairMatcher + 'm>>,
    refine: Option<RefineParams>,
    filter: FilterMode,
    threshold: ThresholdOverride,
}

impl<'m> ModelRunner<'m> {
    /// Wraps a loaded model.
    pub fn new(model: &'m ModelFile) -> Self {
        Self {
            model,
            matchers: HashMap::new(),
            refine: None,
            filter: FilterMode::Final,
            threshold: ThresholdOverride::default(),
        }
    }

    /// Coarse-threshold fields in place of the model's.
    pub fn with_threshold(mut self, threshold: ThresholdOverride) -> Self {
        self.threshold = threshold;
        self
    }

    /// Where the uncertainty filter runs (default: after the refinement).
    pub fn with_filter(mut self, filter: FilterMode) -> Self {
        self.filter = filter;
        self
    }

    /// Refines every pair's matches to sub-pixel positions (`None`: the network's output).
    pub fn with_refine(mut self, refine: Option<RefineParams>) -> Self {
        self.refine = refine;
        self
    }
}

impl PairRunner for ModelRunner<'_> {
    fn run(&mut self, a: &GrayInput, b: &GrayInput, size: InputSize) -> Result<PairResult> {
        if !self.matchers.contains_key(&size) {
            let mut m = engine::open_matcher(self.model, size)?;
            m.set_threshold(self.threshold);
            self.matchers.insert(size, m);
        }
        let m = self.matchers.get_mut(&size).context("matcher cache")?;
        engine::run_pair(m.as_mut(), a, b, self.refine.as_ref(), self.filter)
    }
}

/// Settings of an evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalConfig {
    /// Shorter side of the model input (S).
    pub short_side: u32,
    /// Matches kept per pair.
    pub top_k: usize,
    /// RANSAC seed.
    pub seed: u64,
    /// Evaluate at most this many sequences (all when `None`).
    pub max_sequences: Option<usize>,
    /// The sub-pixel refinement the runner applies, in words ("none" for the network's output).
    pub refine: String,
    /// Write each pair's kept matches (model-input pixels), sizes and result as JSON here, for
    /// `tools/crosscheck_geometry.py`.
    #[serde(skip)]
    pub dump_dir: Option<PathBuf>,
    /// How RANSAC's least-squares steps weight the matches.
    pub weights: Weighting,
}

/// How the homography fit weights each match in its least-squares steps (the local
/// optimisation's DLT refits and Levenberg-Marquardt; sampling and scoring stay unweighted).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Weighting {
    /// Every match counts once (OpenCV's and the paper's protocol).
    #[default]
    None,
    /// `1 / (u_a + u_e)`: the inverse of the match's total variance (aleatoric plus
    /// epistemic, cells^2), floored at [`VARIANCE_FLOOR`] so that no weight is infinite; the
    /// firmware weights its on-target fit the same way.
    InverseVariance,
}

/// The variance floor of [`Weighting::InverseVariance`], cells^2 of the model-input grid
/// (`sure_geometry::homography::MATCH_VARIANCE_FLOOR`, the firmware's).
pub const VARIANCE_FLOOR: f32 = sure_geometry::homography::MATCH_VARIANCE_FLOOR;

impl Weighting {
    /// The weights of `matches` (`None` for [`Weighting::None`]).
    pub fn of(self, matches: &[Match]) -> Option<Vec<f64>> {
        match self {
            Weighting::None => None,
            Weighting::InverseVariance => Some(
                matches
                    .iter()
                    .map(|m| {
                        f64::from(sure_geometry::homography::inverse_variance_weight(
                            m.aleatoric + m.epistemic,
                            VARIANCE_FLOOR,
                        ))
                    })
                    .collect(),
            ),
        }
    }
}

impl EvalConfig {
    /// The protocol's RANSAC threshold in model-input pixels: 3 px at S = 480, scaled, ≥ 1 px.
    pub fn ransac_threshold(&self) -> f64 {
        (3.0 * f64::from(self.short_side) / 480.0).max(1.0)
    }
}

/// The outcome of one pair.
#[derive(Clone, Debug, Serialize)]
pub struct PairOutcome {
    /// Sequence name.
    pub sequence: String,
    /// Index k of the target image.
    pub k: usize,
    /// Model input size used.
    pub input: String,
    /// Matches kept (at most `top_k`).
    pub n_matches: usize,
    /// RANSAC inliers.
    pub n_inliers: usize,
    /// Mean corner error in original pixels (`null` in JSON for a failure).
    pub corner_error: Option<f64>,
    /// Median end-point error of the kept matches, original pixels.
    pub median_epe: Option<f64>,
    /// Seconds in the matcher.
    pub match_seconds: f64,
    /// Seconds for the whole pair (reading, resizing, matching, RANSAC).
    pub total_seconds: f64,
    /// Gauss-Newton steps of the sub-pixel refinement, over the matches it ran on (before the
    /// filter and `top_k`); `null` without refinement.
    pub refine_steps: Option<usize>,
    /// Matches the refinement ran on (every match of the matcher, before the filter).
    pub refine_matches: Option<usize>,
}

/// Summary over a set of pairs.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Which pairs (`all`, `illumination (i_)`, `viewpoint (v_)`).
    pub subset: String,
    /// Number of pairs.
    pub n_pairs: usize,
    /// AUC at 3, 5, 10 px, in percent.
    pub auc: [f64; 3],
    /// Pairs without an estimate.
    pub n_failed: usize,
    /// Mean number of matches kept per pair.
    pub mean_matches: f64,
    /// Mean number of RANSAC inliers per pair.
    pub mean_inliers: f64,
    /// Mean matcher time per pair, milliseconds.
    pub mean_match_ms: f64,
    /// Mean total time per pair, milliseconds.
    pub mean_total_ms: f64,
    /// Gauss-Newton steps of the refinement per match it ran on, over the subset's pairs
    /// (`None` without refinement).
    pub refine_steps_per_match: Option<f64>,
}

/// The uncertainty analysis over all output matches (after the filter; end-point errors in
/// original pixels).
#[derive(Clone, Debug, Serialize)]
pub struct UncertaintyAnalysis {
    /// Matches pooled.
    pub n_matches: usize,
    /// Spearman correlation of end-point error with u_a, all pairs' matches pooled.
    pub spearman_epe_aleatoric: Option<f64>,
    /// Spearman correlation of end-point error with u_e, pooled.
    pub spearman_epe_epistemic: Option<f64>,
    /// Spearman correlation of end-point error with the confidence, pooled (negative when
    /// confidence ranks the errors).
    pub spearman_epe_confidence: Option<f64>,
    /// Spearman correlation of end-point error with `1 - confidence`, pooled.
    pub spearman_epe_one_minus_confidence: Option<f64>,
    /// Spearman correlation of u_a with u_e, pooled (1: one is the other times a constant
    /// order-wise and adds nothing).
    pub spearman_aleatoric_epistemic: Option<f64>,
    /// Median over pairs (with at least 10 matches) of the per-pair Spearman correlations.
    pub median_pair_spearman_epe_aleatoric: Option<f64>,
    pub median_pair_spearman_epe_epistemic: Option<f64>,
    pub median_pair_spearman_epe_one_minus_confidence: Option<f64>,
    /// Sparsification by u_e, u_a, `1 - confidence` (pooled).
    pub sparsification_epistemic: Option<Sparsification>,
    pub sparsification_aleatoric: Option<Sparsification>,
    pub sparsification_confidence: Option<Sparsification>,
    /// Median end-point error, original pixels.
    pub median_epe: Option<f64>,
}

/// A whole evaluation.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// The model's description.
    pub model: String,
    /// The data folder.
    pub root: String,
    /// Settings.
    pub config: EvalConfig,
    /// RANSAC threshold used, model-input pixels.
    pub ransac_threshold_px: f64,
    /// `all`, then the `i_` and `v_` subsets when present.
    pub summaries: Vec<Summary>,
    /// Uncertainty analysis.
    pub uncertainty: UncertaintyAnalysis,
    /// Every pair.
    pub pairs: Vec<PairOutcome>,
}

/// Per-match arrays pooled for the uncertainty analysis.
#[derive(Default)]
struct Pool {
    epe: Vec<f64>,
    ua: Vec<f64>,
    ue: Vec<f64>,
    conf: Vec<f64>,
    /// `1 - confidence`, so that every ranked quantity grows with the expected error.
    one_minus_conf: Vec<f64>,
    /// Where each pair's matches start.
    starts: Vec<usize>,
}

impl Pool {
    /// `(epe, u)` per pair for `field`.
    fn groups(&self, field: &[f64]) -> Vec<(Vec<f64>, Vec<f64>)> {
        let mut ends: Vec<usize> = self.starts[1..].to_vec();
        ends.push(self.epe.len());
        self.starts
            .iter()
            .zip(ends)
            .map(|(&s, e)| (self.epe[s..e].to_vec(), field[s..e].to_vec()))
            .collect()
    }
}

/// Scores one pair's matches (already in original pixels) against the ground truth.
fn score_pair(
    matches: &mut Vec<Match>,
    h_gt: &Mat3,
    a_size: (u32, u32),
    b_size: (u32, u32),
    input: InputSize,
    cfg: &EvalConfig,
    pool: &mut Pool,
) -> Scored {
    matches.sort_by(|x, y| y.confidence.total_cmp(&x.confidence));
    matches.truncate(cfg.top_k);
    let (sax, say) = image_io::to_original_scale(a_size, input);
    let (sbx, sby) = image_io::to_original_scale(b_size, input);
    let src: Vec<[f64; 2]> = matches
        .iter()
        .map(|m| [f64::from(m.a[0]) / sax, f64::from(m.a[1]) / say])
        .collect();
    let dst: Vec<[f64; 2]> = matches
        .iter()
        .map(|m| [f64::from(m.b[0]) / sbx, f64::from(m.b[1]) / sby])
        .collect();
    let params = RansacParams {
        threshold: cfg.ransac_threshold(),
        seed: cfg.seed,
        ..RansacParams::default()
    };
    let mut h_input = None;
    let weights = cfg.weights.of(matches);
    let (n_inliers, err) =
        match geometry::ransac_homography_weighted(&src, &dst, weights.as_deref(), &params) {
            Some(r) => {
                h_input = Some(r.h);
                let h_orig = geometry::mul(
                    &geometry::scaling(sbx, sby),
                    &geometry::mul(&r.h, &geometry::scaling(1.0 / sax, 1.0 / say)),
                );
                let e = geometry::corner_error(h_gt, &h_orig, a_size.0 as usize, a_size.1 as usize);
                (r.n_inliers(), e.is_finite().then_some(e))
            }
            None => (0, None),
        };
    let mut epes = Vec::with_capacity(matches.len());
    pool.starts.push(pool.epe.len());
    for m in matches.iter() {
        let gt = geometry::apply(h_gt, [f64::from(m.a[0]), f64::from(m.a[1])]);
        let e = gt.map_or(f64::INFINITY, |g| {
            (g[0] - f64::from(m.b[0])).hypot(g[1] - f64::from(m.b[1]))
        });
        epes.push(e);
        pool.epe.push(e);
        pool.ua.push(f64::from(m.aleatoric));
        pool.ue.push(f64::from(m.epistemic));
        pool.conf.push(f64::from(m.confidence));
        pool.one_minus_conf.push(1.0 - f64::from(m.confidence));
    }
    let finite: Vec<f64> = epes.into_iter().filter(|e| e.is_finite()).collect();
    Scored {
        n_inliers,
        h_input,
        corner_error: err,
        median_epe: crate::stats::median(&finite),
        src,
        dst,
    }
}

/// What [`score_pair`] found.
struct Scored {
    n_inliers: usize,
    /// The RANSAC estimate in model-input pixels.
    h_input: Option<Mat3>,
    corner_error: Option<f64>,
    median_epe: Option<f64>,
    /// Kept matches in model-input pixels of A and B (what RANSAC saw).
    src: Vec<[f64; 2]>,
    dst: Vec<[f64; 2]>,
}

/// One pair as `--dump-matches` writes it.
#[derive(Serialize)]
struct PairDump<'a> {
    sequence: &'a str,
    k: usize,
    /// Model input `[w, h]`; `src`/`dst` are in its pixels.
    input: [u32; 2],
    a_size: [u32; 2],
    b_size: [u32; 2],
    threshold: f64,
    h_gt: Mat3,
    /// sure's estimate (model-input pixels) and its inlier count.
    h_input: Option<Mat3>,
    n_inliers: usize,
    src: &'a [[f64; 2]],
    dst: &'a [[f64; 2]],
    corner_error: Option<f64>,
    /// Per match, in the order of `src` / `dst`: coarse confidence, the output's u_a and u_e
    /// (cells² of the input grid), the network's own, and the refinement's outcome.
    confidence: Vec<f32>,
    aleatoric_cells2: Vec<f32>,
    epistemic_cells2: Vec<f32>,
    network_aleatoric_cells2: Vec<f32>,
    network_epistemic_cells2: Vec<f32>,
    refine_outcome: Vec<&'static str>,
}

fn summarise(subset: &str, pairs: &[&PairOutcome]) -> Summary {
    let n = pairs.len().max(1) as f64;
    let errors: Vec<f64> = pairs
        .iter()
        .map(|p| p.corner_error.unwrap_or(f64::INFINITY))
        .collect();
    let auc = geometry::error_auc(&errors, &AUC_THRESHOLDS);
    Summary {
        subset: subset.to_string(),
        n_pairs: pairs.len(),
        auc: [auc[0] * 100.0, auc[1] * 100.0, auc[2] * 100.0],
        n_failed: pairs.iter().filter(|p| p.corner_error.is_none()).count(),
        mean_matches: pairs.iter().map(|p| p.n_matches as f64).sum::<f64>() / n,
        mean_inliers: pairs.iter().map(|p| p.n_inliers as f64).sum::<f64>() / n,
        mean_match_ms: pairs.iter().map(|p| p.match_seconds).sum::<f64>() / n * 1e3,
        mean_total_ms: pairs.iter().map(|p| p.total_seconds).sum::<f64>() / n * 1e3,
        refine_steps_per_match: {
            let steps: usize = pairs.iter().filter_map(|p| p.refine_steps).sum();
            let matches: usize = pairs.iter().filter_map(|p| p.refine_matches).sum();
            (matches > 0).then(|| steps as f64 / matches as f64)
        },
    }
}

/// Evaluates `runner` on `sequences`. `progress(done, total, last)` is called after each pair.
pub fn evaluate(
    sequences: &[Sequence],
    runner: &mut dyn PairRunner,
    cfg: &EvalConfig,
    model: &str,
    root: &Path,
    progress: &mut dyn FnMut(usize, usize, &PairOutcome),
) -> Result<EvalReport> {
    let seqs = &sequences[..cfg
        .max_sequences
        .unwrap_or(sequences.len())
        .min(sequences.len())];
    let total: usize = seqs.iter().map(|s| s.targets.len()).sum();
    let mut pairs = Vec::with_capacity(total);
    let mut pool = Pool::default();
    for seq in seqs {
        let a = image_io::load_gray(&seq.reference)?;
        let input = InputSize::fit_shorter(a.size().0, a.size().1, cfg.short_side)?;
        for (k, path, hfile) in &seq.targets {
            let t0 = Instant::now();
            let h_gt = read_homography(hfile)?;
            let b = image_io::load_gray(path)?;
            let PairResult {
                mut matches,
                match_time,
                refine,
            } = runner
                .run(&a, &b, input)
                .with_context(|| format!("pair {}/1-{k}", seq.name))?;
            let scored = score_pair(
                &mut matches,
                &h_gt,
                a.size(),
                b.size(),
                input,
                cfg,
                &mut pool,
            );
            if let Some(dir) = &cfg.dump_dir {
                let dump = PairDump {
                    sequence: &seq.name,
                    k: *k,
                    input: [input.width, input.height],
                    a_size: [a.size().0, a.size().1],
                    b_size: [b.size().0, b.size().1],
                    threshold: cfg.ransac_threshold(),
                    h_gt,
                    h_input: scored.h_input,
                    n_inliers: scored.n_inliers,
                    src: &scored.src,
                    dst: &scored.dst,
                    corner_error: scored.corner_error,
                    confidence: matches.iter().map(|m| m.confidence).collect(),
                    aleatoric_cells2: matches.iter().map(|m| m.aleatoric).collect(),
                    epistemic_cells2: matches.iter().map(|m| m.epistemic).collect(),
                    network_aleatoric_cells2: matches.iter().map(|m| m.net_aleatoric).collect(),
                    network_epistemic_cells2: matches.iter().map(|m| m.net_epistemic).collect(),
                    refine_outcome: matches.iter().map(|m| m.refine.name()).collect(),
                };
                let path = dir.join(format!("{}_1_{k}.json", seq.name));
                crate::report::write_json(&dump, &path)?;
            }
            let outcome = PairOutcome {
                sequence: seq.name.clone(),
                k: *k,
                input: input.to_string(),
                n_matches: matches.len(),
                n_inliers: scored.n_inliers,
                corner_error: scored.corner_error,
                median_epe: scored.median_epe,
                match_seconds: match_time.as_secs_f64(),
                total_seconds: t0.elapsed().as_secs_f64(),
                refine_steps: refine.map(|r| r.stats.steps),
                refine_matches: refine.map(|r| {
                    let s = r.stats;
                    s.refined + s.flat + s.outside + s.diverged + s.skipped
                }),
            };
            pairs.push(outcome);
            progress(pairs.len(), total, pairs.last().expect("just pushed"));
        }
    }
    let all: Vec<&PairOutcome> = pairs.iter().collect();
    let mut summaries = vec![summarise("all", &all)];
    for (prefix, label) in [("i_", "illumination (i_)"), ("v_", "viewpoint (v_)")] {
        let sub: Vec<&PairOutcome> = pairs
            .iter()
            .filter(|p| p.sequence.starts_with(prefix))
            .collect();
        if !sub.is_empty() && sub.len() < pairs.len() {
            summaries.push(summarise(label, &sub));
        }
    }
    let finite_epe: Vec<f64> = pool.epe.iter().copied().filter(|e| e.is_finite()).collect();
    let uncertainty = UncertaintyAnalysis {
        n_matches: pool.epe.len(),
        spearman_epe_aleatoric: geometry::spearman(&pool.epe, &pool.ua),
        spearman_epe_epistemic: geometry::spearman(&pool.epe, &pool.ue),
        spearman_epe_confidence: geometry::spearman(&pool.epe, &pool.conf),
        spearman_epe_one_minus_confidence: geometry::spearman(&pool.epe, &pool.one_minus_conf),
        spearman_aleatoric_epistemic: geometry::spearman(&pool.ua, &pool.ue),
        median_pair_spearman_epe_aleatoric: median_group_spearman(&pool.groups(&pool.ua), 10),
        median_pair_spearman_epe_epistemic: median_group_spearman(&pool.groups(&pool.ue), 10),
        median_pair_spearman_epe_one_minus_confidence: median_group_spearman(
            &pool.groups(&pool.one_minus_conf),
            10,
        ),
        sparsification_epistemic: sparsification(&pool.epe, &pool.ue),
        sparsification_aleatoric: sparsification(&pool.epe, &pool.ua),
        sparsification_confidence: sparsification(&pool.epe, &pool.one_minus_conf),
        median_epe: crate::stats::median(&finite_epe),
    };
    Ok(EvalReport {
        model: model.to_string(),
        root: root.display().to_string(),
        config: cfg.clone(),
        ransac_threshold_px: cfg.ransac_threshold(),
        summaries,
        uncertainty,
        pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Luma};
    use std::time::Duration;

    /// A stand-in matcher that knows the ground truth: it reads `H_1_k` beside image k and
    /// returns a grid of matches displaced by noise whose size is the match's u_a, plus outliers.
    struct Oracle {
        outlier_every: usize,
    }

    impl PairRunner for Oracle {
        fn run(&mut self, a: &GrayInput, b: &GrayInput, _size: InputSize) -> Result<PairResult> {
            let k = b.path.file_stem().unwrap().to_string_lossy().to_string();
            let h = read_homography(&b.path.with_file_name(format!("H_1_{k}"))).unwrap();
            let (w, hgt) = a.size();
            let mut matches = Vec::new();
            let mut i = 0usize;
            for y in (4..hgt).step_by(8) {
                for x in (4..w).step_by(8) {
                    let p = geometry::apply(&h, [f64::from(x), f64::from(y)]).unwrap();
                    // Deterministic noise: sign and size from the index.
                    let u = (i % 7) as f64 * 0.3;
                    let s = if i & 1 == 0 { 1.0 } else { -1.0 };
                    let (dx, dy) = if self.outlier_every > 0 && i % self.outlier_every == 3 {
                        (40.0, -30.0)
                    } else {
                        (s * u, -s * u * 0.5)
                    };
                    let ua = if dx.abs() > 20.0 {
                        10.0
                    } else {
                        u as f32 + 0.01
                    };
                    matches.push(Match {
                        a: [x as f32, y as f32],
                        b: [(p[0] + dx) as f32, (p[1] + dy) as f32],
                        confidence: 1.0 / (1.0 + ua),
                        aleatoric: ua,
                        epistemic: ua * 0.5,
                        ..Match::default()
                    });
                    i += 1;
                }
            }
            Ok(PairResult {
                matches,
                match_time: Duration::from_millis(1),
                refine: None,
            })
        }
    }

    fn write_sequence(dir: &Path, name: &str, hs: &[Mat3]) {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        let img = GrayImage::from_fn(200, 150, |x, y| Luma([((x * 7 + y * 13) % 251) as u8]));
        img.save(d.join("1.png")).unwrap();
        for (i, h) in hs.iter().enumerate() {
            let k = i + 2;
            img.save(d.join(format!("{k}.png"))).unwrap();
            let text: Vec<String> = h
                .iter()
                .map(|r| format!("{} {} {}", r[0], r[1], r[2]))
                .collect();
            std::fs::write(d.join(format!("H_1_{k}")), text.join("\n")).unwrap();
        }
    }

    #[test]
    fn oracle_scores_well_and_uncertainty_correlates() {
        let tmp = tempfile::tempdir().unwrap();
        let h2 = [[1.0, 0.02, 5.0], [-0.01, 0.98, 3.0], [1e-5, 0.0, 1.0]];
        let h3 = [[0.9, 0.0, -4.0], [0.0, 0.9, 8.0], [0.0, 2e-5, 1.0]];
        write_sequence(tmp.path(), "v_test", &[h2, h3]);
        write_sequence(tmp.path(), "i_test", &[geometry::IDENTITY]);
        let seqs = discover(tmp.path()).unwrap();
        assert_eq!(seqs.len(), 2);
        assert_eq!(seqs[1].targets.len(), 2);
        let cfg = EvalConfig {
            short_side: 120,
            top_k: TOP_K,
            seed: 1,
            max_sequences: None,
            refine: "none".into(),
            dump_dir: None,
            weights: Weighting::None,
        };
        let mut calls = 0;
        let report = evaluate(
            &seqs,
            &mut Oracle { outlier_every: 5 },
            &cfg,
            "oracle",
            tmp.path(),
            &mut |_, _, _| calls += 1,
        )
        .unwrap();
        assert_eq!(calls, 3);
        assert_eq!(report.summaries.len(), 3);
        let all = &report.summaries[0];
        assert_eq!(all.n_pairs, 3);
        assert_eq!(all.n_failed, 0);
        // The outliers are rejected and the noise is symmetric: corner errors well under 3 px.
        assert!(all.auc[0] > 70.0, "{:?}", report.summaries);
        for p in &report.pairs {
            assert!(p.corner_error.unwrap() < 1.5, "{p:?}");
            assert!(p.n_inliers < p.n_matches);
        }
        assert!(
            report.uncertainty.spearman_epe_aleatoric.unwrap() > 0.8,
            "{:?}",
            report.uncertainty
        );
        assert!(report.uncertainty.spearman_epe_confidence.unwrap() < -0.8);
        assert_eq!(report.ransac_threshold_px, 1.0);
    }

    /// Image k of another size than image 1 (as in the HPatches release): exact matches in
    /// original pixels must give a zero corner error after the round trip through input pixels.
    #[test]
    fn different_image_sizes_round_trip() {
        let h_gt = [[0.8, 0.05, 20.0], [-0.03, 0.85, 12.0], [1e-4, 5e-5, 1.0]];
        let (a_size, b_size) = ((900, 600), (640, 512));
        let input = InputSize::fit_shorter(a_size.0, a_size.1, 240).unwrap();
        assert_eq!(
            input,
            InputSize {
                width: 360,
                height: 240
            }
        );
        let mut matches: Vec<Match> = (0..200)
            .map(|i| {
                let a = [
                    f64::from(i % 20) * 40.0 + 30.0,
                    f64::from(i / 20) * 55.0 + 20.0,
                ];
                let b = geometry::apply(&h_gt, a).unwrap();
                Match {
                    a: [a[0] as f32, a[1] as f32],
                    b: [b[0] as f32, b[1] as f32],
                    confidence: 0.9,
                    aleatoric: 0.1,
                    epistemic: 0.1,
                    ..Match::default()
                }
            })
            .collect();
        let cfg = EvalConfig {
            short_side: 240,
            top_k: TOP_K,
            seed: 3,
            max_sequences: None,
            refine: "none".into(),
            dump_dir: None,
            weights: Weighting::None,
        };
        let scored = score_pair(
            &mut matches,
            &h_gt,
            a_size,
            b_size,
            input,
            &cfg,
            &mut Pool::default(),
        );
        assert_eq!(scored.n_inliers, 200);
        assert!(
            scored.corner_error.unwrap() < 0.01,
            "{:?}",
            scored.corner_error
        );
        assert!(scored.median_epe.unwrap() < 1e-3);
    }

    #[test]
    fn real_layout_with_ppm_images() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path().join("v_ppm");
        std::fs::create_dir_all(&d).unwrap();
        for k in 1..=3 {
            image::RgbImage::from_pixel(40, 32, image::Rgb([10, 200, 30]))
                .save(d.join(format!("{k}.ppm")))
                .unwrap();
        }
        for k in 2..=3 {
            std::fs::write(d.join(format!("H_1_{k}")), "1 0 0\n0 1 0\n0 0 1\n").unwrap();
        }
        let seqs = discover(tmp.path()).unwrap();
        assert_eq!(seqs[0].targets.len(), 2);
        assert!(seqs[0].reference.ends_with("1.ppm"));
        let img = image_io::load_gray(&seqs[0].targets[1].1).unwrap();
        assert_eq!(img.size(), (40, 32));
        assert!(img.notes[0].contains("colour"));
    }

    #[test]
    fn top_k_and_failures() {
        let tmp = tempfile::tempdir().unwrap();
        write_sequence(tmp.path(), "s", &[geometry::IDENTITY]);
        let seqs = discover(&tmp.path().join("s")).unwrap();
        assert_eq!(seqs.len(), 1);
        let cfg = EvalConfig {
            short_side: 240,
            top_k: 3,
            seed: 1,
            max_sequences: None,
            refine: "none".into(),
            dump_dir: None,
            weights: Weighting::None,
        };
        let report = evaluate(
            &seqs,
            &mut Oracle { outlier_every: 0 },
            &cfg,
            "oracle",
            tmp.path(),
            &mut |_, _, _| {},
        )
        .unwrap();
        // Three matches cannot give a homography: a failure, AUC 0.
        assert_eq!(report.pairs[0].n_matches, 3);
        assert_eq!(report.pairs[0].corner_error, None);
        assert_eq!(report.summaries[0].auc, [0.0, 0.0, 0.0]);
        assert_eq!(report.summaries[0].n_failed, 1);
        assert_eq!(cfg.ransac_threshold(), 1.5);
    }

    #[test]
    fn discovery_errors() {
        let tmp = tempfile::tempdir().unwrap();
        assert!(discover(&tmp.path().join("nope"))
            .unwrap_err()
            .to_string()
            .contains("does not exist"));
        assert!(discover(tmp.path())
            .unwrap_err()
            .to_string()
            .contains("no HPatches sequences"));
        let d = tmp.path().join("bad");
        std::fs::create_dir_all(&d).unwrap();
        GrayImage::new(16, 16).save(d.join("1.png")).unwrap();
        std::fs::write(d.join("H_1_2"), "1 0 0 0 1 0 0 0 1").unwrap();
        assert!(discover(tmp.path())
            .unwrap_err()
            .to_string()
            .contains("image 2"));
        GrayImage::new(16, 16).save(d.join("2.png")).unwrap();
        std::fs::write(d.join("H_1_2"), "1 0 0 0 1 0 0 0").unwrap();
        assert!(discover(tmp.path())
            .unwrap_err()
            .to_string()
            .contains("nine"));
    }
}
