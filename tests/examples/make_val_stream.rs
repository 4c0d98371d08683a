//! Writes the held-out val stream of the firmware accuracy test (`tests/tests/firmware_accuracy.rs`):
//!
//! * `tests/data/firmware/val_320x240.raw`: images 1..5 of one `data/hpatches-val` sequence,
//!   each read as 8-bit gray (`image_io::load_gray`) and resized to the model input that `sure
//!   eval hpatches --short-side 240` (and `sure match` at S = 240) uses for the 640x480 val
//!   images, 320x240 (`image_io::resize_to`), back to back: frame i is image i + 1;
//! * `tests/data/firmware/val_320x240_homographies.txt`: for frames 1..4 the true homography
//!   from frame 0 to frame k in 320x240 pixels, `H_1_{k+1}` scaled as `sure eval hpatches`
//!   scales its estimate to original pixels (`S_b^-1 H S_a`, `S = image_io::to_original_scale`);
//! * `tests/data/firmware/val_320x240_expected.txt`: the host's figures on that stream (see
//!   `sure_tests::firmware::figures`), from a real run of the model the firmware embeds.
//!
//! ```sh
//! cargo run -p sure-tests --release --example make_val_stream              # all three files
//! cargo run -p sure-tests --release --example make_val_stream -- --survey  # choose a sequence
//! cargo run -p sure-tests --release --example make_val_stream -- --expected-only
//! ```
//!
//! `--expected-only` rewrites only the expected figures, from the committed stream (no `data/`
//! needed: after a model or pipeline change that moves the figures on purpose). `--survey` runs
//! the host pipeline (refined, `--filter final`) on pairs (1, 2..5) of every val sequence at
//! 320x240 and prints the figures, writing nothing. `--data DIR` (default `data/hpatches-val`,
//! built by `tools/data.py`) and `--sequence NAME` (default [`SEQUENCE`]) pick the source.
//! The model is `sure_tests::firmware::model_path()` (`SURE_MODEL` or the shipped int8 blob).

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use sure_core::refine::RefineParams;
use sure_host::engine::{self, PairMatcher};
use sure_host::geometry::{self, Mat3};
use sure_host::hpatches::{self, read_homography, Sequence};
use sure_host::image_io::{self, InputSize};
use sure_tests::firmware::{self, Figures, EVAL_SHORT_SIDE, QVGA};

/// The sequence of the committed stream: `g_023_flightgear_cropgrass3`, aerial farmland (fields,
/// hedges, roads, villages) from Debian's flightgear-data-base, so texture everywhere, including
/// straight edges and corners, not one repeated grass pattern. `--survey` on the 30 val
/// sequences with the shipped int8 model (refined, S = 240) found it among the well matched
/// ones (504-783 matches per pair, median EPE 0.05-0.15 px, 89-100 % within 1 px, corner error
/// 0.05-0.15 px at 320x240) with a clear, growing but not extreme viewpoint change: the corners
/// move by 27, 36, 64 and 74 px of the 320x240 frame for frames 1..4, with rotation, scale,
/// tilt and a change of brightness and contrast, so the last two pairs are not trivial (4 and
/// 11 % of the matches beyond 1 px). Sequences that move less (g_002, g_015) are easier; some
/// that move more lose a pair (g_004 and g_029 at frame 4, g_005 at frame 3), which would make
/// the check brittle.
const SEQUENCE: &str = "g_023_flightgear_cropgrass3";
/// Frames of the stream: image 1 (the keyframe) and the four views 2..5.
const FRAMES: usize = 5;

struct Args {
    data: PathBuf,
    sequence: String,
    survey: bool,
    expected_only: bool,
}

fn parse_args() -> Result<Args> {
    let mut args = Args {
        data: sure_tests::root().join("data/hpatches-val"),
        sequence: SEQUENCE.to_string(),
        survey: false,
        expected_only: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--survey" => args.survey = true,
            "--expected-only" => args.expected_only = true,
            "--data" => args.data = it.next().context("--data needs a folder")?.into(),
            "--sequence" => args.sequence = it.next().context("--sequence needs a name")?,
            other => bail!(
                "unknown argument {other:?}; usage: make_val_stream [--data DIR] \
                 [--sequence NAME] [--survey | --expected-only]"
            ),
        }
    }
    Ok(args)
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let model_path = firmware::model_path();
    let model = engine::load_model(Some(&model_path))?;
    let input = InputSize::new(QVGA.0 as u32, QVGA.1 as u32)?;
    let mut matcher = engine::open_matcher(&model, input)?;
    if args.survey {
        return survey(&args.data, &mut *matcher);
    }
    let root = sure_tests::root();
    if !args.expected_only {
        let seq = find_sequence(&args.data, &args.sequence)?;
        let (frames, homographies) = stream(&seq)?;
        std::fs::write(root.join(firmware::VAL_STREAM), frames.concat())?;
        let source = std::fs::read_to_string(args.data.join(&seq.name).join("SOURCE"))
            .with_context(|| format!("the SOURCE file of {}", seq.name))?;
        let mut text = format!(
            "# The true homographies of {}:\n\
             # frame 0 (image 1 of the sequence) to frame k (image k+1), in pixels of the 320x240\n\
             # frames (H_1_(k+1) scaled as `sure eval hpatches --short-side 240` scales it),\n\
             # row-major.\n\
             # Sequence: data/hpatches-val/{} (held-out val split of tools/data.py).\n",
            firmware::VAL_STREAM,
            seq.name
        );
        for l in source.lines() {
            text.push_str(&format!("# SOURCE: {l}\n"));
        }
        text.push_str(
            "# Generated by `cargo run -p sure-tests --release --example make_val_stream`.\n",
        );
        for (k, h) in homographies.iter().enumerate() {
            text.push_str(&firmware::homography_line(k + 1, h));
            text.push('\n');
        }
        std::fs::write(root.join(firmware::VAL_HOMOGRAPHIES), text)?;
        println!(
            "wrote {} ({FRAMES} frames) and {} from {}",
            firmware::VAL_STREAM,
            firmware::VAL_HOMOGRAPHIES,
            seq.name
        );
    }
    // The expected figures, from the files as committed (read back).
    let frames = firmware::read_frames(&root.join(firmware::VAL_STREAM), QVGA.0, QVGA.1);
    let hs = firmware::read_homographies(&root.join(firmware::VAL_HOMOGRAPHIES));
    ensure!(
        frames.len() == FRAMES && hs.len() == FRAMES - 1,
        "the stream has {} frames and {} homographies",
        frames.len(),
        hs.len()
    );
    let blob = std::fs::read(&model_path)?;
    let mut text = format!(
        "# The host's figures on {} (frame 0 against frame k),\n\
         # from a real run: `engine::run_pair` with the firmware's refinement (refined: the firmware's\n\
         # output, RefineParams::ON_TARGET, --refine-max-matches 400; --filter final) and\n\
         # without (network: --filter network, the head's u, as the firmware's refine=off); scored by sure_tests::firmware::figures\n\
         # (top 1000 by confidence, RANSAC 1.5 px seed 0, corner error at 320x240).\n\
         # Model: {} (fnv {:#010x}).\n\
         # Generated by `cargo run -p sure-tests --release --example make_val_stream` (or\n\
         # `-- --expected-only`).\n{}\n",
        firmware::VAL_STREAM,
        model_path
            .strip_prefix(&root)
            .map(|p| p.display().to_string())
            .unwrap_or_else(|_| model_path.display().to_string())
            .replace("firmware-example/../", ""),
        firmware::fnv1a(&blob),
        firmware::EXPECTED_COLUMNS
    );
    for (mode, refine) in [Some(RefineParams::ON_TARGET), None].iter().enumerate() {
        for (k, h) in &hs {
            let m = firmware::host_matches(
                &mut *matcher,
                &frames[0],
                &frames[*k],
                QVGA.0,
                QVGA.1,
                refine.as_ref(),
            );
            let f = firmware::figures(&m, h, QVGA.0, QVGA.1);
            let line = firmware::expected_line(mode, *k, &f);
            println!("{line}");
            text.push_str(&line);
            text.push('\n');
        }
    }
    std::fs::write(root.join(firmware::VAL_EXPECTED), text)?;
    println!("wrote {}", firmware::VAL_EXPECTED);
    Ok(())
}

fn find_sequence(data: &Path, name: &str) -> Result<Sequence> {
    let seqs = hpatches::discover(data)
        .with_context(|| format!("{} (build it with tools/data.py)", data.display()))?;
    seqs.into_iter()
        .find(|s| s.name == name)
        .with_context(|| format!("no sequence {name} under {}", data.display()))
}

/// Images 1..5 of `seq` at 320x240 and the homographies from frame 0 to frames 1..4 there.
fn stream(seq: &Sequence) -> Result<(Vec<Vec<u8>>, Vec<Mat3>)> {
    let first = image_io::load_gray(&seq.reference)?;
    let (w, h) = first.size();
    let input = InputSize::fit_shorter(w, h, EVAL_SHORT_SIDE)?;
    ensure!(
        (input.width as usize, input.height as usize) == QVGA,
        "{}: a {w}x{h} image gives a {input} input at S = {EVAL_SHORT_SIDE}, not 320x240",
        seq.name
    );
    let (sax, say) = image_io::to_original_scale(first.size(), input);
    let mut frames = vec![image_io::resize_to(&first.gray, input).into_raw()];
    let mut hs = Vec::new();
    for k in 2..=FRAMES {
        let (_, path, hfile) = seq
            .targets
            .iter()
            .find(|t| t.0 == k)
            .with_context(|| format!("{}: no image {k}", seq.name))?;
        let img = image_io::load_gray(path)?;
        let (sbx, sby) = image_io::to_original_scale(img.size(), input);
        frames.push(image_io::resize_to(&img.gray, input).into_raw());
        let h_orig = read_homography(hfile)?;
        hs.push(geometry::mul(
            &geometry::scaling(1.0 / sbx, 1.0 / sby),
            &geometry::mul(&h_orig, &geometry::scaling(sax, say)),
        ));
    }
    Ok((frames, hs))
}

/// Prints, per val sequence, the corner motion of each true homography (320x240 px) and the
/// host's refined figures on pairs (frame 0, frame k).
fn survey(data: &Path, matcher: &mut dyn PairMatcher) -> Result<()> {
    println!("sequence: per frame k=1..4 corner motion px | matches | median EPE px | within 1 px | corner error px");
    for seq in hpatches::discover(data)? {
        let Ok((frames, hs)) = stream(&seq) else {
            println!("{}: skipped (not 5 images at 320x240)", seq.name);
            continue;
        };
        let figs: Vec<Figures> = hs
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let m = firmware::host_matches(
                    matcher,
                    &frames[0],
                    &frames[i + 1],
                    QVGA.0,
                    QVGA.1,
                    Some(&RefineParams::ON_TARGET),
                );
                firmware::figures(&m, h, QVGA.0, QVGA.1)
            })
            .collect();
        let motion: Vec<String> = hs
            .iter()
            .map(|h| {
                format!(
                    "{:.0}",
                    geometry::corner_error(h, &geometry::IDENTITY, QVGA.0, QVGA.1)
                )
            })
            .collect();
        let col = |f: &dyn Fn(&Figures) -> String| -> String {
            figs.iter().map(f).collect::<Vec<_>>().join(" ")
        };
        println!(
            "{}: {} | {} | {} | {} | {}",
            seq.name,
            motion.join(" "),
            col(&|f| f.matches.to_string()),
            col(&|f| format!("{:.3}", f.median_epe)),
            col(&|f| format!("{:.3}", f.within_1px)),
            col(&|f| format!("{:.2}", f.corner_error)),
        );
    }
    Ok(())
}
