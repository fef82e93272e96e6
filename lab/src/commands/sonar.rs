//! `uuv-lab sonar`: the 80 FLS ranges seen from a pose in a scenario at a time, as JSON.

use std::path::PathBuf;

use anyhow::Context;
use shared_types::{BEAM_COUNT, Pose};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::scenario::Scenario;
use uuv_sonar::world::World;

/// Arguments of `uuv-lab sonar`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Prints one line {\"ranges_m\": [r0, ..., r79]}: beam 0 is the port-most \
    (-59.25 deg), beam 79 the starboard-most (+59.25 deg), 1.5 deg apart; 120 means no return, \
    0 that the sonar head is inside an obstacle.\n\nExample: uuv-lab sonar --scenario \
    scenarios/static-1.toml --pose 200,400,0")]
pub struct Args {
    /// Scenario file (TOML; schema in docs/scenario-format.md).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Sonar head pose: x north (m), y east (m), heading (deg from north towards east).
    #[arg(long, value_name = "X,Y,PSI_DEG", allow_hyphen_values = true)]
    pub pose: String,
    /// Simulated time (s) at which moving obstacles are placed.
    #[arg(long, value_name = "T", default_value_t = 0.0, allow_hyphen_values = true)]
    pub time: f64,
    /// Decision cycle number (selects the noise stream when noise is on).
    #[arg(long, default_value_t = 0)]
    pub cycle: u64,
    /// Range noise standard deviation (m); 0 = off.
    #[arg(long, value_name = "M", default_value_t = 0.0, allow_hyphen_values = true)]
    pub range_sigma: f64,
    /// Probability that a return is dropped (reads 120 m); 0 = off.
    #[arg(long, value_name = "P", default_value_t = 0.0, allow_hyphen_values = true)]
    pub dropout: f64,
    /// Probability that a beam reads a false return nearer than what it sees.
    #[arg(long, default_value_t = 0.0)]
    pub false_return: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Parses `X,Y,PSI_DEG` into a pose (heading converted to radians).
pub fn parse_pose(text: &str) -> anyhow::Result<Pose> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let bad = || {
        anyhow::anyhow!(
            "--pose: expected X,Y,PSI_DEG (three finite numbers separated by commas), got {text:?}"
        )
    };
    if parts.len() != 3 {
        return Err(bad());
    }
    let mut v = [0.0f64; 3];
    for (slot, p) in v.iter_mut().zip(&parts) {
        *slot = p.parse::<f64>().map_err(|_| bad())?;
        if !slot.is_finite() {
            return Err(bad());
        }
    }
    Ok(Pose { x_m: v[0], y_m: v[1], psi_rad: v[2].to_radians() })
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let pose = parse_pose(&args.pose)?;
    if !(args.time.is_finite() && args.time >= 0.0) {
        anyhow::bail!("--time: must be a finite number >= 0, got {}", args.time);
    }
    let cfg = SonarConfig {
        range_sigma_m: args.range_sigma,
        dropout_probability: args.dropout,
        false_return_probability: args.false_return,
    };
    cfg.validate().context("--range-sigma / --dropout / --false-return")?;
    let scenario = Scenario::load(&args.scenario)?;
    let mut world = World::new(&scenario);
    world.set_time(args.time);
    let sonar = Sonar::new(cfg, args.seed);
    let mut ranges = [0.0f32; BEAM_COUNT];
    sonar.scan(&world, pose, args.cycle, &mut ranges);
    // Serialised from f32, so each range prints as its shortest f32 form (e.g. 25.002142).
    #[derive(serde::Serialize)]
    struct Output<'a> {
        ranges_m: &'a [f32],
    }
    println!("{}", serde_json::to_string(&Output { ranges_m: &ranges })?);
    Ok(())
}
