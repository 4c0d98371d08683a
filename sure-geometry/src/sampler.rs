//! The seeded sampler of RANSAC.

/// SplitMix64 (Steele, Lea and Flood): a tiny, well-mixed, seedable generator, enough for
/// drawing minimal samples; the same seed gives the same draws everywhere.
#[derive(Clone, Copy, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`, from the top 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// `K` distinct indices uniform in `0..n` (`n >= K`), drawn in order (RANSAC's minimal
    /// sample).
    pub fn distinct<const K: usize>(&mut self, n: usize) -> [usize; K] {
        self.distinct_where(n, |_| true)
    }

    /// [`SplitMix64::distinct`] among the indices that `keep` accepts (rejection: a drawn index
    /// that `keep` refuses is drawn again), which must be at least `K` of `0..n`.
    pub fn distinct_where<const K: usize>(
        &mut self,
        n: usize,
        keep: impl Fn(usize) -> bool,
    ) -> [usize; K] {
        let mut idx = [0usize; K];
        let mut k = 0;
        while k < K {
            let i = self.below(n);
            if keep(i) && !idx[..k].contains(&i) {
                idx[k] = i;
                k += 1;
            }
        }
        idx
    }

    /// Uniform in `0..n` (`n > 0`), from the top 53 bits (no modulo bias beyond 2^-53).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 11) as u128 * n as u128) >> 53) as usize
    }
}
