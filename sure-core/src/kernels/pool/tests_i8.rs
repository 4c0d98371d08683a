//! Property suite of the quantized pool kernels (see `crate::quant::testing`).
