//! `sure compare`: runs a float and a quantized model on the same image pairs and measures how
//! far the quantized matches are from the float ones.
//!
//! Per pair, both models see the two images resized to one input size (`--size`). A match is
//! identified by its coarse cells `(i, j)`: `i` is the cell of `a` (exact: `a` is a cell centre)
//! and `j = floor(b / 8)` (exact unless the refinement `psi` sits on a cell edge, |psi| = 0.5).
//!
//! - coarse agreement: Jaccard `|F ∩ Q| / |F ∪ Q|` of the `(i, j)` sets, pooled over pairs;
//! - coordinate difference `|b_F - b_Q|` in input pixels on shared matches: median and p95;
//! - Spearman rank correlation of `u_a` and of `u_e` between the models on shared matches;
//! - with ground truth (`H_1_k` of HPatches folders, `<stem>_H.txt` of plain pairs): the
//!   homography AUC@3/5/10 px of each model (RANSAC in input pixels as `sure eval hpatches`,
//!   corner error in original pixels), averaged over RANSAC seeds (`--seeds`, [`AUC_SEEDS`]
//!   by default), with the range of one seed's AUC@5 drop beside the mean: with one
//!   seed, two match sets that differ by a single match draw different samples, and at 150
//!   pairs one pair crossing a threshold moves an AUC by up to 0.67 points (seen: an f16 model
//!   0.006 px from float, AUC@5 0.45 points lower with seed 0).
//!
//! Tolerances (`--max-…`, `--min-…`) turn the report into a check: violations are listed and the
//! command exits non-zero.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::engine::{Match, PairMatcher};
use crate::geometry::{self, Mat3, RansacParams};
use crate::hpatches;
use crate::image_io::{self, InputSize};

/// One image pair, with its ground-truth homography file if any.
#[derive(Clone, Debug)]
pub struct PairSpec {
    pub name: String,
    pub a: PathBuf,
    pub b: PathBuf,
    /// 3x3 text file mapping pixels of A to B.
    pub h: Option<PathBuf>,
}

const PLAIN_EXTENSIONS: [&str; 5] = ["png", "pgm", "ppm", "jpg", "jpeg"];

/// The pairs under `dir`: HPatches-format sequences (`1.png`, `k.png`, `H_1_k`), or plain pairs
/// `<stem>_a.<ext>` + `<stem>_b.<ext>` (+ `<stem>_H.txt`), or `a.<ext>` + `b.<ext>` (+ `H_a_b.txt`).
pub fn discover_pairs(dir: &Path) -> Result<Vec<PairSpec>> {
    if !dir.is_dir() {
        bail!(
            "pairs folder '{}' does not exist or is not a folder",
            dir.display()
        );
    }
    let mut pairs = Vec::new();
    if let Ok(seqs) = hpatches::discover(dir) {
        for s in seqs {
            for (k, img, h) in s.targets {
                pairs.push(PairSpec {
                    name: format!("{}/1-{k}", s.name),
                    a: s.reference.clone(),
                    b: img,
                    h: Some(h),
                });
            }
        }
        return Ok(pairs);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list '{}'", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    for f in &files {
        let (Some(stem), Some(ext)) = (
            f.file_stem().and_then(|s| s.to_str()),
            f.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        if !PLAIN_EXTENSIONS.contains(&ext.to_ascii_lowercase().as_str()) {
            continue;
        }
        let (b_name, h_name, name) = if stem == "a" {
            (
                format!("b.{ext}"),
                "H_a_b.txt".to_string(),
                "a-b".to_string(),
            )
        } else if let Some(base) = stem.strip_suffix("_a") {
            (
                format!("{base}_b.{ext}"),
                format!("{base}_H.txt"),
                base.to_string(),
            )
        } else {
            continue;
        };
        let b = dir.join(b_name);
        if !b.is_file() {
            bail!("'{}' has no partner '{}'", f.display(), b.display());
        }
        let h = dir.join(h_name);
        pairs.push(PairSpec {
            name,
            a: f.clone(),
            b,
            h: h.is_file().then_some(h),
        });
    }
    if pairs.is_empty() {
        bail!(
            "no image pairs under '{}' (expected HPatches sequences, or files NAME_a.png + NAME_b.png [+ NAME_H.txt])",
            dir.display()
        );
    }
    Ok(pairs)
}

/// Limits that make `sure compare` fail.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Tolerances {
    pub max_median_px: Option<f64>,
    pub max_p95_px: Option<f64>,
    pub min_jaccard: Option<f64>,
    pub min_spearman_ua: Option<f64>,
    pub min_spearman_ue: Option<f64>,
    /// Largest drop of AUC@5 px (in points, float minus quantized).
    pub max_auc5_drop: Option<f64>,
    /// Largest median `|u_quant / u_float - 1|` over shared matches, for u_a and for u_e (the
    /// quantized uncertainties must keep the float scale, not only its ranking).
    pub max_u_ratio_dev: Option<f64>,
}

/// One pair's comparison.
#[derive(Clone, Debug, Serialize)]
pub struct PairComparison {
    pub name: String,
    pub n_float: usize,
    pub n_quant: usize,
    pub n_shared: usize,
    pub jaccard: f64,
    pub median_px: Option<f64>,
    pub corner_error_float: Option<f64>,
    pub corner_error_quant: Option<f64>,
}

/// The whole comparison.
#[derive(Clone, Debug, Serialize)]
pub struct CompareReport {
    pub float_model: String,
    pub quant_model: String,
    pub input: [u32; 2],
    pub n_pairs: usize,
    /// Pooled Jaccard of the `(i, j)` sets.
    pub jaccard: f64,
    pub n_shared: usize,
    pub median_px: Option<f64>,
    pub p95_px: Option<f64>,
    pub max_px: Option<f64>,
    pub spearman_ua: Option<f64>,
    pub spearman_ue: Option<f64>,
    /// Median of `u_quant / u_float` over shared matches, for u_a and u_e.
    pub median_ratio_ua: Option<f64>,
    pub median_ratio_ue: Option<f64>,
    /// Median of `|u_quant / u_float - 1|`, for u_a and u_e.
    pub median_ratio_dev_ua: Option<f64>,
    pub median_ratio_dev_ue: Option<f64>,
    /// Pairs with ground truth.
    pub n_gt: usize,
    pub auc_float: Option<[f64; 3]>,
    pub auc_quant: Option<[f64; 3]>,
    /// RANSAC seeds the AUCs are the mean over.
    pub auc_seeds: u64,
    /// Smallest and largest AUC@5 drop (float minus quantized) of one seed: how far RANSAC
    /// alone moves the drop.
    pub auc5_drop_range: Option<[f64; 2]>,
    pub tolerances: Tolerances,
    pub violations: Vec<String>,
    pub pairs: Vec<PairComparison>,
}

/// Coarse cells `(i, j)` of a match at a grid of width `w8` (see the module doc).
pub fn cells(m: &Match, w8: usize, h8: usize) -> (usize, usize) {
    let cell = |p: [f32; 2]| {
        let c = ((p[0] / 8.0).floor().max(0.0) as usize).min(w8 - 1);
        let r = ((p[1] / 8.0).floor().max(0.0) as usize).min(h8 - 1);
        r * w8 + c
    };
    (cell(m.a), cell(m.b))
}

/// Shared-match statistics of one pair: `(n_union, shared (float, quant) index pairs)`.
pub fn shared_matches(
    f: &[Match],
    q: &[Match],
    w8: usize,
    h8: usize,
) -> (usize, Vec<(usize, usize)>) {
    let qmap: HashMap<(usize, usize), usize> = q
        .iter()
        .enumerate()
        .map(|(k, m)| (cells(m, w8, h8), k))
        .collect();
    let shared: Vec<(usize, usize)> = f
        .iter()
        .enumerate()
        .filter_map(|(k, m)| qmap.get(&cells(m, w8, h8)).map(|&kq| (k, kq)))
        .collect();
    (f.len() + q.len() - shared.len(), shared)
}

use crate::stats::quantile;

/// RANSAC seeds the AUCs are averaged over (seed 0 gives the per-pair corner errors).
pub const AUC_SEEDS: u64 = 5;

/// Corner error (original pixels) of the RANSAC homography of `matches` (input pixels).
fn corner_error(
    matches: &[Match],
    h_gt: &Mat3,
    a_size: (u32, u32),
    b_size: (u32, u32),
    input: InputSize,
    seed: u64,
) -> Option<f64> {
    let mut m = matches.to_vec();
    m.sort_by(|x, y| y.confidence.total_cmp(&x.confidence));
    m.truncate(hpatches::TOP_K);
    let src: Vec<[f64; 2]> = m
        .iter()
        .map(|m| [f64::from(m.a[0]), f64::from(m.a[1])])
        .collect();
    let dst: Vec<[f64; 2]> = m
        .iter()
        .map(|m| [f64::from(m.b[0]), f64::from(m.b[1])])
        .collect();
    let params = RansacParams {
        threshold: (3.0 * f64::from(input.width.min(input.height)) / 480.0).max(1.0),
        seed,
        ..RansacParams::default()
    };
    let r = geometry::ransac_homography(&src, &dst, &params)?;
    let (sax, say) = image_io::to_original_scale(a_size, input);
    let (sbx, sby) = image_io::to_original_scale(b_size, input);
    let h = geometry::mul(
        &geometry::scaling(sbx, sby),
        &geometry::mul(&r.h, &geometry::scaling(1.0 / sax, 1.0 / say)),
    );
    let e = geometry::corner_error(h_gt, &h, a_size.0 as usize, a_size.1 as usize);
    e.is_finite().then_some(e)
}

/// One pair ready for both matchers: frames at the input size, and the ground truth (the
/// homography in original pixels with the original sizes of A and B).
pub struct LoadedPair {
    pub name: String,
    pub a: image::GrayImage,
    pub b: image::GrayImage,
    pub gt: Option<GroundTruth>,
}

/// A ground-truth homography (original pixels of A to B) with the original sizes of A and B.
pub type GroundTruth = (Mat3, (u32, u32), (u32, u32));

/// Loads pair `p` resized to `input`.
pub fn load_pair(p: &PairSpec, input: InputSize) -> Result<LoadedPair> {
    let a = image_io::load_gray(&p.a)?;
    let b = image_io::load_gray(&p.b)?;
    let h = p.h.as_deref().map(hpatches::read_homography).transpose()?;
    Ok(LoadedPair {
        name: p.name.clone(),
        a: image_io::resize_to(&a.gray, input),
        b: image_io::resize_to(&b.gray, input),
        gt: h.map(|h| (h, a.size(), b.size())),
    })
}

/// Runs both matchers on every pair of `pairs` (`progress(done, total)` after each); the AUCs
/// are the mean over RANSAC seeds `0..seeds` (at least 1).
pub fn compare(
    float: &mut dyn PairMatcher,
    quant: &mut dyn PairMatcher,
    pairs: &[PairSpec],
    names: (&str, &str),
    seeds: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CompareReport> {
    let input = float.input_size();
    compare_loaded(
        float,
        quant,
        pairs.len(),
        &mut |k| load_pair(&pairs[k], input),
        names,
        seeds,
        progress,
    )
}

/// [`compare`] on `n` pairs produced by `load(k)`.
pub fn compare_loaded(
    float: &mut dyn PairMatcher,
    quant: &mut dyn PairMatcher,
    n: usize,
    load: &mut dyn FnMut(usize) -> Result<LoadedPair>,
    names: (&str, &str),
    seeds: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CompareReport> {
    let input = float.input_size();
    if quant.input_size() != input {
        bail!("the two matchers run at different input sizes");
    }
    let (w8, h8) = ((input.width / 8) as usize, (input.height / 8) as usize);
    let (mut inter, mut union) = (0usize, 0usize);
    let (mut diffs, mut ua, mut ue) = (
        Vec::new(),
        (Vec::new(), Vec::new()),
        (Vec::new(), Vec::new()),
    );
    // Per seed, the corner error of every pair with ground truth.
    let n_seeds = seeds.max(1);
    let seeds = n_seeds as usize;
    let (mut err_f, mut err_q) = (vec![Vec::new(); seeds], vec![Vec::new(); seeds]);
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let p = load(k)?;
        let mf = float
            .match_frames(&p.a, &p.b)
            .with_context(|| format!("float model on pair {}", p.name))?;
        let mq = quant
            .match_frames(&p.a, &p.b)
            .with_context(|| format!("quantized model on pair {}", p.name))?;
        let (n_union, shared) = shared_matches(&mf, &mq, w8, h8);
        inter += shared.len();
        union += n_union;
        let mut pd = Vec::with_capacity(shared.len());
        for &(i, j) in &shared {
            let d = f64::from(mf[i].b[0] - mq[j].b[0]).hypot(f64::from(mf[i].b[1] - mq[j].b[1]));
            pd.push(d);
            ua.0.push(f64::from(mf[i].aleatoric));
            ua.1.push(f64::from(mq[j].aleatoric));
            ue.0.push(f64::from(mf[i].epistemic));
            ue.1.push(f64::from(mq[j].epistemic));
        }
        let (cf, cq) = match &p.gt {
            Some((h, sa, sb)) => {
                for s in 0..seeds {
                    let cf = corner_error(&mf, h, *sa, *sb, input, s as u64);
                    let cq = corner_error(&mq, h, *sa, *sb, input, s as u64);
                    err_f[s].push(cf.unwrap_or(f64::INFINITY));
                    err_q[s].push(cq.unwrap_or(f64::INFINITY));
                }
                (
                    err_f[0].last().copied().filter(|e| e.is_finite()),
                    err_q[0].last().copied().filter(|e| e.is_finite()),
                )
            }
            None => (None, None),
        };
        out.push(PairComparison {
            name: p.name.clone(),
            n_float: mf.len(),
            n_quant: mq.len(),
            n_shared: shared.len(),
            jaccard: if n_union == 0 {
                1.0
            } else {
                shared.len() as f64 / n_union as f64
            },
            median_px: quantile(&pd, 0.5),
            corner_error_float: cf,
            corner_error_quant: cq,
        });
        diffs.extend(pd);
        progress(k + 1, n);
    }
    // Mean over the seeds of each seed's AUC.
    let auc = |per_seed: &[Vec<f64>]| {
        (!per_seed[0].is_empty()).then(|| {
            let mut m = [0.0; 3];
            for e in per_seed {
                let a = geometry::error_auc(e, &hpatches::AUC_THRESHOLDS);
                for (mk, ak) in m.iter_mut().zip(a) {
                    *mk += ak * 100.0 / per_seed.len() as f64;
                }
            }
            m
        })
    };
    let auc5 = |e: &Vec<f64>| geometry::error_auc(e, &hpatches::AUC_THRESHOLDS)[1] * 100.0;
    let drops: Vec<f64> = err_f
        .iter()
        .zip(&err_q)
        .filter(|(f, _)| !f.is_empty())
        .map(|(f, q)| auc5(f) - auc5(q))
        .collect();
    let auc5_drop_range = (!drops.is_empty()).then(|| {
        [
            drops.iter().copied().fold(f64::INFINITY, f64::min),
            drops.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ]
    });
    let ratios = |u: &(Vec<f64>, Vec<f64>)| -> Vec<f64> {
        u.0.iter().zip(&u.1).map(|(f, q)| q / f).collect()
    };
    let ratio_ua = crate::uncertainty::ratio_stats(&ratios(&ua));
    let ratio_ue = crate::uncertainty::ratio_stats(&ratios(&ue));
    Ok(CompareReport {
        float_model: names.0.to_string(),
        quant_model: names.1.to_string(),
        input: [input.width, input.height],
        n_pairs: n,
        jaccard: if union == 0 {
            1.0
        } else {
            inter as f64 / union as f64
        },
        n_shared: inter,
        median_px: quantile(&diffs, 0.5),
        p95_px: quantile(&diffs, 0.95),
        max_px: diffs
            .iter()
            .copied()
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v)))),
        spearman_ua: geometry::spearman(&ua.0, &ua.1),
        spearman_ue: geometry::spearman(&ue.0, &ue.1),
        median_ratio_ua: ratio_ua.map(|r| r.0),
        median_ratio_ue: ratio_ue.map(|r| r.0),
        median_ratio_dev_ua: ratio_ua.map(|r| r.1),
        median_ratio_dev_ue: ratio_ue.map(|r| r.1),
        n_gt: err_f[0].len(),
        auc_float: auc(&err_f),
        auc_quant: auc(&err_q),
        auc_seeds: n_seeds,
        auc5_drop_range,
        tolerances: Tolerances::default(),
        violations: Vec::new(),
        pairs: out,
    })
}

/// Checks `r` against `tol`, filling `r.tolerances` and `r.violations`.
pub fn check(r: &mut CompareReport, tol: &Tolerances) {
    r.tolerances = tol.clone();
    let mut v = Vec::new();
    let mut max = |what: &str, got: Option<f64>, limit: Option<f64>| {
        if let Some(l) = limit {
            match got {
                Some(g) if g <= l => {}
                Some(g) => v.push(format!("{what} = {g:.4} is above the limit {l}")),
                None => v.push(format!(
                    "{what} is undefined (no shared matches), limit {l}"
                )),
            }
        }
    };
    max(
        "median coordinate difference (px)",
        r.median_px,
        tol.max_median_px,
    );
    max("p95 coordinate difference (px)", r.p95_px, tol.max_p95_px);
    max(
        "median |u_a quant / float - 1|",
        r.median_ratio_dev_ua,
        tol.max_u_ratio_dev,
    );
    max(
        "median |u_e quant / float - 1|",
        r.median_ratio_dev_ue,
        tol.max_u_ratio_dev,
    );
    let drop = match (r.auc_float, r.auc_quant) {
        (Some(f), Some(q)) => Some(f[1] - q[1]),
        _ => None,
    };
    if tol.max_auc5_drop.is_some() && drop.is_none() {
        v.push("AUC@5 drop is undefined (no pair has a ground-truth homography)".to_string());
    } else {
        max("AUC@5 drop (points)", drop, tol.max_auc5_drop);
    }
    let mut min = |what: &str, got: Option<f64>, limit: Option<f64>| {
        if let Some(l) = limit {
            match got {
                Some(g) if g >= l => {}
                Some(g) => v.push(format!("{what} = {g:.4} is below the limit {l}")),
                None => v.push(format!("{what} is undefined, limit {l}")),
            }
        }
    };
    min("coarse Jaccard", Some(r.jaccard), tol.min_jaccard);
    min("Spearman of u_a", r.spearman_ua, tol.min_spearman_ua);
    min("Spearman of u_e", r.spearman_ue, tol.min_spearman_ue);
    r.violations = v;
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("n/a".to_string(), |x| format!("{x:.digits$}"))
}

/// The report as Markdown.
pub fn markdown(r: &CompareReport) -> String {
    let mut s = format!(
        "# sure compare\n\nfloat: `{}`  \nquantized: `{}`  \ninput {}x{}, {} pairs ({} with ground truth)\n\n",
        r.float_model, r.quant_model, r.input[0], r.input[1], r.n_pairs, r.n_gt
    );
    let auc = |a: Option<[f64; 3]>| {
        a.map_or("n/a".to_string(), |a| {
            format!("{:.2} / {:.2} / {:.2}", a[0], a[1], a[2])
        })
    };
    let rows = vec![
        vec![
            "coarse Jaccard (pooled)".to_string(),
            format!("{:.4}", r.jaccard),
        ],
        vec!["shared matches".to_string(), r.n_shared.to_string()],
        vec!["median coord. diff (px)".to_string(), opt(r.median_px, 4)],
        vec!["p95 coord. diff (px)".to_string(), opt(r.p95_px, 4)],
        vec!["max coord. diff (px)".to_string(), opt(r.max_px, 4)],
        vec!["Spearman u_a".to_string(), opt(r.spearman_ua, 4)],
        vec!["Spearman u_e".to_string(), opt(r.spearman_ue, 4)],
        vec![
            "median u_a quant / float (|· − 1|)".to_string(),
            format!(
                "{} ({})",
                opt(r.median_ratio_ua, 4),
                opt(r.median_ratio_dev_ua, 4)
            ),
        ],
        vec![
            "median u_e quant / float (|· − 1|)".to_string(),
            format!(
                "{} ({})",
                opt(r.median_ratio_ue, 4),
                opt(r.median_ratio_dev_ue, 4)
            ),
        ],
        vec!["AUC@3/5/10 float".to_string(), auc(r.auc_float)],
        vec!["AUC@3/5/10 quantized".to_string(), auc(r.auc_quant)],
        vec![
            format!(
                "AUC@5 drop, mean of {} RANSAC seeds (one seed's smallest / largest)",
                r.auc_seeds
            ),
            match (r.auc_float, r.auc_quant, r.auc5_drop_range) {
                (Some(f), Some(q), Some([lo, hi])) => {
                    format!("{:.2} ({lo:.2} / {hi:.2})", f[1] - q[1])
                }
                _ => "-".to_string(),
            },
        ],
    ];
    s.push_str(&crate::report::table(&["metric", "value"], &rows));
    s.push_str("\n\n");
    let prow: Vec<Vec<String>> = r
        .pairs
        .iter()
        .map(|p| {
            vec![
                p.name.clone(),
                p.n_float.to_string(),
                p.n_quant.to_string(),
                p.n_shared.to_string(),
                format!("{:.3}", p.jaccard),
                opt(p.median_px, 3),
                opt(p.corner_error_float, 2),
                opt(p.corner_error_quant, 2),
            ]
        })
        .collect();
    s.push_str(&crate::report::table(
        &[
            "pair",
            "float",
            "quant",
            "shared",
            "Jaccard",
            "median px",
            "corner err float",
            "corner err quant",
        ],
        &prow,
    ));
    s.push('\n');
    if r.violations.is_empty() {
        s.push_str("\nAll tolerances hold.\n");
    } else {
        s.push_str("\nTolerance violations:\n\n");
        for v in &r.violations {
            s.push_str(&format!("- {v}\n"));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(a: [f32; 2], b: [f32; 2]) -> Match {
        Match {
            a,
            b,
            confidence: 0.5,
            aleatoric: 1.0,
            epistemic: 1.0,
            ..Match::default()
        }
    }

    #[test]
    fn cells_and_shared_matches() {
        // 40x30 grid (320x240): a at the centre of cell (row 2, col 3), b refined into cell 5.
        let x = m([28.0, 20.0], [44.0 + 3.9, 4.0 - 3.9]);
        assert_eq!(cells(&x, 40, 30), (2 * 40 + 3, 5));
        let f = vec![x, m([4.0, 4.0], [12.0, 4.0]), m([12.0, 4.0], [20.0, 4.0])];
        let q = vec![m([4.0, 4.0], [12.5, 4.0]), x];
        let (union, shared) = shared_matches(&f, &q, 40, 30);
        assert_eq!(shared, vec![(0, 1), (1, 0)]);
        assert_eq!(union, 3);
    }

    #[test]
    fn tolerances_report_violations() {
        let mut r = CompareReport {
            float_model: "f".into(),
            quant_model: "q".into(),
            input: [320, 240],
            n_pairs: 1,
            jaccard: 0.8,
            n_shared: 10,
            median_px: Some(0.1),
            p95_px: Some(0.4),
            max_px: Some(0.5),
            spearman_ua: Some(0.99),
            spearman_ue: None,
            median_ratio_ua: Some(1.02),
            median_ratio_ue: None,
            median_ratio_dev_ua: Some(0.05),
            median_ratio_dev_ue: None,
            n_gt: 1,
            auc_float: Some([10.0, 20.0, 30.0]),
            auc_quant: Some([9.0, 18.5, 30.0]),
            auc_seeds: 1,
            auc5_drop_range: Some([1.5, 1.5]),
            tolerances: Tolerances::default(),
            violations: Vec::new(),
            pairs: Vec::new(),
        };
        let ok = Tolerances {
            max_median_px: Some(0.25),
            min_jaccard: Some(0.7),
            max_auc5_drop: Some(2.0),
            ..Default::default()
        };
        check(&mut r, &ok);
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        let bad = Tolerances {
            max_p95_px: Some(0.3),
            max_auc5_drop: Some(1.0),
            min_spearman_ue: Some(0.5),
            ..Default::default()
        };
        check(&mut r, &bad);
        assert_eq!(r.violations.len(), 3, "{:?}", r.violations);
        assert!(markdown(&r).contains("Tolerance violations"));
    }

    #[test]
    fn discovers_plain_and_hpatches_pairs() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let plain = discover_pairs(&root.join("tests/data/regression")).unwrap();
        assert_eq!(plain.len(), 4);
        assert!(plain
            .iter()
            .all(|p| p.h.is_some() && p.name.starts_with("synth_")));
        let hp = discover_pairs(&root.join("tests/data/hpatches-mini")).unwrap();
        assert!(hp.len() >= 5 && hp[0].name.ends_with("/1-2"));
        let demo = discover_pairs(&root.join("assets/demo")).unwrap();
        assert_eq!(demo.len(), 1);
        assert!(demo[0].h.is_some());
        assert!(discover_pairs(&root.join("docs")).is_err());
    }
}
