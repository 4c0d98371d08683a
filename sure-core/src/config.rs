//! The model configuration (the table of `docs/MODEL.md`), as stored in a `.sure` blob.
//!
//! Every field is plain data so that [`crate::arena_bytes`] can be evaluated in a `const`
//! context, e.g. `static mut ARENA: [u8; arena_bytes(&Config::TINY, 320, 240)]`.

/// Most coarse-attention layers a blob may declare.
pub const MAX_LAYERS: usize = 16;
/// Most RepVGG blocks in one backbone stage.
pub const MAX_BLOCKS_PER_STAGE: usize = 16;
/// Backbone stages (1/2, 1/2, 1/4, 1/8).
pub const N_STAGES: usize = 4;
/// Most bins of the evidential soft-argmax.
pub const MAX_BINS: usize = 64;

/// How a frame becomes the network's input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum InputMode {
    /// One channel, `pixel / 255`.
    Gray255,
    /// Three channels with ImageNet statistics (the authors' code; not supported for gray frames).
    RgbImagenet,
}

/// Kind of a coarse-attention layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LayerType {
    /// A attends to A, B to B.
    SelfAttention,
    /// A attends to B and B to A.
    Cross,
}

/// Attention logits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum AttentionMode {
    /// `softmax(q.k / sqrt(d_head))`.
    Softmax,
    /// `softmax(cosine_scale * q̂.k̂)` (L2-normalised q and k).
    Cosine,
}

/// How coarse matches are selected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum MatchMode {
    /// Mutual nearest neighbours of the dual-softmax matrix above `tau_c`.
    Mnn,
    /// Top-k of the row maxima (the authors' code).
    TopK,
}

/// What the evidential head reads per cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FineInput {
    /// The fused fine vector.
    Fused,
    /// The fused vector plus the post-attention coarse vector.
    FusedPlusCoarse,
}

/// Activation inside the evidential head.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum HeadAct {
    Relu,
    Gelu,
}

/// Where the soft-argmax bins sit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BinLayout {
    /// `n_bins` bin centres over [-0.5, 0.5]: `c_k = -0.5 + (k + 0.5) / n`.
    Mid,
    /// The authors' `n_bins` end points over [0, n_bins - 1].
    Endpoints,
}

/// The model configuration. Field names follow `tools/sure_ref/config.py`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Config {
    pub input: InputMode,
    /// Channels of backbone stages 0..3.
    pub widths: [usize; N_STAGES],
    /// Blocks per stage.
    pub blocks: [usize; N_STAGES],
    /// Stride of the first block of each stage.
    pub strides: [usize; N_STAGES],
    /// Width of the coarse features (= `widths[3]`).
    pub d_model: usize,
    pub nhead: usize,
    /// Number of coarse-attention layers; `layer_types[..n_layers]` are used.
    pub n_layers: usize,
    pub layer_types: [LayerType; MAX_LAYERS],
    pub agg_size: usize,
    /// RoPE on q and k in self layers.
    pub rope: bool,
    /// RoPE tables rounded to f16 (E-LoFTR's checkpoints).
    pub rope_fp16: bool,
    pub attention: AttentionMode,
    pub cosine_scale: f32,
    /// Negative slope of the LeakyReLU inside the attention MLP.
    pub mlp_slope: f32,
    /// Similarity temperature τ.
    pub tau: f32,
    /// Coarse confidence threshold τ_c.
    pub tau_c: f32,
    /// The grid (cells per image) up to which `tau_c` holds; above it the threshold falls as
    /// `tau_c (tau_c_cells / cells)^2` ([`crate::pipeline::coarse_matching::CoarseThreshold`]).
    /// 0 keeps `tau_c` at every grid.
    pub tau_c_cells: u32,
    pub match_mode: MatchMode,
    pub topk_ratio: f32,
    /// Coarse cells dropped at each border.
    pub border_rm: usize,
    /// Fine feature width C_f.
    pub c_f: usize,
    pub residual_bn_relu: bool,
    pub fine_input: FineInput,
    pub head_hidden: usize,
    pub head_bn: bool,
    pub head_act: HeadAct,
    pub n_bins: usize,
    pub bin_layout: BinLayout,
    pub bidirectional: bool,
    /// Quantile of u_a above which matches are dropped (f64, as the reference computes it).
    pub quantile_a: f64,
    /// Quantile of u_e above which matches are dropped.
    pub quantile_e: f64,
    /// LayerNorm epsilon.
    pub ln_eps: f32,
}

impl Config {
    /// The product default (`tools/sure_ref/config.py: tiny()`).
    pub const TINY: Config = Config {
        input: InputMode::Gray255,
        widths: [8, 8, 16, 32],
        blocks: [1, 1, 2, 2],
        strides: [2, 1, 2, 2],
        d_model: 32,
        nhead: 4,
        n_layers: 4,
        layer_types: {
            let mut t = [LayerType::SelfAttention; MAX_LAYERS];
            t[1] = LayerType::Cross;
            t[3] = LayerType::Cross;
            t
        },
        agg_size: 4,
        rope: true,
        rope_fp16: false,
        attention: AttentionMode::Softmax,
        cosine_scale: 20.0,
        mlp_slope: 0.01,
        tau: 0.1,
        tau_c: 0.2,
        tau_c_cells: 0,
        match_mode: MatchMode::Mnn,
        topk_ratio: 0.35,
        border_rm: 1,
        c_f: 32,
        residual_bn_relu: false,
        fine_input: FineInput::Fused,
        head_hidden: 64,
        head_bn: false,
        head_act: HeadAct::Relu,
        n_bins: 16,
        bin_layout: BinLayout::Mid,
        bidirectional: false,
        quantile_a: 0.95,
        quantile_e: 0.95,
        ln_eps: 1e-5,
    };

    /// Input channels of the network (1 for gray).
    pub const fn in_channels(&self) -> usize {
        match self.input {
            InputMode::Gray255 => 1,
            InputMode::RgbImagenet => 3,
        }
    }

    /// Input width of the evidential head (`2 c_f`).
    pub const fn fine_dim(&self) -> usize {
        2 * self.c_f
    }

    /// Outputs per axis of the evidential head (`n_bins + 3`).
    pub const fn head_out(&self) -> usize {
        self.n_bins + 3
    }

    /// Total backbone blocks.
    pub const fn n_blocks(&self) -> usize {
        self.blocks[0] + self.blocks[1] + self.blocks[2] + self.blocks[3]
    }

    /// `(c_in, c_out, stride)` of backbone block `b` of stage `s`.
    pub const fn block_io(&self, s: usize, b: usize) -> (usize, usize, usize) {
        let c_in = if b > 0 {
            self.widths[s]
        } else if s == 0 {
            self.in_channels()
        } else {
            self.widths[s - 1]
        };
        let stride = if b == 0 { self.strides[s] } else { 1 };
        (c_in, self.widths[s], stride)
    }
}
