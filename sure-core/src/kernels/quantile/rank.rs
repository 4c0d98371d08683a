//! Order statistics of `f32` values without a buffer: the values' bits mapped to `u32` keys
//! whose unsigned order is `f32::total_cmp`'s ([`total_key`]), and the key of a given rank
//! found by bisecting the 32 key bits ([`key_of_rank`]: 32 counting passes, O(32 n), where
//! pairwise ranks are O(n^2) and a sort needs a copy). The firmware's logged medians and the
//! refinement budget's threshold use it.

/// `v`'s bits mapped so that unsigned order is `f32::total_cmp`'s order (negative values
/// reversed below the positive ones).
pub fn total_key(v: f32) -> u32 {
    let b = v.to_bits();
    if b >> 31 == 1 {
        !b
    } else {
        b | 1 << 31
    }
}

/// The inverse of [`total_key`].
pub fn from_total_key(k: u32) -> f32 {
    f32::from_bits(if k >> 31 == 1 { k & !(1 << 31) } else { !k })
}

/// The key of rank `k` (0-based, ascending) among the keys that `keys()` yields (the same
/// ones on every call): the smallest key `K` with more than `k` keys at or below it. `None`
/// when there are at most `k` keys.
pub fn key_of_rank<I: Iterator<Item = u32>>(keys: impl Fn() -> I, k: usize) -> Option<u32> {
    if keys().count() <= k {
        return None;
    }
    // Invariant: more than `k` keys are <= hi; at most `k` are < lo.
    let (mut lo, mut hi) = (0u32, u32::MAX);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if keys().filter(|&key| key <= mid).count() > k {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    Some(lo)
}
