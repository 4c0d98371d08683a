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
//!
//! # Faults
//!
//! A capture can go wrong in a few ways, each with its own shape at this interface: no
//! completion ([`wait`](CameraDma::wait) times out; the capture is aborted), an error from
//! [`poll`](CameraDma::poll) (the buffer stays with the DMA until [`abort`](CameraDma::abort)),
//! or a completion that is not a clean whole frame ([`CameraDma::completion`]: fewer bytes than
//! the frame, or an error flagged during it). [`Capture`] turns each into one [`Error`] of
//! [`next_frame`](Capture::next_frame), puts the buffer back into rotation, and starts afresh at
//! the next call: a fault costs the one frame, never a buffer. [`FaultyCamera`] injects these
//! faults on a fixed [`FaultPlan`], on the host as on the target.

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

    /// How the capture that [`poll`](Self::poll) last returned ended: whether all of its
    /// [`frame_len`](Self::frame_len) bytes are the frame. A transfer can run to its end over a
    /// frame that was not clean: the sensor's frame ended early (VSYNC before the last line),
    /// or the interface flagged a sync or overrun error while the DMA went on. Valid from a
    /// `poll` that returned `Some` until the next [`start`](Self::start).
    ///
    /// `poll` always returns the whole buffer it was given: a short frame is reported here,
    /// never by cutting the buffer (a cut `&'static mut` cannot be made whole again, so
    /// [`Capture`] would have to take it out of rotation). The default is an interface that
    /// completes only whole, clean frames.
    fn completion(&self) -> Completion {
        Completion::Whole
    }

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

/// How a completed capture ended (see [`CameraDma::completion`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Completion {
    /// Every byte of the buffer is the frame.
    Whole,
    /// The frame ended after `bytes` bytes, fewer than the frame: the rest of the buffer is
    /// stale.
    Short {
        /// Bytes of the frame that were written.
        bytes: usize,
    },
    /// The transfer ran to its end, but the interface flagged an error during the frame
    /// (overrun, sync loss): part of the buffer is stale or shifted.
    Torn,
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
    /// The capture completed with fewer bytes than a frame ([`Completion::Short`], or a
    /// buffer that came back cut, which then leaves the rotation). The frame is dropped.
    ShortFrame {
        /// Bytes of the frame that were written.
        got: usize,
        /// [`CameraDma::frame_len`].
        needed: usize,
    },
    /// The capture completed, but the interface flagged an error during the frame
    /// ([`Completion::Torn`]). The frame is dropped.
    TornFrame,
    /// The interface reported an error.
    Dma(E),
}

impl<E> Error<E> {
    /// Whether the error is the fault of one capture, after which the next call of
    /// [`Capture::next_frame`] starts afresh (timeout, short or torn frame, interface error;
    /// whether an interface error is the end of the stream is for the caller to tell), as
    /// opposed to a state that no further call mends (every buffer lent out, a buffer of the
    /// wrong size, a foreign frame).
    pub fn is_capture_fault(&self) -> bool {
        matches!(
            self,
            Error::Timeout { .. } | Error::ShortFrame { .. } | Error::TornFrame | Error::Dma(_)
        )
    }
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
    /// Captures that ended (a frame, or a fault), see [`Capture::captures`].
    ended: u32,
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
            ended: 0,
        })
    }

    /// Waits (at most about `timeout_us`) for the frame being captured, starts the next
    /// capture into a free buffer, and returns the finished frame.
    ///
    /// If no buffer is free, the next capture starts at the next call, after a
    /// [`release`](Self::release). On a timeout or an interface error the running capture is
    /// aborted and its buffer returned to the pool; a capture that completed short or torn
    /// ([`CameraDma::completion`]) gives its buffer back to the pool as well. In each case the
    /// frame is dropped, the error returned, and the next call starts afresh.
    pub fn next_frame(
        &mut self,
        delay: &mut impl DelayNs,
        timeout_us: u32,
    ) -> Result<Frame, Error<C::Error>> {
        if !self.filling {
            self.start_next()?;
        }
        let waited = self.cam.wait(delay, timeout_us);
        self.filling = false;
        self.ended = self.ended.wrapping_add(1);
        let done = match waited {
            Ok(buf) => buf,
            Err(e) => {
                if let Some(buf) = self.cam.abort() {
                    self.put_free(buf);
                }
                return Err(e);
            }
        };
        let needed = self.cam.frame_len();
        if done.len() != needed {
            // Against the trait's contract: a cut buffer cannot be made whole again, and
            // handing it to the DMA for a later frame would overrun or shorten that one. It
            // leaves the rotation (`NoFreeBuffer` once every buffer went that way).
            return Err(Error::ShortFrame {
                got: done.len(),
                needed,
            });
        }
        match self.cam.completion() {
            Completion::Whole => {}
            Completion::Short { bytes } => {
                self.put_free(done);
                return Err(Error::ShortFrame { got: bytes, needed });
            }
            Completion::Torn => {
                self.put_free(done);
                return Err(Error::TornFrame);
            }
        }
        // Keep the camera busy while the application works on `done`. A failed start is
        // retried by the next call, so the finished frame is not lost over it.
        if self.free.iter().any(Option::is_some) {
            let _ = self.start_next();
        }
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        Ok(Frame { buf: done, seq })
    }

    /// Captures that ended so far, with a frame or with a fault (timeout, interface error,
    /// short or torn frame): after a [`next_frame`](Self::next_frame) that waited, the
    /// capture it ended is number `captures() - 1`, counted from 0. Unlike [`Frame::seq`],
    /// which counts delivered frames only, this counts the camera's frames, dropped ones
    /// included. A call that failed before it could wait (no free buffer, a refused start)
    /// ends no capture.
    pub fn captures(&self) -> u32 {
        self.ended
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

/// A class of capture fault, as [`FaultyCamera`] injects it (and as a firmware may count the
/// faults of a real camera).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Fault {
    /// The frame never completes: [`poll`](CameraDma::poll) keeps returning `None`, so
    /// [`wait`](CameraDma::wait) gives [`Error::Timeout`]; [`abort`](CameraDma::abort)
    /// returns the buffer.
    Timeout,
    /// The frame ends after half its bytes: `poll` returns the buffer, and
    /// [`completion`](CameraDma::completion) says [`Completion::Short`] (the second half is
    /// stale); [`Capture`] gives [`Error::ShortFrame`].
    ShortFrame,
    /// The transfer runs to its end but is flagged: `poll` returns the buffer, `completion`
    /// says [`Completion::Torn`] (the second quarter is stale); [`Capture`] gives
    /// [`Error::TornFrame`].
    TornFrame,
    /// A transfer error ends the capture partway: `poll` returns
    /// `Err(`[`FaultError::Injected`]`(DmaError))` (the second half is stale); the buffer stays
    /// with the DMA until `abort`.
    DmaError,
    /// The interface stops the capture on its own (an error handler reset the stream): `poll`
    /// returns `Err(`[`FaultError::Injected`]`(Aborted))` and nothing of the frame is in the
    /// buffer; the buffer comes back from `abort`.
    Aborted,
}

impl Fault {
    /// Every class, in the order [`FaultPlan::Every`] cycles through them.
    pub const ALL: [Fault; 5] = [
        Fault::Timeout,
        Fault::ShortFrame,
        Fault::TornFrame,
        Fault::DmaError,
        Fault::Aborted,
    ];

    /// Position in [`Fault::ALL`] (e.g. to count faults by class in a `[u32; 5]`).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Short lower-case name, for logs and command lines: `timeout`, `short`, `torn`, `dma`,
    /// `abort`.
    pub const fn name(self) -> &'static str {
        match self {
            Fault::Timeout => "timeout",
            Fault::ShortFrame => "short",
            Fault::TornFrame => "torn",
            Fault::DmaError => "dma",
            Fault::Aborted => "abort",
        }
    }

    /// The class named `name` (see [`Fault::name`]).
    pub fn from_name(name: &str) -> Option<Fault> {
        Fault::ALL.into_iter().find(|f| f.name() == name)
    }
}

/// Which capture [`FaultyCamera`] spoils, and how: a deterministic schedule over the capture
/// index (0 for the first capture started, +1 per start).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FaultPlan {
    /// No fault.
    Never,
    /// A fault on every `period`-th capture (captures `period - 1`, `2 * period - 1`, ...),
    /// taking the classes of [`Fault::ALL`] in turn. `period` 0 means no fault.
    Every {
        /// Captures per fault.
        period: u32,
    },
    /// The fault `fault` on every `period`-th capture (as [`FaultPlan::Every`]).
    EveryWith {
        /// Captures per fault.
        period: u32,
        /// The one class injected.
        fault: Fault,
    },
    /// `script[k]` for capture `k`; no fault past its end.
    Script(&'static [Option<Fault>]),
}

impl FaultPlan {
    /// The fault of capture `capture`, if any.
    pub fn fault_at(&self, capture: u32) -> Option<Fault> {
        let every = |period: u32| {
            (period > 0 && (u64::from(capture) + 1) % u64::from(period) == 0)
                .then(|| (capture / period) as usize)
        };
        match *self {
            FaultPlan::Never => None,
            FaultPlan::Every { period } => every(period).map(|n| Fault::ALL[n % Fault::ALL.len()]),
            FaultPlan::EveryWith { period, fault } => every(period).map(|_| fault),
            FaultPlan::Script(script) => script.get(capture as usize).copied().flatten(),
        }
    }
}

/// The byte [`FaultyCamera`] writes where a spoiled frame is stale.
pub const STALE: u8 = 0xA5;

/// Errors of a [`FaultyCamera`]: the wrapped camera's own, or an injected fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FaultError<E> {
    /// An error of the wrapped camera, passed through.
    Camera(E),
    /// A fault of the plan ([`Fault::DmaError`] or [`Fault::Aborted`]; the other classes show
    /// as a timeout or a [`Completion`]).
    Injected(Fault),
    /// A capture was started while the wrapper still held a spoiled one (call
    /// [`abort`](CameraDma::abort) first, as [`Capture`] does).
    Busy,
}

/// A [`CameraDma`] that spoils some captures of the camera it wraps, on a [`FaultPlan`].
///
/// Every capture runs on the wrapped camera as usual, so a spoiled capture uses up its frame
/// of the stream just as a good one (a frame lost on a real interface is lost), and the
/// frames after it are the ones that would have come anyway. Once the wrapped capture has
/// completed, the wrapper applies the capture's fault (see [`Fault`] for what each looks like
/// at the interface). An error of the wrapped camera (e.g. the end of a stream) is passed
/// through as it comes, fault or not. No allocation; a few words of state.
pub struct FaultyCamera<C: CameraDma> {
    inner: C,
    plan: FaultPlan,
    /// Index of the next capture to start.
    next: u32,
    /// Fault of the running capture, until it is applied.
    fault: Option<Fault>,
    /// The buffer of a spoiled capture that the "DMA" still holds (until `abort`).
    held: Option<FrameBuf>,
    completion: Completion,
    injected: u32,
}

impl<C: CameraDma> FaultyCamera<C> {
    /// Wraps `inner`; the first capture started is capture 0 of `plan`.
    pub fn new(inner: C, plan: FaultPlan) -> Self {
        Self {
            inner,
            plan,
            next: 0,
            fault: None,
            held: None,
            completion: Completion::Whole,
            injected: 0,
        }
    }

    /// The schedule.
    pub fn plan(&self) -> FaultPlan {
        self.plan
    }

    /// Captures started so far (the index of the next one).
    pub fn started(&self) -> u32 {
        self.next
    }

    /// Faults applied so far (a planned fault whose capture ended with an error of the wrapped
    /// camera, such as the end of the stream, is not counted).
    pub fn injected(&self) -> u32 {
        self.injected
    }

    /// The wrapped camera.
    pub fn inner(&self) -> &C {
        &self.inner
    }

    /// Unwraps the camera (a held buffer, if any, is dropped).
    pub fn into_inner(self) -> C {
        self.inner
    }
}

impl<C: CameraDma> CameraDma for FaultyCamera<C> {
    type Error = FaultError<C::Error>;

    fn frame_len(&self) -> usize {
        self.inner.frame_len()
    }

    fn start(&mut self, buf: FrameBuf) -> Result<(), (FrameBuf, Self::Error)> {
        if self.held.is_some() {
            return Err((buf, FaultError::Busy));
        }
        self.inner
            .start(buf)
            .map_err(|(b, e)| (b, FaultError::Camera(e)))?;
        self.fault = self.plan.fault_at(self.next);
        self.next = self.next.wrapping_add(1);
        self.completion = Completion::Whole;
        Ok(())
    }

    fn poll(&mut self) -> Result<Option<FrameBuf>, Self::Error> {
        if self.held.is_some() {
            // A hung or failed capture: nothing more completes until `abort`.
            return Ok(None);
        }
        let Some(buf) = self.inner.poll().map_err(FaultError::Camera)? else {
            return Ok(None);
        };
        let Some(fault) = self.fault.take() else {
            self.completion = self.inner.completion();
            return Ok(Some(buf));
        };
        self.injected = self.injected.wrapping_add(1);
        let len = buf.len();
        match fault {
            Fault::Timeout => {
                self.held = Some(buf);
                Ok(None)
            }
            Fault::ShortFrame => {
                buf[len / 2..].fill(STALE);
                self.completion = Completion::Short { bytes: len / 2 };
                Ok(Some(buf))
            }
            Fault::TornFrame => {
                buf[len / 4..len / 2].fill(STALE);
                self.completion = Completion::Torn;
                Ok(Some(buf))
            }
            Fault::DmaError | Fault::Aborted => {
                let from = if fault == Fault::DmaError { len / 2 } else { 0 };
                buf[from..].fill(STALE);
                self.held = Some(buf);
                Err(FaultError::Injected(fault))
            }
        }
    }

    fn abort(&mut self) -> Option<FrameBuf> {
        self.fault = None;
        let running = self.inner.abort();
        self.held.take().or(running)
    }

    fn completion(&self) -> Completion {
        self.completion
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
        /// Return the next completed buffer cut to this many bytes (against the contract).
        cut_next: Option<usize>,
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
                cut_next: None,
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
            match self.cut_next.take() {
                Some(n) => Ok(Some(&mut buf[..n])),
                None => Ok(Some(buf)),
            }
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

    /// Buffers that `cap` still has for capturing: free, or in the running capture.
    fn in_rotation<C: CameraDma, const N: usize>(cap: &Capture<C, N>) -> usize {
        cap.free.iter().filter(|b| b.is_some()).count() + usize::from(cap.filling)
    }

    /// The error that [`Capture::next_frame`] gives for an injected `fault` on a `len`-byte
    /// frame with a timeout of `timeout_us`.
    fn expected_error(fault: Fault, len: usize, timeout_us: u32) -> Error<FaultError<FakeError>> {
        match fault {
            Fault::Timeout => Error::Timeout {
                waited_us: timeout_us,
            },
            Fault::ShortFrame => Error::ShortFrame {
                got: len / 2,
                needed: len,
            },
            Fault::TornFrame => Error::TornFrame,
            Fault::DmaError | Fault::Aborted => Error::Dma(FaultError::Injected(fault)),
        }
    }

    #[test]
    fn fault_plans_are_deterministic_schedules() {
        let every3: Vec<_> = (0..20)
            .map(|k| FaultPlan::Every { period: 3 }.fault_at(k))
            .collect();
        let faulted: Vec<u32> = (0..20).filter(|&k| every3[k as usize].is_some()).collect();
        assert_eq!(faulted, [2, 5, 8, 11, 14, 17]);
        let classes: Vec<Fault> = every3.iter().flatten().copied().collect();
        assert_eq!(
            classes,
            [
                Fault::Timeout,
                Fault::ShortFrame,
                Fault::TornFrame,
                Fault::DmaError,
                Fault::Aborted,
                Fault::Timeout
            ]
        );
        assert_eq!(FaultPlan::Every { period: 0 }.fault_at(0), None);
        assert_eq!(
            FaultPlan::Every { period: 1 }.fault_at(0),
            Some(Fault::Timeout)
        );
        assert_eq!(FaultPlan::Never.fault_at(7), None);
        let torn = FaultPlan::EveryWith {
            period: 2,
            fault: Fault::TornFrame,
        };
        assert_eq!(
            (torn.fault_at(0), torn.fault_at(1)),
            (None, Some(Fault::TornFrame))
        );
        let script = FaultPlan::Script(&[None, Some(Fault::Aborted)]);
        assert_eq!(
            (script.fault_at(0), script.fault_at(1), script.fault_at(2)),
            (None, Some(Fault::Aborted), None)
        );
        for f in Fault::ALL {
            assert_eq!(Fault::from_name(f.name()), Some(f));
            assert_eq!(Fault::ALL[f.index()], f);
        }
        assert_eq!(Fault::from_name("fine"), None);
    }

    #[test]
    fn every_fault_class_costs_one_frame_and_no_buffer() {
        const LEN: usize = 16;
        for fault in Fault::ALL {
            let (a, b) = (buf(LEN), buf(LEN));
            let pa = a.as_ptr();
            // Captures 1, 3, 5, ... are spoiled.
            let plan = FaultPlan::EveryWith { period: 2, fault };
            let cam = FaultyCamera::new(FakeDma::new(LEN), plan);
            let mut cap = Capture::new(cam, [a, b]).unwrap();
            let mut delay = NoopDelay::new();
            let mut seen = Vec::new();
            for k in 0..7u32 {
                let got = cap.next_frame(&mut delay, 1_000);
                assert_eq!(cap.captures(), k + 1, "{fault:?}: capture {k} ended");
                if k % 2 == 1 {
                    assert_eq!(
                        got.err(),
                        Some(expected_error(fault, LEN, 1_000)),
                        "{fault:?}"
                    );
                    // The spoiled buffer is back in the pool, nothing is running, and the
                    // wrapper holds nothing: the next call starts afresh.
                    assert_eq!(in_rotation(&cap), 2, "{fault:?}: a buffer was lost");
                    assert!(!cap.filling && cap.cam.held.is_none());
                    assert!(cap.cam.inner.running.is_none());
                    continue;
                }
                let f = got.unwrap_or_else(|e| panic!("{fault:?}: capture {k}: {e:?}"));
                assert_eq!(f.seq(), k / 2, "{fault:?}: sequence number");
                // The wrapped camera's frame k (it writes k + 1): the spoiled capture used up
                // its frame, and its stale bytes are gone.
                assert!(
                    f.pixels().iter().all(|&p| p == k as u8 + 1),
                    "{fault:?}: capture {k}: {:?}",
                    f.pixels()
                );
                seen.push(f.pixels().as_ptr());
                cap.release(f).unwrap();
                assert_eq!(in_rotation(&cap), 2);
            }
            // With one capture in two spoiled, the good frames all land in the buffer that is
            // free first; the other takes the spoiled captures and stays in rotation.
            assert!(seen.iter().all(|&p| p == pa), "{fault:?}: {seen:?}");
            assert_eq!(cap.cam.injected(), 3, "{fault:?}");
            // Capture 6 was good, so capture 7 is running.
            assert_eq!(cap.cam.started(), 8, "{fault:?}: captures 0..=7 started");
            let cam = cap.stop().into_inner();
            assert_eq!(cam.frames, 7, "{fault:?}: every capture used up its frame");
        }
    }

    #[test]
    fn spoiled_buffers_are_stale_where_the_fault_says() {
        const LEN: usize = 16;
        let stale = |fault: Fault| -> Vec<u8> {
            let mut cam =
                FaultyCamera::new(FakeDma::new(LEN), FaultPlan::EveryWith { period: 1, fault });
            cam.start(buf(LEN)).map_err(|(_, e)| e).unwrap();
            let mut delay = NoopDelay::new();
            let res = cam.wait(&mut delay, 1_000);
            let completion = cam.completion();
            let b = match res {
                Ok(b) => b,
                Err(_) => cam.abort().expect("the wrapper gives the buffer back"),
            };
            match fault {
                Fault::ShortFrame => assert_eq!(completion, Completion::Short { bytes: LEN / 2 }),
                Fault::TornFrame => assert_eq!(completion, Completion::Torn),
                _ => {}
            }
            assert!(cam.abort().is_none(), "returned exactly once");
            b.iter().map(|&p| u8::from(p == STALE)).collect()
        };
        let half = |from: usize, to: usize| -> Vec<u8> {
            (0..LEN)
                .map(|i| u8::from((from..to).contains(&i)))
                .collect()
        };
        assert_eq!(stale(Fault::Timeout), half(0, 0));
        assert_eq!(stale(Fault::ShortFrame), half(LEN / 2, LEN));
        assert_eq!(stale(Fault::TornFrame), half(LEN / 4, LEN / 2));
        assert_eq!(stale(Fault::DmaError), half(LEN / 2, LEN));
        assert_eq!(stale(Fault::Aborted), half(0, LEN));
    }

    #[test]
    fn twenty_captures_with_a_fault_every_third() {
        const LEN: usize = 64;
        let (a, b) = (buf(LEN), buf(LEN));
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let plan = FaultPlan::Every { period: 3 };
        let cam = FaultyCamera::new(FakeDma::new(LEN), plan);
        let mut cap = Capture::new(cam, [a, b]).unwrap();
        let mut delay = NoopDelay::new();
        let (mut good, mut faults, mut seen) = (0u32, Vec::new(), Vec::new());
        for k in 0..20u32 {
            let got = cap.next_frame(&mut delay, 1_000);
            assert_eq!(cap.captures(), k + 1);
            if let Some(fault) = plan.fault_at(k) {
                let e = got.err();
                assert_eq!(e, Some(expected_error(fault, LEN, 1_000)), "capture {k}");
                assert!(e.is_some_and(|e| e.is_capture_fault()));
                faults.push((k, fault));
            } else {
                let f = got.unwrap_or_else(|e| panic!("capture {k}: {e:?}"));
                assert_eq!(f.seq(), good, "capture {k}: sequence number");
                assert!(
                    f.pixels().iter().all(|&p| p == k as u8 + 1),
                    "capture {k}: contents {:?}",
                    f.pixels()
                );
                seen.push(f.pixels().as_ptr());
                good += 1;
                cap.release(f).unwrap();
            }
            assert_eq!(in_rotation(&cap), 2, "capture {k}: a buffer was lost");
        }
        assert_eq!(good, 14);
        assert_eq!(
            faults.iter().map(|&(k, _)| k).collect::<Vec<_>>(),
            [2, 5, 8, 11, 14, 17]
        );
        assert_eq!(
            faults.iter().map(|&(_, f)| f).collect::<Vec<_>>(),
            [
                Fault::Timeout,
                Fault::ShortFrame,
                Fault::TornFrame,
                Fault::DmaError,
                Fault::Aborted,
                Fault::Timeout
            ]
        );
        assert_eq!(seen.iter().filter(|&&p| p == pa).count(), 7, "{seen:?}");
        assert_eq!(seen.iter().filter(|&&p| p == pb).count(), 7, "{seen:?}");
        assert_eq!(cap.cam.injected(), 6);
        // The last good frame started capture 20, which is running.
        assert!(cap.filling);
        let cam = cap.stop();
        assert_eq!(cam.started(), 21);
        assert_eq!(cam.into_inner().frames, 20);
    }

    #[test]
    fn faults_before_the_first_frame_and_in_a_row() {
        let plan = FaultPlan::Script(&[
            Some(Fault::Aborted),
            Some(Fault::Timeout),
            None,
            Some(Fault::DmaError),
        ]);
        let cam = FaultyCamera::new(FakeDma::new(4), plan);
        let mut cap = Capture::new(cam, [buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        assert!(cap.next_frame(&mut delay, 500).is_err());
        assert!(cap.next_frame(&mut delay, 500).is_err());
        let f = cap.next_frame(&mut delay, 500).unwrap();
        assert_eq!((f.seq(), f.pixels()[0], cap.captures()), (0, 3, 3));
        // Holding the frame: the fault of capture 3 returns its buffer, the held one stays lent.
        assert!(cap.next_frame(&mut delay, 500).is_err());
        assert_eq!(in_rotation(&cap), 1);
        let g = cap.next_frame(&mut delay, 500).unwrap();
        assert_eq!((g.seq(), g.pixels()[0]), (1, 5));
        assert!(matches!(
            cap.next_frame(&mut delay, 500),
            Err(Error::NoFreeBuffer)
        ));
        assert!(!Error::<()>::NoFreeBuffer.is_capture_fault());
        cap.release(f).unwrap();
        cap.release(g).unwrap();
        assert_eq!(cap.next_frame(&mut delay, 500).unwrap().seq(), 2);
    }

    #[test]
    fn an_inner_error_passes_through_a_planned_fault() {
        // The wrapped camera fails (e.g. the end of the stream) in a capture planned to time
        // out: its error comes through, and no fault is counted.
        let mut inner = FakeDma::new(4);
        inner.stuck = true;
        struct Failing(FakeDma);
        impl CameraDma for Failing {
            type Error = FakeError;
            fn frame_len(&self) -> usize {
                self.0.frame_len()
            }
            fn start(&mut self, buf: FrameBuf) -> Result<(), (FrameBuf, FakeError)> {
                self.0.start(buf)
            }
            fn poll(&mut self) -> Result<Option<FrameBuf>, FakeError> {
                Err(FakeError::Refused)
            }
            fn abort(&mut self) -> Option<FrameBuf> {
                self.0.abort()
            }
        }
        let cam = FaultyCamera::new(Failing(inner), FaultPlan::Every { period: 1 });
        let mut cap = Capture::new(cam, [buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        assert_eq!(
            cap.next_frame(&mut delay, 500).err(),
            Some(Error::Dma(FaultError::Camera(FakeError::Refused)))
        );
        assert_eq!((cap.cam.injected(), in_rotation(&cap)), (0, 2));
    }

    #[test]
    fn a_cut_buffer_is_reported_and_kept_out_of_rotation() {
        let mut cap = Capture::new(FakeDma::new(4), [buf(4), buf(4)]).unwrap();
        let mut delay = NoopDelay::new();
        cap.cam.cut_next = Some(3);
        assert_eq!(
            cap.next_frame(&mut delay, 1_000).err(),
            Some(Error::ShortFrame { got: 3, needed: 4 })
        );
        assert_eq!(
            in_rotation(&cap),
            1,
            "the cut buffer cannot be made whole again"
        );
        // The other buffer goes on alone.
        for seq in 0..3 {
            let f = cap.next_frame(&mut delay, 1_000).unwrap();
            assert_eq!(f.seq(), seq);
            cap.release(f).unwrap();
        }
    }
}
