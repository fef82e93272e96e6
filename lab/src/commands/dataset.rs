//! `uuv-lab dataset`: imitation samples on seeded learning maps, expert labels, DAgger rounds.

use std::path::PathBuf;

use super::common::Setup;

use anyhow::{Context, bail};
use uuv_inference::prediction::InputLayout;
use uuv_lab::dataset::{
    DEFAULT_SHARD_SAMPLES, GenerateEnv, RoundConfig, generate_round, generate_round_shard,
};
use uuv_lab::shard::Shard;
use uuv_sonar::fls::SonarConfig;

/// Arguments of `uuv-lab dataset`.
///
/// Generates `--rounds` rounds of `--samples` samples each into `--out` (format:
/// docs/dataset-format.md). In a new folder the first round is round 0, driven by the expert;
/// every further round (in this call or a later call on the same folder, which appends) is
/// driven by the student `--model` (the expert still labels every state; with `--beta` p the
/// expert drives each decision with probability p). Without `--model` all rounds are
/// expert-driven. Learning-map seeds come from `uuv_lab::seeds` (never evaluation seeds).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset folder (created if missing; an existing dataset gets the new rounds appended).
    #[arg(long)]
    pub out: PathBuf,
    /// Samples per round.
    #[arg(long)]
    pub samples: usize,
    /// Rounds to generate in this call.
    #[arg(long, default_value_t = 1)]
    pub rounds: u32,
    /// Student model driving the rounds after round 0.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Probability that the expert drives a decision in a student round.
    #[arg(long, default_value_t = 0.0)]
    pub beta: f64,
    /// Generator seed (selects the block of learning-map seeds).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Obstacles per learning map.
    #[arg(long, default_value_t = 30)]
    pub obstacles: usize,
    /// How many obstacles of every learning map move (default 0: the paper's static maps;
    /// e.g. `--obstacles 60 --moving 30` for the dynamic-training study, docs/evaluation.md).
    #[arg(long, default_value_t = 0)]
    pub moving: usize,
    /// Speed of the moving obstacles, m/s (default 8 kn); a comma list (e.g. `0,1,2,3,4.12`)
    /// mixes speeds: each map takes the speed `list[map seed % len]`.
    #[arg(long, value_delimiter = ',', default_value = "4.115555555555556")]
    pub moving_speed_mps: Vec<f64>,
    /// Motion-aware input: predicted scans at these horizons (seconds, comma list, e.g.
    /// `4,8,12,16`) after the T past scans (docs/model-format.md, version 2). Default: the
    /// paper's input.
    #[arg(long, value_delimiter = ',')]
    pub predicted_horizons_s: Vec<f32>,
    /// Samples per shard file.
    #[arg(long, default_value_t = DEFAULT_SHARD_SAMPLES)]
    pub shard_samples: usize,
    /// Vehicle, controller and expert configuration.
    #[command(flatten)]
    pub setup: super::common::SetupArgs,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Generate only part I of N (0-based) of one round: the episodes e with e % N == I,
    /// whole, into a new folder, for `uuv-lab merge`; `auto` takes the part from a Slurm array
    /// task (SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT) or a Kubernetes Indexed Job
    /// (JOB_COMPLETION_INDEX / UUV_SHARD_COUNT).
    #[arg(long, value_name = "I/N|auto")]
    pub shard: Option<String>,
    /// With --shard: the round the shard belongs to (0: expert-driven; R > 0 merges into the
    /// dataset holding rounds 0..R).
    #[arg(long, default_value_t = 0, requires = "shard")]
    pub round: u32,
    /// With --shard: samples each shard generates beyond ceil(samples / N) so the shards
    /// together cover the round (default: 5 % plus two time limits of decisions;
    /// docs/dataset-format.md).
    #[arg(long, requires = "shard")]
    pub shard_slack: Option<usize>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.rounds == 0 {
        bail!("--rounds must be at least 1");
    }
    let Setup { vehicle, control, expert } = args.setup.load()?;
    let mix = if args.moving_speed_mps.len() > 1 { args.moving_speed_mps.clone() } else { vec![] };
    let inputs = InputLayout::predicted(&args.predicted_horizons_s);
    inputs.validate().map_err(|e| anyhow::anyhow!("--predicted-horizons-s: {e}"))?;
    let env =
        GenerateEnv { vehicle, control, sonar: SonarConfig::default(), progress: !args.quiet };
    if let Some(spec) = &args.shard {
        let shard = Shard::parse(spec, &|k| std::env::var(k).ok())?;
        if args.rounds != 1 {
            bail!("--shard generates one round: give --rounds 1 (and --round R)");
        }
        let cfg = RoundConfig {
            samples: args.samples,
            obstacles: args.obstacles,
            moving: args.moving,
            moving_speed_mps: args.moving_speed_mps[0],
            moving_speed_mix_mps: mix.clone(),
            inputs: inputs.clone(),
            seed: args.seed,
            beta: args.beta,
            model: args.model.clone(),
            shard_samples: args.shard_samples,
            expert,
            ..RoundConfig::default()
        };
        let p = generate_round_shard(&args.out, &cfg, &env, args.round, shard, args.shard_slack)
            .with_context(|| {
                format!(
                    "generating shard {shard} of round {} into {}",
                    args.round,
                    args.out.display()
                )
            })?;
        println!(
            "shard {shard} of round {}: {} samples from {} maps (target {}) in {:.1} s; wrote the \
             partial round {} (join the shards with `uuv-lab merge`)",
            args.round,
            p.samples,
            p.episodes.len(),
            p.target_samples,
            p.wall_s,
            args.out.display()
        );
        return Ok(());
    }
    let existing = args.out.join(uuv_lab::dataset::MANIFEST_FILE).exists();
    for r in 0..args.rounds {
        let first_of_dataset = !existing && r == 0;
        let cfg = RoundConfig {
            samples: args.samples,
            obstacles: args.obstacles,
            moving: args.moving,
            moving_speed_mps: args.moving_speed_mps[0],
            moving_speed_mix_mps: mix.clone(),
            inputs: inputs.clone(),
            seed: args.seed,
            beta: args.beta,
            model: if first_of_dataset { None } else { args.model.clone() },
            shard_samples: args.shard_samples,
            expert: expert.clone(),
            ..RoundConfig::default()
        };
        let e = generate_round(&args.out, &cfg, &env)
            .with_context(|| format!("generating a round into {}", args.out.display()))?;
        let mut outcomes: Vec<_> = e.outcomes.iter().collect();
        outcomes.sort();
        println!(
            "round {} ({}): {} samples from {} maps (seeds {}..={}) in {:.1} s = {:.0} samples/s; outcomes {:?}",
            e.round,
            e.driver,
            e.samples,
            e.episodes,
            e.first_map_seed,
            e.last_map_seed,
            e.wall_s,
            e.samples as f64 / e.wall_s.max(1e-9),
            outcomes
        );
    }
    Ok(())
}
