//! x86-64 twin of `dot4_i8_portable` in `i8_fast.rs`, for the host (`sure match`, `sure eval`,
//! `sure bench`): SSE2, which every x86-64 processor has, so no run-time detection is needed
//! and the `no_std` core stays free of `std::is_x86_feature_detected`.
//!
//! Sixteen int8 values are one load; unpacking each byte with itself and shifting right
//! arithmetically by 8 sign-extends them into two vectors of eight 16-bit lanes; `PMADDWD`
//! multiplies lane pairs and adds adjacent products into four 32-bit lanes. Lanes pair the same
//! positions of `a` and `b`, so the sum of the lanes is the exact dot (each lane pair adds at
//! most 2 x 128 x 128 = 2^15, far from the int32 limit for any row length below 2^16).

// The named SIMD module where STYLE.md allows `unsafe`: the two unaligned loads, each reading
// a slice of its exact length, and the one call of the `#[target_feature]` function from code
// compiled without the attribute (`dot4_i8`, where `cfg(target_feature = "sse2")` holds).
#![allow(unsafe_code)]

use core::arch::x86_64::{
    __m128i, _mm_add_epi32, _mm_cvtsi128_si32, _mm_loadl_epi64, _mm_loadu_si128, _mm_madd_epi16,
    _mm_setzero_si128, _mm_shuffle_epi32, _mm_srai_epi16, _mm_unpackhi_epi8, _mm_unpacklo_epi8,
};

/// Bytes 0..16 of `x` (`x.len() >= 16`).
#[inline]
#[target_feature(enable = "sse2")]
fn load16(x: &[i8]) -> __m128i {
    let x = &x[..16];
    // SAFETY: an unaligned 16-byte read of a 16-byte slice.
    unsafe { _mm_loadu_si128(x.as_ptr().cast()) }
}

/// Bytes 0..8 of `x` in the low half (`x.len() >= 8`), the high half zero.
#[inline]
#[target_feature(enable = "sse2")]
fn load8(x: &[i8]) -> __m128i {
    let x = &x[..8];
    // SAFETY: an unaligned 8-byte read of an 8-byte slice.
    unsafe { _mm_loadl_epi64(x.as_ptr().cast()) }
}

/// Bytes 0..8 and 8..16 of `v`, sign-extended to 16-bit lanes.
#[inline]
#[target_feature(enable = "sse2")]
fn widen(v: __m128i) -> (__m128i, __m128i) {
    (
        _mm_srai_epi16(_mm_unpacklo_epi8(v, v), 8),
        _mm_srai_epi16(_mm_unpackhi_epi8(v, v), 8),
    )
}

/// The sum of the four 32-bit lanes.
#[inline]
#[target_feature(enable = "sse2")]
fn hsum(v: __m128i) -> i32 {
    let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b01_00_11_10));
    let v = _mm_add_epi32(v, _mm_shuffle_epi32(v, 0b10_11_00_01));
    _mm_cvtsi128_si32(v)
}

/// `<a, b_k>` for four rows of at least `a.len()` values (exact int32): 16 bytes per step, then
/// 8, then the last bytes one by one.
#[inline]
#[target_feature(enable = "sse2")]
pub(super) fn dot4_sse2(a: &[i8], b: [&[i8]; 4]) -> [i32; 4] {
    let d = a.len();
    let rows = [&b[0][..d], &b[1][..d], &b[2][..d], &b[3][..d]];
    let mut acc = [_mm_setzero_si128(); 4];
    let mut k = 0;
    while k + 16 <= d {
        let (al, ah) = widen(load16(&a[k..]));
        for (acc, r) in acc.iter_mut().zip(rows) {
            let (bl, bh) = widen(load16(&r[k..]));
            let p = _mm_add_epi32(_mm_madd_epi16(al, bl), _mm_madd_epi16(ah, bh));
            *acc = _mm_add_epi32(*acc, p);
        }
        k += 16;
    }
    if k + 8 <= d {
        let (al, _) = widen(load8(&a[k..]));
        for (acc, r) in acc.iter_mut().zip(rows) {
            let (bl, _) = widen(load8(&r[k..]));
            *acc = _mm_add_epi32(*acc, _mm_madd_epi16(al, bl));
        }
        k += 8;
    }
    let mut s = [hsum(acc[0]), hsum(acc[1]), hsum(acc[2]), hsum(acc[3])];
    for j in k..d {
        let x = i32::from(a[j]);
        for (s, r) in s.iter_mut().zip(rows) {
            *s += x * i32::from(r[j]);
        }
    }
    s
}
