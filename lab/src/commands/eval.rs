//! `uuv-lab eval` (not built yet: placeholder so the command table compiles).

/// Arguments of `uuv-lab eval`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs the command.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("uuv-lab eval is not built yet")
}
