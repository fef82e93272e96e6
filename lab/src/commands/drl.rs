//! `uuv-lab train-drl`: train the double-DQN baseline (issue 13) on seeded learning maps.

use std::path::PathBuf;

use anyhow::{Context, bail};
use uuv_lab::drl::{self, DrlConfig, StopAt};

/// Arguments of `uuv-lab train-drl`.
///
/// Double DQN on the in-process mission loop (`uuv_lab::drl`, docs/baselines.md): 7 heading
/// changes within +-45 deg at 1 Hz, cruise speed, the CNN's input; 30-obstacle learning maps
/// of generator `--seed` (the CNN's maps), never an evaluation map. Writes into `--out`:
/// `model.safetensors`, `training.csv`, `validation.csv`, `training.png` (episode return and
/// success rate), `drl-config.json`, `drl-summary.json` and the checkpoint
/// (`checkpoint*.safetensors`, `checkpoint-replay.bin`, `checkpoint.json`; every
/// `checkpoint_every` episodes; `--resume` continues from it bit for bit).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Training episodes (overrides the config file).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Seed of initialisation, exploration and mini-batches, and generator seed of the
    /// learning maps (overrides the config file).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Train on a mix with moving obstacles: every odd episode's map has this many of its
    /// rectangles moving (at `moving_speed_mps`, default 2.06 m/s = 4 kn).
    #[arg(long)]
    pub moving: Option<usize>,
    /// TOML file with any `DrlConfig` field (episodes, seed, obstacles, moving, gamma,
    /// learning_rate, batch, replay_capacity, learning_starts, train_every,
    /// target_sync_updates, epsilon_*, huber_delta, validate_*, checkpoint_every, threads,
    /// [reward]); unknown keys are errors.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Trainer threads (overrides the config file; the result depends on it).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Continue the run in `--out` from its checkpoint with its saved settings (only
    /// `--episodes`, to train longer, and the stop options may be given).
    #[arg(long)]
    pub resume: bool,
    /// Stop (with a checkpoint and all outputs) after this many episodes in total.
    #[arg(long)]
    pub stop_after: Option<u64>,
    /// Stop (with a checkpoint and all outputs) at the first episode end after this many
    /// minutes of this process.
    #[arg(long)]
    pub stop_after_min: Option<f64>,
    /// Vehicle and controller configuration.
    #[command(flatten)]
    pub setup: super::common::SetupArgs,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.resume
        && (args.seed.is_some()
            || args.config.is_some()
            || args.moving.is_some()
            || args.threads.is_some())
    {
        bail!("--resume continues with the run's saved settings: only --episodes may be given");
    }
    if let Some(m) = args.stop_after_min
        && !(m.is_finite() && m > 0.0)
    {
        bail!("--stop-after-min {m}: must be a positive number of minutes");
    }
    let setup = args.setup.load()?;
    let mut cfg = match &args.config {
        Some(p) => DrlConfig::load(p).with_context(|| format!("loading {}", p.display()))?,
        None => DrlConfig::default(),
    };
    if let Some(v) = args.episodes {
        cfg.episodes = v;
    }
    if let Some(v) = args.seed {
        cfg.seed = v;
    }
    if let Some(v) = args.moving {
        cfg.moving = v;
    }
    if let Some(v) = args.threads {
        cfg.threads = v;
    }
    cfg.validate("command line")?;
    let kernels = uuv_inference::engine::process_kernels()?;
    tracing::info!(%kernels, "CNN kernel family");
    let stop = StopAt { episodes: args.stop_after, wall_s: args.stop_after_min.map(|m| m * 60.0) };
    let bar = indicatif::ProgressBar::new(cfg.episodes).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} episodes ({eta} left) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let s = if args.resume {
        drl::resume(&setup.vehicle, &setup.control, &args.out, args.episodes, stop, &bar)
            .with_context(|| format!("resuming the run in {}", args.out.display()))?
    } else {
        drl::train(&cfg, &setup.vehicle, &setup.control, &args.out, stop, &bar)?
    };
    bar.finish_and_clear();
    let validation = match &s.last_validation {
        Some(v) => format!(
            ", greedy validation after episode {}: {:.1} % success",
            v.episode,
            100.0 * v.success_rate
        ),
        None => String::new(),
    };
    println!(
        "trained {} episodes ({} decisions, {} updates) in {:.1} s: training success (last \
         100, epsilon-greedy) {:.1} %{validation}; wrote {}",
        s.episodes,
        s.decisions,
        s.updates,
        s.elapsed_s,
        100.0 * s.training_success_last_100,
        s.model.display()
    );
    Ok(())
}
