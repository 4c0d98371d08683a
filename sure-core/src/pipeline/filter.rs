//! Uncertainty filter (`uncertainty_filter`): keep a match iff `u_a <= quantile(u_a, q_a)` and
//! `u_e <= quantile(u_e, q_e)` over the pair's matches (linear interpolation, in f64), in A
//! cell order. Memory: one `[N8]` scratch for the sorted copy.

use crate::arena::MATCH_FLOATS;
use crate::error::Error;
use crate::kernels::quantile::quantile_linear_f64;
use crate::pipeline::trace::{Trace, TraceData};
use crate::pipeline::Match;

/// Writes the kept matches of the first `n` records of `coarse` to `out` and returns how many.
/// `w8` is the coarse grid width (cell index -> pixel centre).
#[allow(clippy::too_many_arguments)]
pub fn filter(
    coarse: &[f32],
    n: usize,
    w8: usize,
    qa: f64,
    qe: f64,
    sort_tmp: &mut [f32],
    out: &mut [Match],
    tr: &mut impl Trace,
) -> Result<usize, Error> {
    if sort_tmp.len() < n {
        return Err(Error::Internal { code: 50 });
    }
    let rec = |k: usize| &coarse[k * MATCH_FLOATS..(k + 1) * MATCH_FLOATS];
    let threshold = |field: usize, q: f64, tmp: &mut [f32]| {
        for (k, t) in tmp[..n].iter_mut().enumerate() {
            *t = rec(k)[field];
        }
        quantile_linear_f64(&mut tmp[..n], q).unwrap_or(f64::INFINITY)
    };
    let ta = threshold(5, qa, sort_tmp);
    let te = threshold(6, qe, sort_tmp);
    let mut kept = 0;
    for k in 0..n {
        let r = rec(k);
        let (i, j) = (r[0] as usize, r[1] as usize);
        let a = [8.0 * ((i % w8) as f32 + 0.5), 8.0 * ((i / w8) as f32 + 0.5)];
        let b0 = [8.0 * ((j % w8) as f32 + 0.5), 8.0 * ((j / w8) as f32 + 0.5)];
        let b = [b0[0] + 8.0 * r[3], b0[1] + 8.0 * r[4]];
        let keep = (r[5] as f64) <= ta && (r[6] as f64) <= te;
        if tr.wants_tensors() {
            tr.tensor("pts_a", TraceData::MatchRow { k, data: &a });
            tr.tensor("pts_b", TraceData::MatchRow { k, data: &b });
            tr.tensor("pts_conf", TraceData::MatchRow { k, data: &r[2..3] });
            tr.tensor(
                "keep",
                TraceData::MatchRow {
                    k,
                    data: &[keep as u8 as f32],
                },
            );
        }
        if keep {
            if kept < out.len() {
                out[kept] = Match {
                    a,
                    b,
                    confidence: r[2],
                    aleatoric: r[5],
                    epistemic: r[6],
                };
            }
            kept += 1;
        }
    }
    if kept > out.len() {
        return Err(Error::OutputTooSmall {
            needed: kept,
            got: out.len(),
        });
    }
    Ok(kept)
}
