//! Cycle counts from the DWT: the real cost per stage that QEMU cannot give (it counts
//! instructions). The 32-bit counter wraps every 8.9 s at 480 MHz; [`Dwt`] extends it to 64
//! bits at each reading, which is exact as long as two readings are less than one wrap apart
//! (the loop reads it at every stage boundary; the longest stage is well under a second).

use core::cell::Cell;
use cortex_m::peripheral::{DCB, DWT};
use sure_match_loop::Clock;

/// The DWT cycle counter, started by [`Dwt::start`].
pub struct Dwt {
    last: Cell<u32>,
    high: Cell<u64>,
}

impl Dwt {
    /// Enables tracing and the cycle counter.
    pub fn start(dcb: &mut DCB, dwt: &mut DWT) -> Self {
        dcb.enable_trace();
        // The Cortex-M7's DWT is locked after reset (lock access register).
        DWT::unlock();
        dwt.enable_cycle_counter();
        Dwt {
            last: Cell::new(DWT::cycle_count()),
            high: Cell::new(0),
        }
    }
}

impl Clock for Dwt {
    const UNIT: &'static str = "cycles";

    fn now(&self) -> u64 {
        let c = DWT::cycle_count();
        if c < self.last.get() {
            self.high.set(self.high.get() + (1 << 32));
        }
        self.last.set(c);
        self.high.get() + u64::from(c)
    }

    fn counts(&self, ticks: u64) -> u64 {
        ticks
    }
}

/// A busy-wait delay at the core clock (the DWT keeps counting; SysTick is not used).
pub struct CycleDelay {
    pub hz: u32,
}

impl embedded_hal::delay::DelayNs for CycleDelay {
    fn delay_ns(&mut self, ns: u32) {
        let cycles = u64::from(ns) * u64::from(self.hz) / 1_000_000_000;
        cortex_m::asm::delay(cycles.clamp(1, u64::from(u32::MAX)) as u32);
    }
}
