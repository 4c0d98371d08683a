//! `sure match A B`: match two images and show the result.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;

use sure_host::engine::{self, Match};
use sure_host::geometry;
use sure_host::hpatches::read_homography;
use sure_host::image_io::{self, InputSize};
use sure_host::viz::{self, ColorBy};

/// Arguments of `sure match`.
#[derive(clap::Args)]
pub struct Args {
    /// First image (PNG, JPEG, PGM/PPM; colour and 16-bit are converted to 8-bit gray).
    pub a: PathBuf,
    /// Second image.
    pub b: PathBuf,
    /// Model file (.sure blob or .safetensors export). Default: models/sure-tiny-int8.sure,
    /// else models/sure-tiny-f32.sure, else the random test weights.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Write the matches as JSON (coordinates in pixels of the original images).
    #[arg(long, value_name = "OUT.json")]
    pub json: Option<PathBuf>,
    /// Draw the matches side by side, coloured by uncertainty.
    #[arg(long, value_name = "OUT.png")]
    pub viz: Option<PathBuf>,
    /// Model input: image A's longer side is resized to this, keeping its aspect, both sides
    /// rounded to multiples of 8; image B is resized to the same input size.
    #[arg(long, default_value_t = 320, value_name = "S")]
    pub max_side: u32,
    /// Model input size WxH (multiples of 8), instead of --max-side.
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// What colours the match lines.
    #[arg(long, value_enum, default_value_t = ColorBy::Epistemic)]
    pub color_by: ColorBy,
    /// Ground-truth homography A -> B (3x3 text): also report end-point and corner errors.
    #[arg(long, value_name = "H.txt")]
    pub gt: Option<PathBuf>,
    /// The camera of both images, original pixels (centres at integers, OpenCV's convention):
    /// also estimate their relative pose (essential matrix, as the firmware does).
    #[arg(long, value_name = "FX,FY,CX,CY")]
    pub intrinsics: Option<String>,
    #[command(flatten)]
    pub refine: super::RefineArgs,
}

/// The motion `sure match` estimates from its matches, as the firmware does after each pair:
/// the homography (always) and the relative pose (with `--intrinsics`), each weighted by the
/// matches' inverse variances.
#[derive(Serialize)]
struct GeometryJson {
    /// A -> B in original pixels (centres at i + 0.5), row-major, h33 = 1; `None`: no fit.
    homography: Option<[[f64; 3]; 3]>,
    homography_inliers: usize,
    /// Rotation A -> B (`X_B = R X_A + t`), row-major.
    rotation: Option<[[f64; 3]; 3]>,
    /// Unit translation direction A -> B.
    translation: Option<[f64; 3]>,
    pose_inliers: usize,
    /// One standard deviation of the rotation (the covariance's rotation block, its largest
    /// eigen-direction), degrees.
    rotation_sigma_deg: Option<f64>,
    /// One standard deviation of the translation direction, degrees.
    translation_sigma_deg: Option<f64>,
}

fn parse_intrinsics(s: &str) -> Result<sure_geometry::pose::Intrinsics<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .ok()
        .filter(|v: &Vec<f64>| v.len() == 4)
        .with_context(|| format!("--intrinsics '{s}': expected FX,FY,CX,CY (four numbers)"))?;
    sure_geometry::pose::Intrinsics::new(v[0], v[1], v[2], v[3]).map_err(|_| {
        anyhow::anyhow!("--intrinsics '{s}': focal lengths must be positive and every value finite")
    })
}

/// Fits the homography and, given the camera, the relative pose of `ms` (original pixels);
/// prints them.
fn fit_geometry(
    ms: &[Match],
    thr: f64,
    k: Option<sure_geometry::pose::Intrinsics<f64>>,
) -> Result<GeometryJson> {
    use sure_geometry::homography::Slices;
    use sure_geometry::pose;
    let (src, dst) = engine::point_pairs(ms);
    let w = sure_host::hpatches::Weighting::InverseVariance.of(ms);
    let mut out = GeometryJson {
        homography: None,
        homography_inliers: 0,
        rotation: None,
        translation: None,
        pose_inliers: 0,
        rotation_sigma_deg: None,
        translation_sigma_deg: None,
    };
    match geometry::ransac_homography_weighted(
        &src,
        &dst,
        w.as_deref(),
        &geometry::RansacParams {
            threshold: thr,
            ..Default::default()
        },
    ) {
        Some(r) => {
            let h = r.h;
            outln!(
                "motion:  homography A -> B ({} of {} inliers at {thr:.1} px, weighted): [{:.4} {:.4} {:.2}; {:.4} {:.4} {:.2}; {:.3e} {:.3e} 1]",
                r.n_inliers(),
                ms.len(),
                h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2], h[2][0], h[2][1]
            );
            out.homography = Some(h);
            out.homography_inliers = r.n_inliers();
        }
        None => outln!("motion:  no homography from {} matches", ms.len()),
    }
    let Some(k) = k else { return Ok(out) };
    // The matches put pixel centres at i + 0.5, the intrinsics at i.
    let ks = k.for_half_pixel_centres();
    let fit = Slices::new(&src, &dst, w.as_deref()).ok().and_then(|px| {
        let params = pose::PoseParams {
            threshold: pose::threshold_from_pixels(0.5, &k, &k),
            ..pose::PoseParams::default()
        };
        pose::ransac(&pose::Calibrated::new(&px, ks, ks), &params, None).ok()
    });
    match fit {
        Some(p) => {
            let angle = pose::rotation_error_deg(&p.r, &geometry::IDENTITY);
            let sd = |a: usize, b: usize| {
                p.covariance.map(|c| {
                    // Largest variance of the 2x2 or 3x3 block: bounded by its trace.
                    (a..b).map(|i| c[i][i]).sum::<f64>().sqrt().to_degrees()
                })
            };
            outln!(
                "         pose A -> B ({} of {} inliers at 0.5 px, {} in front): rotation {angle:.2} deg, t = [{:.3} {:.3} {:.3}]{}",
                p.n_inliers,
                ms.len(),
                p.n_in_front,
                p.t[0],
                p.t[1],
                p.t[2],
                match (sd(0, 3), sd(3, 5)) {
                    (Some(r), Some(t)) => format!(" (1 sigma: R {r:.3} deg, t {t:.3} deg)"),
                    _ => String::new(),
                }
            );
            out.rotation = Some(p.r);
            out.translation = Some(p.t);
            out.pose_inliers = p.n_inliers;
            out.rotation_sigma_deg = sd(0, 3);
            out.translation_sigma_deg = sd(3, 5);
        }
        None => outln!("         no relative pose from {} matches", ms.len()),
    }
    Ok(out)
}

/// The JSON of `sure match`. Uncertainties are standard deviations of the B point, in pixels
/// (`*_px`: of the original image B; `*_input_px`: of the model input), from the variances
/// `u` in cells² that `sure-core` gives (`8 sqrt(u)` input pixels, times B's scale); the raw
/// variances are there too (`*_cells2`).
#[derive(Serialize)]
struct MatchJson<'a> {
    keypoints0: Vec<[f32; 2]>,
    keypoints1: Vec<[f32; 2]>,
    confidence: Vec<f32>,
    /// Aleatoric standard deviation of each output point, original pixels of B.
    sigma_aleatoric_px: Vec<f32>,
    /// Epistemic standard deviation of each output point, original pixels of B.
    sigma_epistemic_px: Vec<f32>,
    sigma_aleatoric_input_px: Vec<f32>,
    sigma_epistemic_input_px: Vec<f32>,
    /// The network's own standard deviations (of its own point, before refinement).
    network_sigma_aleatoric_px: Vec<f32>,
    network_sigma_epistemic_px: Vec<f32>,
    aleatoric_cells2: Vec<f32>,
    epistemic_cells2: Vec<f32>,
    /// What the refinement did to each match: refined, flat, border, diverged (none: it did
    /// not run).
    refine_outcome: Vec<&'static str>,
    image0: &'a str,
    image1: &'a str,
    image0_size: [u32; 2],
    image1_size: [u32; 2],
    model: String,
    model_input: [u32; 2],
    /// Pixels of B's original per model-input pixel (the factor of the `*_px` sigmas).
    b_scale: f32,
    /// The sub-pixel refinement that ran ("none": the network's positions).
    refine: String,
    /// Where the uncertainty filter ran: final (after the refinement) or network.
    filter: engine::FilterMode,
    /// Matches the refinement moved, and why the others kept the network's position.
    refine_stats: Option<RefineStatsJson>,
    /// The homography and (with `--intrinsics`) the relative pose of the matches.
    geometry: GeometryJson,
}

#[derive(Serialize)]
struct RefineStatsJson {
    refined: usize,
    flat: usize,
    outside: usize,
    diverged: usize,
    /// Left unrefined by `--refine-max-matches`.
    skipped: usize,
    /// Gauss-Newton steps over all matches.
    steps: usize,
    median_shift_input_px: Option<f32>,
}

/// The `p` quantile of ascending `sorted` (`stats::quantile_sorted`).
fn percentile(sorted: &[f32], p: f64) -> f32 {
    let v: Vec<f64> = sorted.iter().map(|&x| f64::from(x)).collect();
    sure_host::stats::quantile_sorted(&v, p).unwrap_or(f64::NAN) as f32
}

fn stats(name: &str, mut v: Vec<f32>) -> String {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return format!("{name}: n/a");
    }
    v.sort_by(f32::total_cmp);
    format!(
        "{name} median {:.4} (5%: {:.4}, 95%: {:.4})",
        percentile(&v, 0.5),
        percentile(&v, 0.05),
        percentile(&v, 0.95)
    )
}

/// Runs `sure match`.
pub fn run(args: Args) -> Result<()> {
    args.refine.check()?;
    if args.max_side < image_io::MIN_INPUT_SIDE {
        anyhow::bail!(
            "--max-side {} is below the smallest model input side ({} px)",
            args.max_side,
            image_io::MIN_INPUT_SIDE
        );
    }
    let explicit_size = args.size.as_deref().map(InputSize::parse).transpose()?;
    super::check_output_paths([args.json.as_ref(), args.viz.as_ref()])?;
    // Read the ground truth now, so that a bad file stops the run before any matching.
    let gt = args.gt.as_deref().map(read_homography).transpose()?;
    let intrinsics = args
        .intrinsics
        .as_deref()
        .map(parse_intrinsics)
        .transpose()?;
    let a = image_io::load_gray(&args.a)?;
    let b = image_io::load_gray(&args.b)?;
    let size = match explicit_size {
        Some(s) => s,
        None => InputSize::fit_longer(a.size().0, a.size().1, args.max_side)?,
    };
    let model = engine::load_model(args.model.as_deref())?;
    outln!("model:   {}", model.describe());
    for (tag, img) in [("A", &a), ("B", &b)] {
        let (w, h) = img.size();
        let notes = if img.notes.is_empty() {
            String::new()
        } else {
            format!(" ({})", img.notes.join("; "))
        };
        outln!("image {tag}: {} {w}x{h}{notes}", img.path.display());
    }
    let aspect = |s: (u32, u32)| f64::from(s.0) / f64::from(s.1);
    let how = if args.size.is_some() {
        "as given"
    } else {
        "aspect of A kept"
    };
    outln!("input:   {size} ({how}; both images resized to it)");
    if (aspect(a.size()) / aspect(b.size()) - 1.0).abs() > 0.1 {
        outln!(
            "note:    A and B differ in aspect; B is stretched to the input size and mapped back"
        );
    }
    let mut matcher = engine::open_matcher(&model, size)?;
    matcher.set_threshold(args.refine.threshold());
    let result = engine::run_pair(
        matcher.as_mut(),
        &a,
        &b,
        args.refine.params().as_ref(),
        args.refine.filter,
    )?;
    let ms: &[Match] = &result.matches;
    outln!(
        "matches: {} in {:.1} ms",
        ms.len(),
        result.match_time.as_secs_f64() * 1e3
    );
    match &result.refine {
        Some(r) => outln!(
            "refine:  LK {kind} {w}x{w}: {} moved (median {} px at the input size), kept: {} flat, {} at a border, {} diverged, {} skipped; {} Gauss-Newton steps; {:.1} ms",
            r.stats.refined,
            r.median_shift.map_or("n/a".to_string(), |v| format!("{v:.2}")),
            r.stats.flat,
            r.stats.outside,
            r.stats.diverged,
            r.stats.skipped,
            r.stats.steps,
            r.time.as_secs_f64() * 1e3,
            w = 2 * r.params.radius + 1,
            kind = match r.params.motion {
                engine::Motion::Affine => "affine",
                engine::Motion::Translation => "translation",
            }
        ),
        None => outln!("refine:  none (the network's positions)"),
    }
    // Standard deviations in B's original pixels (the matches' coordinates are there too).
    let (sbx, sby) = image_io::to_original_scale(b.size(), size);
    let b_scale = (0.5 * (sbx + sby)) as f32;
    let sigma = |u: f32| Match::sigma_px(u) * b_scale;
    outln!(
        "filter:  {} (quantiles of u_a / u_e {})",
        match args.refine.filter {
            engine::FilterMode::Final =>
                "on the output points' uncertainties, after the refinement",
            engine::FilterMode::Network => "on the network's uncertainties, before the refinement",
            engine::FilterMode::None => "off",
        },
        {
            let (qa, qe) = matcher.model_quantiles();
            format!("{qa} / {qe}")
        }
    );
    if !ms.is_empty() {
        outln!(
            "         {}",
            stats(
                "sigma_a px",
                ms.iter().map(|m| sigma(m.aleatoric)).collect()
            )
        );
        outln!(
            "         {}",
            stats(
                "sigma_e px",
                ms.iter().map(|m| sigma(m.epistemic)).collect()
            )
        );
        outln!(
            "         {}",
            stats("confidence", ms.iter().map(|m| m.confidence).collect())
        );
    }
    if let Some(h) = gt {
        let epe: Vec<f32> = ms
            .iter()
            .map(|m| {
                geometry::apply(&h, [f64::from(m.a[0]), f64::from(m.a[1])])
                    .map_or(f32::INFINITY, |p| {
                        (p[0] - f64::from(m.b[0])).hypot(p[1] - f64::from(m.b[1])) as f32
                    })
            })
            .collect();
        if !epe.is_empty() {
            let within =
                |t: f32| epe.iter().filter(|&&e| e <= t).count() as f64 / epe.len() as f64 * 100.0;
            outln!(
                "gt:      {}; within 3 px: {:.0}%, 8 px: {:.0}%",
                stats("end-point error px", epe.clone()),
                within(3.0),
                within(8.0)
            );
            let (src, dst) = engine::point_pairs(ms);
            let thr = 3.0 * f64::from(a.size().0.min(a.size().1)) / 480.0;
            match geometry::ransac_homography(
                &src,
                &dst,
                &geometry::RansacParams {
                    threshold: thr.max(1.0),
                    ..Default::default()
                },
            ) {
                Some(r) => outln!(
                    "         RANSAC: {} inliers, corner error {:.2} px",
                    r.n_inliers(),
                    geometry::corner_error(&h, &r.h, a.size().0 as usize, a.size().1 as usize)
                ),
                None => outln!("         RANSAC: no homography from {} matches", ms.len()),
            }
        }
    }
    // The protocol's threshold, max(1, 3 S / 480) model-input pixels, in B's original pixels.
    let thr_px =
        (3.0 * f64::from(size.width.min(size.height)) / 480.0).max(1.0) * f64::from(b_scale);
    let geometry_json = fit_geometry(ms, thr_px, intrinsics)?;
    if let Some(path) = &args.json {
        let (a_path, b_path) = (args.a.display().to_string(), args.b.display().to_string());
        let out = MatchJson {
            keypoints0: ms.iter().map(|m| m.a).collect(),
            keypoints1: ms.iter().map(|m| m.b).collect(),
            confidence: ms.iter().map(|m| m.confidence).collect(),
            sigma_aleatoric_px: ms.iter().map(|m| sigma(m.aleatoric)).collect(),
            sigma_epistemic_px: ms.iter().map(|m| sigma(m.epistemic)).collect(),
            sigma_aleatoric_input_px: ms.iter().map(|m| Match::sigma_px(m.aleatoric)).collect(),
            sigma_epistemic_input_px: ms.iter().map(|m| Match::sigma_px(m.epistemic)).collect(),
            network_sigma_aleatoric_px: ms.iter().map(|m| sigma(m.net_aleatoric)).collect(),
            network_sigma_epistemic_px: ms.iter().map(|m| sigma(m.net_epistemic)).collect(),
            aleatoric_cells2: ms.iter().map(|m| m.aleatoric).collect(),
            epistemic_cells2: ms.iter().map(|m| m.epistemic).collect(),
            refine_outcome: ms.iter().map(|m| m.refine.name()).collect(),
            b_scale,
            filter: args.refine.filter,
            image0: &a_path,
            image1: &b_path,
            image0_size: [a.size().0, a.size().1],
            image1_size: [b.size().0, b.size().1],
            model: model.path.display().to_string(),
            model_input: [size.width, size.height],
            refine: args.refine.describe(),
            refine_stats: result.refine.as_ref().map(|r| RefineStatsJson {
                refined: r.stats.refined,
                flat: r.stats.flat,
                outside: r.stats.outside,
                diverged: r.stats.diverged,
                skipped: r.stats.skipped,
                steps: r.stats.steps,
                median_shift_input_px: r.median_shift,
            }),
            geometry: geometry_json,
        };
        let text = serde_json::to_string(&out).context("cannot serialise the matches")?;
        std::fs::write(path, text + "\n")
            .with_context(|| format!("cannot write '{}'", path.display()))?;
        outln!("wrote   {}", path.display());
    }
    if let Some(path) = &args.viz {
        let stem = model
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let untrained = if model.untrained {
            " (random weights)"
        } else {
            ""
        };
        let scene = viz::Scene {
            a: &a.gray,
            b: &b.gray,
            matches: ms,
            title: format!("{stem}{untrained}: {} matches at {size}", ms.len()),
        };
        viz::write_png(&scene, args.color_by, path)?;
        outln!("wrote   {}", path.display());
    }
    Ok(())
}
