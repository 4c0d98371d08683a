//! Reading images for the matcher: any PNG, JPEG or PNM (PGM/PPM, as HPatches ships) file,
//! converted to 8-bit gray, with bounds that keep a bad input from exhausting memory, and the
//! choice of the model input size.
//!
//! Conversions, each reported as a note to the user:
//! - colour (RGB, RGBA, gray + alpha) becomes gray by the Rec. 709 luma weights
//!   (0.2126 R + 0.7152 G + 0.0722 B, as the `image` crate does), alpha is dropped;
//! - 16-bit and float samples are scaled to 8 bits (`v * 255 / 65535`, rounded).
//!
//! Limits: an image side may not exceed [`MAX_SIDE`] pixels and an image may not exceed
//! [`MAX_PIXELS`] pixels; larger files are refused before they are decoded. An image smaller
//! than one coarse cell ([`MIN_SIDE`] = 8 pixels) on either side is refused too: there is
//! nothing to match in it.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use image::{imageops::FilterType, DynamicImage, GrayImage, ImageReader, Limits};

/// Largest accepted image side, in pixels.
pub const MAX_SIDE: u32 = 16_384;
/// Largest accepted image size, in pixels (64 megapixels).
pub const MAX_PIXELS: u64 = 64 * 1024 * 1024;
/// Smallest accepted image side, in pixels: one coarse cell of the model.
pub const MIN_SIDE: u32 = 8;
/// The model's coarse cell, in pixels of its input: input sides are multiples of it.
pub const CELL: u32 = 8;
/// Largest model input side. The matcher's work grows with the square of the cell count (the
/// coarse similarity), so 2048 px (65,536 cells at 2048x2048) is already minutes per pair.
pub const MAX_INPUT_SIDE: u32 = 2048;
/// Smallest model input side: three coarse cells, the least that leaves a cell inside the
/// one-cell border that coarse matching drops.
pub const MIN_INPUT_SIDE: u32 = 3 * CELL;

/// An image read from disk as 8-bit gray, with what was done to it.
pub struct GrayInput {
    /// Where it came from.
    pub path: PathBuf,
    /// The pixels, at the file's own resolution.
    pub gray: GrayImage,
    /// Conversions applied on reading (colour to gray, 16-bit to 8-bit), for the user.
    pub notes: Vec<String>,
}

impl GrayInput {
    /// `(width, height)` of the original image.
    pub fn size(&self) -> (u32, u32) {
        self.gray.dimensions()
    }
}

/// Reads `path` as 8-bit gray. Errors name the file and say what is wrong in one line.
pub fn load_gray(path: &Path) -> Result<GrayInput> {
    let shown = path.display();
    if !path.exists() {
        bail!("image '{shown}' does not exist");
    }
    if path.is_dir() {
        bail!("image '{shown}' is a directory, not an image file");
    }
    let reader = ImageReader::open(path).with_context(|| format!("cannot open image '{shown}'"))?;
    let reader = reader
        .with_guessed_format()
        .with_context(|| format!("cannot read image '{shown}'"))?;
    if reader.format().is_none() {
        bail!("'{shown}' is not a PNG, JPEG or PNM (PGM/PPM) image");
    }
    // Check the header's size before decoding anything.
    let (w, h) = ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(anyhow::Error::from)
        .and_then(|r| r.into_dimensions().map_err(anyhow::Error::from))
        .map_err(|e| {
            anyhow::anyhow!("cannot decode image '{shown}' (truncated or corrupt file?): {e}")
        })?;
    check_size(&shown, w, h)?;
    let mut reader = reader;
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_PIXELS * 16);
    reader.limits(limits);
    let img = reader.decode().map_err(|e| {
        anyhow::anyhow!("cannot decode image '{shown}' (truncated or corrupt file?): {e}")
    })?;
    let (gray, notes) = to_gray8(img);
    Ok(GrayInput {
        path: path.to_path_buf(),
        gray,
        notes,
    })
}

fn check_size(shown: &dyn fmt::Display, w: u32, h: u32) -> Result<()> {
    if w > MAX_SIDE || h > MAX_SIDE || u64::from(w) * u64::from(h) > MAX_PIXELS {
        bail!(
            "image '{shown}' is {w}x{h} px, above the limit of {MAX_SIDE} px per side and {} megapixels; downscale it first",
            MAX_PIXELS / (1024 * 1024)
        );
    }
    if w < MIN_SIDE || h < MIN_SIDE {
        bail!("image '{shown}' is {w}x{h} px, smaller than one coarse cell ({MIN_SIDE}x{MIN_SIDE} px)");
    }
    Ok(())
}

/// Converts any decoded image to 8-bit gray, saying what was converted.
pub fn to_gray8(img: DynamicImage) -> (GrayImage, Vec<String>) {
    use image::ColorType as C;
    let color = img.color();
    let mut notes = Vec::new();
    let deep = matches!(
        color,
        C::L16 | C::La16 | C::Rgb16 | C::Rgba16 | C::Rgb32F | C::Rgba32F
    );
    let colour = matches!(
        color,
        C::Rgb8 | C::Rgba8 | C::Rgb16 | C::Rgba16 | C::Rgb32F | C::Rgba32F
    );
    if colour {
        notes.push("colour image converted to gray, Rec. 709 luma".to_string());
    }
    if deep {
        notes.push(format!(
            "{}-bit samples converted to 8-bit",
            color.bits_per_pixel() / u16::from(color.channel_count())
        ));
    }
    if color.has_alpha() {
        notes.push("alpha channel ignored".to_string());
    }
    let gray = match img {
        DynamicImage::ImageLuma8(g) => g,
        other => other.to_luma8(),
    };
    (gray, notes)
}

/// A model input size in pixels: both sides multiples of [`CELL`], at least [`MIN_INPUT_SIDE`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct InputSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl fmt::Display for InputSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

impl InputSize {
    /// Checks an explicit size such as `--size 320x240`.
    pub fn new(width: u32, height: u32) -> Result<Self> {
        if width / CELL * CELL != width || height / CELL * CELL != height {
            bail!("model input {width}x{height} must have both sides multiples of {CELL}");
        }
        if width < MIN_INPUT_SIDE || height < MIN_INPUT_SIDE {
            bail!("model input {width}x{height} is too small: each side needs at least {MIN_INPUT_SIDE} px (three coarse cells)");
        }
        if width > MAX_INPUT_SIDE || height > MAX_INPUT_SIDE {
            bail!(
                "model input {width}x{height} is above the limit of {MAX_INPUT_SIDE} px per side"
            );
        }
        Ok(Self { width, height })
    }

    /// Parses `WxH`.
    pub fn parse(s: &str) -> Result<Self> {
        let (w, h) = s
            .split_once(['x', 'X'])
            .with_context(|| format!("size '{s}' is not of the form WIDTHxHEIGHT, e.g. 320x240"))?;
        let w: u32 = w
            .trim()
            .parse()
            .with_context(|| format!("size '{s}': bad width"))?;
        let h: u32 = h
            .trim()
            .parse()
            .with_context(|| format!("size '{s}': bad height"))?;
        Self::new(w, h)
    }

    /// Keeps the aspect of a `w x h` image with its longer side at `max_side`, each side
    /// rounded to the nearest multiple of [`CELL`] (at least [`MIN_INPUT_SIDE`]).
    pub fn fit_longer(w: u32, h: u32, max_side: u32) -> Result<Self> {
        let s = f64::from(max_side) / f64::from(w.max(h).max(1));
        Self::scaled(w, h, s)
    }

    /// Keeps the aspect of a `w x h` image with its shorter side at `short_side` (the HPatches
    /// protocol), each side rounded to the nearest multiple of [`CELL`].
    pub fn fit_shorter(w: u32, h: u32, short_side: u32) -> Result<Self> {
        let s = f64::from(short_side) / f64::from(w.min(h).max(1));
        Self::scaled(w, h, s)
    }

    fn scaled(w: u32, h: u32, s: f64) -> Result<Self> {
        let round = |v: u32| -> u32 {
            let cells = (f64::from(v) * s / f64::from(CELL))
                .round()
                .min(f64::from(u32::MAX / CELL)) as u32;
            (cells * CELL).max(MIN_INPUT_SIDE)
        };
        Self::new(round(w), round(h)).with_context(|| format!("a {w}x{h} image scaled by {s:.3}"))
    }
}

/// Resizes `img` to `size` (triangle filter, whose support widens when shrinking, so large
/// downscales are anti-aliased). Returns the image unchanged when it already has that size.
pub fn resize_to(img: &GrayImage, size: InputSize) -> GrayImage {
    if img.dimensions() == (size.width, size.height) {
        return img.clone();
    }
    image::imageops::resize(img, size.width, size.height, FilterType::Triangle)
}

/// Factors `(sx, sy)` that take a model-input coordinate back to the original image:
/// `x_orig = x_in * sx`. Pixel `i` of the input covers `[i, i+1)`; coordinates are continuous
/// with pixel centres at `i + 0.5` on both sides, so a plain scale maps them exactly.
pub fn to_original_scale(original: (u32, u32), input: InputSize) -> (f64, f64) {
    (
        f64::from(original.0) / f64::from(input.width),
        f64::from(original.1) / f64::from(input.height),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_keep_aspect_in_multiples_of_eight() {
        assert_eq!(
            InputSize::fit_longer(640, 480, 320).unwrap(),
            InputSize {
                width: 320,
                height: 240
            }
        );
        assert_eq!(
            InputSize::fit_longer(1000, 700, 320).unwrap(),
            InputSize {
                width: 320,
                height: 224
            }
        );
        assert_eq!(
            InputSize::fit_shorter(1000, 750, 240).unwrap(),
            InputSize {
                width: 320,
                height: 240
            }
        );
        let err = InputSize::fit_shorter(20, 2000, 240).unwrap_err();
        assert!(
            format!("{err:#}").contains("above the limit of 2048"),
            "{err:#}"
        );
        assert_eq!(
            InputSize::fit_longer(4000, 10, 320).unwrap(),
            InputSize {
                width: 320,
                height: 24
            }
        );
    }

    #[test]
    fn explicit_sizes_are_checked() {
        assert_eq!(
            InputSize::parse("320x240").unwrap(),
            InputSize {
                width: 320,
                height: 240
            }
        );
        assert!(InputSize::parse("321x240").is_err());
        assert!(InputSize::parse("16x240").is_err());
        assert!(InputSize::parse("big").is_err());
        assert!(InputSize::parse("320x").is_err());
    }

    #[test]
    fn gray_conversion_notes() {
        let rgb =
            DynamicImage::ImageRgb8(image::RgbImage::from_pixel(9, 9, image::Rgb([255, 0, 0])));
        let (g, notes) = to_gray8(rgb);
        assert_eq!(g.get_pixel(0, 0).0[0], 54);
        assert_eq!(notes.len(), 1);
        let deep = DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
            9,
            9,
            image::Luma([65535u16]),
        ));
        let (g, notes) = to_gray8(deep);
        assert_eq!(g.get_pixel(0, 0).0[0], 255);
        assert!(notes[0].contains("16-bit"), "{notes:?}");
        let (_, notes) = to_gray8(DynamicImage::ImageLuma8(GrayImage::new(9, 9)));
        assert!(notes.is_empty());
    }
}
