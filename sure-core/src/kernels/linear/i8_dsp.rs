//! Cortex-M DSP-extension twin of `dot4_i8_portable` in `i8_fast.rs` (compiled only for
//! `target_arch = "arm"` with `target_feature = "dsp"`, e.g. thumbv7em; checked against the
//! host by the QEMU bit-identity test `tests/firmware_match.rs`).
//!
//! Four int8 values are one 32-bit load; `SXTB16` sign-extends bytes 0 and 2 (and, rotated by
//! 8, bytes 1 and 3) into two 16-bit lanes; `SMLAD` adds both lane products to an int32
//! accumulator. Lanes pair the same byte positions of `a` and `b`, so the sum is the exact dot.

// The named SIMD module where STYLE.md allows `unsafe`: three register-only `asm!` wrappers
// and one register-blocked dot product that reads its slices through pointers, each with its
// SAFETY note.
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

/// `<a, b_k>` for four rows; `a.len()` a multiple of 4. Blocks of 32 bytes go through
/// [`dot4_block32`] (one `asm!` block: the accumulators stay in registers) when rows 2 and 3
/// lie at the same distance from rows 0 and 1 (the callers' rows are consecutive in one
/// buffer); the rest through the per-word loop.
#[inline(always)]
pub(super) fn dot4_dsp(a: &[i8], b: [&[i8]; 4]) -> [i32; 4] {
    let d = a.len();
    let (b0, b1, b2, b3) = (&b[0][..d], &b[1][..d], &b[2][..d], &b[3][..d]);
    let mut s = [0i32; 4];
    let mut done = 0;
    // Exposed, so that the asm block may read rows 2 and 3 through rows 0 and 1 plus `dd`.
    let (p0, p1) = (
        b0.as_ptr().expose_provenance(),
        b1.as_ptr().expose_provenance(),
    );
    let (p2, p3) = (
        b2.as_ptr().expose_provenance(),
        b3.as_ptr().expose_provenance(),
    );
    let dd = p2.wrapping_sub(p0);
    if d >= 32 && p3.wrapping_sub(p1) == dd {
        while done + 32 <= d {
            let r = done..done + 32;
            s = dot4_block32(
                &a[r.clone()],
                &b0[r.clone()],
                &b1[r.clone()],
                &b2[r.clone()],
                &b3[r],
                dd,
                s,
            );
            done += 32;
        }
    }
    for (k, ak) in a[done..].chunks_exact(4).enumerate() {
        let w = word(ak);
        let (ae, ao) = (sxtb16(w), sxtb16_ror8(w));
        let at = done + 4 * k;
        for (sv, bj) in s.iter_mut().zip([b0, b1, b2, b3]) {
            let v = word(&bj[at..at + 4]);
            *sv = smlad(ao, sxtb16_ror8(v), smlad(ae, sxtb16(v), *sv));
        }
    }
    s
}

/// One step of [`dot4_block32`]: four bytes of `a` against four bytes of each row (rows 2 and
/// 3 at `dd` past rows 0 and 1); `pa`, `p0`, `p1` move on by 4.
macro_rules! dot4_step {
    () => {
        concat!(
            "ldr {w}, [{pa}], #4\n",
            "sxtb16 {ae}, {w}\n",
            "sxtb16 {ao}, {w}, ror #8\n",
            "ldr {w}, [{p0}, {dd}]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {s2}, {ae}, {t}, {s2}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {s2}, {ao}, {w}, {s2}\n",
            "ldr {w}, [{p1}, {dd}]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {s3}, {ae}, {t}, {s3}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {s3}, {ao}, {w}, {s3}\n",
            "ldr {w}, [{p0}], #4\n",
            "sxtb16 {t}, {w}\n",
            "smlad {s0}, {ae}, {t}, {s0}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {s0}, {ao}, {w}, {s0}\n",
            "ldr {w}, [{p1}], #4\n",
            "sxtb16 {t}, {w}\n",
            "smlad {s1}, {ae}, {t}, {s1}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {s1}, {ao}, {w}, {s1}\n",
        )
    };
}

/// `s + <a, b_k>` over 32 bytes, register-blocked: 8 steps of 23 instructions for 16
/// multiply-accumulates (1.44 instructions per MAC; the compiled per-word loop spilled its
/// accumulators and took 41). Rows 2 and 3 are read at `dd` bytes past rows 0 and 1, which
/// the caller checked (`b2 = b0 + dd`, `b3 = b1 + dd`, as addresses).
#[inline(never)]
fn dot4_block32(
    a: &[i8],
    b0: &[i8],
    b1: &[i8],
    b2: &[i8],
    b3: &[i8],
    dd: usize,
    s: [i32; 4],
) -> [i32; 4] {
    let (a, b0, b1) = (&a[..32], &b0[..32], &b1[..32]);
    // Rows 2 and 3 are read by address (`b0 + dd`, `b1 + dd`); the slices prove their length.
    let (_, _) = (&b2[..32], &b3[..32]);
    let [mut s0, mut s1, mut s2, mut s3] = s;
    // SAFETY: the block reads 32 bytes from each of `a`, `b0`, `b1` (post-incremented
    // pointers, the slices are 32 long) and from `b0 + dd`, `b1 + dd`, which are `b2` and `b3`
    // (the caller compared the addresses; both are 32-byte slices, and their provenance was
    // exposed). It writes only its register operands (`readonly`, no stack), and SMLAD's Q
    // flag cannot be set: 32 products of int8 values stay far below 2^31.
    unsafe {
        asm!(
            dot4_step!(),
            dot4_step!(),
            dot4_step!(),
            dot4_step!(),
            dot4_step!(),
            dot4_step!(),
            dot4_step!(),
            dot4_step!(),
            pa = inout(reg) a.as_ptr() => _,
            p0 = inout(reg) b0.as_ptr() => _,
            p1 = inout(reg) b1.as_ptr() => _,
            dd = in(reg) dd,
            s0 = inout(reg) s0,
            s1 = inout(reg) s1,
            s2 = inout(reg) s2,
            s3 = inout(reg) s3,
            w = out(reg) _,
            t = out(reg) _,
            ae = out(reg) _,
            ao = out(reg) _,
            options(readonly, nostack),
        );
    }
    [s0, s1, s2, s3]
}
