//! `uuv-lab scenario`: validates a scenario file and draws its map as a PNG.

use std::path::PathBuf;

use uuv_sonar::scenario::Scenario;
use uuv_sonar::world::World;

/// Arguments of `uuv-lab scenario`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Draws north up (x north vertical, y east horizontal, metres): static \
    obstacles grey, moving ones orange with an arrow showing 10 s of motion, the start as a \
    triangle along its heading, the target circle. Prints a one-line summary.\n\nExample: \
    uuv-lab scenario --scenario scenarios/static-2.toml --png static-2.png")]
pub struct Args {
    /// Scenario file (TOML; schema in docs/scenario-format.md).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Output PNG file.
    #[arg(long, value_name = "OUT.png")]
    pub png: PathBuf,
    /// Simulated time (s) at which moving obstacles are drawn.
    #[arg(long, value_name = "T", default_value_t = 0.0, allow_hyphen_values = true)]
    pub time: f64,
    /// Also check that a vehicle circle of this radius (m) at the start clears every obstacle.
    #[arg(long, value_name = "M", default_value_t = 0.0, allow_hyphen_values = true)]
    pub hull_radius: f64,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.time.is_finite() && args.time >= 0.0) {
        anyhow::bail!("--time: must be a finite number >= 0, got {}", args.time);
    }
    if !(args.hull_radius.is_finite() && args.hull_radius >= 0.0) {
        anyhow::bail!("--hull-radius: must be a finite number >= 0, got {}", args.hull_radius);
    }
    let scenario = Scenario::load_for_hull(&args.scenario, args.hull_radius)?;
    let mut world = World::new(&scenario);
    world.set_time(args.time);
    let caption = format!("{} (t = {} s)", scenario.name, args.time);
    uuv_lab::figures::map_png(&args.png, &world, &caption)?;
    let moving = (0..world.obstacle_count()).filter(|&i| world.obstacle_velocity(i) != [0.0; 2]);
    println!(
        "{}: {} obstacles ({} moving), map {} m x {} m, wrote {}",
        scenario.name,
        world.obstacle_count(),
        moving.count(),
        scenario.map.width_m,
        scenario.map.height_m,
        args.png.display()
    );
    Ok(())
}
