//! Quantization sites: the activation tensors of the int8 path that have their own scale, and
//! the names of the quantization tensors in an int8 `.sure` blob.
//!
//! An int8 blob holds, besides the required tensors (weights `I8`, biases `I32`, layer-norm
//! parameters `F32`):
//!
//! | name | dtype, shape | what |
//! | --- | --- | --- |
//! | `quant.act_scale` | F32 `[n_sites]` | per-tensor activation scale of every [`Site`], in [`Site::index`] order (zero points: [`zero_point`]) |
//! | `quant.layer_rq` | I32 `[n_layers, 2, 2]` | per layer: the requantization of `x` into the MLP's first half (the identity since the scales are folded into `mlp.0`), and of `A v` (Q15 probabilities times `s_v`) to `s_o` |
//! | `<w>.wscale` | F32 `[c_out]` | per-output-channel scale of int8 weight `<w>.weight` (every int8 weight) |
//! | `<w>.rq` | I32 `[c_out, 2]` | requantization of the accumulator to the output site (weights followed by a linear map) |
//! | `<w>.rqn` | I32 `[c_out, 2]` | the same multiplied by the LeakyReLU slope (`coarse.layers.{l}.mlp.0` only) |
//!
//! (`<w>` is the weight name without `.weight`, e.g. `backbone.stage0.0`, `head.x.1`.)

use core::fmt::Write;

use crate::blob::{NameBuf, TensorKey, TensorKind};
use crate::config::Config;

/// Name of the activation-scale table.
pub const ACT_SCALE: &str = "quant.act_scale";
/// Name of the per-layer scalar requantizations.
pub const LAYER_RQ: &str = "quant.layer_rq";
/// Sites per attention layer.
pub const PER_LAYER: usize = 9;

/// An activation tensor with its own int8 scale.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Site {
    /// Output of backbone block `b` (counted over all stages), after ReLU.
    Block(usize),
    /// The three fusion projections (the concatenation `merge` reads).
    FusionCat,
    /// `F_f`, the fine features the head reads.
    Fine,
    /// `norm1(aggregate(x))` of layer `l` (queries before `Wq`).
    Q0(usize),
    /// `norm1(maxpool(source))` of layer `l`.
    Kv0(usize),
    /// Queries of layer `l` (before and after RoPE).
    Q(usize),
    /// Keys of layer `l` (before and after RoPE).
    K(usize),
    /// Values of layer `l`.
    V(usize),
    /// Attention output `A v` of layer `l` (heads concatenated, before `merge`).
    O(usize),
    /// The merged message `m = merge(o)` of layer `l` (the second half of the MLP input; the
    /// first half, `x`, keeps its own scale, folded into `mlp.0`'s columns).
    Cat(usize),
    /// The MLP hidden layer of layer `l`, after LeakyReLU.
    Hidden(usize),
    /// The coarse features after layer `l`.
    Out(usize),
    /// The head's hidden layer of axis `a` (0 = x, 1 = y), after ReLU.
    HeadHidden(usize),
}

impl Site {
    /// Number of sites for `cfg`.
    pub const fn count(cfg: &Config) -> usize {
        cfg.n_blocks() + 2 + PER_LAYER * cfg.n_layers + 2
    }

    /// Position in `quant.act_scale`.
    pub fn index(self, cfg: &Config) -> usize {
        let nb = cfg.n_blocks();
        let layer = |l: usize, k: usize| nb + 2 + PER_LAYER * l + k;
        match self {
            Site::Block(b) => b,
            Site::FusionCat => nb,
            Site::Fine => nb + 1,
            Site::Q0(l) => layer(l, 0),
            Site::Kv0(l) => layer(l, 1),
            Site::Q(l) => layer(l, 2),
            Site::K(l) => layer(l, 3),
            Site::V(l) => layer(l, 4),
            Site::O(l) => layer(l, 5),
            Site::Cat(l) => layer(l, 6),
            Site::Hidden(l) => layer(l, 7),
            Site::Out(l) => layer(l, 8),
            Site::HeadHidden(a) => nb + 2 + PER_LAYER * cfg.n_layers + a,
        }
    }

    /// The site at `index` (the inverse of [`Site::index`]).
    pub fn from_index(cfg: &Config, index: usize) -> Option<Site> {
        let nb = cfg.n_blocks();
        let nl = cfg.n_layers;
        if index < nb {
            return Some(Site::Block(index));
        }
        match index - nb {
            0 => return Some(Site::FusionCat),
            1 => return Some(Site::Fine),
            _ => {}
        }
        let k = index - nb - 2;
        if k < PER_LAYER * nl {
            let (l, s) = (k / PER_LAYER, k % PER_LAYER);
            use Site::*;
            const LAYER: [fn(usize) -> Site; PER_LAYER] = [Q0, Kv0, Q, K, V, O, Cat, Hidden, Out];
            return Some(LAYER[s](l));
        }
        let a = k - PER_LAYER * nl;
        (a < 2).then_some(Site::HeadHidden(a))
    }

    /// A short name for reports (`block3`, `layer1.q`, `head.x.hidden`).
    pub fn name(self) -> NameBuf {
        let mut n = NameBuf::new();
        let _ = match self {
            Site::Block(b) => write!(n, "block{b}"),
            Site::FusionCat => write!(n, "fusion.cat"),
            Site::Fine => write!(n, "fine"),
            Site::Q0(l) => write!(n, "layer{l}.q0"),
            Site::Kv0(l) => write!(n, "layer{l}.kv0"),
            Site::Q(l) => write!(n, "layer{l}.q"),
            Site::K(l) => write!(n, "layer{l}.k"),
            Site::V(l) => write!(n, "layer{l}.v"),
            Site::O(l) => write!(n, "layer{l}.o"),
            Site::Cat(l) => write!(n, "layer{l}.cat"),
            Site::Hidden(l) => write!(n, "layer{l}.hidden"),
            Site::Out(l) => write!(n, "layer{l}.out"),
            Site::HeadHidden(a) => write!(n, "head.{}.hidden", if a == 0 { "x" } else { "y" }),
        };
        n
    }
}

/// Zero point of `site`'s int8 values (`x = s (q - zp)`): -128 for the ReLU outputs that only
/// the backbone and the fusion read (every block but the last: 256 steps over `[0, clip]`,
/// scale `clip / 255`), 0 (symmetric, scale `clip / 127`) for every other site.
pub fn zero_point(cfg: &Config, site: Site) -> i32 {
    match site {
        Site::Block(b) if b + 1 < cfg.n_blocks() => -128,
        _ => 0,
    }
}

/// Steps above the zero point of `site`'s grid (255 or 127).
pub fn levels(cfg: &Config, site: Site) -> f64 {
    if zero_point(cfg, site) != 0 {
        255.0
    } else {
        127.0
    }
}

/// The site of the coarse features entering layer `l` (F(1/8) for the first layer).
pub fn x_site(cfg: &Config, l: usize) -> Site {
    if l == 0 {
        Site::Block(cfg.n_blocks() - 1)
    } else {
        Site::Out(l - 1)
    }
}

/// Index of the last block of stage `s`.
pub fn stage_end_block(cfg: &Config, s: usize) -> usize {
    cfg.blocks[..=s].iter().sum::<usize>() - 1
}

/// `<base>.<suffix>` for the int8 weight `key` (`backbone.stage0.0.wscale`).
pub fn aux_name(key: TensorKey, suffix: &str) -> NameBuf {
    let full = key.name();
    let base = full
        .as_str()
        .strip_suffix(".weight")
        .unwrap_or(full.as_str());
    let mut n = NameBuf::new();
    n.push(base);
    n.push(".");
    n.push(suffix);
    n
}

/// How a weight of the int8 blob is stored and requantized.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightRole {
    /// int8 weight with a `.rq` requantization to `out` (`relu` clamps at 0).
    Requantized {
        input: Option<Site>,
        out: Site,
        relu: bool,
    },
    /// int8 weight whose accumulator goes to an f32 island (`.wscale` only).
    Island { input: Site },
    /// int32 bias of an int8 weight (at `s_w[o] * s_input`).
    Bias { weight: TensorKind },
    /// Kept in f32 (layer-norm parameters).
    Float,
}

/// The role of a required tensor in an int8 blob. `input: None` means the frame's pixels.
pub fn role(cfg: &Config, key: TensorKey) -> WeightRole {
    use TensorKind::*;
    let (i, j) = (key.i as usize, key.j as usize);
    let block_index = |s: usize, b: usize| cfg.blocks[..s].iter().sum::<usize>() + b;
    let req =
        |input: Option<Site>, out: Site, relu: bool| WeightRole::Requantized { input, out, relu };
    let stage_end = |s: usize| Some(Site::Block(stage_end_block(cfg, s)));
    let island = |input: Site| WeightRole::Island { input };
    let bias = |weight: TensorKind| WeightRole::Bias { weight };
    match key.kind {
        BackboneWeight => {
            let idx = block_index(i, j);
            req(idx.checked_sub(1).map(Site::Block), Site::Block(idx), true)
        }
        Proj2Weight => req(stage_end(1), Site::FusionCat, false),
        Proj4Weight => req(stage_end(2), Site::FusionCat, false),
        Proj8Weight => req(stage_end(3), Site::FusionCat, false),
        FusionMergeWeight => req(Some(Site::FusionCat), Site::Fine, true),
        ResidualWeight => req(stage_end(1), Site::Fine, false),
        Aggregate => island(x_site(cfg, i)),
        QProj => req(Some(Site::Q0(i)), Site::Q(i), false),
        KProj => req(Some(Site::Kv0(i)), Site::K(i), false),
        VProj => req(Some(Site::Kv0(i)), Site::V(i), false),
        Merge => req(Some(Site::O(i)), Site::Cat(i), false),
        Mlp0 => req(Some(Site::Cat(i)), Site::Hidden(i), false),
        Mlp2 => island(Site::Hidden(i)),
        Head0Weight => req(Some(Site::Fine), Site::HeadHidden(i), true),
        Head1Weight => island(Site::HeadHidden(i)),
        BackboneBias => bias(BackboneWeight),
        Proj2Bias => bias(Proj2Weight),
        Proj4Bias => bias(Proj4Weight),
        Proj8Bias => bias(Proj8Weight),
        FusionMergeBias => bias(FusionMergeWeight),
        ResidualBias => bias(ResidualWeight),
        Head0Bias => bias(Head0Weight),
        Head1Bias => bias(Head1Weight),
        Norm1Weight | Norm1Bias | Norm2Weight | Norm2Bias => WeightRole::Float,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn site_indices_round_trip() {
        let cfg = Config::TINY;
        for k in 0..Site::count(&cfg) {
            let s = Site::from_index(&cfg, k).unwrap();
            assert_eq!(s.index(&cfg), k, "{s:?}");
        }
        assert_eq!(Site::from_index(&cfg, Site::count(&cfg)), None);
        let key = TensorKey::new(TensorKind::Head1Weight, 1, 0);
        assert_eq!(aux_name(key, "wscale").as_str(), "head.y.1.wscale");
    }
}
