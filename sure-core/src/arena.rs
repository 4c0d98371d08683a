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

/// Viewing aligned bytes as f32 (`bytemuck`'s checked casts: alignment and length).
pub mod cast {
    /// `bytes` as f32 if it is 4-byte aligned and a multiple of 4 bytes long.
    pub fn f32_slice(bytes: &[u8]) -> Option<&[f32]> {
        bytemuck::try_cast_slice(bytes).ok()
    }

    /// `bytes` as mutable f32 if it is 4-byte aligned (the length is rounded down to 4 bytes).
    pub fn f32_slice_mut(bytes: &mut [u8]) -> Option<&mut [f32]> {
        let n = bytes.len() / 4 * 4;
        bytemuck::try_cast_slice_mut(&mut bytes[..n]).ok()
    }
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
    const ARENA_160X120: usize = 252_160;

    #[test]
    fn bad_sizes_are_rejected() {
        assert_eq!(arena_bytes(&Config::TINY, 321, 240), 0);
        assert_eq!(arena_bytes(&Config::TINY, 16, 240), 0);
        assert_eq!(arena_bytes(&Config::TINY, 0, 0), 0);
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
