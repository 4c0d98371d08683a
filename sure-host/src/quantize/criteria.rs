//! Histograms of `|x|` per quantization site, the clip criteria (`max`, `p99.99`, `mse`), the
//! calibrating and fake-quantizing [`Trace`]s, and the per-site-group sensitivity study.

use super::*;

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
