//! The big buffers and where they live (memory.x): the arena in AXI SRAM, one frame buffer in
//! each of SRAM1 and SRAM2 (the DMA reaches both; DTCM, where the stack and the small statics
//! are, it does not). The sections are NOLOAD, so nothing is zeroed at reset: [`take`] enables
//! the SRAM1/SRAM2 clocks, zeroes the three buffers and hands them out once.
#![allow(unsafe_code)]

use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicBool, Ordering};
use embassy_stm32::pac;

/// 32-byte (cache-line) aligned storage: the DMA buffers need whole cache lines
/// (`sure_camera::dcmi`), the arena's regions 16-byte alignment.
#[repr(C, align(32))]
pub struct Aligned<T: ?Sized>(pub T);

/// The buffers [`take`] hands out.
pub struct Buffers<const ARENA: usize, const FRAME: usize> {
    pub arena: &'static mut [u8; ARENA],
    pub frame_a: &'static mut [u8; FRAME],
    pub frame_b: &'static mut [u8; FRAME],
}

static TAKEN: AtomicBool = AtomicBool::new(false);

macro_rules! placed {
    ($name:ident, $section:literal, $len:expr) => {
        // SAFETY (link_section): the section is NOLOAD RAM of memory.x, so the static is
        // allocated there without initial data; `MaybeUninit` says so to the compiler.
        #[link_section = $section]
        static mut $name: MaybeUninit<Aligned<[u8; $len]>> = MaybeUninit::uninit();
    };
}

placed!(ARENA, ".axisram", crate::ARENA_BYTES);
placed!(FRAME_A, ".sram1", crate::FRAME_BYTES);
placed!(FRAME_B, ".sram2", crate::FRAME_BYTES);

/// The arena and the two frame buffers, zeroed; `None` after the first call.
pub fn take() -> Option<Buffers<{ crate::ARENA_BYTES }, { crate::FRAME_BYTES }>> {
    if TAKEN.swap(true, Ordering::AcqRel) {
        return None;
    }
    // SRAM1 and SRAM2 (D2 domain) are clocked only when enabled; AXI SRAM always is.
    pac::RCC.ahb2enr().modify(|w| {
        w.set_sram1en(true);
        w.set_sram2en(true);
    });
    cortex_m::asm::dsb();
    // SAFETY: TAKEN makes this the only place that ever names the three statics, once; each
    // is zeroed through its raw pointer before a reference to it exists, so every reference
    // handed out is to initialised, exclusively owned memory for the rest of the program.
    unsafe {
        let arena = core::ptr::addr_of_mut!(ARENA);
        let a = core::ptr::addr_of_mut!(FRAME_A);
        let b = core::ptr::addr_of_mut!(FRAME_B);
        arena.write_bytes(0, 1);
        a.write_bytes(0, 1);
        b.write_bytes(0, 1);
        Some(Buffers {
            arena: &mut (*arena).assume_init_mut().0,
            frame_a: &mut (*a).assume_init_mut().0,
            frame_b: &mut (*b).assume_init_mut().0,
        })
    }
}
