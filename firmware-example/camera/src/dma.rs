//! Frame capture by DMA, double-buffered.
//!
//! A parallel camera interface (STM32 DCMI, i.MX RT CSI) copies each frame by DMA into a
//! buffer in RAM while the CPU does something else. [`CameraDma`] is that hardware, reduced to
//! four calls; a board crate implements it for its peripheral (and `firmware-example` for QEMU,
//! where semihosting reads frames from host files). [`Capture`] owns a few frame buffers and
//! rotates them through the DMA, so the matcher works on the previous frame while the next
//! one fills.
//!
//! # Call sequence
//!
//! With the trait alone (what [`Capture`] does for you):
//!
//! 1. [`CameraDma::start`]`(buf)`: the DMA now owns `buf` (it gets a `&'static mut`, because
//!    the hardware writes it behind the CPU's back) and fills it with the next whole frame.
//! 2. [`CameraDma::poll`] until it returns `Some(buf)` (or [`CameraDma::wait`], which polls
//!    with a timeout). The buffer is back and the DMA no longer touches it.
//! 3. Start the next capture into a *second* buffer, then process the first frame.
//! 4. Give the first buffer back to the pool (with [`Capture`]: [`Capture::release`]) so that
//!    it can take the capture after next.
//!
//! After a timeout the capture is still running: [`CameraDma::abort`] stops it and returns the
//! buffer.
//!
//! With [`Capture`] and two buffers (the matcher holding one frame at a time):
//!
//! ```
//! # use sure_camera::dma::{Capture, CameraDma};
//! # impl CameraDma for Instant {
//! #     type Error = ();
//! #     fn frame_len(&self) -> usize { 4 }
//! #     fn start(&mut self, buf: &'static mut [u8]) -> Result<(), (&'static mut [u8], ())> { self.0 = Some(buf); Ok(()) }
//! #     fn poll(&mut self) -> Result<Option<&'static mut [u8]>, ()> { Ok(self.0.take()) }
//! #     fn abort(&mut self) -> Option<&'static mut [u8]> { self.0.take() }
//! # }
//! # struct Instant(Option<&'static mut [u8]>);
//! # let (cam, a, b) = (Instant(None), vec![0u8; 4].leak(), vec![0u8; 4].leak());
//! # let mut delay = embedded_hal_mock::eh1::delay::NoopDelay::new();
//! let mut capture = Capture::new(cam, [a, b]).unwrap(); // starts filling `a`
//! for _ in 0..3 {
//!     let frame = capture.next_frame(&mut delay, 50_000).unwrap(); // `a` done, `b` filling
//!     let _gray: &[u8] = frame.pixels(); // match it while `b` fills
//!     capture.release(frame).unwrap(); // `a` may take the capture after `b`
//! }
//! ```
//!
//! To keep a keyframe across many frames, give [`Capture`] three buffers and hold the keyframe's
//! [`Frame`] as long as needed: the other two keep rotating.

use embedded_hal::delay::DelayNs;

/// A frame buffer that the DMA may own. `'static` because the hardware writes it while the
/// program runs on, so it must outlive any borrow (a `static` buffer, split with
/// `cortex_m::singleton!` or similar).
pub type FrameBuf = &'static mut [u8];

/// How often [`CameraDma::wait`] polls, in microseconds.
pub const POLL_INTERVAL_US: u32 = 100;

/// A camera interface that captures whole frames by DMA into a buffer it is handed.
///
/// Implementations must hold at most one capture at a time and must never touch a buffer
/// after returning it from [`poll`](Self::poll) or [`abort`](Self::abort).
pub trait CameraDma {
    /// Errors of the interface (overrun, sync loss, bus error).
    type Error;

    /// Bytes of one frame as the DMA writes it (width x height x bytes per pixel).
    fn frame_len(&self) -> usize;

    /// Hands `buf` to the DMA and starts capturing the next whole frame into it.
    ///
    /// On failure the buffer comes back with the error. Starting while a capture is running
    /// is a caller bug that implementations report as an error, never by dropping a buffer.
    fn start(&mut self, buf: FrameBuf) -> Result<(), (FrameBuf, Self::Error)>;

    /// Non-blocking: `Some(buf)` once the frame is complete (the DMA has let go of `buf`),
    /// `None` while it is still filling or when no capture is running.
    fn poll(&mut self) -> Result<Option<FrameBuf>, Self::Error>;

    /// Stops the running capture, if any, and returns its buffer (contents undefined).
    fn abort(&mut self) -> Option<FrameBuf>;

    /// Polls every [`POLL_INTERVAL_US`] until the frame is complete, for at most about
    /// `timeout_us`. On [`Error::Timeout`] the capture is still running; call
    /// [`abort`](Self::abort) to get the buffer back.
    fn wait(
        &mut self,
        delay: &mut impl DelayNs,
        timeout_us: u32,
    ) -> Result<FrameBuf, Error<Self::Error>> {
        let mut waited_us = 0u32;
        loop {
            if let Some(buf) = self.poll().map_err(Error::Dma)? {
                return Ok(buf);
            }
            if waited_us >= timeout_us {
                return Err(Error::Timeout { waited_us });
            }
            delay.delay_us(POLL_INTERVAL_US);
            waited_us = waited_us.saturating_add(POLL_INTERVAL_US);
        }
    }
}

/// What can go wrong while capturing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error<E> {
    /// No frame completed within the timeout.
    Timeout {
        /// Microseconds waited.
        waited_us: u32,
    },
    /// A frame buffer does not have the interface's frame length.
    BufferLength {
        /// Index of the buffer given to [`Capture::new`].
        index: usize,
        /// [`CameraDma::frame_len`].
        needed: usize,
        /// The buffer's length.
        got: usize,
    },
    /// Every buffer is held by the application: [`Capture::release`] one first.
    NoFreeBuffer,
    /// [`Capture::release`] got a frame that did not come from this capture.
    ForeignFrame,
    /// The interface reported an error.
    Dma(E),
}

/// A completed frame, lent to the application until it goes back through
/// [`Capture::release`].
pub struct Frame {
    buf: FrameBuf,
    seq: u32,
}

impl Frame {
    /// The frame's bytes, as the DMA wrote them.
    pub fn pixels(&self) -> &[u8] {
        self.buf
    }

    /// Mutable access, e.g. to convert the frame in place.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        self.buf
    }

    /// Sequence number: 0 for the first frame that [`Capture`] delivered, then +1 per frame.
    pub fn seq(&self) -> u32 {
        self.seq
    }
}

/// Rotates `N` frame buffers (`N >= 2`) through a [`CameraDma`]: while the application
/// processes one frame, the next one fills. See the [module docs](self) for the sequence.
pub struct Capture<C: CameraDma, const N: usize> {
    cam: C,
    /// Buffers neither in the DMA nor lent out.
    free: [Option<FrameBuf>; N],
    /// Start addresses of the `N` buffers, to recognise them in [`Capture::release`].
    owned: [usize; N],
    /// A capture is running.
    filling: bool,
    /// Sequence number of the next frame handed out.
    next_seq: u32,
}

impl<C: CameraDma, const N: usize> Capture<C, N> {
    /// Takes the interface and `N` buffers of [`CameraDma::frame_len`] bytes each, and starts
    /// the first capture.
    pub fn new(mut cam: C, bufs: [FrameBuf; N]) -> Result<Self, Error<C::Error>> {
        const { assert!(N >= 2, "double buffering needs at least two buffers") };
        let needed = cam.frame_len();
        if let Some((index, b)) = bufs.iter().enumerate().find(|(_, b)| b.len() != needed) {
            return Err(Error::BufferLength {
                index,
                needed,
                got: b.len(),
            });
        }
        let owned = core::array::from_fn(|i| bufs[i].as_ptr() as usize);
        let mut free = bufs.map(Some);
        let first = free[0].take().expect("just filled");
        cam.start(first).map_err(|(_, e)| Error::Dma(e))?;
        Ok(Self {
            cam,
            free,
            owned,
            filling: true,
            next_seq: 0,
        })
    }

    /// Waits (at most about `timeout_us`) for the frame being captured, starts the next
    /// capture into a free buffer, and returns the finished frame.
    ///
    /// If no buffer is free, the next capture starts at the next call, after a
    /// [`release`](Self::release). On a timeout or an interface error the running capture is
    /// aborted and its buffer returned to the pool; the next call starts afresh.
    pub fn next_frame(
        &mut self,
        delay: &mut impl DelayNs,
        timeout_us: u32,
    ) -> Result<Frame, Error<C::Error>> {
        if !self.filling {
            self.start_next()?;
        }
        let done = match self.cam.wait(delay, timeout_us) {
            Ok(buf) => buf,
            Err(e) => {
                self.filling = false;
                if let Some(buf) = self.cam.abort() {
                    self.put_free(buf);
                }
                return Err(e);
            }
        };
        self.filling = false;
        // Keep the camera busy while the application works on `done`. A failed start is
        // retried by the next call, so the finished frame is not lost over it.
        if self.free.iter().any(Option::is_some) {
            let _ = self.start_next();
        }
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        Ok(Frame { buf: done, seq })
    }

    /// Gives a frame's buffer back for a later capture.
    pub fn release(&mut self, frame: Frame) -> Result<(), Error<C::Error>> {
        if !self.owned.contains(&(frame.buf.as_ptr() as usize)) {
            return Err(Error::ForeignFrame);
        }
        self.put_free(frame.buf);
        Ok(())
    }

    /// Stops capturing and returns the interface.
    pub fn stop(mut self) -> C {
        let _ = self.cam.abort();
        self.cam
    }

    fn start_next(&mut self) -> Result<(), Error<C::Error>> {
        let slot = self
            .free
            .iter_mut()
            .find(|b| b.is_some())
            .ok_or(Error::NoFreeBuffer)?;
        let buf = slot.take().expect("found a free buffer");
        match self.cam.start(buf) {
            Ok(()) => {
                self.filling = true;
                Ok(())
            }
            Err((buf, e)) => {
                self.put_free(buf);
                Err(Error::Dma(e))
            }
        }
    }

    fn put_free(&mut self, buf: FrameBuf) {
        // There are N slots and N buffers, so a slot is always empty here.
        if let Some(slot) = self.free.iter_mut().find(|b| b.is_none()) {
            *slot = Some(buf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::delay::NoopDelay;

    /// A fake interface: a capture completes after `polls_per_frame` polls and writes the
    /// frame number into every byte.
    struct FakeDma {
        len: usize,
        polls_per_frame: u32,
        running: Option<(FrameBuf, u32)>,
        frames: u8,
        fail_next_start: bool,
        stuck: bool,
        starts: u32,
    }

    #[derive(Debug, PartialEq)]
    enum FakeError {
        Busy,
        Refused,
    }

    impl FakeDma {
        fn new(len: usize) -> Self {
            Self {
                len,
                polls_per_frame: 3,
                running: None,
                frames: 0,
                fail_next_start: false,
                stuck: false,
                starts: 0,
            }
        }
    }

    impl CameraDma for FakeDma {
        type Error = FakeError;
        fn frame_len(&self) -> usize {
            self.len
        }
        fn start(&mut self, buf: FrameBuf) -> Result<(), (FrameBuf, FakeError)> {
            if self.running.is_some() {
                return Err((buf, FakeError::Busy));
            }
            if core::mem::take(&mut self.fail_next_start) {
                return Err((buf, FakeError::Refused));
            }
            self.starts += 1;
            self.running = Some((buf, 0));
            Ok(())
        }
        fn poll(&mut self) -> Result<Option<FrameBuf>, FakeError> {
            let Some((_, polls)) = self.running.as_mut() else {
                return Ok(None);
            };
            *polls += 1;
            if self.stuck || *polls < self.polls_per_frame {
                return Ok(None);
            }
            let (buf, _) = self.running.take().expect("running");
            self.frames += 1;
            buf.fill(self.frames);
            Ok(Some(buf))
        }
        fn abort(&mut self) -> Option<FrameBuf> {
            self.running.take().map(|(b, _)| b)
        }
    }

    fn buf(len: usize) -> FrameBuf {
        vec![0u8; len].leak()
    }

    #[test]
    fn double_buffering_alternates_two_buffers() {
        let (a, b) = (buf(8), buf(8));
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let mut cap = Capture::new(FakeDma::new(8), [a, b]).unwrap();
        let mut delay = NoopDelay::new();
        let mut seen = Vec::new();
        for expected in 0..4u32 {
            let f = cap.next_frame(&mut delay, 1_000).unwrap();
            assert_eq!(f.seq(), expected);
            assert!(f.pixels().iter().all(|&p| p == expected as u8 + 1));
            // The next frame is already filling in the other buffer.
            assert!(cap.cam.running.is_some());
            seen.push(f.pixels().as_ptr());
            cap.release(f).unwrap();
        }
        assert_eq!(seen, [pa, pb, pa, pb]);
    }

    #[test]
    fn a_held_frame_leaves_the_other_buffers_rotating() {
        let mut cap = Capture::new(FakeDma::new(4), [buf(4), buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        let key = cap.next_frame(&mut delay, 1_000).unwrap();
        for _ in 0..5 {
            let f = cap.next_frame(&mut delay, 1_000).unwrap();
            assert_ne!(f.pixels().as_ptr(), key.pixels().as_ptr());
            cap.release(f).unwrap();
        }
        assert_eq!(key.seq(), 0);
        assert!(key.pixels().iter().all(|&p| p == 1));
    }

    #[test]
    fn holding_every_buffer_is_an_error_not_a_hang() {
        let mut cap = Capture::new(FakeDma::new(4), [buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        let f0 = cap.next_frame(&mut delay, 1_000).unwrap();
        let f1 = cap.next_frame(&mut delay, 1_000).unwrap();
        assert!(matches!(
            cap.next_frame(&mut delay, 1_000),
            Err(Error::NoFreeBuffer)
        ));
        cap.release(f0).unwrap();
        let f2 = cap.next_frame(&mut delay, 1_000).unwrap();
        assert_eq!(f2.seq(), 2);
        cap.release(f1).unwrap();
    }

    #[test]
    fn timeout_aborts_and_the_next_call_recovers() {
        let mut cam = FakeDma::new(4);
        cam.stuck = true;
        let mut cap = Capture::new(cam, [buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        assert_eq!(
            cap.next_frame(&mut delay, 1_000).err(),
            Some(Error::Timeout { waited_us: 1_000 })
        );
        assert!(cap.cam.running.is_none(), "the stuck capture was aborted");
        cap.cam.stuck = false;
        let f = cap.next_frame(&mut delay, 1_000).unwrap();
        assert_eq!(f.seq(), 0);
        assert_eq!(cap.cam.starts, 3, "first, restart after the timeout, next");
    }

    #[test]
    fn wait_polls_with_the_delay_until_the_timeout() {
        let mut cam = FakeDma::new(4);
        cam.stuck = true;
        cam.start(buf(4)).map_err(|(_, e)| e).unwrap();
        let mut delay = NoopDelay::new();
        assert_eq!(
            cam.wait(&mut delay, 250).err(),
            Some(Error::Timeout { waited_us: 300 })
        );
        assert!(cam.abort().is_some());
    }

    #[test]
    fn a_refused_start_keeps_the_buffer_and_the_finished_frame() {
        let mut cap = Capture::new(FakeDma::new(4), [buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        cap.cam.fail_next_start = true;
        let f0 = cap.next_frame(&mut delay, 1_000).unwrap();
        assert!(cap.cam.running.is_none(), "the next start was refused");
        // The refused buffer stayed in the pool: the next call starts it and waits.
        let f1 = cap.next_frame(&mut delay, 1_000).unwrap();
        assert_eq!((f0.seq(), f1.seq()), (0, 1));
    }

    #[test]
    fn rejects_buffers_of_the_wrong_length_and_foreign_frames() {
        assert!(matches!(
            Capture::new(FakeDma::new(4), [buf(4), buf(3)]),
            Err(Error::BufferLength {
                index: 1,
                needed: 4,
                got: 3
            })
        ));
        let mut cap = Capture::new(FakeDma::new(4), [buf(4), buf(4)]).unwrap();
        let stranger = Frame {
            buf: buf(4),
            seq: 9,
        };
        assert!(matches!(cap.release(stranger), Err(Error::ForeignFrame)));
    }

    #[test]
    fn an_interface_error_at_start_is_reported() {
        let mut cam = FakeDma::new(4);
        cam.fail_next_start = true;
        assert!(matches!(
            Capture::new(cam, [buf(4), buf(4)]),
            Err(Error::Dma(FakeError::Refused))
        ));
    }
}
