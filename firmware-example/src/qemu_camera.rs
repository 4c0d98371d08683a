//! A [`CameraDma`] for QEMU: "captures" frames by reading them from a host file over
//! semihosting, one whole frame per capture, in file order. The file is raw 8-bit gray frames
//! back to back (what a DCMI in byte-select mode would deliver from the OV7670's luma).
//!
//! A capture completes at the first [`poll`](CameraDma::poll) after
//! [`start`](CameraDma::start), since the semihosting read is synchronous; the rest of the
//! double-buffering sequence is the same as on hardware.

use crate::hostfs;
use sure_camera::dma::{CameraDma, FrameBuf};

/// What the QEMU camera can report.
#[derive(Clone, Copy, Debug, PartialEq, Eq, defmt::Format)]
pub enum Error {
    /// A capture was started while another one was running.
    Busy,
    /// The file has no more frames.
    EndOfStream,
    /// The file ended in the middle of a frame.
    ShortFrame {
        /// Bytes of the last, incomplete frame.
        bytes: usize,
    },
}

/// Frames from a host file.
pub struct QemuCamera {
    file: hostfs::File,
    frame_len: usize,
    running: Option<FrameBuf>,
}

impl QemuCamera {
    /// Opens `path` (NUL-terminated) as a stream of `frame_len`-byte frames.
    pub fn open(path: &str, frame_len: usize) -> Result<Self, hostfs::Error> {
        let file = hostfs::open(path, hostfs::mode::R_BINARY)?;
        Ok(Self {
            file,
            frame_len,
            running: None,
        })
    }

    /// Number of whole frames in the file.
    pub fn frames_in_file(&self) -> usize {
        self.file.len() / self.frame_len
    }
}

impl CameraDma for QemuCamera {
    type Error = Error;

    fn frame_len(&self) -> usize {
        self.frame_len
    }

    fn start(&mut self, buf: FrameBuf) -> Result<(), (FrameBuf, Error)> {
        if self.running.is_some() {
            return Err((buf, Error::Busy));
        }
        self.running = Some(buf);
        Ok(())
    }

    fn poll(&mut self) -> Result<Option<FrameBuf>, Error> {
        let Some(buf) = self.running.take() else {
            return Ok(None);
        };
        match self.file.read(buf) {
            n if n == buf.len() => Ok(Some(buf)),
            0 => {
                self.running = Some(buf);
                Err(Error::EndOfStream)
            }
            bytes => {
                self.running = Some(buf);
                Err(Error::ShortFrame { bytes })
            }
        }
    }

    fn abort(&mut self) -> Option<FrameBuf> {
        self.running.take()
    }
}

/// A busy-wait [`DelayNs`](embedded_hal::delay::DelayNs) that leaves SysTick to
/// [`crate::icount`]. Under `-icount shift=0` one instruction is 1 ns of virtual time.
pub struct SpinDelay;

impl embedded_hal::delay::DelayNs for SpinDelay {
    fn delay_ns(&mut self, ns: u32) {
        cortex_m::asm::delay(ns.max(1));
    }
}
