//! `sure quantize FLOAT CALIB_DIR --out OUT.sure [--dtype int8|f16]`: post-training
//! quantization (see `sure_host::quantize`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use sure_core::quantized::{Precision, Site};
use sure_core::Model;
use sure_host::engine;
use sure_host::image_io::InputSize;
use sure_host::quantize::{self, Criterion, CriterionResult, QuantizeConfig, QuantizeReport};
use sure_host::report;

/// Target precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Dtype {
    Int8,
    F16,
}

/// Activation-scale criterion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CriterionArg {
    /// Measure every criterion on held-out pairs and keep the one whose matches are closest to
    /// float (median, p95, Jaccard; p99.99 among ties).
    Auto,
    Max,
    #[value(name = "p99.99")]
    P9999,
    Mse,
}

/// Arguments of `sure quantize`.
#[derive(clap::Args)]
pub struct Args {
    /// The float model (.sure or .safetensors).
    pub float: PathBuf,
    /// Calibration images: an image pool (with train/ and val/; default data/pool if it exists),
    /// HPatches-format sequences, or a folder of images.
    pub calib_dir: Option<PathBuf>,
    /// The blob to write.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "int8")]
    pub dtype: Dtype,
    /// Model input size for calibration.
    #[arg(long, default_value = "320x240")]
    pub size: String,
    /// Calibration pairs (at least 100 recommended).
    #[arg(long, default_value_t = 128)]
    pub pairs: usize,
    /// Held-out pairs on which the scale criteria are compared (their coordinates; 24 pairs
    /// moved the Jaccard of one criterion by 0.05 against the 150 val pairs).
    #[arg(long, default_value_t = 64)]
    pub eval_pairs: usize,
    #[arg(long, value_enum, default_value = "auto")]
    pub criterion: CriterionArg,
    /// Seed of the calibration homographies.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the report as Markdown.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
}

fn bar(n: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(n as u64);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed_precise}} eta {{eta}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

fn opt(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |x| format!("{x:.4}"))
}

/// Runs `sure quantize`.
pub fn run(args: Args) -> Result<()> {
    super::check_output_paths([Some(&args.out), args.json.as_ref(), args.markdown.as_ref()])?;
    let float = engine::load_model(Some(&args.float))?;
    if quantize::precision(float.blob.as_slice())? != Precision::F32 {
        bail!(
            "'{}' is already quantized; quantize a float model",
            args.float.display()
        );
    }
    let model = Model::from_bytes(float.blob.as_slice()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let input = InputSize::parse(&args.size)?;
    if args.dtype == Dtype::F16 {
        let blob = quantize::f16_blob(&model)?;
        std::fs::write(&args.out, &blob)
            .with_context(|| format!("cannot write '{}'", args.out.display()))?;
        println!(
            "wrote {} (f16, {} bytes; float {} bytes)",
            args.out.display(),
            blob.len(),
            float.blob.as_slice().len()
        );
        return Ok(());
    }
    let pool = PathBuf::from("data/pool");
    let dir = match args.calib_dir.as_deref() {
        Some(d) => d,
        None if pool.is_dir() => pool.as_path(),
        None => bail!("int8 needs a calibration folder (CALIB_DIR; the default data/pool does not exist: run tools/data.py)"),
    };
    if args.pairs == 0 || args.eval_pairs == 0 {
        bail!("--pairs and --eval-pairs must be positive");
    }
    if args.pairs < 100 {
        eprintln!(
            "warning: {} calibration pairs; at least 100 are recommended",
            args.pairs
        );
    }
    let (calib, held_out) = quantize::sources(dir)?;
    println!(
        "calibration: {}; held out: {}",
        calib.describe(),
        held_out.describe()
    );
    let b = bar(args.pairs, "calibration pairs");
    let cal = quantize::calibrate(
        float.blob.as_slice(),
        &calib,
        args.pairs,
        args.seed,
        input,
        &mut |_| b.inc(1),
    )?;
    b.finish_and_clear();
    let criteria: Vec<Criterion> = match args.criterion {
        CriterionArg::Auto => Criterion::ALL.to_vec(),
        CriterionArg::Max => vec![Criterion::Max],
        CriterionArg::P9999 => vec![Criterion::P9999],
        CriterionArg::Mse => vec![Criterion::Mse],
    };
    let eval_seed = args.seed.wrapping_add(0x5E_ED0F_4E1D);
    let mut results = Vec::new();
    let mut candidates: Vec<(Criterion, f64, Vec<u8>, Vec<f32>)> = Vec::new();
    for c in criteria {
        let scales = c.scales(&cal);
        let blob = quantize::int8_blob(&model, &scales)?;
        let r = if args.criterion == CriterionArg::Auto {
            let b = bar(args.eval_pairs, &format!("held-out pairs ({})", c.name()));
            let r =
                quantize::score_blob(&float, &blob, &held_out, args.eval_pairs, eval_seed, input)?;
            b.finish_and_clear();
            Some(r)
        } else {
            None
        };
        let score = r.as_ref().map_or(0.0, quantize::choice_score);
        if let Some(r) = &r {
            results.push(CriterionResult {
                criterion: c,
                jaccard: r.jaccard,
                median_px: r.median_px,
                p95_px: r.p95_px,
                auc_float: r.auc_float,
                auc_quant: r.auc_quant,
                score,
            });
        }
        candidates.push((c, score, blob, scales));
    }
    let scored: Vec<(Criterion, f64)> = candidates.iter().map(|c| (c.0, c.1)).collect();
    let chosen = quantize::choose(&scored).context("no criterion")?;
    let (_, _, blob, scales) = candidates
        .into_iter()
        .find(|c| c.0 == chosen)
        .context("no criterion")?;
    std::fs::write(&args.out, &blob)
        .with_context(|| format!("cannot write '{}'", args.out.display()))?;
    let cfg = model.config();
    let rep = QuantizeReport {
        config: QuantizeConfig {
            dtype: "int8".into(),
            input: [input.width, input.height],
            pairs: args.pairs,
            eval_pairs: args.eval_pairs,
            seed: args.seed,
        },
        calibration: calib.describe(),
        held_out: held_out.describe(),
        criteria: results,
        chosen: Some(chosen),
        scales: (0..scales.len())
            .map(|k| {
                (
                    Site::from_index(cfg, k)
                        .map_or(String::new(), |s| s.name().as_str().to_string()),
                    scales[k],
                )
            })
            .collect(),
        float_bytes: float.blob.as_slice().len(),
        out_bytes: blob.len(),
    };
    let md = markdown(&rep);
    print!("{md}");
    println!(
        "wrote {} (int8, criterion {}, {} bytes)",
        args.out.display(),
        chosen.name(),
        blob.len()
    );
    if let Some(p) = &args.json {
        report::write_json(&rep, p)?;
    }
    if let Some(p) = &args.markdown {
        report::write_text(&md, p)?;
    }
    Ok(())
}

fn markdown(r: &QuantizeReport) -> String {
    let auc = |a: Option<[f64; 3]>| a.map_or("n/a".into(), |a| format!("{:.2}", a[1]));
    let rows: Vec<Vec<String>> = r
        .criteria
        .iter()
        .map(|c| {
            vec![
                c.criterion.name().to_string(),
                format!("{:.4}", c.jaccard),
                opt(c.median_px),
                opt(c.p95_px),
                auc(c.auc_float),
                auc(c.auc_quant),
                format!("{:.4}", c.score),
            ]
        })
        .collect();
    let mut s = format!(
        "# sure quantize (int8)\n\ncalibration: {} ({} pairs at {}x{}); held out: {} ({} pairs)\n\n",
        r.calibration, r.config.pairs, r.config.input[0], r.config.input[1], r.held_out, r.config.eval_pairs
    );
    if !rows.is_empty() {
        s.push_str(&report::table(
            &[
                "criterion",
                "Jaccard",
                "median px",
                "p95 px",
                "AUC@5 float",
                "AUC@5 int8",
                "score: median + p95/4 + 8 (1 - J), lower is better",
            ],
            &rows,
        ));
        s.push_str(&format!(
            "\nScores within {} of the best are ties, kept in the order p99.99, max, mse; the AUC@5 \
             columns are reported, not used (RANSAC noise on {} pairs).\n",
            quantize::CHOICE_TIE,
            r.config.eval_pairs
        ));
        s.push('\n');
    }
    s.push_str(&format!(
        "chosen: {}; blob {} bytes (float {} bytes, ratio {:.3})\n",
        r.chosen.map_or("?", |c| c.name()),
        r.out_bytes,
        r.float_bytes,
        r.out_bytes as f64 / r.float_bytes as f64
    ));
    s
}
