//! Calibration data: image pools, HPatches sequences or plain images, and the seeded random
//! homographies that turn single images into pairs.

use super::*;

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
