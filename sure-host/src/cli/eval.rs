//! `sure eval hpatches ROOT`: the HPatches homography protocol (see `sure_host::hpatches`);
//! `sure eval pose ROOT`: relative pose from calibrated pairs (see `sure_host::pose_eval`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use sure_host::engine;
use sure_host::hpatches::{self, EvalConfig, ModelRunner, TOP_K};
use sure_host::report;

/// Benchmarks of `sure eval`.
#[derive(clap::Subcommand)]
pub enum Benchmark {
    /// HPatches: homography AUC@3/5/10 px and the uncertainty/error correlation.
    Hpatches(HpatchesArgs),
    /// Relative pose (MegaDepth-1500 / ScanNet-1500 layouts, the rendered set of
    /// `tools/data.py pose`): pose AUC@5/10/20 degrees.
    Pose(PoseArgs),
}

/// RANSAC's draws of minimal samples (`sure eval pose --sampling`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Sampling {
    Guided,
    Uniform,
}

/// Arguments of `sure eval pose`.
#[derive(clap::Args)]
pub struct PoseArgs {
    /// Data folder: a pairs file (`pairs_calibrated.txt`: name0 name1 K0 K1 R t, or SuperGlue's
    /// name0 name1 rot0 rot1 K0 K1 T_0to1) and the images (in `images/` or beside it).
    pub root: PathBuf,
    /// The pairs file, when it is not one of the default names in ROOT.
    #[arg(long, value_name = "FILE")]
    pub pairs: Option<PathBuf>,
    /// Shorter side of the model input, in pixels.
    #[arg(long, default_value_t = 240)]
    pub short_side: u32,
    /// Model file (.sure or .safetensors); default as for `sure match`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Take the matches from files in DIR instead of the model (one `x0 y0 x1 y1` line per
    /// match, original pixels, centres at i + 0.5; `tools/compare_pose.py` writes SIFT's).
    #[arg(long, value_name = "DIR", conflicts_with = "model")]
    pub matches: Option<PathBuf>,
    /// RANSAC threshold in pixels of the original images (the paper's 0.5).
    #[arg(long, default_value_t = sure_host::pose_eval::THRESHOLD_PX)]
    pub threshold_px: f64,
    /// RANSAC seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Most RANSAC hypotheses (eight-point samples; the adaptive stop usually ends sooner).
    #[arg(long, default_value_t = sure_host::pose_eval::MAX_ITERATIONS)]
    pub max_iterations: usize,
    /// How RANSAC draws its eight-point samples: `guided` takes every other one from the more
    /// certain half of the matches (weight at least the median; the same as uniform without
    /// weights), `uniform` draws every one from all of them.
    #[arg(long, value_enum, default_value_t = Sampling::Guided)]
    pub sampling: Sampling,
    /// Evaluate only the first N pairs.
    #[arg(long, value_name = "N")]
    pub max_pairs: Option<usize>,
    #[command(flatten)]
    pub refine: super::RefineArgs,
    /// How the pose fit weights the matches in its least-squares steps (default:
    /// inverse-variance for the model's matches, which raised AUC@5 on the rendered set from
    /// 82.9 to 86.6 on data/pose-val at S = 240 with uniform draws, 2026-12-22; none for match
    /// files, which carry no uncertainty).
    #[arg(long, value_enum)]
    pub weights: Option<sure_host::hpatches::Weighting>,
    /// Write the full report as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub json: Option<PathBuf>,
    /// Write the markdown summary (also printed) to a file.
    #[arg(long, value_name = "OUT.md")]
    pub markdown: Option<PathBuf>,
}

fn run_pose(args: PoseArgs) -> Result<()> {
    use sure_host::pose_eval::{self, MatchSource, PoseConfig};
    args.refine.check()?;
    if args.short_side < sure_host::image_io::MIN_INPUT_SIDE {
        anyhow::bail!(
            "--short-side {} is below the smallest model input side ({} px)",
            args.short_side,
            sure_host::image_io::MIN_INPUT_SIDE
        );
    }
    if !(args.threshold_px > 0.0 && args.threshold_px.is_finite()) {
        anyhow::bail!(
            "--threshold-px {} must be a positive number",
            args.threshold_px
        );
    }
    use sure_host::hpatches::Weighting;
    let weights = match (&args.matches, args.weights) {
        (Some(_), Some(Weighting::InverseVariance)) => {
            anyhow::bail!("--weights needs the model's uncertainties; match files have none")
        }
        (Some(_), _) => Weighting::None,
        (None, w) => w.unwrap_or(Weighting::InverseVariance),
    };
    super::check_output_paths([args.json.as_ref(), args.markdown.as_ref()])?;
    let pairs = pose_eval::read_pairs(&args.root, args.pairs.as_deref())?;
    let cfg = PoseConfig {
        short_side: args.short_side,
        threshold_px: args.threshold_px,
        seed: args.seed,
        max_iterations: args.max_iterations.max(1),
        guided: args.sampling == Sampling::Guided,
        weights,
        max_pairs: args.max_pairs,
        matches: match &args.matches {
            Some(d) => format!("files in {}", d.display()),
            None => format!("model, refine {}", args.refine.describe()),
        },
    };
    let n = args.max_pairs.unwrap_or(pairs.len()).min(pairs.len());
    let bar = pair_bar(n);
    let mut tick = |_: usize, _: usize, p: &pose_eval::PoseOutcome| {
        bar.inc(1);
        let e = p.error();
        let e = if e.is_finite() {
            format!("{e:.2} deg")
        } else {
            "fail".to_string()
        };
        bar.set_message(format!("{}: {} matches, {e}", p.name0, p.n_matches));
    };
    let report = match &args.matches {
        Some(dir) => {
            if !dir.is_dir() {
                anyhow::bail!("--matches '{}' is not a folder", dir.display());
            }
            let mut src = MatchSource::Files(dir.clone());
            pose_eval::evaluate(&pairs, &mut src, &cfg, &cfg.matches, &args.root, &mut tick)
        }
        None => {
            let model = engine::load_model(args.model.as_deref())?;
            eprintln!("model: {}", model.describe());
            let mut runner = ModelRunner::new(&model)
                .with_refine(args.refine.params())
                .with_filter(args.refine.filter)
                .with_threshold(args.refine.threshold());
            let mut src = MatchSource::Model(&mut runner);
            pose_eval::evaluate(
                &pairs,
                &mut src,
                &cfg,
                &model.describe(),
                &args.root,
                &mut tick,
            )
        }
    };
    bar.finish_and_clear();
    let r = report?;
    write_report(&pose_eval::markdown(&r), &r, &args.markdown, &args.json)
}

/// Arguments of `sure eval hpatches`.
#[derive(clap::Args)]
pub struct HpatchesArgs {
    /// Folder of sequences (HPatches release: `i_*/`, `v_*/` with 1.ppm…6.ppm and H_1_2…H_1_6;
    /// generated sets: the same with .png).
    pub root: PathBuf,
    /// Shorter side of the model input, in pixels (the RANSAC threshold is 3 px at 480, scaled).
    #[arg(long, default_value_t = 240)]
    pub short_side: u32,
    /// Model file (.sure or .safetensors); default as for `sure match`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Matches kept per pair, by confidence.
    #[arg(long, default_value_t = TOP_K)]
    pub top_k: usize,
    /// RANSAC seed (the result is deterministic for a seed).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluate only the first N sequences (by name).
    #[arg(long, value_name = "N")]
    pub max_sequences: Option<usize>,
    #[command(flatten)]
    pub refine: super::RefineArgs,
    /// How the homography fit weights the matches in its least-squares steps.
    #[arg(long, value_enum, default_value_t = sure_host::hpatches::Weighting::None)]
    pub weights: sure_host::hpatches::Weighting,
    /// Write each pair's kept matches and result as JSON into this folder (created), for
    /// tools/crosscheck_geometry.py.
    #[arg(long, value_name = "DIR")]
    pub dump_matches: Option<PathBuf>,
    /// Write the full report (summary, uncertainty analysis, every pair) as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub json: Option<PathBuf>,
    /// Write the markdown summary (also printed) to a file.
    #[arg(long, value_name = "OUT.md")]
    pub markdown: Option<PathBuf>,
}

/// Runs `sure eval`.
pub fn run(b: Benchmark) -> Result<()> {
    let args = match b {
        Benchmark::Hpatches(args) => args,
        Benchmark::Pose(args) => return run_pose(args),
    };
    args.refine.check()?;
    if args.short_side < sure_host::image_io::MIN_INPUT_SIDE {
        anyhow::bail!(
            "--short-side {} is below the smallest model input side ({} px)",
            args.short_side,
            sure_host::image_io::MIN_INPUT_SIDE
        );
    }
    if args.top_k < 4 {
        anyhow::bail!(
            "--top-k {} leaves too few matches for a homography (at least 4)",
            args.top_k
        );
    }
    super::check_output_paths([args.json.as_ref(), args.markdown.as_ref()])?;
    let sequences = hpatches::discover(&args.root)?;
    if let Some(d) = &args.dump_matches {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create '{}'", d.display()))?;
    }
    let model = engine::load_model(args.model.as_deref())?;
    eprintln!("model: {}", model.describe());
    let cfg = EvalConfig {
        short_side: args.short_side,
        top_k: args.top_k,
        seed: args.seed,
        max_sequences: args.max_sequences,
        refine: args.refine.describe(),
        dump_dir: args.dump_matches.clone(),
        weights: args.weights,
    };
    let n_pairs: usize = sequences
        .iter()
        .take(cfg.max_sequences.unwrap_or(usize::MAX))
        .map(|s| s.targets.len())
        .sum();
    let bar = pair_bar(n_pairs);
    eprintln!("refine: {}", args.refine.describe());
    if args.refine.threshold().is_set() {
        let t = args
            .refine
            .threshold()
            .apply(sure_host::engine::coarse_threshold(&model)?);
        eprintln!(
            "coarse threshold: tau_c {} up to {} cells (in place of the model's)",
            t.tau_c, t.cells
        );
    }
    let mut runner = ModelRunner::new(&model)
        .with_refine(args.refine.params())
        .with_filter(args.refine.filter)
        .with_threshold(args.refine.threshold());
    let result = hpatches::evaluate(
        &sequences,
        &mut runner,
        &cfg,
        &model.describe(),
        &args.root,
        &mut |_, _, p| {
            bar.inc(1);
            let err = p
                .corner_error
                .map_or_else(|| "fail".to_string(), |e| format!("{e:.1} px"));
            bar.set_message(format!(
                "{} 1-{}: {} matches, {err}",
                p.sequence, p.k, p.n_matches
            ));
        },
    );
    bar.finish_and_clear();
    let r = result?;
    write_report(&report::eval_markdown(&r), &r, &args.markdown, &args.json)
}

/// The progress bar of an evaluation over `n` pairs.
fn pair_bar(n: usize) -> ProgressBar {
    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} pairs {elapsed_precise} eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// Prints the markdown summary and writes it and the JSON report where asked.
fn write_report<R: serde::Serialize>(
    md: &str,
    r: &R,
    markdown: &Option<PathBuf>,
    json: &Option<PathBuf>,
) -> Result<()> {
    outln!("{md}");
    if let Some(p) = markdown {
        report::write_text(md, p)?;
        eprintln!("wrote {}", p.display());
    }
    if let Some(p) = json {
        report::write_json(r, p)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}
