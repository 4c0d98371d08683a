//! The match loop: frames from the camera (on QEMU: a host file read over semihosting into the
//! two DMA buffers), the first frame becomes the keyframe, each next frame is matched to it by
//! sure-core's int8 `QuantMatcher` in refined keyframe mode (the network, then the sub-pixel
//! refinement against the keyframe's pixels, then the filter on the final uncertainties: the
//! output of `sure match`, bit for bit), and a frame whose match count falls below the
//! threshold becomes the next keyframe. Per frame it logs (defmt) the match count, what the
//! refinement did, the median u_a and u_e, the instructions per stage (`refine` is its own
//! stage) and in total, and the estimated time at 480 MHz; it writes each pair's matches to a
//! host file (bit patterns, so the host test can demand bit identity). See docs/FIRMWARE.md.
//!
//! A capture fault (timeout, short or torn frame, interface error) does not stop the loop: the
//! frame is dropped, the fault is logged (`fault: frame=N kind=K`) and counted by class, and
//! the next capture goes on. The keyframe is dropped (the next good frame becomes the keyframe)
//! after [`REKEY_AFTER_FAULTS`] faults in a row, or when setting it failed. Frames are numbered
//! by capture, dropped ones included (`Capture::captures`), so the frame numbers of the
//! `pair` lines and results files have a gap where a frame was dropped. Only a state no later
//! capture can mend (no buffer left) ends the firmware with failure.
//!
//! Command line (semihosting; `cargo run --release --bin matcher -- ARGS`):
//!
//! ```text
//! matcher FRAMES [OUT_DIR [MIN_MATCHES]] [faults=N[:KIND]] [refine=off]
//! ```
//! * `FRAMES`: host file of `W x H` 8-bit gray frames back to back (`SURE_FRAME`, default
//!   320x240);
//! * `OUT_DIR`: existing host directory for `frame_NNN.bin` (one per matched frame); without
//!   it nothing is written;
//! * `MIN_MATCHES`: re-key threshold (default [`DEFAULT_MIN_MATCHES`]);
//! * `faults=N`: inject a fault on every `N`-th capture, cycling through the classes
//!   (`faults=N:KIND` for one class: timeout, short, torn, dma, abort); see
//!   `qemu_camera::parse_fault_plan`;
//! * `refine=off`: the network's own matches and filter (the paper's pipeline; for measuring
//!   what the refinement adds).
//!
//! The embedded model is chosen at build time (`SURE_MODEL`, see build.rs).
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::debug;
use defmt_semihosting as _; // global logger: the defmt stream goes to semihosting stdout
use firmware_example::qemu_camera::{self, Outcome, QemuCamera, SpinDelay};
use firmware_example::{hostfs, icount, stack, ICOUNT_SHIFT, SYSCLK_HZ};
use sure_camera::dma::{Capture, Fault, FaultPlan};
use sure_core::blob::Model;
use sure_core::pipeline::refine::{RefineParams, RefineStats};
use sure_core::pipeline::{Frame, Match};
use sure_core::quantized::{quant_arena_bytes, Precision, QuantMatcher, Stage, StageHook};
use sure_core::Config;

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
/// Coarse cells: the most matches a pair can give.
const N8: usize = (WIDTH / 8) * (HEIGHT / 8);
/// The int8 arena, planned for the `tiny` config (the shipped model's); another config that
/// needs more is refused at start-up with `ArenaTooSmall`.
const ARENA_BYTES: usize = quant_arena_bytes(&Config::TINY, WIDTH, HEIGHT, true);
const _: () = assert!(
    ARENA_BYTES > 0,
    "SURE_FRAME is not a frame size the matcher takes"
);

/// Re-key when a frame gives fewer matches than this, a quarter of the coarse cells (the
/// command line overrides it).
const DEFAULT_MIN_MATCHES: usize = N8 / 4;
/// Longest wait for one frame from the camera.
const FRAME_TIMEOUT_US: u32 = 100_000;
/// After this many capture faults in a row the keyframe is dropped: the scene may have moved
/// on, and the next good frame becomes the keyframe.
const REKEY_AFTER_FAULTS: u32 = 3;
/// Clock of the product MCU for the time estimate (STM32H7-class Cortex-M7).
const TARGET_HZ: u64 = 480_000_000;
/// Results file: magic, then u32 LE key_seq, frame_seq, count, then count x 8 u32 LE: the
/// bit patterns of a.x, a.y, b.x, b.y, confidence, aleatoric, epistemic (cells²), and the
/// refinement code (`sure_core::pipeline::Refinement`, 0 = not run).
const RESULT_MAGIC: &[u8; 8] = b"SUREFWM2";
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
    let mut it = words().filter(|a| !a.starts_with("faults=") && !a.starts_with("refine="));
    let Some(frames_path) = it.next() else {
        fail(
            "usage",
            "matcher FRAMES [OUT_DIR [MIN_MATCHES]] [faults=N[:KIND]] [refine=off]",
        )
    };
    let refine = match words().find(|a| a.starts_with("refine=")) {
        None | Some("refine=on") => Some(RefineParams::default()),
        Some("refine=off") => None,
        Some(a) => fail("refine= wants on or off", a),
    };
    let out_dir = it.next();
    let min_matches = match it.next().map(str::parse::<usize>) {
        None => DEFAULT_MIN_MATCHES,
        Some(Ok(v)) => v,
        Some(Err(_)) => fail("MIN_MATCHES is not a number", ()),
    };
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
    let model = match Model::from_bytes(blob) {
        Ok(m) => m,
        Err(e) => fail("cannot parse the embedded model", e),
    };
    let precision = match Precision::of(&model) {
        Ok(p) => p,
        Err(e) => fail("cannot read the model's precision", e),
    };
    if precision != Precision::I8 {
        fail("the embedded model is not int8", precision);
    }
    defmt::info!(
        "matcher: model {=usize} B fnv={=u32:#010x} int8, frame {=usize}x{=usize}, arena {=usize} B, min_matches={=usize}, refine={=bool}",
        blob.len(),
        fnv1a(blob),
        WIDTH,
        HEIGHT,
        ARENA_BYTES,
        min_matches,
        refine.is_some()
    );
    let t0 = icount::ticks();
    // The matcher lives in `main`'s frame and is built there in place (`new_in`): its
    // construction needs no stack of the matcher's size beyond this slot.
    let mut slot = None;
    let qm = new_matcher(&model, arena, &mut slot);
    let t_new = icount::ticks() - t0;
    let setup_stack = stack::peak_bytes();
    defmt::info!(
        "matcher: QuantMatcher::new_in {=u64} insns (weights resolved once), {=usize} B matcher state, stack peak so far {=usize} B",
        insns(t_new),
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

    let mut delay = SpinDelay;
    let mut key_seq: Option<u32> = None;
    // Why the next good frame becomes the keyframe while there is none.
    let mut key_why = "first frame";
    let mut keyed = false;
    let (mut pairs, mut rekeys, mut total_pair_insns) = (0u32, 0u32, 0u64);
    let mut faults = [0u32; Fault::ALL.len()];
    let (mut in_a_row, mut keys_dropped) = (0u32, 0u32);
    loop {
        let got = capture.next_frame(&mut delay, FRAME_TIMEOUT_US);
        // The capture this call ended, counted from 0 with the dropped frames.
        let index = capture.captures().wrapping_sub(1);
        let frame = match got {
            Ok(f) => f,
            Err(e) => match qemu_camera::outcome(&e) {
                Outcome::EndOfStream if index > 0 => break,
                Outcome::EndOfStream => fail("no frame in the stream", e),
                Outcome::Fault(kind) => {
                    faults[kind.index()] += 1;
                    in_a_row += 1;
                    defmt::warn!(
                        "fault: frame={=u32} kind={=str} in_a_row={=u32}: {}; frame dropped",
                        index,
                        kind.name(),
                        in_a_row,
                        e
                    );
                    if in_a_row == REKEY_AFTER_FAULTS && key_seq.take().is_some() {
                        key_why = "faults in a row";
                        keys_dropped += 1;
                        defmt::warn!(
                            "keyframe: dropped after {=u32} faults in a row; the next good frame is the keyframe",
                            in_a_row
                        );
                    }
                    continue;
                }
                Outcome::Fatal => fail("capture failed", e),
            },
        };
        in_a_row = 0;
        let image = Frame::new(frame.pixels(), WIDTH, HEIGHT);
        let new_key = match key_seq {
            None => Some(key_why),
            Some(key) => match match_frame(qm, &image, key, index, out_dir, refine.as_ref()) {
                Some((n, total)) => {
                    total_pair_insns += total;
                    pairs += 1;
                    (n < min_matches).then_some("match count below threshold")
                }
                None => Some("the match failed"),
            },
        };
        if let Some(why) = new_key {
            if set_keyframe(qm, &image, index, why) {
                rekeys += u32::from(keyed);
                keyed = true;
                key_seq = Some(index);
            } else {
                key_seq = None;
                key_why = "the last keyframe could not be set";
            }
        }
        if let Err(e) = capture.release(frame) {
            fail("cannot release a frame", e);
        }
    }
    let captures = capture.captures().wrapping_sub(1); // the last one met the end of the file
    let injected = capture.stop().injected();
    let loop_stack = stack::peak_bytes();
    let n_faults: u32 = faults.iter().sum();
    defmt::info!(
        "done: {=u32} pairs, {=u32} re-keys, {=u32} faults in {=u32} captures, {=u64} insns per pair on average ({=f32} ms at 480 MHz, CPI 1 assumed)",
        pairs,
        rekeys,
        n_faults,
        captures,
        total_pair_insns / u64::from(pairs.max(1)),
        est_ms(total_pair_insns / u64::from(pairs.max(1)))
    );
    defmt::info!(
        "faults: total={=u32} timeout={=u32} short={=u32} torn={=u32} dma={=u32} abort={=u32} injected={=u32} keys_dropped={=u32}",
        n_faults,
        faults[Fault::Timeout.index()],
        faults[Fault::ShortFrame.index()],
        faults[Fault::TornFrame.index()],
        faults[Fault::DmaError.index()],
        faults[Fault::Aborted.index()],
        injected,
        keys_dropped
    );
    defmt::info!(
        "ram: arena={=usize} frames={=usize} stack_peak_setup={=usize} stack_peak_loop={=usize} B",
        ARENA_BYTES,
        2 * FRAME_BYTES,
        setup_stack,
        loop_stack
    );
    exit(true)
}

/// The matcher, built in `slot` (out of line: its construction's temporaries stay out of
/// `main`'s frame).
#[inline(never)]
fn new_matcher<'s, 'm, 'a>(
    model: &Model<'m>,
    arena: &'a mut [u8],
    slot: &'s mut Option<QuantMatcher<'m, 'a>>,
) -> &'s mut QuantMatcher<'m, 'a> {
    match QuantMatcher::new_in(slot, model, arena, WIDTH, HEIGHT) {
        Ok(m) => m,
        Err(e) => fail("cannot build the int8 matcher", e),
    }
}

/// Matches `image` (frame `seq`) to keyframe `key` (refined with `refine`, or the network's
/// own matches), logs the pair, writes its results file when `out_dir` is given; returns the
/// match count and the instructions of the match, or `None` (logged) if the matcher refused
/// the frame.
#[inline(never)]
fn match_frame(
    qm: &mut QuantMatcher<'_, '_>,
    image: &Frame<'_>,
    key: u32,
    seq: u32,
    out_dir: Option<&str>,
    refine: Option<&RefineParams>,
) -> Option<(usize, u64)> {
    let mut timer = StageTimer::new();
    let got = match refine {
        Some(params) => qm.match_to_keyframe_refined_in_arena(image, params, &mut timer),
        None => qm
            .match_to_keyframe_in_arena(image, &mut timer)
            .map(|m| (m, RefineStats::default())),
    };
    let (matches, rs) = match got {
        Ok(m) => m,
        Err(e) => {
            defmt::warn!(
                "match: frame={=u32} key={=u32} failed: {}; re-key",
                seq,
                key,
                e
            );
            return None;
        }
    };
    let total = timer.log(seq, "match");
    if refine.is_some() {
        defmt::info!(
            "refine frame={=u32}: refined={=usize} flat={=usize} border={=usize} diverged={=usize}",
            seq,
            rs.refined,
            rs.flat,
            rs.outside,
            rs.diverged
        );
    }
    let t_med = icount::ticks();
    let (med_a, med_e) = medians(matches);
    let med_insns = insns(icount::ticks() - t_med);
    defmt::info!(
        "pair key={=u32} frame={=u32}: matches={=usize} median_ua={=f32} median_ue={=f32} insns={=u64} est_ms_480MHz={=f32} (medians: {=u64} insns)",
        key,
        seq,
        matches.len(),
        med_a,
        med_e,
        total,
        est_ms(total),
        med_insns
    );
    if let Some(dir) = out_dir {
        write_results(dir, key, seq, matches);
    }
    Some((matches.len(), total))
}

/// Makes `image` the keyframe and logs its cost; `false` (logged) if the matcher refused it,
/// which leaves no keyframe.
#[inline(never)]
fn set_keyframe(qm: &mut QuantMatcher<'_, '_>, image: &Frame<'_>, seq: u32, why: &str) -> bool {
    let mut timer = StageTimer::new();
    if let Err(e) = qm.set_keyframe_staged(image, &mut timer) {
        defmt::warn!(
            "keyframe: frame={=u32} ({=str}) could not be set: {}; the next good frame is the keyframe",
            seq,
            why,
            e
        );
        return false;
    }
    let total = timer.log(seq, "keyframe");
    defmt::info!(
        "keyframe: frame={=u32} ({=str}) insns={=u64} est_ms_480MHz={=f32}",
        seq,
        why,
        total,
        est_ms(total)
    );
    true
}

/// Records the SysTick reading at each stage boundary.
struct StageTimer {
    events: [(Stage, u64); Stage::COUNT + 2],
    n: usize,
    begin: u64,
}

impl StageTimer {
    fn new() -> Self {
        StageTimer {
            events: [(Stage::End, 0); Stage::COUNT + 2],
            n: 0,
            begin: icount::ticks(),
        }
    }

    /// Logs one line per stage and returns the instructions of the whole call.
    fn log(&self, seq: u32, what: &str) -> u64 {
        let end = self.events[..self.n].last().map_or(self.begin, |&(_, t)| t);
        for w in self.events[..self.n].windows(2) {
            let ((stage, t0), (_, t1)) = (w[0], w[1]);
            defmt::info!(
                "stage {=str} frame={=u32} {=str}: insns={=u64}",
                what,
                seq,
                stage.name(),
                insns(t1 - t0)
            );
        }
        insns(end - self.begin)
    }
}

impl StageHook for StageTimer {
    fn at(&mut self, stage: Stage) {
        if let Some(e) = self.events.get_mut(self.n) {
            *e = (stage, icount::ticks());
            self.n += 1;
        }
    }
}

fn insns(ticks: u64) -> u64 {
    icount::instructions(ticks, SYSCLK_HZ, ICOUNT_SHIFT)
}

/// Milliseconds at [`TARGET_HZ`] if one instruction took one cycle (CPI 1: an assumption; the
/// M7 is dual-issue but stalls on memory, so the real figure may be either side).
fn est_ms(insns: u64) -> f32 {
    (insns as f64 * 1000.0 / TARGET_HZ as f64) as f32
}

/// Lower medians (element `(n - 1) / 2` in ascending order) of u_a and u_e; NaN when empty.
fn medians(m: &[Match]) -> (f32, f32) {
    (
        lower_median(m, |x| x.aleatoric),
        lower_median(m, |x| x.epistemic),
    )
}

/// The lower median of `f` over `m` without scratch memory: the value with at most `k` smaller
/// and more than `k` smaller-or-equal values, `k = (n - 1) / 2`. O(n^2) comparisons: measured
/// 4.5 M instructions for 635 matches (0.2 % of the match); it saves a `[f32; N8]` buffer.
fn lower_median(m: &[Match], f: fn(&Match) -> f32) -> f32 {
    let Some(k) = m.len().checked_sub(1).map(|n| n / 2) else {
        return f32::NAN;
    };
    for c in m.iter().map(f) {
        let (mut less, mut le) = (0, 0);
        for v in m.iter().map(f) {
            less += usize::from(v.total_cmp(&c).is_lt());
            le += usize::from(v.total_cmp(&c).is_le());
        }
        if less <= k && k < le {
            return c;
        }
    }
    f32::NAN // unreachable: some value always satisfies the rank condition
}

/// Writes `OUT_DIR/frame_NNN.bin` (format: [`RESULT_MAGIC`]).
#[inline(never)]
fn write_results(dir: &str, key: u32, seq: u32, matches: &[Match]) {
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

/// FNV-1a, to name the embedded blob in the log (the host test compares it with its file).
fn fnv1a(bytes: &[u8]) -> u32 {
    bytes.iter().fold(0x811c_9dc5u32, |h, &b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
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
