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
//! * [`dcmi`]: [`DcmiCamera`](dcmi::DcmiCamera), the `CameraDma` of an STM32 DCMI + DMA
//!   stream in byte-select mode (gray frames straight from a YUYV sensor), with the cache
//!   maintenance of a Cortex-M7; written against [`DcmiHw`](dcmi::DcmiHw), the handful of
//!   register operations that the board crate implements, so its logic is tested here.
//! * [`sccb`]: the OmniVision control port over any embedded-hal 1.0
//!   [`I2c`](embedded_hal::i2c::I2c) bus and the set-up sequence every sensor shares;
//!   [`ov7670`] and [`ov7725`] (the OpenMV Cam H7's sensor): their QVGA YUV 4:2:2 tables.
//! * [`yuv`]: the gray (luma) plane out of the YUYV stream, which is what the matcher eats.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

pub mod dcmi;
pub mod dma;
pub mod ov7670;
pub mod ov7725;
pub mod sccb;
pub mod yuv;
