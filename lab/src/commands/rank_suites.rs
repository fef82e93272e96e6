//! `uuv-lab rank-suites`: which model is the default, by the suite's rule.

use std::path::{Path, PathBuf};

use anyhow::Context;
use uuv_lab::ranking;

/// Arguments of `uuv-lab rank-suites`.
///
/// Reads every `DIR/*/suite.json`, scores each suite by its mean success over all its groups,
/// ranks the suites of each policy, prints the table and writes it to `--out` (Markdown). A
/// suite with other groups or maps than the first of its policy, or a malformed report, is an
/// error naming the file. With `--check` nothing is written: the command fails unless `--out`
/// is current and each policy's default model (`models/default.safetensors` for `cnn`,
/// `models/drl.safetensors` for `drl`, under the working folder) has exactly the bytes of its
/// best suite's model file (docs/evaluation.md, "Which model is the default").
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the suite reports (one sub-folder per suite).
    #[arg(long, default_value = "results/suite")]
    pub dir: PathBuf,
    /// Markdown table; default `DIR/ranking.md`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Check instead of writing: `--out` is current and every default model is its policy's
    /// best.
    #[arg(long)]
    pub check: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let r = ranking::rank_dir(&args.dir)?;
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("ranking.md"));
    let md = ranking::markdown(&r);
    print!("{md}");
    if args.check {
        ranking::check_written(&r, &out)?;
        for line in ranking::check_defaults(&r, Path::new("."))? {
            println!("{line}");
        }
        println!("ok: {} is current", out.display());
    } else {
        std::fs::write(&out, &md).with_context(|| format!("writing {}", out.display()))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
