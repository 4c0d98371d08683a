//! Fast twins of `i8.rs` (bit-exact with them): four weight rows per pass share each load of
//! the input (on a Cortex-M with the DSP extension, packed 16-bit multiply-accumulates, see
//! `i8_dsp.rs`; on an x86-64 host, SSE2's `PMADDWD`, see `i8_sse2.rs`). The int32 dots are exact, so only the instruction count changes.

use super::dot_i8;
use crate::quant::{sat_i8_from, NarrowRequant, Requant, QMAX};

/// `<a, b_k>` for four rows `b_k` of at least `a.len()` values (exact int32).
#[inline(always)]
pub fn dot4_i8(a: &[i8], b: [&[i8]; 4]) -> [i32; 4] {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    if a.len() % 4 == 0 {
        return super::i8_dsp::dot4_dsp(a, b);
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    // SAFETY: the build enables SSE2 (the cfg above; it is part of x86-64's baseline), which is
    // the one precondition of the `#[target_feature]` function.
    #[allow(unsafe_code)]
    return unsafe { super::i8_sse2::dot4_sse2(a, b) };
    #[allow(unreachable_code)]
    dot4_i8_portable(a, b)
}

/// `<a, b_r>` for the four consecutive rows `b_r = b[r d..(r + 1) d]`, `d = a.len()`, of `b`
/// (at least `4 d` values; exact int32). On the M7, `d` = 32 and 64 take a register-blocked
/// block with immediate offsets (`i8_dsp.rs`); elsewhere it is [`dot4_i8`] of the four rows.
#[inline(always)]
pub fn dot4_i8_rows(a: &[i8], b: &[i8]) -> [i32; 4] {
    let d = a.len();
    let b = &b[..4 * d];
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    {
        if let (Ok(a), Ok(b)) = (<&[i8; 32]>::try_from(a), <&[i8; 128]>::try_from(b)) {
            return super::i8_dsp::dot4_rows32(a, b);
        }
        if let (Ok(a), Ok(b)) = (<&[i8; 64]>::try_from(a), <&[i8; 256]>::try_from(b)) {
            return super::i8_dsp::dot4_rows64(a, b);
        }
    }
    let (b0, r) = b.split_at(d);
    let (b1, r) = r.split_at(d);
    let (b2, b3) = r.split_at(d);
    dot4_i8(a, [b0, b1, b2, b3])
}

/// Patches per call of `each` in [`dot4_i8_patches`] (640 bytes of sums on the stack).
pub const PATCH_CHUNK: usize = 40;

/// `each(x0, sums)` for the im2col patches `p_x = cols[x kk..(x + 1) kk]` in runs of
/// [`PATCH_CHUNK`] (the last run shorter), `sums[i] = [<p_x, w_0>, .., <p_x, w_3>]` for
/// `x = x0 + i` and the four weight rows `w_r = w4[r kk..(r + 1) kk]` (exact int32): the 3x3
/// convs' output channels four at a time. The sums of a run are formed first and handed over
/// together, so that the caller's requantization runs as its own loop per channel (its
/// constants in registers) instead of beside the dot loop's pointers (where, on the M7, the
/// per-patch closure spilled about 100 instructions per four outputs). On the M7 with `kk` a
/// multiple of 8 up to 288 (`9 c_in`, `c_in` = 8, 16, 32) the four rows are unpacked once into
/// a stack buffer (2,304 bytes at most) and each run takes `dot4_patches_unpacked`
/// (`i8_dsp.rs`), 29 instructions per 32 multiply-accumulates; elsewhere [`dot4_i8_rows`] per
/// patch (the same dots).
/// One out-of-line copy for every caller (`each` by `dyn`, called once per run).
#[inline(never)]
pub fn dot4_i8_patches(
    cols: &[i8],
    kk: usize,
    w4: &[i8],
    each: &mut dyn FnMut(usize, &[[i32; 4]]),
) {
    if kk == 0 {
        return;
    }
    let mut sums = [[0i32; 4]; PATCH_CHUNK];
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    if kk % 8 == 0 && kk <= super::i8_dsp::PATCH_MAX {
        super::i8_dsp::with_rows4_unpacked(&w4[..4 * kk], kk, kk, |wu| {
            for (c, run) in cols.chunks(PATCH_CHUNK * kk).enumerate() {
                let n = run.len() / kk;
                super::i8_dsp::dot4_patches_unpacked(run, kk, wu, &mut sums[..n]);
                each(c * PATCH_CHUNK, &sums[..n]);
            }
        });
        return;
    }
    // Other lengths, and every length off the M7.
    for (c, run) in cols.chunks(PATCH_CHUNK * kk).enumerate() {
        let n = run.len() / kk;
        for (s, patch) in sums[..n].iter_mut().zip(run.chunks_exact(kk)) {
            *s = dot4_i8_rows(patch, w4);
        }
        each(c * PATCH_CHUNK, &sums[..n]);
    }
}

/// `sums[x][r] = sum_j lo(v_j) lo(w_j) + hi(v_j) hi(w_j)` over the `kw` words `v_j` of patch
/// `x` (`v[x kw..(x + 1) kw]`, two int16 per word, low half first) and row `r` of `wu` (as
/// many patches as both hold; `kw` a multiple of 4, else nothing is written): the int16
/// patches of the Winograd conv (`kernels::conv3x3::conv3x3_row_i8_wino`). `wu` holds the four
/// rows interleaved as [`dot4_i8_patches`] unpacks them: per two words of the patch, two words
/// of each row in turn (`wu[8 s + 2 r..][..2]` for words `2 s, 2 s + 1`), `4 kw` words in all.
/// Exact for sums below 2^31 (the caller's bound). On the M7 one `asm!` loop of `SMLAD` over
/// the patches (`i8_dsp.rs`, 25 instructions per 32 multiply-accumulates); elsewhere the
/// widened products.
pub fn dot4_i16_patches(v: &[u32], kw: usize, wu: &[u32], sums: &mut [[i32; 4]]) {
    if kw == 0 || !kw.is_multiple_of(4) || wu.len() < 4 * kw {
        return;
    }
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    {
        super::i8_dsp::dot4_patches_i16(v, kw, wu, sums);
    }
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    {
        let half = |x: u32| [x as u16 as i16 as i32, (x >> 16) as u16 as i16 as i32];
        let smlad = |a: u32, b: u32| {
            let ([a0, a1], [b0, b1]) = (half(a), half(b));
            a0 * b0 + a1 * b1
        };
        for (s, patch) in sums.iter_mut().zip(v.chunks_exact(kw)) {
            let mut acc = [0i32; 4];
            for (x, w) in patch.chunks_exact(2).zip(wu.chunks_exact(8)) {
                for (r, a) in acc.iter_mut().enumerate() {
                    *a += smlad(x[0], w[2 * r]) + smlad(x[1], w[2 * r + 1]);
                }
            }
            *s = acc;
        }
    }
}

/// `out[j] = <q, rows[j stride..j stride + 8]>` for `j < out.len()` (exact int32): the
/// attention heads' scores at the shipped head width 8, `rows` the keys from the head's column
/// on. Panics when `rows` holds fewer than `(out.len() - 1) stride + 8` values. On the M7 one
/// `asm!` loop (`i8_dsp.rs`: the query unpacked once, 14 instructions per key where the
/// widened scalar products took 22); elsewhere the widened products.
#[inline(always)]
pub fn dot8_rows_strided(q: &[i8; 8], rows: &[i8], stride: usize, out: &mut [i32]) {
    let n = out.len();
    if n == 0 {
        return;
    }
    let rows = &rows[..(n - 1) * stride + 8];
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    {
        super::i8_dsp::dot8_rows_strided(q, rows, stride, out);
    }
    #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
    {
        let qw = q.map(i32::from);
        for (j, o) in out.iter_mut().enumerate() {
            let k: &[i8; 8] = rows[j * stride..j * stride + 8]
                .try_into()
                .expect("8 bytes");
            let mut acc = 0i32;
            for c in 0..8 {
                acc += qw[c] * k[c] as i32;
            }
            *o = acc;
        }
    }
}

/// `out[j] = <a, b_j>` for the consecutive rows `b_j = b[j d..(j + 1) d]`, `d = a.len()`, of
/// `b` (at least `d out.len()` values; exact int32): a row of S. On the M7 with `d = 32` the
/// groups of four run in one `asm!` loop (`i8_dsp.rs`); elsewhere, and for the last
/// `out.len() % 4`, [`dot4_i8_rows`] and [`dot_i8`].
#[inline(always)]
pub fn dot_i8_rows(a: &[i8], b: &[i8], out: &mut [i32]) {
    let d = a.len();
    if d == 0 {
        out.fill(0);
        return;
    }
    let m = out.len();
    let b = &b[..m * d];
    let mut done = 0;
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    if let Ok(a32) = <&[i8; 32]>::try_from(a) {
        done = m - m % 4;
        super::i8_dsp::dot_rows32_x4(a32, b, &mut out[..done]);
    }
    while done + 4 <= m {
        out[done..done + 4].copy_from_slice(&dot4_i8_rows(a, &b[done * d..]));
        done += 4;
    }
    for (j, o) in out.iter_mut().enumerate().skip(done) {
        *o = dot_i8(a, &b[j * d..(j + 1) * d]);
    }
}

/// Two rows of S where a paired kernel exists: [`dot_i8_rows`] of the rows `a[..d]` into
/// `out0` and `a[d..2 d]` into `out1` (`a.len() = 2 d`, the same `b`), in one pass over `b`.
/// On the M7 with `d = 32` and an even number of rows of `b` (`out0.len() == out1.len()`) that
/// is one `asm!` loop which reads each word of `b` once for both rows (`i8_dsp.rs`,
/// `dot_rows32_2x2`), and it returns true; elsewhere it writes nothing and returns false (the
/// caller takes the rows one at a time: a fallback here, inlined, cost the matching 2 KB of
/// flash).
#[inline(always)]
pub fn dot_i8_rows2(a: &[i8], b: &[i8], out0: &mut [i32], out1: &mut [i32]) -> bool {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    if let Ok(a64) = <&[i8; 64]>::try_from(a) {
        if out0.len() == out1.len() && out0.len() % 2 == 0 {
            super::i8_dsp::dot_rows32_2x2(a64, b, out0, out1);
            return true;
        }
    }
    let _ = (a, b, out0, out1);
    false
}

/// [`dot4_i8`] in plain Rust: one load of `a[k]` feeds four multiply-accumulates.
#[inline(always)]
pub fn dot4_i8_portable(a: &[i8], b: [&[i8]; 4]) -> [i32; 4] {
    let d = a.len();
    let (b0, b1, b2, b3) = (&b[0][..d], &b[1][..d], &b[2][..d], &b[3][..d]);
    let (mut s0, mut s1, mut s2, mut s3) = (0i32, 0i32, 0i32, 0i32);
    for k in 0..d {
        let x = a[k] as i32;
        s0 += x * b0[k] as i32;
        s1 += x * b1[k] as i32;
        s2 += x * b2[k] as i32;
        s3 += x * b3[k] as i32;
    }
    [s0, s1, s2, s3]
}

/// Calls `f(o, sum_i w[o][i] x[i])` for every `o < n_out`, four rows of `w` per pass (the four
/// sums come back in registers: a loop that stored all of a layer's sums first and then
/// applied `f` measured 1 to 3 M instructions more per stage on the M7).
#[inline(always)]
fn for_each_dot(x: &[i8], w: &[i8], n_out: usize, mut f: impl FnMut(usize, i32)) {
    let n_in = x.len();
    if n_in == 0 {
        (0..n_out).for_each(|o| f(o, 0));
        return;
    }
    let w = &w[..n_out * n_in];
    let mut blocks = w.chunks_exact(4 * n_in);
    let mut o = 0;
    for wb in &mut blocks {
        for (k, acc) in dot4_i8_rows(x, wb).into_iter().enumerate() {
            f(o + k, acc);
        }
        o += 4;
    }
    for wr in blocks.remainder().chunks_exact(n_in) {
        f(o, dot_i8(wr, x));
        o += 1;
    }
}

/// Fast twin of [`super::dots_cols_i8`]: four rows per pass ([`dot4_i8`] of the four row
/// segments); on the M7, 32 columns of rows 64 apart (the attention MLP's halves) take an
/// immediate-offset block (`i8_dsp.rs`, `dot4_rows32_s64`).
pub fn dots_cols_i8_fast(x: &[i8], w: &[i8], stride: usize, out: &mut [i32]) {
    let n = x.len();
    let n_out = out.len();
    if n_out == 0 {
        return;
    }
    let w = &w[..(n_out - 1) * stride + n];
    let mut o = 0;
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    if let (Ok(a), 64) = (<&[i8; 32]>::try_from(x), stride) {
        while o + 4 <= n_out {
            // In range: `o + 3 < n_out`, so `64 o + 224 <= 64 (n_out - 1) + 32 = w.len()`.
            let Ok(b) = <&[i8; 224]>::try_from(&w[o * 64..o * 64 + 224]) else {
                break;
            };
            out[o..o + 4].copy_from_slice(&super::i8_dsp::dot4_rows32_s64(a, b));
            o += 4;
        }
    }
    while o + 4 <= n_out {
        let r = |k: usize| &w[(o + k) * stride..(o + k) * stride + n];
        out[o..o + 4].copy_from_slice(&dot4_i8(x, [r(0), r(1), r(2), r(3)]));
        o += 4;
    }
    for (k, ov) in out.iter_mut().enumerate().skip(o) {
        *ov = dot_i8(&w[k * stride..k * stride + n], x);
    }
}

/// Fast twin of [`super::linear_i8`].
pub fn linear_i8_fast(x: &[i8], w: &[i8], bias: Option<&[i32]>, out: &mut [i32]) {
    let n_out = out.len();
    for_each_dot(x, w, n_out, |o, acc| {
        out[o] = match bias {
            Some(b) => acc + b[o],
            None => acc,
        }
    });
}

/// Fast twin of [`super::linear_rq_i8`].
pub fn linear_rq_i8_fast(
    x: &[i8],
    w: &[i8],
    bias: Option<&[i32]>,
    rq: &[Requant],
    relu: bool,
    out: &mut [i8],
) {
    let n_out = out.len();
    let rq = &rq[..n_out];
    let bias = bias.map(|b| &b[..n_out]);
    for_each_dot(x, w, n_out, |o, mut acc| {
        if let Some(b) = bias {
            acc += b[o];
        }
        out[o] = rq[o].apply_i8(acc, relu);
    });
}

/// Fast twin of [`super::linear_leaky_i8`].
pub fn linear_leaky_i8_fast(
    x: &[i8],
    w: &[i8],
    rq_pos: &[Requant],
    rq_neg: &[Requant],
    out: &mut [i8],
) {
    let n_out = out.len();
    for_each_dot(x, w, n_out, |o, acc| {
        let r = if acc >= 0 { rq_pos[o] } else { rq_neg[o] };
        out[o] = r.apply_i8(acc, false);
    });
}

/// The attention MLP's hidden layer of one cell, the bilinear mix of its message half fused
/// with the LeakyReLU requantization: `out[o]` is `acc[o] + floor((w[0] v[0][o] + w[1] v[1][o]
/// + den2 / 2) / den2)` requantized by `rq_pos[o]` when non-negative and `rq_neg[o]` else, to
/// -127..=127. With `v[k]` the column mixes `gy p(y0, xk) + fy p(y1, xk)`
/// ([`crate::kernels::pool::mix2_i32`]) and `w = [gx, fx]` the sum is the integer that
/// [`crate::kernels::pool::bilinear_mix_add_i32`] rounds, so the result is that function
/// followed by [`super::leaky_rq_i8`], bit for bit, in one pass without storing `acc` (the
/// property suite holds them together). The caller keeps `sum |w| |v| < 2^31`.
#[allow(clippy::too_many_arguments)]
pub fn mix2_leaky_rq_i8_fast(
    acc: &[i32],
    v: [&[i32]; 2],
    w: [i32; 2],
    den2: i32,
    rq_pos: &[Requant],
    rq_neg: &[Requant],
    out: &mut [i8],
) {
    #[inline(always)]
    fn run(
        acc: &[i32],
        v: [&[i32]; 2],
        w: [i32; 2],
        rq: [&[Requant]; 2],
        out: &mut [i8],
        round: impl Fn(i32) -> i32,
    ) {
        let n = out.len();
        let (v0, v1) = (&v[0][..n], &v[1][..n]);
        let (rp, rn) = (&rq[0][..n], &rq[1][..n]);
        let it = out.iter_mut().zip(&acc[..n]).zip(v0.iter().zip(v1));
        for (((ov, &a), (&p, &q)), (&r_pos, &r_neg)) in it.zip(rp.iter().zip(rn)) {
            let a = a + round(w[0] * p + w[1] * q);
            let r = if a >= 0 { r_pos } else { r_neg };
            *ov = r.apply_i8(a, false);
        }
    }
    let half = den2 / 2;
    if den2 == 64 {
        // The shipped models' `agg_size` 4: the rounding's constants as immediates, two
        // registers fewer in the loop (on the M7 its constants were reloaded from the stack).
        run(acc, v, w, [rq_pos, rq_neg], out, |m| (m + 32) >> 6);
    } else if den2 > 0 && (den2 & (den2 - 1)) == 0 {
        let sh = den2.trailing_zeros();
        run(acc, v, w, [rq_pos, rq_neg], out, |m| (m + half) >> sh);
    } else {
        run(acc, v, w, [rq_pos, rq_neg], out, |m| {
            (m + half).div_euclid(den2)
        });
    }
}

/// [`mix2_leaky_rq_i8_fast`] for `den2 = 64` (`agg_size` 4, the shipped models') with every
/// multiplier below 1/4: `rq[o] = [positive, negative]` side, [`Requant::narrow`] of `rq_pos[o]`
/// and `rq_neg[o]`, so that each output loads its multiplier by the sign of its sum, in one
/// place, and skips the shift test (the same values: the property suite holds the two
/// together).
pub fn mix2_leaky_rq_i8_narrow(
    acc: &[i32],
    v: [&[i32]; 2],
    w: [i32; 2],
    rq: &[[NarrowRequant; 2]],
    out: &mut [i8],
) {
    let n = out.len();
    let (v0, v1, rq) = (&v[0][..n], &v[1][..n], &rq[..n]);
    let it = out.iter_mut().zip(&acc[..n]).zip(v0.iter().zip(v1));
    for (((ov, &a), (&p, &q)), r) in it.zip(rq) {
        let a = a + ((w[0] * p + w[1] * q + 32) >> 6);
        let r = r[usize::from(a < 0)];
        *ov = sat_i8_from(r.apply(a), -QMAX);
    }
}

/// A dense layer's rows prepared for many inputs: [`PreparedRows::dots`] is
/// [`dots_cols_i8_fast`] (rows `w[o stride..o stride + n_in]`), bit for bit. On the M7, for
/// `n_out` a multiple of 4, `n_in` a multiple of 8 and `n_out n_in <= 2048`, the rows are
/// unpacked once by [`PreparedRows::prepare`] (`SXTB16` halves side by side, 4 KB) and every
/// input is unpacked once and takes `i8_dsp.rs`'s `unpacked_dots` (at 32 and 64 inputs 22
/// instructions per 32 multiply-accumulates, 28 at other widths, where the immediate-offset
/// blocks, which unpack the weights at every input, take 46). Elsewhere, or for other shapes,
/// it holds nothing and `dots` is [`dots_cols_i8_fast`]. [`PreparedRows::view`] lends it as
/// a [`PreparedIn`].
pub struct PreparedRows {
    #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
    rows: super::i8_dsp::UnpackedRows,
    /// `(n_in, n_out)` of the prepared rows, if any.
    shape: Option<(usize, usize)>,
}

impl PreparedRows {
    /// Nothing prepared (`dots` falls back to [`dots_cols_i8_fast`]).
    pub fn new() -> Self {
        PreparedRows {
            #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
            rows: super::i8_dsp::UnpackedRows::new(),
            shape: None,
        }
    }

    /// Prepares the `n_out` rows `w[o stride..o stride + n_in]` where the shape allows it.
    pub fn prepare(&mut self, w: &[i8], stride: usize, n_in: usize, n_out: usize) {
        self.shape = None;
        #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
        if self.rows.fill(w, stride, n_in, n_out) {
            self.shape = Some((n_in, n_out));
        }
        let _ = (w, stride, n_in, n_out);
    }

    /// `out[o] = <x, w[o stride..o stride + x.len()]>` for `o < out.len()`: [`dots_cols_i8_fast`]
    /// of the rows given to `prepare` (the prepared words when the shape matches).
    #[inline(always)]
    pub fn dots(&self, x: &[i8], w: &[i8], stride: usize, out: &mut [i32]) {
        self.view().dots(x, w, stride, out);
    }

    /// The prepared rows as a [`PreparedIn`] (its `dots` and `linear_rq`, the same bits), borrowed
    /// from this buffer.
    pub fn view(&self) -> PreparedIn<'_> {
        PreparedIn {
            #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
            words: self.rows.words(),
            #[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
            words: &[],
            shape: self.shape,
        }
    }
}

/// [`PreparedRows`] in caller storage (the arena): a dense layer's rows unpacked once into
/// the front of a word buffer, so that layers too large for the 4 KB stack buffer, or many
/// layers at once, cost no stack. [`PreparedIn::dots`] is [`dots_cols_i8_fast`], bit for bit.
/// Off the M7, or for shapes the unpacked path does not take, it holds nothing.
pub struct PreparedIn<'b> {
    words: &'b [u32],
    /// `(n_in, n_out)` of the prepared rows, if any.
    shape: Option<(usize, usize)>,
}

impl<'b> PreparedIn<'b> {
    /// Prepares the `n_out` rows `w[o stride..o stride + n_in]` into the front of `*buf` and
    /// moves `*buf` past them; `buf` is left as it is when nothing is prepared (the shape, a
    /// short `buf`, or another target).
    pub fn prepare(
        buf: &mut &'b mut [u32],
        w: &[i8],
        stride: usize,
        n_in: usize,
        n_out: usize,
    ) -> Self {
        #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
        {
            let len = n_out * n_in / 2;
            if super::i8_dsp::fill_words(w, stride, n_in, n_out, buf) {
                let (mine, rest) = core::mem::take(buf).split_at_mut(len);
                *buf = rest;
                return PreparedIn {
                    words: mine,
                    shape: Some((n_in, n_out)),
                };
            }
        }
        let _ = (buf, w, stride, n_in, n_out);
        PreparedIn {
            words: &[],
            shape: None,
        }
    }

    /// `out[o] = <x, w[o stride..o stride + x.len()]>` for `o < out.len()`: the prepared words
    /// when the shape matches, else [`dots_cols_i8_fast`].
    #[inline(always)]
    pub fn dots(&self, x: &[i8], w: &[i8], stride: usize, out: &mut [i32]) {
        #[cfg(all(target_arch = "arm", target_feature = "dsp"))]
        if self.shape == Some((x.len(), out.len())) {
            super::i8_dsp::unpacked_dots(self.words, x, out);
            return;
        }
        let _ = self.words;
        dots_cols_i8_fast(x, w, stride, out);
    }

    /// Whether rows were prepared.
    pub fn is_prepared(&self) -> bool {
        self.shape.is_some()
    }

    /// [`linear_rq_i8_fast`] of the rows `w[o x.len()..]` (dense `[n_out][n_in]`), bit for bit:
    /// the dots from the prepared words (into `acc`, scratch of at least `out.len()`), then its
    /// bias and requantization in its order; [`linear_rq_i8_fast`] itself when nothing is
    /// prepared or `acc` is short. One out-of-line copy for every caller.
    #[inline(never)]
    #[allow(clippy::too_many_arguments)]
    pub fn linear_rq(
        &self,
        x: &[i8],
        w: &[i8],
        bias: Option<&[i32]>,
        rq: &[Requant],
        relu: bool,
        out: &mut [i8],
        acc: &mut [i32],
    ) {
        let n = out.len();
        if !self.is_prepared() || acc.len() < n {
            linear_rq_i8_fast(x, w, bias, rq, relu, out);
            return;
        }
        let acc = &mut acc[..n];
        self.dots(x, w, x.len(), acc);
        let rq = &rq[..n];
        match bias {
            Some(b) => {
                for (((o, &a), &bias), r) in out.iter_mut().zip(acc.iter()).zip(&b[..n]).zip(rq) {
                    *o = r.apply_i8(a + bias, relu);
                }
            }
            None => {
                for ((o, &a), r) in out.iter_mut().zip(acc.iter()).zip(rq) {
                    *o = r.apply_i8(a, relu);
                }
            }
        }
    }
}

impl Default for PreparedRows {
    fn default() -> Self {
        Self::new()
    }
}
