//! Writes `.sure` blobs (the format of `docs/BLOB_FORMAT.md`, parsed by
//! `sure_core::Model::from_bytes`).

use anyhow::{bail, Result};
use sure_core::blob::{
    crc32, encode_config, CONFIG_LEN, CRC_OFFSET, CRC_START, DATA_ALIGN, ENTRY_LEN, HEADER_LEN,
    MAGIC, NAME_LEN, VERSION_MAJOR, VERSION_MINOR,
};
use sure_core::{Config, DType};

/// One tensor to write.
#[derive(Clone, Debug)]
pub struct TensorSpec {
    pub name: String,
    pub dtype: DType,
    pub shape: Vec<u32>,
    /// Little-endian element bytes.
    pub data: Vec<u8>,
    pub scale: f32,
    pub zero_point: i32,
}

impl TensorSpec {
    /// An f32 tensor.
    pub fn f32(name: &str, shape: &[u32], values: &[f32]) -> Self {
        TensorSpec {
            name: name.to_string(),
            dtype: DType::F32,
            shape: shape.to_vec(),
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            scale: 1.0,
            zero_point: 0,
        }
    }
}

/// Builds a blob from a config and tensors (written in the order added).
#[derive(Clone, Debug)]
pub struct BlobWriter {
    config: Config,
    tensors: Vec<TensorSpec>,
}

impl BlobWriter {
    pub fn new(config: Config) -> Self {
        BlobWriter {
            config,
            tensors: Vec::new(),
        }
    }

    pub fn push(&mut self, t: TensorSpec) -> &mut Self {
        self.tensors.push(t);
        self
    }

    /// The blob bytes (header, config, table, 16-byte aligned data, CRC-32).
    pub fn finish(&self) -> Result<Vec<u8>> {
        let n = self.tensors.len();
        let table_off = HEADER_LEN + CONFIG_LEN;
        let data_off = (table_off + n * ENTRY_LEN).div_ceil(DATA_ALIGN) * DATA_ALIGN;
        let mut table = Vec::with_capacity(n * ENTRY_LEN);
        let mut data: Vec<u8> = Vec::new();
        for t in &self.tensors {
            if t.name.is_empty() || t.name.len() >= NAME_LEN || t.name.contains('\0') {
                bail!(
                    "tensor name '{}' must be 1..{} bytes without NUL",
                    t.name,
                    NAME_LEN - 1
                );
            }
            if t.shape.is_empty() || t.shape.len() > 4 {
                bail!(
                    "tensor '{}' has rank {}, 1..4 supported",
                    t.name,
                    t.shape.len()
                );
            }
            let numel: usize = t.shape.iter().map(|&d| d as usize).product();
            if numel * t.dtype.size() != t.data.len() {
                bail!(
                    "tensor '{}': shape {:?} needs {} bytes, got {}",
                    t.name,
                    t.shape,
                    numel * t.dtype.size(),
                    t.data.len()
                );
            }
            data.resize(data.len().div_ceil(DATA_ALIGN) * DATA_ALIGN, 0);
            let offset = data.len();
            data.extend_from_slice(&t.data);
            let mut e = [0u8; ENTRY_LEN];
            e[..t.name.len()].copy_from_slice(t.name.as_bytes());
            e[48] = t.dtype as u8;
            e[49] = t.shape.len() as u8;
            for (k, &d) in t.shape.iter().enumerate() {
                e[52 + 4 * k..56 + 4 * k].copy_from_slice(&d.to_le_bytes());
            }
            e[68..72].copy_from_slice(&u32::try_from(offset)?.to_le_bytes());
            e[72..76].copy_from_slice(&u32::try_from(t.data.len())?.to_le_bytes());
            e[76..80].copy_from_slice(&t.scale.to_le_bytes());
            e[80..84].copy_from_slice(&t.zero_point.to_le_bytes());
            table.extend_from_slice(&e);
        }
        data.resize(data.len().div_ceil(DATA_ALIGN) * DATA_ALIGN, 0);
        let total = data_off + data.len();
        let mut blob = vec![0u8; total];
        blob[..8].copy_from_slice(&MAGIC);
        blob[8..10].copy_from_slice(&VERSION_MAJOR.to_le_bytes());
        blob[10..12].copy_from_slice(&VERSION_MINOR.to_le_bytes());
        let put = |b: &mut [u8], off: usize, v: usize| -> Result<()> {
            b[off..off + 4].copy_from_slice(&u32::try_from(v)?.to_le_bytes());
            Ok(())
        };
        put(&mut blob, 16, total)?;
        put(&mut blob, 20, HEADER_LEN)?;
        put(&mut blob, 24, HEADER_LEN)?;
        put(&mut blob, 28, CONFIG_LEN)?;
        put(&mut blob, 32, table_off)?;
        put(&mut blob, 36, n)?;
        put(&mut blob, 40, ENTRY_LEN)?;
        put(&mut blob, 44, data_off)?;
        put(&mut blob, 48, data.len())?;
        blob[HEADER_LEN..table_off].copy_from_slice(&encode_config(&self.config));
        blob[table_off..table_off + table.len()].copy_from_slice(&table);
        blob[data_off..].copy_from_slice(&data);
        fix_crc(&mut blob);
        Ok(blob)
    }
}

/// Recomputes the CRC-32 field of a blob (for tools and tests that edit blobs in place).
pub fn fix_crc(blob: &mut [u8]) {
    if blob.len() >= CRC_START {
        let c = crc32(&blob[CRC_START..]);
        blob[CRC_OFFSET..CRC_OFFSET + 4].copy_from_slice(&c.to_le_bytes());
    }
}

/// A small config that takes every code path of `tiny` in few bytes (widths 4/4/4/8, d 8, two
/// layers, 4 bins): for exhaustive corruption loops, fuzzing and the malformed-blob suite.
pub fn micro_config() -> Config {
    use sure_core::config::{LayerType, MAX_LAYERS};
    let mut layer_types = [LayerType::SelfAttention; MAX_LAYERS];
    layer_types[1] = LayerType::Cross;
    Config {
        widths: [4, 4, 4, 8],
        blocks: [1, 1, 1, 1],
        d_model: 8,
        nhead: 2,
        n_layers: 2,
        layer_types,
        c_f: 8,
        head_hidden: 8,
        n_bins: 4,
        ..Config::TINY
    }
}

/// A blob with every tensor `cfg` requires, filled with deterministic pseudo-random values
/// (for tests and size checks; not a trained model).
pub fn random_blob(cfg: &Config, seed: u64) -> Result<Vec<u8>> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.5
    };
    let mut w = BlobWriter::new(*cfg);
    sure_core::blob::for_each_required(cfg, |key| {
        let shape: Vec<u32> = sure_core::blob::expected_shape(cfg, key)
            .into_iter()
            .filter(|&d| d != 0)
            .collect();
        let numel: usize = shape.iter().map(|&d| d as usize).product();
        let vals: Vec<f32> = (0..numel).map(|_| next()).collect();
        w.push(TensorSpec::f32(key.name().as_str(), &shape, &vals));
        Ok::<(), ()>(())
    })
    .map_err(|_| anyhow::anyhow!("unreachable"))?;
    w.finish()
}
