//! `sure match` and `sure eval hpatches` end to end through the built binary, on the committed
//! demo pair and on a small HPatches-format folder made from it with known homographies.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use image::{GrayImage, Luma};

fn sure(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sure"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run sure")
}

fn demo(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/demo")
        .join(name)
        .display()
        .to_string()
}

fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "status {:?}\nstdout: {stdout}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn match_demo_pair_writes_json_and_picture() {
    let dir = tempfile::tempdir().unwrap();
    let (json, png) = (dir.path().join("m.json"), dir.path().join("m.png"));
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--json",
        json.to_str().unwrap(),
        "--viz",
        png.to_str().unwrap(),
        "--gt",
        &demo("H_a_b.txt"),
    ]);
    let stdout = ok(&out);
    assert!(stdout.contains("model:"), "{stdout}");
    assert!(stdout.contains("input:   320x240"), "{stdout}");
    assert!(
        stdout.contains("colour image converted to gray"),
        "{stdout}"
    );
    let v = read_json(&json);
    let n = v["keypoints0"].as_array().unwrap().len();
    for key in [
        "keypoints1",
        "confidence",
        "sigma_aleatoric_px",
        "sigma_epistemic_px",
        "sigma_aleatoric_input_px",
        "sigma_epistemic_input_px",
        "network_sigma_aleatoric_px",
        "network_sigma_epistemic_px",
        "aleatoric_cells2",
        "epistemic_cells2",
        "refine_outcome",
    ] {
        assert_eq!(v[key].as_array().unwrap().len(), n, "{key}");
    }
    // Sigmas are 8 sqrt(u) input pixels, times B's scale (1 here: the demo is 320x240).
    for (s, u) in v["sigma_epistemic_input_px"]
        .as_array()
        .unwrap()
        .iter()
        .zip(v["epistemic_cells2"].as_array().unwrap())
    {
        let (s, u) = (s.as_f64().unwrap(), u.as_f64().unwrap());
        assert!((s - 8.0 * u.sqrt()).abs() <= 1e-4 * s.max(1.0), "{s} {u}");
    }
    assert_eq!(v["filter"], "final");
    assert!(stdout.contains("sigma_e px median"), "{stdout}");
    assert!(stdout.contains(&format!("matches: {n} in")), "{stdout}");
    for kp in v["keypoints0"].as_array().unwrap() {
        let (x, y) = (kp[0].as_f64().unwrap(), kp[1].as_f64().unwrap());
        assert!(
            (0.0..=320.0).contains(&x) && (0.0..=240.0).contains(&y),
            "{kp}"
        );
    }
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (480 + 8 + 480, 16 + 360 + 52));
}

#[test]
fn coordinates_are_in_original_pixels() {
    // A at twice its size: the model still sees 320x240, the keypoints come back doubled.
    let dir = tempfile::tempdir().unwrap();
    let a = image::open(demo("a.png")).unwrap().to_luma8();
    let big = image::imageops::resize(&a, 640, 480, image::imageops::FilterType::Triangle);
    let pa = dir.path().join("a640.png");
    big.save(&pa).unwrap();
    let json = dir.path().join("m.json");
    let stdout = ok(&sure(&[
        "match",
        pa.to_str().unwrap(),
        &demo("b.png"),
        "--json",
        json.to_str().unwrap(),
    ]));
    assert!(stdout.contains("input:   320x240"), "{stdout}");
    let v = read_json(&json);
    let kps = v["keypoints0"].as_array().unwrap();
    assert!(!kps.is_empty());
    for kp in kps {
        // Cell centres at 320x240 are 8k + 4; doubled they are 16k + 8.
        let x = kp[0].as_f64().unwrap();
        assert!(
            ((x - 8.0) / 16.0 - ((x - 8.0) / 16.0).round()).abs() < 1e-4,
            "{x}"
        );
        assert!(x <= 640.0);
    }
    assert_eq!(v["image0_size"], serde_json::json!([640, 480]));
}

/// Bilinear warp of `src` by `h` (maps source pixels to destination pixels).
fn warp(src: &GrayImage, h: &[[f64; 3]; 3], w: u32, hgt: u32) -> GrayImage {
    let inv = sure_host::geometry::invert(h).unwrap();
    GrayImage::from_fn(w, hgt, |x, y| {
        let Some([sx, sy]) =
            sure_host::geometry::apply(&inv, [f64::from(x) + 0.5, f64::from(y) + 0.5])
        else {
            return Luma([0]);
        };
        let (fx, fy) = (sx - 0.5, sy - 0.5);
        let (x0, y0) = (fx.floor(), fy.floor());
        if x0 < 0.0
            || y0 < 0.0
            || x0 + 1.0 >= f64::from(src.width())
            || y0 + 1.0 >= f64::from(src.height())
        {
            return Luma([30]);
        }
        let (ax, ay) = (fx - x0, fy - y0);
        let p = |dx: u32, dy: u32| f64::from(src.get_pixel(x0 as u32 + dx, y0 as u32 + dy).0[0]);
        let v = p(0, 0) * (1.0 - ax) * (1.0 - ay)
            + p(1, 0) * ax * (1.0 - ay)
            + p(0, 1) * (1.0 - ax) * ay
            + p(1, 1) * ax * ay;
        Luma([v.round() as u8])
    })
}

fn write_seq(root: &Path, name: &str, hs: &[[[f64; 3]; 3]]) -> PathBuf {
    let src = image::open(demo("a.png")).unwrap().to_luma8();
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    src.save(d.join("1.png")).unwrap();
    for (i, h) in hs.iter().enumerate() {
        warp(&src, h, 320, 240)
            .save(d.join(format!("{}.png", i + 2)))
            .unwrap();
        let rows: Vec<String> = h
            .iter()
            .map(|r| format!("{:e} {:e} {:e}", r[0], r[1], r[2]))
            .collect();
        std::fs::write(d.join(format!("H_1_{}", i + 2)), rows.join("\n") + "\n").unwrap();
    }
    d
}

#[test]
fn eval_hpatches_on_a_generated_folder() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("hp");
    let shift = [[1.0, 0.0, 6.0], [0.0, 1.0, -4.0], [0.0, 0.0, 1.0]];
    let zoom = [[1.1, 0.02, -12.0], [-0.02, 1.1, -10.0], [1e-4, 0.0, 1.0]];
    write_seq(&root, "v_demo", &[shift, zoom]);
    write_seq(
        &root,
        "i_demo",
        &[[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]],
    );
    let (json, md, dump) = (
        dir.path().join("r.json"),
        dir.path().join("r.md"),
        dir.path().join("dump"),
    );
    let stdout = ok(&sure(&[
        "eval",
        "hpatches",
        root.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--markdown",
        md.to_str().unwrap(),
        "--dump-matches",
        dump.to_str().unwrap(),
    ]));
    assert!(stdout.contains("AUC@3px"), "{stdout}");
    let r = read_json(&json);
    // One dump per pair, with the kept matches RANSAC saw (for tools/crosscheck_geometry.py).
    let d = read_json(&dump.join("v_demo_1_3.json"));
    assert_eq!(d["threshold"], 1.5);
    assert_eq!(
        d["src"].as_array().unwrap().len(),
        r["pairs"][2]["n_matches"].as_u64().unwrap() as usize
    );
    assert_eq!(std::fs::read_dir(&dump).unwrap().count(), 3);
    assert_eq!(r["pairs"].as_array().unwrap().len(), 3);
    assert_eq!(r["summaries"][0]["n_pairs"], 3);
    assert_eq!(r["summaries"].as_array().unwrap().len(), 3, "all, i_, v_");
    assert_eq!(r["ransac_threshold_px"], 1.5);
    for p in r["pairs"].as_array().unwrap() {
        assert_eq!(p["input"], "320x240");
        assert!(p["n_matches"].as_u64().unwrap() <= 1000);
    }
    for a in r["summaries"][0]["auc"].as_array().unwrap() {
        assert!((0.0..=100.0).contains(&a.as_f64().unwrap()));
    }
    assert_eq!(std::fs::read_to_string(&md).unwrap().trim(), stdout.trim());
}

fn read_h(p: &str) -> [[f64; 3]; 3] {
    let v: Vec<f64> = std::fs::read_to_string(p)
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

/// Median ground-truth end-point error of a `sure match --json` output (original pixels).
fn median_epe(v: &serde_json::Value, h: &[[f64; 3]; 3]) -> f64 {
    let (k0, k1) = (
        v["keypoints0"].as_array().unwrap(),
        v["keypoints1"].as_array().unwrap(),
    );
    let mut e: Vec<f64> = k0
        .iter()
        .zip(k1)
        .map(|(a, b)| {
            let (x, y) = (a[0].as_f64().unwrap(), a[1].as_f64().unwrap());
            let w = h[2][0] * x + h[2][1] * y + h[2][2];
            let (u, t) = (
                (h[0][0] * x + h[0][1] * y + h[0][2]) / w,
                (h[1][0] * x + h[1][1] * y + h[1][2]) / w,
            );
            (u - b[0].as_f64().unwrap()).hypot(t - b[1].as_f64().unwrap())
        })
        .collect();
    e.sort_by(f64::total_cmp);
    e[e.len() / 2]
}

#[test]
fn refinement_moves_only_b_and_brings_it_closer_to_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (jr, jn) = (dir.path().join("r.json"), dir.path().join("n.json"));
    let (jt, jl) = (dir.path().join("t.json"), dir.path().join("l.json"));
    let run = |json: &Path, extra: &[&str]| {
        let mut args = vec![
            "match".to_string(),
            demo("a.png"),
            demo("b.png"),
            "--json".into(),
            json.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&sure(&refs))
    };
    // The filter in the network's order, so that every variant outputs the same matches.
    let out_r = run(&jr, &["--filter", "network"]);
    let out_n = run(&jn, &["--refine", "none", "--filter", "network"]);
    let out_t = run(&jt, &["--refine", "translation", "--filter", "network"]);
    // `lk` (the name before the affine model) is the default, affine.
    run(&jl, &["--refine", "lk", "--filter", "network"]);
    assert!(out_r.contains("refine:  LK affine 15x15:"), "{out_r}");
    assert!(out_t.contains("refine:  LK translation 15x15:"), "{out_t}");
    assert!(out_n.contains("refine:  none"), "{out_n}");
    let (r, n) = (read_json(&jr), read_json(&jn));
    let (t, l) = (read_json(&jt), read_json(&jl));
    assert_eq!(l["keypoints1"], r["keypoints1"]);
    assert!(
        r["refine"]
            .as_str()
            .unwrap()
            .starts_with("lk affine gain-bias 15x15"),
        "{}",
        r["refine"]
    );
    assert_eq!(r["keypoints0"], n["keypoints0"]);
    assert_eq!(r["confidence"], n["confidence"]);
    assert_eq!(n["refine"], "none");
    assert!(n["refine_stats"].is_null());
    let st = &r["refine_stats"];
    let total = r["keypoints0"].as_array().unwrap().len() as u64;
    let parts: u64 = ["refined", "flat", "outside", "diverged"]
        .iter()
        .map(|k| st[*k].as_u64().unwrap())
        .sum();
    assert_eq!(parts, total, "{st}");
    let moved = r["keypoints1"]
        .as_array()
        .unwrap()
        .iter()
        .zip(n["keypoints1"].as_array().unwrap())
        .filter(|(a, b)| a != b)
        .count() as u64;
    assert!(
        moved <= st["refined"].as_u64().unwrap() && moved > total / 4,
        "{moved} of {total}"
    );
    let h = read_h(&demo("H_a_b.txt"));
    let (er, et, en) = (median_epe(&r, &h), median_epe(&t, &h), median_epe(&n, &h));
    assert!(
        er < 0.5 * en && et < 0.8 * en,
        "median end-point error affine {er:.3} px, translation {et:.3} px, network {en:.3} px"
    );
}

#[test]
fn refine_radius_out_of_range_is_a_usage_error() {
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--refine-radius",
        "9",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--refine-radius"));
}

#[test]
fn affine_refinement_with_a_3x3_window_is_refused_before_matching() {
    let out = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--refine-radius",
        "1",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--refine translation"), "{err}");
    assert!(
        String::from_utf8_lossy(&out.stdout).is_empty(),
        "nothing ran"
    );
    let t = sure(&[
        "match",
        &demo("a.png"),
        &demo("b.png"),
        "--refine",
        "translation",
        "--refine-radius",
        "1",
    ]);
    assert_eq!(
        t.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&t.stderr)
    );
}

/// Every output match carries its refinement outcome, refined points their own (smaller)
/// uncertainty, and the default filter runs after the refinement on those uncertainties.
#[test]
fn output_matches_carry_their_outcome_and_the_final_filter_drops_the_doubtful() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let json = dir.path().join(name);
        let mut args = vec![
            "match".to_string(),
            demo("a.png"),
            demo("b.png"),
            "--json".into(),
            json.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        ok(&sure(&refs));
        read_json(&json)
    };
    let fin = run("final.json", &[]);
    let none = run("none.json", &["--filter", "none"]);
    let n_fin = fin["keypoints0"].as_array().unwrap().len();
    let n_none = none["keypoints0"].as_array().unwrap().len();
    // Two 0.95 quantiles drop between 5 and 10 % of the matches.
    assert!(
        n_fin < n_none && n_fin * 100 >= n_none * 88,
        "{n_fin} of {n_none}"
    );
    let outcomes = none["refine_outcome"].as_array().unwrap();
    let names = ["refined", "flat", "border", "diverged"];
    assert!(outcomes
        .iter()
        .all(|o| names.contains(&o.as_str().unwrap())));
    let sig = none["sigma_aleatoric_input_px"].as_array().unwrap();
    let net = none["network_sigma_aleatoric_px"].as_array().unwrap();
    let mut refined = 0;
    for ((o, s), n) in outcomes.iter().zip(sig).zip(net) {
        let (s, n) = (s.as_f64().unwrap(), n.as_f64().unwrap());
        if o == "refined" {
            refined += 1;
            assert!(s.is_finite() && s >= 0.0);
        } else {
            // Not refined: the network's own uncertainty is the output's.
            assert!((s - n).abs() <= 1e-6 * n.max(1.0), "{o}: {s} vs {n}");
        }
    }
    assert!(
        refined * 2 > outcomes.len(),
        "{refined} of {}",
        outcomes.len()
    );
    // The network-only run has no outcome but "none".
    let raw = run("raw.json", &["--refine", "none"]);
    assert!(raw["refine_outcome"]
        .as_array()
        .unwrap()
        .iter()
        .all(|o| o == "none"));
    // Its output uncertainty is the network's u_a, and its u_e over the coarse confidence P
    // (the uncertainty of a point the refinement leaves) plus the motion-consistency variance
    // (`sure_core::pipeline::consistency`, 0 to 9 cells² per match), the network's own kept
    // beside it. The demo runs at its own 320x240, so original pixels are input pixels.
    let col = |k: &str| -> Vec<f64> {
        raw[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (conf, sa, se) = (
        col("confidence"),
        col("sigma_aleatoric_px"),
        col("sigma_epistemic_px"),
    );
    let (na, ne) = (
        col("network_sigma_aleatoric_px"),
        col("network_sigma_epistemic_px"),
    );
    assert!(!conf.is_empty());
    let cell2 = f64::from(sure_core::pipeline::CELL_PX).powi(2);
    let max_motion = f64::from(sure_core::pipeline::consistency::ISOLATED_VARIANCE);
    let mut motion = Vec::with_capacity(conf.len());
    for k in 0..conf.len() {
        assert_eq!(sa[k], na[k], "match {k}");
        // Cells²: the output u_e minus the network's over P.
        let m = (se[k] * se[k] - ne[k] * ne[k] / conf[k]) / cell2;
        assert!(
            (-1e-4..=max_motion + 1e-3).contains(&m),
            "match {k}: sigma_e {} px, network {} px, P {}: motion term {m} cells²",
            se[k],
            ne[k],
            conf[k]
        );
        motion.push(m);
    }
    // The term is there: the demo's matches mostly agree with their neighbours (a small
    // median) and some do not.
    motion.sort_by(f64::total_cmp);
    let median = motion[motion.len() / 2];
    let top = motion[motion.len() - 1];
    assert!(
        median < 0.05 && top > 0.05,
        "motion terms: median {median}, max {top} cells²"
    );
}

/// `sure bench` on the shipped int8 model reports a time for every stage of the int8 path
/// (backbone to filter, and the refinement), not only the whole pair.
#[test]
fn bench_reports_the_int8_stages() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/sure-tiny-int8.sure");
    let out = sure(&[
        "bench",
        "--model",
        model.to_str().unwrap(),
        "--reps",
        "1",
        "--json",
        json.to_str().unwrap(),
    ]);
    let text = ok(&out);
    let v = read_json(&json);
    let stages = v["timing"]["stage_median_ms"]
        .as_array()
        .expect("stage times");
    let names: Vec<&str> = stages.iter().map(|s| s[0].as_str().unwrap()).collect();
    for want in [
        "backbone",
        "fusion",
        "coarse_attention",
        "coarse_matching",
        "evidential_head",
        "filter",
        "refine",
    ] {
        assert!(names.contains(&want), "no {want} in {names:?}\n{text}");
    }
    let sum: f64 = stages.iter().map(|s| s[1].as_f64().unwrap()).sum();
    let whole = v["timing"]["median_ms"].as_f64().unwrap();
    assert!(
        stages.iter().all(|s| s[1].as_f64().unwrap() >= 0.0) && sum > 0.0 && sum <= whole * 1.01,
        "stage times {stages:?} against the pair's {whole} ms"
    );
}

/// With the camera, `sure match` reports the relative pose of a rendered pair
/// (`tests/data/pose-mini`, exact ground truth) close to the truth, and the homography always.
#[test]
fn match_with_intrinsics_reports_the_pose() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .join("tests/data/pose-mini");
    let line = std::fs::read_to_string(root.join("pairs_calibrated.txt")).unwrap();
    let v: Vec<f64> = line
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .skip(2)
        .map(|x| x.parse().unwrap())
        .collect();
    let (r_gt, t_gt) = (
        [
            [v[18], v[19], v[20]],
            [v[21], v[22], v[23]],
            [v[24], v[25], v[26]],
        ],
        [v[27], v[28], v[29]],
    );
    let k = format!("{},{},{},{}", v[0], v[4], v[2], v[5]);
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("m.json");
    let (a, b) = (root.join("images/000_0.png"), root.join("images/000_1.png"));
    let out = sure(&[
        "match",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--intrinsics",
        &k,
        "--json",
        json.to_str().unwrap(),
    ]);
    let text = ok(&out);
    assert!(text.contains("motion:  homography A -> B"), "{text}");
    assert!(text.contains("pose A -> B"), "{text}");
    let g = &read_json(&json)["geometry"];
    let r: Vec<Vec<f64>> = serde_json::from_value(g["rotation"].clone()).unwrap();
    let t: Vec<f64> = serde_json::from_value(g["translation"].clone()).unwrap();
    let r = [
        [r[0][0], r[0][1], r[0][2]],
        [r[1][0], r[1][1], r[1][2]],
        [r[2][0], r[2][1], r[2][2]],
    ];
    let er = sure_geometry::pose::rotation_error_deg(&r, &r_gt);
    let et = sure_geometry::pose::translation_error_deg(&[t[0], t[1], t[2]], &t_gt);
    assert!(er < 0.5 && et < 1.0, "R {er} deg, t {et} deg");
    assert!(g["homography"].is_array() && g["homography_inliers"].as_u64().unwrap() > 100);
    assert!(g["rotation_sigma_deg"].as_f64().unwrap() > 0.0);
    // Without the camera: the homography only.
    let out = sure(&[
        "match",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(!ok(&out).contains("pose A -> B"));
    assert!(read_json(&json)["geometry"]["rotation"].is_null());
    // A bad camera is refused before matching.
    let out = sure(&[
        "match",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--intrinsics",
        "256,256,1",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("FX,FY,CX,CY"));
}
