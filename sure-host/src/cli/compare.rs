//! `sure compare FLOAT QUANT DIR`: measures a quantized model against its float model on image
//! pairs (see `sure_host::compare`); tolerances make it fail.

use std::path::PathBuf;

use anyhow::{bail, Result};
use indicatif::{ProgressBar, ProgressStyle};

use sure_host::compare::{self, Tolerances};
use sure_host::engine;
use sure_host::image_io::InputSize;
use sure_host::quantize;
use sure_host::report;

/// Arguments of `sure compare`.
#[derive(clap::Args)]
pub struct Args {
    /// The float model: an f32 .sure blob or a .safetensors export.
    pub float: PathBuf,
    /// The quantized model (int8 or f16 .sure); an f32 model is refused.
    pub quant: PathBuf,
    /// Image pairs: HPatches-format sequences, or NAME_a.png + NAME_b.png [+ NAME_H.txt].
    pub dir: PathBuf,
    /// Model input size (both images of a pair are resized to it).
    #[arg(long, default_value = "320x240")]
    pub size: String,
    /// RANSAC seeds the AUCs are averaged over (one pair crossing a threshold moves one seed's
    /// AUC by 100/150 points at 150 pairs; the report gives the per-seed range of the drop).
    #[arg(long, default_value_t = sure_host::compare::AUC_SEEDS, value_name = "N",
          value_parser = clap::value_parser!(u64).range(1..=64))]
    pub seeds: u64,
    /// Largest median coordinate difference on shared matches (px).
    #[arg(long)]
    pub max_median_px: Option<f64>,
    /// Largest 95th-percentile coordinate difference (px).
    #[arg(long)]
    pub max_p95_px: Option<f64>,
    /// Largest drop of AUC@5 px, float minus quantized (points).
    #[arg(long)]
    pub max_auc5_drop: Option<f64>,
    /// Smallest coarse-match Jaccard.
    #[arg(long)]
    pub min_jaccard: Option<f64>,
    /// Smallest Spearman correlation of u_a.
    #[arg(long)]
    pub min_spearman_ua: Option<f64>,
    /// Smallest Spearman correlation of u_e.
    #[arg(long)]
    pub min_spearman_ue: Option<f64>,
    /// Largest median |u_quant / u_float - 1| on shared matches, for u_a and for u_e.
    #[arg(long)]
    pub max_u_ratio_dev: Option<f64>,
    /// Write the report as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the report as Markdown.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
}

/// Runs `sure compare`.
pub fn run(args: Args) -> Result<()> {
    let input = InputSize::parse(&args.size)?;
    super::check_output_paths([args.json.as_ref(), args.markdown.as_ref()])?;
    let float = engine::load_model(Some(&args.float))?;
    if float.precision != "f32" {
        bail!(
            "the first model must be an f32 model (.sure f32 blob or .safetensors export); \
             '{}' is {}",
            args.float.display(),
            float.precision
        );
    }
    let quant = engine::load_model(Some(&args.quant))?;
    if quant.precision == "f32" {
        bail!(
            "the second model must be a quantized model (int8 or f16 .sure, from sure quantize); \
             '{}' is f32, and comparing a float model with a float model is no quantization check",
            args.quant.display()
        );
    }
    let pairs = compare::discover_pairs(&args.dir)?;
    let mut fm = quantize::open_any(&float, input)?;
    let mut qm = quantize::open_any(&quant, input)?;
    let bar = ProgressBar::new(pairs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} pairs {elapsed_precise}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let names = (
        args.float.display().to_string(),
        args.quant.display().to_string(),
    );
    let mut r = compare::compare(
        fm.as_mut(),
        qm.as_mut(),
        &pairs,
        (&names.0, &names.1),
        args.seeds,
        &mut |_, _| bar.inc(1),
    )?;
    bar.finish_and_clear();
    let tol = Tolerances {
        max_median_px: args.max_median_px,
        max_p95_px: args.max_p95_px,
        min_jaccard: args.min_jaccard,
        min_spearman_ua: args.min_spearman_ua,
        min_spearman_ue: args.min_spearman_ue,
        max_auc5_drop: args.max_auc5_drop,
        max_u_ratio_dev: args.max_u_ratio_dev,
    };
    compare::check(&mut r, &tol);
    let md = compare::markdown(&r);
    print!("{md}");
    println!(
        "blob sizes: float {} bytes, quantized {} bytes (ratio {:.3})",
        float.blob.as_slice().len(),
        quant.blob.as_slice().len(),
        quant.blob.as_slice().len() as f64 / float.blob.as_slice().len() as f64
    );
    if let Some(p) = &args.json {
        report::write_json(&r, p)?;
    }
    if let Some(p) = &args.markdown {
        report::write_text(&md, p)?;
    }
    if !r.violations.is_empty() {
        bail!(
            "{} tolerance(s) violated: {}",
            r.violations.len(),
            r.violations.join("; ")
        );
    }
    Ok(())
}
