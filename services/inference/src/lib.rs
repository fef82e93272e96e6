//! The CNN engine on faer (forward, backward, Adam), the model file, the policy input assembly
//! and the classical policies of the UUV obstacle-avoidance runtime.
//!
//! - [`engine`]: network configuration, parameter layout, forward/backward kernels
//!   (im2col + faer GEMM, channels-last activations), batch-1 and batched paths;
//! - [`train`]: MSE loss, Adam, the multi-threaded [`train::Trainer`] and its checkpoints;
//! - [`model`]: [`model::Model`] (architecture + weights + Min-Max normalisation) and its
//!   PyTorch-compatible safetensors file (`docs/model-format.md`);
//! - [`policy_input`]: the fixed-size history of scans and outputs the network reads;
//! - [`policy`]: the [`policy::Policy`] trait, the CNN policy and classical policies;
//! - [`reference`]: naive NCHW implementations used as test oracles.
//!
//! ```
//! use uuv_inference::{Model, NetworkConfig};
//! let model = Model::random(NetworkConfig::default(), 7).unwrap(); // or Model::load(path)
//! let mut ws = model.workspace(); // batch-1 buffers: decide() allocates nothing after this
//! let grid = [120.0f32; 80 * 10]; // [beam][scan], oldest scan first, metres
//! let mut side = [0.0f32; 22]; // bearing, distance, 10 x (yaw_delta, speed)
//! side[1] = 500.0;
//! let mut cmd = [0.0f32; 2];
//! model.forward(&mut ws, &grid, &side, &mut cmd);
//! let (lo, hi) = model.output_range(0);
//! assert!(cmd[0] >= lo && cmd[0] <= hi); // tanh output: always within the command limits
//! ```
#![warn(missing_docs)]

pub mod engine;
pub mod model;
pub mod policy;
pub mod policy_input;
pub mod prediction;
pub mod reference;
pub mod train;

pub use engine::{NetworkConfig, enable_flush_denormals};
pub use model::{DEFAULT_MODEL_PATH, Model, ModelError, default_model_path};
pub use train::{TrainOptions, Trainer};
