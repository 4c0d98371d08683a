//! Quantized models against float: the quantized matcher's f32 path equals the reference
//! matcher; f16 and int8 stay within stated tolerances of float; the int8 path is
//! deterministic; and `sure compare` with tolerances passes on the committed regression set
//! (`tests/data/regression`, see its README) and fails when a tolerance cannot hold.

use std::path::PathBuf;
use std::process::Command;

use sure_core::quantized::{quant_arena_bytes, Precision, QuantMatcher};
use sure_core::{CoarseThreshold, Frame, Match, Matcher, Model};
use sure_host::compare::shared_matches;
use sure_host::engine::AlignedBytes;
use sure_tests::{root, Golden};

fn float_blob() -> AlignedBytes {
    let st =
        std::fs::read(root().join("tests/golden/tiny_random.safetensors")).expect("golden weights");
    AlignedBytes::copy_from(&sure_host::import::import_safetensors(&st).expect("import"))
}

fn regression(name: &str) -> AlignedBytes {
    let p = root().join("tests/data/regression").join(name);
    AlignedBytes::copy_from(&std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
}

/// The golden 320x240 pair.
fn golden_frames() -> (Vec<u8>, Vec<u8>, usize, usize) {
    let g = Golden::load("tiny_random_golden_320x240.safetensors").expect("golden");
    let (a, w, h) = g.frame("frame_a").expect("frame_a");
    let (b, _, _) = g.frame("frame_b").expect("frame_b");
    (a, b, w, h)
}

fn run_reference(blob: &[u8], a: &[u8], b: &[u8], w: usize, h: usize) -> Vec<Match> {
    let model = Model::from_bytes(blob).expect("parse");
    let mut arena = AlignedBytes::zeroed(sure_core::arena_bytes(model.config(), w, h));
    let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).expect("matcher");
    let mut out = vec![Match::default(); m.max_matches()];
    let n = m
        .match_pair(&Frame::new(a, w, h), &Frame::new(b, w, h), &mut out)
        .expect("match");
    out.truncate(n);
    out
}

fn run_quant(blob: &[u8], a: &[u8], b: &[u8], w: usize, h: usize) -> (Precision, Vec<Match>) {
    let model = Model::from_bytes(blob).expect("parse");
    let p = Precision::of(&model).expect("precision");
    let mut arena =
        AlignedBytes::zeroed(quant_arena_bytes(model.config(), w, h, p == Precision::I8));
    let mut m = QuantMatcher::new(&model, arena.as_mut_slice(), w, h).expect("quant matcher");
    let mut out = vec![Match::default(); m.max_matches()];
    let n = m
        .match_pair(&Frame::new(a, w, h), &Frame::new(b, w, h), &mut out)
        .expect("match");
    out.truncate(n);
    (p, out)
}

/// `(Jaccard, median |b_f - b_q| px)` of two match sets at a 320x240 grid.
fn agreement(f: &[Match], q: &[Match], w: usize, h: usize) -> (f64, f64) {
    let (union, shared) = shared_matches(f, q, w / 8, h / 8);
    let mut d: Vec<f64> = shared
        .iter()
        .map(|&(i, j)| f64::from(f[i].b[0] - q[j].b[0]).hypot(f64::from(f[i].b[1] - q[j].b[1])))
        .collect();
    d.sort_by(f64::total_cmp);
    let med = if d.is_empty() {
        f64::INFINITY
    } else {
        d[d.len() / 2]
    };
    (shared.len() as f64 / union.max(1) as f64, med)
}

#[test]
fn quantized_matcher_f32_path_equals_the_reference_matcher() {
    let blob = float_blob();
    let (a, b, w, h) = golden_frames();
    let want = run_reference(blob.as_slice(), &a, &b, w, h);
    let (p, got) = run_quant(blob.as_slice(), &a, &b, w, h);
    assert_eq!(p, Precision::F32);
    assert!(
        want.len() > 100,
        "golden pair should match well, got {}",
        want.len()
    );
    assert_eq!(got.len(), want.len());
    for (g, e) in got.iter().zip(&want) {
        // F32_PATHS_SAME_KERNELS: the same reference kernels in the same order.
        assert_eq!(g.a, e.a);
        for k in 0..2 {
            assert!((g.b[k] - e.b[k]).abs() <= 1e-4, "{g:?} vs {e:?}");
        }
        assert!((g.aleatoric - e.aleatoric).abs() <= 1e-4 * e.aleatoric.abs().max(1.0));
    }
}

#[test]
fn f16_keyframe_mode_equals_pair_mode() {
    // Keyframe mode serves every precision (the firmware runs it on int8 blobs): the f16
    // network on the keyframe's kept features gives match_pair's bits.
    let blob = float_blob();
    let model = Model::from_bytes(blob.as_slice()).unwrap();
    let f16 = AlignedBytes::copy_from(&sure_host::quantize::f16_blob(&model).expect("f16 blob"));
    let model = Model::from_bytes(f16.as_slice()).unwrap();
    let (a, b, w, h) = golden_frames();
    let mut arena = AlignedBytes::zeroed(quant_arena_bytes(model.config(), w, h, false));
    let mut m = QuantMatcher::new(&model, arena.as_mut_slice(), w, h).expect("f16 matcher");
    let (fa, fb) = (Frame::new(&a, w, h), Frame::new(&b, w, h));
    let mut pair = vec![Match::default(); m.max_matches()];
    let n = m.match_pair(&fa, &fb, &mut pair).unwrap();
    assert!(n > 100, "{n}");
    m.set_keyframe(&fa).unwrap();
    for _ in 0..2 {
        let mut kf = vec![Match::default(); m.max_matches()];
        let n_kf = m.match_to_keyframe(&fb, &mut kf).unwrap();
        assert_eq!(kf[..n_kf], pair[..n]);
    }
}

#[test]
fn f16_model_is_within_tolerance_of_float() {
    let blob = float_blob();
    let model = Model::from_bytes(blob.as_slice()).unwrap();
    let f16 = AlignedBytes::copy_from(&sure_host::quantize::f16_blob(&model).expect("f16 blob"));
    let (a, b, w, h) = golden_frames();
    let float = run_reference(blob.as_slice(), &a, &b, w, h);
    let (p, q) = run_quant(f16.as_slice(), &a, &b, w, h);
    assert_eq!(p, Precision::F16);
    let (jac, med) = agreement(&float, &q, w, h);
    eprintln!("f16 on the golden 320x240 pair: Jaccard {jac:.4}, median {med:.4} px");
    // F16_VS_F32 (measured: see docs/QUANTIZATION.md).
    assert!(
        jac >= 0.98 && med <= 0.02,
        "f16: Jaccard {jac}, median {med} px"
    );
    assert!(
        f16.as_slice().len() * 100 < blob.as_slice().len() * 55,
        "f16 blob about half of f32"
    );
}

#[test]
fn int8_model_is_deterministic_and_within_tolerance_of_float() {
    let blob = float_blob();
    let int8 = regression("tiny_random_int8.sure");
    let (a, b, w, h) = golden_frames();
    let float = run_reference(blob.as_slice(), &a, &b, w, h);
    let (p, q1) = run_quant(int8.as_slice(), &a, &b, w, h);
    let (_, q2) = run_quant(int8.as_slice(), &a, &b, w, h);
    assert_eq!(p, Precision::I8);
    // Integer-deterministic: a second run (fresh arena) gives the same bits.
    let bits = |m: &[Match]| {
        m.iter()
            .flat_map(|m| {
                [
                    m.a[0],
                    m.a[1],
                    m.b[0],
                    m.b[1],
                    m.confidence,
                    m.aleatoric,
                    m.epistemic,
                ]
                .map(f32::to_bits)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&q1), bits(&q2));
    let (jac, med) = agreement(&float, &q1, w, h);
    eprintln!("int8 on the golden 320x240 pair: Jaccard {jac:.4}, median {med:.4} px");
    // INT8_VS_F32_GOLDEN (measured: see docs/QUANTIZATION.md).
    assert!(
        jac >= 0.80 && med <= 0.25,
        "int8: Jaccard {jac}, median {med} px"
    );
    let ratio = int8.as_slice().len() as f64 / blob.as_slice().len() as f64;
    assert!(ratio < 0.40, "int8 blob is {ratio:.3} of f32");
}

#[test]
fn new_in_builds_the_int8_matcher_in_place_and_clears_the_slot_on_error() {
    let int8 = regression("tiny_random_int8.sure");
    let model = Model::from_bytes(int8.as_slice()).expect("parse");
    // The golden pair at half size (every other pixel): cheap in a debug build.
    let (a, b, w2, h2) = golden_frames();
    let half = |f: &[u8]| -> Vec<u8> {
        (0..h2 / 2)
            .flat_map(|y| (0..w2 / 2).map(move |x| (y, x)))
            .map(|(y, x)| f[2 * y * w2 + 2 * x])
            .collect()
    };
    let (a, b, w, h) = (half(&a), half(&b), w2 / 2, h2 / 2);
    let (_, by_value) = run_quant(int8.as_slice(), &a, &b, w, h);
    assert!(!by_value.is_empty());

    let need = quant_arena_bytes(model.config(), w, h, true);
    let mut arena = AlignedBytes::zeroed(need);
    let mut small = AlignedBytes::zeroed(need - 4);
    let mut slot = None;
    let m = QuantMatcher::new_in(&mut slot, &model, arena.as_mut_slice(), w, h).expect("new_in");
    assert_eq!(m.precision(), Precision::I8);
    let mut out = vec![Match::default(); m.max_matches()];
    let n = m
        .match_pair(&Frame::new(&a, w, h), &Frame::new(&b, w, h), &mut out)
        .expect("match");
    // Built in place or by value: the same matcher, the same bits.
    let bits = |m: &[Match]| -> Vec<[u32; 7]> {
        m.iter()
            .map(|m| {
                [
                    m.a[0],
                    m.a[1],
                    m.b[0],
                    m.b[1],
                    m.confidence,
                    m.aleatoric,
                    m.epistemic,
                ]
                .map(f32::to_bits)
            })
            .collect()
    };
    assert_eq!(bits(&out[..n]), bits(&by_value));
    assert!(slot.is_some());
    // A failed construction leaves no half-built matcher behind.
    let err = QuantMatcher::new_in(&mut slot, &model, small.as_mut_slice(), w, h)
        .err()
        .expect("a too small arena is refused");
    assert_eq!(
        err,
        sure_core::Error::ArenaTooSmall {
            needed: need,
            got: need - 4
        }
    );
    assert!(slot.is_none());
}

#[test]
fn int8_blob_is_reproduced_from_its_scales() {
    // Re-quantizing the float weights with the committed blob's activation scales gives the
    // committed blob byte for byte (weights, biases, multipliers are a function of the scales).
    let blob = float_blob();
    let model = Model::from_bytes(blob.as_slice()).unwrap();
    let int8 = regression("tiny_random_int8.sure");
    let q = Model::from_bytes(int8.as_slice()).unwrap();
    let scales = q
        .tensor(sure_core::quantized::sites::ACT_SCALE)
        .and_then(|t| t.as_f32())
        .expect("scales");
    let again = sure_host::quantize::int8_blob(&model, scales).expect("int8 blob");
    assert!(
        again == int8.as_slice(),
        "re-quantized blob differs from the committed one"
    );
}

/// The `sure` binary of this workspace (built on demand, in this test's profile).
fn sure_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("test exe");
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>")
        .to_path_buf();
    let release = profile_dir.file_name().is_some_and(|n| n == "release");
    let mut cmd = Command::new(env!("CARGO"));
    cmd.current_dir(root())
        .args(["build", "-q", "-p", "sure-host", "--bin", "sure"]);
    if release {
        cmd.arg("--release");
    }
    let st = cmd.status().expect("cargo build");
    assert!(st.success(), "building sure failed");
    profile_dir.join("sure")
}

fn compare_cmd(quant: &str, extra: &[&str]) -> std::process::Output {
    let r = root();
    Command::new(sure_bin())
        .current_dir(&r)
        .args(["compare", "tests/golden/tiny_random.safetensors"])
        .arg(format!("tests/data/regression/{quant}"))
        .arg("tests/data/regression")
        .args(extra)
        .output()
        .expect("run sure compare")
}

#[test]
fn sure_compare_regression_set_holds_its_tolerances() {
    let dir = std::env::temp_dir().join(format!("sure-compare-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("int8.json");
    // REGRESSION_TOLERANCES (README of tests/data/regression: measured values and margins; the
    // AUC of four pairs is too noisy for a tight int8 bound, so only f16 gets one).
    let int8 = compare_cmd(
        "tiny_random_int8.sure",
        &[
            "--max-median-px",
            "0.25",
            "--max-p95-px",
            "1.0",
            "--min-jaccard",
            "0.72",
            "--min-spearman-ua",
            "0.99",
            "--min-spearman-ue",
            "0.97",
            "--json",
            json.to_str().unwrap(),
        ],
    );
    assert!(
        int8.status.success(),
        "int8 compare failed:\n{}\n{}",
        String::from_utf8_lossy(&int8.stdout),
        String::from_utf8_lossy(&int8.stderr)
    );
    let report = std::fs::read_to_string(&json).unwrap();
    let v: serde_json::Value = serde_json::from_str(&report).unwrap();
    assert!(v["jaccard"].is_number(), "{report}");
    // The mean drop over the seeds lies within one seed's range.
    assert_eq!(v["auc_seeds"], 5, "{report}");
    let drop = v["auc_float"][1].as_f64().unwrap() - v["auc_quant"][1].as_f64().unwrap();
    let (lo, hi) = (
        v["auc5_drop_range"][0].as_f64().unwrap(),
        v["auc5_drop_range"][1].as_f64().unwrap(),
    );
    assert!(lo <= drop + 1e-9 && drop <= hi + 1e-9, "{lo} {drop} {hi}");
    let f16 = compare_cmd(
        "tiny_random_f16.sure",
        &[
            "--max-median-px",
            "0.02",
            "--min-jaccard",
            "0.98",
            "--max-auc5-drop",
            "5.0",
        ],
    );
    assert!(
        f16.status.success(),
        "f16 compare failed:\n{}\n{}",
        String::from_utf8_lossy(&f16.stdout),
        String::from_utf8_lossy(&f16.stderr)
    );
    // A tolerance that cannot hold makes it fail, naming it.
    let bad = compare_cmd("tiny_random_int8.sure", &["--min-jaccard", "1.01"]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("coarse Jaccard") && err.contains("below the limit 1.01"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Which activations cost the int8 model its coarse agreement: the f32 model with one group
/// of sites fake-quantized at the committed blob's scales, on the regression set. Slow in
/// debug; run `cargo test --release -p sure-tests --test quantized -- --ignored --nocapture`.
#[test]
#[ignore]
fn int8_sensitivity_by_site_group() {
    let blob = float_blob();
    let int8 = regression("tiny_random_int8.sure");
    let q = Model::from_bytes(int8.as_slice()).unwrap();
    let scales = q
        .tensor(sure_core::quantized::sites::ACT_SCALE)
        .and_then(|t| t.as_f32())
        .expect("scales");
    let input = sure_host::image_io::InputSize::new(320, 240).unwrap();
    let specs = sure_host::compare::discover_pairs(&root().join("tests/data/regression")).unwrap();
    let pairs: Vec<_> = specs
        .iter()
        .map(|p| sure_host::compare::load_pair(p, input).unwrap())
        .collect();
    let rows = sure_host::quantize::sensitivity(blob.as_slice(), scales, &pairs, input)
        .expect("sensitivity");
    println!("| fake-quantized sites | Jaccard vs f32 | median px |\n| --- | --- | --- |");
    for r in &rows {
        let med = r.median_px.map_or("n/a".into(), |m| format!("{m:.4}"));
        println!("| {} | {:.4} | {med} |", r.group, r.jaccard);
    }
    let all = rows.last().unwrap();
    assert!(
        all.jaccard < 1.0,
        "fake-quantizing every site changes some matches"
    );
}

/// An int8 bias at the ends of i32 passed `from_bytes` and `new_in` and then overflowed the
/// conv / linear accumulators (a panic with overflow checks, plausible wrong matches without).
/// The load-time bound refuses it, naming the tensor; the shipped blobs pass it.
#[test]
fn int8_biases_that_could_overflow_the_accumulator_are_refused_at_load() {
    use sure_core::quantized::check_accumulators;
    use sure_core::Error;
    let good = regression("tiny_random_int8.sure");
    let model = Model::from_bytes(good.as_slice()).expect("parse");
    assert_eq!(check_accumulators(&model), Ok(()));
    let shipped =
        AlignedBytes::copy_from(&std::fs::read(root().join("models/sure-tiny-int8.sure")).unwrap());
    assert_eq!(
        check_accumulators(&Model::from_bytes(shipped.as_slice()).unwrap()),
        Ok(())
    );
    let base = regression("tiny_random_int8.sure");
    let (w, h) = (64, 48);
    for (tensor, channel, value) in [
        ("backbone.stage0.0.bias", 0usize, i32::MAX),
        ("backbone.stage2.1.bias", 3, i32::MIN),
        ("fusion.merge.bias", 1, i32::MAX - 1000),
        ("head.x.1.bias", 2, i32::MIN + 7),
    ] {
        let mut bytes = base.as_slice().to_vec();
        let off = {
            let m = Model::from_bytes(base.as_slice()).unwrap();
            let t = m.tensor(tensor).unwrap_or_else(|| panic!("{tensor}"));
            t.data.as_ptr() as usize - base.as_slice().as_ptr() as usize + 4 * channel
        };
        bytes[off..off + 4].copy_from_slice(&value.to_le_bytes());
        sure_host::blob_writer::fix_crc(&mut bytes);
        let blob = AlignedBytes::copy_from(&bytes);
        let model = Model::from_bytes(blob.as_slice()).expect("the blob itself is well formed");
        let mut arena = AlignedBytes::zeroed(quant_arena_bytes(model.config(), w, h, true));
        match QuantMatcher::new(&model, arena.as_mut_slice(), w, h) {
            Err(Error::AccumulatorOverflow {
                tensor: t,
                channel: c,
            }) => {
                assert_eq!((t.as_str(), c), (tensor, channel));
                let msg = Error::AccumulatorOverflow {
                    tensor: t,
                    channel: c,
                }
                .to_string();
                assert!(msg.contains(tensor), "{msg}");
            }
            other => panic!("{tensor}: {:?}", other.err()),
        }
    }
}

/// The two matchers as `shipped_matches` drives them.
trait GoldenMatcher {
    fn threshold(&self) -> CoarseThreshold;
    fn set_threshold(&mut self, t: CoarseThreshold) -> Result<(), sure_core::Error>;
    fn run(&mut self, a: &Frame, b: &Frame) -> Vec<Match>;
}

impl GoldenMatcher for Matcher<'_, '_> {
    fn threshold(&self) -> CoarseThreshold {
        self.coarse_threshold()
    }
    fn set_threshold(&mut self, t: CoarseThreshold) -> Result<(), sure_core::Error> {
        self.set_coarse_threshold(t)
    }
    fn run(&mut self, a: &Frame, b: &Frame) -> Vec<Match> {
        let mut out = vec![Match::default(); self.max_matches()];
        let n = self.match_pair(a, b, &mut out).expect("match");
        out.truncate(n);
        out
    }
}

impl GoldenMatcher for QuantMatcher<'_, '_> {
    fn threshold(&self) -> CoarseThreshold {
        self.coarse_threshold()
    }
    fn set_threshold(&mut self, t: CoarseThreshold) -> Result<(), sure_core::Error> {
        self.set_coarse_threshold(t)
    }
    fn run(&mut self, a: &Frame, b: &Frame) -> Vec<Match> {
        let mut out = vec![Match::default(); self.max_matches()];
        let n = self.match_pair(a, b, &mut out).expect("match");
        out.truncate(n);
        out
    }
}

/// Checks that `m` starts at `model`'s threshold and refuses what is not one without change,
/// sets `threshold` (`None`: keeps the model's) and matches the golden pair.
fn threshold_then_match(
    m: &mut dyn GoldenMatcher,
    model: CoarseThreshold,
    threshold: Option<CoarseThreshold>,
    a: &Frame,
    b: &Frame,
) -> Vec<Match> {
    let bad = [
        (-0.1, 0),
        (1.0, 0),
        (f32::NAN, 0),
        (f32::INFINITY, 0),
        (0.2, sure_core::blob::MAX_TAU_C_CELLS + 1),
    ]
    .map(|(tau_c, cells)| CoarseThreshold { tau_c, cells });
    assert_eq!(m.threshold(), model);
    for t in bad {
        assert!(
            matches!(
                m.set_threshold(t),
                Err(sure_core::Error::Unsupported { .. })
            ),
            "{t:?}"
        );
    }
    assert_eq!(m.threshold(), model, "a refused one changes nothing");
    if let Some(t) = threshold {
        m.set_threshold(t).unwrap();
        assert_eq!(m.threshold(), t);
    }
    m.run(a, b)
}

/// Matches of the shipped model on the golden pair with the filter off, at the model's coarse
/// threshold (`None`) or another one, through the reference matcher (f32 blob) or the quantized
/// one (int8).
fn shipped_matches(file: &str, threshold: Option<CoarseThreshold>) -> Vec<Match> {
    let blob = AlignedBytes::copy_from(&std::fs::read(root().join("models").join(file)).unwrap());
    let model = Model::from_bytes(blob.as_slice()).expect("parse");
    let (a, b, w, h) = golden_frames();
    let (fa, fb) = (Frame::new(&a, w, h), Frame::new(&b, w, h));
    let model_threshold = CoarseThreshold::of(model.config());
    if Precision::of(&model).expect("precision") == Precision::F32 {
        let mut arena = AlignedBytes::zeroed(sure_core::arena_bytes(model.config(), w, h));
        let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).expect("matcher");
        m.set_quantiles(1.0, 1.0).unwrap();
        threshold_then_match(&mut m, model_threshold, threshold, &fa, &fb)
    } else {
        let mut arena = AlignedBytes::zeroed(quant_arena_bytes(model.config(), w, h, true));
        let mut m = QuantMatcher::new(&model, arena.as_mut_slice(), w, h).expect("matcher");
        m.set_quantiles(1.0, 1.0).unwrap();
        threshold_then_match(&mut m, model_threshold, threshold, &fa, &fb)
    }
}

fn fixed(tau_c: f32) -> Option<CoarseThreshold> {
    Some(CoarseThreshold { tau_c, cells: 0 })
}

fn match_bits(m: &[Match]) -> Vec<String> {
    m.iter()
        .map(|m| format!("{:?}", (m.a, m.b, m.confidence, m.aleatoric, m.epistemic)))
        .collect()
}

/// A lower coarse threshold changes nothing but the threshold: the matches at 0.2 are
/// exactly, bit for bit, those at 0.02 whose confidence exceeds 0.2, and 0.02 adds some; the
/// model's own threshold is what `None` runs.
#[test]
fn a_lower_coarse_threshold_adds_exactly_the_matches_between_the_two() {
    for file in ["sure-tiny-f32.sure", "sure-tiny-int8.sure"] {
        let blob = std::fs::read(root().join("models").join(file)).unwrap();
        let blob = AlignedBytes::copy_from(&blob);
        let tau = Model::from_bytes(blob.as_slice()).unwrap().config().tau_c;
        assert_eq!(
            match_bits(&shipped_matches(file, None)),
            match_bits(&shipped_matches(file, fixed(tau))),
            "{file}: {tau} is the model's tau_c (on the 1,200-cell golden grid)"
        );
        let low = shipped_matches(file, fixed(0.02));
        let high = shipped_matches(file, fixed(0.2));
        let kept: Vec<Match> = low.iter().copied().filter(|m| m.confidence > 0.2).collect();
        assert_eq!(match_bits(&high), match_bits(&kept), "{file}");
        assert!(
            low.len() > high.len() && low.iter().all(|m| m.confidence > 0.02),
            "{file}: {} at 0.02, {} at 0.2",
            low.len(),
            high.len()
        );
    }
}

/// The grid rule reaches the matchers of every precision: on the 40x30-cell golden pair,
/// `tau_c` 0.2 held up to 300 cells is 0.2 (300 / 1200)^2 = 0.2 / 16 (exactly: a power of two),
/// the same matches bit for bit as a fixed 0.2 / 16; held up to the grid itself (1200) it is 0.2.
#[test]
fn the_coarse_threshold_falls_with_the_grid_above_tau_c_cells() {
    let (_, _, w, h) = golden_frames();
    let cells = ((w / 8) * (h / 8)) as u32;
    assert_eq!(cells, 1200);
    let rule = |tau_c, cells| Some(CoarseThreshold { tau_c, cells });
    assert_eq!(rule(0.2, 300).unwrap().at(cells as usize), 0.2 / 16.0);
    for file in ["sure-tiny-f32.sure", "sure-tiny-int8.sure"] {
        let low = shipped_matches(file, fixed(0.2 / 16.0));
        assert_eq!(
            match_bits(&shipped_matches(file, rule(0.2, 300))),
            match_bits(&low),
            "{file}"
        );
        let high = shipped_matches(file, fixed(0.2));
        assert!(high.len() < low.len());
        for at_grid in [cells, cells + 1, 1 << 20] {
            assert_eq!(
                match_bits(&shipped_matches(file, rule(0.2, at_grid))),
                match_bits(&high),
                "{file}: tau_c_cells {at_grid} >= the grid"
            );
        }
    }
}
