//! Property suite of the int8 and f16 convolutions (see `crate::quant::testing`).

use std::vec;
use std::vec::Vec;

use super::{
    conv3x3_row_f32, conv3x3_row_i8, conv3x3_row_i8_gemm, conv3x3_row_i8_wino,
    conv3x3_row_u8_i8_gemm, im2col_len, pixel_patches_len, wino_serves, wino_words, ConvRowI8,
};
use crate::quant::testing::{
    close, f16_round, kernel_suite, quantize_rows, quantize_sym, requant_exact, rq, KernelCase,
    Tolerance, XorShift,
};
use crate::quant::Requant;

extern crate std;

/// The twin a case runs.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Twin {
    Reference,
    /// The im2col twins: of int8 rows, and of pixel rows (the backbone's first block).
    Im2col,
    /// The Winograd twin, and the im2col twins where it does not serve (stride 2, pixels,
    /// another shape, a multiplier of 1/4 or more), as the backbone chooses.
    Winograd,
}

/// Rows `c - 1, c, c + 1` of `rows`, `None` outside.
fn three<T>(rows: &[Vec<T>], c: isize) -> [Option<&[T]>; 3] {
    core::array::from_fn(|k| {
        let r = c + k as isize - 1;
        (r >= 0 && (r as usize) < rows.len()).then(|| rows[r as usize].as_slice())
    })
}

#[derive(Debug)]
struct ConvCase {
    c_in: usize,
    c_out: usize,
    h: usize,
    w: usize,
    stride: usize,
    relu: bool,
    /// Pixels: the input is `u8` (scale 1/255, one channel).
    pixels: bool,
    x: Vec<f32>,
    wt: Vec<f32>,
    b: Vec<f32>,
    xq: Vec<i8>,
    px: Vec<u8>,
    sx: f32,
    /// Zero points of input and output (0 or -128).
    x_zp: i32,
    y_zp: i32,
    wq: Vec<i8>,
    sw: Vec<f32>,
    bq: Vec<i32>,
    sy: f32,
    rq: Vec<Requant>,
}

/// The sums `b + W * x` (`[c_out][ho][wo]`, `c_out = b.len()`) of the textbook `[c][h][w]`
/// 3x3 convolution with zero padding, accumulated in `T` in the order of the loops.
pub(super) fn conv_sums<T>(
    x: &[T],
    (c_in, h, w, stride): (usize, usize, usize, usize),
    wt: &[T],
    b: &[T],
) -> Vec<T>
where
    T: Copy + core::ops::AddAssign + core::ops::Mul<Output = T>,
{
    let (ho, wo) = ((h - 1) / stride + 1, (w - 1) / stride + 1);
    let mut out = Vec::with_capacity(b.len() * ho * wo);
    for (co, &bias) in b.iter().enumerate() {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut acc = bias;
                for ci in 0..c_in {
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (iy, ix) = (
                                (oy * stride + ky).wrapping_sub(1),
                                (ox * stride + kx).wrapping_sub(1),
                            );
                            if iy < h && ix < w {
                                acc += wt[((co * c_in + ci) * 3 + ky) * 3 + kx]
                                    * x[(ci * h + iy) * w + ix];
                            }
                        }
                    }
                }
                out.push(acc);
            }
        }
    }
    out
}

/// `v` as f64.
pub(super) fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// [`conv_sums`] of f32 data in f64, then ReLU when `relu`.
pub(super) fn conv_f64(
    x: &[f32],
    shape: (usize, usize, usize, usize),
    wt: &[f32],
    b: &[f32],
    relu: bool,
) -> Vec<f64> {
    let sums = conv_sums(&f64s(x), shape, &f64s(wt), &f64s(b));
    sums.into_iter()
        .map(|v| if relu { v.max(0.0) } else { v })
        .collect()
}

impl ConvCase {
    fn dims(&self) -> (usize, usize) {
        (
            (self.h - 1) / self.stride + 1,
            (self.w - 1) / self.stride + 1,
        )
    }

    /// The quantized input as integers `[c][h][w]`.
    fn x_int(&self) -> Vec<i64> {
        if self.pixels {
            self.px.iter().map(|&p| p as i64).collect()
        } else {
            self.xq
                .iter()
                .map(|&q| q as i64 - self.x_zp as i64)
                .collect()
        }
    }

    fn layer(&self) -> ConvRowI8<'_> {
        ConvRowI8 {
            c_in: self.c_in,
            w_in: self.w,
            stride: self.stride,
            weight: &self.wq,
            bias: &self.bq,
            rq: &self.rq,
            zp: [self.x_zp, self.y_zp],
            relu: self.relu,
        }
    }

    /// Runs `twin` over every output row, with scratch that is not zeroed (a twin must write
    /// what it reads); `[c_out][ho][wo]`.
    fn run(&self, twin: Twin) -> Vec<i8> {
        let (ho, wo) = self.dims();
        let (c_in, h, w, stride) = (self.c_in, self.h, self.w, self.stride);
        let l = self.layer();
        let rows_i8: Vec<Vec<i8>> = (0..if self.pixels { 0 } else { h })
            .map(|y| {
                (0..c_in)
                    .flat_map(|c| self.xq[(c * h + y) * w..(c * h + y + 1) * w].to_vec())
                    .collect()
            })
            .collect();
        let rows_u8: Vec<Vec<u8>> = (0..if self.pixels { h } else { 0 })
            .map(|y| self.px[y * w..(y + 1) * w].to_vec())
            .collect();
        let mut out = vec![0i8; self.c_out * ho * wo];
        let mut row_out = vec![0i8; self.c_out * wo];
        let mut cols = vec![0x5Ai8; im2col_len(c_in, w, stride).max(pixel_patches_len(w, stride))];
        let mut scratch = vec![0xA5A5_A5A5u32; wino_words(c_in, w)];
        for oy in 0..ho {
            let c = (oy * stride) as isize;
            if self.pixels {
                let rows = three(&rows_u8, c);
                match twin {
                    Twin::Reference => conv3x3_row_i8(rows, &l, &mut row_out),
                    _ => conv3x3_row_u8_i8_gemm(rows, &l, &mut cols, &mut row_out),
                }
            } else {
                let rows = three(&rows_i8, c);
                let wrote = twin == Twin::Winograd
                    && conv3x3_row_i8_wino(rows, &l, &mut scratch, &mut row_out);
                match twin {
                    Twin::Reference => conv3x3_row_i8(rows, &l, &mut row_out),
                    _ if !wrote => conv3x3_row_i8_gemm(rows, &l, &mut cols, &mut row_out),
                    _ => {}
                }
            }
            for co in 0..self.c_out {
                out[(co * ho + oy) * wo..(co * ho + oy + 1) * wo]
                    .copy_from_slice(&row_out[co * wo..(co + 1) * wo]);
            }
        }
        out
    }
}

impl ConvCase {
    /// A random case with `1..=w_max` columns.
    fn random_up_to_width(rng: &mut XorShift, w_max: usize) -> Self {
        Self::random_shaped(rng, w_max, None)
    }

    /// [`ConvCase::random_up_to_width`], or with `shape = Some((c_in, c_out, w))` an int8 case
    /// of that shape at stride 1.
    fn random_shaped(
        rng: &mut XorShift,
        w_max: usize,
        shape: Option<(usize, usize, usize)>,
    ) -> Self {
        let pixels = shape.is_none() && rng.range_usize(0, 3) == 0;
        let c_in = if pixels { 1 } else { rng.range_usize(1, 6) };
        let [c_out, h, w] = rng.usizes([(1, 6), (1, 7), (1, w_max)]);
        let (stride, relu) = (rng.range_usize(1, 2), rng.range_usize(0, 1) == 1);
        let (c_in, c_out, w, stride) = match shape {
            Some((c_in, c_out, w)) => (c_in, c_out, w, 1),
            None => (c_in, c_out, w, stride),
        };
        let amp = rng.range_f32(0.01, 4.0);
        let px: Vec<u8> = (0..h * w).map(|_| rng.range_i32(0, 255) as u8).collect();
        // Asymmetric input (a ReLU output, zero point -128) or symmetric.
        let x_zp = if !pixels && rng.range_usize(0, 1) == 1 {
            -128
        } else {
            0
        };
        let x: Vec<f32> = if pixels {
            px.iter().map(|&p| p as f32 / 255.0).collect()
        } else if x_zp != 0 {
            rng.f32s(c_in * h * w, 0.0, amp)
        } else {
            rng.f32s(c_in * h * w, -amp, amp)
        };
        let (xq, sx) = if pixels {
            (vec![], crate::quant::PIXEL_SCALE)
        } else if x_zp != 0 {
            let m = x.iter().fold(0.0f32, |a, &v| a.max(v));
            let s = if m > 0.0 { m / 255.0 } else { 1.0 };
            let q = x
                .iter()
                .map(|&v| ((libm::roundf(v / s) as i32) + x_zp).clamp(-128, 127) as i8)
                .collect();
            (q, s)
        } else {
            quantize_sym(&x)
        };
        let y_zp = if relu && rng.range_usize(0, 1) == 1 {
            -128
        } else {
            0
        };
        let wt = rng.f32s(c_out * c_in * 9, -1.0, 1.0);
        let b = rng.f32s(c_out, -0.5 * amp, 0.5 * amp);
        let (wq, sw) = quantize_rows(&wt, c_out);
        let bq: Vec<i32> = (0..c_out)
            .map(|o| libm::round(b[o] as f64 / (sw[o] as f64 * sx as f64)) as i32)
            .collect();
        let yf = conv_f64(&x, (c_in, h, w, stride), &wt, &b, relu);
        let m = yf.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        let levels = if y_zp != 0 { 255.0 } else { 127.0 };
        let sy = if m > 0.0 { (m / levels) as f32 } else { 1.0 };
        let rqv = (0..c_out)
            .map(|o| rq(sw[o] as f64 * sx as f64 / sy as f64))
            .collect();
        ConvCase {
            c_in,
            c_out,
            h,
            w,
            stride,
            relu,
            pixels,
            x,
            wt,
            b,
            xq,
            px,
            sx,
            x_zp,
            y_zp,
            wq,
            sw,
            bq,
            sy,
            rq: rqv,
        }
    }

    /// `twin`'s output (bit for bit the reference twin's, checked here) and the plain integer
    /// reference's.
    fn kernel_and_integer_reference_impl(&self, twin: Twin) -> (Vec<i64>, Vec<i64>) {
        let out = self.run(twin);
        if twin != Twin::Reference {
            let slow = self.run(Twin::Reference);
            assert_eq!(
                out, slow,
                "{twin:?} twin differs from the reference twin: {self:?}"
            );
        }
        let got: Vec<i64> = out.iter().map(|&v| v as i64).collect();
        // Plain integer reference: textbook loops in i64, then the i128 requantization.
        let (ho, wo) = self.dims();
        let wq: Vec<i64> = self.wq.iter().map(|&v| v as i64).collect();
        let bq: Vec<i64> = self.bq.iter().map(|&v| v as i64).collect();
        let shape = (self.c_in, self.h, self.w, self.stride);
        let lo = if self.relu { self.y_zp as i64 } else { -127 };
        let want = conv_sums(&self.x_int(), shape, &wq, &bq)
            .into_iter()
            .enumerate()
            .map(|(k, acc)| {
                let r = requant_exact(acc, self.rq[k / (ho * wo)], i64::MIN / 4, i64::MAX / 4);
                (r + self.y_zp as i64).clamp(lo, 127)
            })
            .collect();
        (got, want)
    }

    fn dequantized_and_float_impl(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        let got: Vec<f64> = self
            .run(Twin::Reference)
            .iter()
            .map(|&v| (v as i32 - self.y_zp) as f64 * self.sy as f64)
            .collect();
        let shape = (self.c_in, self.h, self.w, self.stride);
        let want = conv_f64(&self.x, shape, &self.wt, &self.b, self.relu);
        // CONV_I8_QUANT_BOUND: 9 c_in taps, each off by |w| s_x / 2 + |x| s_w / 2 + s_w s_x / 4
        // (input and weight rounding; pixels are exact), the bias by s_w s_x / 2, the output
        // by s_y / 2 (+ a little for the Q31 multiplier).
        let xmax = self.x.iter().fold(0.0f32, |a, &v| a.max(v.abs())) as f64;
        let swm = self.sw.iter().fold(0.0f32, |a, &v| a.max(v)) as f64;
        let sx = if self.pixels { 0.0 } else { self.sx as f64 };
        let taps = 9.0 * self.c_in as f64;
        let bound = taps * (sx / 2.0 + xmax * swm / 2.0 + swm * sx / 4.0)
            + swm * self.sx as f64 / 2.0
            + self.sy as f64 * 0.501;
        (got, want, close(bound, 1e-6))
    }
}

/// A [`ConvCase`] for the twin `T` (a [`Twin`] as `u8`): drawn as that twin's suite draws its
/// cases, checked against the integer reference and, for the optimized twins, bit for bit
/// against the reference twin.
#[derive(Debug)]
struct TwinCase<const T: u8>(ConvCase);

impl<const T: u8> TwinCase<T> {
    const TWIN: Twin = [Twin::Reference, Twin::Im2col, Twin::Winograd][T as usize];
}

impl<const T: u8> KernelCase for TwinCase<T> {
    fn random(rng: &mut XorShift) -> Self {
        TwinCase(match Self::TWIN {
            Twin::Reference => ConvCase::random_up_to_width(rng, 9),
            // The im2col twins: a third of the cases up to 100 columns, rows of more than one
            // run of `PATCH_CHUNK` (40) patches, whose sums are requantized run by run.
            Twin::Im2col => {
                let w_max = [9, 40, 100][rng.range_usize(0, 2)];
                ConvCase::random_up_to_width(rng, w_max)
            }
            // The Winograd twin (stride 1; the im2col twin at stride 2, as the backbone
            // chooses): nine cases in ten of a shape that it serves (int8 rows, stride 1, 8 or
            // 16 input channels, output channels in fours, an even row of 8 to 100 values), the
            // tenth as the im2col twin's.
            Twin::Winograd if rng.range_usize(0, 9) == 0 => ConvCase::random_up_to_width(rng, 40),
            Twin::Winograd => {
                let c_in = 8 * rng.range_usize(1, 2);
                let c_out = 4 * rng.range_usize(1, 3);
                let w = 2 * rng.range_usize(4, 50);
                let c = ConvCase::random_shaped(rng, w, Some((c_in, c_out, w)));
                assert!(wino_serves(c.c_in, c.c_out, c.w));
                c
            }
        })
    }

    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>) {
        self.0.kernel_and_integer_reference_impl(Self::TWIN)
    }

    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance) {
        self.0.dequantized_and_float_impl()
    }
}

kernel_suite!(conv3x3_row_i8_suite, TwinCase<0>, 0xC0_4E);
kernel_suite!(conv3x3_row_i8_gemm_suite, TwinCase<1>, 0xC0_50);
kernel_suite!(conv3x3_row_i8_wino_suite, TwinCase<2>, 0xC0_51);

#[test]
fn conv3x3_row_with_f16_weights_equals_f32_on_rounded_weights_and_is_within_f16_error() {
    let mut rng = XorShift::new(5);
    for _ in 0..200 {
        let [c_in, c_out, w, stride] = rng.usizes([(1, 5), (1, 5), (1, 9), (1, 2)]);
        let rows: Vec<Vec<f32>> = (0..3).map(|_| rng.f32s(c_in * w, -2.0, 2.0)).collect();
        let wt = rng.f32s(c_out * c_in * 9, -1.0, 1.0);
        let b = rng.f32s(c_out, -1.0, 1.0);
        let ((wh, wr), (bh, br)) = (f16_round(&wt), f16_round(&b));
        let wo = (w - 1) / stride + 1;
        let r = [
            Some(rows[0].as_slice()),
            Some(rows[1].as_slice()),
            Some(rows[2].as_slice()),
        ];
        let (mut got, mut same, mut orig) = (
            vec![0.0; c_out * wo],
            vec![0.0; c_out * wo],
            vec![0.0; c_out * wo],
        );
        conv3x3_row_f32(r, c_in, w, stride, &wh, &bh, false, &mut got);
        conv3x3_row_f32(r, c_in, w, stride, &wr, &br, false, &mut same);
        conv3x3_row_f32(r, c_in, w, stride, &wt, &b, false, &mut orig);
        let g: Vec<f64> = got.iter().map(|&v| v as f64).collect();
        // The f16 weights are the rounded f32 ones, exactly (one generic kernel).
        assert_eq!(got, same, "f16 vs f32 on rounded weights");
        // F16_CONV_WEIGHT_ROUNDING: each weight off by at most half an f16 ulp (2^-11 relative),
        // 9 c_in taps of |x| <= 2, plus the bias.
        let bound = (9 * c_in) as f64 * 2.0 * (1.0 / 2048.0) + 1.0 / 2048.0 + 1e-5;
        close(bound, 0.0).assert_all(
            "f16 vs f32",
            &g,
            &orig.iter().map(|&v| v as f64).collect::<Vec<_>>(),
        );
    }
}

/// The Winograd twin at the shipped blocks' shapes (`c_in` 8, 16, 32: `K` without padding, the
/// groups of four output channels, the runs of 20 tiles) and two others, each output row with
/// and without its missing rows, bit for bit against the reference twin; a shape it does not
/// serve writes nothing.
#[test]
fn conv3x3_row_i8_wino_equals_the_reference_at_the_backbone_shapes() {
    let mut rng = XorShift::new(0x5157);
    for &(c_in, c_out, w, x_zp, relu) in &[
        (8, 8, 160, -128, true),
        (16, 16, 80, -128, true),
        (32, 32, 40, -128, false),
        (16, 12, 42, 0, true),
        (8, 4, 8, 3, false),
    ] {
        let mut i8s = |n: usize| -> Vec<i8> { rng.i8s(n, -128, 127) };
        let rows: Vec<Vec<i8>> = (0..3).map(|_| i8s(c_in * w)).collect();
        let weight = i8s(c_out * c_in * 9);
        let bias: Vec<i32> = (0..c_out).map(|_| rng.range_i32(-20_000, 20_000)).collect();
        let rq: Vec<Requant> = (0..c_out)
            .map(|_| rq(rng.range_f64(0.0005, 0.004)))
            .collect();
        let mut scratch = vec![0x5A5A_5A5Au32; wino_words(c_in, w)];
        for present in [[true; 3], [false, true, true], [true, true, false]] {
            let r: [Option<&[i8]>; 3] =
                core::array::from_fn(|k| present[k].then(|| rows[k].as_slice()));
            let (mut want, mut got) = (vec![0i8; c_out * w], vec![1i8; c_out * w]);
            let l = ConvRowI8 {
                c_in,
                w_in: w,
                stride: 1,
                weight: &weight,
                bias: &bias,
                rq: &rq,
                zp: [x_zp, -128],
                relu,
            };
            conv3x3_row_i8(r, &l, &mut want);
            let wrote = conv3x3_row_i8_wino(r, &l, &mut scratch, &mut got);
            assert!(wrote, "c_in {c_in} c_out {c_out} w {w}: served");
            assert_eq!(
                got, want,
                "c_in {c_in} c_out {c_out} w {w} rows {present:?}"
            );
        }
    }
    // Not served: five channels, an odd row, a multiplier of 1/4 or more.
    for (c_out, w, m) in [(5, 8, 0.001), (4, 9, 0.001), (4, 8, 0.5)] {
        let rows = vec![1i8; 8 * w];
        let (weight, bias, rq) = (vec![1i8; c_out * 72], vec![0; c_out], vec![rq(m); c_out]);
        let mut scratch = vec![0u32; wino_words(8, w)];
        let mut got = vec![7i8; c_out * w];
        let r = [Some(rows.as_slice()); 3];
        let l = ConvRowI8 {
            c_in: 8,
            w_in: w,
            stride: 1,
            weight: &weight,
            bias: &bias,
            rq: &rq,
            zp: [0, 0],
            relu: true,
        };
        let wrote = conv3x3_row_i8_wino(r, &l, &mut scratch, &mut got);
        assert!(
            !wrote && got.iter().all(|&v| v == 7),
            "c_out {c_out} w {w}: wrote"
        );
    }
}

/// The first block's twin (pixel rows as 16-byte int8 patches, its weights in chunks of 16
/// output channels) at the shipped first block's shape and at more output channels than one
/// chunk, every row of a frame (both borders), bit for bit against the reference twin.
#[test]
fn conv3x3_row_u8_i8_gemm_equals_the_reference_at_the_first_block() {
    let mut rng = XorShift::new(0x0F1B);
    for &(c_out, w, h, stride, y_zp) in &[(8, 320, 4, 2, -128), (20, 17, 3, 1, 0), (16, 9, 2, 2, 5)]
    {
        let frame: Vec<Vec<u8>> = (0..h)
            .map(|_| (0..w).map(|_| rng.range_i32(0, 255) as u8).collect())
            .collect();
        let weight: Vec<i8> = rng.i8s(c_out * 9, -128, 127);
        let bias: Vec<i32> = (0..c_out).map(|_| rng.range_i32(-20_000, 20_000)).collect();
        let rq: Vec<Requant> = (0..c_out)
            .map(|_| rq(rng.range_f64(0.0005, 0.004)))
            .collect();
        let l = ConvRowI8 {
            c_in: 1,
            w_in: w,
            stride,
            weight: &weight,
            bias: &bias,
            rq: &rq,
            zp: [0, y_zp],
            relu: true,
        };
        let mut patches = vec![0x33i8; pixel_patches_len(w, stride)];
        for oy in 0..(h - 1) / stride + 1 {
            let rows = three(&frame, (oy * stride) as isize);
            let (mut want, mut got) = (vec![0i8; c_out * l.w_out()], vec![1i8; c_out * l.w_out()]);
            conv3x3_row_i8(rows, &l, &mut want);
            conv3x3_row_u8_i8_gemm(rows, &l, &mut patches, &mut got);
            assert_eq!(got, want, "c_out {c_out} w {w} stride {stride} row {oy}");
        }
    }
}
