//! Arena primitives: the spans a plan hands out, `carve` (disjoint views of several spans),
//! the typed views of arena bytes, and the sizes every plan shares.
//!
//! Both matchers (the f32 reference [`crate::Matcher`] and [`crate::quantized::QuantMatcher`])
//! run on one plan, [`crate::quantized::QuantPlan`] (its module documents every region):
//! int8 models with 1-byte activations, f32 and f16 models with 4-byte ones.
//! [`arena_bytes`] is the reference matcher's size (an f32 model), a `const fn` of the config
//! and the frame size, so a firmware can size a `static` arena at compile time.

use crate::config::Config;
use crate::error::Error;

/// Arrays of `[N8]` in the matching statistics (see `kernels::similarity`).
pub const STATS_ARRAYS: usize = 10;
/// Largest frame side accepted (keeps every product far from overflow): 8192 px with a
/// 64-bit `usize`, 2048 px with a 32-bit one (a Cortex-M7), where an 8192 x 8192 plan of the
/// paper's widths (about 1.6 G floats) would wrap `usize`; at 2048 x 2048 every region is
/// below 2^28 floats for any config the blob parser accepts.
pub const MAX_SIDE: usize = if usize::BITS >= 64 { 8192 } else { 2048 };

/// A span of an arena: `len` elements from element `off`, in the arena's own elements (bytes
/// for the matchers' plan, [`crate::quantized::QuantPlan`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Span {
    pub off: usize,
    pub len: usize,
}

impl Span {
    #[cfg(test)]
    const fn at(off: usize, len: usize) -> Span {
        Span { off, len }
    }
    pub(crate) const fn end(&self) -> usize {
        self.off + self.len
    }
}

/// Exact arena bytes of the f32 reference matcher for `cfg` at `width` x `height`
/// ([`crate::quantized::quant_arena_bytes`] of an f32 model); 0 for sizes the matcher rejects
/// (which [`crate::Matcher::new`] reports as `BadDimensions`).
pub const fn arena_bytes(cfg: &Config, width: usize, height: usize) -> usize {
    crate::quantized::quant_arena_bytes(cfg, width, height, false)
}

/// Disjoint mutable views of `N` spans of `arena`, in the order given (bytes of a plan, or any
/// other elements). Errors (never expected: a plan's spans are in bounds and the requested
/// ones disjoint) become `Error::Internal`.
pub fn carve<'b, T, const N: usize>(
    arena: &'b mut [T],
    spans: [Span; N],
) -> Result<[&'b mut [T]; N], Error> {
    let mut order = [0usize; N];
    for (k, o) in order.iter_mut().enumerate() {
        *o = k;
    }
    // Insertion sort by offset (N is small).
    for a in 1..N {
        let mut b = a;
        while b > 0 && spans[order[b - 1]].off > spans[order[b]].off {
            order.swap(b - 1, b);
            b -= 1;
        }
    }
    let mut out: [Option<&'b mut [T]>; N] = core::array::from_fn(|_| None);
    let mut rest: &'b mut [T] = arena;
    let mut pos = 0;
    for &k in order.iter() {
        let r = spans[k];
        if r.off < pos || r.end() - pos > rest.len() {
            return Err(Error::Internal { code: 1 });
        }
        let tail = core::mem::take(&mut rest).split_at_mut(r.off - pos).1;
        let (mine, tail) = tail.split_at_mut(r.len);
        out[k] = Some(mine);
        rest = tail;
        pos = r.end();
    }
    Ok(out.map(|o| o.unwrap_or_default()))
}

/// A region of a matcher's word arena: the words of one byte [`Span`] of the plan (its length
/// rounded up to whole words), viewed as the type its stage wants. Every view is infallible
/// (`bytemuck`'s `must_cast`: the word arena's alignment covers every element type, checked
/// when the matcher was made) and is `bytes` long, rounded down to whole elements.
pub struct Region<'b> {
    words: &'b mut [u32],
    bytes: usize,
}

impl<'b> Region<'b> {
    /// The region again, for a view that ends before the next one (`&mut` borrow of `self`).
    pub fn reborrow(&mut self) -> Region<'_> {
        Region {
            words: &mut *self.words,
            bytes: self.bytes,
        }
    }

    /// The region's bytes.
    pub fn u8(self) -> &'b mut [u8] {
        let b: &'b mut [u8] = bytemuck::must_cast_slice_mut(self.words);
        let n = self.bytes.min(b.len());
        b.split_at_mut(n).0
    }

    /// The region as int8.
    pub fn i8(self) -> &'b mut [i8] {
        bytemuck::must_cast_slice_mut(self.u8())
    }

    /// The region as u16.
    pub fn u16(self) -> &'b mut [u16] {
        let n = self.bytes / 2;
        let h: &'b mut [u16] = bytemuck::must_cast_slice_mut(self.words);
        let n = n.min(h.len());
        h.split_at_mut(n).0
    }

    /// The region's whole words (all of its span: the plan's offsets are 16-aligned).
    pub fn words(self) -> &'b mut [u32] {
        self.words
    }

    /// The region as i32.
    pub fn i32(self) -> &'b mut [i32] {
        bytemuck::must_cast_slice_mut(self.f32_words())
    }

    /// The region as f32.
    pub fn f32(self) -> &'b mut [f32] {
        bytemuck::must_cast_slice_mut(self.f32_words())
    }

    /// The whole words of `bytes`.
    fn f32_words(self) -> &'b mut [u32] {
        let n = (self.bytes / 4).min(self.words.len());
        self.words.split_at_mut(n).0
    }

    /// The region as coarse records.
    pub fn coarse(self) -> &'b mut [crate::pipeline::coarse_matching::CoarseMatch] {
        self.records::<_, 7>()
    }

    /// The region as [`Match`](crate::pipeline::Match) records.
    pub fn matches(self) -> &'b mut [crate::pipeline::Match] {
        self.records::<_, 10>()
    }

    /// The region as records of `K` words (`T` is `K` words of plain data: `must_cast` checks
    /// the size and alignment at compile time).
    fn records<T: bytemuck::Pod, const K: usize>(self) -> &'b mut [T] {
        let n = self.bytes / (4 * K);
        let (chunks, _) = self.f32_words().as_chunks_mut::<K>();
        let n = n.min(chunks.len());
        bytemuck::must_cast_slice_mut::<[u32; K], T>(chunks.split_at_mut(n).0)
    }
}

/// Disjoint [`Region`]s of `N` byte spans of a word arena, in the order given (the plan's
/// offsets are 16-aligned, `QuantPlan`'s tests hold every size to it). Errors as [`carve`].
pub fn carve_regions<'b, const N: usize>(
    arena: &'b mut [u32],
    spans: [Span; N],
) -> Result<[Region<'b>; N], Error> {
    let words = spans.map(|s| Span {
        off: s.off / 4,
        len: s.len.div_ceil(4),
    });
    let mut lens = spans.iter().map(|s| s.len);
    Ok(carve(arena, words)?.map(|words| Region {
        words,
        bytes: lens.next().unwrap_or(0),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arena_growth_is_noticed() {
        // Threshold test (as TFLM's memory_arena_threshold_test): a change that grows the
        // reference matcher's arena fails here (the int8 plan has its own in
        // `quantized::arena`); update the budget and the quantized plan's table together.
        assert!(arena_bytes(&Config::TINY, 320, 240) <= ARENA_320X240);
        assert!(arena_bytes(&Config::TINY, 160, 120) <= ARENA_160X120);
    }

    /// The f32 arenas since the reference runs on the quantized plan (854,988 and 225,920 B on
    /// its own plan before: the shared plan also holds the keyframe's pixels, for the
    /// refinement, and keeps the float coarse records apart from `key_copy`).
    const ARENA_320X240: usize = 932_384;
    const ARENA_160X120: usize = 246_400;

    #[test]
    fn bad_sizes_are_rejected() {
        assert_eq!(arena_bytes(&Config::TINY, 321, 240), 0);
        assert_eq!(arena_bytes(&Config::TINY, 16, 240), 0);
        assert_eq!(arena_bytes(&Config::TINY, 0, 0), 0);
    }

    #[test]
    fn regions_are_their_spans_bytes() {
        let mut words = [0u32; 10];
        let spans = [Span::at(16, 10), Span::at(0, 16)];
        let [a, b] = carve_regions(&mut words, spans).unwrap();
        a.u8().copy_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
        b.i32().copy_from_slice(&[-1, -2, -3, -4]);
        let [mut a, b] = carve_regions(&mut words, spans).unwrap();
        // Lengths rounded down to whole elements of the 10 bytes.
        assert_eq!(a.reborrow().i8().len(), 10);
        assert_eq!(
            a.reborrow().u16(),
            &[0x0201, 0x0403, 0x0605, 0x0807, 0x0a09]
        );
        assert_eq!(a.reborrow().i32().len(), 2);
        assert_eq!(a.words().len(), 3);
        assert_eq!(b.f32().len(), 4);
        assert_eq!(
            words[..4],
            [-1i32 as u32, -2i32 as u32, -3i32 as u32, -4i32 as u32]
        );
        let [m] = carve_regions(&mut words, [Span::at(0, 40)]).unwrap();
        assert_eq!(m.matches().len(), 1);
        let [c] = carve_regions(&mut words, [Span::at(0, 30)]).unwrap();
        assert_eq!(c.coarse().len(), 1);
        assert!(carve_regions(&mut words, [Span::at(32, 12)]).is_err());
    }

    #[test]
    fn carve_gives_disjoint_views() {
        let mut buf = [0.0f32; 10];
        let [a, b] = carve(&mut buf, [Span::at(6, 3), Span::at(1, 2)]).unwrap();
        a.fill(1.0);
        b.fill(2.0);
        assert_eq!(buf, [0.0, 2.0, 2.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]);
        assert!(carve(&mut buf, [Span::at(0, 3), Span::at(2, 2)]).is_err());
        assert!(carve(&mut buf, [Span::at(8, 3)]).is_err());
    }
}
