//! The bridge from the command line to `sure-core`: find and load a model file, run a pair of
//! gray images through the matcher at a model input size, and map the matches back to the
//! pixels of the original images.
//!
//! Both images of a pair go through the matcher at one input size (the matcher is planned for
//! one frame size); each image is resized to it on its own, so the coordinates of each image are
//! scaled back with its own factors.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use image::GrayImage;
pub use sure_core::pipeline::Refinement;
use sure_core::pipeline::{consistency, filter, CELL_PX};
use sure_core::pipeline::{CoarseThreshold, Frame};
use sure_core::refine::{drop_skipped, point_uncertainty, refine_matches};
pub use sure_core::refine::{Motion, RefineParams, RefineStats};

use crate::image_io::{self, GrayInput, InputSize};

/// One match: `sure-core`'s record ([`sure_core::pipeline::Match`]), the same type on the host
/// and the target. Positions in pixels (continuous, pixel centres at `i + 0.5`) of the model
/// input, or of the original images once [`run_pair`] mapped them back; uncertainties are
/// variances in **cells²** of the model input's coarse grid (one cell = 8 input pixels),
/// averaged over x and y; `Match::sigma_px` turns one into a standard deviation in input
/// pixels, and the JSON of `sure match` reports them in pixels of the original images.
pub use sure_core::pipeline::Match;

/// The A and B points of `ms` in f64 (for the geometry fits).
pub fn point_pairs(ms: &[Match]) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    ms.iter()
        .map(|m| {
            (
                [f64::from(m.a[0]), f64::from(m.a[1])],
                [f64::from(m.b[0]), f64::from(m.b[1])],
            )
        })
        .unzip()
}

/// A match from another method (`sure eval pose --matches`): no confidence to rank by (1),
/// no uncertainty (NaN), not refined.
pub fn external_match(a: [f32; 2], b: [f32; 2]) -> Match {
    Match {
        a,
        b,
        confidence: 1.0,
        aleatoric: f32::NAN,
        epistemic: f32::NAN,
        net_aleatoric: f32::NAN,
        net_epistemic: f32::NAN,
        refine: Refinement::NOT_RUN,
    }
}

/// Where the uncertainty filter runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FilterMode {
    /// After the refinement, on the uncertainties of the points that go out (the model's
    /// quantiles, the paper's 0.95 by default).
    #[default]
    Final,
    /// Inside the matcher, on the network's own uncertainties, before the refinement (the
    /// paper's pipeline order).
    Network,
    /// No uncertainty filter: every match with finite uncertainties (for measuring what the
    /// filter does).
    None,
}

/// Where the default model is looked for, in order: an int8 blob, a float blob, and the random
/// golden weights (imported on the fly).
pub const DEFAULT_MODELS: [&str; 3] = [
    "models/sure-tiny-int8.sure",
    "models/sure-tiny-f32.sure",
    "tests/golden/tiny_random.safetensors",
];

/// Bytes that start on a 16-byte boundary (sure-core views blobs and arenas in place as f32
/// and needs that alignment), without unsafe code: the vector is over-allocated by 15 bytes and
/// never resized, so the aligned window inside it stays put.
pub struct AlignedBytes {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl AlignedBytes {
    /// `len` zero bytes.
    pub fn zeroed(len: usize) -> Self {
        let buf = vec![0u8; len + 15];
        let start = buf.as_ptr().align_offset(16).min(15);
        debug_assert_eq!(buf[start..].as_ptr() as usize % 16, 0);
        Self { buf, start, len }
    }

    /// A copy of `bytes`.
    pub fn copy_from(bytes: &[u8]) -> Self {
        let mut a = Self::zeroed(bytes.len());
        a.as_mut_slice().copy_from_slice(bytes);
        a
    }

    /// The aligned bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }

    /// The aligned bytes, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

/// A model file read into memory.
pub struct ModelFile {
    /// The file it came from.
    pub path: PathBuf,
    /// The `.sure` blob (converted from safetensors when the file was one), 16-byte aligned.
    pub blob: AlignedBytes,
    /// Whether the blob was imported from a safetensors file on loading.
    pub imported: bool,
    /// Whether the file is known to hold random (untrained) weights.
    pub untrained: bool,
    /// Numeric form of the weights: `f32`, `f16` or `int8`.
    pub precision: &'static str,
}

impl ModelFile {
    /// A one-line description for the user.
    pub fn describe(&self) -> String {
        let how = if self.imported {
            ", imported from safetensors on the fly"
        } else {
            ""
        };
        let mut s = format!("{} ({}{how})", self.path.display(), self.precision);
        if self.untrained {
            s.push_str(" [RANDOM WEIGHTS: not trained, matches are meaningless]");
        }
        s
    }
}

/// The first of [`DEFAULT_MODELS`] that exists, looked up in the current directory and then in
/// the workspace this binary was built from.
pub fn default_model_path() -> Option<PathBuf> {
    let roots = [
        PathBuf::from("."),
        Path::new(env!("CARGO_MANIFEST_DIR")).join(".."),
    ];
    DEFAULT_MODELS
        .iter()
        .find_map(|rel| roots.iter().map(|r| r.join(rel)).find(|p| p.is_file()))
}

/// Reads a model: a `.sure` blob, or a `.safetensors` export (imported to a blob in memory).
/// The blob is checked by parsing it, so a wrong version or a garbage file fails here.
pub fn load_model(path: Option<&Path>) -> Result<ModelFile> {
    let path = match path {
        Some(p) => p.to_path_buf(),
        None => default_model_path().with_context(|| {
            format!(
                "no model given and none of the default models exist ({}); pass --model FILE",
                DEFAULT_MODELS.join(", ")
            )
        })?,
    };
    let shown = path.display();
    match std::fs::metadata(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            bail!("model '{shown}' does not exist")
        }
        Err(e) => bail!("cannot read model '{shown}': {e}"),
        Ok(m) if m.is_dir() => bail!("model '{shown}' is a directory, not a model file"),
        Ok(m) if !m.is_file() => {
            bail!("model '{shown}' is not a regular file (a .sure blob or .safetensors export is)")
        }
        Ok(_) => {}
    }
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read model '{shown}'"))?;
    let untrained = path
        .file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.contains("random"));
    let is_safetensors = path.extension().is_some_and(|e| e == "safetensors");
    let (blob, imported) = if is_safetensors {
        (
            backend::import(&bytes).with_context(|| format!("cannot import model '{shown}'"))?,
            true,
        )
    } else {
        (bytes, false)
    };
    let blob = AlignedBytes::copy_from(&blob);
    backend::check(blob.as_slice())
        .with_context(|| format!("model '{shown}' is not a valid .sure blob"))?;
    let precision = backend::precision(blob.as_slice())?;
    Ok(ModelFile {
        path,
        blob,
        imported,
        untrained,
        precision,
    })
}

/// Converts a safetensors export (`tools/export.py`) to a `.sure` blob.
pub fn import_safetensors(bytes: &[u8]) -> Result<Vec<u8>> {
    backend::import(bytes)
}

/// The model's config as the MAC counter reads it.
pub fn net_shape(model: &ModelFile) -> Result<crate::macs::NetShape> {
    backend::net_shape(model.blob.as_slice())
}

/// The model's coarse threshold (`tau_c`, `tau_c_cells`).
pub fn coarse_threshold(model: &ModelFile) -> Result<CoarseThreshold> {
    backend::coarse_threshold(model.blob.as_slice())
}

/// Runs image pairs at one input size.
pub trait PairMatcher {
    /// The model input size both images are resized to.
    fn input_size(&self) -> InputSize;
    /// Matches two frames of [`PairMatcher::input_size`]; coordinates in input pixels.
    fn match_frames(&mut self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Match>>;
    /// Per-stage times of the last [`PairMatcher::match_frames`], when the backend traces them.
    fn stage_times(&self) -> Option<&StageTimes> {
        None
    }
    /// The model's filter quantiles `(quantile_a, quantile_e)`.
    fn model_quantiles(&self) -> (f64, f64);
    /// Switches the matcher's own uncertainty filter on (the model's quantiles) or off (every
    /// match with finite uncertainties comes out).
    fn set_filter(&mut self, on: bool);
    /// The coarse threshold of the next pairs: the fields `threshold` sets in place of the
    /// model's (checked by `sure-core`: an error at the next pair when out of range).
    fn set_threshold(&mut self, threshold: ThresholdOverride);
}

/// Coarse-threshold fields in place of the model's `tau_c` and `tau_c_cells` (`None`: the
/// model's; `sure_core::CoarseThreshold`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ThresholdOverride {
    /// The threshold up to `cells` cells per image.
    pub tau_c: Option<f32>,
    /// The grid above which the threshold falls as `tau_c (cells / n)^2` (0: never).
    pub cells: Option<u32>,
}

impl ThresholdOverride {
    /// `model` with the fields set here replaced.
    pub fn apply(self, model: CoarseThreshold) -> CoarseThreshold {
        CoarseThreshold {
            tau_c: self.tau_c.unwrap_or(model.tau_c),
            cells: self.cells.unwrap_or(model.cells),
        }
    }

    /// Whether any field is set.
    pub fn is_set(self) -> bool {
        self.tau_c.is_some() || self.cells.is_some()
    }
}

/// Opens the matcher of `model` at `size`.
pub fn open_matcher(model: &ModelFile, size: InputSize) -> Result<Box<dyn PairMatcher + '_>> {
    backend::open(model, size)
}

/// The matches of one pair in original pixels, with timings.
pub struct PairResult {
    /// Matches, `a` in A's original pixels and `b` in B's.
    pub matches: Vec<Match>,
    /// Time spent in the matcher (both images, excluding resizing), sub-pixel refinement
    /// included.
    pub match_time: Duration,
    /// What the sub-pixel refinement did, when it ran.
    pub refine: Option<RefineReport>,
}

/// The sub-pixel refinement of one pair (`sure_core::refine`, after the matcher, on
/// the two resized images).
#[derive(Clone, Copy, Debug)]
pub struct RefineReport {
    /// The parameters it ran with.
    pub params: RefineParams,
    /// How many matches moved, and why the others kept the network's position.
    pub stats: RefineStats,
    /// Median distance the refined points moved, in model-input pixels.
    pub median_shift: Option<f32>,
    /// Time of the refinement alone (part of `match_time`).
    pub time: Duration,
}

/// Refines `b` of every match (model-input pixels) on the resized images.
pub fn refine_in_input(
    ra: &GrayImage,
    rb: &GrayImage,
    matches: &mut [Match],
    params: &RefineParams,
) -> Result<RefineReport> {
    let t0 = Instant::now();
    let (w, h) = (ra.width() as usize, ra.height() as usize);
    let fa = Frame::new(ra.as_raw(), w, h);
    let fb = Frame::new(rb.as_raw(), w, h);
    let before: Vec<[f32; 2]> = matches.iter().map(|m| m.b).collect();
    let stats = refine_matches(&fa, &fb, matches, params)
        .map_err(|e| anyhow::anyhow!("sub-pixel refinement: {e}"))?;
    let mut shifts: Vec<f32> = Vec::with_capacity(stats.refined);
    for (m, b) in matches.iter().zip(&before) {
        if m.b != *b {
            shifts.push((m.b[0] - b[0]).hypot(m.b[1] - b[1]));
        }
    }
    shifts.sort_by(f32::total_cmp);
    Ok(RefineReport {
        params: *params,
        stats,
        median_shift: shifts.get(shifts.len() / 2).copied(),
        time: t0.elapsed(),
    })
}

/// Resizes both images to the matcher's input size, matches them, refines the matches to
/// sub-pixel positions when `refine` is given, and maps the coordinates back.
///
/// `filter` says where the uncertainty filter runs: [`FilterMode::Final`] switches the
/// matcher's own filter off and filters after the refinement, on the output points'
/// uncertainties; [`FilterMode::Network`] is the paper's order (filter in the matcher, on the
/// head's u, then refine). Without refinement the output point is the network's and its
/// uncertainty that of a point the refinement leaves (`point_uncertainty`: u_a, and u_e over
/// the coarse confidence), so `Final` filters on that and `Network` on the head's own u.
pub fn run_pair(
    matcher: &mut dyn PairMatcher,
    a: &GrayInput,
    b: &GrayInput,
    refine: Option<&RefineParams>,
    filter: FilterMode,
) -> Result<PairResult> {
    let size = matcher.input_size();
    let ra = image_io::resize_to(&a.gray, size);
    let rb = image_io::resize_to(&b.gray, size);
    let t0 = Instant::now();
    matcher.set_filter(filter == FilterMode::Network);
    let mut matches = matcher.match_frames(&ra, &rb)?;
    let refine = match refine {
        Some(p) => {
            let r = refine_in_input(&ra, &rb, &mut matches, p)?;
            // Past a refinement budget: not output, as in the firmware's keyframe mode.
            let kept = drop_skipped(&mut matches);
            matches.truncate(kept);
            Some(r)
        }
        None => {
            // The network's point goes out: its uncertainty is the one the refinement gives a
            // point it leaves (u_a, and u_e over the coarse confidence P), so that u_e also
            // doubts the coarse cell (`point_uncertainty`), plus the variance of its
            // disagreement with its neighbours' affine motion (`consistency`; docs/MODEL.md).
            let mut motion = vec![0.0f32; matches.len()];
            let grid = (size.width as usize / 8, size.height as usize / 8);
            let mut lookup = vec![0u16; grid.0 * grid.1];
            consistency::motion_variance(&matches, CELL_PX, grid, &mut lookup, &mut motion)
                .map_err(|e| anyhow::anyhow!("motion consistency: {e}"))?;
            for (m, v) in matches.iter_mut().zip(motion) {
                let (ua, ue) =
                    point_uncertainty(None, m.net_aleatoric, m.net_epistemic, m.confidence);
                m.aleatoric = ua;
                m.epistemic = ue + v;
            }
            None
        }
    };
    if filter == FilterMode::Final {
        let (qa, qe) = matcher.model_quantiles();
        let mut scratch = vec![0.0f32; matches.len()];
        let t = filter::thresholds(&matches, qa, qe, &mut scratch)
            .map_err(|e| anyhow::anyhow!("uncertainty filter: {e}"))?;
        matches.retain(|m| filter::passes(m, t));
    }
    let match_time = t0.elapsed();
    let (sax, say) = image_io::to_original_scale(a.size(), size);
    let (sbx, sby) = image_io::to_original_scale(b.size(), size);
    for m in &mut matches {
        m.a = [
            (f64::from(m.a[0]) * sax) as f32,
            (f64::from(m.a[1]) * say) as f32,
        ];
        m.b = [
            (f64::from(m.b[0]) * sbx) as f32,
            (f64::from(m.b[1]) * sby) as f32,
        ];
    }
    Ok(PairResult {
        matches,
        match_time,
        refine,
    })
}

/// Time spent per pipeline stage in one [`PairMatcher::match_frames`] call (both images).
#[derive(Clone, Debug, Default)]
pub struct StageTimes {
    /// `(stage name, time)` in the order the stages first ran.
    pub stages: Vec<(&'static str, Duration)>,
}

impl StageTimes {
    fn add(&mut self, name: &'static str, d: Duration) {
        match self.stages.iter_mut().find(|(n, _)| *n == name) {
            Some((_, t)) => *t += d,
            None => self.stages.push((name, d)),
        }
    }
}

/// The `sure-core` side (kept in one place so that API changes touch only this module).
mod backend {
    use super::*;
    use sure_core::quantized::{Precision, QuantMatcher, QuantPlan};
    use sure_core::{Frame, Matcher, Model, Stage, Trace};

    pub(super) fn import(safetensors: &[u8]) -> Result<Vec<u8>> {
        crate::import::import_safetensors(safetensors)
    }

    fn parse(blob: &[u8]) -> Result<Model<'_>> {
        Model::from_bytes(blob).map_err(|e| anyhow::anyhow!("{e}"))
    }

    pub(super) fn check(blob: &[u8]) -> Result<()> {
        parse(blob).map(|_| ())
    }

    pub(super) fn coarse_threshold(blob: &[u8]) -> Result<CoarseThreshold> {
        Ok(CoarseThreshold::of(parse(blob)?.config()))
    }

    pub(super) fn net_shape(blob: &[u8]) -> Result<crate::macs::NetShape> {
        use sure_core::config::{FineInput, InputMode, LayerType};
        let model = parse(blob)?;
        let c = model.config();
        Ok(crate::macs::NetShape {
            input: match c.input {
                InputMode::Gray255 => "gray255",
                InputMode::RgbImagenet => "rgb_imagenet",
            }
            .to_string(),
            widths: c.widths,
            blocks: c.blocks,
            strides: c.strides,
            nhead: c.nhead,
            layer_types: c.layer_types[..c.n_layers]
                .iter()
                .map(|t| match t {
                    LayerType::Cross => "cross".to_string(),
                    _ => "self".to_string(),
                })
                .collect(),
            agg_size: c.agg_size,
            c_f: c.c_f,
            head_hidden: c.head_hidden,
            n_bins: c.n_bins,
            bidirectional: c.bidirectional,
            fine_input: match c.fine_input {
                FineInput::Fused => "fused",
                _ => "fused_plus_coarse",
            }
            .to_string(),
        })
    }

    /// A parsed model with its arena, planned for one frame size. `sure_core::Matcher` borrows
    /// both, so it is rebuilt per call (cheap: it checks and resolves, computes nothing).
    struct CoreMatcher<'m> {
        model: Model<'m>,
        arena: AlignedBytes,
        size: InputSize,
        out: Vec<sure_core::Match>,
        times: StageTimes,
        filter_on: bool,
        threshold: ThresholdOverride,
    }

    /// Records when each stage starts (`Trace::stage`, of either matcher); wants no tensors
    /// (so tracing costs nothing).
    struct Timer<'t> {
        last: Option<(&'static str, Instant)>,
        times: &'t mut StageTimes,
    }

    impl Timer<'_> {
        /// Stage `name` begins now (`None`: the call ends), closing the one before.
        fn begin(&mut self, name: Option<&'static str>) {
            let now = Instant::now();
            if let Some((s, t0)) = self.last.take() {
                self.times.add(s, now - t0);
            }
            self.last = name.map(|n| (n, now));
        }
    }

    fn stage_name(s: Stage) -> &'static str {
        match s {
            Stage::Backbone => "backbone",
            Stage::Fusion => "fusion",
            Stage::CoarseAttention => "coarse_attention",
            Stage::CoarseMatching => "coarse_matching",
            Stage::EvidentialHead => "evidential_head",
            Stage::Refine => "refine",
            Stage::Filter => "filter",
            Stage::Done => "done",
        }
    }

    /// Both matchers' stages, under the paper's names (so that `sure bench` lines up the
    /// precisions).
    impl Trace for Timer<'_> {
        fn stage(&mut self, stage: Stage) {
            self.begin((stage != Stage::Done).then(|| stage_name(stage)));
        }
    }

    impl PairMatcher for CoreMatcher<'_> {
        fn input_size(&self) -> InputSize {
            self.size
        }

        fn match_frames(&mut self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Match>> {
            let (w, h) = (self.size.width as usize, self.size.height as usize);
            let mut matcher = Matcher::new(&self.model, self.arena.as_mut_slice(), w, h)
                .map_err(|e| anyhow::anyhow!("cannot plan the matcher at {}: {e}", self.size))?;
            if !self.filter_on {
                matcher
                    .set_quantiles(1.0, 1.0)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            if self.threshold.is_set() {
                let t = self.threshold.apply(matcher.coarse_threshold());
                matcher
                    .set_coarse_threshold(t)
                    .map_err(|e| anyhow::anyhow!("coarse threshold {t:?}: {e}"))?;
            }
            let fa = Frame::new(a.as_raw(), a.width() as usize, a.height() as usize);
            let fb = Frame::new(b.as_raw(), b.width() as usize, b.height() as usize);
            self.times = StageTimes::default();
            let mut timer = Timer {
                last: None,
                times: &mut self.times,
            };
            let n = matcher
                .match_pair_traced(&fa, &fb, &mut self.out, &mut timer)
                .map_err(|e| anyhow::anyhow!("matching failed: {e}"))?;
            Ok(self.out[..n].to_vec())
        }

        fn stage_times(&self) -> Option<&StageTimes> {
            Some(&self.times)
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

    /// The quantized matcher (int8 or f16 blobs); int8 reports its stages (both frames'
    /// backbone and fusion summed), f16 only the filter.
    struct QuantCore<'m> {
        model: Model<'m>,
        arena: AlignedBytes,
        size: InputSize,
        out: Vec<sure_core::Match>,
        times: StageTimes,
        filter_on: bool,
        threshold: ThresholdOverride,
    }

    impl PairMatcher for QuantCore<'_> {
        fn input_size(&self) -> InputSize {
            self.size
        }

        fn match_frames(&mut self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Match>> {
            let (w, h) = (self.size.width as usize, self.size.height as usize);
            let mut matcher = QuantMatcher::new(&self.model, self.arena.as_mut_slice(), w, h)
                .map_err(|e| anyhow::anyhow!("cannot plan the matcher at {}: {e}", self.size))?;
            if !self.filter_on {
                matcher
                    .set_quantiles(1.0, 1.0)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            }
            if self.threshold.is_set() {
                let t = self.threshold.apply(matcher.coarse_threshold());
                matcher
                    .set_coarse_threshold(t)
                    .map_err(|e| anyhow::anyhow!("coarse threshold {t:?}: {e}"))?;
            }
            let fa = Frame::new(a.as_raw(), a.width() as usize, a.height() as usize);
            let fb = Frame::new(b.as_raw(), b.width() as usize, b.height() as usize);
            self.times = StageTimes::default();
            let mut timer = Timer {
                last: None,
                times: &mut self.times,
            };
            let n = matcher
                .match_pair_traced(&fa, &fb, &mut self.out, &mut timer)
                .map_err(|e| anyhow::anyhow!("matching failed: {e}"))?;
            Ok(self.out[..n].to_vec())
        }

        fn stage_times(&self) -> Option<&StageTimes> {
            Some(&self.times)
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

    /// `f32`, `f16` or `int8`: the numeric form of the blob's weights.
    pub(super) fn precision(blob: &[u8]) -> Result<&'static str> {
        let model = parse(blob)?;
        Ok(
            match Precision::of(&model).map_err(|e| anyhow::anyhow!("{e}"))? {
                Precision::F32 => "f32",
                Precision::F16 => "f16",
                Precision::I8 => "int8",
            },
        )
    }

    pub(super) fn open<'m>(
        model: &'m ModelFile,
        size: InputSize,
    ) -> Result<Box<dyn PairMatcher + 'm>> {
        let parsed = parse(model.blob.as_slice())?;
        let (w, h) = (size.width as usize, size.height as usize);
        let precision = Precision::of(&parsed).map_err(|e| anyhow::anyhow!("{e}"))?;
        if precision != Precision::F32 {
            let bytes = QuantPlan::new(parsed.config(), w, h, precision.act_bytes())
                .map_err(|e| anyhow::anyhow!("model input {size}: {e}"))?
                .bytes();
            let mut arena = AlignedBytes::zeroed(bytes);
            let max = QuantMatcher::new(&parsed, arena.as_mut_slice(), w, h)
                .map_err(|e| anyhow::anyhow!("cannot plan the matcher at {size}: {e}"))?
                .max_matches();
            return Ok(Box::new(QuantCore {
                model: parsed,
                arena,
                size,
                out: vec![sure_core::Match::default(); max],
                times: StageTimes::default(),
                filter_on: true,
                threshold: ThresholdOverride::default(),
            }));
        }
        // f32 blobs run on the reference pipeline, which reports per-stage times.
        let bytes = QuantPlan::new(parsed.config(), w, h, Precision::F32.act_bytes())
            .map_err(|e| anyhow::anyhow!("model input {size}: {e}"))?
            .bytes();
        let mut arena = AlignedBytes::zeroed(bytes);
        // Plan once here so that a bad size or an unsupported model fails before any image work.
        let max = Matcher::new(&parsed, arena.as_mut_slice(), w, h)
            .map_err(|e| anyhow::anyhow!("cannot plan the matcher at {size}: {e}"))?
            .max_matches();
        Ok(Box::new(CoreMatcher {
            model: parsed,
            arena,
            size,
            out: vec![sure_core::Match::default(); max],
            times: StageTimes::default(),
            filter_on: true,
            threshold: ThresholdOverride::default(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_bytes_are_aligned_and_hold_the_copy() {
        for n in [0, 1, 17, 1000] {
            let src: Vec<u8> = (0..n).map(|i| i as u8).collect();
            let a = AlignedBytes::copy_from(&src);
            assert_eq!(a.as_slice(), &src[..]);
            assert_eq!(a.as_slice().as_ptr() as usize % 16, 0);
        }
    }
}
