//! Training: MSE loss in normalised output space (or, for a Q-network, the Huber loss of the
//! one output per sample that was acted on: [`Trainer::train_step_selected`]),
//! bias-corrected Adam, mini-batches split across a fixed pool of threads, checkpoints.
//!
//! Each thread takes a contiguous part of the batch, runs forward + backward in chunks of
//! [`TrainOptions::chunk`] samples with its own workspace and gradient buffer; the buffers
//! are then summed in thread order and Adam applied, each thread on its own contiguous range
//! of parameters. With the same seed, data and thread count, training is bit-for-bit
//! reproducible (dropout masks are a hash of the seed, the step and the sample's index in the
//! batch, so they do not depend on the split either).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::engine::{
    self, ConfigError, DropoutCtx, InputScaling, KernelChoice, Network, NetworkConfig, Workspace,
};
use crate::model::{self, Model, ModelError, Normalization, OPTIMIZER_PREFIX};
use crate::prediction::InputLayout;

/// Optimiser and parallelism settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainOptions {
    /// Adam step size.
    pub learning_rate: f32,
    /// Adam first-moment decay.
    pub beta1: f32,
    /// Adam second-moment decay.
    pub beta2: f32,
    /// Adam denominator epsilon.
    pub epsilon: f32,
    /// Worker threads (the batch is split into this many parts).
    pub threads: usize,
    /// Samples per forward/backward chunk of a thread.
    pub chunk: usize,
    /// Convolution kernels of the worker threads (`auto`: the fastest this CPU has).
    pub kernels: KernelChoice,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            learning_rate: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            threads: 2,
            chunk: engine::DEFAULT_CHUNK,
            kernels: KernelChoice::Auto,
        }
    }
}

/// A training call got unusable input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrainError {
    /// A data slice does not hold `batch` samples.
    #[error("`{field}` holds {found} values, a batch of {batch} needs {expected}")]
    BatchSize {
        /// Which argument (`grid`, `side`, `y`).
        field: &'static str,
        /// Batch size.
        batch: usize,
        /// Values needed.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// Empty batch.
    #[error("empty batch")]
    Empty,
    /// The loss became NaN or infinite (diverged, or NaN in the data).
    #[error("loss is not finite at step {step} (NaN in the data or diverged training)")]
    NonFiniteLoss {
        /// Optimiser step.
        step: u64,
    },
    /// The architecture is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The normalisation does not fit the architecture.
    #[error("normalisation does not fit the architecture: {0}")]
    Normalization(String),
    /// The input layout is invalid or does not fit the architecture.
    #[error("input layout: {0}")]
    Inputs(String),
    /// A selected output index is not an output of the network.
    #[error("sample {sample} selects output {index}, the network has {outputs}")]
    OutputIndex {
        /// Sample in the batch.
        sample: usize,
        /// Output selected.
        index: usize,
        /// Outputs of the network.
        outputs: usize,
    },
}

/// What the loss compares the network's (normalised) outputs with.
#[derive(Clone, Copy, Debug)]
enum Targets<'a> {
    /// Every output of every sample (`[batch, outputs]`): mean squared error.
    All(&'a [f32]),
    /// One output per sample, `index[s]`, against `y[s]`; every other output gets no
    /// gradient. Huber loss with threshold `delta` (quadratic within `delta`, linear beyond;
    /// `f32::INFINITY` = half the squared error), averaged over the samples.
    Selected { index: &'a [usize], y: &'a [f32], delta: f32 },
}

/// Trains a [`Network`] with Adam. See the module docs.
#[derive(Debug)]
pub struct Trainer {
    network: Network,
    normalization: Normalization,
    scaling: InputScaling,
    options: TrainOptions,
    seed: u64,
    params: Vec<f32>,
    adam_m: Vec<f32>,
    adam_v: Vec<f32>,
    step: u64,
    workers: Vec<Workspace>,
    grads: Vec<Vec<f32>>,
    pool: rayon::ThreadPool,
    /// The inputs the trained model reads (kept through checkpoints).
    inputs: InputLayout,
}

impl Trainer {
    /// A fresh trainer: seeded He initialisation, zero Adam moments, step 0.
    pub fn new(
        config: NetworkConfig,
        normalization: Normalization,
        options: TrainOptions,
        seed: u64,
    ) -> Result<Self, TrainError> {
        let network = Network::new(config)?;
        let params = network.init_params(seed);
        Self::assemble(network, params, normalization, options, seed, None)
    }

    /// Continues from a model's weights (fresh Adam state, step 0).
    pub fn from_model(model: &Model, options: TrainOptions, seed: u64) -> Result<Self, TrainError> {
        let t = Self::assemble(
            model.network().clone(),
            model.params().to_vec(),
            model.normalization().clone(),
            options,
            seed,
            None,
        )?;
        t.with_inputs(model.inputs().clone())
    }

    /// The same trainer for a model reading `layout` (the paper's input by default); the
    /// network's grid must fit it.
    pub fn with_inputs(mut self, layout: InputLayout) -> Result<Self, TrainError> {
        model::check_inputs(&self.network, &layout).map_err(TrainError::Inputs)?;
        self.inputs = layout;
        Ok(self)
    }

    /// The inputs the trained model reads.
    pub fn inputs(&self) -> &InputLayout {
        &self.inputs
    }

    fn assemble(
        network: Network,
        params: Vec<f32>,
        normalization: Normalization,
        options: TrainOptions,
        seed: u64,
        adam: Option<(Vec<f32>, Vec<f32>, u64)>,
    ) -> Result<Self, TrainError> {
        // Validate the normalisation through Model::new.
        let probe = Model::new(network.clone(), params, normalization.clone(), "")
            .map_err(|e| TrainError::Normalization(e.to_string()))?;
        let params = probe.params().to_vec();
        let threads = options.threads.max(1);
        let chunk = options.chunk.max(1);
        let kernels = options.kernels;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("uuv-train-{i}"))
            .start_handler(|_| engine::enable_flush_denormals())
            .build()
            .expect("spawning training threads");
        let net = &network;
        let workers: Vec<Workspace> =
            pool.broadcast(|_| Workspace::with_kernels(net, chunk, kernels));
        let n = network.param_count();
        let (adam_m, adam_v, step) = adam.unwrap_or_else(|| (vec![0.0; n], vec![0.0; n], 0));
        Ok(Self {
            scaling: InputScaling::new(&normalization),
            grads: vec![vec![0.0; n]; threads],
            network,
            normalization,
            options: TrainOptions { threads, chunk, ..options },
            seed,
            params,
            adam_m,
            adam_v,
            step,
            workers,
            pool,
            inputs: InputLayout::standard(),
        })
    }

    /// The architecture.
    pub fn network(&self) -> &Network {
        &self.network
    }
    /// Current flat parameters (internal layout).
    pub fn params(&self) -> &[f32] {
        &self.params
    }
    /// The normalisation used for inputs and targets.
    pub fn normalization(&self) -> &Normalization {
        &self.normalization
    }
    /// Optimiser steps taken.
    pub fn step(&self) -> u64 {
        self.step
    }
    /// The options.
    pub fn options(&self) -> &TrainOptions {
        &self.options
    }
    /// Changes the Adam step size (for schedules).
    pub fn set_learning_rate(&mut self, lr: f32) {
        self.options.learning_rate = lr;
    }

    fn check(
        &self,
        grid: &[f32],
        side: &[f32],
        y: Option<&[f32]>,
        batch: usize,
    ) -> Result<(), TrainError> {
        if batch == 0 {
            return Err(TrainError::Empty);
        }
        let n = &self.network;
        let chk = |field, have: usize, per: usize| {
            if have != batch * per {
                Err(TrainError::BatchSize { field, batch, expected: batch * per, found: have })
            } else {
                Ok(())
            }
        };
        chk("grid", grid.len(), n.grid_len())?;
        chk("side", side.len(), n.side_len())?;
        if let Some(y) = y {
            chk("y", y.len(), n.outputs())?;
        }
        Ok(())
    }

    /// One optimiser step on a mini-batch of raw (physical-unit) data: `grid` NCHW
    /// `[batch, 1, H, W]`, `side` `[batch, side_len]`, `y` `[batch, outputs]`. Returns the
    /// batch's MSE in normalised output space (before the update, with dropout).
    pub fn train_step(
        &mut self,
        grid: &[f32],
        side: &[f32],
        y: &[f32],
        batch: usize,
    ) -> Result<f32, TrainError> {
        self.check(grid, side, Some(y), batch)?;
        self.step_on(grid, side, Targets::All(y), batch)
    }

    /// One optimiser step that fits only output `index[s]` of sample `s` to `y[s]` (raw
    /// units; the other outputs get no gradient): the TD update of a Q-network on the
    /// action taken. Huber loss with threshold `huber_delta` in normalised output space
    /// (`f32::INFINITY`: half the squared error), averaged over the batch; returns it
    /// (before the update).
    pub fn train_step_selected(
        &mut self,
        grid: &[f32],
        side: &[f32],
        index: &[usize],
        y: &[f32],
        huber_delta: f32,
    ) -> Result<f32, TrainError> {
        let batch = index.len();
        self.check(grid, side, None, batch)?;
        if y.len() != batch {
            return Err(TrainError::BatchSize {
                field: "y",
                batch,
                expected: batch,
                found: y.len(),
            });
        }
        let outputs = self.network.outputs();
        if let Some((sample, &index)) = index.iter().enumerate().find(|(_, i)| **i >= outputs) {
            return Err(TrainError::OutputIndex { sample, index, outputs });
        }
        self.step_on(grid, side, Targets::Selected { index, y, delta: huber_delta }, batch)
    }

    fn step_on(
        &mut self,
        grid: &[f32],
        side: &[f32],
        targets: Targets<'_>,
        batch: usize,
    ) -> Result<f32, TrainError> {
        let loss = self.run(grid, side, targets, batch, true);
        if !loss.is_finite() {
            return Err(TrainError::NonFiniteLoss { step: self.step });
        }
        self.step += 1;
        self.sum_gradients_and_update();
        Ok(loss)
    }

    /// Sums the per-thread gradients in thread order and applies one Adam update, each pool
    /// thread on its own contiguous range of parameters (every parameter sees exactly the
    /// operations of a serial loop, so the result does not depend on the split).
    fn sum_gradients_and_update(&mut self) {
        let o = &self.options;
        let t = self.step as i32;
        let bc1 = 1.0 - o.beta1.powi(t);
        let bc2 = 1.0 - o.beta2.powi(t);
        let step_size = o.learning_rate / bc1;
        let inv_sqrt_bc2 = 1.0 / bc2.sqrt();
        let (beta1, beta2, epsilon) = (o.beta1, o.beta2, o.epsilon);
        let (first, rest) = self.grads.split_first_mut().expect(">= 1 thread");
        let rest: &[Vec<f32>] = rest;
        let n = self.params.len();
        let (mut p, mut m, mut v, mut g) =
            (&mut self.params[..], &mut self.adam_m[..], &mut self.adam_v[..], &mut first[..]);
        self.pool.scope(|scope| {
            for r in engine::split_ranges(n, self.workers.len()) {
                let (pr, pt) = std::mem::take(&mut p).split_at_mut(r.len());
                let (mr, mt) = std::mem::take(&mut m).split_at_mut(r.len());
                let (vr, vt) = std::mem::take(&mut v).split_at_mut(r.len());
                let (gr, gt) = std::mem::take(&mut g).split_at_mut(r.len());
                (p, m, v, g) = (pt, mt, vt, gt);
                scope.spawn(move |_| {
                    for other in rest {
                        for (a, b) in gr.iter_mut().zip(&other[r.clone()]) {
                            *a += b;
                        }
                    }
                    for i in 0..pr.len() {
                        let gi = gr[i];
                        let mi = beta1 * mr[i] + (1.0 - beta1) * gi;
                        let vi = beta2 * vr[i] + (1.0 - beta2) * gi * gi;
                        mr[i] = mi;
                        vr[i] = vi;
                        pr[i] -= step_size * mi / (vi.sqrt() * inv_sqrt_bc2 + epsilon);
                    }
                });
            }
        });
    }

    /// MSE in normalised output space of the current weights on a data set (no dropout,
    /// no update).
    pub fn evaluate(
        &mut self,
        grid: &[f32],
        side: &[f32],
        y: &[f32],
        n: usize,
    ) -> Result<f32, TrainError> {
        self.check(grid, side, Some(y), n)?;
        Ok(self.run(grid, side, Targets::All(y), n, false))
    }

    /// De-normalised predictions of the current weights (`outputs` per sample) into `out`.
    pub fn predict(
        &mut self,
        grid: &[f32],
        side: &[f32],
        n: usize,
        out: &mut [f32],
    ) -> Result<(), TrainError> {
        self.check(grid, side, None, n)?;
        let no = self.network.outputs();
        if out.len() != n * no {
            return Err(TrainError::BatchSize {
                field: "out",
                batch: n,
                expected: n * no,
                found: out.len(),
            });
        }
        let (net, params, scaling) = (&self.network, &self.params, &self.scaling);
        let (gl, sl) = (net.grid_len(), net.side_len());
        let t = self.workers.len();
        self.pool.scope(|scope| {
            let mut rest = &mut out[..];
            for (ws, r) in self.workers.iter_mut().zip(engine::split_ranges(n, t)) {
                let (mine, tail) = rest.split_at_mut(r.len() * no);
                rest = tail;
                let (g, s) = (&grid[r.start * gl..r.end * gl], &side[r.start * sl..r.end * sl]);
                scope.spawn(move |_| {
                    engine::forward_chunks(net, params, scaling, g, s, r.len(), ws, mine)
                });
            }
        });
        for s in 0..n {
            for i in 0..no {
                out[s * no + i] = self.normalization.denormalize_output(i, out[s * no + i]);
            }
        }
        Ok(())
    }

    /// Forward (+ backward into `self.grads` when `train`) over the batch on the pool; returns
    /// the loss (MSE, or the mean Huber loss of the selected outputs).
    fn run(
        &mut self,
        grid: &[f32],
        side: &[f32],
        targets: Targets<'_>,
        batch: usize,
        train: bool,
    ) -> f32 {
        let (net, params, scaling, norm) =
            (&self.network, &self.params, &self.scaling, &self.normalization);
        let (gl, sl, no) = (net.grid_len(), net.side_len(), net.outputs());
        let t = self.workers.len();
        let (seed, step) = (self.seed, self.step);
        let (inv, denom) = match targets {
            Targets::All(_) => (2.0 / (batch * no) as f32, (batch * no) as f64),
            Targets::Selected { .. } => (1.0 / batch as f32, batch as f64),
        };
        let mut partial = vec![0.0f64; t];
        self.pool.scope(|scope| {
            for (((ws, grad), r), part) in self
                .workers
                .iter_mut()
                .zip(self.grads.iter_mut())
                .zip(engine::split_ranges(batch, t))
                .zip(partial.iter_mut())
            {
                scope.spawn(move |_| {
                    let mut sq = 0.0f64;
                    let mut d_out = vec![0.0f32; ws.capacity() * no];
                    if train {
                        grad.fill(0.0);
                    }
                    let mut s0 = r.start;
                    while s0 < r.end {
                        let c = ws.capacity().min(r.end - s0);
                        let dropout =
                            train.then_some(DropoutCtx { seed, step, first_sample: s0 as u64 });
                        let out = engine::forward(
                            net,
                            params,
                            scaling,
                            &grid[s0 * gl..(s0 + c) * gl],
                            &side[s0 * sl..(s0 + c) * sl],
                            c,
                            ws,
                            dropout,
                        );
                        match targets {
                            Targets::All(y) => {
                                for k in 0..c * no {
                                    let target = norm.normalize_output(k % no, y[s0 * no + k]);
                                    let e = out[k] - target;
                                    sq += (e as f64) * (e as f64);
                                    d_out[k] = inv * e;
                                }
                            }
                            Targets::Selected { index, y, delta } => {
                                d_out[..c * no].fill(0.0);
                                for s in 0..c {
                                    let a = index[s0 + s];
                                    let target = norm.normalize_output(a, y[s0 + s]);
                                    let e = out[s * no + a] - target;
                                    let (loss, grad) = if e.abs() <= delta {
                                        (0.5 * e * e, e)
                                    } else {
                                        (delta * (e.abs() - 0.5 * delta), delta * e.signum())
                                    };
                                    sq += loss as f64;
                                    d_out[s * no + a] = inv * grad;
                                }
                            }
                        }
                        if train {
                            engine::backward(net, params, &d_out[..c * no], c, ws, true, grad);
                        }
                        s0 += c;
                    }
                    *part = sq;
                });
            }
        });
        (partial.iter().sum::<f64>() / denom) as f32
    }

    /// The current weights as a [`Model`] with this trainer's normalisation.
    pub fn to_model(&self, provenance: impl Into<String>) -> Model {
        Model::new(
            self.network.clone(),
            self.params.clone(),
            self.normalization.clone(),
            provenance,
        )
        .and_then(|m| m.with_inputs(self.inputs.clone()))
        .expect("trainer parameters are sized and fit the inputs; finite unless training diverged")
    }

    /// Writes a checkpoint: the model file plus the Adam moments (`optimizer.adam_m`,
    /// `optimizer.adam_v`, internal flat layout) and `checkpoint` metadata (step, seed,
    /// options). A checkpoint also loads as a plain model.
    pub fn save_checkpoint(&self, path: &Path, provenance: &str) -> Result<(), ModelError> {
        let model = self.to_model(provenance);
        let meta =
            serde_json::json!({ "step": self.step, "seed": self.seed, "options": self.options });
        let bytes = model.to_bytes(
            &[
                (format!("{OPTIMIZER_PREFIX}adam_m"), self.adam_m.clone()),
                (format!("{OPTIMIZER_PREFIX}adam_v"), self.adam_v.clone()),
            ],
            &[("checkpoint".to_string(), meta.to_string())],
        );
        model::write_atomic(path, &bytes)
    }

    /// Resumes from a checkpoint written by [`Trainer::save_checkpoint`]; `options` replaces
    /// the saved options when given (e.g. another thread count).
    pub fn load_checkpoint(path: &Path, options: Option<TrainOptions>) -> Result<Self, ModelError> {
        let origin = path.display().to_string();
        let bytes = std::fs::read(path)
            .map_err(|source| ModelError::Read { path: origin.clone(), source })?;
        let (model, mut extras) = model::parse(&bytes, &origin)?;
        let bad = |detail: String| ModelError::BadMetadata {
            path: origin.clone(),
            key: "checkpoint",
            detail,
        };
        let meta: serde_json::Value = serde_json::from_str(
            extras
                .meta
                .get("checkpoint")
                .ok_or(ModelError::MissingMetadata { path: origin.clone(), key: "checkpoint" })?,
        )
        .map_err(|e| bad(e.to_string()))?;
        let step = meta["step"].as_u64().ok_or_else(|| bad("`step` missing".into()))?;
        let seed = meta["seed"].as_u64().ok_or_else(|| bad("`seed` missing".into()))?;
        let saved: TrainOptions =
            serde_json::from_value(meta["options"].clone()).map_err(|e| bad(e.to_string()))?;
        let n = model.network().param_count();
        let mut take = |name: &str| {
            let full = format!("{OPTIMIZER_PREFIX}{name}");
            match extras.tensors.remove(&full) {
                Some(v) if v.len() == n => Ok(v),
                Some(v) => Err(ModelError::WrongShape {
                    path: origin.clone(),
                    name: full,
                    expected: vec![n],
                    found: vec![v.len()],
                }),
                None => Err(ModelError::MissingTensor { path: origin.clone(), name: full }),
            }
        };
        let m = take("adam_m")?;
        let v = take("adam_v")?;
        Self::assemble(
            model.network().clone(),
            model.params().to_vec(),
            model.normalization().clone(),
            options.unwrap_or(saved),
            seed,
            Some((m, v, step)),
        )
        .and_then(|t| t.with_inputs(model.inputs().clone()))
        .map_err(|e| bad(e.to_string()))
    }
}
