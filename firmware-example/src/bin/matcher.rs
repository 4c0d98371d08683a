//! The QEMU image of the match loop (`sure_match_loop`, shared with the STM32H743 image):
//! frames from a host file read over semihosting into the two DMA buffers, the loop of
//! `sure_match_loop::run` (keyframe, refined matching, filter, re-key, faults), and each
//! pair's matches written to a host file (bit patterns, so the host test can demand bit
//! identity). Costs are instructions (`-icount`). See docs/FIRMWARE.md.
//!
//! Command line (semihosting; `cargo run --release --bin matcher -- ARGS`):
//!
//! ```text
//! matcher FRAMES [OUT_DIR [MIN_MATCHES]] [faults=N[:KIND]] [refine=off|all|N] [homography=off|unweighted]
//!         [intrinsics=FX,FY,CX,CY] [pose=unweighted]
//! ```
//! * `FRAMES`: host file of `W x H` 8-bit gray frames back to back (`SURE_FRAME`, default
//!   320x240);
//! * `OUT_DIR`: existing host directory for `frame_NNN.bin` (one per matched frame); without
//!   it nothing is written;
//! * `MIN_MATCHES`: re-key threshold (default a quarter of the coarse cells,
//!   `LoopConfig::new`);
//! * `faults=N`: inject a fault on every `N`-th capture, cycling through the classes
//!   (`faults=N:KIND` for one class: timeout, short, torn, dma, abort); see
//!   `qemu_camera::parse_fault_plan`;
//! * refinement: by default at most 400 matches per pair, the most confident first
//!   (`RefineParams::ON_TARGET`; the others are dropped, as refinement code 5, `skipped`, before
//!   the filter): a bound on the refinement's cycles. `refine=N` sets another budget,
//!   `refine=all` refines every match (the bits of `sure match`'s defaults), `refine=off`
//!   outputs the network's own matches and filter (the paper's pipeline; for measuring what
//!   the refinement adds).
//! * `homography=off`: no homography fit; `homography=unweighted`: the fit without the
//!   inverse-variance weights (default: weighted, `sure_match_loop::HomographyConfig`).
//! * `intrinsics=FX,FY,CX,CY`: the camera (pixels, centres at integer coordinates, OpenCV's
//!   convention): the loop also fits each pair's relative pose (`sure_match_loop::PoseConfig`,
//!   weighted by the inverse variances); `pose=unweighted` fits it without the weights.
//!
//! The embedded model is chosen at build time (`SURE_MODEL`, see build.rs).
#![no_std]
#![no_main]
#![deny(unsafe_code)]

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::debug;
use defmt_semihosting as _; // global logger: the defmt stream goes to semihosting stdout
use firmware_example::qemu_camera::{self, QemuCamera, SpinDelay};
use firmware_example::{hostfs, icount, ICOUNT_SHIFT, SYSCLK_HZ};
use sure_camera::dma::{Capture, FaultPlan};
use sure_core::pipeline::Match;
use sure_core::quantized::quant_arena_bytes;
use sure_core::refine::RefineParams;
use sure_core::Config;
use sure_geometry::pose::Intrinsics;
use sure_match_loop::{self as app, stack, Clock, Geometry, LoopConfig, PoseConfig, ResultSink};

const fn parse_usize(s: &str) -> usize {
    let b = s.as_bytes();
    let mut i = 0;
    let mut v = 0;
    while i < b.len() {
        assert!(b[i].is_ascii_digit(), "frame size must be decimal");
        v = v * 10 + (b[i] - b'0') as usize;
        i += 1;
    }
    v
}

/// Frame size, chosen at build time (`SURE_FRAME=WxH`).
const WIDTH: usize = parse_usize(env!("SURE_FRAME_WIDTH"));
const HEIGHT: usize = parse_usize(env!("SURE_FRAME_HEIGHT"));
const FRAME_BYTES: usize = WIDTH * HEIGHT;
/// The int8 arena, planned for the `tiny` config (the shipped model's); another config that
/// needs more is refused at start-up with `ArenaTooSmall`.
const ARENA_BYTES: usize = quant_arena_bytes(&Config::TINY, WIDTH, HEIGHT, true);
const _: () = assert!(
    ARENA_BYTES > 0,
    "SURE_FRAME is not a frame size the matcher takes"
);

/// Results file: magic, then u32 LE key_seq, frame_seq, count, then count x 8 u32 LE: the
/// bit patterns of a.x, a.y, b.x, b.y, confidence, aleatoric, epistemic (cells²), and the
/// refinement code (`sure_core::pipeline::Refinement`, 0 = not run); then the homography
/// block, 12 u32 LE: status (0 fitted, 1 not run, 2 + `sure_geometry::Error::code`
/// otherwise), inliers, iterations, and the bits of the nine entries of H, row-major
/// (zero unless fitted); then the pose block, 16 u32 LE: status (as the homography's),
/// inliers, inliers in front of both cameras, iterations, the bits of R (row-major) and of the
/// unit t (zero unless fitted).
const RESULT_MAGIC: &[u8; 8] = b"SUREFWM4";
/// Bytes of one match record in the results file.
const RESULT_RECORD: usize = 32;

/// 16-byte aligned storage (the blob's tensors and the arena's regions need it).
#[repr(C, align(16))]
struct Aligned<T: ?Sized>(T);

/// The int8 model, embedded at build time.
static MODEL: &Aligned<[u8]> = &Aligned(*include_bytes!(env!("SURE_MODEL_PATH")));

// The big buffers are statics so that the size report sees them (and DMA may own the frames).
// Each is taken exactly once, in `main`.
static mut ARENA: Aligned<[u8; ARENA_BYTES]> = Aligned([0; ARENA_BYTES]);
static mut FRAME_A: Aligned<[u8; FRAME_BYTES]> = Aligned([0; FRAME_BYTES]);
static mut FRAME_B: Aligned<[u8; FRAME_BYTES]> = Aligned([0; FRAME_BYTES]);

#[exception]
fn SysTick() {
    icount::on_systick();
}

#[entry]
fn main() -> ! {
    stack::paint();
    let mut core = cortex_m::Peripherals::take().expect("core peripherals are taken once");
    icount::start(&mut core.SYST);
    // SAFETY: `main` runs once and takes each static exactly once; nothing else names them.
    #[allow(unsafe_code)]
    let (arena, frame_a, frame_b) = unsafe {
        (
            &mut (*core::ptr::addr_of_mut!(ARENA)).0,
            &mut (*core::ptr::addr_of_mut!(FRAME_A)).0,
            &mut (*core::ptr::addr_of_mut!(FRAME_B)).0,
        )
    };

    let mut args_buf = [0u8; 512];
    let args = hostfs::cmdline(&mut args_buf).unwrap_or("");
    let words = || args.split(' ').skip(1).filter(|a| !a.is_empty());
    let mut it = words().filter(|a| {
        !a.starts_with("faults=")
            && !a.starts_with("refine=")
            && !a.starts_with("homography=")
            && !a.starts_with("intrinsics=")
            && !a.starts_with("pose=")
    });
    let Some(frames_path) = it.next() else {
        fail(
            "usage",
            "matcher FRAMES [OUT_DIR [MIN_MATCHES]] [faults=N[:KIND]] [refine=off|all|N] [homography=off|unweighted] [intrinsics=FX,FY,CX,CY] [pose=unweighted]",
        )
    };
    let mut cfg = LoopConfig::new(WIDTH, HEIGHT);
    match words().find(|a| a.starts_with("refine=")) {
        None | Some("refine=on") => {} // the loop's default, RefineParams::ON_TARGET
        Some("refine=all") => cfg.refine = Some(RefineParams::DEFAULT),
        Some("refine=off") => cfg.refine = None,
        Some(a) => match a.strip_prefix("refine=").map(str::parse::<u32>) {
            // At most N matches per pair, the most confident first (`RefineParams::max_matches`).
            Some(Ok(n)) if n > 0 => {
                cfg.refine = Some(RefineParams {
                    max_matches: n,
                    ..RefineParams::default()
                })
            }
            _ => fail("refine= wants on, all, off or a number of matches > 0", a),
        },
    }
    match words().find(|a| a.starts_with("homography=")) {
        None | Some("homography=on") => {}
        Some("homography=off") => cfg.homography = None,
        Some("homography=unweighted") => {
            if let Some(h) = cfg.homography.as_mut() {
                h.weighted = false;
            }
        }
        Some(a) => fail("homography= wants on, off or unweighted", a),
    }
    if let Some((a, rest)) = words().find_map(|a| Some((a, a.strip_prefix("intrinsics=")?))) {
        let mut v = [0f32; 4];
        let mut parts = rest.split(',');
        for x in v.iter_mut() {
            match parts.next().and_then(parse_decimal) {
                Some(f) => *x = f,
                None => fail("intrinsics= wants FX,FY,CX,CY (four numbers)", a),
            }
        }
        if parts.next().is_some() {
            fail("intrinsics= wants FX,FY,CX,CY (four numbers)", a);
        }
        match Intrinsics::new(v[0], v[1], v[2], v[3]) {
            Ok(k) => cfg.pose = Some(PoseConfig::new(k)),
            Err(_) => fail(
                "intrinsics= wants finite numbers and positive focal lengths",
                a,
            ),
        }
    }
    match words().find(|a| a.starts_with("pose=")) {
        None | Some("pose=weighted") => {}
        Some("pose=unweighted") => match cfg.pose.as_mut() {
            Some(p) => p.weighted = false,
            None => fail(
                "pose=unweighted needs intrinsics=FX,FY,CX,CY",
                "pose=unweighted",
            ),
        },
        Some(a) => fail("pose= wants weighted or unweighted", a),
    }
    let out_dir = it.next();
    match it.next().map(str::parse::<usize>) {
        None => {}
        Some(Ok(v)) => cfg.min_matches = v,
        Some(Err(_)) => fail("MIN_MATCHES is not a number", ()),
    }
    let plan = match words().find(|a| a.starts_with("faults=")) {
        None => FaultPlan::Never,
        Some(a) => match qemu_camera::parse_fault_plan(a) {
            Some(p) => p,
            None => fail(
                "faults= wants N or N:KIND (timeout, short, torn, dma, abort)",
                a,
            ),
        },
    };

    let blob = &MODEL.0;
    let Ok(model) = app::int8_model(blob) else {
        exit(false)
    };
    app::log_start(blob, ARENA_BYTES, &cfg);
    let clock = Icount;
    let t0 = clock.now();
    // The matcher lives in `main`'s frame and is built there in place (`new_in`): its
    // construction needs no stack of the matcher's size beyond this slot.
    let mut slot = None;
    let Ok(qm) = app::new_matcher(&model, arena, &mut slot, WIDTH, HEIGHT) else {
        exit(false)
    };
    let t_new = clock.counts(clock.now() - t0);
    let setup_stack = stack::peak_bytes();
    defmt::info!(
        "matcher: QuantMatcher::new_in {=u64} insns (weights resolved once), {=usize} B matcher state, stack peak so far {=usize} B",
        t_new,
        core::mem::size_of_val(qm),
        setup_stack
    );
    // Paint again below the live frames: the loop's own peak.
    stack::paint();

    let mut cpath = [0u8; 256];
    let Some(cpath) = nul_terminated(frames_path, &mut cpath) else {
        fail("frame file path too long", frames_path.len())
    };
    let camera = match QemuCamera::open(cpath, FRAME_BYTES) {
        Ok(c) => c,
        Err(e) => fail("cannot open the frame file", e),
    };
    defmt::info!(
        "camera: {=usize} whole frames in {=str}",
        camera.frames_in_file(),
        frames_path
    );
    if plan != FaultPlan::Never {
        defmt::info!("camera: fault plan {}", plan);
    }
    let bufs: [&'static mut [u8]; 2] = [&mut frame_a[..], &mut frame_b[..]];
    let mut capture: Capture<qemu_camera::Camera, 2> =
        match Capture::new(camera.with_faults(plan), bufs) {
            Ok(c) => c,
            Err(e) => fail("cannot start the capture", e),
        };

    let mut sink = HostFiles { dir: out_dir };
    let summary = match app::run(
        qm,
        &mut capture,
        &mut SpinDelay,
        &clock,
        &mut sink,
        &cfg,
        qemu_camera::outcome,
    ) {
        Ok(s) => s,
        Err(_) => exit(false),
    };
    let injected = capture.stop().injected();
    let loop_stack = stack::peak_bytes();
    summary.log(&clock, injected);
    defmt::info!(
        "ram: arena={=usize} frames={=usize} stack_peak_setup={=usize} stack_peak_loop={=usize} B",
        ARENA_BYTES,
        2 * FRAME_BYTES,
        setup_stack,
        loop_stack
    );
    exit(true)
}

/// Instructions from QEMU's `-icount` through SysTick.
struct Icount;

impl Clock for Icount {
    const UNIT: &'static str = "insns";

    fn now(&self) -> u64 {
        icount::ticks()
    }

    fn counts(&self, ticks: u64) -> u64 {
        icount::instructions(ticks, SYSCLK_HZ, ICOUNT_SHIFT)
    }
}

/// A decimal number `[-]digits[.digits]` (at most 15 significant digits), the nearest f32
/// through f64. Not `str::parse::<f32>`: core's parser brings a 10 KiB table of powers of five
/// into flash for the four numbers of one command-line argument.
fn parse_decimal(s: &str) -> Option<f32> {
    let (neg, body) = match s.strip_prefix('-') {
        Some(b) => (true, b),
        None => (false, s),
    };
    let (int, frac) = body.split_once('.').unwrap_or((body, ""));
    if int.len() + frac.len() == 0 || int.len() + frac.len() > 15 {
        return None;
    }
    let mut m: u64 = 0;
    for c in int.bytes().chain(frac.bytes()) {
        if !c.is_ascii_digit() {
            return None;
        }
        m = m * 10 + u64::from(c - b'0');
    }
    let mut v = m as f64;
    for _ in 0..frac.len() {
        v /= 10.0;
    }
    Some(if neg { -v as f32 } else { v as f32 })
}

/// The results files in `OUT_DIR` (none without it).
struct HostFiles<'a> {
    dir: Option<&'a str>,
}

impl ResultSink for HostFiles<'_> {
    fn write(&mut self, key: u32, seq: u32, matches: &[Match], geometry: &Geometry) {
        if let Some(dir) = self.dir {
            write_results(dir, key, seq, matches, geometry);
        }
    }
}

/// Writes `OUT_DIR/frame_NNN.bin` (format: [`RESULT_MAGIC`]).
#[inline(never)]
fn write_results(dir: &str, key: u32, seq: u32, matches: &[Match], geometry: &Geometry) {
    let mut path = PathBuf::new();
    let ok = path.push(dir) && path.push("/frame_") && path.push_num(seq, 3) && path.push(".bin");
    let Some(cpath) = ok.then(|| path.as_cstr()).flatten() else {
        fail("results path too long", dir.len())
    };
    let mut f = match hostfs::open(cpath, hostfs::mode::W_TRUNC_BINARY) {
        Ok(f) => f,
        Err(e) => fail("cannot create a results file", e),
    };
    let mut head = [0u8; 20];
    head[..8].copy_from_slice(RESULT_MAGIC);
    head[8..12].copy_from_slice(&key.to_le_bytes());
    head[12..16].copy_from_slice(&seq.to_le_bytes());
    head[16..20].copy_from_slice(&(matches.len() as u32).to_le_bytes());
    let mut r = f.write_all(&head);
    // Records in chunks of 32 matches (1,024 B on the stack).
    for chunk in matches.chunks(32) {
        let mut buf = [0u8; 32 * RESULT_RECORD];
        for (m, out) in chunk.iter().zip(buf.chunks_exact_mut(RESULT_RECORD)) {
            let v = [
                m.a[0].to_bits(),
                m.a[1].to_bits(),
                m.b[0].to_bits(),
                m.b[1].to_bits(),
                m.confidence.to_bits(),
                m.aleatoric.to_bits(),
                m.epistemic.to_bits(),
                m.refine.0,
            ];
            for (x, o) in v.iter().zip(out.chunks_exact_mut(4)) {
                o.copy_from_slice(&x.to_le_bytes());
            }
        }
        r = r.and(f.write_all(&buf[..chunk.len() * RESULT_RECORD]));
    }
    let mut block = [0u32; 12];
    match &geometry.homography {
        None => block[0] = 1,
        Some(Err(e)) => block[0] = 2 + e.code(),
        Some(Ok(fit)) => {
            block[1] = fit.n_inliers as u32;
            block[2] = fit.iterations as u32;
            for (o, v) in block[3..].iter_mut().zip(fit.h.iter().flatten()) {
                *o = v.to_bits();
            }
        }
    }
    let mut pose = [0u32; 16];
    match &geometry.pose {
        None => pose[0] = 1,
        Some(Err(e)) => pose[0] = 2 + e.code(),
        Some(Ok(p)) => {
            pose[1] = p.n_inliers as u32;
            pose[2] = p.n_in_front as u32;
            pose[3] = p.iterations as u32;
            for (o, v) in pose[4..]
                .iter_mut()
                .zip(p.r.iter().flatten().chain(p.t.iter()))
            {
                *o = v.to_bits();
            }
        }
    }
    let mut buf = [0u8; 48 + 64];
    for (x, o) in block.iter().chain(pose.iter()).zip(buf.chunks_exact_mut(4)) {
        o.copy_from_slice(&x.to_le_bytes());
    }
    r = r.and(f.write_all(&buf));
    if let Err(e) = r {
        fail("cannot write a results file", e);
    }
}

/// A NUL-terminated host path built piece by piece.
struct PathBuf {
    buf: [u8; 256],
    len: usize,
}

impl PathBuf {
    fn new() -> Self {
        PathBuf {
            buf: [0; 256],
            len: 0,
        }
    }

    fn push(&mut self, s: &str) -> bool {
        let end = self.len + s.len();
        if end >= self.buf.len() {
            return false;
        }
        self.buf[self.len..end].copy_from_slice(s.as_bytes());
        self.len = end;
        true
    }

    /// `v` in decimal, at least `width` digits.
    fn push_num(&mut self, mut v: u32, width: usize) -> bool {
        let mut digits = [b'0'; 10];
        let mut n = 0;
        while v > 0 || n < width.max(1) {
            digits[n] = b'0' + (v % 10) as u8;
            v /= 10;
            n += 1;
        }
        digits[..n].reverse();
        core::str::from_utf8(&digits[..n]).is_ok_and(|s| self.push(s))
    }

    fn as_cstr(&mut self) -> Option<&str> {
        self.buf[self.len] = 0;
        core::str::from_utf8(&self.buf[..=self.len]).ok()
    }
}

fn nul_terminated<'a>(s: &str, buf: &'a mut [u8]) -> Option<&'a str> {
    if s.len() >= buf.len() {
        return None;
    }
    buf[..s.len()].copy_from_slice(s.as_bytes());
    buf[s.len()] = 0;
    core::str::from_utf8(&buf[..=s.len()]).ok()
}

fn fail(what: &str, e: impl defmt::Format) -> ! {
    defmt::error!("{=str}: {}", what, e);
    exit(false)
}

fn exit(success: bool) -> ! {
    debug::exit(if success {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    // Only reached when semihosting is off (real hardware): park the core.
    loop {
        cortex_m::asm::wfi();
    }
}

// cortex-m-rt's HardFault handler must be an `unsafe fn`; it reads nothing unsafely.
#[allow(unsafe_code)]
#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    defmt::error!("hard fault at pc={=u32:#010x}", frame.pc());
    exit(false)
}

#[defmt::panic_handler]
fn defmt_panic() -> ! {
    exit(false)
}

/// Core panics (`expect`, bounds checks): the location only, so that `core::fmt` stays out
/// of flash.
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    match info.location() {
        Some(l) => defmt::error!("panicked at {=str}:{=u32}", l.file(), l.line()),
        None => defmt::error!("panicked"),
    }
    exit(false)
}
