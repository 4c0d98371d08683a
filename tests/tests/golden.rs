//! The f32 reference path of `sure-core` against the PyTorch goldens of `tests/golden/`
//! (see its README): every traced stage within `REL_TOL` (max |a - b| <= 1e-4 max(1, max |b|)),
//! coarse and final match sets identical, at 160x120 (every stage) and 320x240.

use sure_core::{arena_bytes, Error, Frame, Match, Matcher, Model};
use sure_host::engine::AlignedBytes;
use sure_tests::{compare, Golden, Recorder};

fn weights_blob() -> AlignedBytes {
    weights_blob_of("tiny_random")
}

fn weights_blob_of(name: &str) -> AlignedBytes {
    let st = std::fs::read(
        sure_tests::root()
            .join("tests/golden")
            .join(format!("{name}.safetensors")),
    )
    .expect("golden weights");
    let blob = sure_host::import::import_safetensors(&st).expect("import");
    AlignedBytes::copy_from(&blob)
}

/// Tensors compared exactly (indices, decisions).
const EXACT: &[&str] = &[
    "match_i",
    "match_j",
    "keep",
    "conf_row_argmax",
    "conf_col_argmax",
];

struct Run {
    rec: Recorder,
    matches: Vec<Match>,
}

fn run_golden(golden: &Golden) -> Run {
    run_golden_with(golden, &weights_blob())
}

fn run_golden_with(golden: &Golden, blob: &AlignedBytes) -> Run {
    let model = Model::from_bytes(blob.as_slice()).expect("blob parses");
    let (fa, w, h) = golden.frame("frame_a").unwrap();
    let (fb, _, _) = golden.frame("frame_b").unwrap();
    let mut arena = AlignedBytes::zeroed(arena_bytes(model.config(), w, h));
    let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).expect("matcher");
    let mut out = vec![Match::default(); m.max_matches()];
    let mut rec = Recorder::default();
    let n = m
        .match_pair_traced(
            &Frame::new(&fa, w, h),
            &Frame::new(&fb, w, h),
            &mut out,
            &mut rec,
        )
        .expect("match_pair");
    out.truncate(n);
    // The untraced path (log-domain matching pass, no per-stage tensors) gives the same matches.
    let mut plain = vec![Match::default(); m.max_matches()];
    let n_plain = m
        .match_pair(&Frame::new(&fa, w, h), &Frame::new(&fb, w, h), &mut plain)
        .expect("match_pair");
    assert_eq!(
        plain[..n_plain],
        out[..],
        "untraced matches differ from traced ones"
    );
    Run { rec, matches: out }
}

/// Compares every golden tensor that the matcher traces; returns the report lines.
fn check_stages(golden: &Golden, run: &Run) -> Vec<String> {
    let mut names: Vec<&String> = golden.tensors.keys().collect();
    names.sort();
    let mut report = Vec::new();
    let mut failures = Vec::new();
    for name in names {
        if name.starts_with("frame_") || name.starts_with("final_") {
            continue;
        }
        let want = &golden.tensors[name];
        let Some(got) = run.rec.tensors.get(name.as_str()) else {
            failures.push(format!("{name}: not traced"));
            continue;
        };
        match compare(got, want) {
            Ok(d) => {
                let exact = EXACT.contains(&name.as_str());
                let ok = if exact { d.max_abs == 0.0 } else { d.ok() };
                report.push(format!(
                    "{name:16} {:?} max|a-b| {:.3e}  rel {:.3e}{}",
                    want.shape,
                    d.max_abs,
                    d.rel(),
                    if exact { " (exact)" } else { "" }
                ));
                if !ok {
                    failures.push(format!(
                        "{name}: max|a-b| {:.3e}, rel {:.3e}",
                        d.max_abs,
                        d.rel()
                    ));
                }
            }
            Err(e) => failures.push(format!("{name}: {e}")),
        }
    }
    for line in &report {
        println!("{line}");
    }
    let expected = golden
        .tensors
        .keys()
        .filter(|n| !n.starts_with("frame_") && !n.starts_with("final_"))
        .count();
    assert_eq!(
        report.len(),
        expected,
        "every golden stage tensor is compared"
    );
    assert!(
        failures.is_empty(),
        "stages differ from PyTorch:\n{}",
        failures.join("\n")
    );
    report
}

/// The filtered matches equal `final_*`: the same cells in the same order, values in tolerance.
fn check_final(golden: &Golden, matches: &[Match], w8: usize) {
    let fi = &golden.get("final_i").unwrap().values;
    let fj = &golden.get("final_j").unwrap().values;
    assert_eq!(matches.len(), fi.len(), "number of final matches");
    assert_eq!(fj.len(), fi.len());
    let cell = |p: [f32; 2]| {
        ((p[1] / 8.0 - 0.5).round() as usize) * w8 + (p[0] / 8.0 - 0.5).round() as usize
    };
    for (k, m) in matches.iter().enumerate() {
        assert_eq!(cell(m.a), fi[k] as usize, "final match {k}: cell in A");
    }
    let pa = &golden.get("final_pts_a").unwrap().values;
    let pb = &golden.get("final_pts_b").unwrap().values;
    let pc = &golden.get("final_pts_conf").unwrap().values;
    let ua = &golden.get("final_u_a").unwrap().values;
    let ue = &golden.get("final_u_e").unwrap().values;
    let tol = |got: f32, want: f64, scale: f64| {
        (got as f64 - want).abs() <= sure_tests::REL_TOL * scale.max(1.0)
    };
    let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    let (sb, sua, sue) = (max_abs(pb), max_abs(ua), max_abs(ue));
    for (k, m) in matches.iter().enumerate() {
        assert_eq!(
            m.a,
            [pa[2 * k] as f32, pa[2 * k + 1] as f32],
            "final match {k}: a"
        );
        assert!(
            tol(m.b[0], pb[2 * k], sb) && tol(m.b[1], pb[2 * k + 1], sb),
            "final match {k}: b {:?}",
            m.b
        );
        assert!(tol(m.confidence, pc[k], 1.0), "final match {k}: confidence");
        assert!(tol(m.aleatoric, ua[k], sua), "final match {k}: u_a");
        assert!(tol(m.epistemic, ue[k], sue), "final match {k}: u_e");
    }
}

#[test]
fn golden_160x120_every_stage() {
    let golden = Golden::load("tiny_random_golden_160x120.safetensors").unwrap();
    let run = run_golden(&golden);
    let report = check_stages(&golden, &run);
    assert!(report.len() >= 38, "only {} stages compared", report.len());
    check_final(&golden, &run.matches, 20);
}

/// The trained model (`runs/tiny-v2-z001/best.pt`, exported by `tools/export.py golden
/// --checkpoint`): the regime the random weights never reach (evidence eta around 1e-3, u_a
/// around 1e-4 cells², a real spread of uncertainties for the quantile filter). Besides the
/// stage tolerances, each final match's u_a and u_e agree with PyTorch *relatively*: the
/// absolute tolerance of `check_final` is larger than such small values.
#[test]
fn golden_trained_160x120_every_stage() {
    let golden = Golden::load("tiny_trained_golden_160x120.safetensors").unwrap();
    let run = run_golden_with(&golden, &weights_blob_of("tiny_trained"));
    let report = check_stages(&golden, &run);
    assert!(report.len() >= 38, "only {} stages compared", report.len());
    check_final(&golden, &run.matches, 20);
    let ua = &golden.get("final_u_a").unwrap().values;
    let ue = &golden.get("final_u_e").unwrap().values;
    assert!(ua.iter().all(|&v| v > 0.0 && v < 0.01), "trained regime");
    let mut worst = 0.0f64;
    for (k, m) in run.matches.iter().enumerate() {
        for (got, want) in [(m.aleatoric, ua[k]), (m.epistemic, ue[k])] {
            let rel = (f64::from(got) - want).abs() / want.abs();
            worst = worst.max(rel);
        }
    }
    println!("trained golden: worst relative u difference {worst:.3e}");
    assert!(
        worst <= 1e-3,
        "u differs from PyTorch by {worst:.3e} (relative)"
    );
}

#[test]
fn golden_320x240() {
    let golden = Golden::load("tiny_random_golden_320x240.safetensors").unwrap();
    let run = run_golden(&golden);
    let report = check_stages(&golden, &run);
    assert!(report.len() >= 22, "only {} stages compared", report.len());
    check_final(&golden, &run.matches, 40);
}

#[test]
fn keyframe_mode_equals_pair_mode() {
    let golden = Golden::load("tiny_random_golden_160x120.safetensors").unwrap();
    let blob = weights_blob();
    let model = Model::from_bytes(blob.as_slice()).unwrap();
    let (fa, w, h) = golden.frame("frame_a").unwrap();
    let (fb, _, _) = golden.frame("frame_b").unwrap();
    let (a, b) = (Frame::new(&fa, w, h), Frame::new(&fb, w, h));
    let mut arena = AlignedBytes::zeroed(arena_bytes(model.config(), w, h));
    let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).unwrap();
    let mut pair = vec![Match::default(); m.max_matches()];
    let n_pair = m.match_pair(&a, &b, &mut pair).unwrap();
    assert_eq!(
        m.match_to_keyframe(&b, &mut pair.clone()),
        Err(Error::NoKeyframe)
    );
    m.set_keyframe(&a).unwrap();
    for _ in 0..2 {
        // Twice: the keyframe's features must survive a match.
        let mut kf = vec![Match::default(); m.max_matches()];
        let n_kf = m.match_to_keyframe(&b, &mut kf).unwrap();
        assert_eq!(n_kf, n_pair);
        assert_eq!(kf[..n_kf], pair[..n_pair]);
    }
    m.set_keyframe(&a).unwrap();
    // Too small an output is an error that says how much is needed.
    let mut small = vec![Match::default(); 3];
    assert_eq!(
        m.match_to_keyframe(&b, &mut small),
        Err(Error::OutputTooSmall {
            needed: n_pair,
            got: 3
        })
    );
}

#[test]
fn arena_and_frame_errors() {
    let blob = weights_blob();
    let model = Model::from_bytes(blob.as_slice()).unwrap();
    let need = arena_bytes(model.config(), 160, 120);
    let mut arena = AlignedBytes::zeroed(need);
    let short = &mut arena.as_mut_slice()[..need - 1];
    assert_eq!(
        Matcher::new(&model, short, 160, 120).err(),
        Some(Error::ArenaTooSmall {
            needed: need,
            got: need - 1
        })
    );
    let mut big = AlignedBytes::zeroed(need + 4);
    assert_eq!(
        Matcher::new(&model, &mut big.as_mut_slice()[1..], 160, 120).err(),
        Some(Error::ArenaMisaligned { address_mod_4: 1 })
    );
    assert_eq!(
        Matcher::new(&model, arena.as_mut_slice(), 161, 120).err(),
        Some(Error::BadDimensions {
            width: 161,
            height: 120
        })
    );
    let mut m = Matcher::new(&model, arena.as_mut_slice(), 160, 120).unwrap();
    let px = vec![0u8; 160 * 120];
    let mut out = vec![Match::default(); 300];
    let ok = Frame::new(&px, 160, 120);
    let short = Frame {
        data: &px[..160 * 120 - 1],
        ..ok
    };
    assert_eq!(
        m.match_pair(&ok, &short, &mut out),
        Err(Error::FrameData {
            needed: 19_200,
            got: 19_199
        })
    );
    let wrong = Frame::new(&px[..80 * 60], 80, 60);
    assert!(matches!(
        m.match_pair(&wrong, &ok, &mut out),
        Err(Error::FrameSize { .. })
    ));
    let stride = Frame { stride: 100, ..ok };
    assert_eq!(
        m.match_pair(&ok, &stride, &mut out),
        Err(Error::FrameStride {
            width: 160,
            stride: 100
        })
    );
    // A frame inside a wider buffer (stride > width) gives the same matches as a packed copy.
    let (mut wide, mut packed) = (vec![0u8; 200 * 120], vec![0u8; 160 * 120]);
    for y in 0..120 {
        for x in 0..160 {
            let v = ((x * 7 + y * 13) ^ (x * y)) as u8;
            wide[y * 200 + x] = v;
            packed[y * 160 + x] = v;
        }
    }
    let mut o1 = vec![Match::default(); 300];
    let mut o2 = vec![Match::default(); 300];
    let n1 = m
        .match_pair(
            &Frame {
                data: &wide,
                width: 160,
                height: 120,
                stride: 200,
            },
            &ok,
            &mut o1,
        )
        .unwrap();
    let n2 = m
        .match_pair(&Frame::new(&packed, 160, 120), &ok, &mut o2)
        .unwrap();
    assert_eq!(o1[..n1], o2[..n2]);
}

/// Host time per pair (run with `cargo test --release -p sure-tests --test golden -- --ignored
/// --nocapture`): median of 11 `match_pair` calls on the golden frames, per stage as traced.
#[test]
#[ignore]
fn time_per_pair() {
    use std::time::Instant;
    struct Timer {
        last: Option<(sure_core::Stage, Instant)>,
        spent: Vec<(sure_core::Stage, f64)>,
    }
    impl sure_core::Trace for Timer {
        fn stage(&mut self, s: sure_core::Stage) {
            let now = Instant::now();
            if let Some((prev, t)) = self.last.take() {
                self.spent.push((prev, (now - t).as_secs_f64()));
            }
            self.last = Some((s, now));
        }
    }
    for file in [
        "tiny_random_golden_160x120.safetensors",
        "tiny_random_golden_320x240.safetensors",
    ] {
        let golden = Golden::load(file).unwrap();
        let blob = weights_blob();
        let model = Model::from_bytes(blob.as_slice()).unwrap();
        let (fa, w, h) = golden.frame("frame_a").unwrap();
        let (fb, _, _) = golden.frame("frame_b").unwrap();
        let mut arena = AlignedBytes::zeroed(arena_bytes(model.config(), w, h));
        let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).unwrap();
        let mut out = vec![Match::default(); m.max_matches()];
        let (a, b) = (Frame::new(&fa, w, h), Frame::new(&fb, w, h));
        let mut times = Vec::new();
        let mut stages: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
        for _ in 0..11 {
            let mut t = Timer {
                last: None,
                spent: Vec::new(),
            };
            let t0 = Instant::now();
            m.match_pair_traced(&a, &b, &mut out, &mut t).unwrap();
            times.push(t0.elapsed().as_secs_f64());
            for (s, dt) in t.spent {
                stages.entry(format!("{s:?}")).or_default().push(dt);
            }
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{w}x{h}: median {:.2} ms per pair (min {:.2} ms)",
            times[5] * 1e3,
            times[0] * 1e3
        );
        for (s, v) in stages {
            // Backbone and Fusion run twice per pair (A, B): report the per-pair sum.
            let per_pair = v.iter().sum::<f64>() / 11.0;
            println!("  {s:16} {:.2} ms per pair", per_pair * 1e3);
        }
    }
}

/// Strides whose products overflow, and empty frames, are errors on every matcher and on the
/// refinement (they panicked before: "attempt to multiply with overflow" with overflow checks,
/// a slice index past the data without).
#[test]
fn overflowing_strides_and_empty_frames_are_errors() {
    use sure_core::quantized::{quant_arena_bytes, QuantMatcher};
    use sure_core::refine::{refine_matches, RefineParams};
    let blob = weights_blob();
    let model = Model::from_bytes(blob.as_slice()).unwrap();
    let (w, h) = (64, 48);
    let px = vec![0u8; w * h];
    let ok = Frame::new(&px, w, h);
    let mut out = vec![Match::default(); 64];
    let mut arena = AlignedBytes::zeroed(arena_bytes(model.config(), w, h));
    let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).unwrap();
    let mut qarena = AlignedBytes::zeroed(quant_arena_bytes(model.config(), w, h, false));
    let mut q = QuantMatcher::new(&model, qarena.as_mut_slice(), w, h).unwrap();
    for stride in [usize::MAX, 1 << 60, usize::MAX / 47 + 1] {
        let bad = Frame { stride, ..ok };
        let want = Err(Error::FrameData {
            needed: usize::MAX,
            got: w * h,
        });
        assert_eq!(m.match_pair(&ok, &bad, &mut out), want, "stride {stride}");
        assert_eq!(q.match_pair(&bad, &ok, &mut out), want, "stride {stride}");
        assert_eq!(
            refine_matches(&ok, &bad, &mut out, &RefineParams::default()).err(),
            want.err(),
            "stride {stride}"
        );
    }
    for (fw, fh) in [(64, 0), (0, 48), (0, 0)] {
        let empty = Frame::new(&[], fw, fh);
        let want = Error::FrameEmpty {
            width: fw,
            height: fh,
        };
        assert_eq!(m.match_pair(&ok, &empty, &mut out), Err(want));
        assert_eq!(q.match_pair(&empty, &ok, &mut out), Err(want));
        assert_eq!(
            refine_matches(&empty, &empty, &mut out, &RefineParams::default()).err(),
            Some(want)
        );
    }
}
