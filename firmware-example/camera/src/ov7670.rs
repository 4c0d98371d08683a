//! OmniVision OV7670 set-up for QVGA (320x240) YUV 4:2:2 over embedded-hal 1.0 I2C.
//!
//! The OV7670 is the cheapest common parallel-bus VGA sensor. Its control port is SCCB
//! ([`crate::sccb`]); [`new`] gives the driver, [`MODEL`] is its set-up sequence.
//!
//! [`QVGA_YUV`] sets the sensor's VGA array to a 640x480 window and lets the DCW block
//! downsample it by 2 in both directions (the method of OmniVision's implementation guide),
//! with the output in YUYV order and full 0..255 range, so the luma bytes are the gray frame
//! (see [`crate::yuv`]). Auto exposure, gain and white balance stay on. Frame rate with a
//! 24 MHz XCLK: 30 fps (`CLKRC` divides the input clock by 2, `COM14`/`SCALING_PCLK_DIV`
//! halve PCLK to match the halved line length).
//!
//! The camera interface then sees, per frame: VSYNC high between frames, HREF high during each
//! of the 240 lines, 640 bytes (320 pixels x 2) per line, data valid on PCLK's rising edge
//! (`COM10` = 0). The register values and their decoding are tested here against
//! embedded-hal-mock; they have not yet been run on a physical sensor from this crate.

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
/// Bytes of one QVGA YUYV frame, the DMA buffer size.
pub const FRAME_BYTES: usize = WIDTH * HEIGHT * BYTES_PER_PIXEL;

/// Register addresses (datasheet names).
pub mod reg {
    /// Vertical frame control: VSTART/VSTOP low 2 bits.
    pub const VREF: u8 = 0x03;
    /// Common control 3: bit 2 enables downsampling, cropping and windowing (DCW).
    pub const COM3: u8 = 0x0C;
    /// Product ID, high byte (0x76).
    pub const PID: u8 = 0x0A;
    /// Product ID, low byte / version (0x73).
    pub const VER: u8 = 0x0B;
    /// Internal clock: prescaler of XCLK.
    pub const CLKRC: u8 = 0x11;
    /// Common control 7: bit 7 resets all registers; output format.
    pub const COM7: u8 = 0x12;
    /// Common control 8: automatic gain, exposure and white balance.
    pub const COM8: u8 = 0x13;
    /// Common control 10: VSYNC, HREF and PCLK polarities.
    pub const COM10: u8 = 0x15;
    /// Horizontal window start, high 8 bits.
    pub const HSTART: u8 = 0x17;
    /// Horizontal window stop, high 8 bits.
    pub const HSTOP: u8 = 0x18;
    /// Vertical window start, high 8 bits.
    pub const VSTART: u8 = 0x19;
    /// Vertical window stop, high 8 bits.
    pub const VSTOP: u8 = 0x1A;
    /// HREF control: HSTART/HSTOP low 3 bits.
    pub const HREF: u8 = 0x32;
    /// Line buffer test option: YUV output sequence (with COM13 bit 0).
    pub const TSLB: u8 = 0x3A;
    /// Common control 13: gamma, UV saturation, UV swap.
    pub const COM13: u8 = 0x3D;
    /// Common control 14: DCW and PCLK scaling.
    pub const COM14: u8 = 0x3E;
    /// Common control 15: output data range.
    pub const COM15: u8 = 0x40;
    /// Horizontal scale factor (bit 7: test pattern).
    pub const SCALING_XSC: u8 = 0x70;
    /// Vertical scale factor (bit 7: test pattern).
    pub const SCALING_YSC: u8 = 0x71;
    /// DCW control: horizontal and vertical downsampling.
    pub const SCALING_DCWCTR: u8 = 0x72;
    /// Clock divider of the DSP scaling block.
    pub const SCALING_PCLK_DIV: u8 = 0x73;
    /// Scaling output delay.
    pub const SCALING_PCLK_DELAY: u8 = 0xA2;
}

/// [`reg::PID`] of an OV7670.
pub const PID_OV7670: u8 = 0x76;
/// [`reg::VER`] of an OV7670.
pub const VER_OV7670: u8 = 0x73;
/// [`reg::COM7`] value that resets every register to its default.
pub const COM7_RESET: u8 = 0x80;
/// Time the sensor needs after a reset before it takes register writes.
pub const RESET_SETTLE_US: u32 = 1_000;

/// QVGA, YUV 4:2:2 (YUYV), full range, auto exposure/gain/white balance. Written in order
/// after a reset.
pub const QVGA_YUV: &[(u8, u8)] = &[
    (reg::CLKRC, 0x01),            // internal clock = XCLK / 2
    (reg::COM7, 0x00),             // YUV output, VGA array timing (the DCW scales it)
    (reg::COM10, 0x00),            // VSYNC and HREF active high, PCLK free-running
    (reg::TSLB, 0x04),             // bit 3 = 0 with COM13 bit 0 = 0: Y U Y V order
    (reg::COM13, 0xC0),            // gamma on, UV saturation auto, no UV swap
    (reg::COM15, 0xC0),            // output range 0x00..0xFF
    (reg::COM3, 0x04),             // DCW enable
    (reg::COM14, 0x19),            // manual scaling, PCLK / 2
    (reg::SCALING_XSC, 0x3A),      // no test pattern, default horizontal scale
    (reg::SCALING_YSC, 0x35),      // no test pattern, default vertical scale
    (reg::SCALING_DCWCTR, 0x11),   // downsample by 2 horizontally and vertically
    (reg::SCALING_PCLK_DIV, 0xF1), // DSP clock / 2
    (reg::SCALING_PCLK_DELAY, 0x02),
    (reg::HSTART, 0x16), // horizontal window 180..36 (wrapping at 784): 640 columns
    (reg::HSTOP, 0x04),
    (reg::HREF, 0x24),   // low bits: HSTART 4, HSTOP 4
    (reg::VSTART, 0x02), // vertical window 10..490: 480 rows
    (reg::VSTOP, 0x7A),
    (reg::VREF, 0x0A), // low bits: VSTART 2, VSTOP 2
    (reg::COM8, 0xE7), // fast AEC, unlimited AEC step, banding filter, AGC, AWB, AEC
];

/// Registers read back after the table (the format, DCW and downsampling settings that the
/// frame size depends on).
pub const VERIFY: &[u8] = &[reg::COM7, reg::COM3, reg::SCALING_DCWCTR];

/// The OV7670's set-up for [`crate::sccb::Sensor::init`]: afterwards the sensor streams
/// [`FRAME_BYTES`]-byte YUYV frames.
pub static MODEL: SensorModel = SensorModel {
    name: "OV7670",
    address: ADDRESS,
    id_registers: (reg::PID, reg::VER),
    id: (PID_OV7670, VER_OV7670),
    reset: (reg::COM7, COM7_RESET),
    reset_settle_us: RESET_SETTLE_US,
    table: QVGA_YUV,
    verify: VERIFY,
};

/// An OV7670 on an I2C bus.
pub type Ov7670<I2C> = Sensor<I2C>;

/// The OV7670 at [`ADDRESS`] on `i2c`.
pub fn new<I2C: I2c>(i2c: I2C) -> Ov7670<I2C> {
    Sensor::new(i2c, &MODEL)
}

/// The output window that a register table selects, decoded as the datasheet defines it:
/// `(columns, rows)` of the sensor array before downsampling, and the downsampling factors.
pub fn decode_window(table: &[(u8, u8)]) -> Option<((u16, u16), (u16, u16))> {
    let v = |r| table_value(table, r).map(u16::from);
    let (href, vref) = (v(reg::HREF)?, v(reg::VREF)?);
    let hstart = (v(reg::HSTART)? << 3) | (href & 0x7);
    let hstop = (v(reg::HSTOP)? << 3) | ((href >> 3) & 0x7);
    let vstart = (v(reg::VSTART)? << 2) | (vref & 0x3);
    let vstop = (v(reg::VSTOP)? << 2) | ((vref >> 2) & 0x3);
    // A line has 784 pixel clocks; the horizontal window may wrap around it.
    let columns = (hstop + 784 - hstart) % 784;
    let rows = vstop.checked_sub(vstart)?;
    let dcw = v(reg::SCALING_DCWCTR)?;
    let dcw_on = v(reg::COM3)? & 0x04 != 0;
    let factor = |bits: u16| if dcw_on { 1 << (bits & 0x3) } else { 1 };
    Some(((columns, rows), (factor(dcw), factor(dcw >> 4))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sccb::{expect, Error};
    use embedded_hal_mock::eh1::delay::NoopDelay;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction};

    fn read(reg: u8, value: u8) -> [Transaction; 2] {
        expect::read(ADDRESS, reg, value)
    }

    #[test]
    fn the_table_selects_qvga_yuyv_by_2x_downsampling() {
        // 640x480 of the array, halved in both directions: 320x240.
        assert_eq!(decode_window(QVGA_YUV), Some(((640, 480), (2, 2))));
        assert_eq!(table_value(QVGA_YUV, reg::COM7), Some(0x00), "YUV, not RGB");
        assert_eq!(table_value(QVGA_YUV, reg::COM15), Some(0xC0), "full range");
        // Y U Y V: TSLB bit 3 and COM13 bit 0 both clear.
        assert_eq!(table_value(QVGA_YUV, reg::TSLB).unwrap() & 0x08, 0);
        assert_eq!(table_value(QVGA_YUV, reg::COM13).unwrap() & 0x01, 0);
        // No test pattern.
        assert_eq!(table_value(QVGA_YUV, reg::SCALING_XSC).unwrap() & 0x80, 0);
        assert_eq!(table_value(QVGA_YUV, reg::SCALING_YSC).unwrap() & 0x80, 0);
        assert_eq!(FRAME_BYTES, 153_600);
    }

    #[test]
    fn no_register_is_written_twice_and_the_table_does_not_reset() {
        expect::table_is_clean(&MODEL);
    }

    #[test]
    fn init_probes_resets_writes_the_table_and_verifies() {
        let expected = expect::init(&MODEL);
        // The sequence spelled out once for this sensor: ID, reset, table, three read-backs.
        assert_eq!(expected.len(), 4 + 1 + QVGA_YUV.len() + 2 * 3);
        let mut i2c = Mock::new(&expected);
        new(i2c.clone()).init(&mut NoopDelay::new()).unwrap();
        i2c.done();
    }

    #[test]
    fn another_chip_is_refused_before_any_write() {
        let expected = [read(reg::PID, 0x26), read(reg::VER, 0x42)].concat();
        let mut i2c = Mock::new(&expected);
        assert_eq!(
            new(i2c.clone()).init(&mut NoopDelay::new()),
            Err(Error::WrongSensor {
                pid: 0x26,
                ver: 0x42
            })
        );
        i2c.done();
    }

    #[test]
    fn a_register_that_does_not_stick_is_reported() {
        let mut expected = [read(reg::PID, 0x76), read(reg::VER, 0x73)].concat();
        expected.push(Transaction::write(ADDRESS, vec![reg::COM7, 0x80]));
        expected.extend(
            QVGA_YUV
                .iter()
                .map(|&(r, v)| Transaction::write(ADDRESS, vec![r, v])),
        );
        expected.extend(read(reg::COM7, 0x00));
        expected.extend(read(reg::COM3, 0x00));
        let mut i2c = Mock::new(&expected);
        assert_eq!(
            new(i2c.clone()).init(&mut NoopDelay::new()),
            Err(Error::Verify {
                reg: reg::COM3,
                wrote: 0x04,
                read: 0x00
            })
        );
        i2c.done();
    }

    #[test]
    fn a_bus_error_stops_the_set_up() {
        use embedded_hal::i2c::ErrorKind;
        let expected = [
            Transaction::write(ADDRESS, vec![reg::PID]),
            Transaction::read(ADDRESS, vec![0]).with_error(ErrorKind::Other),
        ];
        let mut i2c = Mock::new(&expected);
        assert_eq!(
            new(i2c.clone()).init(&mut NoopDelay::new()),
            Err(Error::I2c(ErrorKind::Other))
        );
        i2c.done();
    }

    #[test]
    fn reads_use_a_stop_not_a_repeated_start() {
        // SCCB: a write of the address, then a separate read (no write_read transaction).
        let mut i2c = Mock::new(&read(reg::PID, 0x76));
        let mut cam = Sensor::with_address(i2c.clone(), &MODEL, ADDRESS);
        assert_eq!(cam.read_register(reg::PID), Ok(0x76));
        i2c.done();
    }
}
