//! `uuv-lab sweep`: a grid of evaluations as array tasks, gathered into one table and figure.

use anyhow::{Context, bail};
use clap::{Args as _, FromArgMatches};
use uuv_lab::shard::Shard;
use uuv_lab::sweep::{SweepConfig, comparison_table};

/// Arguments of `uuv-lab sweep`.
///
/// Reads a sweep file (`uuv_lab::sweep`: `name`, `out`, an `[eval]` table of `uuv-lab eval`
/// settings and a `[grid]` of the values that vary) and does one of: `--list` prints the grid
/// points (one per array task: `sbatch --array=0-(P-1)` or a Job of P completions); `--task
/// I|auto` runs point I's evaluation into OUT/point-I (`auto`: the Slurm array task or the
/// Kubernetes completion index, whose count must be the number of points); `--gather` reads
/// every point's results.json and writes OUT/sweep.md (success per group and point) and
/// OUT/sweep.png; `--all` runs every point here, then gathers.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The sweep file (TOML).
    #[arg(long)]
    pub config: std::path::PathBuf,
    /// Print the grid points.
    #[arg(long, conflicts_with_all = ["task", "gather", "all"])]
    pub list: bool,
    /// Run one grid point: its index, or `auto` (array task).
    #[arg(long, value_name = "I|auto", conflicts_with_all = ["gather", "all"])]
    pub task: Option<String>,
    /// Gather the points' results into one table and figure.
    #[arg(long)]
    pub gather: bool,
    /// Run every point in this process, one after another, then gather.
    #[arg(long)]
    pub all: bool,
}

fn run_point(cfg: &SweepConfig, index: usize) -> anyhow::Result<()> {
    let p = cfg.point(index)?;
    let mut argv: Vec<String> = vec!["eval".into()];
    argv.extend(p.eval.args());
    argv.extend(["--out".into(), p.out.display().to_string()]);
    println!("sweep {} point {}: {} (uuv-lab {})", cfg.name, p.index, p.label, argv.join(" "));
    let cmd = super::eval::Args::augment_args(clap::Command::new("eval"));
    let m = cmd
        .try_get_matches_from(&argv)
        .with_context(|| format!("sweep point {index} ({})", p.label))?;
    let a = super::eval::Args::from_arg_matches(&m)
        .with_context(|| format!("sweep point {index} ({})", p.label))?;
    super::eval::run(a).with_context(|| format!("sweep point {index} ({})", p.label))
}

fn gather(cfg: &SweepConfig) -> anyhow::Result<()> {
    let points = cfg.points();
    let mut reports = Vec::with_capacity(points.len());
    for p in &points {
        let r = uuv_lab::eval::load_report(&p.out)
            .with_context(|| format!("sweep point {} ({}) has no result yet", p.index, p.label))?;
        if r.shard.is_some() {
            bail!("{}: a shard's partial result; merge the shards first", p.out.display());
        }
        reports.push(r);
    }
    let table = comparison_table(&points, &reports);
    let md = cfg.out.join("sweep.md");
    std::fs::write(&md, format!("# Sweep `{}`\n\nSuccess per group (mean path cost of the successful missions):\n\n{table}", cfg.name))
        .with_context(|| format!("writing {}", md.display()))?;
    let png = cfg.out.join("sweep.png");
    let labels: Vec<String> = points.iter().map(|p| p.label.clone()).collect();
    uuv_lab::eval::write_comparison_png(&reports, &labels, &format!("sweep {}", cfg.name), &png)?;
    print!("{table}");
    println!("wrote {} and {}", md.display(), png.display());
    Ok(())
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = SweepConfig::load(&args.config)?;
    let points = cfg.points();
    if args.list {
        for p in &points {
            println!(
                "{}\t{}\tuuv-lab eval {} --out {}",
                p.index,
                p.label,
                p.eval.args().join(" "),
                p.out.display()
            );
        }
        println!(
            "{} points: sbatch --array=0-{} or completions: {}",
            points.len(),
            points.len() - 1,
            points.len()
        );
        return Ok(());
    }
    if let Some(t) = &args.task {
        let index = if t == "auto" {
            let s = Shard::from_env(&|k| std::env::var(k).ok())?;
            if s.count != points.len() {
                bail!(
                    "--task auto: the array has {} tasks but sweep `{}` has {} points",
                    s.count,
                    cfg.name,
                    points.len()
                );
            }
            s.index
        } else {
            t.parse().with_context(|| format!("--task `{t}`: expected a point index or `auto`"))?
        };
        return run_point(&cfg, index);
    }
    if args.all {
        for i in 0..points.len() {
            run_point(&cfg, i)?;
        }
        return gather(&cfg);
    }
    if args.gather {
        return gather(&cfg);
    }
    bail!("give one of --list, --task I|auto, --gather, --all")
}
