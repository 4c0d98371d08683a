//! `sure import`: the safetensors of `tools/export.py` (fused, BN-folded f32 weights with the
//! names of `docs/MODEL.md`, metadata `{"config": <SureConfig JSON>, "format": "sure-f32-v1"}`)
//! → an f32 `.sure` blob.

use anyhow::{anyhow, bail, Context, Result};
use safetensors::{Dtype, SafeTensors};
use serde::Deserialize;
use sure_core::config::{
    AttentionMode, BinLayout, FineInput, HeadAct, InputMode, LayerType, MatchMode, MAX_LAYERS,
};
use sure_core::Config;

use crate::blob_writer::{BlobWriter, TensorSpec};

/// The format tag `tools/export.py` writes into the metadata.
pub const SAFETENSORS_FORMAT: &str = "sure-f32-v1";

/// `SureConfig.to_json()` of `tools/sure_ref/config.py` (unknown keys are an error: a new
/// field may change the forward pass).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyConfig {
    #[allow(dead_code)]
    name: String,
    input: String,
    widths: Vec<usize>,
    blocks: Vec<usize>,
    strides: Vec<usize>,
    d_model: usize,
    nhead: usize,
    layer_types: Vec<String>,
    agg_size: usize,
    rope: bool,
    rope_fp16: bool,
    attention: String,
    cosine_scale: f32,
    mlp_slope: f32,
    tau: f32,
    tau_c: f32,
    /// Absent in exports written before the field existed (0: `tau_c` at every grid).
    #[serde(default)]
    tau_c_cells: u32,
    match_mode: String,
    topk_ratio: f32,
    border_rm: usize,
    c_f: usize,
    residual_bn_relu: bool,
    fine_input: String,
    head_hidden: usize,
    head_bn: bool,
    head_act: String,
    /// `mlp` (docs/MODEL.md) or `authors` (the authors' head, not in sure-core); absent in
    /// exports written before the field existed.
    #[serde(default = "default_head_type")]
    head_type: String,
    /// `avg` (paper eq. 4, the only fusion in sure-core) or `conv` (a PyTorch-only
    /// experiment); absent in exports written before the field existed.
    #[serde(default = "default_fusion_pool")]
    fusion_pool: String,
    n_bins: usize,
    bin_layout: String,
    bidirectional: bool,
    quantile_a: f64,
    quantile_e: f64,
}

fn default_head_type() -> String {
    "mlp".to_string()
}

fn default_fusion_pool() -> String {
    "avg".to_string()
}

fn four(v: &[usize], what: &str) -> Result<[usize; 4]> {
    v.try_into()
        .map_err(|_| anyhow!("config {what} must have 4 entries, got {}", v.len()))
}

fn pick<T: Copy>(v: &str, what: &str, options: &[(&str, T)]) -> Result<T> {
    options
        .iter()
        .find(|(k, _)| *k == v)
        .map(|&(_, t)| t)
        .ok_or_else(|| {
            anyhow!(
                "config {what} = '{v}' is not one of {:?}",
                options.iter().map(|o| o.0).collect::<Vec<_>>()
            )
        })
}

/// The sure-core config of a `SureConfig` JSON string.
pub fn config_from_json(json: &str) -> Result<Config> {
    let p: PyConfig =
        serde_json::from_str(json).context("config JSON does not match SureConfig")?;
    if p.layer_types.len() > MAX_LAYERS {
        bail!(
            "{} coarse layers, at most {MAX_LAYERS} supported",
            p.layer_types.len()
        );
    }
    if p.head_type != "mlp" {
        bail!(
            "config head_type = '{}' is not supported (sure-core implements 'mlp')",
            p.head_type
        );
    }
    if p.fusion_pool != "avg" {
        bail!(
            "config fusion_pool = '{}' is not supported (sure-core implements 'avg', paper eq. 4)",
            p.fusion_pool
        );
    }
    let mut layer_types = [LayerType::SelfAttention; MAX_LAYERS];
    for (slot, t) in layer_types.iter_mut().zip(&p.layer_types) {
        *slot = pick(
            t,
            "layer_types",
            &[
                ("self", LayerType::SelfAttention),
                ("cross", LayerType::Cross),
            ],
        )?;
    }
    Ok(Config {
        input: pick(
            &p.input,
            "input",
            &[
                ("gray255", InputMode::Gray255),
                ("rgb_imagenet", InputMode::RgbImagenet),
            ],
        )?,
        widths: four(&p.widths, "widths")?,
        blocks: four(&p.blocks, "blocks")?,
        strides: four(&p.strides, "strides")?,
        d_model: p.d_model,
        nhead: p.nhead,
        n_layers: p.layer_types.len(),
        layer_types,
        agg_size: p.agg_size,
        rope: p.rope,
        rope_fp16: p.rope_fp16,
        attention: pick(
            &p.attention,
            "attention",
            &[
                ("softmax", AttentionMode::Softmax),
                ("cosine", AttentionMode::Cosine),
            ],
        )?,
        cosine_scale: p.cosine_scale,
        mlp_slope: p.mlp_slope,
        tau: p.tau,
        tau_c: p.tau_c,
        tau_c_cells: p.tau_c_cells,
        match_mode: pick(
            &p.match_mode,
            "match_mode",
            &[("mnn", MatchMode::Mnn), ("topk", MatchMode::TopK)],
        )?,
        topk_ratio: p.topk_ratio,
        border_rm: p.border_rm,
        c_f: p.c_f,
        residual_bn_relu: p.residual_bn_relu,
        fine_input: pick(
            &p.fine_input,
            "fine_input",
            &[
                ("fused", FineInput::Fused),
                ("fused_plus_coarse", FineInput::FusedPlusCoarse),
            ],
        )?,
        head_hidden: p.head_hidden,
        head_bn: p.head_bn,
        head_act: pick(
            &p.head_act,
            "head_act",
            &[("relu", HeadAct::Relu), ("gelu", HeadAct::Gelu)],
        )?,
        n_bins: p.n_bins,
        bin_layout: pick(
            &p.bin_layout,
            "bin_layout",
            &[("mid", BinLayout::Mid), ("endpoints", BinLayout::Endpoints)],
        )?,
        bidirectional: p.bidirectional,
        quantile_a: p.quantile_a,
        quantile_e: p.quantile_e,
        ln_eps: 1e-5,
    })
}

/// Converts the safetensors bytes of `tools/export.py` to an f32 `.sure` blob, checking the
/// format tag, the config, and that the tensors are exactly those the config requires (f32,
/// with the shapes it implies). The result parses with `sure_core::Model::from_bytes`.
pub fn import_safetensors(bytes: &[u8]) -> Result<Vec<u8>> {
    let (_, meta) = SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
    let info = meta.metadata().clone().unwrap_or_default();
    match info.get("format").map(String::as_str) {
        Some(SAFETENSORS_FORMAT) => {}
        Some(other) => bail!("safetensors format '{other}', expected '{SAFETENSORS_FORMAT}'"),
        None => bail!("safetensors metadata has no 'format' (expected '{SAFETENSORS_FORMAT}')"),
    }
    let json = info
        .get("config")
        .ok_or_else(|| anyhow!("safetensors metadata has no 'config'"))?;
    let cfg = config_from_json(json)?;
    let st = SafeTensors::deserialize(bytes).context("cannot read safetensors tensors")?;
    let mut writer = BlobWriter::new(cfg);
    let mut used = std::collections::HashSet::new();
    let mut problem: Option<anyhow::Error> = None;
    let _ = sure_core::blob::for_each_required(&cfg, |key| {
        let name = key.name();
        let name = name.as_str().to_string();
        let expected: Vec<u32> = sure_core::blob::expected_shape(&cfg, key)
            .into_iter()
            .filter(|&d| d != 0)
            .collect();
        let r = (|| -> Result<TensorSpec> {
            let t = st
                .tensor(&name)
                .map_err(|_| anyhow!("missing tensor '{name}'"))?;
            if t.dtype() != Dtype::F32 {
                bail!("tensor '{name}' is {:?}, expected F32", t.dtype());
            }
            let shape: Vec<u32> = t.shape().iter().map(|&d| d as u32).collect();
            if shape != expected {
                bail!("tensor '{name}' has shape {shape:?}, config needs {expected:?}");
            }
            let values: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            if let Some(k) = values.iter().position(|v| !v.is_finite()) {
                bail!("tensor '{name}' has a non-finite value at element {k}");
            }
            Ok(TensorSpec::f32(&name, &shape, &values))
        })();
        match r {
            Ok(spec) => {
                writer.push(spec);
                used.insert(name);
                Ok(())
            }
            Err(e) => {
                problem = Some(e);
                Err(())
            }
        }
    });
    if let Some(e) = problem {
        return Err(e);
    }
    let mut extra: Vec<String> = st
        .names()
        .into_iter()
        .filter(|n| !used.contains(*n))
        .cloned()
        .collect();
    if !extra.is_empty() {
        extra.sort();
        bail!(
            "unexpected tensors (not in docs/MODEL.md for this config): {}",
            extra.join(", ")
        );
    }
    let blob = writer.finish()?;
    let check = crate::engine::AlignedBytes::copy_from(&blob);
    sure_core::Model::from_bytes(check.as_slice())
        .map_err(|e| anyhow!("imported blob does not parse: {e}"))?;
    Ok(blob)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The config JSON of the committed random-weight export (written by tools/export.py).
    fn committed_config() -> serde_json::Value {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/golden/tiny_random.safetensors"
        );
        let bytes = std::fs::read(path).expect("committed export");
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).expect("header");
        let json = meta.metadata().as_ref().unwrap()["config"].clone();
        serde_json::from_str(&json).unwrap()
    }

    #[test]
    fn fusion_pool_absent_or_avg_is_accepted() {
        let mut c = committed_config();
        c.as_object_mut().unwrap().remove("fusion_pool");
        assert!(config_from_json(&c.to_string()).is_ok());
        c["fusion_pool"] = "avg".into();
        assert!(config_from_json(&c.to_string()).is_ok());
    }

    #[test]
    fn fusion_pool_conv_is_refused_by_name() {
        let mut c = committed_config();
        c["fusion_pool"] = "conv".into();
        let e = config_from_json(&c.to_string()).unwrap_err().to_string();
        assert!(e.contains("fusion_pool = 'conv' is not supported"), "{e}");
    }

    #[test]
    fn unknown_config_keys_are_refused() {
        let mut c = committed_config();
        c["new_switch"] = true.into();
        let e = format!("{:#}", config_from_json(&c.to_string()).unwrap_err());
        assert!(e.contains("new_switch"), "{e}");
    }
}
