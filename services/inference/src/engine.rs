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

#[macro_use]
mod macros;

mod backward;
mod conv;
mod cpu;
mod forward;
mod gemm;
mod kernels;
mod network;
mod normalization;
mod select;
mod winograd;
mod workspace;

pub use backward::backward;
pub use cpu::{enable_flush_denormals, flush_denormals_enabled};
pub use forward::{
    DropoutCtx, conv_forward, conv_layer_forward, dense_weights_f16, forward, forward_batch,
    forward_chunks, forward_dense_f16, split_ranges,
};
pub use network::{
    ConfigError, ConvShape, ConvSpec, DEFAULT_CHUNK, DenseShape, INPUT_CHANNELS, MAX_ACTIVATION,
    MAX_PARAMS, Network, NetworkConfig, OutputActivation, Pool, TensorSpec,
};
pub use normalization::{CommandLimits, InputScaling, Normalization};
pub use select::{
    CONV_ENV, ConvAlgo, ConvEnvError, DENSE_ENV, DenseEnvError, DenseStorage, KERNELS_ENV,
    KernelChoice, KernelEnvError, KernelFamily, KernelSelection, KernelSource, parse_conv_env,
    parse_dense_env, parse_kernel_env, process_conv, process_dense, process_kernels,
};
pub use workspace::Workspace;

#[cfg(test)]
mod tests;
