//! The relative pose on target (issue 17): the `matcher` image under QEMU, given the camera
//! (`intrinsics=FX,FY,CX,CY`), fits each pair's essential matrix after matching and writes the
//! pose block; this test holds it to the host, bit for bit, and to the ground truth.
//!
//! The stream is built here from the committed rendered pose set `tests/data/pose-mini` (six
//! non-planar scenes at 320x240 with exact relative poses, `tools/data.py pose`): the frames
//! `a0 b0 a1 b1 ...` back to back, run with `MIN_MATCHES` above any match count, so that every
//! frame becomes the next keyframe and frame `2k + 1` is matched to frame `2k`: pair k.
//!
//! Checks, per pair k: the pose block of `frame_{2k+1}.bin` equals `host_pose_block` of the
//! host reference's matches (which are the firmware's bits, `firmware_match`); the pose's
//! rotation and translation errors against the truth; the cost of the fit (`pose ... insns=`)
//! within `budgets/instructions.toml`'s `pose`.
//!
//! `#[ignore]`d (QEMU, `defmt-print`, the cross toolchain); `scripts/test.sh` runs it:
//!
//! ```sh
//! cargo test -p sure-tests --release --test firmware_pose -- --ignored --nocapture
//! ```

use std::path::PathBuf;

use sure_core::refine::RefineParams;
use sure_host::engine::{self, PairMatcher};
use sure_host::image_io::InputSize;
use sure_tests::firmware;

const SKIP: &str = "firmware_pose";
const RUN_TIMEOUT_S: u32 = 900;
const QVGA: (usize, usize) = (320, 240);

struct PosePair {
    a: Vec<u8>,
    b: Vec<u8>,
    k: [f32; 4],
    r: [[f64; 3]; 3],
    t: [f64; 3],
}

fn pose_set() -> Vec<PosePair> {
    let dir = sure_tests::root().join("tests/data/pose-mini");
    let load = |p: &std::path::Path| {
        let img = image::open(p).unwrap().to_luma8();
        assert_eq!(img.dimensions(), (QVGA.0 as u32, QVGA.1 as u32));
        img.into_raw()
    };
    sure_host::pose_eval::read_pairs(&dir, None)
        .expect("the pose-mini pairs")
        .iter()
        .map(|p| PosePair {
            a: load(&p.image0),
            b: load(&p.image1),
            k: [p.k0[0][0], p.k0[1][1], p.k0[0][2], p.k0[1][2]].map(|v| v as f32),
            r: p.r,
            t: p.t,
        })
        .collect()
}

fn budget_pose() -> u64 {
    let text = std::fs::read_to_string(sure_tests::root().join("budgets/instructions.toml"))
        .expect("budgets/instructions.toml");
    text.lines()
        .find_map(|l| {
            let l = l.trim();
            let rest = l.strip_prefix("pose")?.trim_start().strip_prefix('=')?;
            rest.split('#').next()?.trim().replace('_', "").parse().ok()
        })
        .expect("a `pose = N` line in budgets/instructions.toml")
}

#[test]
#[ignore = "needs QEMU, defmt-print and the cross toolchain (scripts/test.sh runs it)"]
fn firmware_pose_matches_the_host_and_the_truth() {
    use sure_geometry::pose::{rotation_error_deg, translation_error_deg};
    let elf = firmware::matcher_elf(SKIP);
    let pairs = pose_set();
    let k = pairs[0].k;
    assert!(pairs.iter().all(|p| p.k == k), "one camera for the stream");
    let stream: Vec<u8> = pairs
        .iter()
        .flat_map(|p| [&p.a[..], &p.b[..]].concat())
        .collect();
    let tmp = std::env::temp_dir().join(format!("sure-firmware-pose-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let out_dir = tmp.join("out");
    std::fs::create_dir_all(&out_dir).unwrap();
    let stream_path: PathBuf = tmp.join("pose_320x240.raw");
    std::fs::write(&stream_path, &stream).unwrap();
    let intr = format!("intrinsics={},{},{},{}", k[0], k[1], k[2], k[3]);
    let run = firmware::run_qemu(
        &elf,
        &[
            stream_path.as_os_str(),
            out_dir.as_os_str(),
            "1000000".as_ref(),
            intr.as_ref(),
        ],
        RUN_TIMEOUT_S,
    );
    println!(
        "--- matcher ({:.1} s): exit {:?}\n{}{}",
        run.seconds, run.code, run.log, run.stderr
    );
    assert_ne!(run.code, Some(124), "QEMU ran past {RUN_TIMEOUT_S} s");
    assert_eq!(run.code, Some(0), "the firmware must exit with success");
    assert_eq!(firmware::field(&run.log, "matcher: model", "pose"), "true");

    let model = engine::load_model(Some(&firmware::model_path())).expect("load the model");
    let input = InputSize::new(QVGA.0 as u32, QVGA.1 as u32).unwrap();
    let mut matcher = engine::open_matcher(&model, input).expect("open the matcher");
    let m: &mut dyn PairMatcher = &mut *matcher;
    let params = RefineParams::ON_TARGET;
    let budget = budget_pose();
    let mut good = 0;
    let mut most = 0u64;
    for (i, p) in pairs.iter().enumerate() {
        let frame = 2 * i + 1;
        let res = firmware::read_results(&out_dir.join(format!("frame_{frame:03}.bin")));
        assert_eq!((res.key, res.frame), ((frame - 1) as u32, frame as u32));
        let ms = firmware::host_matches(m, &p.a, &p.b, QVGA.0, QVGA.1, Some(&params));
        assert_eq!(
            res.matches,
            ms.iter().map(firmware::bits).collect::<Vec<_>>(),
            "pair {i}: the firmware's matches are not the host's"
        );
        let want = firmware::host_pose_block(&ms, true, k);
        assert_eq!(
            res.pose, want,
            "pair {i}: pose block (status, inliers, in front, iterations, R, t bits)"
        );
        let mark = format!("pose frame={frame} key={}:", frame - 1);
        let insns: u64 = firmware::field(&run.log, &mark, "insns")
            .parse()
            .expect("insns");
        most = most.max(insns);
        match firmware::pose_of_block(&res.pose) {
            Some((r, t)) => {
                let r64 = r.map(|row| row.map(f64::from));
                let (er, et) = (
                    rotation_error_deg(&r64, &p.r),
                    translation_error_deg(&t.map(f64::from), &p.t),
                );
                println!(
                    "pair {i}: {} matches, inliers {}, R error {er:.3} deg, t error {et:.3} deg, {insns} insns",
                    ms.len(),
                    res.pose[1]
                );
                if er.max(et) < 5.0 {
                    good += 1;
                }
            }
            None => println!("pair {i}: no pose (status {}), {insns} insns", res.pose[0]),
        }
    }
    println!(
        "{good} of {} pairs within 5 degrees; most instructions {most}",
        pairs.len()
    );
    assert!(
        most <= budget,
        "a pose fit took {most} instructions > {budget}"
    );
    // Host f64 evaluation of the same pairs (`sure eval pose`, 10,000 hypotheses): 5 of 6
    // within 5 degrees; the target's f32 fit with at most 300 guided hypotheses keeps them
    // (4 with uniform draws: pair 3 came out 12.7 degrees off).
    assert!(
        good >= 5,
        "only {good} of {} pairs within 5 degrees",
        pairs.len()
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
