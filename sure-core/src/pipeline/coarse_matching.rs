//! Coarse matching: `S = <a_i, b_j> / (d tau)`, dual softmax, mutual nearest neighbours with
//! `P > tau_c` off the border (`select_coarse_matches` in `tools/sure_ref/model.py`), in
//! O(N) memory (`kernels::similarity`). Matches come out ordered by A cell index.

use crate::arena::{MATCH_FLOATS, STATS_ARRAYS};
use crate::config::Config;
use crate::error::Error;
use crate::kernels::similarity::{dual_softmax_mnn_traced_f32, DualSoftmaxScratch};
use crate::math;
use crate::pipeline::trace::{Trace, TraceData};

pub struct CoarseMatching {
    d: usize,
    scale: f32,
    tau_c: f32,
    border: usize,
}

impl CoarseMatching {
    pub fn new(cfg: &Config) -> Self {
        CoarseMatching {
            d: cfg.d_model,
            scale: 1.0 / (cfg.d_model as f32 * cfg.tau),
            tau_c: cfg.tau_c,
            border: cfg.border_rm,
        }
    }

    /// Writes coarse matches `(i, j, P)` into the first three fields of the records `coarse`
    /// (`[N8][MATCH_FLOATS]`) and returns their number. `stats` is `STATS_ARRAYS * N8`.
    /// Traces `sim` and `conf` row by row and `match_i`, `match_j`, `match_conf` per match.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        xa: &[f32],
        xb: &[f32],
        h8: usize,
        w8: usize,
        stats: &mut [f32],
        coarse: &mut [f32],
        tr: &mut impl Trace,
    ) -> Result<usize, Error> {
        let n = h8 * w8;
        if stats.len() < STATS_ARRAYS * n || coarse.len() < MATCH_FLOATS * n {
            return Err(Error::Internal { code: 30 });
        }
        let mut parts = stats.chunks_exact_mut(n);
        let mut next = || parts.next().unwrap_or_default();
        let mut s = DualSoftmaxScratch {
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
        };
        let trace_rows = tr.wants_tensors();
        dual_softmax_mnn_traced_f32(
            xa,
            xb,
            self.d,
            self.scale,
            &mut s,
            trace_rows,
            |i, srow, prow| {
                tr.tensor(
                    "sim",
                    TraceData::MatRow {
                        n,
                        m: n,
                        i,
                        data: srow,
                    },
                );
                tr.tensor(
                    "conf",
                    TraceData::MatRow {
                        n,
                        m: n,
                        i,
                        data: prow,
                    },
                );
            },
        );
        if trace_rows {
            // The golden statistics: log-sum-exp of S per row and column, max/argmax of P.
            for (lse, (&mx, &sm)) in s
                .s_row
                .iter_mut()
                .zip(s.row_max.iter().zip(s.row_sum.iter()))
            {
                *lse = mx + math::ln(sm);
            }
            for (lse, (&mx, &sm)) in s
                .p_row
                .iter_mut()
                .zip(s.col_max.iter().zip(s.col_sum.iter()))
            {
                *lse = mx + math::ln(sm);
            }
            tr.tensor("sim_row_lse", TraceData::Vector { data: s.s_row });
            tr.tensor("sim_col_lse", TraceData::Vector { data: s.p_row });
            tr.tensor("conf_row_max", TraceData::Vector { data: s.row_best });
            tr.tensor("conf_row_argmax", TraceData::Vector { data: s.row_arg });
            tr.tensor("conf_col_max", TraceData::Vector { data: s.col_best });
            tr.tensor("conf_col_argmax", TraceData::Vector { data: s.col_arg });
        }
        let inside = |cell: usize| {
            let (r, c) = (cell / w8, cell % w8);
            r >= self.border && r + self.border < h8 && c >= self.border && c + self.border < w8
        };
        let mut n_matches = 0;
        for i in 0..n {
            let j = s.row_arg[i] as usize;
            let p = s.row_best[i];
            if j < n && s.col_arg[j] as usize == i && p > self.tau_c && inside(i) && inside(j) {
                let rec = &mut coarse[n_matches * MATCH_FLOATS..(n_matches + 1) * MATCH_FLOATS];
                rec[0] = i as f32;
                rec[1] = j as f32;
                rec[2] = p;
                if tr.wants_tensors() {
                    tr.tensor(
                        "match_i",
                        TraceData::MatchRow {
                            k: n_matches,
                            data: &rec[0..1],
                        },
                    );
                    tr.tensor(
                        "match_j",
                        TraceData::MatchRow {
                            k: n_matches,
                            data: &rec[1..2],
                        },
                    );
                    tr.tensor(
                        "match_conf",
                        TraceData::MatchRow {
                            k: n_matches,
                            data: &rec[2..3],
                        },
                    );
                }
                n_matches += 1;
            }
        }
        Ok(n_matches)
    }
}
