//! Property suite of the quantized linear kernels (see `crate::quant::testing`).
