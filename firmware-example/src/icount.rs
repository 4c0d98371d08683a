//! Instruction counting with QEMU `-icount` and SysTick.
//!
//! With `-icount shift=S,align=off,sleep=off` every guest instruction advances virtual time by
//! 2^S ns and SysTick (clock source = core) counts that time at the board clock, so
//! `instructions = ticks * 1e9 / (sysclk_hz * 2^S)`. At shift 0 on mps2-an500 one tick is
//! 40 instructions. The counts are identical run to run. They count instructions, not cycles,
//! and a semihosting call inside a region counts as its single `BKPT`.
//!
//! Call sequence: [`start`] once, forward the SysTick exception to [`on_systick`], then
//! [`measure`] (or two [`ticks`] readings) around the region.

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::{syst::SystClkSource, SYST};

/// SysTick reload value: the full 24-bit counter.
const RELOAD: u32 = 0x00FF_FFFF;

/// Number of SysTick wrap-arounds (2^24 ticks each) since [`start`].
static WRAPS: AtomicU32 = AtomicU32::new(0);

/// Counts one wrap-around; call it from the `#[exception] fn SysTick()` handler.
pub fn on_systick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Starts SysTick as a free-running 24-bit down counter on the core clock, with its
/// wrap-around interrupt enabled.
pub fn start(syst: &mut SYST) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
    // The first reload from CVR = 0 raises no exception; wait until it has happened so the
    // first reading is not 2^24 ticks too high.
    while SYST::get_current() == 0 {}
}

/// Ticks since [`start`] (64-bit, wrap-arounds included).
#[inline(always)]
pub fn ticks() -> u64 {
    loop {
        let wraps_before = WRAPS.load(Ordering::SeqCst);
        let current = SYST::get_current();
        let wraps_after = WRAPS.load(Ordering::SeqCst);
        if wraps_before == wraps_after {
            return (u64::from(wraps_before) << 24) + u64::from(RELOAD - current);
        }
    }
}

/// Converts SysTick ticks to guest instructions.
pub const fn instructions(ticks: u64, sysclk_hz: u64, shift: u32) -> u64 {
    ticks * 1_000_000_000 / (sysclk_hz << shift)
}

/// Runs `f` and returns its result with the SysTick ticks that it took.
#[inline(always)]
pub fn measure<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ticks();
    let result = core::hint::black_box(f());
    let after = ticks();
    (result, after - before)
}
