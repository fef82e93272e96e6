//! Training driver: the paper's recipe (Section 4.1) over the CNN engine's
//! [`uuv_inference::Trainer`].
//!
//! Recipe (defaults of [`TrainConfig`]): MSE loss, Adam, dropout keep 0.6 on the hidden dense
//! layer, Min-Max normalisation fitted on the *training split only* (the test split never
//! influences the model), seeded mini-batches drawn without replacement, and the MSE of the
//! whole test split every `test_every` = 20 iterations. The paper's batch of 5000 for 10 000
//! iterations (5e7 sample-steps) does not fit a session on two cores; the default is batch 512
//! for 4000 iterations (see `docs/training.md`), and both are flags.
//!
//! Everything a run writes goes into one output folder ([`OUTPUT_FILES`]): the final model
//! (safetensors, with the normalisation and a JSON provenance string), a checkpoint (weights +
//! Adam moments + step) every `checkpoint_every` iterations, the loss log CSV, its figure
//! (the paper's Figure 3) and the configuration. Resuming from the checkpoint continues bit
//! for bit: the batch of iteration `i` is a pure function of `(seed, i)` ([`BatchSampler`]),
//! dropout masks are a function of `(seed, step, sample)` inside the engine, and the
//! checkpoint holds the complete optimiser state.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use uuv_inference::model::{CommandLimits, Normalization};
use uuv_inference::prediction::InputLayout;
use uuv_inference::{Model, NetworkConfig, TrainOptions, Trainer};

/// One row of the loss log (`loss.csv`): written every `test_every` iterations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossRow {
    /// Iterations completed when the row was written (0 = before the first update).
    pub iteration: u64,
    /// Mean training-batch MSE over the iterations since the previous row (normalised
    /// targets, dropout active); NaN on the row of iteration 0.
    pub train_mse: f64,
    /// MSE on the whole test split (normalised targets, no dropout).
    pub test_mse: f64,
    /// Wall-clock seconds of training so far, summed over resumed runs.
    pub elapsed_s: f64,
}

/// Header line of the loss log.
pub const LOSS_CSV_HEADER: &str = "iteration,train_mse,test_mse,elapsed_s";

/// Writes the loss log as CSV (header + one line per row).
pub fn write_loss_csv(rows: &[LossRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "{LOSS_CSV_HEADER}")?;
    for r in rows {
        writeln!(f, "{},{:e},{:e},{:.3}", r.iteration, r.train_mse, r.test_mse, r.elapsed_s)?;
    }
    f.flush()
}

/// Reads a loss log written by [`write_loss_csv`].
pub fn read_loss_csv(path: &Path) -> Result<Vec<LossRow>, TrainError> {
    let bad = |line: usize, what: &str| TrainError::LossLog {
        path: path.to_path_buf(),
        line,
        reason: what.to_string(),
    };
    let f = std::fs::File::open(path)
        .map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
    let mut rows = Vec::new();
    for (i, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line.map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
        if i == 0 {
            if line.trim() != LOSS_CSV_HEADER {
                return Err(bad(1, "header is not `iteration,train_mse,test_mse,elapsed_s`"));
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 4 {
            return Err(bad(i + 1, "expected 4 fields"));
        }
        let num = |s: &str, name: &str| -> Result<f64, TrainError> {
            s.trim()
                .parse::<f64>()
                .map_err(|_| bad(i + 1, &format!("field `{name}` is not a number")))
        };
        rows.push(LossRow {
            iteration: f[0]
                .trim()
                .parse()
                .map_err(|_| bad(i + 1, "field `iteration` is not an integer"))?,
            train_mse: num(f[1], "train_mse")?,
            test_mse: num(f[2], "test_mse")?,
            elapsed_s: num(f[3], "elapsed_s")?,
        });
    }
    Ok(rows)
}

/// Splits `n` sample indices into (train, test) with a seeded shuffle; `test_count` samples
/// go to the test split (clamped so that at least one sample stays for training).
pub fn split_indices(n: usize, test_count: usize, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(0x5917);
    idx.shuffle(&mut rng);
    let test_count = test_count.min(n.saturating_sub(1));
    let test = idx[..test_count].to_vec();
    let mut train = idx[test_count..].to_vec();
    let mut test_sorted = test;
    train.sort_unstable();
    test_sorted.sort_unstable();
    (train, test_sorted)
}

/// Splits samples into (train, test) by whole episodes: the distinct `episodes` ids are
/// shuffled with `seed` and taken in that order until the test split holds at least
/// `test_count` samples, so no state of a test episode is seen in training (consecutive
/// decisions of one episode are nearly identical). Keeps at least one episode for training.
pub fn split_by_episode(
    episodes: &[u64],
    test_count: usize,
    seed: u64,
) -> (Vec<usize>, Vec<usize>) {
    let mut ids: Vec<u64> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for &e in episodes {
        if seen.insert(e) {
            ids.push(e);
        }
    }
    let mut count: std::collections::HashMap<u64, usize> = std::collections::HashMap::new();
    for &e in episodes {
        *count.entry(e).or_default() += 1;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(0x5917);
    ids.shuffle(&mut rng);
    let mut test_ids = std::collections::HashSet::new();
    let mut total = 0;
    for &e in ids.iter().take(ids.len().saturating_sub(1)) {
        if total >= test_count {
            break;
        }
        test_ids.insert(e);
        total += count[&e];
    }
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for (i, e) in episodes.iter().enumerate() {
        if test_ids.contains(e) { test.push(i) } else { train.push(i) }
    }
    (train, test)
}

/// Mini-batch sampler without replacement: the training split is visited in epochs, each a
/// fresh permutation drawn from `(seed, epoch)`. The batch of iteration `i` is a pure function
/// of `(seed, i)`, so a resumed run draws exactly the batches the uninterrupted run would have.
#[derive(Debug, Clone)]
pub struct BatchSampler {
    n: usize,
    batch: usize,
    seed: u64,
    epoch: u64,
    perm: Vec<usize>,
}

impl BatchSampler {
    /// A sampler over `n` training positions (`0..n`), `batch` per iteration.
    pub fn new(n: usize, batch: usize, seed: u64) -> Self {
        assert!(n > 0 && batch > 0, "sampler needs samples and a batch size");
        let mut s = BatchSampler { n, batch, seed, epoch: u64::MAX, perm: Vec::new() };
        s.load_epoch(0);
        s
    }

    fn load_epoch(&mut self, epoch: u64) {
        if self.epoch == epoch {
            return;
        }
        self.perm.clear();
        self.perm.extend(0..self.n);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(epoch.wrapping_add(1));
        self.perm.shuffle(&mut rng);
        self.epoch = epoch;
    }

    /// Fills `out` with the positions of iteration `iteration`'s batch.
    pub fn batch(&mut self, iteration: u64, out: &mut Vec<usize>) {
        out.clear();
        let start = iteration * self.batch as u64;
        for p in start..start + self.batch as u64 {
            let epoch = p / self.n as u64;
            self.load_epoch(epoch);
            out.push(self.perm[(p % self.n as u64) as usize]);
        }
    }
}

/// Files a training run writes into its output folder.
pub const OUTPUT_FILES: [&str; 6] =
    [MODEL_FILE, CHECKPOINT_FILE, LOSS_CSV_FILE, LOSS_PNG_FILE, CONFIG_FILE, SUMMARY_FILE];
/// The trained model.
pub const MODEL_FILE: &str = "model.safetensors";
/// The latest checkpoint (loads as a model too).
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// The loss log.
pub const LOSS_CSV_FILE: &str = "training.csv";
/// The figure of the loss log.
pub const LOSS_PNG_FILE: &str = "training.png";
/// The configuration the run used (read back by `--resume`).
pub const CONFIG_FILE: &str = "train-config.json";
/// Final figures of the run.
pub const SUMMARY_FILE: &str = "train-summary.json";

/// Settings of a training run; a TOML file given with `--config` may set any of them
/// (unknown keys are an error), command-line flags override the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Optimiser steps in total (the paper: 10 000).
    pub iterations: u64,
    /// Samples per mini-batch (the paper: 5000).
    pub batch: usize,
    /// Seed of the initialisation, the split, the batches and the dropout masks.
    pub seed: u64,
    /// The test MSE is measured every this many iterations (the paper: 20).
    pub test_every: u64,
    /// Samples held out as the test split (the paper: 1000); whole episodes when the data
    /// has episode ids, so the split may hold a few more.
    pub test_samples: usize,
    /// A checkpoint is written every this many iterations (rounded up to a multiple of
    /// `test_every`) and at the end.
    pub checkpoint_every: u64,
    /// Adam step size.
    pub learning_rate: f32,
    /// The step size decays linearly from `learning_rate` to `learning_rate *
    /// final_lr_fraction` over the run (1.0 = constant, the paper does not say).
    pub final_lr_fraction: f32,
    /// Threads of the trainer (the batch is split between them); part of the result: the
    /// per-thread gradients are summed in thread order.
    pub threads: usize,
    /// The architecture (default: the engine's documented default, dropout keep 0.6).
    pub network: NetworkConfig,
    /// Command limits, the output normalisation range.
    pub limits: CommandLimits,
    /// Train on every sample and its port/starboard mirror image ([`mirror_sample`]): the
    /// problem is symmetric, and a policy trained on both sides cannot learn a constant turn
    /// bias (which makes a student drift off its course over hundreds of decisions).
    pub mirror: bool,
    /// The side features' Min-Max range runs from this quantile to `1 - q` of the training
    /// split instead of its extreme values (0 = plain Min-Max). A few states far off course
    /// (target behind the vehicle) would otherwise stretch the target-bearing range to
    /// +-pi and squeeze the few degrees that matter on course into 1 % of the input range.
    pub side_range_quantile: f32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 4000,
            batch: 512,
            seed: 1,
            test_every: 20,
            test_samples: 1000,
            checkpoint_every: 500,
            learning_rate: 1e-3,
            final_lr_fraction: 0.1,
            threads: 2,
            network: NetworkConfig::default(),
            limits: CommandLimits::default(),
            mirror: true,
            side_range_quantile: 0.01,
        }
    }
}

impl TrainConfig {
    /// Reads a TOML configuration file.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| TrainError::Io { path: path.to_path_buf(), source })?;
        let cfg: TrainConfig = toml::from_str(&text)
            .map_err(|e| TrainError::Config { path: path.to_path_buf(), reason: e.to_string() })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks the numbers; `origin` names the source in errors.
    pub fn validate(&self, origin: &Path) -> Result<(), TrainError> {
        let bad = |field: &str, why: &str| TrainError::Config {
            path: origin.to_path_buf(),
            reason: format!("field `{field}` {why}"),
        };
        if self.batch == 0 {
            return Err(bad("batch", "must be > 0"));
        }
        if self.test_every == 0 {
            return Err(bad("test_every", "must be > 0"));
        }
        if self.test_samples == 0 {
            return Err(bad("test_samples", "must be > 0"));
        }
        if self.checkpoint_every == 0 {
            return Err(bad("checkpoint_every", "must be > 0"));
        }
        if !(0.0..0.5).contains(&self.side_range_quantile) {
            return Err(bad("side_range_quantile", "must be in [0, 0.5)"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(bad("learning_rate", "must be a positive number"));
        }
        if !(self.final_lr_fraction.is_finite()
            && self.final_lr_fraction > 0.0
            && self.final_lr_fraction <= 1.0)
        {
            return Err(bad("final_lr_fraction", "must be in (0, 1]"));
        }
        if self.threads == 0 {
            return Err(bad("threads", "must be > 0"));
        }
        Ok(())
    }

    /// Step size at iteration `it` (linear decay to `final_lr_fraction`).
    pub fn learning_rate_at(&self, it: u64) -> f32 {
        let frac = if self.iterations == 0 { 0.0 } else { it as f64 / self.iterations as f64 };
        let f = 1.0 - (1.0 - self.final_lr_fraction as f64) * frac.min(1.0);
        (self.learning_rate as f64 * f) as f32
    }

    fn checkpoint_period(&self) -> u64 {
        self.checkpoint_every.div_ceil(self.test_every) * self.test_every
    }
}

/// Training samples in the engine's raw layout: per sample `grid` H*W values
/// (`[beam][scan]`, oldest scan first), `side` the side inputs, `y` the target command
/// (yaw change rad, speed m/s).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainingData {
    /// Grids, `n * grid_len` values.
    pub grid: Vec<f32>,
    /// Side vectors, `n * side_len` values.
    pub side: Vec<f32>,
    /// Labels, `n * outputs` values.
    pub y: Vec<f32>,
    /// Grid values per sample.
    pub grid_len: usize,
    /// Side values per sample.
    pub side_len: usize,
    /// Outputs per sample.
    pub outputs: usize,
    /// Episode id of each sample (the learning-map seed); when present the test split is
    /// made of whole episodes ([`split_by_episode`]), else of random samples.
    pub episode: Option<Vec<u64>>,
    /// Where the data came from (recorded in the model's provenance).
    pub origin: String,
    /// A description of the data (e.g. the dataset manifest's rounds) for the provenance.
    pub description: serde_json::Value,
    /// The network input the grids hold (the trained model records it).
    pub inputs: InputLayout,
}

impl TrainingData {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.grid.len().checked_div(self.grid_len).unwrap_or(0)
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks sizes and finiteness against a network configuration.
    pub fn check(&self, net: &NetworkConfig) -> Result<(), TrainError> {
        let bad = |reason: String| TrainError::Data { origin: self.origin.clone(), reason };
        let n = self.len();
        if self.grid_len != net.input_height * net.input_width
            || self.side_len != net.side_inputs
            || self.outputs != net.outputs
        {
            return Err(bad(format!(
                "samples have grid {} / side {} / outputs {}, the network needs {} / {} / {}",
                self.grid_len,
                self.side_len,
                self.outputs,
                net.input_height * net.input_width,
                net.side_inputs,
                net.outputs
            )));
        }
        if self.grid.len() != n * self.grid_len
            || self.side.len() != n * self.side_len
            || self.y.len() != n * self.outputs
        {
            return Err(bad("grid, side and label arrays hold different sample counts".into()));
        }
        for (name, v, per) in [
            ("grid", &self.grid, self.grid_len),
            ("side", &self.side, self.side_len),
            ("label", &self.y, self.outputs),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("{name} of sample {} is not finite", i / per)));
            }
        }
        Ok(())
    }

    /// Copies the samples at `idx` into the three buffers (cleared first).
    pub fn gather(
        &self,
        idx: &[usize],
        grid: &mut Vec<f32>,
        side: &mut Vec<f32>,
        y: &mut Vec<f32>,
    ) {
        grid.clear();
        side.clear();
        y.clear();
        for &i in idx {
            grid.extend_from_slice(&self.grid[i * self.grid_len..(i + 1) * self.grid_len]);
            side.extend_from_slice(&self.side[i * self.side_len..(i + 1) * self.side_len]);
            y.extend_from_slice(&self.y[i * self.outputs..(i + 1) * self.outputs]);
        }
    }

    /// Whether the samples have the standard policy layout (80 beams x T scans, side =
    /// bearing, distance, T (yaw, speed) pairs, label = (yaw, speed)) that [`mirror_sample`]
    /// understands.
    pub fn mirrorable(&self) -> bool {
        // Predicted scans are beam columns too: they mirror like the scans.
        let beams = shared_types::BEAM_COUNT;
        self.grid_len.is_multiple_of(beams)
            && self.side_len == 2 + 2 * shared_types::HISTORY_T
            && self.grid_len / beams >= shared_types::HISTORY_T
            && self.outputs == 2
    }
}

/// Mirrors one sample port <-> starboard in place: beam `i` <-> beam `79 - i` (their bearings
/// are exact negatives), target bearing, fed-back yaw changes and the yaw label change sign;
/// distance and speeds stay. The world's distribution and the vehicle model are symmetric
/// under this reflection, so a mirrored sample is as valid a demonstration as the original.
pub fn mirror_sample(grid: &mut [f32], side: &mut [f32], y: &mut [f32]) {
    let beams = shared_types::BEAM_COUNT;
    let t = grid.len() / beams;
    for b in 0..beams / 2 {
        for k in 0..t {
            grid.swap(b * t + k, (beams - 1 - b) * t + k);
        }
    }
    side[0] = -side[0];
    for k in (2..side.len()).step_by(2) {
        side[k] = -side[k];
    }
    y[0] = -y[0];
}

/// Loads a dataset folder written by `uuv-lab dataset` ([`crate::dataset`]) as training data
/// (the arrays are moved, not copied); episode ids are the samples' learning-map seeds, and
/// the manifest's rounds go into the description.
pub fn load_dataset_dir(dir: &Path) -> Result<TrainingData, TrainError> {
    let bad = |e: crate::dataset::DatasetError| TrainError::Data {
        origin: dir.display().to_string(),
        reason: e.to_string(),
    };
    let manifest = crate::dataset::Manifest::load(dir).map_err(bad)?;
    let d = crate::dataset::load_dataset(dir).map_err(bad)?;
    let rounds: Vec<serde_json::Value> = manifest
        .rounds
        .iter()
        .map(|r| {
            serde_json::json!({
                "round": r.round,
                "driver": r.driver,
                "samples": r.samples,
                "episodes": r.episodes,
                "first_map_seed": r.first_map_seed,
                "last_map_seed": r.last_map_seed,
                "beta": r.config.beta,
            })
        })
        .collect();
    let description = serde_json::json!({
        "generator_version": manifest.generator_version,
        "git_describe": manifest.git_describe,
        "samples": manifest.samples,
        "rounds": rounds,
    });
    Ok(TrainingData {
        grid: d.grid,
        side: d.side,
        y: d.label,
        grid_len: manifest.inputs.grid_len(),
        side_len: manifest.side_len,
        outputs: manifest.label_len,
        episode: Some(d.map_seed),
        origin: dir.display().to_string(),
        description,
        inputs: manifest.inputs,
    })
}

/// Min-Max normalisation fitted on the samples at `idx` only (the training split): the
/// grid's global range and each side feature's range between its `side_quantile` and
/// `1 - side_quantile` quantiles (0 = the plain minimum and maximum); with `mirror` the
/// mirrored samples count too, so signed features get a symmetric range. Outputs keep the
/// command limits (see [`Normalization::fit`]). Values outside a range are not clipped.
///
/// The policy's own fed-back commands (the standard side layout's T (yaw, speed) pairs) get
/// at least the command limits' range: a teacher that almost always commands cruise speed
/// leaves the speed history a range of a few cm/s (4.06-4.14 m/s on the space-time
/// teacher's data), so a student's first small speed error reads back as an input many
/// ranges outside what it was trained on, and its next command follows it: a feedback loop
/// that stopped such a student in 81 % of the 8 kn validation missions. What the policy can
/// command, it must be able to read back inside its trained range.
pub fn fit_normalization(
    data: &TrainingData,
    idx: &[usize],
    net: &NetworkConfig,
    limits: CommandLimits,
    mirror: bool,
    side_quantile: f32,
) -> Normalization {
    let mut n = Normalization::standard(net, limits);
    if idx.is_empty() {
        return n;
    }
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for &i in idx {
        for &v in &data.grid[i * data.grid_len..(i + 1) * data.grid_len] {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    let q = side_quantile.clamp(0.0, 0.49) as f64;
    let mut slo = vec![0.0f32; data.side_len];
    let mut shi = vec![0.0f32; data.side_len];
    let mut col: Vec<f32> = Vec::with_capacity(idx.len());
    for k in 0..data.side_len {
        col.clear();
        col.extend(idx.iter().map(|&i| data.side[i * data.side_len + k]));
        if mirror && (k == 0 || (k >= 2 && k % 2 == 0)) {
            let m = col.len();
            for j in 0..m {
                col.push(-col[j]);
            }
        }
        col.sort_unstable_by(f32::total_cmp);
        let at = |p: f64| col[((col.len() - 1) as f64 * p).round() as usize];
        slo[k] = at(q);
        shi[k] = at(1.0 - q);
    }
    if data.side_len == 2 + 2 * shared_types::HISTORY_T {
        let std = Normalization::standard(net, limits);
        for k in 2..data.side_len {
            slo[k] = slo[k].min(std.side_min[k]);
            shi[k] = shi[k].max(std.side_max[k]);
        }
    }
    n.grid_min = lo;
    n.grid_max = hi;
    n.side_min = slo;
    n.side_max = shi;
    n
}

/// What a finished run reports (also written to [`SUMMARY_FILE`]).
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Iterations completed.
    pub iterations: u64,
    /// Samples in the training split.
    pub train_samples: usize,
    /// Samples in the test split.
    pub test_samples: usize,
    /// Test MSE before the first update.
    pub initial_test_mse: f64,
    /// Test MSE at the end.
    pub final_test_mse: f64,
    /// Mean training-batch MSE over the last `test_every` iterations.
    pub final_train_mse: f64,
    /// Wall-clock seconds of training (summed over resumed runs).
    pub elapsed_s: f64,
    /// Parameters of the network.
    pub parameters: usize,
    /// The model file written.
    pub model: PathBuf,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io { path: path.to_path_buf(), source }
}

/// Starts a fresh training run into `out_dir` (overwriting an earlier run there); see the
/// module docs. `progress` is advanced once per iteration (its length is set to the total).
pub fn train(
    data: &TrainingData,
    config: &TrainConfig,
    out_dir: &Path,
    progress: &indicatif::ProgressBar,
) -> Result<TrainSummary, TrainError> {
    run(data, config.clone(), out_dir, false, None, progress)
}

/// Like [`train`], but stops (with a checkpoint and all outputs written) once `stop_after`
/// iterations are done, as an interrupted run would; [`resume`] continues it.
pub fn train_until(
    data: &TrainingData,
    config: &TrainConfig,
    out_dir: &Path,
    stop_after: u64,
    progress: &indicatif::ProgressBar,
) -> Result<TrainSummary, TrainError> {
    run(data, config.clone(), out_dir, false, Some(stop_after), progress)
}

/// Continues the run saved in `out_dir` from its checkpoint with the run's own configuration,
/// optionally raising the total to `iterations`. The result is bit-identical to a run that
/// was never interrupted.
pub fn resume(
    data: &TrainingData,
    out_dir: &Path,
    iterations: Option<u64>,
    progress: &indicatif::ProgressBar,
) -> Result<TrainSummary, TrainError> {
    let config_path = out_dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&config_path).map_err(io_err(&config_path))?;
    let mut cfg: TrainConfig = serde_json::from_str(&text)
        .map_err(|e| TrainError::Config { path: config_path.clone(), reason: e.to_string() })?;
    if let Some(it) = iterations {
        cfg.iterations = it;
    }
    run(data, cfg, out_dir, true, None, progress)
}

fn run(
    data: &TrainingData,
    cfg: TrainConfig,
    out_dir: &Path,
    resume: bool,
    stop_after: Option<u64>,
    progress: &indicatif::ProgressBar,
) -> Result<TrainSummary, TrainError> {
    std::fs::create_dir_all(out_dir).map_err(io_err(out_dir))?;
    let config_path = out_dir.join(CONFIG_FILE);
    let ckpt_path = out_dir.join(CHECKPOINT_FILE);
    let csv_path = out_dir.join(LOSS_CSV_FILE);
    cfg.validate(&config_path)?;
    let mut cfg = cfg;
    // A network of the paper's grid width trained on wider (motion-aware) samples reads them.
    if cfg.network.input_width == shared_types::HISTORY_T {
        cfg.network.input_width = data.inputs.grid_width();
    }
    data.check(&cfg.network)?;
    let n = data.len();
    if n < 2 {
        return Err(TrainError::Data {
            origin: data.origin.clone(),
            reason: format!("{n} samples; training needs at least 2"),
        });
    }
    if let Some(e) = &data.episode
        && e.len() != n
    {
        return Err(TrainError::Data {
            origin: data.origin.clone(),
            reason: format!("{} episode ids for {n} samples", e.len()),
        });
    }
    let (train_idx, test_idx) = match &data.episode {
        Some(e) => split_by_episode(e, cfg.test_samples, cfg.seed),
        None => split_indices(n, cfg.test_samples, cfg.seed),
    };
    if train_idx.is_empty() || test_idx.is_empty() {
        return Err(TrainError::Data {
            origin: data.origin.clone(),
            reason: "too few samples (or episodes) for a training and a test split".into(),
        });
    }
    let (mut tg, mut ts, mut ty) = (Vec::new(), Vec::new(), Vec::new());
    data.gather(&test_idx, &mut tg, &mut ts, &mut ty);
    if cfg.mirror && !data.mirrorable() {
        return Err(TrainError::Data {
            origin: data.origin.clone(),
            reason: "`mirror` needs the standard policy layout (80 x T grid, 2 + 2T side, 2 \
                     outputs); set mirror = false"
                .into(),
        });
    }
    let mirror = cfg.mirror;
    let options = TrainOptions {
        learning_rate: cfg.learning_rate,
        threads: cfg.threads,
        ..Default::default()
    };

    let (mut trainer, mut rows) = if resume {
        let t = Trainer::load_checkpoint(&ckpt_path, Some(options))
            .map_err(|e| TrainError::Model(e.to_string()))?;
        let mut rows = read_loss_csv(&csv_path)?;
        rows.retain(|r| r.iteration <= t.step());
        if rows.last().map(|r| r.iteration) != Some(t.step()) {
            return Err(TrainError::LossLog {
                path: csv_path.clone(),
                line: rows.len() + 1,
                reason: format!("no row for the checkpoint's iteration {}", t.step()),
            });
        }
        (t, rows)
    } else {
        let norm = fit_normalization(
            data,
            &train_idx,
            &cfg.network,
            cfg.limits,
            mirror,
            cfg.side_range_quantile,
        );
        let t = Trainer::new(cfg.network.clone(), norm, options, cfg.seed)
            .and_then(|t| t.with_inputs(data.inputs.clone()))
            .map_err(|e| TrainError::Model(e.to_string()))?;
        (t, Vec::new())
    };
    let json = serde_json::to_string_pretty(&cfg).expect("config serialises");
    std::fs::write(&config_path, json + "\n").map_err(io_err(&config_path))?;

    let started = Instant::now();
    let elapsed_before = rows.last().map_or(0.0, |r| r.elapsed_s);
    let elapsed = || elapsed_before + started.elapsed().as_secs_f64();
    let test_mse = |t: &mut Trainer| -> Result<f64, TrainError> {
        t.evaluate(&tg, &ts, &ty, test_idx.len())
            .map(f64::from)
            .map_err(|e| TrainError::Model(e.to_string()))
    };
    if rows.is_empty() {
        let m = test_mse(&mut trainer)?;
        rows.push(LossRow { iteration: 0, train_mse: f64::NAN, test_mse: m, elapsed_s: 0.0 });
    }
    // With mirroring the sampler runs over 2 n virtual samples: position p >= n is the mirror
    // image of training sample p - n.
    let n_train = train_idx.len();
    let mut sampler =
        BatchSampler::new(if mirror { 2 * n_train } else { n_train }, cfg.batch, cfg.seed);
    let (mut pos, mut idx) = (Vec::with_capacity(cfg.batch), Vec::with_capacity(cfg.batch));
    let (mut bg, mut bs, mut by) = (Vec::new(), Vec::new(), Vec::new());
    let mut loss_sum = 0.0f64;
    let mut loss_count = 0u64;
    progress.set_length(cfg.iterations);
    progress.set_position(trainer.step());
    let period = cfg.checkpoint_period();
    let provenance = |cfg: &TrainConfig, it: u64, test: f64| {
        serde_json::json!({
            "trainer": "uuv-lab train",
            "data": data.origin,
            "dataset": data.description,
            "test_split": if data.episode.is_some() { "whole episodes" } else { "random samples" },
            "train_samples": train_idx.len(),
            "test_samples": test_idx.len(),
            "iterations": it,
            "batch": cfg.batch,
            "seed": cfg.seed,
            "learning_rate": cfg.learning_rate,
            "final_lr_fraction": cfg.final_lr_fraction,
            "test_mse": test,
            "normalization": "min-max fitted on the training split",
            "side_range_quantile": cfg.side_range_quantile,
            "mirror_augmentation": cfg.mirror,
        })
        .to_string()
    };
    let end = stop_after.map_or(cfg.iterations, |s| s.min(cfg.iterations));
    while trainer.step() < end {
        let it = trainer.step();
        sampler.batch(it, &mut pos);
        idx.clear();
        idx.extend(pos.iter().map(|&p| train_idx[p % n_train]));
        data.gather(&idx, &mut bg, &mut bs, &mut by);
        for (k, &p) in pos.iter().enumerate() {
            if p >= n_train {
                let (gl, sl, no) = (data.grid_len, data.side_len, data.outputs);
                mirror_sample(
                    &mut bg[k * gl..(k + 1) * gl],
                    &mut bs[k * sl..(k + 1) * sl],
                    &mut by[k * no..(k + 1) * no],
                );
            }
        }
        trainer.set_learning_rate(cfg.learning_rate_at(it));
        let loss = trainer
            .train_step(&bg, &bs, &by, cfg.batch)
            .map_err(|e| TrainError::Model(e.to_string()))?;
        loss_sum += loss as f64;
        loss_count += 1;
        progress.inc(1);
        let done = trainer.step();
        if done % cfg.test_every == 0 || done == end {
            let m = test_mse(&mut trainer)?;
            rows.push(LossRow {
                iteration: done,
                train_mse: loss_sum / loss_count as f64,
                test_mse: m,
                elapsed_s: elapsed(),
            });
            loss_sum = 0.0;
            loss_count = 0;
            progress.set_message(format!("test MSE {m:.5}"));
            if done % period == 0 || done == end {
                trainer
                    .save_checkpoint(&ckpt_path, &provenance(&cfg, done, m))
                    .map_err(|e| TrainError::Model(e.to_string()))?;
                write_loss_csv(&rows, &csv_path).map_err(io_err(&csv_path))?;
            }
        }
    }
    let last = *rows.last().expect("row 0 exists");
    let model_path = out_dir.join(MODEL_FILE);
    let model: Model = trainer.to_model(provenance(&cfg, last.iteration, last.test_mse));
    model.save(&model_path).map_err(|e| TrainError::Model(e.to_string()))?;
    write_loss_csv(&rows, &csv_path).map_err(io_err(&csv_path))?;
    let png = out_dir.join(LOSS_PNG_FILE);
    let pts: Vec<(u64, f64, f64)> =
        rows.iter().map(|r| (r.iteration, r.train_mse, r.test_mse)).collect();
    crate::figures::training_curves_png(&png, &pts, &format!("batch {}", cfg.batch))
        .map_err(|e| TrainError::Figure { path: png.clone(), reason: e.to_string() })?;
    let summary = TrainSummary {
        iterations: last.iteration,
        train_samples: train_idx.len(),
        test_samples: test_idx.len(),
        initial_test_mse: rows[0].test_mse,
        final_test_mse: last.test_mse,
        final_train_mse: last.train_mse,
        elapsed_s: last.elapsed_s,
        parameters: model.params().len(),
        model: model_path,
    };
    let sp = out_dir.join(SUMMARY_FILE);
    let json = serde_json::to_string_pretty(&summary).expect("summary serialises");
    std::fs::write(&sp, json + "\n").map_err(io_err(&sp))?;
    Ok(summary)
}

/// Errors of the training driver.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A loss log could not be parsed.
    #[error("{path}, line {line}: {reason}")]
    LossLog {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The configuration is invalid.
    #[error("{path}: {reason}")]
    Config {
        /// The configuration file (or the run's saved configuration).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The samples do not fit the network or hold NaN/Inf.
    #[error("{origin}: {reason}")]
    Data {
        /// Where the samples came from.
        origin: String,
        /// What is wrong.
        reason: String,
    },
    /// The engine refused the model, a step or a checkpoint.
    #[error("{0}")]
    Model(String),
    /// The loss figure could not be drawn.
    #[error("{path}: {reason}")]
    Figure {
        /// The PNG.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A teacher that always commands cruise speed: the speed history's range is still the
    /// command limits', the bearing's and distance's stay fitted.
    #[test]
    fn fed_back_commands_get_at_least_the_command_limits_range() {
        let t = shared_types::HISTORY_T;
        let (gl, sl, n) = (80 * t, 2 + 2 * t, 50);
        let mut side = vec![0.0f32; n * sl];
        for s in 0..n {
            side[s * sl] = 0.1 * (s as f32 / n as f32 - 0.5);
            side[s * sl + 1] = 300.0 + s as f32;
            for j in 0..t {
                side[s * sl + 2 + 2 * j] = 0.01 * (s % 3) as f32;
                side[s * sl + 3 + 2 * j] = 4.1 + 0.001 * (s % 5) as f32;
            }
        }
        let data = TrainingData {
            grid: vec![60.0; n * gl],
            side,
            y: vec![0.0; n * 2],
            grid_len: gl,
            side_len: sl,
            outputs: 2,
            episode: None,
            origin: String::new(),
            description: serde_json::Value::Null,
            inputs: Default::default(),
        };
        let net = NetworkConfig::default();
        let limits = CommandLimits::default();
        let idx: Vec<usize> = (0..n).collect();
        let norm = fit_normalization(&data, &idx, &net, limits, false, 0.0);
        assert!(norm.side_min[0] > -0.06 && norm.side_max[0] < 0.06, "bearing fitted");
        assert_eq!((norm.side_min[1], norm.side_max[1]), (300.0, 349.0), "distance fitted");
        for j in 0..t {
            let (y, v) = (2 + 2 * j, 3 + 2 * j);
            assert_eq!(norm.side_min[y], -limits.max_yaw_delta_rad, "yaw history {j}");
            assert_eq!(norm.side_max[y], limits.max_yaw_delta_rad, "yaw history {j}");
            assert_eq!(norm.side_min[v], limits.min_speed_mps, "speed history {j}");
            assert_eq!(norm.side_max[v], limits.max_speed_mps.max(4.104), "speed history {j}");
        }
    }

    #[test]
    fn split_is_disjoint_complete_and_seeded() {
        let (tr, te) = split_indices(100, 10, 7);
        assert_eq!((tr.len(), te.len()), (90, 10));
        let mut all: Vec<usize> = tr.iter().chain(te.iter()).copied().collect();
        all.sort_unstable();
        assert_eq!(all, (0..100).collect::<Vec<_>>());
        assert_eq!(split_indices(100, 10, 7), (tr.clone(), te.clone()));
        assert_ne!(split_indices(100, 10, 8).1, te);
        assert_eq!(split_indices(3, 10, 1).0.len(), 1);
    }

    #[test]
    fn mirroring_swaps_beams_and_negates_signed_features_and_is_an_involution() {
        let mut g: Vec<f32> = (0..800).map(|i| i as f32).collect();
        let mut s: Vec<f32> = (0..22).map(|i| i as f32 + 1.0).collect();
        let mut y = vec![0.25f32, 4.0];
        let (g0, s0, y0) = (g.clone(), s.clone(), y.clone());
        mirror_sample(&mut g, &mut s, &mut y);
        // beam 0, scan 3 now holds beam 79, scan 3
        assert_eq!(g[3], (79 * 10 + 3) as f32);
        assert_eq!(g[79 * 10 + 9], 9.0);
        assert_eq!((s[0], s[1], s[2], s[3], s[20], s[21]), (-1.0, 2.0, -3.0, 4.0, -21.0, 22.0));
        assert_eq!(y, vec![-0.25, 4.0]);
        mirror_sample(&mut g, &mut s, &mut y);
        assert_eq!((g, s, y), (g0, s0, y0));
    }

    #[test]
    fn episode_split_keeps_episodes_whole() {
        // 10 episodes of 7 samples, interleaved.
        let eps: Vec<u64> = (0..70).map(|i| 100 + (i % 10) as u64).collect();
        let (tr, te) = split_by_episode(&eps, 15, 3);
        assert_eq!(te.len(), 21, "three whole episodes hold >= 15 samples");
        assert_eq!(tr.len() + te.len(), 70);
        let test_eps: std::collections::HashSet<u64> = te.iter().map(|&i| eps[i]).collect();
        assert_eq!(test_eps.len(), 3);
        assert!(tr.iter().all(|&i| !test_eps.contains(&eps[i])));
        // one episode only: it stays in training
        assert!(split_by_episode(&[5, 5, 5], 2, 1).1.is_empty());
    }

    #[test]
    fn sampler_covers_each_epoch_once_and_is_a_function_of_the_iteration() {
        let mut s = BatchSampler::new(10, 4, 3);
        let mut seen = Vec::new();
        let mut b = Vec::new();
        // iterations 0..5 cover positions 0..20 = two full epochs
        for it in 0..5 {
            s.batch(it, &mut b);
            assert_eq!(b.len(), 4);
            seen.extend_from_slice(&b);
        }
        let mut e0 = seen[..10].to_vec();
        e0.sort_unstable();
        assert_eq!(e0, (0..10).collect::<Vec<_>>());
        let mut e1 = seen[10..].to_vec();
        e1.sort_unstable();
        assert_eq!(e1, (0..10).collect::<Vec<_>>());
        assert_ne!(seen[..10], seen[10..], "epochs should be reshuffled");
        // a fresh sampler asked for iteration 3 directly gives the same batch
        let mut fresh = BatchSampler::new(10, 4, 3);
        fresh.batch(3, &mut b);
        assert_eq!(b, seen[12..16].to_vec());
    }

    #[test]
    fn loss_csv_round_trips_and_rejects_garbage() {
        let dir = std::env::temp_dir().join(format!("uuv-train-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("loss.csv");
        let rows = vec![
            LossRow { iteration: 0, train_mse: f64::NAN, test_mse: 0.25, elapsed_s: 0.0 },
            LossRow { iteration: 20, train_mse: 0.125, test_mse: 0.0625, elapsed_s: 1.5 },
        ];
        write_loss_csv(&rows, &p).unwrap();
        let back = read_loss_csv(&p).unwrap();
        assert_eq!(back.len(), 2);
        assert!(back[0].train_mse.is_nan());
        assert_eq!(back[1], rows[1]);
        std::fs::write(&p, "iteration,train_mse,test_mse,elapsed_s\n20,x,1,2\n").unwrap();
        let e = read_loss_csv(&p).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("train_mse"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
