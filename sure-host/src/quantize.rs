//! Post-training quantization: calibration, activation-scale criteria, and the int8 and f16
//! blobs; and the `PairMatcher` of `sure_core::quantized::QuantMatcher`.
//!
//! 1. **Calibration.** The float model runs through the quantized matcher's f32 path (the
//!    same stages as the int8 path) with an observer that histograms `|x|` at every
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
        Ok(self.out[..n].iter().map(Match::from_core).collect())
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

// ---------------------------------------------------------------------------------------------
// Calibration data.

/// Where calibration pairs come from.
pub enum PairSource {
    /// Images turned into pairs by random homographies.
    Images(Vec<PathBuf>),
    /// HPatches pairs (with their homographies).
    Pairs(Vec<compare::PairSpec>),
}

impl PairSource {
    pub fn describe(&self) -> String {
        match self {
            PairSource::Images(v) => format!("{} images (pairs by random homographies)", v.len()),
            PairSource::Pairs(v) => format!("{} HPatches pairs", v.len()),
        }
    }
}

fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list '{}'", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    ["png", "jpg", "jpeg", "pgm", "ppm"].contains(&e.to_ascii_lowercase().as_str())
                })
        })
        .collect();
    v.sort();
    Ok(v)
}

/// The calibration source and the held-out source for the criterion choice under `dir`: an
/// image pool (`train/` and `val/`), HPatches sequences (held out: the same pairs), or a folder
/// of images (held out: the same images with other homographies).
pub fn sources(dir: &Path) -> Result<(PairSource, PairSource)> {
    if !dir.is_dir() {
        bail!(
            "calibration folder '{}' does not exist or is not a folder",
            dir.display()
        );
    }
    let (train, val) = (dir.join("train"), dir.join("val"));
    if train.is_dir() {
        let t = list_images(&train)?;
        let v = if val.is_dir() {
            list_images(&val)?
        } else {
            Vec::new()
        };
        if t.is_empty() {
            bail!("no images in '{}'", train.display());
        }
        let v = if v.is_empty() { t.clone() } else { v };
        return Ok((PairSource::Images(t), PairSource::Images(v)));
    }
    if let Ok(seqs) = hpatches::discover(dir) {
        let pairs: Vec<compare::PairSpec> = seqs
            .into_iter()
            .flat_map(|s| {
                let r = s.reference.clone();
                let name = s.name.clone();
                s.targets
                    .into_iter()
                    .map(move |(k, b, h)| compare::PairSpec {
                        name: format!("{name}/1-{k}"),
                        a: r.clone(),
                        b,
                        h: Some(h),
                    })
            })
            .collect();
        return Ok((PairSource::Pairs(pairs.clone()), PairSource::Pairs(pairs)));
    }
    let imgs = list_images(dir)?;
    if imgs.is_empty() {
        bail!(
            "no images in '{}' (expected an image pool with train/, HPatches sequences, or images)",
            dir.display()
        );
    }
    Ok((PairSource::Images(imgs.clone()), PairSource::Images(imgs)))
}

/// A homography moving each corner of a `w x h` frame by up to 15 % of the side (seeded).
pub fn random_homography(w: u32, h: u32, seed: u64) -> Mat3 {
    let mut rng = sure_geometry::SplitMix64(seed);
    let (w, h) = (f64::from(w), f64::from(h));
    let src = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
    let dst: Vec<[f64; 2]> = src
        .iter()
        .map(|p| {
            [
                p[0] + (rng.next_f64() - 0.5) * 0.3 * w,
                p[1] + (rng.next_f64() - 0.5) * 0.3 * h,
            ]
        })
        .collect();
    geometry::dlt(&src, &dst).unwrap_or([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
}

/// `a` seen through `h` (A → B): bilinear, pixel centres at `i + 0.5`, black outside.
pub fn warp(a: &GrayImage, h: &Mat3) -> GrayImage {
    let (w, hh) = a.dimensions();
    let inv = geometry::invert(h).unwrap_or([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    GrayImage::from_fn(w, hh, |x, y| {
        let Some(p) = geometry::apply(&inv, [f64::from(x) + 0.5, f64::from(y) + 0.5]) else {
            return image::Luma([0]);
        };
        let (fx, fy) = (p[0] - 0.5, p[1] - 0.5);
        if fx < 0.0 || fy < 0.0 || fx > f64::from(w - 1) || fy > f64::from(hh - 1) {
            return image::Luma([0]);
        }
        let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(hh - 1));
        let (lx, ly) = (fx - f64::from(x0), fy - f64::from(y0));
        let g = |x: u32, y: u32| f64::from(a.get_pixel(x, y).0[0]);
        let v = (1.0 - ly) * ((1.0 - lx) * g(x0, y0) + lx * g(x1, y0))
            + ly * ((1.0 - lx) * g(x0, y1) + lx * g(x1, y1));
        image::Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}

/// Pair `k` of `source` at `input` (images cycle, each pair with its own homography seed).
pub fn make_pair(source: &PairSource, k: usize, seed: u64, input: InputSize) -> Result<LoadedPair> {
    match source {
        PairSource::Pairs(p) => compare::load_pair(&p[k % p.len()], input),
        PairSource::Images(v) => {
            let path = &v[k % v.len()];
            let img = image_io::load_gray(path)?;
            let a = image_io::resize_to(&img.gray, input);
            let h = random_homography(
                input.width,
                input.height,
                seed ^ (k as u64).wrapping_mul(0x1000_0001),
            );
            let b = warp(&a, &h);
            let size = (input.width, input.height);
            Ok(LoadedPair {
                name: format!(
                    "{}#{k}",
                    path.file_name()
                        .map(|n| n.to_string_lossy())
                        .unwrap_or_default()
                ),
                a,
                b,
                gt: Some((h, size, size)),
            })
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Histograms and criteria.

const BINS: usize = 2048;

/// Histogram of `|x|` over `[0, range)` that doubles its range when a larger value comes.
#[derive(Clone, Debug)]
pub struct Hist {
    bins: Vec<u64>,
    range: f64,
    pub count: u64,
    pub max: f64,
}

impl Default for Hist {
    fn default() -> Self {
        Hist {
            bins: vec![0; BINS],
            range: 0.0,
            count: 0,
            max: 0.0,
        }
    }
}

impl Hist {
    pub fn add(&mut self, values: &[f32]) {
        for &v in values {
            let a = f64::from(v.abs());
            if !a.is_finite() {
                continue;
            }
            if a >= self.range {
                if self.range == 0.0 {
                    if a > 0.0 {
                        self.range = 2f64.powi(a.log2().ceil() as i32 + 1);
                    }
                } else {
                    while a >= self.range {
                        for i in 0..BINS / 2 {
                            self.bins[i] = self.bins[2 * i] + self.bins[2 * i + 1];
                        }
                        self.bins[BINS / 2..].fill(0);
                        self.range *= 2.0;
                    }
                }
            }
            let b = if self.range == 0.0 {
                0
            } else {
                ((a / self.range * BINS as f64) as usize).min(BINS - 1)
            };
            self.bins[b] += 1;
            self.count += 1;
            self.max = self.max.max(a);
        }
    }

    fn width(&self) -> f64 {
        self.range / BINS as f64
    }

    /// The `p` quantile of `|x|` (upper edge of its bin, at most the maximum).
    pub fn percentile(&self, p: f64) -> f64 {
        let target = (p * self.count as f64).ceil() as u64;
        let mut acc = 0;
        for (k, &n) in self.bins.iter().enumerate() {
            acc += n;
            if acc >= target {
                return (self.width() * (k + 1) as f64).min(self.max);
            }
        }
        self.max
    }

    /// The clip with the smallest expected squared quantization error.
    pub fn mse_clip(&self) -> f64 {
        let w = self.width();
        let mut best = (f64::INFINITY, self.max);
        for step in 1..=400 {
            let c = self.max * f64::from(step) / 400.0;
            let noise = (c / 127.0).powi(2) / 12.0;
            let mut err = 0.0;
            for (k, &n) in self.bins.iter().enumerate() {
                if n == 0 {
                    continue;
                }
                let v = w * (k as f64 + 0.5);
                err += n as f64 * if v <= c { noise } else { (v - c).powi(2) };
            }
            if err < best.0 {
                best = (err, c);
            }
        }
        best.1
    }
}

/// The calibration observer: one histogram per site.
pub struct Calibrator {
    pub cfg: Config,
    pub hists: Vec<Hist>,
}

impl Calibrator {
    pub fn new(cfg: &Config) -> Self {
        Calibrator {
            cfg: *cfg,
            hists: vec![Hist::default(); Site::count(cfg)],
        }
    }
}

impl Trace for Calibrator {
    fn observe(&mut self, site: Site, values: &mut [f32]) {
        self.hists[site.index(&self.cfg)].add(values);
    }
    fn wants_sites(&self) -> bool {
        true
    }
}

/// A criterion for the activation scales.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Criterion {
    /// The largest `|x|` seen.
    Max,
    /// The 99.99th percentile of `|x|`.
    P9999,
    /// The MSE-optimal clip.
    Mse,
}

impl Criterion {
    pub const ALL: [Criterion; 3] = [Criterion::Max, Criterion::P9999, Criterion::Mse];
    /// The order in which tied criteria are kept ([`choose`]): the 99.99th percentile (the
    /// common post-training default, robust to a few outliers), then max, then mse.
    pub const PREFERENCE: [Criterion; 3] = [Criterion::P9999, Criterion::Max, Criterion::Mse];

    pub fn name(self) -> &'static str {
        match self {
            Criterion::Max => "max",
            Criterion::P9999 => "p99.99",
            Criterion::Mse => "mse",
        }
    }

    /// Scale per site (`clip / 127`, or `clip / 255` for the asymmetric sites of
    /// `sites::zero_point`; 1.0 for a site that never saw a non-zero value).
    pub fn scales(self, cal: &Calibrator) -> Vec<f32> {
        cal.hists
            .iter()
            .enumerate()
            .map(|(k, h)| {
                let c = match self {
                    Criterion::Max => h.max,
                    Criterion::P9999 => h.percentile(0.9999),
                    Criterion::Mse => h.mse_clip(),
                };
                let levels =
                    Site::from_index(&cal.cfg, k).map_or(127.0, |s| sites::levels(&cal.cfg, s));
                if c > 0.0 && c.is_finite() {
                    (c / levels) as f32
                } else {
                    1.0
                }
            })
            .collect()
    }
}

/// Fake quantization of the f32 path: rounds the activations of the enabled sites to the int8
/// grid of their scale (`q(x / s) s`), for sensitivity studies.
pub struct FakeQuant {
    pub cfg: Config,
    pub scales: Vec<f32>,
    pub enabled: Vec<bool>,
}

impl Trace for FakeQuant {
    fn wants_sites(&self) -> bool {
        true
    }
    fn observe(&mut self, site: Site, values: &mut [f32]) {
        let k = site.index(&self.cfg);
        if self.enabled[k] {
            let s = self.scales[k];
            let zp = sites::zero_point(&self.cfg, site);
            for v in values.iter_mut() {
                let q = if zp == 0 {
                    i32::from(sure_core::quant::quantize_f32(*v, 1.0 / s))
                } else {
                    ((*v / s).round() as i32 + zp).clamp(-128, 127)
                };
                *v = (q - zp) as f32 * s;
            }
        }
    }
}

/// A named group of sites.
pub type SiteGroup = (&'static str, fn(Site) -> bool);

/// Groups of sites for [`sensitivity`].
pub const SITE_GROUPS: [SiteGroup; 8] = [
    ("backbone blocks", |s| matches!(s, Site::Block(_))),
    ("fusion (concat, F_f)", |s| {
        matches!(s, Site::FusionCat | Site::Fine)
    }),
    ("attention q0, kv0", |s| {
        matches!(s, Site::Q0(_) | Site::Kv0(_))
    }),
    ("attention q, k, v", |s| {
        matches!(s, Site::Q(_) | Site::K(_) | Site::V(_))
    }),
    ("attention output o", |s| matches!(s, Site::O(_))),
    ("MLP message, hidden", |s| {
        matches!(s, Site::Cat(_) | Site::Hidden(_))
    }),
    ("layer outputs (residual stream)", |s| {
        matches!(s, Site::Out(_))
    }),
    ("head hidden", |s| matches!(s, Site::HeadHidden(_))),
];

/// One row of [`sensitivity`].
#[derive(Clone, Debug, Serialize)]
pub struct Sensitivity {
    pub group: String,
    pub jaccard: f64,
    pub median_px: Option<f64>,
}

/// For each group of [`SITE_GROUPS`] (and all together): the f32 model with only those sites
/// fake-quantized at `scales`, against the plain f32 model on `pairs` — pooled Jaccard and
/// median coordinate difference (px).
pub fn sensitivity(
    float_blob: &[u8],
    scales: &[f32],
    pairs: &[LoadedPair],
    input: InputSize,
) -> Result<Vec<Sensitivity>> {
    let model = Model::from_bytes(float_blob).map_err(|e| anyhow!("{e}"))?;
    let cfg = *model.config();
    let mut m = QuantPairMatcher::new(float_blob, input)?;
    let plain: Vec<Vec<Match>> = pairs
        .iter()
        .map(|p| m.match_frames(&p.a, &p.b))
        .collect::<Result<_>>()?;
    let n = Site::count(&cfg);
    let mut groups: Vec<(String, Vec<bool>)> = SITE_GROUPS
        .iter()
        .map(|(name, f)| {
            (
                name.to_string(),
                (0..n)
                    .map(|k| Site::from_index(&cfg, k).is_some_and(f))
                    .collect(),
            )
        })
        .collect();
    groups.push(("all sites".to_string(), vec![true; n]));
    let (w8, h8) = ((input.width / 8) as usize, (input.height / 8) as usize);
    let mut out = Vec::new();
    for (name, enabled) in groups {
        let mut fq = FakeQuant {
            cfg,
            scales: scales.to_vec(),
            enabled,
        };
        let (mut inter, mut union, mut diffs) = (0, 0, Vec::new());
        for (p, f) in pairs.iter().zip(&plain) {
            let q = m.match_observed(&p.a, &p.b, &mut fq)?;
            let (u, shared) = compare::shared_matches(f, &q, w8, h8);
            inter += shared.len();
            union += u;
            diffs.extend(shared.iter().map(|&(i, j)| {
                f64::from(f[i].b[0] - q[j].b[0]).hypot(f64::from(f[i].b[1] - q[j].b[1]))
            }));
        }
        diffs.sort_by(f64::total_cmp);
        let med = (!diffs.is_empty()).then(|| diffs[diffs.len() / 2]);
        out.push(Sensitivity {
            group: name,
            jaccard: inter as f64 / union.max(1) as f64,
            median_px: med,
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Blobs.

fn shape_of(t: &sure_core::Tensor<'_>) -> Vec<u32> {
    t.shape[..t.ndim].to_vec()
}

fn i32_spec(name: &str, shape: &[u32], v: &[i32]) -> TensorSpec {
    TensorSpec {
        name: name.to_string(),
        dtype: DType::I32,
        shape: shape.to_vec(),
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        scale: 1.0,
        zero_point: 0,
    }
}

/// Per-row symmetric int8 quantization: values and row scales.
fn quantize_rows(w: &[f32], rows: usize) -> (Vec<i8>, Vec<f32>) {
    let cols = w.len() / rows;
    let mut q = Vec::with_capacity(w.len());
    let mut s = Vec::with_capacity(rows);
    for r in 0..rows {
        let row = &w[r * cols..(r + 1) * cols];
        let m = row.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
        let sc = if m > 0.0 { m / 127.0 } else { 1.0 };
        q.extend(
            row.iter()
                .map(|&x| sure_core::quant::quantize_f32(x, 1.0 / sc)),
        );
        s.push(sc);
    }
    (q, s)
}

fn f32_of<'a>(model: &Model<'a>, key: TensorKey) -> Result<(&'a [f32], Vec<u32>)> {
    let t = model
        .get(key)
        .with_context(|| format!("missing tensor {key}"))?;
    let v = t
        .as_f32()
        .with_context(|| format!("tensor {key} is not f32 (quantize a float model)"))?;
    Ok((v, shape_of(&t)))
}

fn requant(m: f64, what: &str) -> Result<Requant> {
    Requant::from_real(m).with_context(|| format!("{what}: multiplier {m:e} cannot be represented"))
}

/// The int8 blob of the float `model` with activation `scales` (one per site).
pub fn int8_blob(model: &Model<'_>, scales: &[f32]) -> Result<Vec<u8>> {
    let cfg = *model.config();
    if scales.len() != Site::count(&cfg) {
        bail!(
            "{} activation scales for {} sites",
            scales.len(),
            Site::count(&cfg)
        );
    }
    if cfg.mlp_slope < 0.0 {
        bail!(
            "int8 needs a non-negative LeakyReLU slope (got {})",
            cfg.mlp_slope
        );
    }
    let sc = |s: Site| f64::from(scales[s.index(&cfg)]);
    let in_scale = |input: Option<Site>| input.map_or(f64::from(PIXEL_SCALE), sc);
    let mut w = BlobWriter::new(cfg);
    let mut err = None;
    for_each_required(&cfg, |key| -> Result<(), ()> {
        let r = (|| -> Result<()> {
            match role(&cfg, key) {
                WeightRole::Float => {
                    let (v, shape) = f32_of(model, key)?;
                    w.push(TensorSpec::f32(key.name().as_str(), &shape, v));
                }
                WeightRole::Requantized {
                    input,
                    out,
                    relu: _,
                } => {
                    let (v, shape) = f32_of(model, key)?;
                    // The MLP reads `[x, up(m)]` at two scales: they are folded into the
                    // weight's columns (`W'[:, :d] = W s_x`, `W'[:, d:] = W s_m`), so its input
                    // scale is 1 and each half keeps its own int8 resolution.
                    let (v, s_in) = if key.kind == TensorKind::Mlp0 {
                        let l = key.i as usize;
                        let (s_x, s_m) = (sc(x_site(&cfg, l)), sc(Site::Cat(l)));
                        (
                            fold_columns(v, shape[1] as usize, cfg.d_model, s_x, s_m),
                            1.0,
                        )
                    } else {
                        (v.to_vec(), in_scale(input))
                    };
                    let ws = push_weight_values(&mut w, key, &shape, &v);
                    let s_out = sc(out);
                    let what = key.name();
                    let rq: Vec<Requant> = ws
                        .iter()
                        .map(|&s| requant(f64::from(s) * s_in / s_out, what.as_str()))
                        .collect::<Result<_>>()?;
                    let words: Vec<i32> = rq.iter().flat_map(|r| r.to_words()).collect();
                    w.push(i32_spec(
                        sites::aux_name(key, "rq").as_str(),
                        &[shape[0], 2],
                        &words,
                    ));
                    if key.kind == TensorKind::Mlp0 {
                        let slope = f64::from(cfg.mlp_slope);
                        let rqn: Vec<i32> = ws
                            .iter()
                            .map(|&s| {
                                requant(f64::from(s) * s_in / s_out * slope, what.as_str())
                                    .map(|r| r.to_words())
                            })
                            .collect::<Result<Vec<_>>>()?
                            .into_iter()
                            .flatten()
                            .collect();
                        w.push(i32_spec(
                            sites::aux_name(key, "rqn").as_str(),
                            &[shape[0], 2],
                            &rqn,
                        ));
                    }
                }
                WeightRole::Island { .. } => {
                    let (v, shape) = f32_of(model, key)?;
                    push_weight_values(&mut w, key, &shape, v);
                }
                WeightRole::Bias { weight } => {
                    let wkey = TensorKey::new(weight, key.i as usize, key.j as usize);
                    let (wv, wshape) = f32_of(model, wkey)?;
                    let (wq, ws) = quantize_rows(wv, wshape[0] as usize);
                    let input = match role(&cfg, wkey) {
                        WeightRole::Requantized { input, .. } => input,
                        WeightRole::Island { input } => Some(input),
                        _ => bail!("bias {key} of a weight that is not int8"),
                    };
                    let s_in = in_scale(input);
                    let (b, shape) = f32_of(model, key)?;
                    let q: Vec<i32> = b
                        .iter()
                        .zip(&ws)
                        .map(|(&b, &s)| {
                            (f64::from(b) / (f64::from(s) * s_in))
                                .round()
                                .clamp(i32::MIN as f64, i32::MAX as f64)
                                as i32
                        })
                        .collect();
                    // A linear layer reading an asymmetric input computes `W (q - zp)`: the
                    // `- zp W 1` is folded into its bias (convolutions subtract the zero point
                    // per tap instead, because their padding is the real zero).
                    let zp = input.map_or(0, |s| sites::zero_point(&cfg, s));
                    let cols = wq.len() / ws.len();
                    let q: Vec<i32> = if zp != 0 && weight != TensorKind::BackboneWeight {
                        q.iter()
                            .enumerate()
                            .map(|(o, &b)| {
                                let sum: i64 = wq[o * cols..(o + 1) * cols]
                                    .iter()
                                    .map(|&v| i64::from(v))
                                    .sum();
                                (i64::from(b) - i64::from(zp) * sum)
                                    .clamp(i64::from(i32::MIN), i64::from(i32::MAX))
                                    as i32
                            })
                            .collect()
                    } else {
                        q
                    };
                    w.push(i32_spec(key.name().as_str(), &shape, &q));
                }
            }
            Ok(())
        })();
        r.map_err(|e| {
            err = Some(e);
        })
    })
    .map_err(|()| err.take().unwrap_or_else(|| anyhow!("quantization failed")))?;
    w.push(TensorSpec::f32(
        sites::ACT_SCALE,
        &[scales.len() as u32],
        scales,
    ));
    let mut layer = Vec::new();
    for l in 0..cfg.n_layers {
        // `x` enters the MLP at its own scale (folded into `mlp.0`): the identity.
        let x_to_cat = Requant::ONE;
        let pv_to_o = requant(
            f64::from(PROB_SCALE) * sc(Site::V(l)) / sc(Site::O(l)),
            "A v to o",
        )?;
        layer.extend(x_to_cat.to_words());
        layer.extend(pv_to_o.to_words());
    }
    if cfg.n_layers > 0 {
        w.push(i32_spec(
            sites::LAYER_RQ,
            &[cfg.n_layers as u32, 2, 2],
            &layer,
        ));
    }
    w.finish()
}

/// `[rows][cols]` with the first `d` columns times `s_x` and the rest times `s_m`.
fn fold_columns(w: &[f32], cols: usize, d: usize, s_x: f64, s_m: f64) -> Vec<f32> {
    w.iter()
        .enumerate()
        .map(|(k, &v)| (f64::from(v) * if k % cols < d { s_x } else { s_m }) as f32)
        .collect()
}

/// Pushes the int8 weight `key` (values `v`) and its `.wscale`; returns the row scales.
fn push_weight_values(w: &mut BlobWriter, key: TensorKey, shape: &[u32], v: &[f32]) -> Vec<f32> {
    let (q, ws) = quantize_rows(v, shape[0] as usize);
    w.push(TensorSpec {
        name: key.name().as_str().to_string(),
        dtype: DType::I8,
        shape: shape.to_vec(),
        data: q.iter().map(|&x| x as u8).collect(),
        scale: 1.0,
        zero_point: 0,
    });
    w.push(TensorSpec::f32(
        sites::aux_name(key, "wscale").as_str(),
        &[shape[0]],
        &ws,
    ));
    ws
}

/// The f16 blob of the float `model` (every tensor rounded to IEEE half).
pub fn f16_blob(model: &Model<'_>) -> Result<Vec<u8>> {
    let cfg = *model.config();
    let mut w = BlobWriter::new(cfg);
    let mut err = None;
    for_each_required(&cfg, |key| match f32_of(model, key) {
        Ok((v, shape)) => {
            let data = v
                .iter()
                .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
                .collect();
            w.push(TensorSpec {
                name: key.name().as_str().to_string(),
                dtype: DType::F16,
                shape,
                data,
                scale: 1.0,
                zero_point: 0,
            });
            Ok(())
        }
        Err(e) => {
            err = Some(e);
            Err(())
        }
    })
    .map_err(|()| {
        err.take()
            .unwrap_or_else(|| anyhow!("f16 conversion failed"))
    })?;
    w.finish()
}

// ---------------------------------------------------------------------------------------------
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentile_and_mse_clip() {
        let mut h = Hist::default();
        // 10,000 values uniform in [0, 1), then one outlier at 100 (the range doubles to hold it).
        let v: Vec<f32> = (0..10_000).map(|k| k as f32 / 10_000.0).collect();
        h.add(&v);
        h.add(&[-100.0]);
        assert_eq!(h.count, 10_001);
        assert_eq!(h.max, 100.0);
        let p = h.percentile(0.5);
        assert!((p - 0.5).abs() < 0.07, "{p}");
        assert!(h.percentile(0.9999) < 1.1);
        assert_eq!(h.percentile(1.0), 100.0);
        // MSE clip: one value at 100 costs (100 - c)^2, the bulk N (c / 127)^2 / 12, so the
        // optimum is c = 100 / (1 + N / (12 127^2)) = 95.07 for N = 10,000.
        let c = h.mse_clip();
        assert!((c - 95.07).abs() < 0.5, "{c}");
        let mut bulk = Hist::default();
        let many: Vec<f32> = (0..200_000).map(|k| (k % 1000) as f32 / 1000.0).collect();
        bulk.add(&many);
        bulk.add(&[100.0]);
        // With 200,000 values in the bulk the optimum moves to 100 / (1 + 200000 / 193548) = 49.2.
        assert!((bulk.mse_clip() - 49.2).abs() < 0.6, "{}", bulk.mse_clip());
        let mut z = Hist::default();
        z.add(&[0.0, 0.0]);
        assert_eq!(z.max, 0.0);
    }

    #[test]
    fn warp_follows_the_homography() {
        let a = GrayImage::from_fn(64, 48, |x, y| image::Luma([((x * 3 + y * 5) % 251) as u8]));
        let h = [[1.0, 0.0, 5.0], [0.0, 1.0, 3.0], [0.0, 0.0, 1.0]];
        let b = warp(&a, &h);
        assert_eq!(b.get_pixel(20, 10), a.get_pixel(15, 7));
        assert_eq!(b.get_pixel(0, 0).0[0], 0);
        let r = random_homography(320, 240, 7);
        assert_eq!(r, random_homography(320, 240, 7));
        assert_ne!(r, random_homography(320, 240, 8));
        let c = geometry::apply(&r, [0.0, 0.0]).unwrap();
        assert!(c[0].abs() <= 0.15 * 320.0 + 1e-6 && c[1].abs() <= 0.15 * 240.0 + 1e-6);
    }

    #[test]
    fn choice_uses_the_auc_drop_only_for_a_model_that_matches() {
        let rep = |auc_f: f64, auc_q: f64, jaccard: f64| compare::CompareReport {
            float_model: String::new(),
            quant_model: String::new(),
            input: [320, 240],
            n_pairs: 1,
            jaccard,
            n_shared: 1,
            median_px: Some(0.1),
            p95_px: None,
            max_px: None,
            spearman_ua: None,
            spearman_ue: None,
            median_ratio_ua: None,
            median_ratio_ue: None,
            median_ratio_dev_ua: None,
            median_ratio_dev_ue: None,
            n_gt: 1,
            auc_float: Some([0.0, auc_f, 0.0]),
            auc_quant: Some([0.0, auc_q, 0.0]),
            auc_seeds: 1,
            auc5_drop_range: Some([auc_f - auc_q; 2]),
            tolerances: compare::Tolerances::default(),
            violations: Vec::new(),
            pairs: Vec::new(),
        };
        // The coordinates decide, not the AUC drop: a higher Jaccard wins over a smaller drop.
        assert!(choice_score(&rep(60.0, 44.0, 0.75)) < choice_score(&rep(60.0, 53.0, 0.70)));
        assert!(choice_score(&rep(3.0, 3.0, 0.62)) < choice_score(&rep(3.0, 0.0, 0.57)));
        // 8 px per unit of Jaccard, the median, and a quarter of the p95.
        let mut r = rep(60.0, 60.0, 0.9);
        r.p95_px = Some(0.4);
        assert!((choice_score(&r) - (0.1 + 0.1 + 0.8)).abs() < 1e-12);
    }

    #[test]
    fn choice_prefers_p9999_among_ties_and_the_best_otherwise() {
        use Criterion::*;
        assert_eq!(choose(&[]), None);
        // max is best by less than the tie margin: p99.99 (first preference) is kept.
        assert_eq!(
            choose(&[(Max, 1.000), (P9999, 1.015), (Mse, 1.2)]),
            Some(P9999)
        );
        // max is better by more than the margin: max.
        assert_eq!(
            choose(&[(Max, 1.000), (P9999, 1.05), (Mse, 1.2)]),
            Some(Max)
        );
        // A single candidate is kept whatever its rank in the preference.
        assert_eq!(choose(&[(Mse, 3.0)]), Some(Mse));
        // Ties between the two later preferences: max before mse.
        assert_eq!(choose(&[(Mse, 1.0), (Max, 1.01), (P9999, 1.5)]), Some(Max));
    }

    #[test]
    fn criteria_give_one_scale_per_site() {
        let cfg = Config::TINY;
        let mut cal = Calibrator::new(&cfg);
        cal.observe(Site::Fine, &mut [1.0, -2.54, 0.5]);
        for c in Criterion::ALL {
            let s = c.scales(&cal);
            assert_eq!(s.len(), Site::count(&cfg));
            assert_eq!(s[Site::Block(0).index(&cfg)], 1.0, "unseen site");
        }
        let max = Criterion::Max.scales(&cal)[Site::Fine.index(&cfg)];
        assert!((max - 2.54 / 127.0).abs() < 1e-7);
    }
}
