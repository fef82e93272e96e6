//! The CNN engine: network configuration, parameter layout, the forward and backward passes.
//!
//! # Data layout
//! The public (file) convention is PyTorch's: the grid input is NCHW `[N, 1, H, W]` with
//! `H` = 80 beams (port-most first) and `W` = T = 10 scans (oldest first), so sample `s` beam
//! `h` scan `t` is `grid[s * H * W + h * W + t]`. Internally conv activations are
//! zero-padded, *x-major*, channels-last images (`[sample][scan + 1][beam + 1][channel]`):
//! the three vertical taps of a pixel are contiguous, so a 3x3 convolution is a direct kernel
//! over the image, without an im2col matrix (the private `kernels` module: AVX-512 or AVX2
//! chosen at run time), or, on other CPUs and for channel counts without such a kernel, the
//! portable path: im2col + one faer GEMM per image into preallocated buffers (the private
//! `gemm` module). The flatten before the first
//! dense layer is done in PyTorch's C, H, W order, so the dense weights are exactly
//! PyTorch's `fc1.weight`.
//!
//! Conv weights are stored `[out][tap][in]` (tap = kh * 3 + kw), a permutation of PyTorch's
//! `[out][in][kh][kw]`; [`crate::model`] converts when reading or writing a file. The
//! workspace repacks them into the kernels' layouts whenever a pass gets parameters that
//! differ from those of its last pack.
//! All parameters live in one flat `Vec<f32>` whose layout is described by [`Network`], so
//! the optimiser, gradient sums and checkpoints are loops over one slice.
//!
//! # Why this shape
//! Convolutions run one sample at a time through all layers, so a sample's activations stay
//! in L1/L2 and the kernels keep their output tiles in registers; the dense layers run over
//! a whole chunk of samples as one GEMM (faer), which reads the (largest) dense weight
//! matrix once per chunk instead of once per sample (see `shared/MEASURED.md`).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use crate::model::Normalization;

mod gemm;
mod kernels;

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
    fn in_image(&self) -> usize {
        (self.h + 2) * (self.w + 2)
    }
    /// Pixels of the zero-padded (pooled) output image: (ho + 2) * (wo + 2).
    fn out_image(&self) -> usize {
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
    config: NetworkConfig,
    conv: Vec<ConvShape>,
    dense: Vec<DenseShape>,
    flatten_len: usize,
    param_count: usize,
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

/// Sets flush-to-zero (MXCSR bit 15) and denormals-are-zero (bit 6) on the calling thread.
///
/// A subnormal operand makes a GEMM hundreds of times slower on this machine; every thread
/// that runs the engine calls this (the engine's own entry points do). No-op off x86_64.
pub fn enable_flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: `stmxcsr` stores the 32-bit MXCSR register into the valid, aligned, writable
        // `u32` we point at; it has no other effect.
        unsafe {
            core::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr as *mut u32, options(nostack, preserves_flags));
        }
        csr |= (1 << 15) | (1 << 6);
        // SAFETY: `ldmxcsr` loads the value we just read with only the FTZ and DAZ bits added;
        // both are defined control bits (no reserved bit is set), so no #GP can occur. It only
        // changes how this thread's SSE/AVX units treat subnormals.
        unsafe {
            core::arch::asm!("ldmxcsr [{p}]", p = in(reg) &csr as *const u32, options(nostack, preserves_flags, readonly));
        }
    }
}

/// Whether FTZ and DAZ are both set on the calling thread (always `true` off x86_64).
pub fn flush_denormals_enabled() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        let mut csr: u32 = 0;
        // SAFETY: see `enable_flush_denormals`: stores MXCSR into a valid local.
        unsafe {
            core::arch::asm!("stmxcsr [{p}]", p = in(reg) &mut csr as *mut u32, options(nostack, preserves_flags));
        }
        csr & ((1 << 15) | (1 << 6)) == (1 << 15) | (1 << 6)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        true
    }
}

/// Per-input scaling `x_n = (x - offset) * scale`, precomputed from a [`Normalization`].
#[derive(Clone, Debug, PartialEq)]
pub struct InputScaling {
    grid_offset: f32,
    grid_scale: f32,
    side_offset: Vec<f32>,
    side_scale: Vec<f32>,
}

impl InputScaling {
    /// From Min-Max bounds (a zero-width range maps to 0).
    pub fn new(n: &Normalization) -> Self {
        let sc = |lo: f32, hi: f32| if hi > lo { 1.0 / (hi - lo) } else { 0.0 };
        Self {
            grid_offset: n.grid_min,
            grid_scale: sc(n.grid_min, n.grid_max),
            side_offset: n.side_min.clone(),
            side_scale: n.side_min.iter().zip(&n.side_max).map(|(&a, &b)| sc(a, b)).collect(),
        }
    }
    /// Identity scaling (inputs already normalised), for tests and gradient checks.
    pub fn identity(side_len: usize) -> Self {
        Self {
            grid_offset: 0.0,
            grid_scale: 1.0,
            side_offset: vec![0.0; side_len],
            side_scale: vec![1.0; side_len],
        }
    }
}

/// Dropout during a training forward pass: the mask of sample `s`, unit `u` of hidden layer
/// `j` is drawn from a hash of (seed, step, first_sample + s, j, u), so it does not depend on
/// how the batch is split across threads or chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DropoutCtx {
    /// Trainer seed.
    pub seed: u64,
    /// Optimiser step.
    pub step: u64,
    /// Global index (in the batch) of the chunk's first sample.
    pub first_sample: u64,
}

#[inline]
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A family of convolution kernels: the hand-written direct kernels of one instruction set,
/// or the portable path. Every family computes the same function (tested against the naive
/// oracles of [`crate::reference`] and against each other); they differ in speed and in the
/// CPUs that can run them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KernelFamily {
    /// im2col + one faer GEMM per image and layer (faer uses this CPU's own SIMD); runs on
    /// every CPU, e.g. an ARM vehicle computer.
    Portable,
    /// Direct kernels on AVX2 + FMA (8 lanes) where the channel counts have one (1, 8, 16,
    /// 32 or 64 in, 8, 16, 32 or 64 out), the portable path for the other layers.
    Avx2,
    /// Direct kernels on AVX-512 F + VL (16 lanes) where the channel counts have one, else
    /// AVX2, else the portable path.
    Avx512,
}

/// The environment variable that forces the kernel family of every CNN workspace of a
/// process (`avx512`, `avx2`, `portable` or `auto`); read once, at the first use.
pub const KERNELS_ENV: &str = "UUV_CNN_KERNELS";

impl KernelFamily {
    /// Every family, slowest first.
    pub const ALL: [KernelFamily; 3] =
        [KernelFamily::Portable, KernelFamily::Avx2, KernelFamily::Avx512];

    /// The name used in [`KERNELS_ENV`], logs and benchmark output.
    pub fn name(self) -> &'static str {
        match self {
            KernelFamily::Portable => "portable",
            KernelFamily::Avx2 => "avx2",
            KernelFamily::Avx512 => "avx512",
        }
    }

    /// The CPU features the family needs, for messages.
    pub fn needs(self) -> &'static str {
        match self {
            KernelFamily::Portable => "nothing",
            KernelFamily::Avx2 => "AVX2 + FMA",
            KernelFamily::Avx512 => "AVX-512 F + VL, AVX2 + FMA",
        }
    }

    /// Whether this CPU can run the family (detected at run time).
    pub fn supported(self) -> bool {
        match self {
            KernelFamily::Portable => true,
            KernelFamily::Avx2 => kernels::cpu_has_avx2(),
            KernelFamily::Avx512 => kernels::cpu_has_avx512(),
        }
    }

    /// The families this CPU can run, slowest first (always starts with `Portable`).
    pub fn supported_families() -> Vec<KernelFamily> {
        Self::ALL.into_iter().filter(|f| f.supported()).collect()
    }

    /// The fastest family this CPU can run.
    pub fn best() -> KernelFamily {
        *Self::supported_families().last().expect("portable is always supported")
    }

    fn isa(self) -> kernels::Isa {
        match self {
            KernelFamily::Portable => kernels::Isa::Portable,
            KernelFamily::Avx2 => kernels::Isa::Avx2,
            KernelFamily::Avx512 => kernels::Isa::Avx512,
        }
    }
}

impl std::fmt::Display for KernelFamily {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A bad [`KERNELS_ENV`] value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KernelEnvError {
    /// Not one of the names.
    #[error("{KERNELS_ENV}={value:?}: expected avx512, avx2, portable or auto")]
    Unknown {
        /// The value found.
        value: String,
    },
    /// A family this CPU cannot run.
    #[error("{KERNELS_ENV}={family}: this CPU lacks {} (it supports: {})", family.needs(), supported_names())]
    Unsupported {
        /// The family asked for.
        family: KernelFamily,
    },
}

fn supported_names() -> String {
    KernelFamily::supported_families().iter().map(|f| f.name()).collect::<Vec<_>>().join(", ")
}

/// Why a process runs the kernel family it runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelSource {
    /// Forced by [`KERNELS_ENV`].
    Env,
    /// The fastest family this CPU supports ([`KERNELS_ENV`] unset, empty or `auto`).
    Detected,
}

/// The kernel family of this process and why ([`process_kernels`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelSelection {
    /// The family every [`KernelChoice::Auto`] workspace runs.
    pub family: KernelFamily,
    /// Why.
    pub source: KernelSource,
}

impl std::fmt::Display for KernelSelection {
    /// E.g. `avx2 (the fastest this CPU supports: AVX2 + FMA; no AVX-512)` or
    /// `portable (forced by UUV_CNN_KERNELS=portable; this CPU supports portable, avx2)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let supported = supported_names();
        match self.source {
            KernelSource::Env => write!(
                f,
                "{} (forced by {KERNELS_ENV}={}; this CPU supports {supported})",
                self.family, self.family
            ),
            KernelSource::Detected => {
                let missing = match self.family {
                    KernelFamily::Avx512 => "",
                    KernelFamily::Avx2 => "; no AVX-512 F + VL",
                    KernelFamily::Portable => "; no AVX2 + FMA",
                };
                write!(
                    f,
                    "{} (the fastest this CPU supports: {}{missing}; set {KERNELS_ENV} to force one of: {supported})",
                    self.family,
                    self.family.needs()
                )
            }
        }
    }
}

/// Parses a [`KERNELS_ENV`] value (`None`: unset) against this CPU.
pub fn parse_kernel_env(value: Option<&str>) -> Result<KernelSelection, KernelEnvError> {
    let v = value.map(str::trim).unwrap_or("");
    if v.is_empty() || v.eq_ignore_ascii_case("auto") {
        return Ok(KernelSelection {
            family: KernelFamily::best(),
            source: KernelSource::Detected,
        });
    }
    let family = KernelFamily::ALL
        .into_iter()
        .find(|f| v.eq_ignore_ascii_case(f.name()))
        .ok_or_else(|| KernelEnvError::Unknown { value: v.to_string() })?;
    if !family.supported() {
        return Err(KernelEnvError::Unsupported { family });
    }
    Ok(KernelSelection { family, source: KernelSource::Env })
}

/// The kernel family of this process: [`KERNELS_ENV`] if set (read once, at the first call),
/// else the fastest this CPU supports. Binaries call it at start-up and refuse to start on an
/// error; a [`KernelChoice::Auto`] workspace made despite an error runs the fastest family.
pub fn process_kernels() -> Result<KernelSelection, KernelEnvError> {
    static SELECTION: std::sync::OnceLock<Result<KernelSelection, KernelEnvError>> =
        std::sync::OnceLock::new();
    SELECTION
        .get_or_init(|| {
            let value = std::env::var_os(KERNELS_ENV).map(|v| v.to_string_lossy().into_owned());
            parse_kernel_env(value.as_deref())
        })
        .clone()
}

/// Which convolution kernels a [`Workspace`] runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KernelChoice {
    /// The process's family ([`process_kernels`]: [`KERNELS_ENV`], else the fastest this
    /// CPU supports).
    #[default]
    Auto,
    /// AVX-512 at most, whatever [`KERNELS_ENV`] says (on a CPU without AVX-512: AVX2, else
    /// the portable path); for tests and comparisons.
    Avx512,
    /// AVX2 + FMA at most, whatever [`KERNELS_ENV`] says (on a CPU without AVX2: the portable
    /// path); for tests and comparisons.
    Avx2,
    /// The portable path only, whatever the CPU and [`KERNELS_ENV`]; for tests and
    /// comparisons.
    Portable,
}

impl KernelChoice {
    /// The family a workspace made with this choice runs on this CPU.
    pub fn family(self) -> KernelFamily {
        let cap = match self {
            KernelChoice::Auto => {
                return process_kernels().map_or_else(|_| KernelFamily::best(), |s| s.family);
            }
            KernelChoice::Avx512 => KernelFamily::Avx512,
            KernelChoice::Avx2 => KernelFamily::Avx2,
            KernelChoice::Portable => KernelFamily::Portable,
        };
        cap.min(KernelFamily::best())
    }
}

impl From<KernelFamily> for KernelChoice {
    fn from(f: KernelFamily) -> Self {
        match f {
            KernelFamily::Portable => KernelChoice::Portable,
            KernelFamily::Avx2 => KernelChoice::Avx2,
            KernelFamily::Avx512 => KernelChoice::Avx512,
        }
    }
}

/// The kernels of one conv layer, chosen when the workspace is made.
#[derive(Clone, Copy, Debug)]
struct LayerKernels {
    /// Forward, `cin -> cout`, with bias and ReLU.
    fwd: kernels::FwdSel,
    /// Input gradient: the forward-style kernel `cout -> cin` on the padded output gradient.
    dx: kernels::FwdSel,
    /// Weight gradient.
    dw: kernels::DwSel,
}

/// Buffers of one thread for chunks of up to `capacity` samples. Every buffer is allocated
/// here; forward and backward allocate nothing.
///
/// Conv activations are padded, x-major images (see the module docs): sample `s` of a layer
/// whose output is `ho x wo x c` occupies `(wo + 2) * (ho + 2) * c` floats with a zero border
/// that is written once, here, and never again.
#[derive(Debug)]
pub struct Workspace {
    capacity: usize,
    /// The kernel family (the cap of every layer's kernels and of the elementwise passes).
    family: KernelFamily,
    /// Kernels per conv layer.
    kernels: Vec<LayerKernels>,
    /// Normalised grids as padded images (one channel), then slack.
    x0: Vec<f32>,
    /// Per conv layer: one sample's ReLU output before pooling, `[x][y][c]` (pooled layers
    /// only; scratch).
    conv_r: Vec<Vec<f32>>,
    /// Per conv layer: which element of its window each pooled output came from, `[s][xo][yo][c]`
    /// (pooled layers only): the backward routes the gradient there.
    conv_argmax: Vec<Vec<u8>>,
    /// Per conv layer: output after ReLU and pooling, padded images, then slack.
    conv_a: Vec<Vec<f32>>,
    /// Per conv layer: weights packed for the forward kernel, `[kw][kh][cin][cout]`, then
    /// the bias.
    w_fwd: Vec<Vec<f32>>,
    /// Per conv layer: flipped weights of the input gradient, `[kw][kh][cout][cin]`.
    w_dx: Vec<Vec<f32>>,
    /// The conv parameters (all layers) `w_fwd` was packed from, if packed: the pack is
    /// skipped while the parameters keep the same bits (the runtime's batch-1 calls, the
    /// chunks of one training step).
    w_fwd_from: PackedFrom,
    /// The same for `w_dx`.
    w_dx_from: PackedFrom,
    /// Backward: per conv layer, the chunk's weight gradient, `[kw][kh][cin][cout]`.
    conv_dw: Vec<Vec<f32>>,
    /// Backward: per conv layer, one sample's pre-activation gradient as a padded image, then
    /// slack.
    conv_dz: Vec<Vec<f32>>,
    /// Backward: per conv layer, one sample's gradient w.r.t. the (pooled) output, `[x][y][c]`.
    conv_da: Vec<Vec<f32>>,
    /// Dense input: flattened features (C, H, W order) + normalised side, column per sample.
    dense_in: Vec<f32>,
    /// Per dense layer: post-activation output (post-dropout for hidden layers).
    dense_out: Vec<Vec<f32>>,
    /// Backward: per dense layer, gradient w.r.t. its pre-activation.
    dense_dz: Vec<Vec<f32>>,
    /// Backward: gradient w.r.t. the dense input.
    dense_dx: Vec<f32>,
    /// Scratch of the layers on the portable path (im2col matrix and GEMM product, the
    /// largest any of their calls needs); empty when every layer has a direct kernel.
    scratch: Vec<f32>,
}

impl Workspace {
    /// Buffers for `net` and chunks of up to `capacity` samples (1 for the runtime path), with
    /// the fastest kernels of this CPU ([`KernelChoice::Auto`]). Runs one warm-up forward pass
    /// so faer's per-thread packing memory is reserved now.
    pub fn new(net: &Network, capacity: usize) -> Self {
        Self::with_kernels(net, capacity, KernelChoice::Auto)
    }

    /// [`Workspace::new`] with an explicit kernel choice.
    pub fn with_kernels(net: &Network, capacity: usize, choice: KernelChoice) -> Self {
        let family = choice.family();
        let isa = family.isa();
        let capacity = capacity.max(1);
        let n = capacity;
        let slack = kernels::SLACK_PIXELS;
        let mut ks = Vec::new();
        let (mut conv_r, mut conv_a, mut w_fwd, mut w_dx) = (vec![], vec![], vec![], vec![]);
        let mut conv_argmax = vec![];
        let (mut conv_dw, mut conv_dz, mut conv_da) = (vec![], vec![], vec![]);
        let mut scratch = 0;
        for (li, l) in net.conv.iter().enumerate() {
            let fwd = kernels::select_fwd(l.cin, l.cout, isa);
            let dx = kernels::select_fwd(l.cout, l.cin, isa);
            let dw = kernels::select_dw(l.cin, l.cout, isa);
            ks.push(LayerKernels { fwd, dx, dw });
            let (h, w, ci, co) = (l.h, l.w, l.cin, l.cout);
            let dx_scratch = if li > 0 { dx.scratch(h, w, co, ci) } else { 0 };
            scratch = scratch.max(fwd.scratch(h, w, ci, co)).max(dx_scratch);
            scratch = scratch.max(dw.scratch(h, w, ci, co));
            let wlen = l.cout * l.k();
            let pooled = l.pool != Pool::None;
            conv_r.push(if pooled { vec![0.0; l.pixels() * l.cout] } else { Vec::new() });
            conv_argmax.push(if pooled {
                vec![0; n * l.out_pixels() * l.cout]
            } else {
                Vec::new()
            });
            conv_a.push(vec![0.0; (n * l.out_image() + slack) * l.cout]);
            w_fwd.push(vec![0.0; fwd.layout.len(l.cin, l.cout) + l.cout]);
            w_dx.push(vec![0.0; dx.layout.len(l.cout, l.cin)]);
            conv_dw.push(vec![0.0; wlen]);
            conv_dz.push(vec![0.0; (l.in_image() + slack) * l.cout]);
            conv_da.push(vec![0.0; l.out_pixels() * l.cout]);
        }
        let din0 = net.dense[0].din;
        let last = net.conv.last().expect("validated: >= 1 conv layer");
        let conv_len = last.b_off + last.cout;
        let mut ws = Self {
            capacity,
            family,
            kernels: ks,
            x0: vec![0.0; n * net.conv[0].in_image() + slack],
            conv_r,
            conv_argmax,
            conv_a,
            w_fwd,
            w_dx,
            w_fwd_from: PackedFrom::new(conv_len),
            w_dx_from: PackedFrom::new(conv_len),
            conv_dw,
            conv_dz,
            conv_da,
            dense_in: vec![0.0; n * din0],
            dense_out: net.dense.iter().map(|l| vec![0.0; n * l.dout]).collect(),
            dense_dz: net.dense.iter().map(|l| vec![0.0; n * l.dout]).collect(),
            dense_dx: vec![0.0; n * din0],
            scratch: vec![0.0; scratch],
        };
        // Warm-up on zeros (values irrelevant).
        let params = vec![0.0; net.param_count];
        let scaling = InputScaling::identity(net.side_len());
        let grid = vec![0.0; net.grid_len()];
        let side = vec![0.0; net.side_len()];
        enable_flush_denormals();
        forward(net, &params, &scaling, &grid, &side, 1, &mut ws, None);
        ws
    }

    /// Largest chunk this workspace holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The kernel family this workspace runs (its layers run this family's kernels where
    /// their channel counts have one, the portable path otherwise: [`Self::kernel_summary`]).
    pub fn family(&self) -> KernelFamily {
        self.family
    }

    /// Which kernels each conv layer runs (forward, input gradient, weight gradient), e.g.
    /// `conv1 avx512-paired/-/avx512; conv2 avx512/avx512-paired/avx512; ...` (the first
    /// layer needs no input gradient). Allocates; for logs and benchmarks.
    pub fn kernel_summary(&self) -> String {
        self.kernels
            .iter()
            .enumerate()
            .map(|(i, k)| {
                let dx = if i == 0 { "-" } else { k.dx.name };
                format!("conv{} {}/{dx}/{}", i + 1, k.fwd.name, k.dw.name)
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Column-major view helper.
#[inline]
fn cm(s: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_column_major_slice(&s[..rows * cols], rows, cols)
}
#[inline]
fn cm_mut(s: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_column_major_slice_mut(&mut s[..rows * cols], rows, cols)
}

/// Runs a forward-style kernel after checking its arguments.
#[inline]
fn run_fwd(k: kernels::FwdSel, mut a: kernels::FwdArgs<'_>) {
    kernels::check_fwd(&a, &k);
    // SAFETY: `k` comes from `LayerKernels`, i.e. from `select_fwd` (which checked the CPU
    // features it needs and matched its channel counts to this layer's) or is the portable
    // path; `check_fwd` just checked every slice it touches for its weight layout.
    unsafe { (k.kernel)(&mut a) }
}

/// Runs a weight-gradient kernel after checking its arguments.
#[inline]
fn run_dw(k: kernels::DwSel, mut a: kernels::DwArgs<'_>) {
    kernels::check_dw(&a, &k);
    // SAFETY: as in `run_fwd`, with `select_dw` and `check_dw`.
    unsafe { (k.kernel)(&mut a) }
}

/// The conv layers' parameters (weights and biases of every layer, contiguous at the start
/// of the parameter vector).
fn conv_params<'p>(net: &Network, params: &'p [f32]) -> &'p [f32] {
    let last = net.conv.last().expect("validated: >= 1 conv layer");
    &params[..last.b_off + last.cout]
}

/// A copy of the parameters a packed weight buffer was made from.
#[derive(Debug)]
struct PackedFrom {
    params: Vec<f32>,
    valid: bool,
}

impl PackedFrom {
    fn new(len: usize) -> Self {
        Self { params: vec![0.0; len], valid: false }
    }

    /// Whether the pack was made from exactly the bits of `now` (no early exit: vectorises).
    fn is(&self, now: &[f32]) -> bool {
        self.valid
            && self.params.len() == now.len()
            && self
                .params
                .iter()
                .zip(now)
                .fold(0u32, |acc, (a, b)| acc | (a.to_bits() ^ b.to_bits()))
                == 0
    }

    /// Records that the pack was made from `now`.
    fn set(&mut self, now: &[f32]) {
        self.params.copy_from_slice(now);
        self.valid = true;
    }
}

/// Packs every conv layer's weights `[out][kh][kw][in]` into its forward kernel's layout
/// (`[kw][kh][in][out]` for most), followed by the bias; nothing to do if `params` are
/// those of the last pack.
fn pack_forward_weights(net: &Network, params: &[f32], ws: &mut Workspace) {
    let now = conv_params(net, params);
    if ws.w_fwd_from.is(now) {
        return;
    }
    for ((l, dst), k) in net.conv.iter().zip(&mut ws.w_fwd).zip(&ws.kernels) {
        let (ci, co) = (l.cin, l.cout);
        let src = &params[l.w_off..l.w_off + co * l.k()];
        let len = k.fwd.layout.len(ci, co);
        k.fwd.layout.pack_forward(src, ci, co, &mut dst[..len]);
        dst[len..len + co].copy_from_slice(&params[l.b_off..l.b_off + co]);
    }
    ws.w_fwd_from.set(now);
}

/// Packs every conv layer but the first for its input-gradient kernel: the forward-style
/// convolution `cout -> cin` with flipped taps, weight `(kw, kh, o, c) = w[o][2 - kh][2 - kw][c]`;
/// nothing to do if `params` are those of the last pack.
fn pack_dx_weights(net: &Network, params: &[f32], ws: &mut Workspace) {
    let now = conv_params(net, params);
    if ws.w_dx_from.is(now) {
        return;
    }
    for ((l, dst), k) in net.conv.iter().zip(&mut ws.w_dx).zip(&ws.kernels).skip(1) {
        let (ci, co) = (l.cin, l.cout);
        let src = &params[l.w_off..l.w_off + co * l.k()];
        k.dx.layout.pack_input_grad(src, ci, co, dst);
    }
    ws.w_dx_from.set(now);
}

/// The convolution part of [`forward`]: normalises the `n <= ws.capacity()` grids (NCHW
/// `[n, 1, H, W]`, raw), runs every conv layer (bias, ReLU and pooling included) one sample
/// at a time through all layers, and writes the flattened features (PyTorch's C, H, W
/// order) into the workspace's dense input. Runs on the calling thread, allocates nothing.
pub fn conv_forward(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    n: usize,
    ws: &mut Workspace,
) {
    conv_forward_impl(net, params, scaling, grid, n, ws, true);
}

/// [`conv_forward`]; `keep`: every sample's activations stay in the workspace for
/// [`backward`], otherwise they all go through the first sample's slot (inference: the
/// activations stay in L1/L2).
fn conv_forward_impl(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    n: usize,
    ws: &mut Workspace,
    keep: bool,
) {
    assert!(n <= ws.capacity, "chunk of {n} samples exceeds workspace capacity {}", ws.capacity);
    assert!(params.len() >= net.param_count, "parameter vector too short");
    let (h, w) = (net.config.input_height, net.config.input_width);
    assert!(grid.len() >= n * h * w, "grid too short");
    let first = &net.conv[0];
    let last = net.conv.last().expect("validated: >= 1 conv layer");
    let (ho, wo, c) = (last.ho, last.wo, last.cout);
    let din0 = net.dense[0].din;
    pack_forward_weights(net, params, ws);
    for s in 0..n {
        let slot = if keep { s } else { 0 };
        // Normalised grid into a padded x-major image: x0[(x + 1) * (h + 2) + y + 1] = grid[y][x].
        let src = &grid[s * h * w..(s + 1) * h * w];
        let img = &mut ws.x0[slot * first.in_image()..(slot + 1) * first.in_image()];
        for x in 0..w {
            let col = &mut img[(x + 1) * (h + 2) + 1..][..h];
            for (d, &v) in col.iter_mut().zip(src[x..].iter().step_by(w)) {
                *d = (v - scaling.grid_offset) * scaling.grid_scale;
            }
        }
        for li in 0..net.conv.len() {
            conv_layer_forward(net, li, slot..slot + 1, ws);
        }
        // Flatten (C, H, W order).
        let dst = &mut ws.dense_in[s * din0..s * din0 + net.flatten_len];
        let a = &ws.conv_a[net.conv.len() - 1];
        let img = &a[slot * last.out_image() * c..(slot + 1) * last.out_image() * c];
        for x in 0..wo {
            for y in 0..ho {
                let px = &img[((x + 1) * (ho + 2) + y + 1) * c..][..c];
                for (d, &v) in dst[y * wo + x..].iter_mut().step_by(ho * wo).zip(px) {
                    *d = v;
                }
            }
        }
    }
}

/// Runs conv layer `li` (convolution, bias, ReLU, pooling) on the workspace's samples
/// `samples`, reading the layer's input from the workspace (the normalised grid or the
/// previous layer's output, as left by [`conv_forward`]) and using the weights packed by the
/// last [`conv_forward`] on this workspace. [`conv_forward`] calls it for every sample and
/// layer; on its own it times one layer. Allocates nothing.
pub fn conv_layer_forward(
    net: &Network,
    li: usize,
    samples: std::ops::Range<usize>,
    ws: &mut Workspace,
) {
    assert!(li < net.conv.len(), "no conv layer {li}");
    assert!(samples.end <= ws.capacity, "samples beyond the workspace capacity");
    let l = &net.conv[li];
    let (ci, co) = (l.cin, l.cout);
    let k = ws.kernels[li].fwd;
    let (prev, rest) = ws.conv_a.split_at_mut(li);
    let input: &[f32] = if li == 0 { &ws.x0 } else { &prev[li - 1] };
    let out_a = &mut rest[0];
    let wf = &ws.w_fwd[li];
    let (weights, bias) = wf.split_at(k.layout.len(ci, co));
    for s in samples {
        let inp = &input[s * l.in_image() * ci..];
        let img = &mut out_a[s * l.out_image() * co..];
        let args = |out, offset, col_stride, pool2x1, scratch| kernels::FwdArgs {
            input: inp,
            weights,
            bias: Some(bias),
            h: l.h,
            w: l.w,
            ci,
            co,
            out,
            offset,
            col_stride,
            pool2x1,
            scratch,
        };
        // Into the interior of the padded output image, `[x + 1][y + 1]`.
        let (interior, col) = ((l.ho + 3) * co, (l.ho + 2) * co);
        if l.pool == Pool::None {
            run_fwd(k, args(img, interior, col, None, &mut ws.scratch));
        } else {
            let arg = &mut ws.conv_argmax[li][s * l.out_pixels() * co..][..l.out_pixels() * co];
            if l.pool == Pool::P2x1 && k.pools_2x1 {
                run_fwd(k, args(img, interior, col, Some(arg), &mut ws.scratch));
            } else {
                let r = &mut ws.conv_r[li];
                run_fwd(k, args(r, 0, l.h * co, None, &mut ws.scratch));
                max_pool(ws.family, r, l, img, arg);
            }
        }
    }
}

/// `fn $name(family, args)` that runs `$imp(args)` compiled for the instruction set of the
/// workspace's kernel family when the CPU has it (so its elementwise loops vectorise over 16
/// or 8 lanes), as baseline code otherwise (the portable family).
macro_rules! multiversion {
    ($(#[$doc:meta])* fn $name:ident = $imp:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        $(#[$doc])*
        fn $name(family: KernelFamily, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx2,fma")]
                fn avx512($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                if family == KernelFamily::Avx512 && kernels::cpu_has_avx512() {
                    // SAFETY: the CPU has every feature `avx512` is compiled with.
                    return unsafe { avx512($($arg),*) };
                }
                if family >= KernelFamily::Avx2 && kernels::cpu_has_avx2() {
                    // SAFETY: the CPU has every feature `avx2` is compiled with.
                    return unsafe { avx2($($arg),*) };
                }
            }
            let _ = family;
            $imp($($arg),*)
        }
    };
}

multiversion! {
    /// Max pooling of one ReLU output `r` (`[x][y][c]`) into the interior of the padded
    /// image `a`, with the window position of each maximum into `arg` (`[xo][yo][c]`).
    fn max_pool = max_pool_by_channels(r: &[f32], l: &ConvShape, a: &mut [f32], arg: &mut [u8])
}

multiversion! {
    /// Backward of ReLU + pooling for one sample, see [`pool_relu_backward_impl`].
    fn pool_relu_backward = pool_relu_backward_by_channels(
        arg: &[u8],
        a: &[f32],
        da: &[f32],
        l: &ConvShape,
        dz: &mut [f32],
        gb: &mut [f32],
    )
}

/// Calls `$f::<C>($args)` with the channel count `$c` as a constant for the usual counts
/// (so the per-pixel loops are straight-line vector code), `C = 0` (read `l.cout`) otherwise.
macro_rules! by_channels {
    ($c:expr, $f:ident($($arg:expr),*)) => {
        match $c {
            8 => $f::<8>($($arg),*),
            16 => $f::<16>($($arg),*),
            32 => $f::<32>($($arg),*),
            64 => $f::<64>($($arg),*),
            _ => $f::<0>($($arg),*),
        }
    };
}

#[inline(always)]
fn max_pool_by_channels(r: &[f32], l: &ConvShape, a: &mut [f32], arg: &mut [u8]) {
    by_channels!(l.cout, max_pool_impl(r, l, a, arg))
}

#[inline(always)]
fn pool_relu_backward_by_channels(
    arg: &[u8],
    a: &[f32],
    da: &[f32],
    l: &ConvShape,
    dz: &mut [f32],
    gb: &mut [f32],
) {
    by_channels!(l.cout, pool_relu_backward_impl(arg, a, da, l, dz, gb))
}

/// [`max_pool`] with `C` channels (`C = 0`: `l.cout`). The window position of the first
/// maximum, in the order beam 0 scan 0, beam 0 scan 1, beam 1 scan 0, beam 1 scan 1, is
/// stored as 0, 1, 2, 3 (2 x 1 pooling: beam 0, beam 1 as 0, 2).
#[inline(always)]
fn max_pool_impl<const C: usize>(r: &[f32], l: &ConvShape, a: &mut [f32], arg: &mut [u8]) {
    let c = if C == 0 { l.cout } else { C };
    debug_assert_eq!(c, l.cout);
    let (ph, pw) = l.pool.window();
    debug_assert!(ph == 2 && (pw == 1 || pw == 2));
    let (h, ho) = (l.h, l.ho);
    for xo in 0..l.wo {
        let dst = &mut a[((xo + 1) * (ho + 2) + 1) * c..][..ho * c];
        let code = &mut arg[xo * ho * c..][..ho * c];
        let r0 = &r[xo * pw * h * c..][..2 * ho * c];
        if pw == 2 {
            let r1 = &r[(xo * 2 + 1) * h * c..][..2 * ho * c];
            let outs = dst.chunks_exact_mut(c).zip(code.chunks_exact_mut(c));
            for ((d, q), (p0, p1)) in outs.zip(r0.chunks_exact(2 * c).zip(r1.chunks_exact(2 * c))) {
                for k in 0..c {
                    let (v00, v01, v10, v11) = (p0[k], p1[k], p0[c + k], p1[c + k]);
                    let m = v00.max(v01).max(v10.max(v11));
                    d[k] = m;
                    let i = if v10 == m { 2 } else { 3 };
                    let i = if v01 == m { 1 } else { i };
                    q[k] = if v00 == m { 0 } else { i };
                }
            }
        } else {
            let outs = dst.chunks_exact_mut(c).zip(code.chunks_exact_mut(c));
            for ((d, q), p0) in outs.zip(r0.chunks_exact(2 * c)) {
                for k in 0..c {
                    let (v00, v10) = (p0[k], p0[c + k]);
                    let m = v00.max(v10);
                    d[k] = m;
                    q[k] = if v00 == m { 0 } else { 2 };
                }
            }
        }
    }
}

/// Backward of ReLU + pooling for one sample, `C` channels (`C = 0`: `l.cout`): from `da`
/// (`[xo][yo][c]`, gradient w.r.t. the pooled output `a`, a padded image) and the argmax
/// codes of [`max_pool`] (pooled layers only) into the interior of the padded
/// pre-activation gradient `dz`, adding the bias gradient into `gb`. Pooling routes each
/// gradient to the window's (first) maximum; nothing where the output is 0 (the ReLU's
/// subgradient at 0 is 0); rows and columns a floor pooling leaves out get 0.
#[inline(always)]
fn pool_relu_backward_impl<const C: usize>(
    arg: &[u8],
    a: &[f32],
    da: &[f32],
    l: &ConvShape,
    dz: &mut [f32],
    gb: &mut [f32],
) {
    let c = if C == 0 { l.cout } else { C };
    debug_assert_eq!(c, l.cout);
    let (h, ho) = (l.h, l.ho);
    let (hp, ahp) = (h + 2, ho + 2);
    let gb = &mut gb[..c];
    // Branch-free (bit masks): whether a unit is active, and where a window's maximum is,
    // are data-dependent and unpredictable; a branch per element costs more than the layer's
    // convolution.
    #[inline(always)]
    fn active(m: f32, g: f32) -> u32 {
        g.to_bits() & 0u32.wrapping_sub((m > 0.0) as u32)
    }
    #[inline(always)]
    fn at(code: u8, pos: u8, g: u32) -> f32 {
        f32::from_bits(g & 0u32.wrapping_sub((code == pos) as u32))
    }
    if l.pool == Pool::None {
        for x in 0..l.w {
            let m = &a[((x + 1) * ahp + 1) * c..][..h * c];
            let g = &da[x * h * c..][..h * c];
            let d = &mut dz[((x + 1) * hp + 1) * c..][..h * c];
            for ((d, g), m) in d.chunks_exact_mut(c).zip(g.chunks_exact(c)).zip(m.chunks_exact(c)) {
                for k in 0..c {
                    let v = f32::from_bits(active(m[k], g[k]));
                    d[k] = v;
                    gb[k] += v;
                }
            }
        }
        return;
    }
    let (_, pw) = l.pool.window();
    // Floor pooling: the last beam row / scan column may be outside every window.
    if h > 2 * ho {
        for x in 0..l.w {
            dz[((x + 1) * hp + h) * c..][..c].fill(0.0);
        }
    }
    if l.w > pw * l.wo {
        dz[(l.w * hp + 1) * c..][..h * c].fill(0.0);
    }
    for xo in 0..l.wo {
        let m = &a[((xo + 1) * ahp + 1) * c..][..ho * c];
        let g = &da[xo * ho * c..][..ho * c];
        let code = &arg[xo * ho * c..][..ho * c];
        let x0 = xo * pw;
        let outs = m.chunks_exact(c).zip(g.chunks_exact(c)).zip(code.chunks_exact(c));
        if pw == 2 {
            let (left, right) = dz[((x0 + 1) * hp + 1) * c..].split_at_mut(hp * c);
            let (d0, d1) = (&mut left[..2 * ho * c], &mut right[..2 * ho * c]);
            let pixels = d0.chunks_exact_mut(2 * c).zip(d1.chunks_exact_mut(2 * c));
            for ((d0, d1), ((m, g), q)) in pixels.zip(outs) {
                for k in 0..c {
                    let gk = active(m[k], g[k]);
                    gb[k] += f32::from_bits(gk);
                    d0[k] = at(q[k], 0, gk);
                    d1[k] = at(q[k], 1, gk);
                    d0[c + k] = at(q[k], 2, gk);
                    d1[c + k] = at(q[k], 3, gk);
                }
            }
        } else {
            let d0 = &mut dz[((x0 + 1) * hp + 1) * c..][..2 * ho * c];
            for (d0, ((m, g), q)) in d0.chunks_exact_mut(2 * c).zip(outs) {
                for k in 0..c {
                    let gk = active(m[k], g[k]);
                    gb[k] += f32::from_bits(gk);
                    d0[k] = at(q[k], 0, gk);
                    d0[c + k] = at(q[k], 2, gk);
                }
            }
        }
    }
}

/// Forward pass of `n <= ws.capacity()` samples (raw, un-normalised inputs; `grid` is NCHW
/// `[n, 1, H, W]`, `side` is `[n, side_len]`). Returns the normalised network outputs,
/// `outputs` values per sample (column `s` = sample `s`). `dropout` enables training-mode
/// dropout. Runs on the calling thread, allocates nothing.
pub fn forward<'w>(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    ws: &'w mut Workspace,
    dropout: Option<DropoutCtx>,
) -> &'w [f32] {
    forward_impl(net, params, scaling, grid, side, n, ws, dropout, true)
}

/// [`forward`]; `keep`: keep every sample's conv activations for [`backward`].
fn forward_impl<'w>(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    ws: &'w mut Workspace,
    dropout: Option<DropoutCtx>,
    keep: bool,
) -> &'w [f32] {
    conv_forward_impl(net, params, scaling, grid, n, ws, keep);
    // Side inputs after the flattened features.
    let sl = net.side_len();
    let din0 = net.dense[0].din;
    for s in 0..n {
        let dst = &mut ws.dense_in[s * din0 + net.flatten_len..(s + 1) * din0];
        let sd = &side[s * sl..(s + 1) * sl];
        for i in 0..sl {
            dst[i] = (sd[i] - scaling.side_offset[i]) * scaling.side_scale[i];
        }
    }
    // Dense layers.
    let nd = net.dense.len();
    for (j, l) in net.dense.iter().enumerate() {
        let (prev, rest) = ws.dense_out.split_at_mut(j);
        let x: &[f32] = if j == 0 { &ws.dense_in } else { &prev[j - 1] };
        let y = &mut rest[0];
        let wt = &params[l.w_off..l.w_off + l.dout * l.din];
        let b = &params[l.b_off..l.b_off + l.dout];
        // Batch 1 on a direct-kernel family: the hand-written product that streams the
        // weights at memory speed; faer's GEMM otherwise (and for every batch).
        if !(n == 1 && kernels::dense_gemv(ws.family.isa(), wt, l.din, l.dout, x, y)) {
            matmul(
                cm_mut(y, l.dout, n),
                Accum::Replace,
                cm(wt, l.din, l.dout).transpose(),
                cm(x, l.din, n),
                1.0f32,
                Par::Seq,
            );
        }
        if j + 1 < nd {
            for col in y[..n * l.dout].chunks_exact_mut(l.dout) {
                for (v, &bb) in col.iter_mut().zip(b) {
                    *v = (*v + bb).max(0.0);
                }
            }
            if let Some(d) = dropout {
                let keep = net.config.dropout_keep;
                if keep < 1.0 {
                    let inv = 1.0 / keep;
                    let thr = (keep as f64 * (1u64 << 32) as f64) as u64;
                    for s in 0..n {
                        let key = splitmix64(
                            d.seed
                                ^ splitmix64(
                                    d.step
                                        ^ splitmix64(
                                            (d.first_sample + s as u64) ^ ((j as u64) << 48),
                                        ),
                                ),
                        );
                        let col = &mut y[s * l.dout..(s + 1) * l.dout];
                        for (u, v) in col.iter_mut().enumerate() {
                            let r = splitmix64(key.wrapping_add(u as u64)) >> 32;
                            *v = if r < thr { *v * inv } else { 0.0 };
                        }
                    }
                }
            }
        } else {
            for col in y[..n * l.dout].chunks_exact_mut(l.dout) {
                for (v, &bb) in col.iter_mut().zip(b) {
                    *v += bb;
                    if net.config.output_activation == OutputActivation::Tanh {
                        *v = v.tanh();
                    }
                }
            }
        }
    }
    &ws.dense_out[nd - 1][..n * net.outputs()]
}

/// Backward pass after [`forward`] on the same `ws` and `n`: `d_out` is dLoss/d(normalised
/// output), `outputs` per sample. Adds the parameter gradients into `grad` (same layout as
/// the parameters). `dropout_active` must say whether the forward used dropout.
pub fn backward(
    net: &Network,
    params: &[f32],
    d_out: &[f32],
    n: usize,
    ws: &mut Workspace,
    dropout_active: bool,
    grad: &mut [f32],
) {
    assert!(n <= ws.capacity, "chunk of {n} samples exceeds workspace capacity {}", ws.capacity);
    let nd = net.dense.len();
    let no = net.outputs();
    // Output layer activation derivative.
    {
        let y = &ws.dense_out[nd - 1];
        let dz = &mut ws.dense_dz[nd - 1];
        for i in 0..n * no {
            dz[i] = match net.config.output_activation {
                OutputActivation::Tanh => d_out[i] * (1.0 - y[i] * y[i]),
                OutputActivation::Linear => d_out[i],
            };
        }
    }
    let hidden_scale = if dropout_active && net.config.dropout_keep < 1.0 {
        1.0 / net.config.dropout_keep
    } else {
        1.0
    };
    for j in (0..nd).rev() {
        let l = &net.dense[j];
        let x: &[f32] = if j == 0 { &ws.dense_in } else { &ws.dense_out[j - 1] };
        let dz = &ws.dense_dz[j];
        // bias
        let gb = &mut grad[l.b_off..l.b_off + l.dout];
        for col in dz[..n * l.dout].chunks_exact(l.dout) {
            for (g, &v) in gb.iter_mut().zip(col) {
                *g += v;
            }
        }
        // dW (dout x din) += dz (dout x n) * x^T (n x din)
        matmul(
            cm_mut(&mut grad[l.w_off..l.w_off + l.dout * l.din], l.din, l.dout).transpose_mut(),
            Accum::Add,
            cm(dz, l.dout, n),
            cm(x, l.din, n).transpose(),
            1.0f32,
            Par::Seq,
        );
        // dx (din x n) = W^T (din x dout) * dz
        let wt = &params[l.w_off..l.w_off + l.dout * l.din];
        if j == 0 {
            matmul(
                cm_mut(&mut ws.dense_dx, l.din, n),
                Accum::Replace,
                cm(wt, l.din, l.dout),
                cm(dz, l.dout, n),
                1.0f32,
                Par::Seq,
            );
        } else {
            let (lo, hi) = ws.dense_dz.split_at_mut(j);
            let dprev = &mut lo[j - 1];
            matmul(
                cm_mut(dprev, l.din, n),
                Accum::Replace,
                cm(wt, l.din, l.dout),
                cm(&hi[0], l.dout, n),
                1.0f32,
                Par::Seq,
            );
            // Through dropout + ReLU of the hidden layer j-1 (post-dropout output > 0 <=> kept and active).
            let post = &ws.dense_out[j - 1];
            for (d, &p) in dprev[..n * l.din].iter_mut().zip(post) {
                *d = if p > 0.0 { *d * hidden_scale } else { 0.0 };
            }
        }
    }
    // Convolutions, one sample at a time from the last layer to the first (each sample's
    // activations and gradients stay in L1/L2); weight gradients accumulate over the chunk.
    pack_dx_weights(net, params, ws);
    for dw in &mut ws.conv_dw {
        dw.fill(0.0);
    }
    let nc = net.conv.len();
    let last = &net.conv[nc - 1];
    let (ho, wo, fc) = (last.ho, last.wo, last.cout);
    let din0 = net.dense[0].din;
    for s in 0..n {
        // Unflatten into the last conv layer's output gradient.
        let src = &ws.dense_dx[s * din0..s * din0 + net.flatten_len];
        let dst = &mut ws.conv_da[nc - 1];
        for x in 0..wo {
            for y in 0..ho {
                let px = &mut dst[(x * ho + y) * fc..][..fc];
                for (d, &v) in px.iter_mut().zip(src[y * wo + x..].iter().step_by(ho * wo)) {
                    *d = v;
                }
            }
        }
        for li in (0..nc).rev() {
            let l = &net.conv[li];
            let (ci, co) = (l.cin, l.cout);
            let k = ws.kernels[li];
            let a = &ws.conv_a[li][s * l.out_image() * co..(s + 1) * l.out_image() * co];
            let arg: &[u8] = if l.pool == Pool::None {
                &[]
            } else {
                &ws.conv_argmax[li][s * l.out_pixels() * co..(s + 1) * l.out_pixels() * co]
            };
            let (da_lo, da_hi) = ws.conv_da.split_at_mut(li);
            let dz = &mut ws.conv_dz[li];
            pool_relu_backward(
                ws.family,
                arg,
                a,
                &da_hi[0],
                l,
                dz,
                &mut grad[l.b_off..l.b_off + co],
            );
            let input: &[f32] = if li == 0 { &ws.x0 } else { &ws.conv_a[li - 1] };
            run_dw(
                k.dw,
                kernels::DwArgs {
                    input: &input[s * l.in_image() * ci..],
                    dz,
                    h: l.h,
                    w: l.w,
                    ci,
                    co,
                    dw: &mut ws.conv_dw[li],
                    scratch: &mut ws.scratch,
                },
            );
            if li > 0 {
                run_fwd(
                    k.dx,
                    kernels::FwdArgs {
                        input: dz,
                        weights: &ws.w_dx[li],
                        bias: None,
                        h: l.h,
                        w: l.w,
                        ci: co,
                        co: ci,
                        out: &mut da_lo[li - 1],
                        offset: 0,
                        col_stride: l.h * ci,
                        pool2x1: None,
                        scratch: &mut ws.scratch,
                    },
                );
            }
        }
    }
    // Weight gradients back into the parameter layout `[out][kh][kw][in]`.
    for (l, dw) in net.conv.iter().zip(&ws.conv_dw) {
        let (ci, co) = (l.cin, l.cout);
        let g = &mut grad[l.w_off..l.w_off + co * l.k()];
        for o in 0..co {
            for kh in 0..3 {
                for kw in 0..3 {
                    let d = &mut g[((o * 3 + kh) * 3 + kw) * ci..][..ci];
                    let s = &dw[(kw * 3 + kh) * ci * co + o..];
                    for c in 0..ci {
                        d[c] += s[c * co];
                    }
                }
            }
        }
    }
}

/// Splits `0..n` into `parts` contiguous ranges of nearly equal size (the first ones larger).
pub fn split_ranges(n: usize, parts: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let parts = parts.max(1);
    (0..parts).map(move |i| (i * n / parts)..((i + 1) * n / parts))
}

/// Forward of `n` samples on the calling thread through `ws` in chunks of its capacity;
/// normalised outputs into `out` (`outputs` per sample). Inference only: the workspace does
/// not keep the activations a [`backward`] would need.
pub fn forward_chunks(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    ws: &mut Workspace,
    out: &mut [f32],
) {
    let (gl, sl, no) = (net.grid_len(), net.side_len(), net.outputs());
    let mut s0 = 0;
    while s0 < n {
        let c = ws.capacity().min(n - s0);
        let y = forward_impl(
            net,
            params,
            scaling,
            &grid[s0 * gl..(s0 + c) * gl],
            &side[s0 * sl..(s0 + c) * sl],
            c,
            ws,
            None,
            false,
        );
        out[s0 * no..(s0 + c) * no].copy_from_slice(y);
        s0 += c;
    }
}

/// Batched forward: the `n` samples are split into `workers.len()` contiguous parts, each run
/// on its own scoped thread (the first on the caller's) with its own workspace; FTZ/DAZ is
/// set on every thread. Normalised outputs into `out`.
pub fn forward_batch(
    net: &Network,
    params: &[f32],
    scaling: &InputScaling,
    grid: &[f32],
    side: &[f32],
    n: usize,
    workers: &mut [Workspace],
    out: &mut [f32],
) {
    let (gl, sl, no) = (net.grid_len(), net.side_len(), net.outputs());
    assert!(
        grid.len() >= n * gl && side.len() >= n * sl && out.len() >= n * no,
        "batch buffers too short"
    );
    let t = workers.len().max(1);
    std::thread::scope(|scope| {
        let mut rest = &mut out[..n * no];
        let mut first = None;
        for (ws, r) in workers.iter_mut().zip(split_ranges(n, t)) {
            let (mine, tail) = rest.split_at_mut(r.len() * no);
            rest = tail;
            let (g, s) = (&grid[r.start * gl..r.end * gl], &side[r.start * sl..r.end * sl]);
            let len = r.len();
            if first.is_none() {
                first = Some((ws, g, s, len, mine));
            } else {
                scope.spawn(move || {
                    enable_flush_denormals();
                    forward_chunks(net, params, scaling, g, s, len, ws, mine);
                });
            }
        }
        if let Some((ws, g, s, len, mine)) = first {
            enable_flush_denormals();
            forward_chunks(net, params, scaling, g, s, len, ws, mine);
        }
    });
}

#[cfg(test)]
mod tests {
    //! The conv kernels (direct SIMD where this CPU has them, and the portable im2col + faer
    //! path) against the naive NCHW oracles of [`crate::reference`]: every channel count with
    //! a specialised kernel, some without, odd image sizes; and whole networks with every
    //! pooling on odd sizes, the SIMD kernels against the portable path and the f64
    //! reference forward.
    use super::kernels::{self, DwArgs, FwdArgs};
    use super::*;
    use crate::model::Model;
    use crate::reference::{self, RefModel};

    fn lcg(seed: &mut u64) -> f32 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 40) as f32) / (1u64 << 24) as f32 - 0.5
    }

    fn random(n: usize, seed: &mut u64) -> Vec<f64> {
        (0..n).map(|_| lcg(seed) as f64).collect()
    }

    /// One NCHW image `[c][h][w]` as a padded x-major image with slack.
    fn to_padded(x: &[f64], c: usize, h: usize, w: usize) -> Vec<f32> {
        let mut v = vec![0.0; ((w + 2) * (h + 2) + kernels::SLACK_PIXELS) * c];
        for ch in 0..c {
            for i in 0..h {
                for j in 0..w {
                    v[((j + 1) * (h + 2) + i + 1) * c + ch] = x[(ch * h + i) * w + j] as f32;
                }
            }
        }
        v
    }

    /// An x-major `[x][y][c]` image as NCHW.
    fn from_xmajor(v: &[f32], c: usize, h: usize, w: usize) -> Vec<f64> {
        let mut out = vec![0.0; c * h * w];
        for ch in 0..c {
            for i in 0..h {
                for j in 0..w {
                    out[(ch * h + i) * w + j] = v[(j * h + i) * c + ch] as f64;
                }
            }
        }
        out
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn kernel_env_values_parse_against_this_cpu() {
        let best = KernelFamily::best();
        for v in [None, Some(""), Some(" auto "), Some("AUTO")] {
            let s = parse_kernel_env(v).unwrap();
            assert_eq!((s.family, s.source), (best, KernelSource::Detected), "{v:?}");
        }
        for f in KernelFamily::ALL {
            let got = parse_kernel_env(Some(&f.name().to_uppercase()));
            if f.supported() {
                assert_eq!(got, Ok(KernelSelection { family: f, source: KernelSource::Env }));
                assert!(got.unwrap().to_string().contains("forced by UUV_CNN_KERNELS"));
            } else {
                let e = got.unwrap_err();
                assert_eq!(e, KernelEnvError::Unsupported { family: f });
                assert!(e.to_string().contains(f.needs()), "{e}");
            }
        }
        let e = parse_kernel_env(Some("sse2")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "UUV_CNN_KERNELS=\"sse2\": expected avx512, avx2, portable or auto"
        );
        assert!(KernelFamily::Portable.supported());
        assert_eq!(KernelFamily::supported_families()[0], KernelFamily::Portable);
    }

    #[test]
    fn a_kernel_choice_is_a_cap_within_what_the_cpu_supports() {
        let best = KernelFamily::best();
        assert_eq!(KernelChoice::Portable.family(), KernelFamily::Portable);
        assert_eq!(KernelChoice::Avx2.family(), KernelFamily::Avx2.min(best));
        assert_eq!(KernelChoice::Avx512.family(), best);
        assert_eq!(KernelChoice::Auto.family(), process_kernels().unwrap().family);
        let (net, _) = odd_network();
        for f in KernelFamily::supported_families() {
            let ws = Workspace::with_kernels(&net, 1, f.into());
            assert_eq!(ws.family(), f);
            // Every layer runs this family's kernel or the portable path, nothing faster.
            for name in ws.kernel_summary().split([' ', '/', ';']) {
                if name.starts_with("avx") {
                    assert!(KernelFamily::ALL.iter().any(|g| *g <= f && kernel_of(name, *g)));
                }
            }
        }
    }

    #[test]
    fn the_kernel_env_of_this_test_run_is_valid() {
        // `.ci/run` runs this crate's tests once per family with UUV_CNN_KERNELS set: a value
        // this CPU cannot run must fail the run, not fall back silently.
        let s = process_kernels().unwrap_or_else(|e| panic!("{e}"));
        println!("this run's kernels: {s}");
        assert_eq!(Workspace::new(&odd_network().0, 1).family(), s.family);
    }

    /// Whether the kernel named `name` is one of `family`'s own.
    fn kernel_of(name: &str, family: KernelFamily) -> bool {
        match family {
            KernelFamily::Portable => name == kernels::PORTABLE_NAME,
            f => name.starts_with(f.name()),
        }
    }

    #[test]
    fn conv_kernels_match_the_naive_oracle() {
        let mut combos: Vec<(usize, usize)> =
            [1, 8, 16, 32, 64].iter().flat_map(|&ci| [8, 16, 32, 64].map(|co| (ci, co))).collect();
        // Channel counts without a specialised kernel on one side or both.
        combos.extend([(3, 5), (2, 8), (8, 12), (24, 16), (16, 3)]);
        let sizes = [(1, 1), (3, 1), (2, 4), (7, 3), (13, 5), (20, 5), (25, 2), (40, 10)];
        let mut seed = 1;
        // The families this CPU can run; a kernel it cannot run is skipped, never counted.
        let families = KernelFamily::supported_families();
        for f in KernelFamily::ALL.iter().filter(|f| !f.supported()) {
            println!("skipped the {f} kernels: this CPU lacks {}", f.needs());
        }
        // Per family: kernel runs checked whose name is the family's (direct kernels).
        let mut runs = vec![0usize; families.len()];
        for &(ci, co) in &combos {
            for &(h, w) in &sizes {
                let x = random(ci * h * w, &mut seed);
                let wt = random(co * ci * 9, &mut seed); // PyTorch [o][c][kh][kw]
                let b = random(co, &mut seed);
                let dy = random(co * h * w, &mut seed);
                let mut want_y = reference::conv2d_direct(&x, ci, h, w, &wt, &b, co);
                for v in &mut want_y {
                    *v = v.max(0.0);
                }
                let want_dx = reference::conv2d_input_grad(&dy, co, h, w, &wt, ci);
                let want_dw = reference::conv2d_weight_grad(&x, ci, h, w, &dy, co);
                let (xp, dyp) = (to_padded(&x, ci, h, w), to_padded(&dy, co, h, w));
                // The engine's parameter layout [o][kh][kw][c].
                let mut wp_params = vec![0.0f32; 9 * ci * co];
                for o in 0..co {
                    for c in 0..ci {
                        for kh in 0..3 {
                            for kw in 0..3 {
                                wp_params[((o * 3 + kh) * 3 + kw) * ci + c] =
                                    wt[((o * ci + c) * 3 + kh) * 3 + kw] as f32;
                            }
                        }
                    }
                }
                let b32: Vec<f32> = b.iter().map(|&v| v as f32).collect();
                // Enough for the portable path in both directions (unused by the others).
                let mut scratch = vec![0.0f32; gemm::scratch_len(h, w, ci.max(co), ci.max(co))];
                for (fi, family) in families.iter().enumerate() {
                    let isa = family.isa();
                    let fwd = kernels::select_fwd(ci, co, isa);
                    let (dx, dw) =
                        (kernels::select_fwd(co, ci, isa), kernels::select_dw(ci, co, isa));
                    runs[fi] += [fwd.name, dx.name, dw.name]
                        .iter()
                        .filter(|n| kernel_of(n, *family))
                        .count();
                    let what =
                        format!("{ci}->{co} on {h}x{w}, {}/{}/{}", fwd.name, dx.name, dw.name);
                    // Forward with bias and ReLU; NaN marks outputs never written.
                    let mut wp = vec![0.0; fwd.layout.len(ci, co)];
                    fwd.layout.pack_forward(&wp_params, ci, co, &mut wp);
                    let mut out = vec![f32::NAN; h * w * co];
                    run_fwd(
                        fwd,
                        FwdArgs {
                            input: &xp,
                            weights: &wp,
                            bias: Some(&b32),
                            h,
                            w,
                            ci,
                            co,
                            out: &mut out,
                            offset: 0,
                            col_stride: h * co,
                            pool2x1: None,
                            scratch: &mut scratch,
                        },
                    );
                    let d = max_abs_diff(&from_xmajor(&out, co, h, w), &want_y);
                    assert!(d < 1e-4, "forward {what}: max abs diff {d}");
                    // The same into the interior of a padded image: the border stays intact.
                    let mut img = vec![7.0f32; (w + 2) * (h + 2) * co];
                    run_fwd(
                        fwd,
                        FwdArgs {
                            input: &xp,
                            weights: &wp,
                            bias: Some(&b32),
                            h,
                            w,
                            ci,
                            co,
                            out: &mut img,
                            offset: (h + 3) * co,
                            col_stride: (h + 2) * co,
                            pool2x1: None,
                            scratch: &mut scratch,
                        },
                    );
                    for j in 0..w + 2 {
                        for i in 0..h + 2 {
                            let px = &img[(j * (h + 2) + i) * co..][..co];
                            if j == 0 || i == 0 || j == w + 1 || i == h + 1 {
                                assert!(px.iter().all(|&v| v == 7.0), "border {what}");
                            } else {
                                assert_eq!(px, &out[((j - 1) * h + i - 1) * co..][..co], "{what}");
                            }
                        }
                    }
                    // Fused 2 x 1 pooling = the separate pass over `out`, values and codes.
                    if fwd.pools_2x1 && h >= 2 {
                        let l = ConvShape {
                            cin: ci,
                            cout: co,
                            h,
                            w,
                            ho: h / 2,
                            wo: w,
                            pool: Pool::P2x1,
                            w_off: 0,
                            b_off: 0,
                        };
                        let mut want = vec![7.0f32; l.out_image() * co];
                        let mut want_codes = vec![9u8; l.out_pixels() * co];
                        max_pool(KernelFamily::Portable, &out, &l, &mut want, &mut want_codes);
                        let mut got = vec![7.0f32; l.out_image() * co];
                        let mut codes = vec![9u8; l.out_pixels() * co];
                        run_fwd(
                            fwd,
                            FwdArgs {
                                input: &xp,
                                weights: &wp,
                                bias: Some(&b32),
                                h,
                                w,
                                ci,
                                co,
                                out: &mut got,
                                offset: (l.ho + 3) * co,
                                col_stride: (l.ho + 2) * co,
                                pool2x1: Some(&mut codes),
                                scratch: &mut scratch,
                            },
                        );
                        assert_eq!(got, want, "fused pooling {what}");
                        assert_eq!(codes, want_codes, "fused pooling codes {what}");
                    }
                    // Input gradient: the flipped kernel on the padded output gradient.
                    let mut wd = vec![0.0; dx.layout.len(co, ci)];
                    dx.layout.pack_input_grad(&wp_params, ci, co, &mut wd);
                    let mut gx = vec![f32::NAN; h * w * ci];
                    run_fwd(
                        dx,
                        FwdArgs {
                            input: &dyp,
                            weights: &wd,
                            bias: None,
                            h,
                            w,
                            ci: co,
                            co: ci,
                            out: &mut gx,
                            offset: 0,
                            col_stride: h * ci,
                            pool2x1: None,
                            scratch: &mut scratch,
                        },
                    );
                    let d = max_abs_diff(&from_xmajor(&gx, ci, h, w), &want_dx);
                    assert!(d < 1e-4, "input gradient {what}: max abs diff {d}");
                    // Weight gradient, accumulated onto 1.0.
                    let mut g = vec![1.0f32; 9 * ci * co];
                    let scratch = &mut scratch;
                    run_dw(dw, DwArgs { input: &xp, dz: &dyp, h, w, ci, co, dw: &mut g, scratch });
                    let mut got = vec![0.0; 9 * ci * co];
                    for o in 0..co {
                        for c in 0..ci {
                            for kh in 0..3 {
                                for kw in 0..3 {
                                    got[((o * ci + c) * 3 + kh) * 3 + kw] =
                                        g[((kw * 3 + kh) * ci + c) * co + o] as f64 - 1.0;
                                }
                            }
                        }
                    }
                    let d = max_abs_diff(&got, &want_dw);
                    assert!(d < 1e-4, "weight gradient {what}: max abs diff {d}");
                }
            }
        }
        for (family, n) in families.iter().zip(&runs) {
            println!("{family}: {n} kernel runs of its own checked");
            // A family this CPU supports runs its own kernels wherever they exist.
            if *family != KernelFamily::Portable {
                let k = kernels::select_fwd(16, 16, family.isa());
                assert!(kernel_of(k.name, *family), "{family} selects {} for 16->16", k.name);
                assert!(*n > 0, "no {family} kernel was checked");
            }
        }
    }

    /// A network with every pooling, floors on odd sizes and specialised channel counts.
    fn odd_network() -> (Network, Vec<f32>) {
        let config = NetworkConfig {
            input_height: 13,
            input_width: 7,
            side_inputs: 3,
            conv: vec![
                ConvSpec { out_channels: 8, pool: Pool::P2x1 }, // 13x7 -> 6x7
                ConvSpec { out_channels: 16, pool: Pool::P2x2 }, // -> 3x3
                ConvSpec { out_channels: 32, pool: Pool::None }, // 3x3
                ConvSpec { out_channels: 64, pool: Pool::P2x1 }, // -> 1x3
                ConvSpec { out_channels: 8, pool: Pool::None }, // 1x3
                ConvSpec { out_channels: 16, pool: Pool::None }, // 1x3
            ],
            dense_hidden: vec![6],
            outputs: 2,
            dropout_keep: 0.6,
            output_activation: OutputActivation::Tanh,
        };
        let net = Network::new(config).unwrap();
        let mut p = net.init_params(3);
        let mut seed = 5;
        for t in net.tensors() {
            if t.name.ends_with(".bias") {
                for v in &mut p[t.offset..t.offset + t.len()] {
                    *v = 0.2 * lcg(&mut seed);
                }
            }
        }
        (net, p)
    }

    #[test]
    fn simd_and_portable_networks_match_the_reference_forward_and_each_other() {
        let (net, params) = odd_network();
        let norm = Normalization::standard(net.config(), Default::default());
        let scaling = InputScaling::new(&norm);
        let n = 5;
        let mut seed = 9;
        let grid: Vec<f32> =
            (0..n * net.grid_len()).map(|_| 120.0 * (lcg(&mut seed) + 0.5)).collect();
        let side: Vec<f32> = (0..n * net.side_len()).map(|_| 2.0 * lcg(&mut seed)).collect();
        let d_out: Vec<f32> = (0..n * 2).map(|_| lcg(&mut seed)).collect();
        let mut portable = Workspace::with_kernels(&net, n, KernelChoice::Portable);
        let summary = portable.kernel_summary();
        assert!(!summary.contains("avx"), "{summary}");
        assert_eq!(summary.matches(kernels::PORTABLE_NAME).count(), 3 * 6 - 1, "{summary}");
        let ctx = Some(DropoutCtx { seed: 1, step: 2, first_sample: 0 });
        let yp = forward(&net, &params, &scaling, &grid, &side, n, &mut portable, ctx).to_vec();
        let mut gp = vec![0.0f32; net.param_count()];
        backward(&net, &params, &d_out, n, &mut portable, true, &mut gp);
        for isa in [KernelChoice::Avx2, KernelChoice::Avx512, KernelChoice::Auto] {
            let mut ws = Workspace::with_kernels(&net, n, isa);
            println!("{isa:?}: {}", ws.kernel_summary());
            let y = forward(&net, &params, &scaling, &grid, &side, n, &mut ws, ctx).to_vec();
            let mut g = vec![0.0f32; net.param_count()];
            backward(&net, &params, &d_out, n, &mut ws, true, &mut g);
            let dy = y.iter().zip(&yp).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(dy < 1e-5, "{isa:?}: outputs differ by {dy}");
            for t in net.tensors() {
                let (a, p) = (&g[t.offset..t.offset + t.len()], &gp[t.offset..t.offset + t.len()]);
                let scale = p.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let d = a.iter().zip(p).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(scale > 0.0, "{}: no gradient reaches this tensor", t.name);
                assert!(d <= 1e-4 * scale, "{isa:?} {}: gradients differ by {d} ({scale})", t.name);
            }
        }
        let mut auto = Workspace::new(&net, n);
        // Without dropout against the f64 reference forward, and batch 1 against batch n.
        let model = Model::new(net.clone(), params.clone(), norm, "test").unwrap();
        let r = RefModel::from_bytes(&model.to_bytes(&[], &[])).unwrap();
        let yb = forward(&net, &params, &scaling, &grid, &side, n, &mut auto, None).to_vec();
        let mut one = Workspace::new(&net, 1);
        for s in 0..n {
            let g = &grid[s * net.grid_len()..(s + 1) * net.grid_len()];
            let sd = &side[s * net.side_len()..(s + 1) * net.side_len()];
            let y1 = forward(&net, &params, &scaling, g, sd, 1, &mut one, None);
            let want = r.forward(g, sd);
            for i in 0..2 {
                assert!((y1[i] - yb[s * 2 + i]).abs() < 1e-6, "batch 1 vs batch {n}");
                let phys = model.normalization().denormalize_output(i, y1[i]) as f64;
                let (lo, hi) = model.output_range(i);
                let d = (phys - want[i]).abs() / (hi - lo) as f64;
                assert!(d < 1e-5, "sample {s} output {i}: relative diff {d}");
            }
        }
    }

    #[test]
    fn new_parameters_on_the_same_workspace_are_packed_again() {
        let (net, p1) = odd_network();
        let mut p2 = p1.clone();
        let l = net.conv_layers()[2];
        p2[l.w_off + 5] += 0.25; // one conv weight
        p2[l.b_off] -= 0.1; // one conv bias
        let scaling = InputScaling::identity(net.side_len());
        let n = 2;
        let mut seed = 3;
        let grid: Vec<f32> = (0..n * net.grid_len()).map(|_| lcg(&mut seed) + 0.5).collect();
        let side: Vec<f32> = (0..n * net.side_len()).map(|_| lcg(&mut seed)).collect();
        let d_out = [0.3f32, -0.2, 0.1, 0.4];
        let run = |ws: &mut Workspace, p: &[f32]| {
            let y = forward(&net, p, &scaling, &grid, &side, n, ws, None).to_vec();
            let mut g = vec![0.0f32; net.param_count()];
            backward(&net, p, &d_out, n, ws, false, &mut g);
            (y, g)
        };
        let mut reused = Workspace::new(&net, n);
        let first = run(&mut reused, &p1);
        let changed = run(&mut reused, &p2);
        let fresh = run(&mut Workspace::new(&net, n), &p2);
        assert_ne!(first.0, changed.0, "the changed weights must change the output");
        assert_eq!(changed, fresh, "a reused workspace must give a fresh one's bits");
        assert_eq!(run(&mut reused, &p1), first, "and back");
    }
}
