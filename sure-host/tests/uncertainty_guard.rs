//! Guards on what the uncertainties of the shipped model are worth, on the committed val
//! subset `tests/data/hpatches-mini` (4 sequences x 5 pairs of the val split, 320x240):
//!
//! * the output matches of `sure eval hpatches` (the shipped int8 model, affine refinement,
//!   filter on the final uncertainty) have a pooled Spearman(EPE, u_e) and (EPE, u_a) above
//!   the floors below, and dropping the 50 % most uncertain (by u_e) at least halves the mean
//!   end-point error;
//! * without the refinement (`--refine none`), the network's output matches' u_e (the head's
//!   u_e over the coarse confidence, plus the variance of the match's disagreement with its
//!   neighbours' affine motion, `sure_core::pipeline::consistency`) ranks their errors above
//!   the same kind of floors;
//! * the int8 model's u_a and u_e keep the float model's scale on shared matches (`sure
//!   compare --max-u-ratio-dev`).
//!
//! The floors sit below what the shipped model measures here (see `docs/MODEL.md`,
//! "Uncertainty of the output point"): a model or a change that makes the uncertainties stop
//! ranking the errors fails this test. Unlike the random-weight goldens, these run the trained
//! weights, in the regime where the head's evidence is small.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn sure(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_sure"))
        .current_dir(root())
        .args(args)
        .output()
        .expect("run sure");
    assert!(
        out.status.success(),
        "sure {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Measured on this subset with the shipped int8 model (2026-12-17): pooled Spearman(EPE, u_e)
/// 0.514, (EPE, u_a) 0.477; mean EPE 4.96 px, 0.12 px after dropping the 50 % most uncertain
/// by u_e (on the 150 val pairs: 0.623, 0.593, 4.61 -> 0.13 px).
const MIN_SPEARMAN_UE: f64 = 0.45;
const MIN_SPEARMAN_UA: f64 = 0.40;
/// Dropping the 50 % most uncertain must cut the mean end-point error at least this much
/// (the target: by half).
const MAX_MEAN_EPE_RATIO_AT_HALF: f64 = 0.5;
/// Median |u_int8 / u_f32 - 1| on shared matches (measured here 0.079 for u_a, 0.038 for u_e;
/// on the 150 val pairs 0.084 and 0.038).
const MAX_U_RATIO_DEV: f64 = 0.1;

#[test]
fn shipped_model_uncertainties_rank_the_errors_of_its_output_matches() {
    let model = root().join("models/sure-tiny-int8.sure");
    if !model.exists() {
        panic!("the shipped model {} is missing", model.display());
    }
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("eval.json");
    sure(&[
        "eval",
        "hpatches",
        "tests/data/hpatches-mini",
        "--short-side",
        "240",
        "--json",
        json.to_str().unwrap(),
    ]);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let u = &v["uncertainty"];
    let ue = u["spearman_epe_epistemic"].as_f64().unwrap();
    let ua = u["spearman_epe_aleatoric"].as_f64().unwrap();
    assert!(ue >= MIN_SPEARMAN_UE, "Spearman(EPE, u_e) {ue}");
    assert!(ua >= MIN_SPEARMAN_UA, "Spearman(EPE, u_a) {ua}");
    let sp = &u["sparsification_epistemic"];
    let all = sp["mean_epe"].as_f64().unwrap();
    let half = sp["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["dropped"].as_f64() == Some(0.5))
        .expect("the 50 % row");
    let kept = half["mean_epe"].as_f64().unwrap();
    assert!(
        kept <= MAX_MEAN_EPE_RATIO_AT_HALF * all,
        "mean EPE {all} -> {kept} after dropping the 50 % most uncertain"
    );
    // The oracle is never worse than the uncertainty.
    assert!(half["oracle_mean_epe"].as_f64().unwrap() <= kept);
}

/// Measured on this subset (2026-12-22), `--refine none`: Spearman(EPE, u_e) 0.737, mean EPE
/// 6.15 px, 0.91 px after dropping the 50 % most uncertain (on the 150 val pairs: 0.676, 6.53
/// -> 1.92 px). The floors are the issue's targets; the form before the motion-consistency
/// term (the head's u_e over P: 0.403, 7.32 -> 4.18 px here) fails both, and the head's u_e
/// alone (0.282 on val) fails them further.
const MIN_SPEARMAN_UE_NETWORK: f64 = 0.6;
const MAX_MEAN_EPE_RATIO_AT_HALF_NETWORK: f64 = 0.5;

/// The end-point error's Spearman with u_e and the mean EPE all / after dropping the 50 % most
/// uncertain, from `sure eval hpatches` on the subset with `extra` arguments.
fn eval_uncertainty(extra: &[&str]) -> (f64, f64, f64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("eval.json");
    let mut args = vec![
        "eval",
        "hpatches",
        "tests/data/hpatches-mini",
        "--short-side",
        "240",
        "--json",
        json.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    sure(&args);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let u = &v["uncertainty"];
    let sp = &u["sparsification_epistemic"];
    let half = sp["rows"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["dropped"].as_f64() == Some(0.5))
        .expect("the 50 % row");
    (
        u["spearman_epe_epistemic"].as_f64().unwrap(),
        sp["mean_epe"].as_f64().unwrap(),
        half["mean_epe"].as_f64().unwrap(),
        half["oracle_mean_epe"].as_f64().unwrap(),
    )
}

#[test]
fn network_only_uncertainty_doubts_the_coarse_cell() {
    let (ue, all, kept, oracle) = eval_uncertainty(&["--refine", "none"]);
    assert!(
        ue >= MIN_SPEARMAN_UE_NETWORK,
        "network only: Spearman(EPE, u_e) {ue}"
    );
    assert!(
        kept <= MAX_MEAN_EPE_RATIO_AT_HALF_NETWORK * all,
        "network only: mean EPE {all} -> {kept} after dropping the 50 % most uncertain"
    );
    assert!(oracle <= kept);
}

#[test]
fn int8_uncertainties_keep_the_float_scale() {
    let out = sure(&[
        "compare",
        "models/sure-tiny-f32.sure",
        "models/sure-tiny-int8.sure",
        "tests/data/hpatches-mini",
        "--max-u-ratio-dev",
        &MAX_U_RATIO_DEV.to_string(),
    ]);
    assert!(out.contains("median u_e quant / float"), "{out}");
}
