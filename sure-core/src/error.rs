//! Error values of `sure-core`: small `Copy` enums with the numbers that explain them.
//!
//! [`BlobError`] is returned while a `.sure` blob is parsed ([`crate::Model::from_bytes`]);
//! [`Error`] by [`crate::Matcher`]. Both implement `Display`, and `defmt::Format` behind the
//! `defmt` feature.

use core::fmt;

use crate::blob::TensorKey;

/// A malformed or unsupported `.sure` blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlobError {
    /// The blob is shorter than a structure that must be in it.
    TooShort { needed: usize, got: usize },
    /// The first 8 bytes are not `SUREBLOB`.
    BadMagic,
    /// A version this build does not read.
    UnsupportedVersion { major: u16, minor: u16 },
    /// The blob does not start on a 16-byte boundary, so its f32 data cannot be viewed in place.
    Misaligned { address_mod_16: usize },
    /// The header's total length disagrees with the slice's length.
    LengthMismatch { header: usize, actual: usize },
    /// The CRC-32 over bytes 16.. does not match the header.
    Checksum { stored: u32, computed: u32 },
    /// A header field that locates a section is inconsistent (`field` names it).
    BadLayout { field: &'static str, value: usize },
    /// A reserved field is not zero.
    Reserved { offset: usize },
    /// A config field is out of range or unknown (`field` names it).
    BadConfig { field: &'static str, value: u32 },
    /// Tensor `index` has a name that is empty, not NUL-padded or not UTF-8.
    BadName { index: usize },
    /// Tensor `index` has an unknown dtype code.
    UnknownDtype { index: usize, code: u8 },
    /// Tensor `index` has a rank outside 1..=4 or a zero / non-zero-padded dimension.
    BadShape { index: usize },
    /// Tensor `index`'s byte length disagrees with its shape and dtype.
    SizeMismatch {
        index: usize,
        expected: usize,
        got: usize,
    },
    /// Tensor `index`'s data offset is not a multiple of 16.
    TensorMisaligned { index: usize, offset: usize },
    /// Tensor `index` reaches past the data section.
    TensorOutOfBounds {
        index: usize,
        end: usize,
        data_len: usize,
    },
    /// Tensor `index` starts before the end of tensor `previous` (the table is sorted by offset).
    TensorOverlap { index: usize, previous: usize },
    /// Two tensors have the same name.
    DuplicateName { index: usize, first: usize },
    /// Quantization parameters of tensor `index` are invalid (scale not finite and > 0).
    BadQuant { index: usize },
    /// A tensor the config requires is absent.
    MissingTensor { key: TensorKey },
    /// A required tensor has a shape other than the config implies.
    WrongShape {
        key: TensorKey,
        expected: [u32; 4],
        got: [u32; 4],
    },
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use BlobError::*;
        match *self {
            TooShort { needed, got } => write!(f, "blob truncated: needs {needed} bytes, got {got}"),
            BadMagic => write!(f, "not a .sure blob (bad magic)"),
            UnsupportedVersion { major, minor } => {
                write!(f, "unsupported .sure version {major}.{minor} (this build reads 1.0)")
            }
            Misaligned { address_mod_16 } => write!(
                f,
                "blob must start on a 16-byte boundary (address % 16 = {address_mod_16})"
            ),
            LengthMismatch { header, actual } => {
                write!(f, "header says {header} bytes, blob has {actual}")
            }
            Checksum { stored, computed } => write!(
                f,
                "checksum mismatch: header {stored:#010x}, data {computed:#010x} (corrupt blob)"
            ),
            BadLayout { field, value } => write!(f, "bad header field {field} = {value}"),
            Reserved { offset } => write!(f, "reserved byte at offset {offset} is not zero"),
            BadConfig { field, value } => write!(f, "bad config field {field} = {value}"),
            BadName { index } => write!(f, "tensor {index}: bad name"),
            UnknownDtype { index, code } => write!(f, "tensor {index}: unknown dtype code {code}"),
            BadShape { index } => write!(f, "tensor {index}: bad rank or dimensions"),
            SizeMismatch { index, expected, got } => write!(
                f,
                "tensor {index}: shape and dtype need {expected} bytes, table says {got}"
            ),
            TensorMisaligned { index, offset } => {
                write!(f, "tensor {index}: data offset {offset} is not 16-byte aligned")
            }
            TensorOutOfBounds { index, end, data_len } => write!(
                f,
                "tensor {index}: ends at {end}, past the data section ({data_len} bytes)"
            ),
            TensorOverlap { index, previous } => write!(
                f,
                "tensor {index} overlaps or precedes tensor {previous} (table must be sorted by offset)"
            ),
            DuplicateName { index, first } => {
                write!(f, "tensor {index} has the same name as tensor {first}")
            }
            BadQuant { index } => write!(f, "tensor {index}: bad quantization parameters"),
            MissingTensor { key } => write!(f, "missing tensor {key}"),
            WrongShape { key, expected, got } => {
                write!(f, "tensor {key}: shape {got:?}, config needs {expected:?}")
            }
        }
    }
}

/// An error of [`crate::Matcher`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// The model blob is malformed.
    Blob(BlobError),
    /// The model uses an option this build does not implement (`what` names it).
    Unsupported { what: &'static str },
    /// A weight is not f32 (the reference path reads f32 only).
    WeightDtype { key: crate::blob::TensorKey },
    /// Width and height must be positive multiples of 8 (and the coarse grid at least 3x3).
    BadDimensions { width: usize, height: usize },
    /// The arena is smaller than [`crate::arena_bytes`] says.
    ArenaTooSmall { needed: usize, got: usize },
    /// The arena does not start on a 4-byte boundary.
    ArenaMisaligned { address_mod_4: usize },
    /// A frame's size differs from the matcher's.
    FrameSize {
        expected_width: usize,
        expected_height: usize,
        width: usize,
        height: usize,
    },
    /// An int8 layer whose int32 accumulator some input could overflow: for output channel
    /// `channel` of `tensor` (the bias), `|bias| + 255 * sum |w|` exceeds `i32::MAX`.
    AccumulatorOverflow {
        tensor: crate::blob::NameBuf,
        channel: usize,
    },
    /// A frame has a zero width or height.
    FrameEmpty { width: usize, height: usize },
    /// A frame's stride is smaller than its width.
    FrameStride { width: usize, stride: usize },
    /// A frame's data is shorter than `stride * (height - 1) + width`.
    FrameData { needed: usize, got: usize },
    /// `match_to_keyframe` before `set_keyframe` (or after `match_pair`, which reuses its storage).
    NoKeyframe,
    /// The output slice cannot hold all filtered matches.
    OutputTooSmall { needed: usize, got: usize },
    /// A slice given to a stage or the filter (scratch, features, records) holds fewer elements
    /// than the call needs. The matchers size every such slice from their plan (`new`), so only
    /// a direct caller of a stage can meet it.
    BufferTooSmall { needed: usize, got: usize },
    /// An internal invariant failed; please report it (it is never expected).
    Internal { code: u32 },
}

impl Error {
    /// `BufferTooSmall { needed, got }` unless `got >= needed`.
    pub(crate) fn check_buffer(needed: usize, got: usize) -> Result<(), Error> {
        if got < needed {
            return Err(Error::BufferTooSmall { needed, got });
        }
        Ok(())
    }

    /// `OutputTooSmall { needed, got }` unless `got >= needed`.
    pub(crate) fn check_output(needed: usize, got: usize) -> Result<(), Error> {
        if got < needed {
            return Err(Error::OutputTooSmall { needed, got });
        }
        Ok(())
    }
}

impl From<BlobError> for Error {
    fn from(e: BlobError) -> Self {
        Error::Blob(e)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use Error::*;
        match *self {
            Blob(e) => write!(f, "model blob: {e}"),
            Unsupported { what } => write!(f, "unsupported model option: {what}"),
            WeightDtype { key } => {
                write!(f, "weight {key} is not f32 (the reference path needs f32)")
            }
            BadDimensions { width, height } => write!(
                f,
                "frame size {width}x{height}: sides must be multiples of 8 and at least 24"
            ),
            ArenaTooSmall { needed, got } => {
                write!(f, "arena too small: needs {needed} bytes, got {got}")
            }
            ArenaMisaligned { address_mod_4 } => {
                write!(
                    f,
                    "arena must be 4-byte aligned (address % 4 = {address_mod_4})"
                )
            }
            FrameSize {
                expected_width,
                expected_height,
                width,
                height,
            } => write!(
                f,
                "frame is {width}x{height}, matcher was made for {expected_width}x{expected_height}"
            ),
            FrameEmpty { width, height } => write!(f, "frame is {width}x{height}: empty"),
            AccumulatorOverflow { tensor, channel } => write!(
                f,
                "int8 layer {tensor} channel {channel}: |bias| + 255 * sum |weight| exceeds \
                 the int32 accumulator, some input would overflow it"
            ),
            FrameStride { width, stride } => {
                write!(f, "frame stride {stride} is smaller than its width {width}")
            }
            FrameData { needed, got } => {
                write!(f, "frame data too short: needs {needed} bytes, got {got}")
            }
            NoKeyframe => write!(f, "no keyframe set"),
            OutputTooSmall { needed, got } => {
                write!(f, "output holds {got} matches, {needed} needed")
            }
            BufferTooSmall { needed, got } => {
                write!(f, "buffer holds {got} elements, {needed} needed")
            }
            Internal { code } => write!(f, "internal error {code} (a bug in sure-core)"),
        }
    }
}
