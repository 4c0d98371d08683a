//! The subcommands, one module each. To add one: a module with `Args` and `run`, a variant in
//! [`Command`] and a line in [`run`].
//!
//! ```text
//! sure match assets/demo/a.png assets/demo/b.png --json m.json --viz m.png --gt assets/demo/H_a_b.txt
//! sure eval hpatches ROOT [--short-side 240] [--json r.json] [--markdown r.md] [--dump-matches DIR]
//! sure bench [--size 320x240] [--reps 10]      sure bench --macs-only tiny --size 160x120
//! sure import tests/golden/tiny_random.safetensors models/sure-tiny-f32.sure
//! ```
//!
//! Behaviour a user should know:
//! - Model: `--model FILE` (`.sure` blob or `.safetensors` export, imported in memory); without
//!   it the first of `models/sure-tiny-int8.sure`, `models/sure-tiny-f32.sure`,
//!   `tests/golden/tiny_random.safetensors` that exists (in the current folder, then in the
//!   source tree). A file whose name contains `random` is announced as untrained.
//! - Input size: image A's longer side becomes `--max-side` (320), aspect kept, both sides
//!   rounded to multiples of 8 (at least 24, at most 2048); `--size WxH` fixes it. Image B is
//!   resized to the same size. Output coordinates are in pixels of the original images.
//! - Images: PNG, JPEG, PGM/PPM. Colour becomes gray (Rec. 709 luma) and 16-bit becomes 8-bit
//!   (scaled), each with a note. Refused with a one-line error: a side under 8 px (one coarse
//!   cell), a side over 16384 px or more than 64 megapixels (checked on the header, before
//!   decoding), truncated or non-image files.
//! - Output files (`--json`, `--viz`, `--markdown`, the blob of `import` / `quantize`): their
//!   folder must exist and the path must not be a folder, checked before any work.
//! - Errors: one line `error: …` on stderr, exit status 1; usage errors exit with 2.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};

/// `println!` that returns an error instead of panicking when stdout is closed
/// (`sure match … | head`); `main` exits quietly on a broken pipe.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout().lock(), $($arg)*)?;
    }};
}

mod bench;
mod compare;
mod debug;
mod eval;
mod import;
mod match_cmd;
mod quantize;

/// Refuses an output path that cannot be written, before any work: its folder must exist and
/// be a folder, and the path must not be an existing folder. (Permissions and a full disk are
/// still only found on writing.)
pub fn check_output_path(p: &Path) -> Result<()> {
    let shown = p.display();
    if p.is_dir() {
        bail!("cannot write '{shown}': it is a directory; give a file name");
    }
    let parent = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    match std::fs::metadata(parent) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => bail!(
            "cannot write '{shown}': '{}' is not a directory",
            parent.display()
        ),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => bail!(
            "cannot write '{shown}': directory '{}' does not exist",
            parent.display()
        ),
        Err(e) => bail!("cannot write '{shown}': '{}': {e}", parent.display()),
    }
}

/// [`check_output_path`] for each optional output.
pub fn check_output_paths<'a>(paths: impl IntoIterator<Item = Option<&'a PathBuf>>) -> Result<()> {
    paths
        .into_iter()
        .flatten()
        .try_for_each(|p| check_output_path(p))
}

/// The sub-pixel refinement after the network (`sure_core::refine`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RefineMode {
    /// Affine Lucas-Kanade with gain and bias on the resized images (sub-pixel B points).
    #[value(alias = "lk")]
    Affine,
    /// Translation-only Lucas-Kanade with gain and bias (cheaper, less precise under rotation
    /// and scale).
    Translation,
    /// The network's positions as they are (the paper's output).
    None,
}

/// `--refine` and `--refine-radius`, shared by `sure match` and `sure eval`.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct RefineArgs {
    /// Sub-pixel refinement of the matches after the network.
    #[arg(long, value_enum, default_value_t = RefineMode::Affine)]
    pub refine: RefineMode,
    /// Window radius of the refinement (window 2r+1 pixels square, 1 to 7).
    #[arg(long, default_value_t = 7, value_name = "R",
          value_parser = clap::value_parser!(u8).range(1..=7))]
    pub refine_radius: u8,
    /// Smallest eigenvalue of the A patch's structure tensor per pixel (gray levels² / px²)
    /// below which a match keeps the network's position (textureless patch).
    #[arg(long, default_value_t = 0.5, value_name = "E")]
    pub refine_min_eigen: f32,
    /// Stop a match's Gauss-Newton steps once a step moves its point less than this (pixels of
    /// the matcher's input).
    #[arg(long, default_value_t = sure_host::engine::RefineParams::DEFAULT.eps, value_name = "PX")]
    pub refine_eps: f32,
    /// Most Gauss-Newton steps per match.
    #[arg(long, default_value_t = sure_host::engine::RefineParams::DEFAULT.max_iters, value_name = "N",
          value_parser = clap::value_parser!(u32).range(1..=100))]
    pub refine_max_iters: u32,
    /// Refine at most this many matches per pair, the most confident first (coarse P); the
    /// others keep the network's point (refinement code `skipped`). 0: every match. Bounds
    /// the refinement's cost on a robot (`refine_max=` of the firmware's matcher).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub refine_max_matches: u32,
    /// Coarse threshold in place of the model's `tau_c` (0.2 for sure-tiny): a mutual nearest
    /// neighbour of the dual softmax becomes a match above it, on grids of up to
    /// `tau_c_cells` cells per image (docs/MODEL.md, "Coarse threshold").
    #[arg(long, value_name = "P")]
    pub tau_c: Option<f32>,
    /// Grid (cells per image, an input's (W/8)·(H/8)) in place of the model's `tau_c_cells`
    /// above which the coarse threshold falls as `tau_c (cells / ((W/8)·(H/8)))^2`, the dual
    /// softmax's uniform level, whose probabilities fall as the grid grows; 0 keeps `tau_c` at
    /// every size.
    #[arg(long, value_name = "CELLS",
          value_parser = clap::value_parser!(u32).range(0..=i64::from(sure_core::blob::MAX_TAU_C_CELLS)))]
    pub tau_c_cells: Option<u32>,
    /// Where the uncertainty filter (the model's quantiles of u_a and u_e, 0.95 by default)
    /// runs: `final` after the refinement, on the uncertainties of the points that go out;
    /// `network` inside the matcher on the network's own uncertainties, before the refinement
    /// (the paper's order).
    #[arg(long, value_enum, default_value_t = sure_host::engine::FilterMode::Final)]
    pub filter: sure_host::engine::FilterMode,
}

impl RefineArgs {
    /// Refuses combinations the refinement cannot run, before any image is read.
    pub fn check(&self) -> anyhow::Result<()> {
        let min = sure_core::refine::MIN_AFFINE_RADIUS;
        if self.refine == RefineMode::Affine && usize::from(self.refine_radius) < min {
            anyhow::bail!(
                "--refine-radius {} is too small for --refine affine (6 parameters need at least \
                 radius {min}, a {w}x{w} window); use --refine translation for a 3x3 window",
                self.refine_radius,
                w = 2 * min + 1
            );
        }
        if !self.refine_min_eigen.is_finite() || self.refine_min_eigen < 0.0 {
            anyhow::bail!(
                "--refine-min-eigen {} must be a finite number >= 0",
                self.refine_min_eigen
            );
        }
        if let Some(t) = self.tau_c {
            if !t.is_finite() || !(0.0..1.0).contains(&t) {
                anyhow::bail!("--tau-c {t} must be a probability in [0, 1)");
            }
        }
        if !self.refine_eps.is_finite() || self.refine_eps <= 0.0 {
            anyhow::bail!(
                "--refine-eps {} must be a finite number > 0",
                self.refine_eps
            );
        }
        Ok(())
    }

    /// The coarse-threshold fields given on the command line.
    pub fn threshold(&self) -> sure_host::engine::ThresholdOverride {
        sure_host::engine::ThresholdOverride {
            tau_c: self.tau_c,
            cells: self.tau_c_cells,
        }
    }

    /// The refinement parameters, or `None` for `--refine none`.
    pub fn params(&self) -> Option<sure_host::engine::RefineParams> {
        use sure_host::engine::{Motion, RefineParams};
        let motion = match self.refine {
            RefineMode::Affine => Motion::Affine,
            RefineMode::Translation => Motion::Translation,
            RefineMode::None => return None,
        };
        Some(RefineParams {
            motion,
            radius: usize::from(self.refine_radius),
            min_eigen: self.refine_min_eigen,
            eps: self.refine_eps,
            max_iters: self.refine_max_iters,
            max_matches: self.refine_max_matches,
            ..Default::default()
        })
    }

    /// In words, for reports.
    pub fn describe(&self) -> String {
        match self.params() {
            None => "none".to_string(),
            Some(p) => format!(
                "lk {5}{6} {0}x{0} window, {1} iterations, eps {2} px, max shift {3} px, min eigenvalue {4}{7}",
                2 * p.radius + 1,
                p.max_iters,
                p.eps,
                p.max_shift,
                p.min_eigen,
                match p.motion {
                    sure_host::engine::Motion::Affine => "affine",
                    sure_host::engine::Motion::Translation => "translation",
                },
                if p.gain_bias { " gain-bias" } else { "" },
                if p.max_matches > 0 {
                    format!(", at most {} matches", p.max_matches)
                } else {
                    String::new()
                },
            ),
        }
    }
}

/// SURE feature matching with uncertainty, for microcontrollers: host tools.
#[derive(Parser)]
#[command(name = "sure", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Match two images, print a summary, write JSON and a picture.
    Match(match_cmd::Args),
    /// Evaluate on a benchmark (HPatches homographies).
    #[command(subcommand)]
    Eval(eval::Benchmark),
    /// Time and count MACs per stage for a model and frame size.
    Bench(bench::Args),
    /// Convert a safetensors export (tools/export.py) to a .sure blob.
    Import(import::Args),
    /// Quantize a float model to int8 (calibrated) or f16.
    Quantize(quantize::Args),
    /// Measure a quantized model against its float model on image pairs.
    Compare(compare::Args),
    /// Developer checks (geometry cross-checks against OpenCV).
    #[command(hide = true, subcommand)]
    Debug(debug::Command),
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Match(a) => match_cmd::run(a),
        Command::Eval(b) => eval::run(b),
        Command::Bench(a) => bench::run(a),
        Command::Import(a) => import::run(a),
        Command::Quantize(a) => quantize::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Debug(c) => debug::run(c),
    }
}
