//! Gray frames from YUV 4:2:2.
//!
//! The OV7670 set up by [`crate::ov7670`] sends `Y0 U0 Y1 V0 Y2 U2 ...` (YUYV): every even byte
//! is the luma of one pixel, which is the 8-bit gray image that the matcher wants. Interfaces
//! that can drop every other byte in hardware (STM32 DCMI byte-select mode) deliver the luma
//! plane directly and need no copy.

/// `src` is not twice as long as `dst`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LengthMismatch {
    /// Bytes of YUYV input needed for `dst`.
    pub needed: usize,
    /// Bytes of YUYV input given.
    pub got: usize,
}

/// Copies the luma bytes of the YUYV stream `src` into `dst` (one byte per pixel).
pub fn yuyv_to_gray(src: &[u8], dst: &mut [u8]) -> Result<(), LengthMismatch> {
    let needed = dst.len() * 2;
    if src.len() != needed {
        return Err(LengthMismatch {
            needed,
            got: src.len(),
        });
    }
    for (gray, pair) in dst.iter_mut().zip(src.chunks_exact(2)) {
        *gray = pair[0];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn takes_every_even_byte() {
        let src = [10, 128, 20, 129, 30, 130, 40, 131];
        let mut dst = [0u8; 4];
        yuyv_to_gray(&src, &mut dst).unwrap();
        assert_eq!(dst, [10, 20, 30, 40]);
    }

    #[test]
    fn rejects_a_wrong_length() {
        let mut dst = [0u8; 4];
        assert_eq!(
            yuyv_to_gray(&[0; 7], &mut dst),
            Err(LengthMismatch { needed: 8, got: 7 })
        );
    }
}
