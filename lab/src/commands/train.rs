//! `uuv-lab train`: train the CNN on a dataset folder (the paper's recipe as defaults).

use std::path::PathBuf;

use anyhow::{Context, bail};
use uuv_lab::train::{self, TrainConfig};

/// Arguments of `uuv-lab train`.
///
/// Recipe (paper, Section 4.1): MSE loss, Adam, dropout keep 0.6, Min-Max normalisation fitted
/// on the training split only, mini-batches, test-set MSE every 20 iterations. The paper's
/// batch 5000 x 10 000 iterations is `--batch 5000 --iterations 10000` (hours here); the
/// default is batch 512 x 4000 (docs/training.md). Writes into `--out`: `model.safetensors`
/// (weights + normalisation + provenance), `checkpoint.safetensors` (every
/// `checkpoint_every` iterations; `--resume` continues from it bit for bit),
/// `training.csv` (iteration, train_mse, test_mse, elapsed_s), `training.png` (the paper's
/// Figure 3), `train-config.json` and `train-summary.json`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset folder written by `uuv-lab dataset` (manifest.json + shards).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Total optimiser steps (overrides the config file).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Mini-batch size (overrides the config file).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Seed of initialisation, split, batches and dropout (overrides the config file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Continue the run in `--out` from its checkpoint, with its saved settings (only
    /// `--iterations` may be given, to train longer).
    #[arg(long)]
    pub resume: bool,
    /// TOML file with any `TrainConfig` field (iterations, batch, seed, test_every,
    /// test_samples, checkpoint_every, learning_rate, final_lr_fraction, threads, [network],
    /// [limits]).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop (with a checkpoint and all outputs) after this many iterations; `--resume`
    /// continues later.
    #[arg(long)]
    pub stop_after: Option<u64>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.resume && (args.batch.is_some() || args.seed.is_some() || args.config.is_some()) {
        bail!("--resume continues with the run's saved settings: only --iterations may be given");
    }
    let mut cfg = match &args.config {
        Some(p) => TrainConfig::load(p).with_context(|| format!("loading {}", p.display()))?,
        None => TrainConfig::default(),
    };
    if let Some(v) = args.iterations {
        cfg.iterations = v;
    }
    if let Some(v) = args.batch {
        cfg.batch = v;
    }
    if let Some(v) = args.seed {
        cfg.seed = v;
    }
    cfg.validate(std::path::Path::new("command line"))?;
    let data = train::load_dataset_dir(&args.data)?;
    tracing::info!(samples = data.len(), data = %args.data.display(), "dataset loaded");
    let kernels = uuv_inference::engine::process_kernels()?;
    tracing::info!(%kernels, "CNN kernel family");
    let bar = indicatif::ProgressBar::new(cfg.iterations).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} iterations ({eta} left) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let s = if args.resume {
        train::resume(&data, &args.out, args.iterations, &bar)?
    } else if let Some(stop) = args.stop_after {
        train::train_until(&data, &cfg, &args.out, stop, &bar)?
    } else {
        train::train(&data, &cfg, &args.out, &bar)?
    };
    bar.finish_and_clear();
    println!(
        "trained {} iterations on {} samples ({} test): test MSE {:.5} -> {:.5}, train MSE {:.5}, \
         {:.1} s, {} parameters; wrote {}",
        s.iterations,
        s.train_samples,
        s.test_samples,
        s.initial_test_mse,
        s.final_test_mse,
        s.final_train_mse,
        s.elapsed_s,
        s.parameters,
        s.model.display()
    );
    Ok(())
}
