//! Cortex-M DSP-extension twin of `dot4_i8_portable` in `i8_fast.rs` (compiled only for
//! `target_arch = "arm"` with `target_feature = "dsp"`, e.g. thumbv7em; checked against the
//! host by the QEMU bit-identity test `tests/firmware_match.rs`).
//!
//! Four int8 values are one 32-bit load; `SXTB16` sign-extends bytes 0 and 2 (and, rotated by
//! 8, bytes 1 and 3) into two 16-bit lanes; `SMLAD` adds both lane products to an int32
//! accumulator. Lanes pair the same byte positions of `a` and `b`, so the sum is the exact dot.

// The named SIMD module where STYLE.md allows `unsafe`: three register-only `asm!` wrappers,
// each with its SAFETY note; nothing here touches memory through a pointer.
#![allow(unsafe_code)]

use core::arch::asm;

#[inline(always)]
fn sxtb16(x: u32) -> u32 {
    let r: u32;
    // SAFETY: a register-only instruction of the DSP extension (cfg-gated on it).
    unsafe { asm!("sxtb16 {0}, {1}", out(reg) r, in(reg) x, options(pure, nomem, nostack)) };
    r
}

#[inline(always)]
fn sxtb16_ror8(x: u32) -> u32 {
    let r: u32;
    // SAFETY: as `sxtb16`.
    unsafe {
        asm!("sxtb16 {0}, {1}, ror #8", out(reg) r, in(reg) x, options(pure, nomem, nostack))
    };
    r
}

#[inline(always)]
fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let r: i32;
    // SAFETY: as `sxtb16`; SMLAD only sets the Q flag on an overflow that int8 dots of fewer
    // than 2^16 terms cannot reach.
    unsafe {
        asm!("smlad {0}, {1}, {2}, {3}", out(reg) r, in(reg) a, in(reg) b, in(reg) acc,
             options(pure, nomem, nostack))
    };
    r
}

#[inline(always)]
fn word(x: &[i8]) -> u32 {
    u32::from_le_bytes([x[0] as u8, x[1] as u8, x[2] as u8, x[3] as u8])
}

/// `<a, b_k>` for four rows; `a.len()` a multiple of 4.
#[inline(always)]
pub(super) fn dot4_dsp(a: &[i8], b: [&[i8]; 4]) -> [i32; 4] {
    let d = a.len();
    let (b0, b1, b2, b3) = (&b[0][..d], &b[1][..d], &b[2][..d], &b[3][..d]);
    let mut s = [0i32; 4];
    for (k, ak) in a.chunks_exact(4).enumerate() {
        let w = word(ak);
        let (ae, ao) = (sxtb16(w), sxtb16_ror8(w));
        for (sv, bj) in s.iter_mut().zip([b0, b1, b2, b3]) {
            let v = word(&bj[4 * k..4 * k + 4]);
            *sv = smlad(ao, sxtb16_ror8(v), smlad(ae, sxtb16(v), *sv));
        }
    }
    s
}
