//! `sure bench`: MACs per stage from the model config, and time per pair on this host.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use image::GrayImage;
use serde::Serialize;

use sure_host::engine;
use sure_host::image_io::{self, InputSize};
use sure_host::macs::{self, NetShape, StageMacs};
use sure_host::report;

/// Arguments of `sure bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Model file (.sure or .safetensors); default as for `sure match`.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Frame size WxH (multiples of 8).
    #[arg(long, default_value = "320x240", value_name = "WxH")]
    pub size: String,
    /// Timed runs (after one warm-up run).
    #[arg(long, default_value_t = 10)]
    pub reps: usize,
    /// Only count MACs, for a named config (`tiny`, `paper`), without a model or timing.
    #[arg(long, value_name = "CONFIG")]
    pub macs_only: Option<String>,
    /// Write the results as JSON.
    #[arg(long, value_name = "OUT.json")]
    pub json: Option<PathBuf>,
    #[command(flatten)]
    pub refine: super::RefineArgs,
}

#[derive(Serialize)]
struct Timing {
    reps: usize,
    mean_ms: f64,
    median_ms: f64,
    min_ms: f64,
    n_matches: usize,
    /// Median time per stage over the runs, ms (stages as sure-core traces them).
    stage_median_ms: Vec<(String, f64)>,
}

#[derive(Serialize)]
struct BenchOut {
    model: String,
    size: String,
    macs: Vec<StageMacs>,
    macs_total: u64,
    head_macs_per_match: u64,
    head_rows: usize,
    timing: Option<Timing>,
}

/// The demo pair when it is there (so the head sees a realistic match count), else a
/// deterministic texture and its shifted copy.
fn frames(size: InputSize) -> Result<(GrayImage, GrayImage)> {
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/demo");
    let (a, b) = (demo.join("a.png"), demo.join("b.png"));
    if a.is_file() && b.is_file() {
        let (a, b) = (image_io::load_gray(&a)?, image_io::load_gray(&b)?);
        return Ok((
            image_io::resize_to(&a.gray, size),
            image_io::resize_to(&b.gray, size),
        ));
    }
    let tex = |dx: u32| {
        GrayImage::from_fn(size.width, size.height, move |x, y| {
            image::Luma([((((x + dx) * 37) ^ (y * 91)).wrapping_mul(2_654_435_761) >> 24) as u8])
        })
    };
    Ok((tex(0), tex(8)))
}

fn fmt_m(v: u64) -> String {
    format!("{:.2}", v as f64 / 1e6)
}

fn median(v: &[f64]) -> f64 {
    sure_host::stats::median(v).unwrap_or(0.0)
}

/// Runs `sure bench`.
pub fn run(args: Args) -> Result<()> {
    args.refine.check()?;
    let size = InputSize::parse(&args.size)?;
    super::check_output_paths([args.json.as_ref()])?;
    let (shape, model_name, timing) = if let Some(name) = &args.macs_only {
        let shape = match name.as_str() {
            "tiny" => NetShape::tiny(),
            "paper" => NetShape::paper(),
            other => anyhow::bail!("unknown config '{other}' (known: tiny, paper)"),
        };
        (shape, format!("config {name}"), None)
    } else {
        if args.reps == 0 {
            anyhow::bail!("--reps must be at least 1");
        }
        let model = engine::load_model(args.model.as_deref())?;
        outln!("model: {}", model.describe());
        let shape = engine::net_shape(&model)?;
        let mut matcher = engine::open_matcher(&model, size)?;
        let (a, b) = frames(size)?;
        let mut n_matches = matcher.match_frames(&a, &b)?.len();
        let mut totals = Vec::with_capacity(args.reps);
        let mut per_stage: Vec<(&'static str, Vec<f64>)> = Vec::new();
        let refine = args.refine.params();
        for _ in 0..args.reps {
            let t0 = Instant::now();
            let mut ms = matcher.match_frames(&a, &b)?;
            let mut stages = matcher
                .stage_times()
                .map(|t| t.stages.clone())
                .unwrap_or_default();
            if let Some(p) = &refine {
                let r = engine::refine_in_input(&a, &b, &mut ms, p)?;
                stages.push(("refine", r.time));
            }
            totals.push(t0.elapsed().as_secs_f64() * 1e3);
            n_matches = ms.len();
            for (name, d) in stages {
                match per_stage.iter_mut().find(|(n, _)| *n == name) {
                    Some((_, v)) => v.push(d.as_secs_f64() * 1e3),
                    None => per_stage.push((name, vec![d.as_secs_f64() * 1e3])),
                }
            }
        }
        let mean_ms = totals.iter().sum::<f64>() / totals.len() as f64;
        let min_ms = totals.iter().copied().fold(f64::INFINITY, f64::min);
        let timing = Timing {
            reps: args.reps,
            mean_ms,
            median_ms: median(&totals),
            min_ms,
            n_matches,
            stage_median_ms: per_stage
                .into_iter()
                .map(|(n, v)| (n.to_string(), median(&v)))
                .collect(),
        };
        (shape, model.describe(), Some(timing))
    };
    let head_rows = timing.as_ref().map_or_else(
        || macs::reference_match_count(size.width as usize, size.height as usize),
        |t| t.n_matches,
    );
    let stages = macs::pair_macs(&shape, size.width as usize, size.height as usize, head_rows);
    let total: u64 = stages.iter().map(StageMacs::total).sum();
    let head_note = if timing.is_some() {
        "the matches found; the head also runs on the few the filter then drops"
    } else {
        "0.35 of the cells, as tools/sure_ref/model.py assumes"
    };
    outln!(
        "frame pair {size}; MACs counted as tools/sure_ref/model.py counts them (head on {head_rows} rows: {head_note}; {} MACs each):\n",
        shape.head_macs_per_match()
    );
    let stage_ms = |name: &str| {
        timing.as_ref().and_then(|t| {
            t.stage_median_ms
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| *v)
        })
    };
    let mut names: Vec<String> = stages.iter().map(|s| s.stage.to_string()).collect();
    if let Some(t) = &timing {
        for (n, _) in &t.stage_median_ms {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
    }
    let mut rows = Vec::new();
    for name in &names {
        let m = stages.iter().find(|s| s.stage == name);
        let ms = stage_ms(name);
        let rate = match (m, ms) {
            (Some(m), Some(ms)) if ms > 0.0 && m.total() > 0 => {
                format!("{:.2}", m.total() as f64 / (ms * 1e-3) / 1e9)
            }
            _ => String::new(),
        };
        rows.push(vec![
            name.clone(),
            m.map_or_else(String::new, |m| fmt_m(m.conv)),
            m.map_or_else(String::new, |m| fmt_m(m.linear)),
            m.map_or_else(String::new, |m| fmt_m(m.attention)),
            m.map_or_else(String::new, |m| fmt_m(m.similarity)),
            m.map_or_else(|| "0".into(), |m| fmt_m(m.total())),
            ms.map_or_else(String::new, |v| format!("{v:.2}")),
            rate,
        ]);
    }
    let total_ms = timing.as_ref().map(|t| t.median_ms);
    rows.push(vec![
        "**total**".into(),
        String::new(),
        String::new(),
        String::new(),
        String::new(),
        fmt_m(total),
        total_ms.map_or_else(String::new, |v| format!("{v:.2}")),
        total_ms.map_or_else(String::new, |v| {
            format!("{:.2}", total as f64 / (v * 1e-3) / 1e9)
        }),
    ]);
    print!(
        "{}",
        report::table(
            &[
                "stage",
                "conv M",
                "linear M",
                "attention M",
                "similarity M",
                "total M MACs",
                "median ms",
                "GMAC/s"
            ],
            &rows
        )
    );
    if let Some(t) = &timing {
        outln!(
            "\nwhole pair (host, {} runs after one warm-up): mean {:.2} ms, median {:.2} ms, min {:.2} ms; {} matches",
            t.reps, t.mean_ms, t.median_ms, t.min_ms, t.n_matches
        );
    }
    if let Some(p) = &args.json {
        let out = BenchOut {
            model: model_name,
            size: size.to_string(),
            macs_total: total,
            head_macs_per_match: shape.head_macs_per_match(),
            head_rows,
            macs: stages,
            timing,
        };
        report::write_json(&out, p)?;
        outln!("wrote {}", p.display());
    }
    Ok(())
}
