//! Property suite of the quantized similarity kernels (see `crate::quant::testing`).
