//! A [`CameraDma`] for QEMU: "captures" frames by reading them from a host file over
//! semihosting, one whole frame per capture, in file order. The file is raw 8-bit gray frames
//! back to back (what a DCMI in byte-select mode would deliver from the OV7670's luma).
//!
//! A capture completes at the first [`poll`](CameraDma::poll) after
//! [`start`](CameraDma::start), since the semihosting read is synchronous; the rest of the
//! double-buffering sequence is the same as on hardware.
//!
//! [`Camera`] is the camera the matcher firmware runs: a [`QemuCamera`] inside a
//! [`FaultyCamera`], which spoils captures on the [`FaultPlan`] of the command line's
//! `faults=` argument ([`parse_fault_plan`]; none without it). [`outcome`] sorts a capture
//! error into the end of the stream, a fault of one capture, or a state the loop cannot go on
//! from.

use crate::hostfs;
use sure_camera::dma::{self, CameraDma, Fault, FaultError, FaultPlan, FaultyCamera, FrameBuf};
pub use sure_match_loop::Outcome;

/// The matcher's camera: frames from a host file, spoiled on a [`FaultPlan`].
pub type Camera = FaultyCamera<QemuCamera>;

/// A capture error of [`Camera`] through [`dma::Capture`].
pub type CaptureError = dma::Error<FaultError<Error>>;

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

    /// This camera, spoiling captures on `plan`.
    pub fn with_faults(self, plan: FaultPlan) -> Camera {
        FaultyCamera::new(self, plan)
    }
}

/// The fault schedule of a `faults=` command-line argument, `None` if `arg` is not one:
///
/// * `faults=N`: a fault on every `N`-th capture (captures `N-1`, `2N-1`, ... counted from 0),
///   cycling through timeout, short, torn, dma, abort ([`FaultPlan::Every`]); `faults=0` is no
///   fault;
/// * `faults=N:KIND`: the one class `KIND` ([`Fault::name`]) on every `N`-th capture.
pub fn parse_fault_plan(arg: &str) -> Option<FaultPlan> {
    let spec = arg.strip_prefix("faults=")?;
    let (period, kind) = match spec.split_once(':') {
        Some((p, k)) => (p, Some(Fault::from_name(k)?)),
        None => (spec, None),
    };
    let period = period.parse::<u32>().ok()?;
    Some(match (period, kind) {
        (0, _) => FaultPlan::Never,
        (period, None) => FaultPlan::Every { period },
        (period, Some(fault)) => FaultPlan::EveryWith { period, fault },
    })
}

/// Sorts a capture error (see [`Outcome`]). The file's incomplete last frame counts as a short
/// frame (the next capture meets the end of the file); a refused start as an interface error.
pub fn outcome(e: &CaptureError) -> Outcome {
    use dma::Error as E;
    match e {
        E::Dma(FaultError::Camera(Error::EndOfStream)) => Outcome::EndOfStream,
        E::Timeout { .. } => Outcome::Fault(Fault::Timeout),
        E::ShortFrame { .. } | E::Dma(FaultError::Camera(Error::ShortFrame { .. })) => {
            Outcome::Fault(Fault::ShortFrame)
        }
        E::TornFrame => Outcome::Fault(Fault::TornFrame),
        E::Dma(FaultError::Injected(f)) => Outcome::Fault(*f),
        E::Dma(FaultError::Camera(Error::Busy) | FaultError::Busy) => {
            Outcome::Fault(Fault::DmaError)
        }
        E::NoFreeBuffer | E::ForeignFrame | E::BufferLength { .. } => Outcome::Fatal,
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
