//! Property suite of the quantized softmax kernels (see `crate::quant::testing`).
