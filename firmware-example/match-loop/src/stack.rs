//! Peak stack use, measured by painting: [`paint`] fills the free RAM below the current stack
//! pointer with a pattern, [`peak_bytes`] later finds how far down the stack has overwritten
//! it. Static RAM (`.data` + `.bss` + `.uninit`) is in the size report; this is the other
//! part of the RAM budget.
//!
//! cortex-m-rt places the stack at the top of RAM (`_stack_start`) growing down towards the
//! end of static RAM (`_stack_end`).
#![allow(unsafe_code)]

/// The paint pattern.
const PATTERN: u32 = 0x5AFE_C0DE;
/// Bytes left untouched below the stack pointer at [`paint`] time (the painting function's own
/// frame and the interrupt that may arrive meanwhile).
const MARGIN: usize = 256;

extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// `(end of static RAM, top of RAM)`: only the symbols' addresses, never their contents.
fn bounds() -> (usize, usize) {
    (
        core::ptr::addr_of!(_stack_end) as usize,
        core::ptr::addr_of!(_stack_start) as usize,
    )
}

/// Paints the free stack area. Call once, early, from `main`.
pub fn paint() {
    let (end, _) = bounds();
    let sp = cortex_m::register::msp::read() as usize;
    let mut addr = end;
    while addr + 4 <= sp.saturating_sub(MARGIN) {
        // SAFETY: [end, sp - MARGIN) is RAM between the statics and the live stack, owned by
        // no Rust object; it is word aligned (cortex-m-rt asserts `_stack_end % 4 == 0`).
        unsafe { core::ptr::write_volatile(addr as *mut u32, PATTERN) };
        addr += 4;
    }
}

/// Bytes of stack used at the deepest point since [`paint`] (rounded to words; at least the
/// depth at `paint` time plus [`MARGIN`]).
pub fn peak_bytes() -> usize {
    let (end, start) = bounds();
    let mut addr = end;
    // SAFETY: reads of RAM words in [end, start), all inside the RAM region.
    while addr < start && unsafe { core::ptr::read_volatile(addr as *const u32) } == PATTERN {
        addr += 4;
    }
    start - addr
}

/// Bytes between the end of static RAM and the top of RAM: the most the stack can use.
pub fn capacity_bytes() -> usize {
    let (end, start) = bounds();
    start - end
}
