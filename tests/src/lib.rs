//! Shared helpers for the integration tests: reading golden vectors, recording the matcher's
//! traced tensors in PyTorch layout, and comparing them with a stated tolerance; [`firmware`]
//! holds what the firmware (QEMU) tests share.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use safetensors::{Dtype, SafeTensors};
use sure_core::{Trace, TraceData};

pub mod firmware;

/// The workspace root (parent of `tests/`).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A golden tensor, values widened to f64 (f32, i32 and u8 are all exact in f64).
#[derive(Clone, Debug)]
pub struct GoldenTensor {
    pub shape: Vec<usize>,
    pub dtype: Dtype,
    pub values: Vec<f64>,
}

/// A golden file: its tensors and metadata.
pub struct Golden {
    pub tensors: HashMap<String, GoldenTensor>,
    pub metadata: HashMap<String, String>,
}

impl Golden {
    /// Reads `tests/golden/<name>`.
    pub fn load(name: &str) -> Result<Golden> {
        let path = root().join("tests/golden").join(name);
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let (_, meta) = SafeTensors::read_metadata(&bytes)?;
        let metadata = meta.metadata().clone().unwrap_or_default();
        let st = SafeTensors::deserialize(&bytes)?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            let d = view.data();
            let values: Vec<f64> = match view.dtype() {
                Dtype::F32 => d
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                    .collect(),
                Dtype::I32 => d
                    .chunks_exact(4)
                    .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
                    .collect(),
                Dtype::I64 => d
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f64)
                    .collect(),
                Dtype::U8 | Dtype::BOOL => d.iter().map(|&v| v as f64).collect(),
                other => bail!("{name}: dtype {other:?} not handled"),
            };
            tensors.insert(
                name,
                GoldenTensor {
                    shape: view.shape().to_vec(),
                    dtype: view.dtype(),
                    values,
                },
            );
        }
        Ok(Golden { tensors, metadata })
    }

    pub fn get(&self, name: &str) -> Result<&GoldenTensor> {
        self.tensors
            .get(name)
            .ok_or_else(|| anyhow!("golden has no tensor '{name}'"))
    }

    /// A u8 frame (`frame_a`, `frame_b`) and its width and height.
    pub fn frame(&self, name: &str) -> Result<(Vec<u8>, usize, usize)> {
        let t = self.get(name)?;
        if t.shape.len() != 2 {
            bail!("{name}: shape {:?} is not [H, W]", t.shape);
        }
        Ok((
            t.values.iter().map(|&v| v as u8).collect(),
            t.shape[1],
            t.shape[0],
        ))
    }
}

/// A tensor assembled from trace pieces, in PyTorch layout (batch dropped).
#[derive(Clone, Debug, Default)]
pub struct Recorded {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// A [`Trace`] that assembles every traced tensor in PyTorch layout, and counts stages.
#[derive(Default)]
pub struct Recorder {
    pub tensors: HashMap<String, Recorded>,
    pub stages: Vec<sure_core::Stage>,
}

impl Recorder {
    fn slot(&mut self, name: &str, shape: &[usize]) -> &mut Recorded {
        let r = self.tensors.entry(name.to_string()).or_default();
        if r.shape != shape {
            r.shape = shape.to_vec();
            r.values = vec![f32::NAN; shape.iter().product()];
        }
        r
    }
}

impl Trace for Recorder {
    fn stage(&mut self, stage: sure_core::Stage) {
        self.stages.push(stage);
    }

    fn wants_tensors(&self) -> bool {
        true
    }

    fn tensor(&mut self, name: &str, data: TraceData<'_>) {
        match data {
            TraceData::ChwRow { c, h, w, y, data } => {
                let r = self.slot(name, &[c, h, w]);
                for ch in 0..c {
                    r.values[(ch * h + y) * w..(ch * h + y + 1) * w]
                        .copy_from_slice(&data[ch * w..(ch + 1) * w]);
                }
            }
            TraceData::Token { h, w, c, t, data } => {
                let r = self.slot(name, &[c, h, w]);
                for (ch, &v) in data[..c].iter().enumerate() {
                    r.values[ch * h * w + t] = v;
                }
            }
            TraceData::Hwc { h, w, c, data } => {
                let r = self.slot(name, &[c, h, w]);
                for t in 0..h * w {
                    for ch in 0..c {
                        r.values[ch * h * w + t] = data[t * c + ch];
                    }
                }
            }
            TraceData::MatRow { n, m, i, data } => {
                let r = self.slot(name, &[n, m]);
                r.values[i * m..(i + 1) * m].copy_from_slice(data);
            }
            TraceData::Vector { data } => {
                let r = self.slot(name, &[data.len()]);
                r.values.copy_from_slice(data);
            }
            TraceData::MatchRow { k, data } => {
                let r = self.tensors.entry(name.to_string()).or_default();
                let width = data.len();
                if r.shape.len() != 2 || r.shape[1] != width {
                    r.shape = vec![0, width];
                    r.values.clear();
                }
                if k >= r.shape[0] {
                    r.shape[0] = k + 1;
                    r.values.resize((k + 1) * width, f32::NAN);
                }
                r.values[k * width..(k + 1) * width].copy_from_slice(data);
            }
        }
    }
}

/// The tolerance of the golden tests: `max |a - b| <= rel * max(1, max |b|)` over the tensor
/// (`b` the PyTorch value), i.e. relative to the tensor's scale, absolute below 1.
pub const REL_TOL: f64 = 1e-4;

/// Comparison of a recorded tensor with its golden.
#[derive(Clone, Copy, Debug)]
pub struct Diff {
    pub max_abs: f64,
    pub scale: f64,
    pub numel: usize,
}

impl Diff {
    pub fn rel(&self) -> f64 {
        self.max_abs / self.scale
    }
    pub fn ok(&self) -> bool {
        self.rel() <= REL_TOL
    }
}

/// Compares shapes (per-match `[M]` golden tensors equal recorded `[M, 1]`) and values.
pub fn compare(got: &Recorded, want: &GoldenTensor) -> Result<Diff> {
    let squeeze = |s: &[usize]| s.iter().copied().filter(|&d| d != 1).collect::<Vec<_>>();
    if squeeze(&got.shape) != squeeze(&want.shape) {
        bail!("shape {:?} vs golden {:?}", got.shape, want.shape);
    }
    let mut max_abs = 0.0f64;
    let mut max_b = 0.0f64;
    for (&a, &b) in got.values.iter().zip(&want.values) {
        let d = (a as f64 - b).abs();
        if d.is_nan() {
            max_abs = f64::INFINITY;
        } else {
            max_abs = max_abs.max(d);
        }
        max_b = max_b.max(b.abs());
    }
    Ok(Diff {
        max_abs,
        scale: max_b.max(1.0),
        numel: want.values.len(),
    })
}
