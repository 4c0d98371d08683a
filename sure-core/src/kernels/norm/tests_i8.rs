//! Property suite of the quantized norm kernels (see `crate::quant::testing`).
