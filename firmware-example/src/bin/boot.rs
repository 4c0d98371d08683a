//! Boot image: brings up the instruction counter, gets a QVGA frame, runs a measured region on
//! it, logs everything with defmt and exits through semihosting with the status that the host
//! test reads (0 = success).
//!
//! Command line (semihosting, `cargo run --release --bin boot -- ARGS`):
//! * no argument: one synthetic frame (`frame = (x + 2 y) mod 256`);
//! * `FILE`: the 320x240 8-bit frames stored back to back in the host file FILE, captured
//!   through the double-buffered `sure_camera::dma::Capture` over the QEMU camera;
//! * `panic`: panics on purpose, to show that failures reach the exit status.
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::debug;
use defmt_semihosting as _; // global logger: the defmt stream goes to semihosting stdout
use firmware_example::qemu_camera::{self, QemuCamera, SpinDelay};
use firmware_example::{hostfs, icount, ICOUNT_SHIFT, SYSCLK_HZ};
use sure_camera::dma::{self, Capture};

const WIDTH: usize = 320;
const HEIGHT: usize = 240;
const FRAME_BYTES: usize = WIDTH * HEIGHT;
/// Longest wait for one frame from the camera.
const FRAME_TIMEOUT_US: u32 = 100_000;

#[exception]
fn SysTick() {
    icount::on_systick();
}

#[entry]
fn main() -> ! {
    let mut core = cortex_m::Peripherals::take().expect("core peripherals are taken once");
    icount::start(&mut core.SYST);
    defmt::info!(
        "boot: firmware-example {=str} on mps2-an500 (Cortex-M7), icount shift {=u32}",
        env!("CARGO_PKG_VERSION"),
        ICOUNT_SHIFT
    );

    let mut args_buf = [0u8; 256];
    let args = hostfs::cmdline(&mut args_buf).unwrap_or("");
    let arg = args.split(' ').nth(1).unwrap_or("");
    if arg == "panic" {
        defmt::panic!("panic requested on the command line");
    }

    // The two frame buffers (static, so the size report sees them and DMA may own them).
    let a = cortex_m::singleton!(: [u8; FRAME_BYTES] = [0; FRAME_BYTES]).expect("taken once");
    let b = cortex_m::singleton!(: [u8; FRAME_BYTES] = [0; FRAME_BYTES]).expect("taken once");
    if arg.is_empty() {
        fill_synthetic(a);
        defmt::info!("frame: {=usize}x{=usize} synthetic", WIDTH, HEIGHT);
        measure_frame(0, a);
    } else {
        stream(arg, [a, b]);
    }
    defmt::info!("done");
    exit(true)
}

/// Measures the region on one frame and logs its result and instruction count. The region
/// runs twice: under -icount both counts agree to one SysTick tick (40 instructions).
fn measure_frame(seq: u32, frame: &[u8]) {
    let (sum, t1) = measured_checksum(frame);
    let (sum2, t2) = measured_checksum(frame);
    let insns = icount::instructions(t1, SYSCLK_HZ, ICOUNT_SHIFT);
    let insns2 = icount::instructions(t2, SYSCLK_HZ, ICOUNT_SHIFT);
    defmt::info!(
        "region frame_checksum: frame={=u32} ticks={=u64} insns={=u64} repeat_insns={=u64}",
        seq,
        t1,
        insns,
        insns2
    );
    defmt::info!("result: frame={=u32} checksum={=u32:#010x}", seq, sum);
    if sum != sum2 {
        defmt::error!(
            "the same region gave two results: {=u32:#x} vs {=u32:#x}",
            sum,
            sum2
        );
        exit(false);
    }
}

/// Captures every frame of the host file `path` through the two DMA buffers.
fn stream(path: &str, bufs: [&'static mut [u8; FRAME_BYTES]; 2]) {
    let mut cpath = [0u8; 200];
    let Some(cpath) = nul_terminated(path, &mut cpath) else {
        fail("frame file path too long", path.len())
    };
    let camera = match QemuCamera::open(cpath, FRAME_BYTES) {
        Ok(c) => c,
        Err(e) => fail("cannot open the frame file", e),
    };
    let in_file = camera.frames_in_file();
    defmt::info!(
        "camera: {=usize}x{=usize} frames from host file {=str} ({=usize} whole frames)",
        WIDTH,
        HEIGHT,
        path,
        in_file
    );
    let mut capture: Capture<QemuCamera, 2> = match Capture::new(camera, bufs.map(|b| &mut b[..])) {
        Ok(c) => c,
        Err(e) => fail("cannot start the capture", e),
    };
    let mut delay = SpinDelay;
    let mut frames = 0u32;
    loop {
        match capture.next_frame(&mut delay, FRAME_TIMEOUT_US) {
            Ok(frame) => {
                measure_frame(frame.seq(), frame.pixels());
                frames += 1;
                if let Err(e) = capture.release(frame) {
                    fail("cannot release a frame", e);
                }
            }
            Err(dma::Error::Dma(qemu_camera::Error::EndOfStream)) if frames > 0 => break,
            Err(e) => fail("capture failed", e),
        }
    }
    defmt::info!("stream: {=u32} frames", frames);
}

fn nul_terminated<'a>(s: &str, buf: &'a mut [u8]) -> Option<&'a str> {
    if s.len() >= buf.len() {
        return None;
    }
    buf[..s.len()].copy_from_slice(s.as_bytes());
    buf[s.len()] = 0;
    core::str::from_utf8(&buf[..=s.len()]).ok()
}

/// A deterministic test frame: `(x + 2 y) mod 256`.
fn fill_synthetic(frame: &mut [u8; FRAME_BYTES]) {
    for (y, row) in frame.chunks_exact_mut(WIDTH).enumerate() {
        for (x, px) in row.iter_mut().enumerate() {
            *px = (x + 2 * y) as u8;
        }
    }
}

/// The measured region, as one out-of-line function so that both measurements run the same
/// machine code.
#[inline(never)]
fn measured_checksum(frame: &[u8]) -> (u32, u64) {
    icount::measure(|| frame_checksum(frame))
}

/// FNV-1a over the frame bytes.
fn frame_checksum(frame: &[u8]) -> u32 {
    frame.iter().fold(0x811c_9dc5u32, |h, &b| {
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
