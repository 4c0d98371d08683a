//! The `.sure` model blob: parsed and checked once, then viewed in place (zero-copy).
//!
//! The byte layout is specified in `docs/BLOB_FORMAT.md`; the constants below are its
//! numbers. [`Model::from_bytes`] checks the header, the CRC-32, the config, every tensor
//! table entry (name, dtype, shape, size, alignment, bounds, order, duplicates) and that every
//! tensor the config requires is present with the shape the config implies. Afterwards the
//! tensors are slices of the caller's bytes, so a blob in flash stays in flash.

use core::fmt;

use crate::config::{
    AttentionMode, BinLayout, Config, FineInput, HeadAct, InputMode, LayerType, MatchMode,
    MAX_BINS, MAX_BLOCKS_PER_STAGE, MAX_LAYERS, N_STAGES,
};
use crate::error::BlobError;

/// First 8 bytes of every blob.
pub const MAGIC: [u8; 8] = *b"SUREBLOB";
/// Major version this build reads and writes.
pub const VERSION_MAJOR: u16 = 1;
/// Minor version this build reads and writes.
pub const VERSION_MINOR: u16 = 0;
/// Bytes of the fixed header.
pub const HEADER_LEN: usize = 64;
/// Bytes of the binary config block (starts right after the header).
pub const CONFIG_LEN: usize = 160;
/// Bytes of one tensor table entry.
pub const ENTRY_LEN: usize = 96;
/// Bytes of an entry's NUL-padded name field (names are at most `NAME_LEN - 1` bytes).
pub const NAME_LEN: usize = 48;
/// Alignment of the data section and of every tensor in it.
pub const DATA_ALIGN: usize = 16;
/// Most tensors a table may hold.
pub const MAX_TENSORS: usize = 4096;
/// Largest `tau_c_cells` of the config (cells per image; 2^24 is a 32768x32768 input).
pub const MAX_TAU_C_CELLS: u32 = 1 << 24;
/// Byte offset of the CRC-32 field; the CRC covers bytes `CRC_START..total_len`.
pub const CRC_OFFSET: usize = 12;
/// First byte covered by the CRC.
pub const CRC_START: usize = 16;

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DType {
    F32 = 0,
    F16 = 1,
    I8 = 2,
    I32 = 3,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::F32 | DType::I32 => 4,
            DType::F16 => 2,
            DType::I8 => 1,
        }
    }

    /// The dtype with table code `code`.
    pub const fn from_code(code: u8) -> Option<DType> {
        match code {
            0 => Some(DType::F32),
            1 => Some(DType::F16),
            2 => Some(DType::I8),
            3 => Some(DType::I32),
            _ => None,
        }
    }
}

/// One tensor of a parsed blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tensor<'a> {
    pub name: &'a str,
    pub dtype: DType,
    /// Dimensions; entries at and after `ndim` are 0.
    pub shape: [u32; 4],
    pub ndim: usize,
    /// The raw little-endian bytes (16-byte aligned inside the blob).
    pub data: &'a [u8],
    /// Quantization scale (1.0 for float tensors).
    pub scale: f32,
    /// Quantization zero point (0 for float tensors).
    pub zero_point: i32,
}

impl<'a> Tensor<'a> {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape[..self.ndim]
            .iter()
            .map(|&d| d as usize)
            .product()
    }

    /// The data as `T` if the tensor's dtype is `dtype` and the data are aligned for `T` and a
    /// whole number of them (`bytemuck`'s checked cast).
    pub fn view<T: bytemuck::Pod>(&self, dtype: DType) -> Option<&'a [T]> {
        if self.dtype != dtype {
            return None;
        }
        bytemuck::try_cast_slice(self.data).ok()
    }

    /// The data as f32, if this is an f32 tensor.
    pub fn as_f32(&self) -> Option<&'a [f32]> {
        self.view(DType::F32)
    }
}

/// What a required tensor is; with its indices it gives the tensor's name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TensorKind {
    BackboneWeight,
    BackboneBias,
    Aggregate,
    QProj,
    KProj,
    VProj,
    Merge,
    Mlp0,
    Mlp2,
    Norm1Weight,
    Norm1Bias,
    Norm2Weight,
    Norm2Bias,
    Proj2Weight,
    Proj2Bias,
    Proj4Weight,
    Proj4Bias,
    Proj8Weight,
    Proj8Bias,
    FusionMergeWeight,
    FusionMergeBias,
    ResidualWeight,
    ResidualBias,
    Head0Weight,
    Head0Bias,
    Head1Weight,
    Head1Bias,
}

/// A required tensor: its kind and indices (stage and block, layer, or axis 0 = x / 1 = y).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TensorKey {
    pub kind: TensorKind,
    pub i: u8,
    pub j: u8,
}

impl TensorKey {
    pub const fn new(kind: TensorKind, i: usize, j: usize) -> Self {
        TensorKey {
            kind,
            i: i as u8,
            j: j as u8,
        }
    }

    /// The tensor's name in a small stack buffer (built piece by piece: no `core::fmt` on the
    /// target, where it cost 4 KB of flash).
    pub fn name(&self) -> NameBuf {
        use TensorKind::*;
        let (i, j) = (usize::from(self.i), usize::from(self.j));
        let axis = if i == 0 { "x" } else { "y" };
        const L: &str = "coarse.layers.";
        // (prefix, first index, middle, second index, suffix)
        let (p, a, m, b, t): (&str, Option<usize>, &str, Option<usize>, &str) = match self.kind {
            BackboneWeight => ("backbone.stage", Some(i), ".", Some(j), ".weight"),
            BackboneBias => ("backbone.stage", Some(i), ".", Some(j), ".bias"),
            Aggregate => (L, Some(i), ".aggregate.weight", None, ""),
            QProj => (L, Some(i), ".q_proj.weight", None, ""),
            KProj => (L, Some(i), ".k_proj.weight", None, ""),
            VProj => (L, Some(i), ".v_proj.weight", None, ""),
            Merge => (L, Some(i), ".merge.weight", None, ""),
            Mlp0 => (L, Some(i), ".mlp.0.weight", None, ""),
            Mlp2 => (L, Some(i), ".mlp.2.weight", None, ""),
            Norm1Weight => (L, Some(i), ".norm1.weight", None, ""),
            Norm1Bias => (L, Some(i), ".norm1.bias", None, ""),
            Norm2Weight => (L, Some(i), ".norm2.weight", None, ""),
            Norm2Bias => (L, Some(i), ".norm2.bias", None, ""),
            Proj2Weight => ("fusion.proj2.weight", None, "", None, ""),
            Proj2Bias => ("fusion.proj2.bias", None, "", None, ""),
            Proj4Weight => ("fusion.proj4.weight", None, "", None, ""),
            Proj4Bias => ("fusion.proj4.bias", None, "", None, ""),
            Proj8Weight => ("fusion.proj8.weight", None, "", None, ""),
            Proj8Bias => ("fusion.proj8.bias", None, "", None, ""),
            FusionMergeWeight => ("fusion.merge.weight", None, "", None, ""),
            FusionMergeBias => ("fusion.merge.bias", None, "", None, ""),
            ResidualWeight => ("fusion.residual.weight", None, "", None, ""),
            ResidualBias => ("fusion.residual.bias", None, "", None, ""),
            Head0Weight => ("head.", None, axis, None, ".0.weight"),
            Head0Bias => ("head.", None, axis, None, ".0.bias"),
            Head1Weight => ("head.", None, axis, None, ".1.weight"),
            Head1Bias => ("head.", None, axis, None, ".1.bias"),
        };
        let mut n = NameBuf::new();
        n.push(p);
        if let Some(a) = a {
            n.push_num(a);
        }
        n.push(m);
        if let Some(b) = b {
            n.push_num(b);
        }
        n.push(t);
        n
    }
}

impl fmt::Display for TensorKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name().as_str())
    }
}

/// A tensor name formatted without allocation.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct NameBuf {
    buf: [u8; NAME_LEN],
    len: usize,
}

impl NameBuf {
    pub const fn new() -> Self {
        NameBuf {
            buf: [0; NAME_LEN],
            len: 0,
        }
    }

    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    pub fn as_str(&self) -> &str {
        core::str::from_utf8(self.as_bytes()).unwrap_or("")
    }
}

impl NameBuf {
    /// Appends `s` if it fits (else leaves the name as it is; every name sure-core builds is
    /// shorter than [`NAME_LEN`]).
    pub fn push(&mut self, s: &str) {
        let end = self.len + s.len();
        if end < NAME_LEN {
            self.buf[self.len..end].copy_from_slice(s.as_bytes());
            self.len = end;
        }
    }

    /// Appends `v` in decimal.
    pub fn push_num(&mut self, mut v: usize) {
        let mut digits = [0u8; 20];
        let mut k = digits.len();
        loop {
            k -= 1;
            digits[k] = b'0' + (v % 10) as u8;
            v /= 10;
            if v == 0 {
                break;
            }
        }
        // ASCII digits are UTF-8.
        self.push(core::str::from_utf8(&digits[k..]).unwrap_or(""));
    }

    /// `s` truncated to [`NAME_LEN`] bytes (at a character boundary).
    pub fn from_str_lossy(s: &str) -> Self {
        let mut n = NameBuf::new();
        for ch in s.chars() {
            let mut tmp = [0u8; 4];
            let b = ch.encode_utf8(&mut tmp).as_bytes();
            if n.len + b.len() > NAME_LEN {
                break;
            }
            n.buf[n.len..n.len + b.len()].copy_from_slice(b);
            n.len += b.len();
        }
        n
    }
}

impl fmt::Debug for NameBuf {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for NameBuf {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(feature = "defmt")]
impl defmt::Format for NameBuf {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(f, "{=str}", self.as_str())
    }
}

impl Default for NameBuf {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Write for NameBuf {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let end = self.len + s.len();
        if end >= NAME_LEN {
            return Err(fmt::Error);
        }
        self.buf[self.len..end].copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

/// The shape the config implies for `key` (zero-padded to rank 4).
pub fn expected_shape(cfg: &Config, key: TensorKey) -> [u32; 4] {
    use TensorKind::*;
    let d = cfg.d_model as u32;
    let cf = cfg.c_f as u32;
    let hh = cfg.head_hidden as u32;
    let (s, b) = (key.i as usize, key.j as usize);
    match key.kind {
        BackboneWeight => {
            let (ci, co, _) = cfg.block_io(s, b);
            [co as u32, ci as u32, 3, 3]
        }
        BackboneBias => [cfg.widths[s] as u32, 0, 0, 0],
        Aggregate => [d, 1, cfg.agg_size as u32, cfg.agg_size as u32],
        QProj | KProj | VProj | Merge => [d, d, 0, 0],
        Mlp0 => [2 * d, 2 * d, 0, 0],
        Mlp2 => [d, 2 * d, 0, 0],
        Norm1Weight | Norm1Bias | Norm2Weight | Norm2Bias => [d, 0, 0, 0],
        Proj2Weight => [cf, cfg.widths[1] as u32, 0, 0],
        Proj4Weight => [cf, cfg.widths[2] as u32, 0, 0],
        Proj8Weight => [cf, cfg.widths[3] as u32, 0, 0],
        FusionMergeWeight => [cf, 3 * cf, 0, 0],
        ResidualWeight => [cf, cfg.widths[1] as u32, 0, 0],
        Proj2Bias | Proj4Bias | Proj8Bias | FusionMergeBias | ResidualBias => [cf, 0, 0, 0],
        Head0Weight => [hh, cfg.fine_dim() as u32, 0, 0],
        Head0Bias => [hh, 0, 0, 0],
        Head1Weight => [cfg.head_out() as u32, hh, 0, 0],
        Head1Bias => [cfg.head_out() as u32, 0, 0, 0],
    }
}

/// Calls `f` for every tensor the config requires, in blob order.
pub fn for_each_required<E>(
    cfg: &Config,
    mut f: impl FnMut(TensorKey) -> Result<(), E>,
) -> Result<(), E> {
    use TensorKind::*;
    for s in 0..N_STAGES {
        for b in 0..cfg.blocks[s] {
            f(TensorKey::new(BackboneWeight, s, b))?;
            f(TensorKey::new(BackboneBias, s, b))?;
        }
    }
    for l in 0..cfg.n_layers {
        for kind in [
            Aggregate,
            QProj,
            KProj,
            VProj,
            Merge,
            Mlp0,
            Mlp2,
            Norm1Weight,
            Norm1Bias,
            Norm2Weight,
            Norm2Bias,
        ] {
            f(TensorKey::new(kind, l, 0))?;
        }
    }
    for kind in [
        Proj2Weight,
        Proj2Bias,
        Proj4Weight,
        Proj4Bias,
        Proj8Weight,
        Proj8Bias,
        FusionMergeWeight,
        FusionMergeBias,
        ResidualWeight,
        ResidualBias,
    ] {
        f(TensorKey::new(kind, 0, 0))?;
    }
    for axis in 0..2 {
        for kind in [Head0Weight, Head0Bias, Head1Weight, Head1Bias] {
            f(TensorKey::new(kind, axis, 0))?;
        }
    }
    Ok(())
}

/// CRC-32 (IEEE 802.3, reflected, as zlib's `crc32`: `crc`'s `CRC_32_ISO_HDLC`) of `bytes`.
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC32.checksum(bytes)
}

/// The blob's CRC-32, with `crc`'s one 256-entry table (1 KB of flash).
const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

fn u16_at(b: &[u8], off: usize) -> u16 {
    let mut a = [0u8; 2];
    a.copy_from_slice(&b[off..off + 2]);
    u16::from_le_bytes(a)
}

fn u32_at(b: &[u8], off: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[off..off + 4]);
    u32::from_le_bytes(a)
}

fn f32_at(b: &[u8], off: usize) -> f32 {
    f32::from_bits(u32_at(b, off))
}

/// A parsed, checked `.sure` blob: the config and a zero-copy view of the tensors.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    config: Config,
    table: &'a [u8],
    data: &'a [u8],
    n_tensors: usize,
}

impl<'a> Model<'a> {
    /// Parses and checks `blob`. Every malformation is a [`BlobError`]; nothing panics.
    pub fn from_bytes(blob: &'a [u8]) -> Result<Model<'a>, BlobError> {
        if blob.len() < HEADER_LEN {
            return Err(BlobError::TooShort {
                needed: HEADER_LEN,
                got: blob.len(),
            });
        }
        if blob[..8] != MAGIC[..] {
            return Err(BlobError::BadMagic);
        }
        let (major, minor) = (u16_at(blob, 8), u16_at(blob, 10));
        if major != VERSION_MAJOR || minor > VERSION_MINOR {
            return Err(BlobError::UnsupportedVersion { major, minor });
        }
        let total = u32_at(blob, 16) as usize;
        if total != blob.len() {
            if total > blob.len() {
                return Err(BlobError::TooShort {
                    needed: total,
                    got: blob.len(),
                });
            }
            return Err(BlobError::LengthMismatch {
                header: total,
                actual: blob.len(),
            });
        }
        let stored = u32_at(blob, CRC_OFFSET);
        let computed = crc32(&blob[CRC_START..]);
        if stored != computed {
            return Err(BlobError::Checksum { stored, computed });
        }
        let addr = blob.as_ptr() as usize % DATA_ALIGN;
        if addr != 0 {
            return Err(BlobError::Misaligned {
                address_mod_16: addr,
            });
        }
        let field = |name: &'static str, off: usize, want: usize| -> Result<(), BlobError> {
            let v = u32_at(blob, off) as usize;
            if v == want {
                Ok(())
            } else {
                Err(BlobError::BadLayout {
                    field: name,
                    value: v,
                })
            }
        };
        field("header_len", 20, HEADER_LEN)?;
        field("config_offset", 24, HEADER_LEN)?;
        field("config_len", 28, CONFIG_LEN)?;
        field("table_offset", 32, HEADER_LEN + CONFIG_LEN)?;
        field("entry_len", 40, ENTRY_LEN)?;
        field("flags", 52, 0)?;
        if let Some(k) = blob[56..HEADER_LEN].iter().position(|&b| b != 0) {
            return Err(BlobError::Reserved { offset: 56 + k });
        }
        let n_tensors = u32_at(blob, 36) as usize;
        if n_tensors > MAX_TENSORS {
            return Err(BlobError::BadLayout {
                field: "n_tensors",
                value: n_tensors,
            });
        }
        let table_off = HEADER_LEN + CONFIG_LEN;
        let table_end = table_off + n_tensors * ENTRY_LEN;
        let data_off = u32_at(blob, 44) as usize;
        let data_len = u32_at(blob, 48) as usize;
        let min_data_off = table_end.div_ceil(DATA_ALIGN) * DATA_ALIGN;
        if data_off != min_data_off {
            return Err(BlobError::BadLayout {
                field: "data_offset",
                value: data_off,
            });
        }
        if data_off.checked_add(data_len) != Some(total) {
            return Err(BlobError::BadLayout {
                field: "data_len",
                value: data_len,
            });
        }
        if let Some(k) = blob[table_end..data_off].iter().position(|&b| b != 0) {
            return Err(BlobError::Reserved {
                offset: table_end + k,
            });
        }
        let config = parse_config(&blob[HEADER_LEN..HEADER_LEN + CONFIG_LEN])?;
        let model = Model {
            config,
            table: &blob[table_off..table_end],
            data: &blob[data_off..],
            n_tensors,
        };
        model.check_table()?;
        model.check_required()?;
        Ok(model)
    }

    /// The model configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Number of tensors in the table.
    pub fn n_tensors(&self) -> usize {
        self.n_tensors
    }

    /// Tensor `index` of the table.
    pub fn tensor_at(&self, index: usize) -> Option<Tensor<'a>> {
        if index >= self.n_tensors {
            return None;
        }
        parse_entry(self.table, self.data, index).ok()
    }

    /// The tensor called `name`.
    pub fn tensor(&self, name: &str) -> Option<Tensor<'a>> {
        (0..self.n_tensors)
            .find(|&i| entry_name(self.table, i) == Some(name.as_bytes()))
            .and_then(|i| self.tensor_at(i))
    }

    /// The required tensor `key`.
    pub fn get(&self, key: TensorKey) -> Option<Tensor<'a>> {
        self.tensor(key.name().as_str())
    }

    /// The required tensor `key`, or `MissingTensor`.
    pub fn require(&self, key: TensorKey) -> Result<Tensor<'a>, BlobError> {
        self.get(key).ok_or(BlobError::MissingTensor { key })
    }

    /// The required tensor `key` as f32 (the error names the tensor).
    pub fn f32(&self, key: TensorKey) -> Result<&'a [f32], crate::Error> {
        let t = self.require(key)?;
        t.as_f32().ok_or(crate::Error::WeightDtype { key })
    }

    fn check_table(&self) -> Result<(), BlobError> {
        let mut prev_end = 0usize;
        for i in 0..self.n_tensors {
            let t = parse_entry(self.table, self.data, i)?;
            let off = t.data.as_ptr() as usize - self.data.as_ptr() as usize;
            if i > 0 && off < prev_end {
                return Err(BlobError::TensorOverlap {
                    index: i,
                    previous: i - 1,
                });
            }
            prev_end = off + t.data.len();
            for k in 0..i {
                if entry_name(self.table, k) == Some(t.name.as_bytes()) {
                    return Err(BlobError::DuplicateName { index: i, first: k });
                }
            }
        }
        Ok(())
    }

    fn check_required(&self) -> Result<(), BlobError> {
        for_each_required(&self.config, |key| {
            let t = self.require(key)?;
            let expected = expected_shape(&self.config, key);
            if t.shape != expected {
                return Err(BlobError::WrongShape {
                    key,
                    expected,
                    got: t.shape,
                });
            }
            Ok(())
        })
    }
}

fn entry_name(table: &[u8], index: usize) -> Option<&[u8]> {
    let e = table.get(index * ENTRY_LEN..index * ENTRY_LEN + NAME_LEN)?;
    let len = e.iter().position(|&c| c == 0)?;
    Some(&e[..len])
}

fn parse_entry<'a>(table: &'a [u8], data: &'a [u8], index: usize) -> Result<Tensor<'a>, BlobError> {
    let e = table
        .get(index * ENTRY_LEN..(index + 1) * ENTRY_LEN)
        .ok_or(BlobError::TooShort {
            needed: (index + 1) * ENTRY_LEN,
            got: table.len(),
        })?;
    let name_len = e[..NAME_LEN]
        .iter()
        .position(|&c| c == 0)
        .unwrap_or(NAME_LEN);
    if name_len == 0 || name_len == NAME_LEN || e[name_len..NAME_LEN].iter().any(|&c| c != 0) {
        return Err(BlobError::BadName { index });
    }
    let name = core::str::from_utf8(&e[..name_len]).map_err(|_| BlobError::BadName { index })?;
    let code = e[48];
    let dtype = DType::from_code(code).ok_or(BlobError::UnknownDtype { index, code })?;
    let ndim = e[49] as usize;
    if e[50] != 0 || e[51] != 0 {
        return Err(BlobError::Reserved {
            offset: index * ENTRY_LEN + 50,
        });
    }
    let mut shape = [0u32; 4];
    for (k, s) in shape.iter_mut().enumerate() {
        *s = u32_at(e, 52 + 4 * k);
    }
    if !(1..=4).contains(&ndim)
        || shape[..ndim].contains(&0)
        || shape[ndim..].iter().any(|&d| d != 0)
    {
        return Err(BlobError::BadShape { index });
    }
    let mut numel: usize = 1;
    for &d in &shape[..ndim] {
        numel = numel
            .checked_mul(d as usize)
            .ok_or(BlobError::BadShape { index })?;
    }
    let expected = numel
        .checked_mul(dtype.size())
        .ok_or(BlobError::BadShape { index })?;
    let offset = u32_at(e, 68) as usize;
    let nbytes = u32_at(e, 72) as usize;
    if nbytes != expected {
        return Err(BlobError::SizeMismatch {
            index,
            expected,
            got: nbytes,
        });
    }
    if !offset.is_multiple_of(DATA_ALIGN) {
        return Err(BlobError::TensorMisaligned { index, offset });
    }
    // Both come from u32 fields, but their sum does not fit a 32-bit usize (a tensor at
    // offset 0xFFFF_FFF0 wrapped to a small `end` on the Cortex-M7): add in u64.
    let end = offset as u64 + nbytes as u64;
    if end > data.len() as u64 {
        return Err(BlobError::TensorOutOfBounds {
            index,
            end: usize::try_from(end).unwrap_or(usize::MAX),
            data_len: data.len(),
        });
    }
    let end = end as usize; // <= data.len()
    let scale = f32_at(e, 76);
    let zero_point = u32_at(e, 80) as i32;
    let quant_ok = match dtype {
        DType::F32 | DType::F16 => scale == 1.0 && zero_point == 0,
        DType::I8 | DType::I32 => scale.is_finite() && scale > 0.0,
    };
    if !quant_ok {
        return Err(BlobError::BadQuant { index });
    }
    if let Some(k) = e[84..ENTRY_LEN].iter().position(|&c| c != 0) {
        return Err(BlobError::Reserved {
            offset: index * ENTRY_LEN + 84 + k,
        });
    }
    Ok(Tensor {
        name,
        dtype,
        shape,
        ndim,
        data: &data[offset..end],
        scale,
        zero_point,
    })
}

/// The enum coded at `off` of config block `c`: code `k` is `of[k]` (the enums' discriminants,
/// which [`encode_config`] writes).
fn variant<T: Copy>(c: &[u8], field: &'static str, off: usize, of: [T; 2]) -> Result<T, BlobError> {
    match u32_at(c, off) {
        v @ (0 | 1) => Ok(of[v as usize]),
        value => Err(BlobError::BadConfig { field, value }),
    }
}

fn parse_config(c: &[u8]) -> Result<Config, BlobError> {
    let bad = |field: &'static str, value: u32| BlobError::BadConfig { field, value };
    let u = |off: usize| u32_at(c, off);
    let range = |field: &'static str, off: usize, lo: u32, hi: u32| -> Result<usize, BlobError> {
        let v = u(off);
        if (lo..=hi).contains(&v) {
            Ok(v as usize)
        } else {
            Err(bad(field, v))
        }
    };
    let real = |field: &'static str, off: usize, lo: f32, hi: f32| -> Result<f32, BlobError> {
        let v = f32_at(c, off);
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(bad(field, v.to_bits()))
        }
    };
    let mut cfg = Config::TINY;
    cfg.input = variant(c, "input", 0, [InputMode::Gray255, InputMode::RgbImagenet])?;
    for s in 0..N_STAGES {
        cfg.widths[s] = range("widths", 4 + 4 * s, 1, 4096)?;
        cfg.blocks[s] = range("blocks", 20 + 4 * s, 1, MAX_BLOCKS_PER_STAGE as u32)?;
        cfg.strides[s] = range("strides", 36 + 4 * s, 1, 2)?;
    }
    if cfg.strides != [2, 1, 2, 2] {
        return Err(bad("strides", u(36)));
    }
    cfg.d_model = range("d_model", 52, 4, 4096)?;
    if cfg.d_model != cfg.widths[3] || !cfg.d_model.is_multiple_of(4) {
        return Err(bad("d_model", u(52)));
    }
    cfg.nhead = range("nhead", 56, 1, 64)?;
    if !cfg.d_model.is_multiple_of(cfg.nhead) {
        return Err(bad("nhead", u(56)));
    }
    cfg.n_layers = range("n_layers", 60, 0, MAX_LAYERS as u32)?;
    let mask = u(64);
    if cfg.n_layers < 32 && mask >> cfg.n_layers != 0 {
        return Err(bad("layer_types", mask));
    }
    for l in 0..MAX_LAYERS {
        cfg.layer_types[l] = if mask >> l & 1 == 1 {
            LayerType::Cross
        } else {
            LayerType::SelfAttention
        };
    }
    cfg.agg_size = range("agg_size", 68, 1, 16)?;
    let flags = u(72);
    if flags >> 5 != 0 {
        return Err(bad("flags", flags));
    }
    cfg.rope = flags & 1 != 0;
    cfg.rope_fp16 = flags & 2 != 0;
    cfg.residual_bn_relu = flags & 4 != 0;
    cfg.head_bn = flags & 8 != 0;
    cfg.bidirectional = flags & 16 != 0;
    cfg.attention = variant(
        c,
        "attention",
        76,
        [AttentionMode::Softmax, AttentionMode::Cosine],
    )?;
    cfg.cosine_scale = real("cosine_scale", 80, -1e6, 1e6)?;
    cfg.mlp_slope = real("mlp_slope", 84, -1e6, 1e6)?;
    cfg.tau = real("tau", 88, f32::MIN_POSITIVE, 1e6)?;
    cfg.tau_c = real("tau_c", 92, -1e6, 1e6)?;
    cfg.match_mode = variant(c, "match_mode", 96, [MatchMode::Mnn, MatchMode::TopK])?;
    cfg.topk_ratio = real("topk_ratio", 100, 0.0, 1.0)?;
    cfg.border_rm = range("border_rm", 104, 0, 1024)?;
    cfg.c_f = range("c_f", 108, 1, 4096)?;
    cfg.fine_input = variant(
        c,
        "fine_input",
        112,
        [FineInput::Fused, FineInput::FusedPlusCoarse],
    )?;
    cfg.head_hidden = range("head_hidden", 116, 1, 4096)?;
    cfg.head_act = variant(c, "head_act", 120, [HeadAct::Relu, HeadAct::Gelu])?;
    cfg.n_bins = range("n_bins", 124, 2, MAX_BINS as u32)?;
    cfg.bin_layout = variant(c, "bin_layout", 128, [BinLayout::Mid, BinLayout::Endpoints])?;
    let real64 = |field: &'static str, off: usize| -> Result<f64, BlobError> {
        let v = f64::from_bits(u32_at(c, off) as u64 | (u32_at(c, off + 4) as u64) << 32);
        if v.is_finite() && (0.0..=1.0).contains(&v) {
            Ok(v)
        } else {
            Err(bad(field, u32_at(c, off + 4)))
        }
    };
    cfg.quantile_a = real64("quantile_a", 132)?;
    cfg.quantile_e = real64("quantile_e", 140)?;
    cfg.ln_eps = real("ln_eps", 148, 0.0, 1.0)?;
    cfg.tau_c_cells = range("tau_c_cells", 152, 0, MAX_TAU_C_CELLS)? as u32;
    if let Some(k) = c[156..CONFIG_LEN].iter().position(|&b| b != 0) {
        return Err(BlobError::Reserved {
            offset: HEADER_LEN + 156 + k,
        });
    }
    Ok(cfg)
}

/// Writes `cfg` as the 160-byte config block (the inverse of the parser; used by writers).
pub fn encode_config(cfg: &Config) -> [u8; CONFIG_LEN] {
    let mut c = [0u8; CONFIG_LEN];
    let mut put = |off: usize, v: u32| c[off..off + 4].copy_from_slice(&v.to_le_bytes());
    put(0, cfg.input as u32);
    for s in 0..N_STAGES {
        put(4 + 4 * s, cfg.widths[s] as u32);
        put(20 + 4 * s, cfg.blocks[s] as u32);
        put(36 + 4 * s, cfg.strides[s] as u32);
    }
    put(52, cfg.d_model as u32);
    put(56, cfg.nhead as u32);
    put(60, cfg.n_layers as u32);
    let mut mask = 0u32;
    for l in 0..cfg.n_layers.min(MAX_LAYERS) {
        if cfg.layer_types[l] == LayerType::Cross {
            mask |= 1 << l;
        }
    }
    put(64, mask);
    put(68, cfg.agg_size as u32);
    let flags = cfg.rope as u32
        | (cfg.rope_fp16 as u32) << 1
        | (cfg.residual_bn_relu as u32) << 2
        | (cfg.head_bn as u32) << 3
        | (cfg.bidirectional as u32) << 4;
    put(72, flags);
    put(76, cfg.attention as u32);
    put(80, cfg.cosine_scale.to_bits());
    put(84, cfg.mlp_slope.to_bits());
    put(88, cfg.tau.to_bits());
    put(92, cfg.tau_c.to_bits());
    put(96, cfg.match_mode as u32);
    put(100, cfg.topk_ratio.to_bits());
    put(104, cfg.border_rm as u32);
    put(108, cfg.c_f as u32);
    put(112, cfg.fine_input as u32);
    put(116, cfg.head_hidden as u32);
    put(120, cfg.head_act as u32);
    put(124, cfg.n_bins as u32);
    put(128, cfg.bin_layout as u32);
    c[132..140].copy_from_slice(&cfg.quantile_a.to_le_bytes());
    c[140..148].copy_from_slice(&cfg.quantile_e.to_le_bytes());
    c[148..152].copy_from_slice(&cfg.ln_eps.to_le_bytes());
    c[152..156].copy_from_slice(&cfg.tau_c_cells.to_le_bytes());
    c
}

#[cfg(test)]
mod tests {
    use super::crc32;

    #[test]
    fn crc32_is_zlibs() {
        // The CRC-32 check value of the catalogue of parametrised CRCs, and zlib's crc32 of
        // the empty input and of "sure".
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc32(b"sure"), 0x2A25_F476);
    }
}
