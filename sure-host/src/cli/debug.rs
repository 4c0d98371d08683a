//! `sure debug …`: hidden developer commands that expose internals to the Python cross-checks
//! (`tools/tests/test_geometry_crosscheck.py`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use sure_host::geometry::{self, Mat3, RansacParams};

/// Developer commands.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Read {"src", "dst", "threshold", "seed", "errors", "thresholds"} as JSON and print the
    /// least-squares and RANSAC homographies and the AUC of "errors" as JSON.
    Geometry {
        /// Input JSON file.
        input: PathBuf,
    },
}

#[derive(Deserialize)]
struct GeometryIn {
    src: Vec<[f64; 2]>,
    dst: Vec<[f64; 2]>,
    threshold: f64,
    #[serde(default)]
    seed: u64,
    /// Errors for the AUC; JSON has no infinity, so `null` stands for a failure.
    #[serde(default)]
    errors: Vec<Option<f64>>,
    #[serde(default)]
    thresholds: Vec<f64>,
}

#[derive(Serialize)]
struct RansacOut {
    h: Mat3,
    inliers: Vec<bool>,
    iterations: usize,
}

#[derive(Serialize)]
struct GeometryOut {
    dlt: Option<Mat3>,
    dlt_refined: Option<Mat3>,
    ransac: Option<RansacOut>,
    auc: Vec<f64>,
}

/// Runs `sure debug`.
pub fn run(c: Command) -> Result<()> {
    let Command::Geometry { input } = c;
    let text = std::fs::read_to_string(&input)
        .with_context(|| format!("cannot read '{}'", input.display()))?;
    let inp: GeometryIn = serde_json::from_str(&text)
        .with_context(|| format!("'{}' is not the expected JSON", input.display()))?;
    let dlt = geometry::dlt(&inp.src, &inp.dst);
    let dlt_refined = dlt.map(|h| geometry::refine_lm(&h, &inp.src, &inp.dst, 20));
    let params = RansacParams {
        threshold: inp.threshold,
        seed: inp.seed,
        ..RansacParams::default()
    };
    let ransac = geometry::ransac_homography(&inp.src, &inp.dst, &params).map(|r| RansacOut {
        h: r.h,
        inliers: r.inliers,
        iterations: r.iterations,
    });
    let errors: Vec<f64> = inp
        .errors
        .iter()
        .map(|e| e.unwrap_or(f64::INFINITY))
        .collect();
    let auc = geometry::error_auc(&errors, &inp.thresholds);
    outln!(
        "{}",
        serde_json::to_string(&GeometryOut {
            dlt,
            dlt_refined,
            ransac,
            auc
        })?
    );
    Ok(())
}
