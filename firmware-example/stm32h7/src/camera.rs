//! The capture registers of the STM32H743: [`H7Dcmi`] implements `sure_camera::dcmi::DcmiHw`
//! (whose logic, buffer checks, completion classes and cache order, is host-tested in
//! sure-camera) over the DCMI and DMA1 stream 0.
//!
//! Why not embassy-stm32's `Dcmi::capture`: it is an `async fn` that borrows the buffer for the
//! length of one capture, while `sure_camera::dma::Capture` hands a `'static` buffer to the
//! hardware and polls it later, so that the matcher runs on the previous frame while the next
//! one fills. Storing that future between polls would need a self-referential type. So
//! embassy's `Dcmi::new_8bit` does the set-up (pins to AF13, the DCMI's clock and reset,
//! snapshot mode, polarities, 8-bit data) and owns the peripherals, and this module programs
//! the stream that was handed to it, through the PAC, with no interrupt: the loop polls the
//! flags.
//!
//! Caches: the frame buffers stay cacheable and are maintained by address
//! (`clean_invalidate` before the DMA gets a buffer, `invalidate` after), see
//! `sure_camera::dcmi`.

use cortex_m::peripheral::SCB;
use embassy_stm32::dcmi::Dcmi;
use embassy_stm32::pac;
use embassy_stm32::pac::dma::vals::{Dir, Dmdis, Pfctrl, Pl, Size};
use embassy_stm32::peripherals::DCMI;
use sure_camera::dcmi::{DcmiHw, Status};

/// DMA1 stream 0: the channel given to `Dcmi::new_8bit` (`DMA1_CH0`), fed by DMAMUX1
/// channel 0.
const STREAM: usize = 0;
/// DMAMUX1 request line of the DCMI (RM0433, DMAMUX1 request inputs: `dcmi_dma` = 75; the
/// same number as stm32-metapac's metadata for this part).
const DCMI_REQUEST: u8 = 75;
/// DCMI_CR bits 17:16, BSM: 01 = every other byte captured, starting with the first (OEBS,
/// bit 18, = 0), which keeps the luma of a Y U Y V stream. The PAC does not name these bits.
const CR_BSM_MASK: u32 = 0b111 << 16;
const CR_BSM_ALTERNATE_FIRST: u32 = 0b001 << 16;
/// Polls of the count register after FRAME, for the DMA to drain the DCMI's FIFO (a few
/// words, each a bus transfer).
const DRAIN_POLLS: u32 = 1_000;

/// The DCMI and its DMA stream, with the SCB for the cache maintenance.
pub struct H7Dcmi<'d> {
    /// Owns the pins, the DCMI and the DMA channel; its own capture path is not used.
    _dcmi: Dcmi<'d, DCMI>,
    scb: SCB,
}

impl<'d> H7Dcmi<'d> {
    /// Takes the DCMI set up by `Dcmi::new_8bit` (with `DMA1_CH0`) and switches it to byte
    /// select.
    pub fn new(dcmi: Dcmi<'d, DCMI>, scb: SCB) -> Self {
        pac::DCMI.cr().modify(|w| {
            w.0 = (w.0 & !CR_BSM_MASK) | CR_BSM_ALTERNATE_FIRST;
            w.set_cm(true); // snapshot: one frame per capture
        });
        H7Dcmi { _dcmi: dcmi, scb }
    }

    fn stream() -> pac::dma::St {
        pac::DMA1.st(STREAM)
    }

    fn stop_stream() {
        let st = Self::stream();
        st.cr().modify(|w| w.set_en(false));
        while st.cr().read().en() {}
    }
}

impl DcmiHw for H7Dcmi<'_> {
    fn clean_invalidate(&mut self, addr: usize, len: usize) {
        self.scb.clean_invalidate_dcache_by_address(addr, len);
    }

    fn invalidate(&mut self, addr: usize, len: usize) {
        // SAFETY: `[addr, addr + len)` is a frame buffer that the capture owns, starting on a
        // cache line and spanning whole lines (checked by `DcmiCamera::start`), so dropping
        // its lines loses no other object's data, and the CPU never writes it.
        #[allow(unsafe_code)]
        unsafe {
            self.scb.invalidate_dcache_by_address(addr, len)
        };
    }

    fn arm(&mut self, addr: usize, words: usize) {
        Self::stop_stream();
        let st = Self::stream();
        pac::DMA1.ifcr(STREAM / 4).write(|w| {
            let n = STREAM % 4;
            w.set_tcif(n, true);
            w.set_htif(n, true);
            w.set_teif(n, true);
            w.set_dmeif(n, true);
            w.set_feif(n, true);
        });
        pac::DMAMUX1
            .ccr(STREAM)
            .write(|w| w.set_dmareq_id(DCMI_REQUEST));
        st.par().write_value(pac::DCMI.dr().as_ptr() as u32);
        st.m0ar().write_value(addr as u32);
        st.ndtr().write(|w| w.set_ndt(words as u16));
        // Direct mode: word in, word out; no FIFO left to flush when the frame ends.
        st.fcr().write(|w| w.set_dmdis(Dmdis::ENABLED));
        st.cr().write(|w| {
            w.set_dir(Dir::PERIPHERAL_TO_MEMORY);
            w.set_pfctrl(Pfctrl::DMA);
            w.set_psize(Size::BITS32);
            w.set_msize(Size::BITS32);
            w.set_pinc(false);
            w.set_minc(true);
            w.set_circ(false);
            w.set_pl(Pl::VERY_HIGH);
            w.set_en(true);
        });
        pac::DCMI.icr().write(|w| {
            w.set_frame_isc(true);
            w.set_ovr_isc(true);
            w.set_err_isc(true);
            w.set_vsync_isc(true);
            w.set_line_isc(true);
        });
        pac::DCMI.cr().modify(|w| {
            w.set_enable(true);
            w.set_capture(true);
        });
    }

    fn status(&self) -> Status {
        let ris = pac::DCMI.ris().read();
        let words_left = || usize::from(Self::stream().ndtr().read().ndt());
        let mut left = words_left();
        if ris.frame_ris() {
            // FRAME can come a few words before the DMA has moved the last of them.
            let mut polls = 0;
            while left != 0 && polls < DRAIN_POLLS {
                left = words_left();
                polls += 1;
            }
        }
        Status {
            frame: ris.frame_ris(),
            overrun: ris.ovr_ris(),
            sync_error: ris.err_ris(),
            dma_error: pac::DMA1.isr(STREAM / 4).read().teif(STREAM % 4),
            words_left: left,
        }
    }

    fn disarm(&mut self) {
        pac::DCMI.cr().modify(|w| {
            w.set_capture(false);
            w.set_enable(false);
        });
        Self::stop_stream();
    }
}
