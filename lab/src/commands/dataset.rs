//! `uuv-lab dataset` (not built yet: placeholder so the command table compiles).

/// Arguments of `uuv-lab dataset`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs the command.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("uuv-lab dataset is not built yet")
}
