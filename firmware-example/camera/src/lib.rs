//! The camera side of the `sure` firmware, kept free of any MCU crate so that it is tested on
//! the host:
//!
//! * [`dma`]: the [`CameraDma`](dma::CameraDma) trait, the shape of a parallel-camera
//!   interface with DMA (STM32 DCMI + DMA stream, i.MX RT CSI), and
//!   [`Capture`](dma::Capture), which rotates a few frame buffers through it so that the
//!   matcher works on one frame while the next one fills, and drops a faulty capture (timeout,
//!   short or torn frame, interface error) without losing a buffer;
//!   [`FaultyCamera`](dma::FaultyCamera) injects such faults on a fixed
//!   [`FaultPlan`](dma::FaultPlan), on the host and on the target alike.
//! * [`ov7670`]: set-up of an OmniVision OV7670 for QVGA YUV 4:2:2 over any embedded-hal 1.0
//!   [`I2c`](embedded_hal::i2c::I2c) bus (the sensor's SCCB port).
//! * [`yuv`]: the gray (luma) plane out of the YUYV stream, which is what the matcher eats.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

pub mod dma;
pub mod ov7670;
pub mod yuv;
