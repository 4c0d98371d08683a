//! Multiply-accumulate counts per stage of one frame pair, from the model config and the frame
//! size, counted the way `tools/sure_ref/model.py::measure_macs` counts them: every conv and
//! linear layer (output elements × inputs per output), the attention matmuls (q·k and A·v) and
//! the coarse similarity matrix; softmax, norms, pooling, RoPE and interpolation are not MACs.

use serde::{Deserialize, Serialize};

/// The parts of the model config that set the amount of work (`SureConfig` field names).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct NetShape {
    /// Input mode: `gray255` (1 channel) or `rgb_imagenet` (3 channels).
    #[serde(default = "gray255")]
    pub input: String,
    /// Channel widths of stages 0..3.
    pub widths: [usize; 4],
    /// Blocks per stage.
    pub blocks: [usize; 4],
    /// Stride of the first block of each stage.
    pub strides: [usize; 4],
    /// Attention heads.
    pub nhead: usize,
    /// `self` / `cross` per coarse layer.
    pub layer_types: Vec<String>,
    /// Aggregation size of the coarse attention.
    pub agg_size: usize,
    /// Fine feature width.
    pub c_f: usize,
    /// Hidden width of the evidential heads.
    pub head_hidden: usize,
    /// Bins of the offset distribution.
    pub n_bins: usize,
    /// Whether the head also refines the point in A (doubles the head rows).
    #[serde(default)]
    pub bidirectional: bool,
    /// `fused` (2 c_f) or `fused_plus_coarse`.
    #[serde(default = "fused")]
    pub fine_input: String,
}

fn gray255() -> String {
    "gray255".to_string()
}

fn fused() -> String {
    "fused".to_string()
}

impl NetShape {
    /// The `tiny` config of docs/MODEL.md.
    pub fn tiny() -> Self {
        Self {
            input: gray255(),
            widths: [8, 8, 16, 32],
            blocks: [1, 1, 2, 2],
            strides: [2, 1, 2, 2],
            nhead: 4,
            layer_types: ["self", "cross", "self", "cross"]
                .map(String::from)
                .to_vec(),
            agg_size: 4,
            c_f: 32,
            head_hidden: 64,
            n_bins: 16,
            bidirectional: false,
            fine_input: fused(),
        }
    }

    /// The `paper` config of docs/MODEL.md.
    pub fn paper() -> Self {
        Self {
            input: "rgb_imagenet".into(),
            widths: [64, 64, 128, 256],
            blocks: [1, 2, 4, 14],
            strides: [2, 1, 2, 2],
            nhead: 8,
            layer_types: (0..8)
                .map(|i| if i % 2 == 0 { "self" } else { "cross" }.to_string())
                .collect(),
            agg_size: 4,
            c_f: 256,
            head_hidden: 64,
            n_bins: 17,
            bidirectional: true,
            fine_input: "fused_plus_coarse".into(),
        }
    }

    /// Input channels.
    pub fn in_channels(&self) -> usize {
        if self.input == "rgb_imagenet" {
            3
        } else {
            1
        }
    }

    /// `d_model` (= widths[3]).
    pub fn d_model(&self) -> usize {
        self.widths[3]
    }

    /// Width of the head input: the two cells' fine vectors.
    pub fn fine_dim(&self) -> usize {
        2 * self.c_f
    }

    /// Head MACs of one match (both axes; twice with `bidirectional`).
    pub fn head_macs_per_match(&self) -> u64 {
        let per_axis = self.fine_dim() * self.head_hidden + self.head_hidden * (self.n_bins + 3);
        let rows = if self.bidirectional { 2 } else { 1 };
        (2 * per_axis * rows) as u64
    }
}

/// MACs of one stage for a pair.
#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
pub struct StageMacs {
    /// Stage name, in pipeline order.
    pub stage: &'static str,
    /// Conv MACs.
    pub conv: u64,
    /// Linear (1x1 on tokens) MACs.
    pub linear: u64,
    /// Attention matmul MACs (q·k and A·v).
    pub attention: u64,
    /// Coarse similarity MACs.
    pub similarity: u64,
}

impl StageMacs {
    /// All MACs of the stage.
    pub fn total(&self) -> u64 {
        self.conv + self.linear + self.attention + self.similarity
    }
}

fn conv_out(n: usize, stride: usize) -> usize {
    // 3x3, padding 1: floor((n + 2 - 3) / stride) + 1.
    (n - 1) / stride + 1
}

/// Per-stage MACs of one pair of `width x height` frames with `n_matches` coarse matches in
/// the head. Stages in pipeline order: backbone, fusion, coarse attention, coarse matching,
/// evidential head (both images).
pub fn pair_macs(s: &NetShape, width: usize, height: usize, n_matches: usize) -> Vec<StageMacs> {
    let (mut h, mut w, mut c_in) = (height, width, s.in_channels());
    let mut backbone = 0u64;
    for st in 0..4 {
        for b in 0..s.blocks[st] {
            let stride = if b == 0 { s.strides[st] } else { 1 };
            h = conv_out(h, stride);
            w = conv_out(w, stride);
            backbone += (h * w * s.widths[st] * c_in * 9) as u64;
            c_in = s.widths[st];
        }
    }
    let (h8, w8) = (h, w);
    let n = h8 * w8;
    let d = s.d_model();
    let agg = s.agg_size.max(1);
    let (hq, wq) = (h8.div_ceil(agg), w8.div_ceil(agg));
    let m = hq * wq;
    let mut att_conv = 0u64;
    let mut att_linear = 0u64;
    let mut att_mm = 0u64;
    for _ in &s.layer_types {
        // Per image: depth-wise aggregation (when agg > 1), q/k/v/merge on the reduced tokens,
        // two attention matmuls, the MLP on concat(x, message) at every token.
        let per_image_conv = if agg > 1 { m * d * agg * agg } else { 0 };
        let per_image_linear = 4 * m * d * d + n * (2 * d * 2 * d + 2 * d * d);
        let per_image_att = 2 * m * m * d;
        att_conv += 2 * per_image_conv as u64;
        att_linear += 2 * per_image_linear as u64;
        att_mm += 2 * per_image_att as u64;
    }
    let similarity = (n * n * d) as u64;
    let (c2, c4, c8, cf) = (s.widths[1], s.widths[2], s.widths[3], s.c_f);
    let fusion = 2 * (n * cf * (c2 + c4 + c8 + 3 * cf + c2)) as u64;
    let head = s.head_macs_per_match() * n_matches as u64;
    vec![
        StageMacs {
            stage: "backbone",
            conv: 2 * backbone,
            linear: 0,
            attention: 0,
            similarity: 0,
        },
        StageMacs {
            stage: "fusion",
            conv: fusion,
            linear: 0,
            attention: 0,
            similarity: 0,
        },
        StageMacs {
            stage: "coarse_attention",
            conv: att_conv,
            linear: att_linear,
            attention: att_mm,
            similarity: 0,
        },
        StageMacs {
            stage: "coarse_matching",
            conv: 0,
            linear: 0,
            attention: 0,
            similarity,
        },
        StageMacs {
            stage: "evidential_head",
            conv: 0,
            linear: head,
            attention: 0,
            similarity: 0,
        },
    ]
}

/// The head's row count that `measure_macs` assumes by default: 0.35 of the coarse cells.
pub fn reference_match_count(width: usize, height: usize) -> usize {
    (0.35 * ((width / 8) * (height / 8)) as f64) as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(v: &[StageMacs]) -> (u64, u64, u64, u64) {
        v.iter().fold((0, 0, 0, 0), |a, s| {
            (
                a.0 + s.conv,
                a.1 + s.linear,
                a.2 + s.attention,
                a.3 + s.similarity,
            )
        })
    }

    /// docs/MODEL.md, "Measured size" (`python -m sure_ref.model --report`): tiny at 320x240 is
    /// 219.3 M MACs (conv 103.9, linear 66.1, attention 3.3, similarity 46.1; head 10,624 per
    /// match on 420); at 160x120, 45.6 M (conv 26.0, linear 16.5, attention 0.2, similarity 2.9).
    #[test]
    fn tiny_matches_the_python_reference() {
        let t = NetShape::tiny();
        assert_eq!(t.head_macs_per_match(), 10_624);
        assert_eq!(reference_match_count(320, 240), 420);
        let v = pair_macs(&t, 320, 240, 420);
        let (conv, lin, att, sim) = kinds(&v);
        let m = |x: u64| (x as f64 / 1e5).round() / 10.0;
        assert_eq!((m(conv), m(lin), m(att), m(sim)), (103.9, 66.1, 3.3, 46.1));
        assert_eq!(m(v.iter().map(StageMacs::total).sum()), 219.3);
        let v = pair_macs(&t, 160, 120, reference_match_count(160, 120));
        let (conv, lin, att, sim) = kinds(&v);
        assert_eq!((m(conv), m(lin), m(att), m(sim)), (26.0, 16.5, 0.2, 2.9));
        assert_eq!(m(v.iter().map(StageMacs::total).sum()), 45.6);
    }

    #[test]
    fn shape_parses_from_the_exported_config_json() {
        let json = r#"{"name":"tiny","input":"gray255","widths":[8,8,16,32],"blocks":[1,1,2,2],"strides":[2,1,2,2],
            "d_model":32,"nhead":4,"layer_types":["self","cross","self","cross"],"agg_size":4,"c_f":32,
            "head_hidden":64,"n_bins":16,"bidirectional":false,"fine_input":"fused","tau":0.1}"#;
        let s: NetShape = serde_json::from_str(json).unwrap();
        assert_eq!(s, NetShape::tiny());
    }
}
