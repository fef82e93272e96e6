//! `uuv-lab infer` (not built yet: placeholder so the command table compiles).

/// Arguments of `uuv-lab infer`.
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Runs the command.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("uuv-lab infer is not built yet")
}
