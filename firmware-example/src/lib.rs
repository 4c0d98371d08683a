//! Board helpers for the `sure` example firmware on QEMU's `mps2-an500` (Cortex-M7).
//!
//! * [`icount`]: an exact instruction counter for a measured region. QEMU runs with
//!   `-icount shift=0` (see `qemu-run.sh`), so SysTick on the core clock advances once per
//!   40 guest instructions; the DWT cycle counter is not emulated by QEMU 7.2.
//! * [`hostfs`]: semihosting access to host files and to the command line given to QEMU,
//!   the way frames and results travel between the emulator and the host tests.
//! * [`qemu_camera`]: a `sure_camera::dma::CameraDma` that reads frames from a host file, so
//!   the firmware runs the same double-buffered capture loop as on a real camera.
//! * `stack` (re-exported from `sure_match_loop`): peak stack use by painting, the runtime
//!   half of the RAM budget.
//!
//! The binaries in `src/bin/` are the firmware images; `boot` is the one the tests run. The
//! match loop itself is the crate `sure_match_loop` (`match-loop/`), shared with the
//! STM32H743 image (`stm32h7/`).
#![no_std]
#![deny(unsafe_code)]

pub mod hostfs;
pub mod icount;
pub mod qemu_camera;
pub use sure_match_loop::stack;

/// SysTick core clock of mps2-an500 under QEMU, in Hz.
pub const SYSCLK_HZ: u64 = 25_000_000;

/// The `-icount shift=` that `qemu-run.sh` passes to QEMU (one instruction = 2^shift ns).
pub const ICOUNT_SHIFT: u32 = 0;
