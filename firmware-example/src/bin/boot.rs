//! Boot image: brings up the instruction counter, gets a QVGA frame, runs a measured region on
//! it, logs everything with defmt and exits through semihosting with the status that the host
//! test reads (0 = success).
//!
//! Command line (semihosting, `cargo run --release --bin boot -- ARGS`):
//! * no argument: a synthetic frame (`frame = (x + 2 y) mod 256`);
//! * `FILE`: a 320x240 8-bit frame read from the host file FILE;
//! * `panic`: panics on purpose, to show that failures reach the exit status.
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::debug;
use defmt_semihosting as _; // global logger: the defmt stream goes to semihosting stdout
use firmware_example::{hostfs, icount, ICOUNT_SHIFT, SYSCLK_HZ};

const WIDTH: usize = 320;
const HEIGHT: usize = 240;
const FRAME_BYTES: usize = WIDTH * HEIGHT;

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

    let frame: &'static mut [u8; FRAME_BYTES] =
        cortex_m::singleton!(: [u8; FRAME_BYTES] = [0; FRAME_BYTES]).expect("frame taken once");
    if arg.is_empty() {
        fill_synthetic(frame);
        defmt::info!("frame: {=usize}x{=usize} synthetic", WIDTH, HEIGHT);
    } else {
        match read_frame(arg, frame) {
            Ok(()) => defmt::info!(
                "frame: {=usize}x{=usize} from host file {=str}",
                WIDTH,
                HEIGHT,
                arg
            ),
            Err(e) => fail("cannot read the frame", e),
        }
    }

    // The measured region, twice: under -icount both counts must be equal.
    let (sum, t1) = icount::measure(|| frame_checksum(frame));
    let (sum2, t2) = icount::measure(|| frame_checksum(frame));
    let insns = icount::instructions(t1, SYSCLK_HZ, ICOUNT_SHIFT);
    let insns2 = icount::instructions(t2, SYSCLK_HZ, ICOUNT_SHIFT);
    defmt::info!(
        "region frame_checksum: ticks={=u64} insns={=u64} repeat_insns={=u64}",
        t1,
        insns,
        insns2
    );
    defmt::info!("result: checksum={=u32:#010x}", sum);
    if sum != sum2 {
        defmt::error!(
            "the same region gave two results: {=u32:#x} vs {=u32:#x}",
            sum,
            sum2
        );
        exit(false);
    }
    defmt::info!("done");
    exit(true)
}

/// A deterministic test frame: `(x + 2 y) mod 256`.
fn fill_synthetic(frame: &mut [u8; FRAME_BYTES]) {
    for (y, row) in frame.chunks_exact_mut(WIDTH).enumerate() {
        for (x, px) in row.iter_mut().enumerate() {
            *px = (x + 2 * y) as u8;
        }
    }
}

/// Why a frame could not be read.
#[derive(defmt::Format)]
enum FrameError {
    Path,
    Host(hostfs::Error),
    Size { bytes: usize },
}

fn read_frame(path: &str, frame: &mut [u8; FRAME_BYTES]) -> Result<(), FrameError> {
    let mut cpath = [0u8; 200];
    if path.len() >= cpath.len() {
        return Err(FrameError::Path);
    }
    cpath[..path.len()].copy_from_slice(path.as_bytes());
    let cpath = core::str::from_utf8(&cpath[..=path.len()]).map_err(|_| FrameError::Path)?;
    let mut file = hostfs::open(cpath, hostfs::mode::R_BINARY).map_err(FrameError::Host)?;
    let bytes = file.len();
    if bytes != FRAME_BYTES {
        return Err(FrameError::Size { bytes });
    }
    let read = file.read(frame);
    if read != FRAME_BYTES {
        return Err(FrameError::Size { bytes: read });
    }
    Ok(())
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
