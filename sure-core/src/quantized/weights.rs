//! The weights of the quantized matcher: [`FloatWeight`] (the f32 and f16 element types with
//! their kernels) and [`Resolver`], which finds, checks and views every tensor of an int8 or
//! float blob once, at [`QuantMatcher::new`](super::QuantMatcher::new) (each accessor names
//! what is wrong), and [`QWeight`], an int8 weight with its scales and requantization.

use half::f16;

use crate::blob::{DType, Model, Tensor, TensorKey};
use crate::error::{BlobError, Error};
use crate::kernels;
use crate::quant::Requant;

use super::arena::cast;
use super::sites::{self, Site};

/// A weight element type of the float paths (f32 or f16), with its kernels.
pub trait FloatWeight: Copy + 'static {
    /// The tensor's data as `Self`, if it has this dtype.
    fn view<'a>(t: &Tensor<'a>) -> Option<&'a [Self]>;
    #[allow(clippy::too_many_arguments)]
    fn conv3x3_row(
        rows: [Option<&[f32]>; 3],
        c_in: usize,
        w_in: usize,
        stride: usize,
        w: &[Self],
        b: &[Self],
        relu: bool,
        out: &mut [f32],
    );
    #[allow(clippy::too_many_arguments)]
    fn conv3x3_row_u8(
        rows: [Option<&[u8]>; 3],
        w_in: usize,
        stride: usize,
        w: &[Self],
        b: &[Self],
        relu: bool,
        tmp: &mut [f32],
        out: &mut [f32],
    );
    fn linear(x: &[f32], w: &[Self], b: Option<&[Self]>, out: &mut [f32]);
    fn layer_norm(x: &mut [f32], gamma: &[Self], beta: &[Self], eps: f32);
    fn aggregate_dw(
        x: &[f32],
        h: usize,
        w: usize,
        d: usize,
        agg: usize,
        weight: &[Self],
        out: &mut [f32],
    );
}

/// `FloatWeight` for `$t`: `view` as given, the kernels by their names' suffix (`_f32`, `_f16`).
macro_rules! float_weight {
    ($t:ty, $view:expr, $conv:ident, $conv_u8:ident, $linear:ident, $norm:ident, $agg:ident) => {
        impl FloatWeight for $t {
            fn view<'a>(t: &Tensor<'a>) -> Option<&'a [$t]> {
                $view(t)
            }
            fn conv3x3_row(
                rows: [Option<&[f32]>; 3],
                c_in: usize,
                w_in: usize,
                stride: usize,
                w: &[$t],
                b: &[$t],
                relu: bool,
                out: &mut [f32],
            ) {
                kernels::conv3x3::$conv(rows, c_in, w_in, stride, w, b, relu, out)
            }
            fn conv3x3_row_u8(
                rows: [Option<&[u8]>; 3],
                w_in: usize,
                stride: usize,
                w: &[$t],
                b: &[$t],
                relu: bool,
                tmp: &mut [f32],
                out: &mut [f32],
            ) {
                kernels::conv3x3::$conv_u8(rows, w_in, stride, w, b, relu, tmp, out)
            }
            fn linear(x: &[f32], w: &[$t], b: Option<&[$t]>, out: &mut [f32]) {
                kernels::linear::$linear(x, w, b, out)
            }
            fn layer_norm(x: &mut [f32], gamma: &[$t], beta: &[$t], eps: f32) {
                kernels::norm::$norm(x, gamma, beta, eps)
            }
            fn aggregate_dw(
                x: &[f32],
                h: usize,
                w: usize,
                d: usize,
                agg: usize,
                weight: &[$t],
                out: &mut [f32],
            ) {
                kernels::pool::$agg(x, h, w, d, agg, weight, out)
            }
        }
    };
}

float_weight!(
    f32,
    |t: &Tensor<'a>| t.as_f32(),
    conv3x3_row_f32,
    conv3x3_row_u8_f32,
    linear_f32,
    layer_norm_f32,
    aggregate_dw_f32
);
float_weight!(
    f16,
    |t: &Tensor<'a>| if t.dtype == DType::F16 {
        cast::f16_slice(t.data)
    } else {
        None
    },
    conv3x3_row_f16,
    conv3x3_row_u8_f16,
    linear_f16,
    layer_norm_f16,
    aggregate_dw_f16
);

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
        let t = self
            .model
            .get(key)
            .ok_or(BlobError::MissingTensor { key })?;
        W::view(&t).ok_or(Error::WeightDtype { key })
    }

    fn aux(&self, key: TensorKey, suffix: &str) -> Result<Tensor<'m>, Error> {
        self.model
            .tensor(sites::aux_name(key, suffix).as_str())
            .ok_or(BAD_QUANT)
    }

    /// Rows of `quant` tensors must be `c_out` long.
    fn rq(&self, key: TensorKey, suffix: &str, c_out: usize) -> Result<&'m [Requant], Error> {
        let t = self.aux(key, suffix)?;
        let r = if t.dtype == DType::I32 {
            cast::requant_slice(t.data)
        } else {
            None
        };
        r.filter(|r| r.len() == c_out).ok_or(BAD_QUANT)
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
        let t = self
            .model
            .get(key)
            .ok_or(BlobError::MissingTensor { key })?;
        if t.dtype != DType::I8 {
            return Err(Error::WeightDtype { key });
        }
        let c_out = t.shape[0] as usize;
        let b = match bias {
            Some(bk) => {
                let bt = self
                    .model
                    .get(bk)
                    .ok_or(BlobError::MissingTensor { key: bk })?;
                let v = if bt.dtype == DType::I32 {
                    cast::i32_slice(bt.data)
                } else {
                    None
                };
                Some(v.ok_or(Error::WeightDtype { key: bk })?)
            }
            None => None,
        };
        let ws = self.aux(key, "wscale")?;
        let wscale = ws
            .as_f32()
            .filter(|s| s.len() == c_out && s.iter().all(|v| v.is_finite() && *v > 0.0))
            .ok_or(BAD_QUANT)?;
        Ok(QWeight {
            w: cast::i8_slice(t.data),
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
        let r = if t.dtype == DType::I32 {
            cast::requant_slice(t.data)
        } else {
            None
        };
        r.filter(|r| r.len() == 2 * n).ok_or(BAD_QUANT)
    }
}
