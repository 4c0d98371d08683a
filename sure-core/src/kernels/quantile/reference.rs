/// The `q` quantile of `values` (reordered in place; memory: the slice itself). For sorted
/// `v_0..v_{M-1}`: `pos = q (M - 1)`, `lo = floor(pos)`, `hi = ceil(pos)`, and
/// `lerp(v_lo, v_hi, pos - lo)` with PyTorch's `lerp` (`a + w (b - a)` for `w < 0.5`, else
/// `b - (b - a)(1 - w)`), all in f64. `None` for an empty slice.
pub fn quantile_linear_f64(values: &mut [f32], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let pos = q * (values.len() - 1) as f64;
    let lo = (crate::math::floor_f64(pos) as usize).min(values.len() - 1);
    let hi = if (lo as f64) < pos { lo + 1 } else { lo }.min(values.len() - 1);
    // The two order statistics without a full sort (O(n), and a fraction of a sort's code on
    // the target): after the selection everything past `lo` is >= v_lo, so v_hi is their
    // least.
    let (_, &mut v_lo, above) = values.select_nth_unstable_by(lo, |a, b| a.total_cmp(b));
    let v_hi = if hi > lo {
        above
            .iter()
            .copied()
            .min_by(|a, b| a.total_cmp(b))
            .unwrap_or(v_lo)
    } else {
        v_lo
    };
    let (a, b) = (v_lo as f64, v_hi as f64);
    let w = pos - lo as f64;
    Some(if w < 0.5 {
        a + w * (b - a)
    } else {
        b - (b - a) * (1.0 - w)
    })
}
