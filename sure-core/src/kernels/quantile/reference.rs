use super::rank::{from_total_key, key_of_rank, total_key};

/// The `q` quantile of `values` (left as they are; no memory besides the slice). For sorted
/// `v_0..v_{M-1}`: `pos = q (M - 1)`, `lo = floor(pos)`, `hi = ceil(pos)`, and
/// `lerp(v_lo, v_hi, pos - lo)` with PyTorch's `lerp` (`a + w (b - a)` for `w < 0.5`, else
/// `b - (b - a)(1 - w)`), all in f64. `None` for an empty slice.
pub fn quantile_linear_f64(values: &[f32], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let pos = q * (values.len() - 1) as f64;
    let lo = (crate::math::floor_f64(pos) as usize).min(values.len() - 1);
    let hi = if (lo as f64) < pos { lo + 1 } else { lo }.min(values.len() - 1);
    // The two order statistics (`f32::total_cmp`'s order) by the buffer-free rank search
    // (`rank::key_of_rank`, 33 counting passes), where a selection needs about 4 KB of code
    // on the target: v_hi is v_lo when more than `hi` values lie at or below it, else the
    // least value above it.
    let keys = || values.iter().map(|&v| total_key(v));
    // The extremes (q = 0 and q = 1: the matcher's filter switched off) in one pass.
    let k_lo = match lo {
        0 => keys().min()?,
        _ if lo + 1 == values.len() => keys().max()?,
        _ => key_of_rank(keys, lo)?,
    };
    let k_hi = if hi > lo && keys().filter(|&k| k <= k_lo).count() <= hi {
        keys().filter(|&k| k > k_lo).min().unwrap_or(k_lo)
    } else {
        k_lo
    };
    let (v_lo, v_hi) = (from_total_key(k_lo), from_total_key(k_hi));
    let (a, b) = (v_lo as f64, v_hi as f64);
    let w = pos - lo as f64;
    Some(if w < 0.5 {
        a + w * (b - a)
    } else {
        b - (b - a) * (1.0 - w)
    })
}
