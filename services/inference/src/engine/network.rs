//! The architecture: [`NetworkConfig`] (what the model file stores) and [`Network`], the
//! validated layer shapes and the layout of the flat parameter vector. Depends on nothing
//! else in the engine.

use serde::{Deserialize, Serialize};

/// Number of input channels of the grid (one: the range).
pub const INPUT_CHANNELS: usize = 1;

/// Default number of samples per chunk of the batched paths.
pub const DEFAULT_CHUNK: usize = 32;

/// Max pooling after a convolution (kernel = stride, floor of odd sizes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Pool {
    /// No pooling.
    #[serde(rename = "none")]
    None,
    /// 2 x 2 max pooling: halves the beams (H) and the scans (W).
    #[serde(rename = "2x2")]
    P2x2,
    /// 2 x 1 max pooling: halves the beams (H), keeps the scans (W).
    #[serde(rename = "2x1")]
    P2x1,
}

impl Pool {
    /// (rows, cols) of the pooling window.
    pub fn window(self) -> (usize, usize) {
        match self {
            Pool::None => (1, 1),
            Pool::P2x2 => (2, 2),
            Pool::P2x1 => (2, 1),
        }
    }
}

/// One 3x3 convolution layer (same padding, stride 1, ReLU, optional max pool).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvSpec {
    /// Output channels.
    pub out_channels: usize,
    /// Pooling after the ReLU.
    pub pool: Pool,
}

/// Activation of the output layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputActivation {
    /// `tanh`: the normalised output lies in (-1, 1), which de-normalises into the command
    /// limits stored in the model's output normalisation (bounded commands; the default).
    Tanh,
    /// Identity: unbounded normalised output (the policy still clamps the command).
    Linear,
}

/// The architecture: channel plan, dense sizes, input sizes. Serialised into the model file.
///
/// Default (the shipped network): input 1 x 80 x 10;
/// conv1 1->8 + pool 2x1 (40 x 10), conv2 8->16 + pool 2x2 (20 x 5), conv3 16->16 (20 x 5),
/// conv4 16->32 + pool 2x1 (10 x 5); flatten 32 * 10 * 5 = 1600, concat the 22 side inputs
/// (1622), fc1 1622 -> 64 + ReLU + dropout (keep 0.6, training only), fc2 64 -> 2 + tanh.
/// About 2.6 MFLOP per sample forward ([`Network::forward_flops`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// Grid height: beams (80).
    pub input_height: usize,
    /// Grid width: scans in the history, oldest first (T = 10).
    pub input_width: usize,
    /// Side inputs concatenated after the flattened conv features (2 + 2 T = 22).
    pub side_inputs: usize,
    /// The convolution layers, in order.
    pub conv: Vec<ConvSpec>,
    /// Hidden dense layer sizes (ReLU + dropout each); the output layer follows.
    pub dense_hidden: Vec<usize>,
    /// Outputs (2: yaw change, speed).
    pub outputs: usize,
    /// Dropout keep probability of the hidden dense layers during training (1.0 = off).
    pub dropout_keep: f32,
    /// Activation of the output layer.
    pub output_activation: OutputActivation,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            input_height: shared_types::BEAM_COUNT,
            input_width: shared_types::HISTORY_T,
            side_inputs: 2 + 2 * shared_types::HISTORY_T,
            conv: vec![
                ConvSpec { out_channels: 8, pool: Pool::P2x1 },
                ConvSpec { out_channels: 16, pool: Pool::P2x2 },
                ConvSpec { out_channels: 16, pool: Pool::None },
                ConvSpec { out_channels: 32, pool: Pool::P2x1 },
            ],
            dense_hidden: vec![64],
            outputs: 2,
            dropout_keep: 0.6,
            output_activation: OutputActivation::Tanh,
        }
    }
}

impl NetworkConfig {
    /// The "paper-sized" network of `shared/MEASURED.md` (16/32/32/64 channels, flatten 6400,
    /// dense 128), kept for benchmarks and comparison.
    pub fn paper_sized() -> Self {
        Self {
            conv: vec![
                ConvSpec { out_channels: 16, pool: Pool::None },
                ConvSpec { out_channels: 32, pool: Pool::P2x2 },
                ConvSpec { out_channels: 32, pool: Pool::None },
                ConvSpec { out_channels: 64, pool: Pool::P2x1 },
            ],
            dense_hidden: vec![128],
            ..Self::default()
        }
    }
}

/// An invalid [`NetworkConfig`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// A size field is zero.
    #[error("network config field `{0}` must be > 0")]
    Zero(&'static str),
    /// Pooling would shrink a layer below 1 x 1.
    #[error("conv{layer}: pooling {pool:?} of a {h} x {w} activation leaves nothing")]
    PoolTooSmall {
        /// 1-based layer number.
        layer: usize,
        /// Pooling of the layer.
        pool: Pool,
        /// Height before pooling.
        h: usize,
        /// Width before pooling.
        w: usize,
    },
    /// Dropout keep probability outside (0, 1].
    #[error("network config field `dropout_keep` = {0} must be in (0, 1]")]
    DropoutKeep(f32),
    /// No convolution layer.
    #[error("network config field `conv` must list at least one layer")]
    NoConv,
    /// The sizes give more parameters or activation values than any model of this engine
    /// can hold (or overflow `usize`): a corrupt or hostile architecture, refused before any
    /// allocation.
    #[error("network config field `{field}`: the architecture is too large ({detail})")]
    TooLarge {
        /// The field whose size made it too large.
        field: &'static str,
        /// Which limit was exceeded.
        detail: String,
    },
}

/// Most f32 parameters a network may have (256 MiB of weights).
pub const MAX_PARAMS: usize = 1 << 26;
/// Most f32 values in one sample's activation of any layer (and in its input grid).
pub const MAX_ACTIVATION: usize = 1 << 24;

/// Shape and parameter offsets of one convolution layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Input (= pre-pool output) height.
    pub h: usize,
    /// Input (= pre-pool output) width.
    pub w: usize,
    /// Height after pooling.
    pub ho: usize,
    /// Width after pooling.
    pub wo: usize,
    /// Pooling.
    pub pool: Pool,
    /// Offset of the weight `[cout][9][cin]` in the flat parameter vector.
    pub w_off: usize,
    /// Offset of the bias `[cout]`.
    pub b_off: usize,
}

impl ConvShape {
    /// Weights per output channel: 9 * cin.
    pub fn k(&self) -> usize {
        9 * self.cin
    }
    /// Pixels before pooling.
    pub fn pixels(&self) -> usize {
        self.h * self.w
    }
    /// Pixels after pooling.
    pub fn out_pixels(&self) -> usize {
        self.ho * self.wo
    }
    /// Pixels of the zero-padded input image: (h + 2) * (w + 2).
    pub(super) fn in_image(&self) -> usize {
        (self.h + 2) * (self.w + 2)
    }
    /// Pixels of the zero-padded (pooled) output image: (ho + 2) * (wo + 2).
    pub(super) fn out_image(&self) -> usize {
        (self.ho + 2) * (self.wo + 2)
    }
}

/// Shape and parameter offsets of one dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DenseShape {
    /// Inputs.
    pub din: usize,
    /// Outputs.
    pub dout: usize,
    /// Offset of the weight `[dout][din]` (PyTorch layout).
    pub w_off: usize,
    /// Offset of the bias `[dout]`.
    pub b_off: usize,
}

/// One named parameter tensor of the flat vector (for files and inspection).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// PyTorch state_dict name, e.g. `conv1.weight`.
    pub name: String,
    /// Offset in the flat parameter vector.
    pub offset: usize,
    /// PyTorch shape.
    pub shape: Vec<usize>,
}

impl TensorSpec {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// Whether the tensor is empty (never, for a valid network).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A validated architecture: the config plus every layer's shape and parameter offsets.
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    pub(super) config: NetworkConfig,
    pub(super) conv: Vec<ConvShape>,
    pub(super) dense: Vec<DenseShape>,
    pub(super) flatten_len: usize,
    pub(super) param_count: usize,
}

impl Network {
    /// Validates `config` and computes the layout.
    pub fn new(config: NetworkConfig) -> Result<Self, ConfigError> {
        let zero = |v: usize, name| if v == 0 { Err(ConfigError::Zero(name)) } else { Ok(()) };
        zero(config.input_height, "input_height")?;
        zero(config.input_width, "input_width")?;
        zero(config.outputs, "outputs")?;
        if config.conv.is_empty() {
            return Err(ConfigError::NoConv);
        }
        if !(config.dropout_keep > 0.0 && config.dropout_keep <= 1.0) {
            return Err(ConfigError::DropoutKeep(config.dropout_keep));
        }
        // Checked sizes: a corrupt architecture must give an error, not an overflow panic or
        // an allocation of the whole address space.
        let too_large =
            |field: &'static str, detail: String| ConfigError::TooLarge { field, detail };
        let product = |field: &'static str, factors: &[usize], limit: usize| {
            factors
                .iter()
                .try_fold(1usize, |acc, &f| acc.checked_mul(f))
                .filter(|&p| p <= limit)
                .ok_or_else(|| {
                    too_large(field, format!("{factors:?} multiply to more than {limit}"))
                })
        };
        let add_params = |off: usize, n: usize, field: &'static str| {
            off.checked_add(n)
                .filter(|&p| p <= MAX_PARAMS)
                .ok_or_else(|| too_large(field, format!("more than {MAX_PARAMS} parameters")))
        };
        let mut off = 0;
        let (mut h, mut w, mut cin) = (config.input_height, config.input_width, INPUT_CHANNELS);
        product("input_height", &[h, w], MAX_ACTIVATION)?;
        let mut conv = Vec::new();
        for (i, spec) in config.conv.iter().enumerate() {
            zero(spec.out_channels, "conv.out_channels")?;
            let (ph, pw) = spec.pool.window();
            let (ho, wo) = (h / ph, w / pw);
            if ho == 0 || wo == 0 {
                return Err(ConfigError::PoolTooSmall { layer: i + 1, pool: spec.pool, h, w });
            }
            let cout = spec.out_channels;
            product("conv.out_channels", &[h, w, cout], MAX_ACTIVATION)?;
            let w_off = off;
            off = add_params(
                off,
                product("conv.out_channels", &[cout, 9, cin], MAX_PARAMS)?,
                "conv.out_channels",
            )?;
            let b_off = off;
            off = add_params(off, cout, "conv.out_channels")?;
            conv.push(ConvShape { cin, cout, h, w, ho, wo, pool: spec.pool, w_off, b_off });
            (h, w, cin) = (ho, wo, cout);
        }
        let flatten_len = h * w * cin;
        let mut dense = Vec::new();
        let mut din = flatten_len
            .checked_add(config.side_inputs)
            .filter(|&d| d <= MAX_ACTIVATION)
            .ok_or_else(|| {
                too_large("side_inputs", format!("more than {MAX_ACTIVATION} inputs"))
            })?;
        for &dout in config.dense_hidden.iter().chain(std::iter::once(&config.outputs)) {
            zero(dout, "dense_hidden")?;
            product("dense_hidden", &[dout], MAX_ACTIVATION)?;
            let w_off = off;
            off = add_params(
                off,
                product("dense_hidden", &[dout, din], MAX_PARAMS)?,
                "dense_hidden",
            )?;
            let b_off = off;
            off = add_params(off, dout, "dense_hidden")?;
            dense.push(DenseShape { din, dout, w_off, b_off });
            din = dout;
        }
        Ok(Self { config, conv, dense, flatten_len, param_count: off })
    }

    /// The configuration.
    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }
    /// Convolution layer shapes.
    pub fn conv_layers(&self) -> &[ConvShape] {
        &self.conv
    }
    /// Dense layer shapes (the last is the output layer).
    pub fn dense_layers(&self) -> &[DenseShape] {
        &self.dense
    }
    /// Length of the flattened conv features (before the side inputs are appended).
    pub fn flatten_len(&self) -> usize {
        self.flatten_len
    }
    /// Number of f32 parameters.
    pub fn param_count(&self) -> usize {
        self.param_count
    }
    /// Grid values per sample (H * W).
    pub fn grid_len(&self) -> usize {
        self.config.input_height * self.config.input_width
    }
    /// Side values per sample.
    pub fn side_len(&self) -> usize {
        self.config.side_inputs
    }
    /// Outputs per sample.
    pub fn outputs(&self) -> usize {
        self.config.outputs
    }

    /// Floating-point operations of one sample's forward pass (2 per multiply-add of the
    /// convolutions and dense layers; bias, ReLU and pooling not counted).
    pub fn forward_flops(&self) -> u64 {
        let c: usize = self.conv.iter().map(|l| 2 * l.pixels() * l.k() * l.cout).sum();
        let d: usize = self.dense.iter().map(|l| 2 * l.din * l.dout).sum();
        (c + d) as u64
    }

    /// Floating-point operations of one sample's training step: forward, the weight-gradient
    /// products (as many as the forward) and the input-gradient products (all but the first
    /// conv layer).
    pub fn train_flops(&self) -> u64 {
        let first = &self.conv[0];
        3 * self.forward_flops() - (2 * first.pixels() * first.k() * first.cout) as u64
    }

    /// The parameter tensors in file order, with PyTorch names and shapes.
    pub fn tensors(&self) -> Vec<TensorSpec> {
        let mut v = Vec::new();
        for (i, l) in self.conv.iter().enumerate() {
            v.push(TensorSpec {
                name: format!("conv{}.weight", i + 1),
                offset: l.w_off,
                shape: vec![l.cout, l.cin, 3, 3],
            });
            v.push(TensorSpec {
                name: format!("conv{}.bias", i + 1),
                offset: l.b_off,
                shape: vec![l.cout],
            });
        }
        for (i, l) in self.dense.iter().enumerate() {
            v.push(TensorSpec {
                name: format!("fc{}.weight", i + 1),
                offset: l.w_off,
                shape: vec![l.dout, l.din],
            });
            v.push(TensorSpec {
                name: format!("fc{}.bias", i + 1),
                offset: l.b_off,
                shape: vec![l.dout],
            });
        }
        v
    }

    /// Seeded He (Kaiming normal, fan-in) initialisation of the hidden layers, fan-in
    /// Xavier-like `N(0, 1/fan_in)` for the output layer, zero biases.
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut normal = move || {
            // Box-Muller on (0, 1].
            let u1: f64 = 1.0 - rng.random::<f64>();
            let u2: f64 = rng.random::<f64>();
            ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
        };
        let mut p = vec![0.0f32; self.param_count];
        for l in &self.conv {
            let std = (2.0 / l.k() as f32).sqrt();
            for x in &mut p[l.w_off..l.w_off + l.cout * l.k()] {
                *x = normal() * std;
            }
        }
        let last = self.dense.len() - 1;
        for (i, l) in self.dense.iter().enumerate() {
            let gain = if i == last { 1.0 } else { 2.0 };
            let std = (gain / l.din as f32).sqrt();
            for x in &mut p[l.w_off..l.w_off + l.dout * l.din] {
                *x = normal() * std;
            }
        }
        p
    }
}
