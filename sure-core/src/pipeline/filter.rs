//! Uncertainty filter (`uncertainty_filter`): keep a match iff `u_a <= quantile(u_a, q_a)` and
//! `u_e <= quantile(u_e, q_e)` over the pair's matches (linear interpolation, in f64), in A
//! cell order. Memory: one `[N8]` scratch for the sorted copy.
//!
//! A match whose `u_a` or `u_e` is not finite (inf or NaN: a degenerate head output) is never
//! kept, and the quantiles are taken over the finite values only, so one such match cannot
//! turn a threshold into inf or NaN and drop (or keep) the whole set.

use crate::error::Error;
use crate::kernels::quantile::quantile_linear_f64;
use crate::pipeline::coarse_matching::CoarseMatch;
use crate::pipeline::trace::{Trace, TraceData};
use crate::pipeline::{Match, Refinement};

/// Writes the kept matches of the first `n` records of `coarse` to `out` and returns how many.
/// `w8` is the coarse grid width (cell index -> pixel centre). `BufferTooSmall` when `coarse`
/// or `sort_tmp` holds fewer than `n`, `OutputTooSmall` when `out` cannot hold the kept ones.
#[allow(clippy::too_many_arguments)]
pub fn filter(
    coarse: &[CoarseMatch],
    n: usize,
    w8: usize,
    qa: f64,
    qe: f64,
    sort_tmp: &mut [f32],
    out: &mut [Match],
    tr: &mut impl Trace,
) -> Result<usize, Error> {
    let coarse = coarse.get(..n).ok_or(Error::BufferTooSmall {
        needed: n,
        got: coarse.len(),
    })?;
    let (ta, te) = finite_quantiles(coarse, [|r| r.u_a, |r| r.u_e], [qa, qe], sort_tmp)?;
    let finite = |r: &CoarseMatch| r.u_a.is_finite() && r.u_e.is_finite();
    let mut kept = 0;
    for (k, r) in coarse.iter().enumerate() {
        let (i, j) = (r.i as usize, r.j as usize);
        let a = [8.0 * ((i % w8) as f32 + 0.5), 8.0 * ((i / w8) as f32 + 0.5)];
        let b0 = [8.0 * ((j % w8) as f32 + 0.5), 8.0 * ((j / w8) as f32 + 0.5)];
        let b = [b0[0] + 8.0 * r.psi[0], b0[1] + 8.0 * r.psi[1]];
        let keep = finite(r) && (r.u_a as f64) <= ta && (r.u_e as f64) <= te;
        if tr.wants_tensors() {
            tr.tensor("pts_a", TraceData::MatchRow { k, data: &a });
            tr.tensor("pts_b", TraceData::MatchRow { k, data: &b });
            tr.tensor("pts_conf", TraceData::MatchRow { k, data: &[r.p] });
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
                    confidence: r.p,
                    aleatoric: r.u_a,
                    epistemic: r.u_e,
                    refine: Refinement::NOT_RUN,
                    net_aleatoric: r.u_a,
                    net_epistemic: r.u_e,
                };
            }
            kept += 1;
        }
    }
    Error::check_output(kept, out.len())?;
    Ok(kept)
}

/// The thresholds of the filter on finished matches: `(quantile(aleatoric, qa),
/// quantile(epistemic, qe))` over the matches with finite uncertainties (infinite when there
/// are none). `scratch` must hold `matches.len()` values (`BufferTooSmall` otherwise).
pub fn thresholds(
    matches: &[Match],
    qa: f64,
    qe: f64,
    scratch: &mut [f32],
) -> Result<(f64, f64), Error> {
    let uncertainty: [fn(&Match) -> f32; 2] = [|m| m.aleatoric, |m| m.epistemic];
    finite_quantiles(matches, uncertainty, [qa, qe], scratch)
}

/// `(quantile(get[0], q[0]), quantile(get[1], q[1]))` over the items whose two values are
/// finite (infinite when there are none), each through a copy in `tmp`, which must hold
/// `items.len()` values (`BufferTooSmall` otherwise).
fn finite_quantiles<T>(
    items: &[T],
    get: [fn(&T) -> f32; 2],
    q: [f64; 2],
    tmp: &mut [f32],
) -> Result<(f64, f64), Error> {
    Error::check_buffer(items.len(), tmp.len())?;
    let mut t = [f64::INFINITY; 2];
    for (k, tk) in t.iter_mut().enumerate() {
        let mut m = 0;
        for r in items
            .iter()
            .filter(|r| get[0](r).is_finite() && get[1](r).is_finite())
        {
            tmp[m] = get[k](r);
            m += 1;
        }
        *tk = quantile_linear_f64(&tmp[..m], q[k]).unwrap_or(f64::INFINITY);
    }
    Ok((t[0], t[1]))
}

/// Whether `m` passes the thresholds of [`thresholds`] (a non-finite uncertainty never does).
pub fn passes(m: &Match, (ta, te): (f64, f64)) -> bool {
    finite(m) && f64::from(m.aleatoric) <= ta && f64::from(m.epistemic) <= te
}

fn finite(m: &Match) -> bool {
    m.aleatoric.is_finite() && m.epistemic.is_finite()
}

/// The same filter on finished matches, in place: keeps (in order) the matches whose
/// `aleatoric <= quantile(aleatoric, qa)` and `epistemic <= quantile(epistemic, qe)` over the
/// finite ones, and returns how many. This is the filter on the **final** uncertainty, run
/// after [`crate::refine::refine_matches`] has given the refined points their own
/// (the matcher's own filter is then switched off with `set_quantiles(1.0, 1.0)`). `scratch`
/// must hold `matches.len()` values (`BufferTooSmall` otherwise).
pub fn filter_matches(
    matches: &mut [Match],
    qa: f64,
    qe: f64,
    scratch: &mut [f32],
) -> Result<usize, Error> {
    let t = thresholds(matches, qa, qe, scratch)?;
    let mut kept = 0;
    for k in 0..matches.len() {
        let m = matches[k];
        if passes(&m, t) {
            matches[kept] = m;
            kept += 1;
        }
    }
    Ok(kept)
}

/// `Unsupported` unless both filter quantiles lie in `[0, 1]` (the check of the matchers'
/// `set_quantiles`).
pub fn check_quantiles(qa: f64, qe: f64) -> Result<(), Error> {
    if (0.0..=1.0).contains(&qa) && (0.0..=1.0).contains(&qe) {
        Ok(())
    } else {
        Err(Error::Unsupported {
            what: "filter quantiles outside [0, 1]",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One match record: cell i to cell i, confidence 0.5, no offset.
    fn rec(i: usize, u_a: f32, u_e: f32) -> CoarseMatch {
        CoarseMatch {
            i: i as u32,
            j: i as u32,
            p: 0.5,
            u_a,
            u_e,
            ..CoarseMatch::default()
        }
    }

    fn run(us: &[(f32, f32)], q: f64) -> ([Match; 8], usize) {
        let mut coarse = [CoarseMatch::default(); 8];
        for (k, &(a, e)) in us.iter().enumerate() {
            coarse[k] = rec(k, a, e);
        }
        let mut tmp = [0.0f32; 8];
        let mut out = [Match::default(); 8];
        let n = filter(&coarse, us.len(), 4, q, q, &mut tmp, &mut out, &mut ()).unwrap();
        (out, n)
    }

    /// The in-place filter on finished matches keeps what the record filter keeps.
    #[test]
    fn filter_matches_equals_the_record_filter() {
        let us = [
            (1.0, 5.0),
            (2.0, 4.0),
            (f32::NAN, 1.0),
            (3.0, 3.0),
            (4.0, 2.0),
            (5.0, 1.0),
        ];
        for q in [0.5, 0.75, 0.95, 1.0] {
            let (out, n) = run(&us, q);
            let mut ms: [Match; 6] = core::array::from_fn(|k| Match {
                aleatoric: us[k].0,
                epistemic: us[k].1,
                net_aleatoric: us[k].0,
                net_epistemic: us[k].1,
                a: [k as f32, 0.0],
                ..Match::default()
            });
            let mut tmp = [0.0f32; 6];
            let kept = filter_matches(&mut ms, q, q, &mut tmp).unwrap();
            assert_eq!(kept, n, "q {q}");
            for k in 0..n {
                assert_eq!(
                    (ms[k].aleatoric, ms[k].epistemic),
                    (out[k].aleatoric, out[k].epistemic)
                );
            }
        }
        let mut ms = [Match::default(); 3];
        assert_eq!(
            filter_matches(&mut ms, 0.9, 0.9, &mut [0.0; 2]),
            Err(Error::BufferTooSmall {
                needed: ms.len(),
                got: 2
            })
        );
    }

    #[test]
    fn keeps_up_to_the_quantile() {
        let (out, n) = run(
            &[(1.0, 1.0), (2.0, 2.0), (3.0, 3.0), (4.0, 4.0), (5.0, 5.0)],
            0.75,
        );
        assert_eq!(n, 4);
        assert_eq!(out[3].aleatoric, 4.0);
    }

    /// A degenerate head output (inf or NaN uncertainty) is dropped alone; before, an inf
    /// could make a threshold NaN (inf - inf in the interpolation) and empty the whole set.
    #[test]
    fn non_finite_uncertainties_are_dropped_alone() {
        let us = [
            (1.0, 1.0),
            (f32::INFINITY, 2.0),
            (2.0, f32::NAN),
            (3.0, 3.0),
            (f32::INFINITY, f32::INFINITY),
        ];
        let (out, n) = run(&us, 1.0);
        assert_eq!(n, 2);
        assert_eq!((out[0].aleatoric, out[1].aleatoric), (1.0, 3.0));
        // With only non-finite values nothing is kept, and nothing panics.
        let (_, n) = run(&[(f32::NAN, 1.0), (f32::INFINITY, 1.0)], 0.95);
        assert_eq!(n, 0);
    }
}
