//! Coarse matching of the int8 path: `S = <a_i, b_j> s_x^2 / (d tau)` from exact int32 dot
//! products, dual softmax (f32 island, `kernels::similarity::dual_softmax_mnn_i8`), mutual
//! nearest neighbours with `P` above the coarse threshold off the border, as [`crate::pipeline::coarse_matching`].
//! (Float models use the reference's stage directly.)

use crate::arena::STATS_ARRAYS;
use crate::config::Config;
use crate::error::Error;
use crate::kernels::similarity::dual_softmax_mnn_i8_fast;
use crate::pipeline::coarse_matching::{
    check_buffers, select_mnn, stats_scratch, CoarseMatch, CoarseThreshold,
};
use crate::quantized::Site;

pub struct Int8Matching {
    d: usize,
    scale: f32,
    threshold: CoarseThreshold,
    border: usize,
}

impl Int8Matching {
    /// Sets the threshold (checked by [`crate::quantized::QuantMatcher::set_coarse_threshold`]).
    pub(crate) fn set_threshold(&mut self, threshold: CoarseThreshold) {
        self.threshold = threshold;
    }

    /// Not set up yet.
    pub(crate) const EMPTY: Int8Matching = Int8Matching {
        d: 0,
        scale: 0.0,
        threshold: CoarseThreshold {
            tau_c: 0.0,
            cells: 0,
        },
        border: 0,
    };

    pub fn new(cfg: &Config, scales: &[f32]) -> Self {
        let s_x = scales[Site::Out(cfg.n_layers.saturating_sub(1)).index(cfg)];
        let s_x = if cfg.n_layers == 0 {
            scales[Site::Block(cfg.n_blocks() - 1).index(cfg)]
        } else {
            s_x
        };
        Int8Matching {
            d: cfg.d_model,
            scale: (s_x as f64 * s_x as f64 / (cfg.d_model as f64 * cfg.tau as f64)) as f32,
            threshold: CoarseThreshold::of(cfg),
            border: cfg.border_rm,
        }
    }

    /// The dual softmax of the `n` cells' features: row and column maxima of P and their
    /// arguments into `stats` (`STATS_ARRAYS * n` f32), exact wherever they exceed `tau_c`
    /// (`kernels::similarity`'s int8 island evaluates P only at the candidates). Reads the features only here, so that the
    /// coarse records may lie over them afterwards.
    pub fn scores(&self, xa: &[i8], xb: &[i8], n: usize, stats: &mut [f32]) -> Result<(), Error> {
        Error::check_buffer(STATS_ARRAYS * n, stats.len())?;
        Error::check_buffer(n * self.d, xa.len().min(xb.len()))?;
        let mut s = stats_scratch(stats, n);
        dual_softmax_mnn_i8_fast(
            &xa[..n * self.d],
            &xb[..n * self.d],
            self.d,
            self.scale,
            self.threshold.at(n),
            &mut s,
        );
        Ok(())
    }

    /// Mutual nearest neighbours with `P > tau_c` off the border, from the statistics of
    /// [`Int8Matching::scores`], as `(i, j, P)` records into `coarse`; returns their number.
    pub fn select(
        &self,
        h8: usize,
        w8: usize,
        stats: &mut [f32],
        coarse: &mut [CoarseMatch],
    ) -> Result<usize, Error> {
        let n = h8 * w8;
        check_buffers(stats, coarse, n)?;
        let s = stats_scratch(stats, n);
        let n_matches = select_mnn(
            &s,
            (h8, w8, self.border),
            self.threshold.at(n),
            coarse,
            |_, _| {},
        );
        Ok(n_matches)
    }
}
