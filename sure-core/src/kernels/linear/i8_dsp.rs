//! Cortex-M DSP-extension twin of `dot4_i8_portable` in `i8_fast.rs` (compiled only for
//! `target_arch = "arm"` with `target_feature = "dsp"`, e.g. thumbv7em; checked against the
//! host by the QEMU bit-identity test `tests/firmware_match.rs`).
//!
//! Four int8 values are one 32-bit load; `SXTB16` sign-extends bytes 0 and 2 (and, rotated by
//! 8, bytes 1 and 3) into two 16-bit lanes; `SMLAD` adds both lane products to an int32
//! accumulator. Lanes pair the same byte positions of `a` and `b`, so the sum is the exact dot.

// The named SIMD module where STYLE.md allows `unsafe`: register-only `asm!` wrappers, the
// register-blocked dot products and rows of S that read their slices through pointers (one of
// them with its own stack frame), and the `MaybeUninit` buffers of unpacked weights, each with
// its SAFETY note.
#![allow(unsafe_code)]

use core::arch::asm;
use core::mem::MaybeUninit;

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

/// `max(v saturated to -128..=127, lo)` for `lo` in -128..=127: `v.clamp(lo, 127)` by `SSAT #8`
/// and one compare, where the clamp compiles to two compares and two conditional moves.
#[inline(always)]
pub(crate) fn sat_from(v: i32, lo: i32) -> i8 {
    let r: i32;
    // SAFETY: as `sxtb16` (SSAT only sets the Q flag, which nothing here reads).
    unsafe { asm!("ssat {0}, #8, {1}", out(reg) r, in(reg) v, options(pure, nomem, nostack)) };
    r.max(lo) as i8
}

/// `v` saturated to -128..=127 by `SSAT #8`.
#[inline(always)]
pub(crate) fn ssat8(v: i32) -> i8 {
    let r: i32;
    // SAFETY: as `sxtb16` (SSAT only sets the Q flag, which nothing here reads).
    unsafe { asm!("ssat {0}, #8, {1}", out(reg) r, in(reg) v, options(pure, nomem, nostack)) };
    r as i8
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

/// One row word against the unpacked halves of four bytes of `a`, `{ae}` (bytes 0 and 2) and
/// `{ao}` (bytes 1 and 3): the word loaded by `ldr {w}, <address>` (`[{base}, #offset]`, or
/// the address written out after `raw`), then two `SMLAD` into the sum `{$s}` (`first`: the
/// first as an `SMUAD`, which starts the sum). Five instructions; `{t}` is scratch.
macro_rules! row_word {
    ($base:literal, $off:literal, $s:literal) => {
        row_word!(raw concat!("[{", $base, "}, #", $off, "]"), $s)
    };
    (first $base:literal, $off:literal, $s:literal) => {
        concat!(
            "ldr {w}, [{", $base, "}, #", $off, "]\n",
            "sxtb16 {t}, {w}\n",
            "smuad {", $s, "}, {ae}, {t}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {", $s, "}, {ao}, {w}, {", $s, "}\n",
        )
    };
    (raw $addr:expr, $s:literal) => {
        concat!(
            "ldr {w}, ", $addr, "\n",
            "sxtb16 {t}, {w}\n",
            "smlad {", $s, "}, {ae}, {t}, {", $s, "}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {", $s, "}, {ao}, {w}, {", $s, "}\n",
        )
    };
}

/// Four bytes of `a` loaded by `ldr {w}, <address>` and unpacked into `{ae}`, `{ao}`.
macro_rules! a_word {
    ($addr:expr) => {
        concat!(
            "ldr {w}, ",
            $addr,
            "\n",
            "sxtb16 {ae}, {w}\n",
            "sxtb16 {ao}, {w}, ror #8\n"
        )
    };
}

/// One step of [`dot4_block32`]: four bytes of `a` against four bytes of each row (rows 2 and
/// 3 at `dd` past rows 0 and 1); `pa`, `p0`, `p1` move on by 4.
macro_rules! dot4_step {
    () => {
        concat!(
            a_word!("[{pa}], #4"),
            row_word!(raw "[{p0}, {dd}]", "s2"),
            row_word!(raw "[{p1}, {dd}]", "s3"),
            row_word!(raw "[{p0}], #4", "s0"),
            row_word!(raw "[{p1}], #4", "s1"),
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

/// One step of the immediate-offset blocks: four bytes of `a` at `[pa, #$a]` against four bytes
/// of each of the four rows at `[pb, #$r0]` .. `[pb, #$r3]` (literals), 23 instructions for 16
/// multiply-accumulates into `s0` .. `s3`.
macro_rules! imm_step {
    ($a:literal, $r0:literal, $r1:literal, $r2:literal, $r3:literal) => {
        concat!(
            a_word!(concat!("[{pa}, #", $a, "]")),
            row_word!("pb", $r0, "s0"),
            row_word!("pb", $r1, "s1"),
            row_word!("pb", $r2, "s2"),
            row_word!("pb", $r3, "s3"),
        )
    };
}

/// The four sums of an immediate-offset block: the `imm_step!`s given, over `$a` (`pa`) and
/// `$b` (`pb`), every address an immediate offset of the two base registers. Expands to an
/// `asm!` block: the caller's `unsafe` and SAFETY note cover what its steps read.
macro_rules! imm_block {
    ($a:expr, $b:expr, $($step:expr),+ $(,)?) => {{
        let (mut s0, mut s1, mut s2, mut s3) = (0i32, 0i32, 0i32, 0i32);
        asm!(
            $($step),+,
            pa = in(reg) $a.as_ptr(),
            pb = in(reg) $b.as_ptr(),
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
        [s0, s1, s2, s3]
    }};
}

// `dot4_rows32` and `dot4_rows64`: `<a, b_r>` for the four consecutive rows
// `b_r = b[r D..(r + 1) D]`, register-blocked with every address an immediate offset of two
// base registers (no pointer updates): per four bytes of `a`, 23 instructions for 16
// multiply-accumulates, out of line (inlined at every call site they saved 5.4 M instructions
// per pair for 10.8 KB of flash), with fewer moves than `dot4_block32` and its slicing.

/// The four dots for `D = 32`.
#[inline(never)]
pub(super) fn dot4_rows32(a: &[i8; 32], b: &[i8; 128]) -> [i32; 4] {
    // SAFETY: the block reads bytes 0..32 of `a` and 0..128 of `b` (the arrays' lengths;
    // every offset below is a literal under them), writes only its register operands
    // (`readonly`, no stack), and SMLAD's Q flag cannot be set: 32 products of int8 values
    // stay far below 2^31.
    unsafe {
        imm_block!(
            a,
            b,
            imm_step!(0, 0, 32, 64, 96),
            imm_step!(4, 4, 36, 68, 100),
            imm_step!(8, 8, 40, 72, 104),
            imm_step!(12, 12, 44, 76, 108),
            imm_step!(16, 16, 48, 80, 112),
            imm_step!(20, 20, 52, 84, 116),
            imm_step!(24, 24, 56, 88, 120),
            imm_step!(28, 28, 60, 92, 124),
        )
    }
}

/// The four dots for `D = 64`.
#[inline(never)]
pub(super) fn dot4_rows64(a: &[i8; 64], b: &[i8; 256]) -> [i32; 4] {
    // SAFETY: as `dot4_rows32`, over bytes 0..64 of `a` and 0..256 of `b`: 64 products of
    // int8 values stay far below 2^31.
    unsafe {
        imm_block!(
            a,
            b,
            imm_step!(0, 0, 64, 128, 192),
            imm_step!(4, 4, 68, 132, 196),
            imm_step!(8, 8, 72, 136, 200),
            imm_step!(12, 12, 76, 140, 204),
            imm_step!(16, 16, 80, 144, 208),
            imm_step!(20, 20, 84, 148, 212),
            imm_step!(24, 24, 88, 152, 216),
            imm_step!(28, 28, 92, 156, 220),
            imm_step!(32, 32, 96, 160, 224),
            imm_step!(36, 36, 100, 164, 228),
            imm_step!(40, 40, 104, 168, 232),
            imm_step!(44, 44, 108, 172, 236),
            imm_step!(48, 48, 112, 176, 240),
            imm_step!(52, 52, 116, 180, 244),
            imm_step!(56, 56, 120, 184, 248),
            imm_step!(60, 60, 124, 188, 252),
        )
    }
}

/// [`imm_step!`] with `a` already unpacked ([`unpack_sxtb16`]): its two halfword pairs for four
/// bytes at `[pa, #$a]` by one `LDRD`, 21 instructions for 16 multiply-accumulates.
macro_rules! pre_step {
    ($a:literal, $r0:literal, $r1:literal, $r2:literal, $r3:literal) => {
        concat!(
            "ldrd {ae}, {ao}, [{pa}, #",
            $a,
            "]\n",
            row_word!("pb", $r0, "s0"),
            row_word!("pb", $r1, "s1"),
            row_word!("pb", $r2, "s2"),
            row_word!("pb", $r3, "s3"),
        )
    };
}

/// [`pre_step!`] for the first step of a sum: its first multiply an `SMUAD`.
macro_rules! pre_step_first {
    ($a:literal, $r0:literal, $r1:literal, $r2:literal, $r3:literal) => {
        concat!(
            "ldrd {ae}, {ao}, [{pa}, #", $a, "]\n",
            row_word!(first "pb", $r0, "s0"),
            row_word!(first "pb", $r1, "s1"),
            row_word!(first "pb", $r2, "s2"),
            row_word!(first "pb", $r3, "s3"),
        )
    };
}

/// The 32 bytes of `a` as `SXTB16` gives them, per word `k`: `[k 2]` the sign-extended bytes 0
/// and 2 (`SXTB16 w`), `[k 2 + 1]` bytes 1 and 3 (`SXTB16 w, ror #8`), each pair as two
/// halfwords (low, high).
#[inline(always)]
fn unpack_sxtb16(a: &[i8; 32]) -> [u32; 16] {
    let mut out = [0u32; 16];
    let half = |v: i8| v as i16 as u16 as u32;
    for k in 0..8 {
        let w = &a[4 * k..4 * k + 4];
        out[2 * k] = half(w[0]) | half(w[2]) << 16;
        out[2 * k + 1] = half(w[1]) | half(w[3]) << 16;
    }
    out
}

/// `<a, b_r>` for the four rows `b_r = b[64 r..64 r + 32]` (32 columns of rows 64 apart: one
/// half of the attention MLP's first layer, whose rows are `2 d` = 64 wide), the immediate-offset
/// block of [`dot4_rows32`] with the rows' offsets of [`dot4_rows64`].
#[inline(never)]
pub(super) fn dot4_rows32_s64(a: &[i8; 32], b: &[i8; 224]) -> [i32; 4] {
    // SAFETY: the block reads bytes 0..32 of `a` and bytes 64 r..64 r + 32 (r < 4) of `b`, all
    // below 224 (the arrays' lengths; every offset is a literal under them), writes only its
    // register operands (`readonly`, no stack), and SMLAD's Q flag cannot be set: 32 products
    // of int8 values stay far below 2^31.
    unsafe {
        imm_block!(
            a,
            b,
            imm_step!(0, 0, 64, 128, 192),
            imm_step!(4, 4, 68, 132, 196),
            imm_step!(8, 8, 72, 136, 200),
            imm_step!(12, 12, 76, 140, 204),
            imm_step!(16, 16, 80, 144, 208),
            imm_step!(20, 20, 84, 148, 212),
            imm_step!(24, 24, 88, 152, 216),
            imm_step!(28, 28, 92, 156, 220),
        )
    }
}

/// `out[j] = <a, b_j>` for the `4 n` consecutive rows `b_j = b[32 j..32 (j + 1)]`, `n >= 1`:
/// the loop of [`dot4_rows32`]'s block inside one `asm!` block (the rows of S), four sums
/// stored per pass with post-increment, the first multiply of each sum an `SMUAD` (no
/// zeroing).
///
/// `a` is unpacked once per row ([`unpack_sxtb16`]) and read by `LDRD`, so a pass is 175
/// instructions for 128 multiply-accumulates where unpacking it in every pass took 191.
#[inline(never)]
pub(super) fn dot_rows32_x4(a: &[i8; 32], b: &[i8], out: &mut [i32]) {
    let n = out.len() / 4;
    if n == 0 {
        return;
    }
    let b = &b[..n * 128];
    let out = &mut out[..n * 4];
    let a = unpack_sxtb16(a);
    // SAFETY: each pass reads words 0..16 of the unpacked `a` (64 bytes, 4-byte aligned, as
    // `LDRD` needs) and bytes 0..128 of `b` past `pb`, which moves on by 128 for `n` passes (`b`
    // holds `128 n` bytes), and writes four i32 through `out`, which moves on by 16 for `n`
    // passes (`out` holds `4 n`, borrowed exclusively); no stack. SMLAD's Q flag cannot be
    // set: 32 products of int8 values stay far below 2^31. The loop runs `n >= 1` times
    // (checked above).
    unsafe {
        asm!(
            "2:",
            pre_step_first!(0, 0, 32, 64, 96),
            pre_step!(8, 4, 36, 68, 100),
            pre_step!(16, 8, 40, 72, 104),
            pre_step!(24, 12, 44, 76, 108),
            pre_step!(32, 16, 48, 80, 112),
            pre_step!(40, 20, 52, 84, 116),
            pre_step!(48, 24, 56, 88, 120),
            pre_step!(56, 28, 60, 92, 124),
            "str {s0}, [{out}], #4",
            "str {s1}, [{out}], #4",
            "str {s2}, [{out}], #4",
            "str {s3}, [{out}], #4",
            "add {pb}, {pb}, #128",
            "subs {n}, {n}, #1",
            "bne 2b",
            pa = in(reg) a.as_ptr(),
            pb = inout(reg) b.as_ptr() => _,
            out = inout(reg) out.as_mut_ptr() => _,
            n = inout(reg) n => _,
            s0 = out(reg) _,
            s1 = out(reg) _,
            s2 = out(reg) _,
            s3 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            ae = out(reg) _,
            ao = out(reg) _,
            options(nostack),
        );
    }
}

/// One word of the two rows of A for [`dot_rows32_2x2`]'s frame: the word at byte `$src` of
/// `a` (pointer `{ae1}`) unpacked by `SXTB16` into `[sp + $dst]` (bytes 0 and 2) and
/// `[sp + $dst + 4]` (bytes 1 and 3), the layout of [`unpack_sxtb16`].
macro_rules! unpack_pair {
    ($src:literal, $dst:literal) => {
        concat!(
            "ldr {w}, [{ae1}, #",
            $src,
            "]\n",
            "sxtb16 {t}, {w}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "strd {t}, {w}, [sp, #",
            $dst,
            "]\n",
        )
    };
}

/// Four bytes of [`dot_rows32_2x2`]'s pass: the unpacked words of rows 0 and 1 of A from
/// `[sp + $a0]` and `[sp + $a1]`, the word of B rows `j` and `j + 1` at `[pb + $b0]` and
/// `[pb + $b1]`, each unpacked once for both rows of A; `$first` is `"smuad"` for the first
/// four bytes of a sum (no accumulator to zero) and `"smlad"` after.
macro_rules! pair_step {
    ("smuad", $a0:literal, $a1:literal, $b0:literal, $b1:literal) => {
        pair_step!(@ "smuad {s00}, {ae0}, {t}\n", "smuad {s10}, {ae1}, {t}\n",
                   "smuad {s01}, {ae0}, {t}\n", "smuad {s11}, {ae1}, {t}\n", $a0, $a1, $b0, $b1)
    };
    ("smlad", $a0:literal, $a1:literal, $b0:literal, $b1:literal) => {
        pair_step!(@ "smlad {s00}, {ae0}, {t}, {s00}\n", "smlad {s10}, {ae1}, {t}, {s10}\n",
                   "smlad {s01}, {ae0}, {t}, {s01}\n", "smlad {s11}, {ae1}, {t}, {s11}\n",
                   $a0, $a1, $b0, $b1)
    };
    (@ $m00:literal, $m10:literal, $m01:literal, $m11:literal,
     $a0:literal, $a1:literal, $b0:literal, $b1:literal) => {
        concat!(
            "ldrd {ae0}, {ao0}, [sp, #", $a0, "]\n",
            "ldrd {ae1}, {ao1}, [sp, #", $a1, "]\n",
            "ldr {w}, [{pb}, #", $b0, "]\n",
            "sxtb16 {t}, {w}\n",
            $m00,
            $m10,
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {s00}, {ao0}, {w}, {s00}\n",
            "smlad {s10}, {ao1}, {w}, {s10}\n",
            "ldr {w}, [{pb}, #", $b1, "]\n",
            "sxtb16 {t}, {w}\n",
            $m01,
            $m11,
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {s01}, {ao0}, {w}, {s01}\n",
            "smlad {s11}, {ao1}, {w}, {s11}\n",
        )
    };
}

/// The four rows' part of a 4-byte step: per row one `LDRD` of its unpacked weights and two
/// `SMLAD` with the input's unpacked halves `{xe}` (bytes 0 and 2) and `{xo}` (bytes 1 and 3).
macro_rules! rows4_step {
    () => {
        concat!(
            "ldrd {we}, {wo}, [{pw}], #8\n",
            "smlad {s0}, {xe}, {we}, {s0}\n",
            "smlad {s0}, {xo}, {wo}, {s0}\n",
            "ldrd {we}, {wo}, [{pw}], #8\n",
            "smlad {s1}, {xe}, {we}, {s1}\n",
            "smlad {s1}, {xo}, {wo}, {s1}\n",
            "ldrd {we}, {wo}, [{pw}], #8\n",
            "smlad {s2}, {xe}, {we}, {s2}\n",
            "smlad {s2}, {xo}, {wo}, {s2}\n",
            "ldrd {we}, {wo}, [{pw}], #8\n",
            "smlad {s3}, {xe}, {we}, {s3}\n",
            "smlad {s3}, {xo}, {wo}, {s3}\n",
        )
    };
}

/// Four bytes of [`dot4_patch_unpacked`]: one word of the patch unpacked by `SXTB16`, then
/// [`rows4_step`].
macro_rules! unpacked_step {
    () => {
        concat!(
            "ldr {xo}, [{pa}], #4\n",
            "sxtb16 {xe}, {xo}\n",
            "sxtb16 {xo}, {xo}, ror #8\n",
            rows4_step!(),
        )
    };
}

/// Four bytes of [`dot4_both_unpacked`]: the two unpacked words of the input by one `LDRD`,
/// then [`rows4_step`].
macro_rules! both_step {
    () => {
        concat!("ldrd {xe}, {xo}, [{pa}], #8\n", rows4_step!())
    };
}

/// The four sums of `n >= 1` passes of two `$step`s (8 input bytes each) from the input at
/// `$pa` and the unpacked rows at `$pw`: the loop of [`dot4_patch_unpacked`] and
/// [`dot4_both_unpacked`]. Expands to an `asm!` block: the caller's `unsafe` and SAFETY note
/// cover what its step reads.
macro_rules! dot4_passes {
    ($step:ident, $pa:expr, $pw:expr, $n:expr) => {{
        let (mut s0, mut s1, mut s2, mut s3) = (0i32, 0i32, 0i32, 0i32);
        asm!(
            "2:",
            $step!(),
            $step!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            pa = inout(reg) $pa => _,
            pw = inout(reg) $pw => _,
            n = inout(reg) $n => _,
            s0 = inout(reg) s0,
            s1 = inout(reg) s1,
            s2 = inout(reg) s2,
            s3 = inout(reg) s3,
            xe = out(reg) _,
            xo = out(reg) _,
            we = out(reg) _,
            wo = out(reg) _,
            options(readonly, nostack),
        );
        [s0, s1, s2, s3]
    }};
}

/// [`super::dot8_rows_strided`] on the M7: the query's two words unpacked once by `SXTB16`
/// into four registers, then per key two word loads (unaligned, which the M7 allows for
/// `LDR`), four `SXTB16` and four `SMLAD`: 14 instructions per key with the store and the
/// loop. The caller guarantees `rows` holds `(out.len() - 1) stride + 8` values.
#[inline(never)]
pub(super) fn dot8_rows_strided(q: &[i8; 8], rows: &[i8], stride: usize, out: &mut [i32]) {
    let n = out.len();
    if n == 0 || rows.len() < (n - 1) * stride + 8 {
        return;
    }
    let (w0, w1) = (word(&q[..4]), word(&q[4..]));
    let (qe0, qo0, qe1, qo1) = (sxtb16(w0), sxtb16_ror8(w0), sxtb16(w1), sxtb16_ror8(w1));
    // SAFETY: key `j` (of `n >= 1`) reads bytes `j stride..j stride + 8` of `rows`, which
    // holds `(n - 1) stride + 8` (checked above), and writes `out[j]` (`n` entries, borrowed
    // exclusively), by post-increment; no stack. SMLAD's Q flag cannot be set: 8 products of
    // int8 values stay far below 2^31.
    unsafe {
        asm!(
            "2:",
            "ldr {k1}, [{pk}, #4]",
            "ldr {k0}, [{pk}]",
            "add {pk}, {pk}, {st}",
            "sxtb16 {t}, {k1}",
            "smuad {acc}, {qe1}, {t}",
            "sxtb16 {k1}, {k1}, ror #8",
            "smlad {acc}, {qo1}, {k1}, {acc}",
            "sxtb16 {t}, {k0}",
            "smlad {acc}, {qe0}, {t}, {acc}",
            "sxtb16 {k0}, {k0}, ror #8",
            "smlad {acc}, {qo0}, {k0}, {acc}",
            "str {acc}, [{po}], #4",
            "subs {n}, {n}, #1",
            "bne 2b",
            pk = inout(reg) rows.as_ptr() => _,
            st = in(reg) stride,
            po = inout(reg) out.as_mut_ptr() => _,
            n = inout(reg) n => _,
            qe0 = in(reg) qe0,
            qo0 = in(reg) qo0,
            qe1 = in(reg) qe1,
            qo1 = in(reg) qo1,
            k0 = out(reg) _,
            k1 = out(reg) _,
            t = out(reg) _,
            acc = out(reg) _,
            options(nostack),
        );
    }
}

/// Two rows of S at once: `out0[j] = <a_0, b_j>` and `out1[j] = <a_1, b_j>` for the two rows
/// `a_r = a[32 r..32 (r + 1)]` and the `2 n` consecutive rows `b_j = b[32 j..32 (j + 1)]`,
/// `n >= 1`. The block unpacks both rows of A once into its own stack frame as `SXTB16` gives
/// them (the layout of [`unpack_sxtb16`]), reads them by `LDRD` at immediate offsets of `sp`,
/// and unpacks every word of `b` once for both: a pass is 137 instructions for four scores (128
/// multiply-accumulates) where [`dot_rows32_x4`] takes 175. Twelve registers hold the four
/// sums, the two halves of the two rows' words, the word of `b` and its unpacked half, and the
/// pointers to `b` and `out0`; the pass count and the pointer to `out1` live in the frame.
#[inline(never)]
pub(super) fn dot_rows32_2x2(a: &[i8; 64], b: &[i8], out0: &mut [i32], out1: &mut [i32]) {
    let n = out0.len().min(out1.len()) / 2;
    if n == 0 {
        return;
    }
    let b = &b[..n * 64];
    let (out0, out1) = (&mut out0[..n * 2], &mut out1[..n * 2]);
    // SAFETY: the block lowers `sp` by 136 bytes (a multiple of 8) and restores it at the end;
    // its frame holds the pass count at [sp], the pointer into `out1` at [sp + 4] and the two
    // unpacked rows (32 words) at [sp + 8..136], written from the 64 bytes of `a` before the
    // loop. Each pass reads bytes 0..64 of `b` past `pb`, which moves on by 64 for `n` passes
    // (`b` holds `64 n` bytes), and writes two i32 through each of the two output pointers,
    // which move on by 8 for `n` passes (`out0`, `out1` hold `2 n` each, borrowed exclusively).
    // The registers that carried `a`, `n` and `out1` in are reused inside (all three are
    // `inout` with their outputs discarded). SMLAD's Q flag cannot be set: 32 products of int8
    // values stay far below 2^31. The loop runs `n >= 1` times.
    unsafe {
        asm!(
            "sub sp, sp, #136",
            "str {ao1}, [sp, #0]",
            "str {s11}, [sp, #4]",
            unpack_pair!(0, 8),
            unpack_pair!(4, 16),
            unpack_pair!(8, 24),
            unpack_pair!(12, 32),
            unpack_pair!(16, 40),
            unpack_pair!(20, 48),
            unpack_pair!(24, 56),
            unpack_pair!(28, 64),
            unpack_pair!(32, 72),
            unpack_pair!(36, 80),
            unpack_pair!(40, 88),
            unpack_pair!(44, 96),
            unpack_pair!(48, 104),
            unpack_pair!(52, 112),
            unpack_pair!(56, 120),
            unpack_pair!(60, 128),
            "2:",
            pair_step!("smuad", 8, 72, 0, 32),
            pair_step!("smlad", 16, 80, 4, 36),
            pair_step!("smlad", 24, 88, 8, 40),
            pair_step!("smlad", 32, 96, 12, 44),
            pair_step!("smlad", 40, 104, 16, 48),
            pair_step!("smlad", 48, 112, 20, 52),
            pair_step!("smlad", 56, 120, 24, 56),
            pair_step!("smlad", 64, 128, 28, 60),
            "strd {s00}, {s01}, [{out0}], #8",
            "ldr {t}, [sp, #4]",
            "strd {s10}, {s11}, [{t}], #8",
            "str {t}, [sp, #4]",
            "ldr {t}, [sp, #0]",
            "add {pb}, {pb}, #64",
            "subs {t}, {t}, #1",
            "str {t}, [sp, #0]",
            "bne 2b",
            "add sp, sp, #136",
            ae1 = inout(reg) a.as_ptr() => _,
            ao1 = inout(reg) n => _,
            s11 = inout(reg) out1.as_mut_ptr() => _,
            pb = inout(reg) b.as_ptr() => _,
            out0 = inout(reg) out0.as_mut_ptr() => _,
            s00 = out(reg) _,
            s01 = out(reg) _,
            s10 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            ae0 = out(reg) _,
            ao0 = out(reg) _,
        );
    }
}

/// Bytes of the longest patch [`unpack_rows4`] takes (`9 c_in` for `c_in` = 32).
pub(super) const PATCH_MAX: usize = 288;

/// Four weight rows `w[r stride..r stride + kk]` (`kk` a multiple of 8) as
/// [`dot4_patch_unpacked`] reads them: per 4-byte word `k` and row `r`, `out[8 k + 2 r]` holds
/// the sign-extended bytes 0 and 2 (`SXTB16 w`) and `out[8 k + 2 r + 1]` bytes 1 and 3
/// (`SXTB16 w, ror #8`), each pair as two halfwords (low, high); writes every one of the
/// `2 kk` words of `out`. Once per group of four rows for many inputs, so that no weight is
/// unpacked per input.
fn unpack_rows4(w: &[i8], stride: usize, kk: usize, out: &mut [MaybeUninit<u32>]) {
    unpack_rows4_with(w, stride, kk, out, MaybeUninit::new);
}

/// [`unpack_rows4`] into words of any storage (`put` makes one from its value).
#[inline(always)]
fn unpack_rows4_with<T>(w: &[i8], stride: usize, kk: usize, out: &mut [T], put: fn(u32) -> T) {
    for (k, words) in out[..2 * kk].chunks_exact_mut(8).enumerate() {
        for (r, pair) in words.chunks_exact_mut(2).enumerate() {
            let x = word(&w[r * stride + 4 * k..r * stride + 4 * k + 4]);
            pair[0] = put(sxtb16(x));
            pair[1] = put(sxtb16_ror8(x));
        }
    }
}

/// The `n_out` rows `w[o stride..o stride + n_in]` unpacked as [`UnpackedRows::fill`] does,
/// into the first `n_out n_in / 2` words of `out` (caller storage: the arena); false (nothing
/// written) for the shapes `fill` refuses or an `out` too short.
pub(super) fn fill_words(
    w: &[i8],
    stride: usize,
    n_in: usize,
    n_out: usize,
    out: &mut [u32],
) -> bool {
    let fits = n_out % 4 == 0
        && n_in % 8 == 0
        && n_in > 0
        && n_out > 0
        && out.len() >= n_out * n_in / 2
        && w.len() >= (n_out - 1) * stride + n_in;
    if !fits {
        return false;
    }
    for (g, words) in out[..n_out * n_in / 2]
        .chunks_exact_mut(2 * n_in)
        .enumerate()
    {
        unpack_rows4_with(&w[4 * g * stride..], stride, n_in, words, |v| v);
    }
    true
}

/// `out[o] = <x, row o>` for rows unpacked by [`UnpackedRows::fill`] or [`fill_words`]
/// (`words`, `n_in = x.len()`): `x` unpacked once ([`unpack_words`]) and four rows per
/// [`dot4_both_unpacked`] (26 instructions of work per 32 multiply-accumulates where
/// [`dot4_patch_unpacked`], which unpacks `x` again for every four rows, takes 30), or at
/// `n_in` = 32 and 64 (the attention MLP's and the head's layers) per the unrolled
/// [`dot4_both_unpacked_32`] / `_64` (22 per 32, two rows' weights per `LDM`); `x` longer
/// than [`PATCH_MAX`] or not a multiple of 8 bytes takes [`dot4_patch_unpacked`]. Out of line:
/// one copy of the unrolled blocks in flash for every caller (inlined into each, they cost
/// 3.8 KB more and saved 0.1 M instructions per pair).
#[inline(never)]
pub(super) fn unpacked_dots(words: &[u32], x: &[i8], out: &mut [i32]) {
    let n_in = x.len();
    if n_in == 0 || n_in % 8 != 0 || n_in > PATCH_MAX {
        for (o4, wu) in out.chunks_exact_mut(4).zip(words.chunks_exact(2 * n_in)) {
            o4.copy_from_slice(&dot4_patch_unpacked(x, wu));
        }
        return;
    }
    let mut buf = [MaybeUninit::<u32>::uninit(); PATCH_MAX / 2];
    let xu = unpack_words(x, &mut buf[..n_in / 2]);
    let groups = out.chunks_exact_mut(4).zip(words.chunks_exact(2 * n_in));
    // The attention MLP's and the head's widths: the unrolled blocks.
    if let Ok(x16) = <&[u32; 16]>::try_from(xu) {
        for (o4, wu) in groups {
            o4.copy_from_slice(&dot4_both_unpacked_32(x16, wu));
        }
    } else if let Ok(x32) = <&[u32; 32]>::try_from(xu) {
        for (o4, wu) in groups {
            o4.copy_from_slice(&dot4_both_unpacked_64(x32, wu));
        }
    } else {
        for (o4, wu) in groups {
            o4.copy_from_slice(&dot4_both_unpacked(xu, wu));
        }
    }
}

/// Four bytes of [`dot4_both_unpacked_32`] and `_64`: the input's two unpacked words by `LDRD`
/// (`r4`, `r5`), then two rows' four unpacked weight words by one `LDM` (`r8`-`r11`) and four
/// `SMLAD`, twice: 11 instructions per 16 multiply-accumulates where [`both_step`] takes 13
/// (a word load per row).
macro_rules! ldm_step {
    () => {
        concat!(
            "ldrd r4, r5, [lr], #8\n",
            "ldm r12!, {{r8, r9, r10, r11}}\n",
            "smlad r0, r4, r8, r0\n",
            "smlad r0, r5, r9, r0\n",
            "smlad r1, r4, r10, r1\n",
            "smlad r1, r5, r11, r1\n",
            "ldm r12!, {{r8, r9, r10, r11}}\n",
            "smlad r2, r4, r8, r2\n",
            "smlad r2, r5, r9, r2\n",
            "smlad r3, r4, r10, r3\n",
            "smlad r3, r5, r11, r3\n",
        )
    };
}

/// Eight [`ldm_step`]s: 32 input bytes.
macro_rules! ldm_steps8 {
    () => {
        concat!(
            ldm_step!(),
            ldm_step!(),
            ldm_step!(),
            ldm_step!(),
            ldm_step!(),
            ldm_step!(),
            ldm_step!(),
            ldm_step!(),
        )
    };
}

/// The four sums of `$steps` from the unpacked input at `$px` and the unpacked rows at `$pw`,
/// fully unrolled (no counter: the twelve registers are the four sums, the input's two words,
/// the two rows' four words and the two pointers). The caller's `unsafe` and SAFETY note
/// cover what the steps read.
macro_rules! dot4_unrolled {
    ($px:expr, $pw:expr, $($steps:tt)*) => {{
        let (s0, s1, s2, s3): (i32, i32, i32, i32);
        asm!(
            $($steps)*,
            inout("lr") $px => _,
            inout("r12") $pw => _,
            inout("r0") 0i32 => s0,
            inout("r1") 0i32 => s1,
            inout("r2") 0i32 => s2,
            inout("r3") 0i32 => s3,
            out("r4") _,
            out("r5") _,
            out("r8") _,
            out("r9") _,
            out("r10") _,
            out("r11") _,
            options(readonly, nostack),
        );
        [s0, s1, s2, s3]
    }};
}

/// [`dot4_both_unpacked`] for 32 input bytes (`xu` 16 words, `wu` at least 64), unrolled.
#[inline(always)]
fn dot4_both_unpacked_32(xu: &[u32; 16], wu: &[u32]) -> [i32; 4] {
    let wu = &wu[..64];
    // SAFETY: the eight steps read words 0..16 of `xu` and 0..64 of `wu` (both 4-byte aligned
    // as `LDRD` and `LDM` need, and that long), by post-increment; only register operands are
    // written (`readonly`, no stack). SMLAD's Q flag cannot be set: 32 products of int8 values
    // stay far below 2^31.
    unsafe { dot4_unrolled!(xu.as_ptr(), wu.as_ptr(), ldm_steps8!()) }
}

/// [`dot4_both_unpacked`] for 64 input bytes (`xu` 32 words, `wu` at least 128), unrolled.
#[inline(always)]
fn dot4_both_unpacked_64(xu: &[u32; 32], wu: &[u32]) -> [i32; 4] {
    let wu = &wu[..128];
    // SAFETY: the sixteen steps read words 0..32 of `xu` and 0..128 of `wu` (both 4-byte
    // aligned as `LDRD` and `LDM` need, and that long), by post-increment; only register
    // operands are written (`readonly`, no stack). SMLAD's Q flag cannot be set: 64 products of
    // int8 values stay far below 2^31.
    unsafe {
        dot4_unrolled!(
            xu.as_ptr(),
            wu.as_ptr(),
            concat!(ldm_steps8!(), ldm_steps8!())
        )
    }
}

/// `x` (a multiple of 8 bytes, `out.len() = x.len() / 2`) as `SXTB16` gives it, per 4-byte word
/// `k`: `out[2 k]` bytes 0 and 2, `out[2 k + 1]` bytes 1 and 3 (the layout of
/// [`unpack_sxtb16`]), written into `out` (not read first); returns `out` as words.
#[inline(always)]
fn unpack_words<'o>(x: &[i8], out: &'o mut [MaybeUninit<u32>]) -> &'o [u32] {
    let n = x.len() / 8;
    let out = &mut out[..4 * n];
    if n > 0 {
        // SAFETY: pass `p` (of `n >= 1`) reads bytes `8 p..8 p + 8` of `x` (unaligned word
        // loads, which the M7 allows for LDR) and writes words `4 p..4 p + 4` of `out` (4-byte
        // aligned as STRD needs; `out` holds `4 n`), by post-increment; no stack.
        unsafe {
            asm!(
                "2:",
                "ldr {a}, [{px}], #4",
                "ldr {b}, [{px}], #4",
                "sxtb16 {e}, {a}",
                "sxtb16 {a}, {a}, ror #8",
                "strd {e}, {a}, [{po}], #8",
                "sxtb16 {e}, {b}",
                "sxtb16 {b}, {b}, ror #8",
                "strd {e}, {b}, [{po}], #8",
                "subs {n}, {n}, #1",
                "bne 2b",
                px = inout(reg) x.as_ptr() => _,
                po = inout(reg) out.as_mut_ptr() => _,
                n = inout(reg) n => _,
                a = out(reg) _,
                b = out(reg) _,
                e = out(reg) _,
                options(nostack),
            );
        }
    }
    // SAFETY: the loop wrote all `4 n` words; `MaybeUninit<u32>` has the layout of `u32`.
    unsafe { &*(out as *const [MaybeUninit<u32>] as *const [u32]) }
}

/// Runs `f` on the four rows `w[r stride..r stride + kk]` unpacked by [`unpack_rows4`]
/// (`kk` a multiple of 8, at most [`PATCH_MAX`]) in a stack buffer that is not zeroed first
/// (zeroing 2,304 bytes per output row cost the backbone more than the unpacking).
#[inline(always)]
pub(super) fn with_rows4_unpacked<R>(
    w: &[i8],
    stride: usize,
    kk: usize,
    f: impl FnOnce(&[u32]) -> R,
) -> R {
    let kk = kk.min(PATCH_MAX) & !7;
    let mut buf = [MaybeUninit::<u32>::uninit(); 2 * PATCH_MAX];
    let words = &mut buf[..2 * kk];
    unpack_rows4(w, stride, kk, words);
    // SAFETY: `unpack_rows4` wrote every one of the `2 kk` words, and `MaybeUninit<u32>` has
    // the layout of `u32`.
    let words = unsafe { &*(words as *const [MaybeUninit<u32>] as *const [u32]) };
    f(words)
}

/// Words of [`UnpackedRows`]: a dense layer of up to 2,048 weights (the attention MLP's
/// layers at `d = 32`: 64 x 32 and 32 x 64), 4 KB.
const UNPACKED_WORDS: usize = 1024;

/// The rows of a dense layer, four at a time, unpacked by [`unpack_rows4`] into a buffer that
/// is not zeroed first (4 KB per layer and update call).
pub(super) struct UnpackedRows {
    words: [MaybeUninit<u32>; UNPACKED_WORDS],
    /// Initialised words (a prefix of `words`).
    len: usize,
}

impl UnpackedRows {
    pub(super) fn new() -> Self {
        UnpackedRows {
            words: [MaybeUninit::uninit(); UNPACKED_WORDS],
            len: 0,
        }
    }

    /// Unpacks the `n_out` rows `w[o stride..o stride + n_in]`; false (and nothing kept) when
    /// `n_out` is not a multiple of 4, `n_in` not a multiple of 8, the layer has more than
    /// 2,048 weights or `w` is too short.
    pub(super) fn fill(&mut self, w: &[i8], stride: usize, n_in: usize, n_out: usize) -> bool {
        // [`fill_words`]'s check and loop on `MaybeUninit` words; one generic form for both
        // inlined the backbone's `unpack_rows4` differently (+0.5 M instructions per pair).
        self.len = 0;
        let fits = n_out % 4 == 0
            && n_in % 8 == 0
            && n_in > 0
            && n_out > 0
            && n_out * n_in <= 2 * UNPACKED_WORDS
            && w.len() >= (n_out - 1) * stride + n_in;
        if !fits {
            return false;
        }
        let len = n_out * n_in / 2;
        for (g, words) in self.words[..len].chunks_exact_mut(2 * n_in).enumerate() {
            unpack_rows4(&w[4 * g * stride..], stride, n_in, words);
        }
        self.len = len;
        true
    }

    /// The unpacked words (empty before a successful `fill`).
    pub(super) fn words(&self) -> &[u32] {
        let words = &self.words[..self.len];
        // SAFETY: `fill` wrote every one of the first `len` words (`unpack_rows4` writes all
        // `2 n_in` words of each group), and `MaybeUninit<u32>` has the layout of `u32`.
        unsafe { &*(words as *const [MaybeUninit<u32>] as *const [u32]) }
    }
}

/// Four bytes of a patch in [`dot4_patches_unpacked`]: one word of the patch (`r4`) unpacked by
/// `SXTB16` into `r5` (bytes 0 and 2) and `r4` (bytes 1 and 3), then two rows' four unpacked
/// weight words by one `LDM` (`r8`-`r11`) and four `SMLAD`, twice: 13 instructions per 16
/// multiply-accumulates where a word load per row takes 15.
macro_rules! patch_ldm_step {
    () => {
        concat!(
            "ldr r4, [r12], #4\n",
            "sxtb16 r5, r4\n",
            "sxtb16 r4, r4, ror #8\n",
            "ldm lr!, {{r8, r9, r10, r11}}\n",
            "smlad r0, r5, r8, r0\n",
            "smlad r0, r4, r9, r0\n",
            "smlad r1, r5, r10, r1\n",
            "smlad r1, r4, r11, r1\n",
            "ldm lr!, {{r8, r9, r10, r11}}\n",
            "smlad r2, r5, r8, r2\n",
            "smlad r2, r4, r9, r2\n",
            "smlad r3, r5, r10, r3\n",
            "smlad r3, r4, r11, r3\n",
        )
    };
}

/// Eight bytes of an int16 patch in [`dot4_patches_i16`]: two words of the patch (`r5`: its
/// halves 0 and 1, `r4`: 2 and 3) by one `LDRD`, then two rows' four weight words by one `LDM`
/// (`r8`-`r11`) and four `SMLAD`, twice: 11 instructions per 16 multiply-accumulates.
macro_rules! patch_i16_step {
    () => {
        concat!(
            "ldrd r5, r4, [r12], #8\n",
            "ldm lr!, {{r8, r9, r10, r11}}\n",
            "smlad r0, r5, r8, r0\n",
            "smlad r0, r4, r9, r0\n",
            "smlad r1, r5, r10, r1\n",
            "smlad r1, r4, r11, r1\n",
            "ldm lr!, {{r8, r9, r10, r11}}\n",
            "smlad r2, r5, r8, r2\n",
            "smlad r2, r4, r9, r2\n",
            "smlad r3, r5, r10, r3\n",
            "smlad r3, r4, r11, r3\n",
        )
    };
}

/// The loop over patches of [`dot4_patches_unpacked`] and [`dot4_patches_i16`]: `$step` twice
/// per pass until the weights' pointer reaches `$w_end` (a patch's passes read the weights
/// from `$w` to `$w_end` once), compared from the block's own 16-byte frame, which also holds
/// the pointer to the sums, the end of the patches and the weights, so that the twelve
/// registers hold the sums, the patch's words, the two rows' weights and the two pointers.
/// Expands to an `asm!` block: the caller's `unsafe` and SAFETY note cover what its step reads
/// and that a patch is a whole number of passes over `$w..$w_end`.
macro_rules! dot4_patches_asm {
    ($step:ident, $sums:expr, $end:expr, $w_end:expr, $w:expr, $cols:expr) => {
        asm!(
            "sub sp, sp, #16",
            "str r0, [sp, #0]",
            "str r1, [sp, #4]",
            "str r2, [sp, #8]",
            "str r3, [sp, #12]",
            "3:",
            "ldr lr, [sp, #12]",
            "movs r0, #0",
            "movs r1, #0",
            "movs r2, #0",
            "movs r3, #0",
            "2:",
            $step!(),
            $step!(),
            "ldr r4, [sp, #8]",
            "cmp lr, r4",
            "bne 2b",
            "ldr r4, [sp, #0]",
            "strd r0, r1, [r4], #8",
            "strd r2, r3, [r4], #8",
            "str r4, [sp, #0]",
            "ldr r4, [sp, #4]",
            "cmp r12, r4",
            "bne 3b",
            "add sp, sp, #16",
            inout("r0") $sums => _,
            inout("r1") $end => _,
            inout("r2") $w_end => _,
            inout("r3") $w => _,
            inout("r12") $cols => _,
            out("r4") _,
            out("r5") _,
            out("r8") _,
            out("r9") _,
            out("r10") _,
            out("r11") _,
            out("lr") _,
        )
    };
}

/// [`dot4_patch_unpacked`] of every patch `cols[x kk..(x + 1) kk]` into `sums[x]` (as many as
/// the shorter holds; `kk` a multiple of 8, else nothing is written; `wu` holding `2 kk` words):
/// one `asm!` loop over the patches ([`dot4_patches_asm`]), [`patch_ldm_step`] twice per 8
/// bytes (29 instructions per 32 multiply-accumulates). A patch costs about 16 instructions
/// besides its dot (the compiled loop around [`dot4_patch_unpacked`] spilled its sums: about
/// 59).
#[inline(never)]
pub(super) fn dot4_patches_unpacked(cols: &[i8], kk: usize, wu: &[u32], sums: &mut [[i32; 4]]) {
    // `kk` a multiple of 8 (the caller's test); nothing to do otherwise.
    if kk == 0 || kk % 8 != 0 {
        return;
    }
    let m = sums.len().min(cols.len() / kk);
    if m == 0 {
        return;
    }
    let cols = &cols[..m * kk];
    let wu = &wu[..2 * kk];
    let sums = &mut sums[..m];
    let end = cols.as_ptr_range().end;
    let w = wu.as_ptr_range();
    // SAFETY: the block lowers `sp` by 16 bytes (a multiple of 8) and restores it at the end;
    // its frame holds the pointer into `sums` at [sp], the end of `cols` at [sp + 4], the end
    // of the weights at [sp + 8] and their start at [sp + 12]. Patch `x` (of `m >= 1`) reads
    // bytes `x kk..(x + 1) kk` of `cols` (by post-increment up to `end`: `cols` holds `m kk`
    // bytes, 8 per pass, as many passes as the weights' `2 kk` words take, 64 bytes each)
    // and words `0..2 kk` of `wu` (4-byte aligned as `LDM` needs), and writes the four i32 of
    // `sums[x]` (`m` entries, borrowed exclusively). Every register it names is an operand,
    // clobbered (`=> _` or `out`). SMLAD's Q flag cannot be set: at most 288 products of int8
    // values stay far below 2^31.
    unsafe {
        dot4_patches_asm!(
            patch_ldm_step,
            sums.as_mut_ptr(),
            end,
            w.end,
            w.start,
            cols.as_ptr()
        );
    }
}

/// [`super::dot4_i16_patches`] on the M7: every patch of `kw` words (two int16 each, `kw` a
/// multiple of 4, else nothing is written) of `v` against the four rows of `wu` (`4 kw`
/// words), into `sums`: one `asm!` loop over the patches ([`dot4_patches_asm`]),
/// [`patch_i16_step`] twice per 8 halves (25 instructions per 32 multiply-accumulates).
#[inline(never)]
pub(super) fn dot4_patches_i16(v: &[u32], kw: usize, wu: &[u32], sums: &mut [[i32; 4]]) {
    if kw == 0 || kw % 4 != 0 {
        return;
    }
    let m = sums.len().min(v.len() / kw);
    if m == 0 || wu.len() < 4 * kw {
        return;
    }
    let v = &v[..m * kw];
    let sums = &mut sums[..m];
    let end = v.as_ptr_range().end;
    let w = wu[..4 * kw].as_ptr_range();
    // SAFETY: as in `dot4_patches_unpacked`, with patches of `4 kw` bytes (16 per pass, as many
    // passes as the weights' `4 kw` words take, 64 bytes each: `v` holds `m kw` words, 4-byte
    // aligned as `LDRD` needs) and words `0..4 kw` of `wu` (checked above). SMLAD's Q flag
    // cannot be set: the callers' products of int16 values are below 2^17 and at most 96 of
    // them are summed.
    unsafe {
        dot4_patches_asm!(
            patch_i16_step,
            sums.as_mut_ptr(),
            end,
            w.end,
            w.start,
            v.as_ptr()
        );
    }
}

/// `<a, w_r>` for the four weight rows unpacked by [`unpack_rows4`] (`wu`, `2 a.len()` words)
/// and one im2col patch `a` (`a.len()` a multiple of 8, at least 8): per 4 bytes of `a`, one
/// load and two `SXTB16` of the patch and, per row, one `LDRD` of its unpacked halves and two
/// `SMLAD`, so a pass over 8 bytes is 30 instructions of work and 2 of loop for 32
/// multiply-accumulates (the immediate-offset loops this replaced, which unpacked the
/// weights at every patch, take 49).
#[inline(always)]
pub(super) fn dot4_patch_unpacked(a: &[i8], wu: &[u32]) -> [i32; 4] {
    let n = a.len() / 8;
    let wu = &wu[..16 * n];
    if n == 0 {
        return [0; 4];
    }
    // SAFETY: pass `p` (of `n >= 1`) reads bytes `8 p..8 p + 8` of `a` (`a` holds at least
    // `8 n`) and words `16 p..16 p + 16` of `wu` (4-byte aligned as `LDRD` needs; `wu` holds
    // `16 n`), both by post-increment; only register operands are written (`readonly`, no
    // stack). SMLAD's Q flag cannot be set: at most 288 products of int8 values stay far below
    // 2^31.
    unsafe { dot4_passes!(unpacked_step, a.as_ptr(), wu.as_ptr(), n) }
}

/// [`dot4_patch_unpacked`] with `x` already unpacked (`xu`, [`unpack_words`]: `xu.len() / 4`
/// passes of 8 bytes, `wu` holding `4 xu.len()` words): per 4 bytes one `LDRD` of `x`, and per
/// row one `LDRD` and two `SMLAD`, so 26 instructions of work and 2 of loop per 32
/// multiply-accumulates.
#[inline(always)]
fn dot4_both_unpacked(xu: &[u32], wu: &[u32]) -> [i32; 4] {
    let n = xu.len() / 4;
    let (xu, wu) = (&xu[..4 * n], &wu[..16 * n]);
    if n == 0 {
        return [0; 4];
    }
    // SAFETY: pass `p` (of `n >= 1`) reads words `4 p..4 p + 4` of `xu` and `16 p..16 p + 16`
    // of `wu` (both 4-byte aligned as `LDRD` needs, and holding `4 n` and `16 n`), by
    // post-increment; only register operands are written (`readonly`, no stack). SMLAD's Q flag
    // cannot be set: at most 288 products of int8 values stay far below 2^31.
    unsafe { dot4_passes!(both_step, xu.as_ptr(), wu.as_ptr(), n) }
}
