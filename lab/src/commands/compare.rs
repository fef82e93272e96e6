//! `uuv-lab compare`: success per group of several evaluations in one figure.

use std::path::PathBuf;

use anyhow::{Context, bail};
use uuv_lab::eval;

/// Arguments of `uuv-lab compare`.
///
/// Reads the `results.json` of several `uuv-lab eval` runs (files or their folders) and draws
/// their success per group as lines, one line per run, e.g. the success of each policy over
/// the obstacle speeds of a dynamic sweep. Prints the same numbers as a table.
///
/// Example: `uuv-lab compare --results results/dynamic/cnn,results/dynamic/expert --png cmp.png`
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Evaluation results (results.json files or the folders holding them), comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub results: Vec<PathBuf>,
    /// Legend labels, comma-separated, one per result (default: each run's policy).
    #[arg(long, value_delimiter = ',')]
    pub labels: Vec<String>,
    /// Figure title.
    #[arg(long, default_value = "success per group")]
    pub title: String,
    /// Output PNG.
    #[arg(long)]
    pub png: PathBuf,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !args.labels.is_empty() && args.labels.len() != args.results.len() {
        bail!("--labels: {} labels for {} results", args.labels.len(), args.results.len());
    }
    let reports = args
        .results
        .iter()
        .map(|p| eval::load_report(p).with_context(|| format!("--results {}", p.display())))
        .collect::<anyhow::Result<Vec<_>>>()?;
    eval::write_comparison_png(&reports, &args.labels, &args.title, &args.png)?;
    for (i, r) in reports.iter().enumerate() {
        let label = args.labels.get(i).unwrap_or(&r.policy);
        let cells: Vec<String> =
            r.groups.iter().map(|g| format!("{}: {:.1} %", g.group, g.success_pct)).collect();
        println!("{label}: {}", cells.join(", "));
    }
    println!("wrote {}", args.png.display());
    Ok(())
}
