//! `sure eval pose` on the committed rendered set `tests/data/pose-mini` (6 non-planar pairs at
//! 320x240 from `tools/data.py pose --n 6 --size 320x240 --seed 77`, textures from the val
//! split):
//!
//! * OpenCV SIFT's matches of those pairs (`tests/data/pose-mini/sift-matches`, written by
//!   `tools/compare_pose.py --matches-out`) through the estimator: guards sure-geometry's pose
//!   (eight-point LO-RANSAC, the homography start, Sampson LM) on real matches;
//! * the shipped int8 model end to end.
//!
//! Floors sit below what was measured (2026-12-17): SIFT AUC@5/10/20 92.0 / 96.0 / 98.0 with
//! no failure (62.6 at AUC@5 without the homography start, 44 with 1,000 hypotheses for the
//! model's matches); sure int8 81.1 / 82.2 / 82.8 with the default inverse-variance weights
//! (76.4 / 79.8 / 81.6 unweighted), no failure.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn eval(args: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("pose.json");
    let mut all = vec!["eval", "pose", "tests/data/pose-mini", "--json"];
    all.push(json.to_str().unwrap());
    all.extend_from_slice(args);
    let out = Command::new(env!("CARGO_BIN_EXE_sure"))
        .current_dir(root())
        .args(&all)
        .output()
        .expect("run sure");
    assert!(
        out.status.success(),
        "sure {all:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

fn auc(r: &serde_json::Value) -> [f64; 3] {
    let a = &r["summary"]["auc"];
    [0, 1, 2].map(|i| a[i].as_f64().unwrap())
}

#[test]
fn sift_matches_give_accurate_poses_through_the_estimator() {
    let r = eval(&["--matches", "tests/data/pose-mini/sift-matches"]);
    let a = auc(&r);
    assert!(a[0] >= 85.0 && a[2] >= 95.0, "SIFT pose AUC {a:?}");
    assert_eq!(r["summary"]["n_failed"], 0);
    assert!(r["uncertainty"].is_null());
}

#[test]
fn shipped_model_poses_on_the_rendered_pairs() {
    let r = eval(&["--model", "models/sure-tiny-int8.sure"]);
    let a = auc(&r);
    assert!(a[0] >= 70.0 && a[2] >= 75.0, "sure int8 pose AUC {a:?}");
    assert!(r["summary"]["n_failed"].as_u64().unwrap() <= 1);
    // Deterministic: the same run gives the same numbers.
    let again = eval(&["--model", "models/sure-tiny-int8.sure"]);
    assert_eq!(auc(&again), a);
}

#[test]
fn bad_pose_inputs_are_clear_errors() {
    for (args, says) in [
        (vec!["eval", "pose", "no/such/dir"], "does not exist"),
        (
            vec![
                "eval",
                "pose",
                "tests/data/pose-mini",
                "--matches",
                "no/such/dir",
            ],
            "not a folder",
        ),
        (
            vec![
                "eval",
                "pose",
                "tests/data/pose-mini",
                "--threshold-px",
                "0",
            ],
            "positive",
        ),
        (
            vec![
                "eval",
                "pose",
                "tests/data/pose-mini",
                "--matches",
                "tests/data/pose-mini/sift-matches",
                "--weights",
                "inverse-variance",
            ],
            "uncertainties",
        ),
        (
            vec!["eval", "pose", "tests/data/hpatches-mini"],
            "no pairs file",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_sure"))
            .current_dir(root())
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(says), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
