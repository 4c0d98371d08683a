//! Bilinear sampling of the refinement's windows: the template and the translation model's
//! window in f32 with one set of weights per window, the affine model's warped window on a
//! 1/256 px grid in 16.16 fixed point (`WarpGrid`, `sample_fixed`), and the window-inside
//! tests. The plain per-sample forms stay beside the fast ones for the tests.

use crate::pipeline::Frame;

/// Bilinear sample at index-space position `(u, v)`; the caller guarantees
/// `0 <= u <= width - 2`, `0 <= v <= height - 2`.
#[cfg(test)]
pub(super) fn sample(f: &Frame<'_>, u: f32, v: f32) -> f32 {
    let (x0, y0) = (u as usize, v as usize);
    let (fx, fy) = (u - x0 as f32, v - y0 as f32);
    let r0 = y0 * f.stride + x0;
    let r1 = r0 + f.stride;
    let (p00, p01) = (f32::from(f.data[r0]), f32::from(f.data[r0 + 1]));
    let (p10, p11) = (f32::from(f.data[r1]), f32::from(f.data[r1 + 1]));
    let top = p00 + fx * (p01 - p00);
    let bot = p10 + fx * (p11 - p10);
    top + fy * (bot - top)
}

/// The `n x n` window of bilinear samples whose top-left sample sits at index-space position
/// `(u, v)` (sample `(i, j)` at `(u + i, v + j)`), into `out[j * n + i]`. A translation keeps
/// the fractional part, so the four weights are computed once for the window (`sample` is the
/// plain per-pixel form; the tests hold the two together). The caller guarantees
/// `0 <= u`, `u + n - 1 <= width - 2` and the same for `v`.
pub(super) fn sample_window(f: &Frame<'_>, u: f32, v: f32, n: usize, out: &mut [f32]) {
    let (x0, y0) = (u as usize, v as usize);
    let (fx, fy) = (u - x0 as f32, v - y0 as f32);
    let (w00, w01) = ((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy));
    let (w10, w11) = ((1.0 - fx) * fy, fx * fy);
    for j in 0..n {
        let r0 = &f.data[(y0 + j) * f.stride + x0..][..n + 1];
        let r1 = &f.data[(y0 + j + 1) * f.stride + x0..][..n + 1];
        let o = &mut out[j * n..(j + 1) * n];
        // The right-hand pair of one sample is the left-hand pair of the next: loaded and
        // converted once (the same operations, in the same order).
        let (mut p0, mut p1) = (f32::from(r0[0]), f32::from(r1[0]));
        for (i, ov) in o.iter_mut().enumerate() {
            let (q0, q1) = (f32::from(r0[i + 1]), f32::from(r1[i + 1]));
            *ov = w00 * p0 + w01 * q0 + w10 * p1 + w11 * q1;
            (p0, p1) = (q0, q1);
        }
    }
}

/// Fractional bits of the warped window's sample positions (16.16 fixed point).
pub(super) const POS_BITS: u32 = 16;
/// Bits of the bilinear weights: the position's top fractional bits, so the affine window is
/// sampled on a 1/256 px grid (its intensities exact in `f32`).
pub(super) const WEIGHT_BITS: u32 = 8;
/// Added to a position so that dropping its low `POS_BITS - WEIGHT_BITS` bits rounds it.
pub(super) const POS_ROUND: i64 = 1 << (POS_BITS - WEIGHT_BITS - 1);
/// Largest frame side the fixed-point positions hold (`(side - 2) << POS_BITS` in an `i32`).
pub const MAX_REFINE_SIDE: usize = 1 << 15;

/// `u` in 16.16 fixed point (truncated; saturating, NaN to 0, as `as` does).
#[inline]
pub(super) fn to_fixed(u: f32) -> i64 {
    i64::from((u * (1 << POS_BITS) as f32) as i32)
}

/// Bilinear sample at the fixed-point index-space position `(wu, wv)` (16.16, already
/// rounded by [`POS_ROUND`]), with 8-bit weights in integers: the plain form of the warped
/// window's samples. The caller guarantees `0 <= wu <= (width - 2) << 16` and the same for
/// `wv`.
#[inline]
pub(super) fn sample_fixed(f: &Frame<'_>, wu: i32, wv: i32) -> f32 {
    let (x0, y0) = ((wu >> POS_BITS) as usize, (wv >> POS_BITS) as usize);
    let mask = (1 << WEIGHT_BITS) - 1;
    let shift = POS_BITS - WEIGHT_BITS;
    let (ax, ay) = ((wu >> shift) & mask, (wv >> shift) & mask);
    let r0 = y0 * f.stride + x0;
    // One bounds check for the four taps: `q` spans both rows.
    let q = &f.data[r0..r0 + f.stride + 2];
    let px = |k: usize| i32::from(q[k]);
    let top = (px(0) << WEIGHT_BITS) + ax * (px(1) - px(0));
    let bot = (px(f.stride) << WEIGHT_BITS) + ax * (px(f.stride + 1) - px(f.stride));
    // At most 255 * 2^16: exact in f32, and the scale is a power of two.
    ((top << WEIGHT_BITS) + ay * (bot - top)) as f32 * (1.0 / (1u32 << (2 * WEIGHT_BITS)) as f32)
}

/// The warp's sample positions, in 16.16 fixed point: the window's first sample (the warp of
/// offset `(-c0, -c0)`, in `f32`, then fixed and rounded by [`POS_ROUND`]) and the steps
/// along a row (`M00`, `M10`) and down a column (`M01`, `M11`), with the clamp range.
/// Sample `(i, j)` sits at `origin + i col_step + j row_step`, clamped to `[0, max]`: the
/// definition that [`sample_warped`] and the reference forms share. The positions are linear
/// in `i` and `j`, so their extremes lie at the window's four corners.
pub(super) struct WarpGrid {
    pub(super) origin: (i64, i64),
    /// Along a row (`i`).
    pub(super) di: (i64, i64),
    /// Down a column (`j`).
    pub(super) dj: (i64, i64),
    pub(super) max: (i64, i64),
}

impl WarpGrid {
    pub(super) fn new(f: &Frame<'_>, p: [f32; 2], m: [[f32; 2]; 2], n: usize) -> Self {
        let c0 = (n / 2) as f32;
        let (u, v) = warped_row0(p, m, c0, -c0);
        WarpGrid {
            origin: (to_fixed(u) + POS_ROUND, to_fixed(v) + POS_ROUND),
            di: (to_fixed(m[0][0]), to_fixed(m[1][0])),
            dj: (to_fixed(m[0][1]), to_fixed(m[1][1])),
            max: (
                ((f.width - 2) as i64) << POS_BITS,
                ((f.height - 2) as i64) << POS_BITS,
            ),
        }
    }

    /// The unclamped position of sample `(i, j)`.
    #[inline]
    pub(super) fn at(&self, i: usize, j: usize) -> (i64, i64) {
        let (i, j) = (i as i64, j as i64);
        (
            self.origin.0 + i * self.di.0 + j * self.dj.0,
            self.origin.1 + i * self.di.1 + j * self.dj.1,
        )
    }

    /// Whether every sample of the `n x n` window lies inside the frame (no clamp needed):
    /// the positions are linear in `i` and `j`, so the four corners decide.
    pub(super) fn corners_inside(&self, n: usize) -> bool {
        let last = n.saturating_sub(1);
        [0, last].iter().all(|&j| {
            [0, last].iter().all(|&i| {
                let (u, v) = self.at(i, j);
                (0..=self.max.0).contains(&u) && (0..=self.max.1).contains(&v)
            })
        })
    }

    /// The clamped position of sample `(i, j)`.
    #[inline]
    pub(super) fn clamped(&self, i: usize, j: usize) -> (i32, i32) {
        let (u, v) = self.at(i, j);
        (u.clamp(0, self.max.0) as i32, v.clamp(0, self.max.1) as i32)
    }
}

/// The `n x n` window warped by `p + M o` (offsets `o` from the window centre), bilinear,
/// into `out[j * n + i]`; a sample beyond the frame takes the nearest border position. The
/// positions are [`WarpGrid`]'s, the samples [`sample_fixed`]'s (the tests hold them
/// together, bit for bit).
///
/// The positions are linear in `i` and `j`, so their extremes lie at the four corners: when
/// the corners are inside the frame no sample is clamped, and the rows step in `i32` without
/// the clamps.
/// Integer positions and weights cost the M7 about 25 instructions per sample where the `f32`
/// form cost 40 (it converts four taps and two coordinates between the register files).
pub(super) fn sample_warped(
    f: &Frame<'_>,
    p: [f32; 2],
    m: [[f32; 2]; 2],
    n: usize,
    out: &mut [f32],
) {
    let g = WarpGrid::new(f, p, m, n);
    let inside = g.corners_inside(n);
    if inside {
        // Every position is in [0, max] and max < 2^31 (MAX_REFINE_SIDE): i32 steps hold it
        // (the step after a row's last sample may wrap; it is not used).
        let (du, dv) = (g.di.0 as i32, g.di.1 as i32);
        for (j, row) in out[..n * n].chunks_exact_mut(n).enumerate() {
            let (u, v) = g.at(0, j);
            warped_row_inside(f, u as i32, v as i32, du, dv, row);
        }
    } else {
        for (j, row) in out[..n * n].chunks_exact_mut(n).enumerate() {
            for (i, o) in row.iter_mut().enumerate() {
                let (u, v) = g.clamped(i, j);
                *o = sample_fixed(f, u, v);
            }
        }
    }
}

/// One row of [`sample_warped`] whose every position is inside the frame: `sample_fixed` at
/// `(u + i du, v + i dv)` for each `i`, with the four taps read without bounds checks (they
/// cost the M7 a third of the sample).
#[inline(never)]
pub(super) fn warped_row_inside(f: &Frame<'_>, u: i32, v: i32, du: i32, dv: i32, row: &mut [f32]) {
    warped_row_taps(f, u, v, du, dv, row.iter_mut(), |o, s| *o = s);
}

/// The sums one window row adds to [`super::gauss_newton::Template::gradient`], sampled as
/// [`warped_row_inside`] samples it and consumed as they come, without storing the row:
/// with `w = sample - t_mean` and `x` counted from `x0`, `sw += w`, `sww += w^2`, and the
/// row's `[sum gx w, sum gy w, sum gx w x, sum gy w x]` returned (the same operations in the
/// same order as the stored form, so the same bits; the tests hold them together).
#[inline(never)]
#[allow(clippy::too_many_arguments)]
pub(super) fn warped_row_sums(
    f: &Frame<'_>,
    (u, v): (i32, i32),
    (du, dv): (i32, i32),
    gx: &[f32],
    gy: &[f32],
    t_mean: f32,
    x0: f32,
    sw: &mut f32,
    sww: &mut f32,
) -> [f32; 4] {
    let (mut ra, mut rc, mut rax, mut rcx) = (0.0f32, 0.0, 0.0, 0.0);
    let (mut s_w, mut s_ww) = (*sw, *sww);
    let mut x = x0;
    warped_row_taps(f, u, v, du, dv, gx.iter().zip(gy), |(&gxv, &gyv), s| {
        let w = s - t_mean;
        s_w += w;
        s_ww += w * w;
        let (a, c) = (gxv * w, gyv * w);
        ra += a;
        rc += c;
        rax += a * x;
        rcx += c * x;
        x += 1.0;
    });
    *sw = s_w;
    *sww = s_ww;
    [ra, rc, rax, rcx]
}

/// The sums of [`super::gauss_newton::Template::gradient`]'s fused pass over a whole affine
/// window inside the frame, on the M7: `[ax, ay, cx, cy, sa, sc, sw, sww]` as its loop over
/// the rows and [`warped_row_sums`] give them, bit for bit (`window_sums_m7`). `None` when the
/// gradient rows are not laid out as `refine`'s scratch lays them (`gy` at `gx + GY_OFFSET`,
/// `nw * nw` values each) or `nw` is 0; the caller then takes the portable loop. The caller
/// guarantees that the grid's corners are inside (`WarpGrid::corners_inside`).
#[cfg(all(target_arch = "arm", target_feature = "dsp", target_feature = "fpregs"))]
pub(super) fn warped_window_sums(
    f: &Frame<'_>,
    g: &WarpGrid,
    nw: usize,
    gx: &[f32],
    gy: &[f32],
    t_mean: f32,
) -> Option<[f32; 8]> {
    let n = nw * nw;
    let laid_out = nw > 0
        && gx.len() >= n
        && gy.len() >= n
        && gy.as_ptr() == gx.as_ptr().wrapping_add(super::GY_OFFSET);
    // The frame was checked (`Frame::check`), as `warped_row_taps` asserts.
    if !laid_out || f.height < 2 || f.data.len() < (f.height - 1) * f.stride + f.width {
        return None;
    }
    let c0 = (nw / 2) as f32;
    // Every position is in [0, max] and max < 2^31 (MAX_REFINE_SIDE): i32 steps hold it, as
    // in `sample_warped`.
    let mut args = WindowSumsM7 {
        u: g.origin.0 as i32,
        v: g.origin.1 as i32,
        du: g.di.0 as i32,
        dv: g.di.1 as i32,
        base: f.data.as_ptr(),
        stride: f.stride,
        gx: gx.as_ptr(),
        n: nw,
        dju: g.dj.0 as i32,
        djv: g.dj.1 as i32,
        rows: nw,
        t_mean,
        one: 1.0,
        x0: -c0,
        y0: -c0,
        sums: [0.0; 8],
    };
    // SAFETY: every sample of the window is inside the frame (the caller's corner test; the
    // positions are linear in the window indices), so its four taps lie in `f.data` (checked
    // above); the `nw` rows read `nw * nw` values at `gx` and as many at `gx + GY_OFFSET`
    // (checked above); `nw >= 1`.
    #[allow(unsafe_code)]
    unsafe {
        window_sums_m7(&mut args)
    };
    Some(args.sums)
}

/// The operands of [`window_sums_m7`], in the order its loads take them.
#[cfg(all(target_arch = "arm", target_feature = "dsp", target_feature = "fpregs"))]
#[repr(C)]
struct WindowSumsM7 {
    /// The current row's first sample (the function advances it by `(dju, djv)` per row).
    u: i32,
    v: i32,
    du: i32,
    dv: i32,
    base: *const u8,
    stride: usize,
    gx: *const f32,
    /// Samples per row.
    n: usize,
    dju: i32,
    djv: i32,
    rows: usize,
    t_mean: f32,
    one: f32,
    x0: f32,
    y0: f32,
    /// `[ax, ay, cx, cy, sa, sc, sw, sww]`: read, and written back.
    sums: [f32; 8],
}

/// The whole fused window pass on the M7, as a naked function (the compiler's `asm!` lends no
/// floating-point registers on this target without the unstable `vfp2` feature, and the
/// sample loop needs twelve integer registers). Per row, the sums of [`warped_row_sums`],
/// then `ax += rax`, `ay += y ra`, `cx += rcx`, `cy += y rc`, `sa += ra`, `sc += rc` as
/// `Template::gradient` folds them. Per sample, the integer steps of `warped_row_taps`, the
/// sample turned to `f32` by `VCVT` with 16 fraction bits (exact: at most 255 * 2^16), and the
/// plain loop's `f32` operations in its order (`VMLA` rounds its product before the sum, as
/// `a + b * c` does in Rust), so the same bits. `gy[i]` is read at `gx + GY_OFFSET + i` with
/// `gx`'s pointer, which runs through the rows. About 35 instructions per sample, where the
/// compiled closure loop took 47, and 25 per row, where the calls per row took about 100.
/// Saves and restores `r4`-`r11` and `s16`-`s31` (AAPCS).
///
/// # Safety
///
/// `a` is valid; `a.n >= 1` and `a.rows >= 1`; the four taps `(v >> 16) stride + (u >> 16) +
/// {0, 1, stride, stride + 1}` of every sample `(u + i du + j dju, v + i dv + j djv)`,
/// `i < n`, `j < rows`, lie inside the frame at `base`; `gx` and `gx + GY_OFFSET` hold
/// `n rows` values each.
#[cfg(all(target_arch = "arm", target_feature = "dsp", target_feature = "fpregs"))]
#[unsafe(naked)]
#[allow(unsafe_code)]
unsafe extern "C" fn window_sums_m7(a: *mut WindowSumsM7) {
    core::arch::naked_asm!(
        // The target's FPU, for the assembler (a naked function's text does not inherit the
        // target's features).
        ".fpu fpv4-sp-d16",
        "push {{r4-r11, lr}}",
        "vpush {{d8-d15}}",
        // lr rows, r3 du, r4 dv, r5 base, r6 stride, r7 gx.
        "ldr lr, [r0, #40]",
        "ldrd r3, r4, [r0, #8]",
        "ldrd r5, r6, [r0, #16]",
        "ldr r7, [r0, #24]",
        // s0 t_mean, s1 one, s2 x0, s3 y; s16 ax, s17 ay, s18 cx, s19 cy, s20 sa, s21 sc,
        // s22 sw, s23 sww.
        "add r9, r0, #44",
        "vldmia r9, {{s0-s3}}",
        "add r9, r0, #60",
        "vldmia r9, {{s16-s23}}",
        "1:",
        // This row's start (r1 u, r2 v) and sample count (r8); the next row's start stored.
        "ldrd r1, r2, [r0]",
        "ldr r8, [r0, #28]",
        "ldrd r9, r10, [r0, #32]",
        "add r9, r9, r1",
        "add r10, r10, r2",
        "strd r9, r10, [r0]",
        // s4 ra, s5 rc, s6 rax, s7 rcx = 0; s8 x = x0.
        "movs r9, #0",
        "vmov s4, r9",
        "vmov s5, r9",
        "vmov s6, r9",
        "vmov s7, r9",
        "vmov.f32 s8, s2",
        "2:",
        // The four taps: `r9` the top-left one; `ldrh` takes two neighbours (unaligned, which
        // the M7 allows), the two rows side by side as bytes [p00 p01 p10 p11].
        "asr r10, r2, #16",
        "add r9, r5, r1, asr #16",
        "mla r9, r10, r6, r9",
        "ldrh r10, [r9]",
        "ldrh r11, [r9, r6]",
        "orr r10, r10, r11, lsl #16",
        // Columns as halfword lanes: r11 (p00, p10), r10 (p01, p11).
        "uxtb16 r11, r10",
        "uxtb16 r10, r10, ror #8",
        // Down each column first, by SMUAD with the lanes (256 - fy, fy): left and right, then
        // across, left 256 + (right - left) fx. The same integer as across-then-down
        // (`sample_fixed`): both are sum p w_x w_y, exact (at most 255 2^16).
        "ubfx r12, r2, #8, #8",
        "rsb r9, r12, #256",
        "orr r12, r9, r12, lsl #16",
        "smuad r11, r11, r12",
        "smuad r10, r10, r12",
        "sub r10, r10, r11",
        "ubfx r12, r1, #8, #8",
        "mul r10, r10, r12",
        "add r10, r10, r11, lsl #8",
        "vmov s9, r10",
        "vcvt.f32.s32 s9, s9, #16",
        "add r1, r1, r3",
        "add r2, r2, r4",
        // w = s - t_mean; sw += w; sww += w w.
        "vsub.f32 s10, s9, s0",
        "vadd.f32 s22, s22, s10",
        "vmla.f32 s23, s10, s10",
        // a = gx w, c = gy w; ra += a, rc += c, rax += a x, rcx += c x; x += 1.
        "vldr s12, [r7, #{gy}]",
        "vldmia r7!, {{s11}}",
        "vmul.f32 s11, s11, s10",
        "vmul.f32 s12, s12, s10",
        "vadd.f32 s4, s4, s11",
        "vadd.f32 s5, s5, s12",
        "vmla.f32 s6, s11, s8",
        "vmla.f32 s7, s12, s8",
        "vadd.f32 s8, s8, s1",
        "subs r8, r8, #1",
        "bne 2b",
        // The row into the window: ax += rax, ay += y ra, cx += rcx, cy += y rc, sa += ra,
        // sc += rc; y += 1.
        "vadd.f32 s16, s16, s6",
        "vmla.f32 s17, s3, s4",
        "vadd.f32 s18, s18, s7",
        "vmla.f32 s19, s3, s5",
        "vadd.f32 s20, s20, s4",
        "vadd.f32 s21, s21, s5",
        "vadd.f32 s3, s3, s1",
        "subs lr, lr, #1",
        "bne 1b",
        "add r9, r0, #60",
        "vstmia r9, {{s16-s23}}",
        "vpop {{d8-d15}}",
        "pop {{r4-r11, pc}}",
        gy = const 4 * super::GY_OFFSET,
    );
}

/// The samples of one inside row, in order, to `sink`, one with each of `items`.
#[allow(unsafe_code)]
#[inline(always)]
fn warped_row_taps<T>(
    f: &Frame<'_>,
    mut u: i32,
    mut v: i32,
    du: i32,
    dv: i32,
    items: impl Iterator<Item = T>,
    mut sink: impl FnMut(T, f32),
) {
    let st = f.stride;
    let mask = (1 << WEIGHT_BITS) - 1;
    let shift = POS_BITS - WEIGHT_BITS;
    let base = f.data.as_ptr();
    // The frame was checked (`Frame::check`: `data.len() >= (height - 1) stride + width`).
    assert!(f.height >= 2 && f.data.len() >= (f.height - 1) * st + f.width);
    for item in items {
        let (x0, y0) = ((u >> POS_BITS) as usize, (v >> POS_BITS) as usize);
        debug_assert!(x0 + 1 < f.width && y0 + 1 < f.height);
        let (ax, ay) = ((u >> shift) & mask, (v >> shift) & mask);
        // SAFETY: the caller guarantees 0 <= u <= (width - 2) << 16 and the same for v, so
        // x0 <= width - 2, y0 <= height - 2 and the last tap, (y0 + 1) stride + x0 + 1 <=
        // (height - 1) stride + width - 1, is inside `data` (asserted above).
        let (p00, p01, p10, p11) = unsafe {
            let q = base.add(y0 * st + x0);
            (
                i32::from(*q),
                i32::from(*q.add(1)),
                i32::from(*q.add(st)),
                i32::from(*q.add(st + 1)),
            )
        };
        let top = (p00 << WEIGHT_BITS) + ax * (p01 - p00);
        let bot = (p10 << WEIGHT_BITS) + ax * (p11 - p10);
        sink(
            item,
            ((top << WEIGHT_BITS) + ay * (bot - top)) as f32
                * (1.0 / (1u32 << (2 * WEIGHT_BITS)) as f32),
        );
        u = u.wrapping_add(du);
        v = v.wrapping_add(dv);
    }
}

/// Position of the first sample of the window row at offset `y` (`c0` the centre index).
#[inline]
pub(super) fn warped_row0(p: [f32; 2], m: [[f32; 2]; 2], c0: f32, y: f32) -> (f32, f32) {
    (
        p[0] - 0.5 - m[0][0] * c0 + m[0][1] * y,
        p[1] - 0.5 - m[1][0] * c0 + m[1][1] * y,
    )
}

/// Whether `p` lies farther than `max_shift` from `pb` (or is not a number).
#[inline]
pub(super) fn far(p: [f32; 2], pb: [f32; 2], max_shift: f32) -> bool {
    let (sx, sy) = (p[0] - pb[0], p[1] - pb[1]);
    (sx * sx + sy * sy)
        .partial_cmp(&(max_shift * max_shift))
        .is_none_or(|o| o == core::cmp::Ordering::Greater)
}

/// Whether a window of radius `r` around continuous point `p` can be sampled.
#[inline]
pub(super) fn inside(f: &Frame<'_>, p: [f32; 2], r: usize) -> bool {
    if f.width < 2 || f.height < 2 {
        return false;
    }
    let (u, v, r) = (p[0] - 0.5, p[1] - 0.5, r as f32);
    u.is_finite()
        && v.is_finite()
        && u - r >= 0.0
        && v - r >= 0.0
        && u + r <= (f.width - 2) as f32
        && v + r <= (f.height - 2) as f32
}
