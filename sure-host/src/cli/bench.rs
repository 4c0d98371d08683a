//! `sure bench`: MACs per stage from the model config, and time per pair on this host.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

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
}

#[derive(Serialize)]
struct Timing {
    reps: usize,
    mean_ms: f64,
    median_ms: f64,
    min_ms: f64,
    n_matches: usize,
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

/// Runs `sure bench`.
pub fn run(args: Args) -> Result<()> {
    let size = InputSize::parse(&args.size)?;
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
        println!("model: {}", model.describe());
        let shape = engine::net_shape(&model)?;
        let mut matcher = engine::open_matcher(&model, size)?;
        let (a, b) = frames(size)?;
        let mut n_matches = matcher.match_frames(&a, &b)?.len();
        let mut times: Vec<Duration> = Vec::with_capacity(args.reps);
        for _ in 0..args.reps {
            let t0 = Instant::now();
            n_matches = matcher.match_frames(&a, &b)?.len();
            times.push(t0.elapsed());
        }
        let mut ms: Vec<f64> = times.iter().map(|t| t.as_secs_f64() * 1e3).collect();
        ms.sort_by(f64::total_cmp);
        let timing = Timing {
            reps: args.reps,
            mean_ms: ms.iter().sum::<f64>() / ms.len() as f64,
            median_ms: ms[ms.len() / 2],
            min_ms: ms[0],
            n_matches,
        };
        (shape, model.describe(), Some(timing))
    };
    let head_rows = timing.as_ref().map_or_else(
        || macs::reference_match_count(size.width as usize, size.height as usize),
        |t| t.n_matches,
    );
    let stages = macs::pair_macs(&shape, size.width as usize, size.height as usize, head_rows);
    let total: u64 = stages.iter().map(StageMacs::total).sum();
    println!(
        "frame pair {size}, MACs per stage (head on {head_rows} matches, {} MACs each):\n",
        shape.head_macs_per_match()
    );
    let mut rows: Vec<Vec<String>> = stages
        .iter()
        .map(|s| {
            vec![
                s.stage.to_string(),
                fmt_m(s.conv),
                fmt_m(s.linear),
                fmt_m(s.attention),
                fmt_m(s.similarity),
                fmt_m(s.total()),
            ]
        })
        .collect();
    rows.push(vec![
        "**total**".into(),
        String::new(),
        String::new(),
        String::new(),
        String::new(),
        fmt_m(total),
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
                "total M"
            ],
            &rows
        )
    );
    if let Some(t) = &timing {
        println!(
            "\ntime per pair on this host (whole pipeline; sure-core has no per-stage timer): mean {:.2} ms, median {:.2} ms, min {:.2} ms over {} runs; {} matches; {:.2} GMAC/s",
            t.mean_ms,
            t.median_ms,
            t.min_ms,
            t.reps,
            t.n_matches,
            total as f64 / (t.median_ms * 1e-3) / 1e9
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
        println!("wrote {}", p.display());
    }
    Ok(())
}
