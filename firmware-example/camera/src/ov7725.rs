//! OmniVision OV7725 set-up for QVGA (320x240) YUV 4:2:2 over SCCB ([`crate::sccb`]).
//!
//! The OV7725 is the sensor of the OpenMV Cam H7 (and of many STM32 camera shields): a
//! 640x480 array with a global-shutter-like fast readout, whose own QVGA timing mode (COM7
//! bit 6) reads a 320x240 window of the array at full speed. [`QVGA_YUV`] selects that mode,
//! YUV output in Y U Y V order (luma in the even bytes, which the STM32 DCMI's byte-select mode
//! keeps: the gray frame arrives without a copy, see [`crate::dcmi`]), and leaves automatic
//! exposure, gain and white balance on.
//!
//! The register addresses and bit meanings are the data sheet's (OV7725 data sheet, register
//! table); the window values follow its QVGA row: sensor window start (252, 6), size 320x240,
//! output size 320x240 (no DSP scaling). The frame rate follows from XCLK and `CLKRC`/`COM4`
//! (24 MHz XCLK, PLL x4, divider 4 here); it has not been measured on a sensor from this crate.
//! What is tested, against embedded-hal-mock: the sequence on the bus, the decoded window
//! and output sizes, and the format bits.
//!
//! The camera interface then sees, per frame: VSYNC high between frames, HREF high during each
//! of the 240 lines, 640 bytes (320 pixels x 2) per line, data valid on PCLK's rising edge
//! (`COM10` = 0, the default).

use crate::sccb::{table_value, Sensor, SensorModel};
use embedded_hal::i2c::I2c;

/// 7-bit bus address (SCCB write address 0x42, read address 0x43).
pub const ADDRESS: u8 = 0x21;
/// Frame width at QVGA.
pub const WIDTH: usize = 320;
/// Frame height at QVGA.
pub const HEIGHT: usize = 240;
/// Bytes per pixel of the YUYV stream.
pub const BYTES_PER_PIXEL: usize = 2;
/// Bytes of one QVGA YUYV frame (the DMA transfer without byte select).
pub const FRAME_BYTES: usize = WIDTH * HEIGHT * BYTES_PER_PIXEL;

/// Register addresses (data sheet names).
pub mod reg {
    /// Product ID, high byte (0x77).
    pub const PID: u8 = 0x0A;
    /// Product ID, low byte / version (0x21).
    pub const VER: u8 = 0x0B;
    /// Common control 3: bit 7 vertical flip, bit 6 mirror, bit 4 swap Y/UV order, bit 0
    /// colour-bar test pattern.
    pub const COM3: u8 = 0x0C;
    /// Common control 4: bits 7:6 PLL (00 bypass, 01 x4, 10 x6, 11 x8), bits 5:4 AEC window.
    pub const COM4: u8 = 0x0D;
    /// Internal clock: bit 6 use XCLK directly, bits 5:0 prescaler (clock / ((n + 1) x 2)).
    pub const CLKRC: u8 = 0x11;
    /// Common control 7: bit 7 resets all registers, bit 6 QVGA timing, bits 1:0 output
    /// format (00 YUV).
    pub const COM7: u8 = 0x12;
    /// Common control 8: fast AEC, AEC step, banding filter, AGC, AWB, AEC.
    pub const COM8: u8 = 0x13;
    /// Common control 10: output polarities (VSYNC, HREF, PCLK).
    pub const COM10: u8 = 0x15;
    /// Horizontal sensor window start, high 8 bits (x 4).
    pub const HSTART: u8 = 0x17;
    /// Horizontal sensor window size, high 8 bits (x 4).
    pub const HSIZE: u8 = 0x18;
    /// Vertical sensor window start, high 8 bits (x 2).
    pub const VSTRT: u8 = 0x19;
    /// Vertical sensor window size, high 8 bits (x 2).
    pub const VSIZE: u8 = 0x1A;
    /// Horizontal output size, high 8 bits (x 4).
    pub const HOUTSIZE: u8 = 0x29;
    /// Output size low bits: bits 1:0 horizontal, bit 2 vertical.
    pub const EXHCH: u8 = 0x2A;
    /// Vertical output size, high 8 bits (x 2).
    pub const VOUTSIZE: u8 = 0x2C;
    /// Window low bits: bit 6 VSTRT, bits 5:4 HSTART, bit 2 VSIZE, bits 1:0 HSIZE.
    pub const HREF: u8 = 0x32;
    /// Common control 12: DC offset compensation of the analog path.
    pub const COM12: u8 = 0x3D;
}

/// [`reg::PID`] of an OV7725.
pub const PID_OV7725: u8 = 0x77;
/// [`reg::VER`] of an OV7725.
pub const VER_OV7725: u8 = 0x21;
/// [`reg::COM7`] value that resets every register to its default.
pub const COM7_RESET: u8 = 0x80;
/// [`reg::COM7`] bit 6: QVGA timing.
pub const COM7_QVGA: u8 = 0x40;
/// [`reg::COM3`] bit 4: Y U Y V instead of U Y V Y.
pub const COM3_SWAP_YUV: u8 = 0x10;
/// Time the sensor needs after a reset before it takes register writes.
pub const RESET_SETTLE_US: u32 = 1_000;

/// QVGA timing, YUV 4:2:2 in Y U Y V order, automatic exposure/gain/white balance. Written in
/// order after a reset.
pub const QVGA_YUV: &[(u8, u8)] = &[
    (reg::CLKRC, 0x01),         // internal clock = PLL output / 4
    (reg::COM4, 0x41),          // PLL x4, full-window AEC
    (reg::COM7, COM7_QVGA),     // QVGA timing, YUV output
    (reg::COM3, COM3_SWAP_YUV), // Y U Y V, no flip, no mirror, no test pattern
    (reg::COM10, 0x00),         // VSYNC and HREF active high, data on PCLK's rising edge
    (reg::HSTART, 0x3F),        // window x0 = 0x3F x 4 = 252
    (reg::HSIZE, 0x50),         // width 0x50 x 4 = 320
    (reg::VSTRT, 0x03),         // window y0 = 3 x 2 = 6
    (reg::VSIZE, 0x78),         // height 0x78 x 2 = 240
    (reg::HREF, 0x00),          // no low bits
    (reg::HOUTSIZE, 0x50),      // output 320 wide
    (reg::VOUTSIZE, 0x78),      // output 240 high
    (reg::EXHCH, 0x00),         // no low bits
    (reg::COM12, 0x03),         // DC offset compensation (data sheet recommendation)
    (reg::COM8, 0xCF),          // fast AEC, unlimited step, AGC, AWB, AEC (the default)
];

/// Registers read back after the table: the format and the output size.
pub const VERIFY: &[u8] = &[reg::COM7, reg::HOUTSIZE, reg::VOUTSIZE];

/// The OV7725's set-up for [`crate::sccb::Sensor::init`]: afterwards the sensor streams
/// [`FRAME_BYTES`]-byte YUYV frames.
pub static MODEL: SensorModel = SensorModel {
    name: "OV7725",
    address: ADDRESS,
    id_registers: (reg::PID, reg::VER),
    id: (PID_OV7725, VER_OV7725),
    reset: (reg::COM7, COM7_RESET),
    reset_settle_us: RESET_SETTLE_US,
    table: QVGA_YUV,
    verify: VERIFY,
};

/// An OV7725 on an I2C bus.
pub type Ov7725<I2C> = Sensor<I2C>;

/// The OV7725 at [`ADDRESS`] on `i2c`.
pub fn new<I2C: I2c>(i2c: I2C) -> Ov7725<I2C> {
    Sensor::new(i2c, &MODEL)
}

/// The geometry that a register table selects, decoded as the data sheet defines it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// Sensor window origin (array pixels).
    pub origin: (u16, u16),
    /// Sensor window size (array pixels).
    pub size: (u16, u16),
    /// Output image size (pixels).
    pub output: (u16, u16),
}

/// Decodes the window and output size of `table` (`None` if a register is missing).
pub fn decode_window(table: &[(u8, u8)]) -> Option<Window> {
    let v = |r| table_value(table, r).map(u16::from);
    let (href, exhch) = (v(reg::HREF)?, v(reg::EXHCH)?);
    Some(Window {
        origin: (
            (v(reg::HSTART)? << 2) | ((href >> 4) & 0x3),
            (v(reg::VSTRT)? << 1) | ((href >> 6) & 0x1),
        ),
        size: (
            (v(reg::HSIZE)? << 2) | (href & 0x3),
            (v(reg::VSIZE)? << 1) | ((href >> 2) & 0x1),
        ),
        output: (
            (v(reg::HOUTSIZE)? << 2) | (exhch & 0x3),
            (v(reg::VOUTSIZE)? << 1) | ((exhch >> 2) & 0x1),
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sccb::{expect, Error};
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction};

    #[test]
    fn the_table_selects_qvga_timing_and_a_320x240_yuyv_output() {
        assert_eq!(
            decode_window(QVGA_YUV),
            Some(Window {
                origin: (252, 6),
                size: (320, 240),
                output: (WIDTH as u16, HEIGHT as u16),
            })
        );
        let com7 = table_value(QVGA_YUV, reg::COM7).unwrap();
        assert_eq!(com7 & 0x03, 0x00, "YUV output, not RGB or raw");
        assert_eq!(com7 & COM7_QVGA, COM7_QVGA, "QVGA timing");
        assert_eq!(com7 & COM7_RESET, 0);
        let com3 = table_value(QVGA_YUV, reg::COM3).unwrap();
        assert_eq!(com3 & COM3_SWAP_YUV, COM3_SWAP_YUV, "luma first: Y U Y V");
        assert_eq!(com3 & 0x01, 0, "no colour-bar test pattern");
        assert_eq!(com3 & 0xC0, 0, "no flip, no mirror");
        // The PLL is on (x4) and the prescaler divides: the internal clock is XCLK.
        assert_eq!(table_value(QVGA_YUV, reg::COM4).unwrap() >> 6, 0b01);
        assert_eq!(table_value(QVGA_YUV, reg::CLKRC).unwrap() & 0x40, 0);
        assert_eq!(FRAME_BYTES, 153_600);
    }

    #[test]
    fn no_register_is_written_twice_and_the_table_does_not_reset() {
        expect::table_is_clean(&MODEL);
    }

    #[test]
    fn init_probes_resets_writes_the_table_and_verifies() {
        let expected = expect::init(&MODEL);
        assert_eq!(
            expected[..4],
            {
                let mut id = expect::read(ADDRESS, 0x0A, 0x77).to_vec();
                id.extend(expect::read(ADDRESS, 0x0B, 0x21));
                id
            }[..]
        );
        assert_eq!(expected[4], Transaction::write(0x21, vec![0x12, 0x80]));
        let mut i2c = Mock::new(&expected);
        new(i2c.clone()).init(&mut NoopDelay::new()).unwrap();
        i2c.done();
    }

    #[test]
    fn an_ov7670_on_the_bus_is_refused_before_any_write() {
        let expected = [
            expect::read(ADDRESS, reg::PID, 0x76),
            expect::read(ADDRESS, reg::VER, 0x73),
        ]
        .concat();
        let mut i2c = Mock::new(&expected);
        assert_eq!(
            new(i2c.clone()).init(&mut NoopDelay::new()),
            Err(Error::WrongSensor {
                pid: 0x76,
                ver: 0x73
            })
        );
        i2c.done();
    }

    #[test]
    fn an_output_size_that_does_not_stick_is_reported() {
        let mut expected = expect::init(&MODEL);
        // The last read-back (VOUTSIZE) returns the VGA default.
        let n = expected.len();
        expected[n - 1] = Transaction::read(ADDRESS, vec![0xF0]);
        let mut i2c = Mock::new(&expected);
        assert_eq!(
            new(i2c.clone()).init(&mut NoopDelay::new()),
            Err(Error::Verify {
                reg: reg::VOUTSIZE,
                wrote: 0x78,
                read: 0xF0
            })
        );
        i2c.done();
    }
}
