//! Test support for the quantized kernels: a xorshift RNG, named tolerances, and the tiny
//! macro that attaches the property suite to a kernel.
//!
//! Every int8 kernel gets two properties, on many random shapes and values:
//! 1. **bit-exact** against a plain integer reference written out in the test (textbook loops,
//!    no tiling, no border special cases);
//! 2. **within the quantization error** of the f32 reference kernel run on the original
//!    (unquantized) values, with a named [`Tolerance`] derived from the scales.

extern crate std;
use std::vec::Vec;

/// Marsaglia's xorshift64* (deterministic, seedable, no dependencies).
pub struct XorShift(u64);

impl XorShift {
    pub fn new(seed: u64) -> Self {
        XorShift(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in `lo..=hi`.
    pub fn range_usize(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as usize
    }

    /// Uniform in `lo..=hi`.
    pub fn range_i32(&mut self, lo: i32, hi: i32) -> i32 {
        (lo as i64 + (self.next_u64() % ((hi as i64 - lo as i64 + 1) as u64)) as i64) as i32
    }

    /// Uniform in `[lo, hi)`.
    pub fn range_f64(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }

    pub fn range_f32(&mut self, lo: f32, hi: f32) -> f32 {
        self.range_f64(lo as f64, hi as f64) as f32
    }

    pub fn f32s(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.range_f32(lo, hi)).collect()
    }

    /// One draw of `range_usize` per range, in order.
    pub fn usizes<const N: usize>(&mut self, r: [(usize, usize); N]) -> [usize; N] {
        r.map(|(lo, hi)| self.range_usize(lo, hi))
    }

    /// `n` int8 values drawn from `lo..=hi`.
    pub fn i8s(&mut self, n: usize, lo: i32, hi: i32) -> Vec<i8> {
        (0..n).map(|_| self.range_i32(lo, hi) as i8).collect()
    }
}

/// Knuth's MMIX linear congruential step, its top 24 bits as an f32 in [-1, 1).
pub fn lcg(seed: &mut u64) -> f32 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
}

/// Marsaglia's 13/7/17 xorshift64 from `state` (nonzero), as a generator of its states.
pub fn xorshift(mut state: u64) -> impl FnMut() -> u64 {
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    }
}

/// `v` rounded to f16, and the f16 values' exact f32 forms.
pub fn f16_round(v: &[f32]) -> (Vec<half::f16>, Vec<f32>) {
    let h: Vec<half::f16> = v.iter().map(|&x| half::f16::from_f32(x)).collect();
    let f = h.iter().map(|x| x.to_f32()).collect();
    (h, f)
}

/// [`Tolerance::Close`].
pub fn close(abs: f64, rel: f64) -> Tolerance {
    Tolerance::Close { abs, rel }
}

/// A named tolerance: `|got - want| <= abs + rel * |want|` (the tests name each bound they
/// derive, e.g. `CONV_I8_QUANT_BOUND`).
#[derive(Clone, Copy, Debug)]
pub enum Tolerance {
    /// Absolute plus relative error.
    Close { abs: f64, rel: f64 },
}

impl Tolerance {
    pub fn check(&self, got: f64, want: f64) -> bool {
        match *self {
            Tolerance::Close { abs, rel } => (got - want).abs() <= abs + rel * want.abs(),
        }
    }

    /// Panics with the first offending element.
    pub fn assert_all(&self, what: &str, got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!(
                self.check(g, w),
                "{what}: element {k}: got {g}, want {w} ({self:?})"
            );
        }
    }
}

/// One random case of a quantized kernel: its inputs, and three ways to run it.
pub trait KernelCase: Sized + core::fmt::Debug {
    /// A random shape and random values.
    fn random(rng: &mut XorShift) -> Self;
    /// The kernel under test and the plain integer reference (must be bit-identical).
    fn kernel_and_integer_reference(&self) -> (Vec<i64>, Vec<i64>);
    /// The kernel's output dequantized, the f32 reference on the original values, and the
    /// tolerance that the quantization of this case allows.
    fn dequantized_and_float(&self) -> (Vec<f64>, Vec<f64>, Tolerance);
}

/// Random cases per property.
pub const CASES: usize = 300;

/// Runs both properties of `C` on [`CASES`] random cases from `seed`.
pub fn run_suite<C: KernelCase>(seed: u64) {
    let mut rng = XorShift::new(seed);
    for n in 0..CASES {
        let case = C::random(&mut rng);
        let (got, want) = case.kernel_and_integer_reference();
        assert_eq!(
            got, want,
            "case {n}: kernel differs from the integer reference: {case:?}"
        );
        let (deq, float, tol) = case.dequantized_and_float();
        let what = std::format!("case {n} vs f32");
        tol.assert_all(&what, &deq, &float);
    }
}

/// Attaches the property suite to a kernel: `kernel_suite!(name, CaseType, seed);` makes a
/// test `name` running [`run_suite`].
macro_rules! kernel_suite {
    ($name:ident, $case:ty, $seed:expr) => {
        #[test]
        fn $name() {
            $crate::quant::testing::run_suite::<$case>($seed);
        }
    };
}
pub(crate) use kernel_suite;

/// Symmetric per-tensor quantization of `v`: the int8 values and the scale (`max |v| / 127`,
/// or 1 for an all-zero vector).
pub fn quantize_sym(v: &[f32]) -> (Vec<i8>, f32) {
    let m = v.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
    let s = if m > 0.0 { m / 127.0 } else { 1.0 };
    (
        v.iter()
            .map(|&x| crate::quant::quantize_f32(x, 1.0 / s))
            .collect(),
        s,
    )
}

/// Per-row symmetric quantization of a `[rows][cols]` matrix: int8 values and row scales.
pub fn quantize_rows(v: &[f32], rows: usize) -> (Vec<i8>, Vec<f32>) {
    let cols = v.len() / rows;
    let mut q = Vec::with_capacity(v.len());
    let mut s = Vec::with_capacity(rows);
    for r in 0..rows {
        let (qr, sr) = quantize_sym(&v[r * cols..(r + 1) * cols]);
        q.extend(qr);
        s.push(sr);
    }
    (q, s)
}

/// The textbook requantization in i128: `acc * mult / 2^(31 + shift)` rounded half up,
/// clamped to `lo..=hi`.
pub fn requant_exact(acc: i64, r: crate::quant::Requant, lo: i64, hi: i64) -> i64 {
    let total = 31 + r.shift;
    let p = acc as i128 * r.mult as i128;
    let v = if total > 0 {
        (p + (1i128 << (total - 1))) >> total
    } else {
        p
    };
    (v as i64).clamp(lo, hi)
}

/// `Requant` of `m`, which the tests only build from valid scales.
pub fn rq(m: f64) -> crate::quant::Requant {
    crate::quant::Requant::from_real(m).expect("valid multiplier")
}
