//! `uuv-lab plot` (not built yet: placeholder so the command table compiles).

/// Arguments of `uuv-lab plot`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs the command.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("uuv-lab plot is not built yet")
}
