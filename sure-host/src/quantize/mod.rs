//! Post-training quantization: calibration, activation-scale criteria, and the int8 and f16
//! blobs; and the `PairMatcher` of `sure_core::quantized::QuantMatcher`.
//!
//! 1. **Calibration.** The float model runs through the quantized matcher's f32 path (the
//!    same stages as the int8 path) with a `Trace` (`observe`) that histograms `|x|` at every
//!    quantization site (`sure_core::quantized::Site`), over `--pairs` image pairs (default
//!    128). Pairs come from a folder: the project's Debian image pool (`data/pool`, its `train/`
//!    images; `val/` for the criterion choice), HPatches-format sequences, or plain images.
//!    Single images become pairs through a random homography (corners moved by up to 15 % of
//!    the side, seeded), rendered by bilinear warping.
//! 2. **Scales.** Every site gets a clip value by each criterion — `max`, `p99.99` (the
//!    99.99th percentile of `|x|`) and `mse` (the clip minimizing the histogram's expected
//!    squared error: clipping beyond it plus uniform rounding noise `(c/127)^2/12` inside) —
//!    and the scale `clip / 127`.
//! 3. **Choice.** Each criterion's int8 blob is compared with the float model on held-out
//!    pairs and scored on the matches' coordinates ([`choice_score`]:
//!    `median + p95 / 4 + 8 px x (1 - Jaccard)`, in model-input pixels; a coarse match that
//!    differs costs about a cell). Criteria within [`CHOICE_TIE`] of the best count as tied and
//!    the first of [`Criterion::PREFERENCE`] among them is kept. The AUC@5 drop is reported, not
//!    used: on a few dozen pairs RANSAC alone moves it by points (an f16 model 0.006 px from
//!    float moved it by -3.0 to +2.6 points per seed), so it picked between near-identical
//!    criteria on noise.
//! 4. **Blobs.** int8: per-output-channel symmetric weights (`max |w| / 127`), int32 biases at
//!    `s_w s_in`, per-site activation scales, Q31 multipliers and shifts (`sure_core::quant`),
//!    layer norms in f32 (see `sure_core::quantized::sites` for the tensor names). f16: every
//!    tensor rounded to IEEE half.
//!
//! Files: `pairs.rs` (1: the calibration and held-out pairs), `criteria.rs` (2: histograms,
//! criteria, the calibrating and fake-quantizing traces, the sensitivity study), `blobs.rs` (4),
//! this file (3: the choice, and the command's driver), `tests.rs`.

use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use image::GrayImage;
use serde::Serialize;
use sure_core::blob::{for_each_required, TensorKey, TensorKind};
use sure_core::quant::{Requant, PIXEL_SCALE, PROB_SCALE};
use sure_core::quantized::sites::{self, role, x_site, WeightRole};
use sure_core::quantized::{quant_arena_bytes, Precision, QuantMatcher, Site, Trace};
use sure_core::{Config, DType, Frame, Model};

use crate::blob_writer::{BlobWriter, TensorSpec};
use crate::compare::{self, LoadedPair};
use crate::engine::{self, AlignedBytes, Match, ModelFile, PairMatcher, ThresholdOverride};
use crate::geometry::{self, Mat3};
use crate::hpatches;
use crate::image_io::{self, InputSize};

fn core_err(e: sure_core::Error) -> anyhow::Error {
    anyhow!("{e}")
}

/// The precision of a blob.
pub fn precision(blob: &[u8]) -> Result<Precision> {
    let model = Model::from_bytes(blob).map_err(|e| anyhow!("{e}"))?;
    Precision::of(&model).map_err(core_err)
}

/// `sure_core::quantized::QuantMatcher` as a [`PairMatcher`] (any precision).
pub struct QuantPairMatcher<'m> {
    model: Model<'m>,
    arena: AlignedBytes,
    size: InputSize,
    out: Vec<sure_core::Match>,
    filter_on: bool,
    threshold: ThresholdOverride,
}

impl<'m> QuantPairMatcher<'m> {
    /// Plans the quantized matcher of `blob` at `size`.
    pub fn new(blob: &'m [u8], size: InputSize) -> Result<Self> {
        let model = Model::from_bytes(blob).map_err(|e| anyhow!("{e}"))?;
        let p = Precision::of(&model).map_err(core_err)?;
        let (w, h) = (size.width as usize, size.height as usize);
        let bytes = quant_arena_bytes(model.config(), w, h, p == Precision::I8);
        let mut arena = AlignedBytes::zeroed(bytes.max(16));
        let max = QuantMatcher::new(&model, arena.as_mut_slice(), w, h)
            .map_err(|e| anyhow!("cannot plan the quantized matcher at {size}: {e}"))?
            .max_matches();
        Ok(QuantPairMatcher {
            model,
            arena,
            size,
            out: vec![sure_core::Match::default(); max],
            filter_on: true,
            threshold: ThresholdOverride::default(),
        })
    }

    /// Matches two frames, reporting the f32 activations to `obs` (f32 and f16 models).
    pub fn match_observed(
        &mut self,
        a: &GrayImage,
        b: &GrayImage,
        obs: &mut impl Trace,
    ) -> Result<Vec<Match>> {
        let (w, h) = (self.size.width as usize, self.size.height as usize);
        let mut m =
            QuantMatcher::new(&self.model, self.arena.as_mut_slice(), w, h).map_err(core_err)?;
        if !self.filter_on {
            m.set_quantiles(1.0, 1.0).map_err(core_err)?;
        }
        if self.threshold.is_set() {
            m.set_coarse_threshold(self.threshold.apply(m.coarse_threshold()))
                .map_err(core_err)?;
        }
        let fa = Frame::new(a.as_raw(), a.width() as usize, a.height() as usize);
        let fb = Frame::new(b.as_raw(), b.width() as usize, b.height() as usize);
        let n = m
            .match_pair_traced(&fa, &fb, &mut self.out, obs)
            .map_err(|e| anyhow!("matching failed: {e}"))?;
        Ok(self.out[..n].to_vec())
    }
}

impl PairMatcher for QuantPairMatcher<'_> {
    fn input_size(&self) -> InputSize {
        self.size
    }

    fn match_frames(&mut self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Match>> {
        self.match_observed(a, b, &mut ())
    }

    fn model_quantiles(&self) -> (f64, f64) {
        let c = self.model.config();
        (c.quantile_a, c.quantile_e)
    }

    fn set_filter(&mut self, on: bool) {
        self.filter_on = on;
    }

    fn set_threshold(&mut self, threshold: ThresholdOverride) {
        self.threshold = threshold;
    }
}

/// The matcher for any model: f32 blobs through the reference `sure_core::Matcher`, int8 and
/// f16 blobs through the quantized matcher.
pub fn open_any(model: &ModelFile, size: InputSize) -> Result<Box<dyn PairMatcher + '_>> {
    match precision(model.blob.as_slice())? {
        Precision::F32 => engine::open_matcher(model, size),
        _ => Ok(Box::new(QuantPairMatcher::new(
            model.blob.as_slice(),
            size,
        )?)),
    }
}

mod blobs;
mod criteria;
mod pairs;
#[cfg(test)]
mod tests;

pub use blobs::*;
pub use criteria::*;
pub use pairs::*;

// The quantize command.

/// Settings of `sure quantize`.
#[derive(Clone, Debug, Serialize)]
pub struct QuantizeConfig {
    pub dtype: String,
    pub input: [u32; 2],
    pub pairs: usize,
    pub eval_pairs: usize,
    pub seed: u64,
}

/// One criterion's held-out comparison.
#[derive(Clone, Debug, Serialize)]
pub struct CriterionResult {
    pub criterion: Criterion,
    pub jaccard: f64,
    pub median_px: Option<f64>,
    pub p95_px: Option<f64>,
    pub auc_float: Option<[f64; 3]>,
    pub auc_quant: Option<[f64; 3]>,
    pub score: f64,
}

/// What `sure quantize` did.
#[derive(Clone, Debug, Serialize)]
pub struct QuantizeReport {
    pub config: QuantizeConfig,
    pub calibration: String,
    pub held_out: String,
    pub criteria: Vec<CriterionResult>,
    pub chosen: Option<Criterion>,
    /// `(site, scale)` of the chosen criterion.
    pub scales: Vec<(String, f32)>,
    pub float_bytes: usize,
    pub out_bytes: usize,
}

/// Calibrates the float `model` on `n` pairs of `source` (`progress(done)` after each).
pub fn calibrate(
    model_blob: &[u8],
    source: &PairSource,
    n: usize,
    seed: u64,
    input: InputSize,
    progress: &mut dyn FnMut(usize),
) -> Result<Calibrator> {
    let model = Model::from_bytes(model_blob).map_err(|e| anyhow!("{e}"))?;
    let mut cal = Calibrator::new(model.config());
    let mut m = QuantPairMatcher::new(model_blob, input)?;
    for k in 0..n {
        let p = make_pair(source, k, seed, input)?;
        m.match_observed(&p.a, &p.b, &mut cal)
            .with_context(|| format!("calibration pair {}", p.name))?;
        progress(k + 1);
    }
    Ok(cal)
}

/// Scores an int8 blob against the float model on held-out pairs.
pub fn score_blob(
    float: &ModelFile,
    blob: &[u8],
    held_out: &PairSource,
    n: usize,
    seed: u64,
    input: InputSize,
) -> Result<compare::CompareReport> {
    let mut fm = engine::open_matcher(float, input)?;
    let aligned = AlignedBytes::copy_from(blob);
    let mut qm = QuantPairMatcher::new(aligned.as_slice(), input)?;
    compare::compare_loaded(
        fm.as_mut(),
        &mut qm,
        n,
        &mut |k| make_pair(held_out, k, seed, input),
        ("float", "int8"),
        compare::AUC_SEEDS,
        &mut |_, _| {},
    )
}

/// Choice scores closer than this to the best one are ties (about a quarter of a percent of
/// Jaccard, or 0.02 px of median): the first of [`Criterion::PREFERENCE`] among them wins.
pub const CHOICE_TIE: f64 = 0.02;

/// The choice score of a comparison (lower is better; see the module doc):
/// `median px + p95 px / 4 + 8 px x (1 - Jaccard)`. A comparison without shared matches
/// scores the median and p95 as a whole cell each.
pub fn choice_score(r: &compare::CompareReport) -> f64 {
    r.median_px.unwrap_or(8.0) + 0.25 * r.p95_px.unwrap_or(8.0) + 8.0 * (1.0 - r.jaccard)
}

/// The kept criterion of scored candidates: the lowest score, except that a criterion earlier
/// in [`Criterion::PREFERENCE`] wins when it is within [`CHOICE_TIE`] of that score. `None` for
/// an empty list.
pub fn choose(scored: &[(Criterion, f64)]) -> Option<Criterion> {
    let best = scored.iter().map(|&(_, s)| s).min_by(f64::total_cmp)?;
    Criterion::PREFERENCE.iter().copied().find(|c| {
        scored
            .iter()
            .any(|&(k, s)| k == *c && s <= best + CHOICE_TIE)
    })
}
