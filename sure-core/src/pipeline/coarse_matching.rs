//! Coarse matching: `S = <a_i, b_j> / (d tau)`, dual softmax, mutual nearest neighbours with
//! `P` above the coarse threshold off the border (`select_coarse_matches` in `tools/sure_ref/model.py`), in
//! O(N) memory (`kernels::similarity`). Matches come out ordered by A cell index.

use crate::arena::STATS_ARRAYS;
use crate::config::Config;
use crate::error::Error;
use crate::kernels::similarity::{dual_softmax_mnn_traced_f32, DualSoftmaxScratch};
use crate::math;
use crate::pipeline::trace::{Trace, TraceData};

/// One coarse match before the filter, as the matching and the head write it into the arena's
/// `coarse` region (every precision): the cells `i` (A) and `j` (B) of the coarse grid, the
/// dual-softmax probability `p`, and the head's sub-cell offset `psi` (in cells, x and y) and
/// uncertainties `u_a`, `u_e` (cells², averaged over the axes). 28 bytes, plain old data.
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct CoarseMatch {
    pub i: u32,
    pub j: u32,
    pub p: f32,
    pub psi: [f32; 2],
    pub u_a: f32,
    pub u_e: f32,
}

/// The coarse threshold: a mutual nearest neighbour of the dual softmax becomes a match when
/// its probability exceeds [`CoarseThreshold::at`] the grid's cell count. `P` is the product of
/// a row and a column softmax over `n` cells each, so its uniform level is `1 / n^2`, and the
/// probabilities fall as the grid grows (the median of the matches on a 640x480 val pair is
/// about half that at 320x240): a fixed `tau_c` keeps fewer and fewer matches on larger inputs.
/// Above `cells` cells per image the threshold therefore falls as `tau_c (cells / n)^2`, a fixed
/// multiple of the uniform level (`coarse_threshold` in `tools/sure_ref/model.py`; docs/MODEL.md,
/// "Coarse threshold"). Below `cells` it stays `tau_c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoarseThreshold {
    /// The threshold up to `cells` cells per image.
    pub tau_c: f32,
    /// The grid up to which `tau_c` holds (the model's training grid); 0 keeps `tau_c` at every
    /// grid.
    pub cells: u32,
}

impl CoarseThreshold {
    /// The model's threshold (`tau_c`, `tau_c_cells`).
    pub const fn of(cfg: &Config) -> Self {
        CoarseThreshold {
            tau_c: cfg.tau_c,
            cells: cfg.tau_c_cells,
        }
    }

    /// `Unsupported` unless `tau_c` is finite and in `[0, 1)` (a probability threshold; 1 or
    /// more would keep nothing) and `cells` at most [`crate::blob::MAX_TAU_C_CELLS`].
    pub fn check(self) -> Result<Self, Error> {
        if !self.tau_c.is_finite() || !(0.0..1.0).contains(&self.tau_c) {
            return Err(Error::Unsupported {
                what: "coarse threshold tau_c (finite, in [0, 1))",
            });
        }
        if self.cells > crate::blob::MAX_TAU_C_CELLS {
            return Err(Error::Unsupported {
                what: "coarse threshold grid tau_c_cells (at most 2^24 cells)",
            });
        }
        Ok(self)
    }

    /// The threshold on a grid of `n` cells per image: `tau_c` up to `cells` cells (or at every
    /// grid when `cells` is 0), `tau_c (cells / n)^2` above, computed in f64 (`r = cells / n`,
    /// then `tau_c r r`) and rounded once to f32.
    pub fn at(self, n: usize) -> f32 {
        if self.cells == 0 || n <= self.cells as usize {
            self.tau_c
        } else {
            let r = self.cells as f64 / n as f64;
            (self.tau_c as f64 * r * r) as f32
        }
    }
}

pub struct CoarseMatching {
    d: usize,
    scale: f32,
    threshold: CoarseThreshold,
    border: usize,
}

impl CoarseMatching {
    /// The coarse threshold (the model's until [`CoarseMatching::set_threshold`]).
    pub fn threshold(&self) -> CoarseThreshold {
        self.threshold
    }

    /// Sets the threshold (checked by the matchers' `set_coarse_threshold`).
    pub(crate) fn set_threshold(&mut self, threshold: CoarseThreshold) {
        self.threshold = threshold;
    }

    pub fn new(cfg: &Config) -> Self {
        CoarseMatching {
            d: cfg.d_model,
            scale: 1.0 / (cfg.d_model as f32 * cfg.tau),
            threshold: CoarseThreshold::of(cfg),
            border: cfg.border_rm,
        }
    }

    /// Writes coarse matches `(i, j, P)` into the first three fields of the records `coarse`
    /// (`[N8]` [`CoarseMatch`]) and returns their number. `stats` is `STATS_ARRAYS * N8`.
    /// Traces `sim` and `conf` row by row and `match_i`, `match_j`, `match_conf` per match.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        xa: &[f32],
        xb: &[f32],
        h8: usize,
        w8: usize,
        stats: &mut [f32],
        coarse: &mut [CoarseMatch],
        tr: &mut impl Trace,
    ) -> Result<usize, Error> {
        let n = h8 * w8;
        check_buffers(stats, coarse, n)?;
        let mut s = stats_scratch(stats, n);
        let trace_rows = tr.wants_tensors();
        dual_softmax_mnn_traced_f32(
            xa,
            xb,
            self.d,
            self.scale,
            &mut s,
            trace_rows,
            |i, srow, prow| {
                for (name, data) in [("sim", srow), ("conf", prow)] {
                    tr.tensor(name, TraceData::MatRow { n, m: n, i, data });
                }
            },
        );
        if trace_rows {
            // The golden statistics: log-sum-exp of S per row and column, max/argmax of P.
            for (lse, max, sum) in [
                (&mut *s.s_row, &*s.row_max, &*s.row_sum),
                (&mut *s.p_row, &*s.col_max, &*s.col_sum),
            ] {
                for (l, (&mx, &sm)) in lse.iter_mut().zip(max.iter().zip(sum)) {
                    *l = mx + math::ln(sm);
                }
            }
            tr.tensor("sim_row_lse", TraceData::Vector { data: s.s_row });
            tr.tensor("sim_col_lse", TraceData::Vector { data: s.p_row });
            tr.tensor("conf_row_max", TraceData::Vector { data: s.row_best });
            tr.tensor("conf_row_argmax", TraceData::Vector { data: s.row_arg });
            tr.tensor("conf_col_max", TraceData::Vector { data: s.col_best });
            tr.tensor("conf_col_argmax", TraceData::Vector { data: s.col_arg });
        }
        let n_matches = select_mnn(
            &s,
            (h8, w8, self.border),
            self.threshold.at(n),
            coarse,
            |k, rec| {
                if tr.wants_tensors() {
                    for (name, v) in [
                        ("match_i", rec.i as f32),
                        ("match_j", rec.j as f32),
                        ("match_conf", rec.p),
                    ] {
                        tr.tensor(name, TraceData::MatchRow { k, data: &[v] });
                    }
                }
            },
        );
        Ok(n_matches)
    }
}

/// That `stats` holds the dual softmax's arrays for `n` cells and `coarse` a record per cell.
pub(crate) fn check_buffers(stats: &[f32], coarse: &[CoarseMatch], n: usize) -> Result<(), Error> {
    if stats.len() < STATS_ARRAYS * n || coarse.len() < n {
        return Err(Error::BufferTooSmall {
            needed: STATS_ARRAYS * n,
            got: stats.len().min(STATS_ARRAYS * coarse.len()),
        });
    }
    Ok(())
}

/// The dual softmax's arrays in `stats` (`STATS_ARRAYS` of `n`), for the float and the int8
/// matching.
pub(crate) fn stats_scratch(stats: &mut [f32], n: usize) -> DualSoftmaxScratch<'_> {
    let mut parts = stats.chunks_exact_mut(n);
    let mut next = || parts.next().unwrap_or_default();
    DualSoftmaxScratch {
        row_max: next(),
        row_sum: next(),
        col_max: next(),
        col_sum: next(),
        row_best: next(),
        row_arg: next(),
        col_best: next(),
        col_arg: next(),
        s_row: next(),
        p_row: next(),
    }
}

/// Mutual nearest neighbours of the dual softmax's statistics `s` with `P > tau`, both cells at
/// least `border` cells inside the `h8 x w8` grid, as `(i, j, P)` records into `coarse` (in A
/// cell order; `on_match(k, record)` after each); returns their number. The float and the int8
/// matching share it.
pub(crate) fn select_mnn(
    s: &DualSoftmaxScratch<'_>,
    (h8, w8, border): (usize, usize, usize),
    tau: f32,
    coarse: &mut [CoarseMatch],
    mut on_match: impl FnMut(usize, &CoarseMatch),
) -> usize {
    let n = h8 * w8;
    let inside = |cell: usize| {
        let (r, c) = (cell / w8, cell % w8);
        r >= border && r + border < h8 && c >= border && c + border < w8
    };
    let mut n_matches = 0;
    for i in 0..n {
        let j = s.row_arg[i] as usize;
        let p = s.row_best[i];
        if j < n && s.col_arg[j] as usize == i && p > tau && inside(i) && inside(j) {
            let rec = &mut coarse[n_matches];
            *rec = CoarseMatch {
                i: i as u32,
                j: j as u32,
                p,
                ..CoarseMatch::default()
            };
            on_match(n_matches, rec);
            n_matches += 1;
        }
    }
    n_matches
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_threshold_holds_up_to_its_grid_and_falls_as_the_uniform_level_above() {
        let t = CoarseThreshold {
            tau_c: 0.2,
            cells: 1200,
        };
        for n in [1, 300, 1199, 1200] {
            assert_eq!(t.at(n), 0.2);
        }
        assert_eq!(t.at(2400), 0.05);
        assert_eq!(t.at(4800), 0.2 / 16.0);
        // Rounded once from the f64 product (as `coarse_threshold` in model.py).
        let r = 1200.0 / 4779.0;
        assert_eq!(t.at(4779), (0.2f32 as f64 * r * r) as f32);
        let fixed = CoarseThreshold {
            tau_c: 0.2,
            cells: 0,
        };
        assert_eq!(fixed.at(1 << 24), 0.2);
        assert!(t.at(usize::MAX) >= 0.0);
    }

    #[test]
    fn check_refuses_what_is_not_a_threshold() {
        let ok = |tau_c, cells| CoarseThreshold { tau_c, cells }.check().is_ok();
        assert!(ok(0.0, 0) && ok(0.2, 1200) && ok(0.999, crate::blob::MAX_TAU_C_CELLS));
        assert!(!ok(1.0, 0) && !ok(-0.01, 0) && !ok(f32::NAN, 0) && !ok(f32::INFINITY, 0));
        assert!(!ok(0.2, crate::blob::MAX_TAU_C_CELLS + 1));
    }
}
