//! A [`CameraDma`] over an STM32 DCMI with a DMA stream, written against the few register
//! operations it needs ([`DcmiHw`]) so that its logic (buffer checks, completion and fault
//! classes, cache maintenance order) is tested on the host; the board crate implements
//! [`DcmiHw`] over the chip's registers (`firmware-example/stm32h7`).
//!
//! # Mode
//!
//! Snapshot mode (one frame per capture, the DCMI stops at the next VSYNC), 8-bit data,
//! byte select: the DCMI keeps every other byte, starting with the first of each line, so a
//! sensor that sends Y U Y V (OV7725 [`crate::ov7725`], OV7670 [`crate::ov7670`]) delivers the
//! luma plane, `width x height` bytes, which is the gray frame the matcher takes without a
//! copy. The DMA moves 32-bit words from the DCMI data register into the buffer.
//!
//! # Completion
//!
//! The DCMI raises FRAME at the end of the frame, OVR when its FIFO overflowed (the DMA fell
//! behind, or the frame was longer than the buffer, which stops the DMA at its count), ERR on
//! a synchronisation error; the DMA stream raises TE on a bus error. A capture is complete once
//! the DCMI has ended the frame (FRAME, OVR or ERR): FRAME alone with the DMA count at zero is
//! a whole frame ([`Completion::Whole`]), fewer words than the buffer is a short frame (the
//! sensor's frame was smaller than configured), OVR or ERR is a torn frame. A DMA transfer
//! error is an error of [`CameraDma::poll`].
//!
//! # Caches
//!
//! The Cortex-M7's D-cache does not see DMA writes. The frame buffers stay cacheable (the
//! matcher reads every pixel several times) and are maintained by address around each
//! capture: cleaned and invalidated before the DMA gets them (no dirty line may be written back
//! over the frame later), invalidated again when the capture ends (lines the core fetched
//! speculatively during the transfer are dropped). So a buffer must start on a 32-byte cache
//! line and span whole lines ([`Error::Unaligned`]).

use crate::dma::{self, CameraDma, Completion, Fault, FrameBuf};

/// Cortex-M7 D-cache line, the alignment of the frame buffers.
pub const CACHE_LINE: usize = 32;
/// Most items one DMA stream transfer moves (the 16-bit count register).
pub const MAX_DMA_WORDS: usize = 65_535;

/// Flags and counters of a running capture, read in one go.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Status {
    /// DCMI: the frame ended (FRAME).
    pub frame: bool,
    /// DCMI: FIFO overrun (OVR).
    pub overrun: bool,
    /// DCMI: synchronisation error (ERR).
    pub sync_error: bool,
    /// DMA: transfer error (TE).
    pub dma_error: bool,
    /// DMA: words still to be written (the count register).
    pub words_left: usize,
}

/// The register operations of a DCMI capture; implemented by the board crate.
pub trait DcmiHw {
    /// Cleans and invalidates the D-cache lines of `[addr, addr + len)`.
    fn clean_invalidate(&mut self, addr: usize, len: usize);
    /// Invalidates the D-cache lines of `[addr, addr + len)`.
    fn invalidate(&mut self, addr: usize, len: usize);
    /// Clears the flags, programs the DMA stream to write `words` words from the DCMI data
    /// register to `addr`, and starts a snapshot capture.
    fn arm(&mut self, addr: usize, words: usize);
    /// The flags and the DMA count now.
    fn status(&self) -> Status;
    /// Stops the capture and the DMA stream; afterwards no byte of the buffer changes.
    fn disarm(&mut self);
}

/// What the DCMI camera reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// A capture was started while another one was running.
    Busy,
    /// A buffer that does not start on a cache line or does not span whole lines.
    Unaligned {
        /// The buffer's address.
        addr: usize,
        /// Its length.
        len: usize,
    },
    /// The frame is more than one DMA transfer can move.
    TooLong {
        /// Words needed.
        words: usize,
    },
    /// The DMA stream reported a transfer error (bus fault: a buffer the DMA cannot reach,
    /// such as DTCM on the STM32H7).
    Transfer,
}

/// A DCMI camera delivering `width x height` gray frames (byte select, see the module docs).
pub struct DcmiCamera<H> {
    hw: H,
    frame_len: usize,
    running: Option<FrameBuf>,
    completion: Completion,
}

impl<H: DcmiHw> DcmiCamera<H> {
    /// A camera for `width x height` frames of one byte per pixel.
    pub fn new(hw: H, width: usize, height: usize) -> Self {
        Self {
            hw,
            frame_len: width * height,
            running: None,
            completion: Completion::Whole,
        }
    }

    /// The register operations (for the board crate's own use, e.g. to inspect them).
    pub fn hw(&self) -> &H {
        &self.hw
    }
}

impl<H: DcmiHw> CameraDma for DcmiCamera<H> {
    type Error = Error;

    fn frame_len(&self) -> usize {
        self.frame_len
    }

    fn start(&mut self, buf: FrameBuf) -> Result<(), (FrameBuf, Error)> {
        if self.running.is_some() {
            return Err((buf, Error::Busy));
        }
        let (addr, len) = (buf.as_ptr() as usize, buf.len());
        if addr % CACHE_LINE != 0 || len % CACHE_LINE != 0 {
            return Err((buf, Error::Unaligned { addr, len }));
        }
        let words = len / 4;
        if words > MAX_DMA_WORDS {
            return Err((buf, Error::TooLong { words }));
        }
        self.hw.clean_invalidate(addr, len);
        self.hw.arm(addr, words);
        self.completion = Completion::Whole;
        self.running = Some(buf);
        Ok(())
    }

    fn poll(&mut self) -> Result<Option<FrameBuf>, Error> {
        if self.running.is_none() {
            return Ok(None);
        }
        let st = self.hw.status();
        if st.dma_error {
            // The buffer stays with the capture until `abort` (the trait's contract).
            self.hw.disarm();
            return Err(Error::Transfer);
        }
        if !(st.frame || st.overrun || st.sync_error) {
            return Ok(None);
        }
        self.hw.disarm();
        let buf = self.running.take().expect("checked above");
        let written = buf.len().saturating_sub(st.words_left * 4);
        self.completion = if st.overrun || st.sync_error {
            Completion::Torn
        } else if written < buf.len() {
            Completion::Short { bytes: written }
        } else {
            Completion::Whole
        };
        self.hw.invalidate(buf.as_ptr() as usize, buf.len());
        Ok(Some(buf))
    }

    fn abort(&mut self) -> Option<FrameBuf> {
        let buf = self.running.take()?;
        self.hw.disarm();
        self.hw.invalidate(buf.as_ptr() as usize, buf.len());
        Some(buf)
    }

    fn completion(&self) -> Completion {
        self.completion
    }
}

/// The fault class of a capture error of a [`DcmiCamera`] through [`dma::Capture`], or
/// `None` for a state that no later capture mends (a buffer the DMA cannot take, every buffer
/// lent out, a foreign frame): the match loop drops the frame for a fault and stops for `None`.
pub fn fault_of(e: &dma::Error<Error>) -> Option<Fault> {
    use dma::Error as E;
    match e {
        E::Timeout { .. } => Some(Fault::Timeout),
        E::ShortFrame { .. } => Some(Fault::ShortFrame),
        E::TornFrame => Some(Fault::TornFrame),
        E::Dma(Error::Transfer | Error::Busy) => Some(Fault::DmaError),
        E::Dma(Error::Unaligned { .. } | Error::TooLong { .. })
        | E::NoFreeBuffer
        | E::ForeignFrame
        | E::BufferLength { .. } => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dma::{self, Capture};
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use std::cell::RefCell;
    use std::collections::VecDeque;
    use std::rc::Rc;

    /// What the mock hardware was asked to do, in order.
    #[derive(Clone, Debug, PartialEq, Eq)]
    enum Op {
        CleanInvalidate(usize, usize),
        Invalidate(usize, usize),
        Arm(usize, usize),
        Disarm,
    }

    /// A DCMI + DMA whose flags the test sets: `cur` directly, or `ends`, the status each
    /// next capture shows from its first poll on (a capture armed with none queued runs until
    /// the test sets `cur`).
    #[derive(Clone, Default)]
    struct Mock {
        ops: Rc<RefCell<Vec<Op>>>,
        cur: Rc<RefCell<Status>>,
        ends: Rc<RefCell<VecDeque<Status>>>,
    }

    impl DcmiHw for Mock {
        fn clean_invalidate(&mut self, addr: usize, len: usize) {
            self.ops.borrow_mut().push(Op::CleanInvalidate(addr, len));
        }
        fn invalidate(&mut self, addr: usize, len: usize) {
            self.ops.borrow_mut().push(Op::Invalidate(addr, len));
        }
        fn arm(&mut self, addr: usize, words: usize) {
            self.ops.borrow_mut().push(Op::Arm(addr, words));
            *self.cur.borrow_mut() = self.ends.borrow_mut().pop_front().unwrap_or(Status {
                words_left: words,
                ..Status::default()
            });
        }
        fn status(&self) -> Status {
            *self.cur.borrow()
        }
        fn disarm(&mut self) {
            self.ops.borrow_mut().push(Op::Disarm);
        }
    }

    const FRAME: Status = Status {
        frame: true,
        overrun: false,
        sync_error: false,
        dma_error: false,
        words_left: 0,
    };

    /// A cache-line aligned, leaked buffer of `len` bytes.
    fn buffer(len: usize) -> FrameBuf {
        let raw = vec![0u8; len + CACHE_LINE].leak();
        let off = raw.as_ptr().align_offset(CACHE_LINE);
        &mut raw[off..off + len]
    }

    const W: usize = 32;
    const H: usize = 4;

    #[test]
    fn a_whole_frame_is_cleaned_before_and_invalidated_after_the_dma() {
        let hw = Mock::default();
        let mut cam = DcmiCamera::new(hw.clone(), W, H);
        let buf = buffer(W * H);
        let addr = buf.as_ptr() as usize;
        cam.start(buf).unwrap();
        assert_eq!(cam.poll(), Ok(None), "nothing ended yet");
        *hw.cur.borrow_mut() = FRAME;
        let back = cam.poll().unwrap().expect("the frame ended");
        assert_eq!(back.as_ptr() as usize, addr);
        assert_eq!(cam.completion(), Completion::Whole);
        assert_eq!(
            *hw.ops.borrow(),
            vec![
                Op::CleanInvalidate(addr, W * H),
                Op::Arm(addr, W * H / 4),
                Op::Disarm,
                Op::Invalidate(addr, W * H),
            ]
        );
        assert_eq!(cam.poll(), Ok(None), "no capture running");
    }

    #[test]
    fn a_frame_that_ends_early_is_short_and_an_overrun_or_sync_error_is_torn() {
        let hw = Mock::default();
        hw.ends.borrow_mut().extend([
            Status {
                words_left: 8,
                ..FRAME
            },
            Status {
                frame: false,
                overrun: true,
                ..FRAME
            },
            Status {
                sync_error: true,
                ..FRAME
            },
        ]);
        let mut cam = DcmiCamera::new(hw.clone(), W, H);
        cam.start(buffer(W * H)).unwrap();
        let b = cam.poll().unwrap().unwrap();
        assert_eq!(cam.completion(), Completion::Short { bytes: W * H - 32 });
        cam.start(b).unwrap();
        let b = cam.poll().unwrap().unwrap();
        assert_eq!(cam.completion(), Completion::Torn);
        cam.start(b).unwrap();
        assert_eq!(cam.completion(), Completion::Whole, "reset by start");
        cam.poll().unwrap().unwrap();
        assert_eq!(cam.completion(), Completion::Torn);
    }

    #[test]
    fn capture_faults_are_dropped_frames_and_bad_buffers_stop_the_loop() {
        assert_eq!(
            fault_of(&dma::Error::Timeout { waited_us: 5 }),
            Some(Fault::Timeout)
        );
        assert_eq!(
            fault_of(&dma::Error::ShortFrame { got: 1, needed: 2 }),
            Some(Fault::ShortFrame)
        );
        assert_eq!(fault_of(&dma::Error::TornFrame), Some(Fault::TornFrame));
        assert_eq!(
            fault_of(&dma::Error::Dma(Error::Transfer)),
            Some(Fault::DmaError)
        );
        assert_eq!(
            fault_of(&dma::Error::Dma(Error::Busy)),
            Some(Fault::DmaError)
        );
        for fatal in [
            dma::Error::Dma(Error::Unaligned { addr: 1, len: 2 }),
            dma::Error::Dma(Error::TooLong { words: 70_000 }),
            dma::Error::NoFreeBuffer,
            dma::Error::ForeignFrame,
            dma::Error::BufferLength {
                index: 0,
                needed: 4,
                got: 3,
            },
        ] {
            assert_eq!(fault_of(&fatal), None, "{fatal:?}");
        }
    }

    #[test]
    fn a_dma_error_keeps_the_buffer_until_abort() {
        let hw = Mock::default();
        let mut cam = DcmiCamera::new(hw.clone(), W, H);
        cam.start(buffer(W * H)).unwrap();
        hw.cur.borrow_mut().dma_error = true;
        assert_eq!(cam.poll(), Err(Error::Transfer));
        let back = cam.abort().expect("the buffer comes back");
        assert_eq!(back.len(), W * H);
        assert_eq!(cam.abort(), None);
    }

    #[test]
    fn bad_buffers_and_double_starts_come_back_with_the_error() {
        let mut cam = DcmiCamera::new(Mock::default(), W, H);
        let whole = buffer(W * H + 32);
        let odd: FrameBuf = &mut whole[1..=W * H];
        let addr = odd.as_ptr() as usize;
        let (b, e) = cam.start(odd).unwrap_err();
        assert_eq!(e, Error::Unaligned { addr, len: W * H });
        assert_eq!(b.len(), W * H);
        cam.start(buffer(W * H)).unwrap();
        let (b, e) = cam.start(buffer(W * H)).unwrap_err();
        assert_eq!((b.len(), e), (W * H, Error::Busy));
        let mut big = DcmiCamera::new(Mock::default(), 640, 480);
        let (_, e) = big.start(buffer(640 * 480)).unwrap_err();
        assert_eq!(e, Error::TooLong { words: 76_800 });
    }

    #[test]
    fn capture_rotates_two_buffers_through_the_dcmi_and_drops_faulty_frames() {
        let hw = Mock::default();
        // Frame 0 whole, then a torn one, a whole one, one that never ends, a whole one.
        hw.ends.borrow_mut().extend([
            FRAME,
            Status {
                overrun: true,
                ..FRAME
            },
            FRAME,
            Status {
                frame: false,
                words_left: 1,
                ..FRAME
            },
            FRAME,
        ]);
        let cam = DcmiCamera::new(hw.clone(), W, H);
        let (a, b) = (buffer(W * H), buffer(W * H));
        let (pa, pb) = (a.as_ptr() as usize, b.as_ptr() as usize);
        let mut cap = Capture::new(cam, [a, b]).unwrap();
        let mut delay = NoopDelay::new();
        let f = cap.next_frame(&mut delay, 1_000).unwrap();
        assert_eq!(f.pixels().as_ptr() as usize, pa);
        assert!(hw.ops.borrow().contains(&Op::Arm(pb, W * H / 4)));
        assert_eq!(
            cap.next_frame(&mut delay, 1_000).err(),
            Some(dma::Error::TornFrame)
        );
        cap.release(f).unwrap();
        let g = cap.next_frame(&mut delay, 1_000).unwrap();
        assert_eq!(g.seq(), 1);
        cap.release(g).unwrap();
        assert!(matches!(
            cap.next_frame(&mut delay, 1_000),
            Err(dma::Error::Timeout { .. })
        ));
        let h = cap.next_frame(&mut delay, 1_000).unwrap();
        assert_eq!(h.seq(), 2);
        cap.release(h).unwrap();
        assert_eq!(cap.captures(), 5);
        // Every buffer the DMA had was cleaned before and invalidated after.
        let ops = hw.ops.borrow();
        let arms = ops.iter().filter(|o| matches!(o, Op::Arm(..))).count();
        let cleans = ops
            .iter()
            .filter(|o| matches!(o, Op::CleanInvalidate(..)))
            .count();
        let invals = ops
            .iter()
            .filter(|o| matches!(o, Op::Invalidate(..)))
            .count();
        assert_eq!(
            (arms, cleans),
            (6, 6),
            "five captures and the one now filling"
        );
        assert_eq!(invals, 5);
    }
}
