//! The weights of the quantized matcher: [`FloatWeight`] (the f32 and f16 element types of
//! the float kernels) and [`Resolver`], which finds, checks and views every tensor of an int8 or
//! float blob once, at [`QuantMatcher::new`](super::QuantMatcher::new) (each accessor names
//! what is wrong), and [`QWeight`], an int8 weight with its scales and requantization.

use half::f16;

use crate::blob::{DType, Model, Tensor, TensorKey};
use crate::error::Error;
use crate::kernels;
use crate::quant::Requant;

use super::sites::{self, Site};

/// A weight element type of the float paths (f32 or f16): the float kernels take it
/// ([`kernels::Weight`]), and a blob's tensor is viewed as it.
pub trait FloatWeight: kernels::Weight {
    /// The tensor's data as `Self`, if it has this dtype.
    fn view<'a>(t: &Tensor<'a>) -> Option<&'a [Self]>;
}

impl FloatWeight for f32 {
    fn view<'a>(t: &Tensor<'a>) -> Option<&'a [f32]> {
        t.as_f32()
    }
}

impl FloatWeight for f16 {
    fn view<'a>(t: &Tensor<'a>) -> Option<&'a [f16]> {
        t.view(DType::F16)
    }
}

/// The tensor as requantization pairs, if it is i32 data of whole pairs and every pair is valid
/// ([`Requant::from_words`]).
fn requants<'a>(t: &Tensor<'a>) -> Option<&'a [Requant]> {
    let words: &[i32] = t.view(DType::I32)?;
    let valid = words.len().is_multiple_of(2)
        && words
            .chunks_exact(2)
            .all(|w| Requant::from_words([w[0], w[1]]).is_some());
    valid
        .then(|| bytemuck::try_cast_slice(t.data).ok())
        .flatten()
}

/// Resolves tensors of an int8 or float blob (every accessor names what is wrong).
pub(crate) struct Resolver<'r, 'm> {
    pub model: &'r Model<'m>,
}

/// An int8 weight with its per-channel scales and (if it has one) its requantization.
#[derive(Clone, Copy, Default)]
pub(crate) struct QWeight<'w> {
    pub w: &'w [i8],
    pub b: Option<&'w [i32]>,
    pub wscale: &'w [f32],
    pub rq: &'w [Requant],
    pub rqn: &'w [Requant],
}

impl QWeight<'_> {
    /// No weight (an unused slot of a fixed-capacity table).
    pub const EMPTY: QWeight<'static> = QWeight {
        w: &[],
        b: None,
        wscale: &[],
        rq: &[],
        rqn: &[],
    };
}

const BAD_QUANT: Error = Error::Unsupported {
    what: "int8 blob: missing or malformed quantization tensor (.wscale, .rq, .rqn, quant.*)",
};

impl<'m> Resolver<'_, 'm> {
    pub fn float<W: FloatWeight>(&self, key: TensorKey) -> Result<&'m [W], Error> {
        W::view(&self.model.require(key)?).ok_or(Error::WeightDtype { key })
    }

    fn aux(&self, key: TensorKey, suffix: &str) -> Result<Tensor<'m>, Error> {
        self.model
            .tensor(sites::aux_name(key, suffix).as_str())
            .ok_or(BAD_QUANT)
    }

    /// Rows of `quant` tensors must be `c_out` long.
    fn rq(&self, key: TensorKey, suffix: &str, c_out: usize) -> Result<&'m [Requant], Error> {
        requants(&self.aux(key, suffix)?)
            .filter(|r| r.len() == c_out)
            .ok_or(BAD_QUANT)
    }

    /// The int8 weight `key` (and its bias `bias`, if any); `rq`/`rqn`: which requantizations
    /// it has.
    pub fn qweight(
        &self,
        key: TensorKey,
        bias: Option<TensorKey>,
        rq: bool,
        rqn: bool,
    ) -> Result<QWeight<'m>, Error> {
        let t = self.model.require(key)?;
        let w = t.view(DType::I8).ok_or(Error::WeightDtype { key })?;
        let c_out = t.shape[0] as usize;
        let b = match bias {
            Some(bk) => Some(
                self.model
                    .require(bk)?
                    .view(DType::I32)
                    .ok_or(Error::WeightDtype { key: bk })?,
            ),
            None => None,
        };
        let ws = self.aux(key, "wscale")?;
        let wscale = ws
            .as_f32()
            .filter(|s| s.len() == c_out && s.iter().all(|v| v.is_finite() && *v > 0.0))
            .ok_or(BAD_QUANT)?;
        Ok(QWeight {
            w,
            b,
            wscale,
            rq: if rq { self.rq(key, "rq", c_out)? } else { &[] },
            rqn: if rqn {
                self.rq(key, "rqn", c_out)?
            } else {
                &[]
            },
        })
    }

    /// `quant.act_scale`, every entry finite and positive.
    pub fn act_scales(&self) -> Result<&'m [f32], Error> {
        let n = Site::count(self.model.config());
        let t = self.model.tensor(sites::ACT_SCALE).ok_or(BAD_QUANT)?;
        t.as_f32()
            .filter(|s| s.len() == n && s.iter().all(|v| v.is_finite() && *v > 0.0))
            .ok_or(BAD_QUANT)
    }

    /// `quant.layer_rq` as `[n_layers][2]` requantizations.
    pub fn layer_rq(&self) -> Result<&'m [Requant], Error> {
        let n = self.model.config().n_layers;
        let t = self.model.tensor(sites::LAYER_RQ).ok_or(BAD_QUANT)?;
        requants(&t).filter(|r| r.len() == 2 * n).ok_or(BAD_QUANT)
    }
}
