//! The CNN engine: network configuration, parameter layout, the forward and backward kernels.
//!
//! # Data layout
//! The public (file) convention is PyTorch's: the grid input is NCHW `[N, 1, H, W]` with
//! `H` = 80 beams (port-most first) and `W` = T = 10 scans (oldest first), so sample `s` beam
//! `h` scan `t` is `grid[s * H * W + h * W + t]`. Internally activations are *channels-last*
//! (`[sample][row][col][channel]`), which makes a convolution one GEMM over an im2col matrix
//! whose columns are pixels and where every 3x3 tap of a pixel is one contiguous copy of
//! `C_in` floats. The flatten before the first dense layer is done in PyTorch's C, H, W
//! order, so the dense weights are exactly PyTorch's `fc1.weight`.
//!
//! Internal conv weights are stored `[out][tap][in]` (tap = kh * 3 + kw), a permutation of
//! PyTorch's `[out][in][kh][kw]`; [`crate::model`] converts when reading or writing a file.
//! All parameters live in one flat `Vec<f32>` whose layout is described by [`Network`], so
//! the optimiser, gradient sums and checkpoints are loops over one slice.
//!
//! # Why this shape
//! Convolutions run on small groups of samples so each im2col matrix stays in L2; the dense
//! layers run over a whole chunk of samples as one GEMM, which reads the (largest) dense
//! weight matrix once per chunk instead of once per sample (see `shared/MEASURED.md`).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

use crate::model::Normalization;

/// Number of input channels of the grid (one: the range).
pub const INPUT_CHANNELS: usize = 1;

/// Pixels (GEMM columns) a convolution group aims for: small layers process several samples
/// per GEMM so the matrix product is not dominated by its edges.
const TARGET_GEMM_COLUMNS: usize = 400;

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
}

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
    /// Samples per GEMM group.
    group: usize,
}

impl ConvShape {
    /// im2col rows: 9 * cin.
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
        let mut off = 0;
        let (mut h, mut w, mut cin) = (config.input_height, config.input_width, INPUT_CHANNELS);
        let mut conv = Vec::new();
        for (i, spec) in config.conv.iter().enumerate() {
            zero(spec.out_channels, "conv.out_channels")?;
            let (ph, pw) = spec.pool.window();
            let (ho, wo) = (h / ph, w / pw);
            if ho == 0 || wo == 0 {
                return Err(ConfigError::PoolTooSmall { layer: i + 1, pool: spec.pool, h, w });
            }
            let cout = spec.out_channels;
            let w_off = off;
            off += cout * 9 * cin;
            let b_off = off;
            off += cout;
            let group = TARGET_GEMM_COLUMNS.div_ceil(h * w).max(1);
            conv.push(ConvShape { cin, cout, h, w, ho, wo, pool: spec.pool, w_off, b_off, group });
            (h, w, cin) = (ho, wo, cout);
        }
        let flatten_len = h * w * cin;
        let mut dense = Vec::new();
        let mut din = flatten_len + config.side_inputs;
        for &dout in config.dense_hidden.iter().chain(std::iter::once(&config.outputs)) {
            zero(dout, "dense_hidden")?;
            let w_off = off;
            off += dout * din;
            let b_off = off;
            off += dout;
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
    /// Samples that run through all conv layers together (the largest GEMM group).
    fn super_group(&self) -> usize {
        self.conv.iter().map(|l| l.group).max().unwrap_or(1)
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
    /// products (as many as the forward), the input-gradient products (all but the first
    /// conv layer) and the im2col-recomputing backward (no extra products).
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

/// Buffers of one thread for chunks of up to `capacity` samples. Every buffer is allocated
/// here; forward and backward allocate nothing.
#[derive(Debug)]
pub struct Workspace {
    capacity: usize,
    /// Normalised grid, channels-last (`[s][h][w]`, one channel).
    x0: Vec<f32>,
    /// Per conv layer: ReLU output before pooling, only for pooled layers.
    conv_r: Vec<Vec<f32>>,
    /// Per conv layer: output after ReLU and pooling, channels-last.
    conv_a: Vec<Vec<f32>>,
    /// im2col matrix (reused as dcol in backward).
    col: Vec<f32>,
    /// Dense input: flattened features (C, H, W order) + normalised side, column per sample.
    dense_in: Vec<f32>,
    /// Per dense layer: post-activation output (post-dropout for hidden layers).
    dense_out: Vec<Vec<f32>>,
    /// Backward: per dense layer, gradient w.r.t. its pre-activation.
    dense_dz: Vec<Vec<f32>>,
    /// Backward: gradient w.r.t. the dense input.
    dense_dx: Vec<f32>,
    /// Backward: per conv layer, gradient w.r.t. its (pooled) output.
    conv_da: Vec<Vec<f32>>,
    /// Backward: gradient w.r.t. one group's pre-activation.
    dz: Vec<f32>,
}

impl Workspace {
    /// Buffers for `net` and chunks of up to `capacity` samples (1 for the runtime path).
    /// Runs one warm-up forward pass so faer's per-thread packing memory is reserved now.
    pub fn new(net: &Network, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let n = capacity;
        let mut col = 0;
        let mut conv_r = Vec::new();
        let mut conv_a = Vec::new();
        let mut conv_da = Vec::new();
        let mut dz = 0;
        for l in &net.conv {
            let g = l.group.min(n);
            col = col.max(l.k() * g * l.pixels());
            dz = dz.max(g * l.pixels() * l.cout);
            conv_r.push(if l.pool == Pool::None {
                Vec::new()
            } else {
                vec![0.0; n * l.pixels() * l.cout]
            });
            conv_a.push(vec![0.0; n * l.out_pixels() * l.cout]);
            conv_da.push(vec![0.0; n * l.out_pixels() * l.cout]);
        }
        let din0 = net.dense[0].din;
        let mut ws = Self {
            capacity,
            x0: vec![0.0; n * net.grid_len()],
            conv_r,
            conv_a,
            col: vec![0.0; col],
            dense_in: vec![0.0; n * din0],
            dense_out: net.dense.iter().map(|l| vec![0.0; n * l.dout]).collect(),
            dense_dz: net.dense.iter().map(|l| vec![0.0; n * l.dout]).collect(),
            dense_dx: vec![0.0; n * din0],
            conv_da,
            dz: vec![0.0; dz],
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

/// Copies `N` floats (compile-time length: inlined vector moves instead of a `memcpy` call).
#[inline(always)]
fn copy_n<const N: usize>(d: &mut [f32], s: &[f32]) {
    let d: &mut [f32; N] = (&mut d[..N]).try_into().expect("length N");
    let s: &[f32; N] = s[..N].try_into().expect("length N");
    *d = *s;
}

/// Adds `N` floats of `s` into `d`.
#[inline(always)]
fn add_n<const N: usize>(d: &mut [f32], s: &[f32]) {
    let d: &mut [f32; N] = (&mut d[..N]).try_into().expect("length N");
    let s: &[f32; N] = s[..N].try_into().expect("length N");
    for i in 0..N {
        d[i] += s[i];
    }
}

#[inline(always)]
fn copy_dyn(d: &mut [f32], s: &[f32], len: usize) {
    d[..len].copy_from_slice(&s[..len]);
}

#[inline(always)]
fn add_dyn(d: &mut [f32], s: &[f32], len: usize) {
    for (a, b) in d[..len].iter_mut().zip(&s[..len]) {
        *a += b;
    }
}

/// im2col for `n` samples of a channels-last `[s][h][w][cin]` activation: column
/// `(s, y, x)` holds the 3x3 neighbourhood, row `tap * cin + c` with `tap = dy * 3 + dx`,
/// zeros outside the image (same padding). Specialised for the usual channel counts so the
/// per-tap copies are inlined.
#[inline(never)]
fn im2col(a: &[f32], n: usize, h: usize, w: usize, cin: usize, col: &mut [f32]) {
    macro_rules! go {
        ($c:literal) => {
            im2col_impl(a, n, h, w, $c, col, copy_n::<{ 3 * $c }>, copy_n::<$c>)
        };
    }
    match cin {
        1 => go!(1),
        4 => go!(4),
        8 => go!(8),
        16 => go!(16),
        32 => go!(32),
        64 => go!(64),
        _ => im2col_impl(
            a,
            n,
            h,
            w,
            cin,
            col,
            |d, s| copy_dyn(d, s, 3 * cin),
            |d, s| copy_dyn(d, s, cin),
        ),
    }
}

#[inline(always)]
fn im2col_impl(
    a: &[f32],
    n: usize,
    h: usize,
    w: usize,
    cin: usize,
    col: &mut [f32],
    copy_row: impl Fn(&mut [f32], &[f32]),
    copy_px: impl Fn(&mut [f32], &[f32]),
) {
    let k = 9 * cin;
    let row = 3 * cin;
    for s in 0..n {
        let img = &a[s * h * w * cin..(s + 1) * h * w * cin];
        for y in 0..h {
            for x in 0..w {
                let dst = &mut col[((s * h + y) * w + x) * k..][..k];
                for dy in 0..3 {
                    let d = &mut dst[dy * row..(dy + 1) * row];
                    let sy = y + dy;
                    if sy == 0 || sy > h {
                        d.fill(0.0);
                        continue;
                    }
                    let sy = sy - 1;
                    if x >= 1 && x + 1 < w {
                        copy_row(d, &img[(sy * w + x - 1) * cin..]);
                    } else {
                        for dx in 0..3 {
                            let sx = x + dx;
                            let dd = &mut d[dx * cin..(dx + 1) * cin];
                            if sx == 0 || sx > w {
                                dd.fill(0.0);
                            } else {
                                copy_px(dd, &img[(sy * w + sx - 1) * cin..]);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Adjoint of [`im2col`]: scatter-adds the columns back into `da` (`[s][h][w][cin]`).
#[inline(never)]
fn col2im_add(col: &[f32], n: usize, h: usize, w: usize, cin: usize, da: &mut [f32]) {
    macro_rules! go {
        ($c:literal) => {
            col2im_impl(col, n, h, w, $c, da, add_n::<{ 3 * $c }>, add_n::<$c>)
        };
    }
    match cin {
        1 => go!(1),
        4 => go!(4),
        8 => go!(8),
        16 => go!(16),
        32 => go!(32),
        64 => go!(64),
        _ => col2im_impl(
            col,
            n,
            h,
            w,
            cin,
            da,
            |d, s| add_dyn(d, s, 3 * cin),
            |d, s| add_dyn(d, s, cin),
        ),
    }
}

#[inline(always)]
fn col2im_impl(
    col: &[f32],
    n: usize,
    h: usize,
    w: usize,
    cin: usize,
    da: &mut [f32],
    add_row: impl Fn(&mut [f32], &[f32]),
    add_px: impl Fn(&mut [f32], &[f32]),
) {
    let k = 9 * cin;
    let row = 3 * cin;
    for s in 0..n {
        let img = &mut da[s * h * w * cin..(s + 1) * h * w * cin];
        for y in 0..h {
            for x in 0..w {
                let src = &col[((s * h + y) * w + x) * k..][..k];
                for dy in 0..3 {
                    let sy = y + dy;
                    if sy == 0 || sy > h {
                        continue;
                    }
                    let sy = sy - 1;
                    let srow = &src[dy * row..(dy + 1) * row];
                    if x >= 1 && x + 1 < w {
                        add_row(&mut img[(sy * w + x - 1) * cin..], srow);
                    } else {
                        for dx in 0..3 {
                            let sx = x + dx;
                            if sx == 0 || sx > w {
                                continue;
                            }
                            add_px(&mut img[(sy * w + sx - 1) * cin..], &srow[dx * cin..]);
                        }
                    }
                }
            }
        }
    }
}

/// In place `z = relu(z + b)` over `pixels` channels-last pixels.
#[inline]
fn bias_relu(z: &mut [f32], b: &[f32], pixels: usize) {
    let c = b.len();
    for px in z[..pixels * c].chunks_exact_mut(c) {
        for (v, &bb) in px.iter_mut().zip(b) {
            *v = (*v + bb).max(0.0);
        }
    }
}

/// Fused bias + ReLU + max pool for `n` samples: `r = relu(z + b)` in place, `a = pool(r)`.
#[inline(never)]
fn bias_relu_pool(r: &mut [f32], b: &[f32], l: &ConvShape, n: usize, a: &mut [f32]) {
    let c = l.cout;
    let (ph, pw) = l.pool.window();
    bias_relu(r, b, n * l.pixels());
    for s in 0..n {
        let rs = &r[s * l.pixels() * c..(s + 1) * l.pixels() * c];
        let as_ = &mut a[s * l.out_pixels() * c..(s + 1) * l.out_pixels() * c];
        for oy in 0..l.ho {
            for ox in 0..l.wo {
                let q = (oy * l.wo + ox) * c;
                let dst = &mut as_[q..q + c];
                let p0 = ((oy * ph) * l.w + ox * pw) * c;
                let p1 = p0 + l.w * c; // next row (beam)
                let (r0, r1) = (&rs[p0..p0 + c], &rs[p1..p1 + c]);
                if pw == 2 {
                    let (r2, r3) = (&rs[p0 + c..p0 + 2 * c], &rs[p1 + c..p1 + 2 * c]);
                    for k in 0..c {
                        dst[k] = r0[k].max(r2[k]).max(r1[k].max(r3[k]));
                    }
                } else {
                    for k in 0..c {
                        dst[k] = r0[k].max(r1[k]);
                    }
                }
            }
        }
    }
}

/// Backward of pool + ReLU for `n` samples: routes `da` to the first maximum of each window
/// (window order: (0,0), (0,1), (1,0), (1,1)); nothing where the output is 0 (the ReLU's
/// subgradient at 0 is 0).
#[inline(never)]
fn pool_relu_backward(r: &[f32], a: &[f32], da: &[f32], l: &ConvShape, n: usize, dz: &mut [f32]) {
    let c = l.cout;
    let (ph, pw) = l.pool.window();
    if l.pool == Pool::None {
        for ((d, &g), &v) in dz[..n * l.pixels() * c].iter_mut().zip(da).zip(a) {
            *d = if v > 0.0 { g } else { 0.0 };
        }
        return;
    }
    if l.ho * ph != l.h || l.wo * pw != l.w {
        dz[..n * l.pixels() * c].fill(0.0); // floor: uncovered rows/columns get no gradient
    }
    // Branch-free (bit masks): which window element is the maximum is data-dependent and
    // unpredictable, and a branch per element cost more than the whole layer's GEMM.
    #[inline(always)]
    fn route(m: f32, v: f32, g: &mut u32) -> f32 {
        let mask = 0u32.wrapping_sub((v == m) as u32);
        let out = f32::from_bits(*g & mask);
        *g &= !mask;
        out
    }
    #[inline(always)]
    fn active(m: f32, g: f32) -> u32 {
        g.to_bits() & 0u32.wrapping_sub((m > 0.0) as u32)
    }
    for s in 0..n {
        let rs = &r[s * l.pixels() * c..(s + 1) * l.pixels() * c];
        let as_ = &a[s * l.out_pixels() * c..(s + 1) * l.out_pixels() * c];
        let das = &da[s * l.out_pixels() * c..(s + 1) * l.out_pixels() * c];
        let dzs = &mut dz[s * l.pixels() * c..(s + 1) * l.pixels() * c];
        for oy in 0..l.ho {
            for ox in 0..l.wo {
                let q = (oy * l.wo + ox) * c;
                let (m, g) = (&as_[q..q + c], &das[q..q + c]);
                let p0 = ((oy * ph) * l.w + ox * pw) * c;
                let p1 = p0 + l.w * c;
                let (top, bottom) = dzs.split_at_mut(p1);
                if pw == 2 {
                    let (d0, d2) = top[p0..p0 + 2 * c].split_at_mut(c);
                    let (d1, d3) = bottom[..2 * c].split_at_mut(c);
                    let (r0, r2) = (&rs[p0..p0 + c], &rs[p0 + c..p0 + 2 * c]);
                    let (r1, r3) = (&rs[p1..p1 + c], &rs[p1 + c..p1 + 2 * c]);
                    for k in 0..c {
                        let mut gk = active(m[k], g[k]);
                        d0[k] = route(m[k], r0[k], &mut gk);
                        d2[k] = route(m[k], r2[k], &mut gk);
                        d1[k] = route(m[k], r1[k], &mut gk);
                        d3[k] = route(m[k], r3[k], &mut gk);
                    }
                } else {
                    let (d0, d1) = (&mut top[p0..p0 + c], &mut bottom[..c]);
                    let (r0, r1) = (&rs[p0..p0 + c], &rs[p1..p1 + c]);
                    for k in 0..c {
                        let mut gk = active(m[k], g[k]);
                        d0[k] = route(m[k], r0[k], &mut gk);
                        d1[k] = route(m[k], r1[k], &mut gk);
                    }
                }
            }
        }
    }
}

/// Whether [`conv_cin1`] has a kernel for `cout` output channels on this CPU.
fn conv_cin1_supported(cout: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        matches!(cout, 8 | 16)
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = cout;
        false
    }
}

/// Direct 3x3 convolution of a one-channel input (the first layer), zero-padded by
/// [`pad_cin1`], into `z` (`[s][y][x][cout]`, no bias): no im2col, a pixel's output channels
/// accumulate in registers. Only called when [`conv_cin1_supported`] says so.
fn conv_cin1(a: &[f32], n: usize, h: usize, w: usize, wt: &[f32], cout: usize, z: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `conv_cin1_supported` checked at run time that this CPU has AVX2 and FMA; the
    // callee only differs from portable code in the instructions the compiler may emit.
    unsafe {
        match cout {
            8 => conv_cin1_avx2::<8>(a, n, h, w, wt, z),
            16 => conv_cin1_avx2::<16>(a, n, h, w, wt, z),
            _ => unreachable!("conv_cin1_supported admits only 8 and 16 channels"),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (a, n, h, w, wt, cout, z);
        unreachable!("conv_cin1_supported is false off x86_64");
    }
}

/// Copies `n` one-channel `h x w` images into `pad` with a zero border of one pixel.
fn pad_cin1(a: &[f32], n: usize, h: usize, w: usize, pad: &mut [f32]) {
    let (hp, wp) = (h + 2, w + 2);
    pad[..n * hp * wp].fill(0.0);
    for s in 0..n {
        for y in 0..h {
            let src = &a[(s * h + y) * w..(s * h + y + 1) * w];
            pad[(s * hp + y + 1) * wp + 1..(s * hp + y + 1) * wp + 1 + w].copy_from_slice(src);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn conv_cin1_avx2<const C: usize>(
    pad: &[f32],
    n: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    z: &mut [f32],
) {
    use std::arch::x86_64::{
        __m256, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_setzero_ps,
        _mm256_storeu_ps,
    };
    const { assert!(C.is_multiple_of(8) && C <= 16) };
    let nv = C / 8;
    // Weights as [tap][vector of 8 output channels].
    let mut wv = [[_mm256_setzero_ps(); 2]; 9];
    let mut tmp = [0.0f32; 16];
    for (tap, row) in wv.iter_mut().enumerate() {
        for o in 0..C {
            tmp[o] = wt[o * 9 + tap];
        }
        for v in 0..nv {
            // SAFETY: `tmp` has 16 floats and 8 * v + 8 <= C <= 16.
            row[v] = unsafe { _mm256_loadu_ps(tmp.as_ptr().add(8 * v)) };
        }
    }
    let (hp, wp) = (h + 2, w + 2);
    let img_all = &pad[..n * hp * wp];
    let z = &mut z[..n * h * w * C];
    for s in 0..n {
        let img = &img_all[s * hp * wp..(s + 1) * hp * wp];
        for y in 0..h {
            let rows = [
                &img[y * wp..(y + 1) * wp],
                &img[(y + 1) * wp..(y + 2) * wp],
                &img[(y + 2) * wp..(y + 3) * wp],
            ];
            let zrow = &mut z[(s * h + y) * w * C..(s * h + y + 1) * w * C];
            for x in 0..w {
                let mut acc: [__m256; 2] = [_mm256_setzero_ps(); 2];
                for dy in 0..3 {
                    let r = &rows[dy][x..x + 3];
                    for dx in 0..3 {
                        let xv = _mm256_set1_ps(r[dx]);
                        for v in 0..nv {
                            acc[v] = _mm256_fmadd_ps(xv, wv[dy * 3 + dx][v], acc[v]);
                        }
                    }
                }
                let dst = &mut zrow[x * C..(x + 1) * C];
                for v in 0..nv {
                    // SAFETY: `dst` has C floats and 8 * v + 8 <= C.
                    unsafe { _mm256_storeu_ps(dst.as_mut_ptr().add(8 * v), acc[v]) };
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
    assert!(n <= ws.capacity, "chunk of {n} samples exceeds workspace capacity {}", ws.capacity);
    let gl = net.grid_len();
    let sl = net.side_len();
    for (d, &x) in ws.x0[..n * gl].iter_mut().zip(&grid[..n * gl]) {
        *d = (x - scaling.grid_offset) * scaling.grid_scale;
    }
    // Convolutions, depth-first over super-groups of samples (all layers of a few samples
    // while their activations are in L2), each layer in GEMM groups of `l.group` samples.
    let sg = net.super_group();
    let mut base = 0;
    while base < n {
        let end = (base + sg).min(n);
        for (li, l) in net.conv.iter().enumerate() {
            let (prev, rest) = ws.conv_a.split_at_mut(li);
            let input: &[f32] = if li == 0 { &ws.x0 } else { &prev[li - 1] };
            let out = &mut rest[0];
            let wt = &params[l.w_off..l.w_off + l.cout * l.k()];
            let b = &params[l.b_off..l.b_off + l.cout];
            let mut s0 = base;
            while s0 < end {
                let g = l.group.min(end - s0);
                let in_g = &input[s0 * l.pixels() * l.cin..(s0 + g) * l.pixels() * l.cin];
                let direct = l.cin == 1 && conv_cin1_supported(l.cout);
                if direct {
                    pad_cin1(in_g, g, l.h, l.w, &mut ws.col);
                } else {
                    im2col(in_g, g, l.h, l.w, l.cin, &mut ws.col);
                }
                let cols = g * l.pixels();
                let gemm = |z: &mut [f32], col: &[f32]| {
                    if direct {
                        conv_cin1(col, g, l.h, l.w, wt, l.cout, z);
                        return;
                    }
                    matmul(
                        cm_mut(z, l.cout, cols),
                        Accum::Replace,
                        cm(wt, l.k(), l.cout).transpose(),
                        cm(col, l.k(), cols),
                        1.0f32,
                        Par::Seq,
                    )
                };
                if l.pool == Pool::None {
                    let z = &mut out[s0 * l.pixels() * l.cout..];
                    gemm(z, &ws.col);
                    bias_relu(z, b, cols);
                } else {
                    let z = &mut ws.conv_r[li][s0 * l.pixels() * l.cout..];
                    gemm(z, &ws.col);
                    bias_relu_pool(z, b, l, g, &mut out[s0 * l.out_pixels() * l.cout..]);
                }
                s0 += g;
            }
        }
        base = end;
    }
    // Flatten (C, H, W order) + side.
    let last = net.conv.last().expect("validated: >= 1 conv layer");
    let a = &ws.conv_a[net.conv.len() - 1];
    let (fp, fc) = (last.out_pixels(), last.cout);
    let din0 = net.dense[0].din;
    for s in 0..n {
        let dst = &mut ws.dense_in[s * din0..(s + 1) * din0];
        let src = &a[s * fp * fc..(s + 1) * fp * fc];
        for p in 0..fp {
            for ch in 0..fc {
                dst[ch * fp + p] = src[p * fc + ch];
            }
        }
        let sd = &side[s * sl..(s + 1) * sl];
        for i in 0..sl {
            dst[net.flatten_len + i] = (sd[i] - scaling.side_offset[i]) * scaling.side_scale[i];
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
        matmul(
            cm_mut(y, l.dout, n),
            Accum::Replace,
            cm(wt, l.din, l.dout).transpose(),
            cm(x, l.din, n),
            1.0f32,
            Par::Seq,
        );
        if j + 1 < nd {
            bias_relu(y, b, n);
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
    // Unflatten into the last conv layer's output gradient.
    let nc = net.conv.len();
    let last = &net.conv[nc - 1];
    let (fp, fc) = (last.out_pixels(), last.cout);
    let din0 = net.dense[0].din;
    for s in 0..n {
        let src = &ws.dense_dx[s * din0..];
        let dst = &mut ws.conv_da[nc - 1][s * fp * fc..(s + 1) * fp * fc];
        for p in 0..fp {
            for ch in 0..fc {
                dst[p * fc + ch] = src[ch * fp + p];
            }
        }
    }
    // Convolutions, last to first, depth-first over the same super-groups as the forward.
    let sg = net.super_group();
    let mut base = 0;
    while base < n {
        let end = (base + sg).min(n);
        for li in (0..nc).rev() {
            let l = &net.conv[li];
            let wt = &params[l.w_off..l.w_off + l.cout * l.k()];
            if li > 0 {
                ws.conv_da[li - 1][base * l.pixels() * l.cin..end * l.pixels() * l.cin].fill(0.0);
            }
            let mut s0 = base;
            while s0 < end {
                let g = l.group.min(end - s0);
                let cols = g * l.pixels();
                let a = &ws.conv_a[li][s0 * l.out_pixels() * l.cout..];
                let r: &[f32] = if l.pool == Pool::None {
                    a
                } else {
                    &ws.conv_r[li][s0 * l.pixels() * l.cout..]
                };
                let da = &ws.conv_da[li][s0 * l.out_pixels() * l.cout..];
                pool_relu_backward(r, a, da, l, g, &mut ws.dz);
                let gb = &mut grad[l.b_off..l.b_off + l.cout];
                for px in ws.dz[..cols * l.cout].chunks_exact(l.cout) {
                    for (g, &v) in gb.iter_mut().zip(px) {
                        *g += v;
                    }
                }
                let input: &[f32] = if li == 0 { &ws.x0 } else { &ws.conv_a[li - 1] };
                let in_g = &input[s0 * l.pixels() * l.cin..(s0 + g) * l.pixels() * l.cin];
                im2col(in_g, g, l.h, l.w, l.cin, &mut ws.col);
                // dW (cout x k) += dz (cout x cols) * col^T (cols x k)
                matmul(
                    cm_mut(&mut grad[l.w_off..l.w_off + l.cout * l.k()], l.k(), l.cout)
                        .transpose_mut(),
                    Accum::Add,
                    cm(&ws.dz, l.cout, cols),
                    cm(&ws.col, l.k(), cols).transpose(),
                    1.0f32,
                    Par::Seq,
                );
                if li > 0 {
                    // dcol (k x cols) = W^T (k x cout) * dz
                    matmul(
                        cm_mut(&mut ws.col, l.k(), cols),
                        Accum::Replace,
                        cm(wt, l.k(), l.cout),
                        cm(&ws.dz, l.cout, cols),
                        1.0f32,
                        Par::Seq,
                    );
                    let da_prev = &mut ws.conv_da[li - 1][s0 * l.pixels() * l.cin..];
                    col2im_add(&ws.col, g, l.h, l.w, l.cin, da_prev);
                }
                s0 += g;
            }
        }
        base = end;
    }
}

/// Splits `0..n` into `parts` contiguous ranges of nearly equal size (the first ones larger).
pub fn split_ranges(n: usize, parts: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let parts = parts.max(1);
    (0..parts).map(move |i| (i * n / parts)..((i + 1) * n / parts))
}

/// Forward of `n` samples on the calling thread through `ws` in chunks of its capacity;
/// normalised outputs into `out` (`outputs` per sample).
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
        let y = forward(
            net,
            params,
            scaling,
            &grid[s0 * gl..(s0 + c) * gl],
            &side[s0 * sl..(s0 + c) * sl],
            c,
            ws,
            None,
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
