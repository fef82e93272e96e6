//! `uuv-lab merge`: joins the partial results of a sharded `eval` or `dataset` run.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use uuv_lab::{dataset, eval};

/// Arguments of `uuv-lab merge`.
///
/// Joins the partial results of `uuv-lab eval --shard I/N` (folders holding a partial
/// `results.json`) into the `results.json`, `results.md` and figures one process writes, or
/// the partial rounds of `uuv-lab dataset --shard I/N` (folders holding `partial.json`) into
/// one dataset with one manifest (a new folder for round 0, the dataset of rounds 0..R for
/// round R). Every shard 0..N-1 of one run must be given exactly once; shards of another run
/// (other seeds, model, policy, configuration or build) are refused, naming the shard.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The shards' folders (any order).
    #[arg(long, num_args = 1.., required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output folder of the merged result.
    #[arg(long)]
    pub out: PathBuf,
    /// Afterwards, check that the merged result equals this folder's (a single-process run of
    /// the same command) apart from wall-clock fields; exit 1 naming the first difference.
    #[arg(long)]
    pub compare_to: Option<PathBuf>,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let is_eval = |d: &PathBuf| d.join("results.json").is_file();
    let is_data = |d: &PathBuf| d.join(dataset::PARTIAL_FILE).is_file();
    if let Some(d) = args.inputs.iter().find(|d| !is_eval(d) && !is_data(d)) {
        bail!(
            "{}: holds neither a partial evaluation (results.json) nor a partial dataset ({})",
            d.display(),
            dataset::PARTIAL_FILE
        );
    }
    if args.inputs.iter().all(is_eval) {
        let parts = args
            .inputs
            .iter()
            .map(|d| eval::load_report(d).map(|r| (d.clone(), r)))
            .collect::<Result<Vec<_>, _>>()?;
        let merged = eval::merge_reports(&parts)?;
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating output folder {}", args.out.display()))?;
        eval::write_report(&merged.report, &args.out)?;
        let figs = eval::write_figures_from_tracks(
            &merged.report,
            &merged.tracks,
            merged.all_kept,
            &args.out,
        )?;
        println!(
            "merged {} shards: {} missions of policy {} on {}",
            parts.len(),
            merged.report.missions.len(),
            merged.report.policy,
            merged.report.source
        );
        print!("{}", eval::text_table(&merged.report.groups));
        println!(
            "shard wall times {} s; merge {:.2} s; wrote {}, {}{}",
            merged.shard_wall_s.iter().map(|w| format!("{w:.1}")).collect::<Vec<_>>().join(" / "),
            started.elapsed().as_secs_f64(),
            args.out.join("results.json").display(),
            args.out.join("results.md").display(),
            figs.iter().map(|p| format!(", {}", p.display())).collect::<String>()
        );
        if let Some(other) = &args.compare_to {
            eval::compare_outputs(&args.out, other)?;
            println!(
                "{} equals {} apart from wall-clock fields (results.json, figures)",
                args.out.display(),
                other.display()
            );
        }
    } else if args.inputs.iter().all(is_data) {
        let e = dataset::merge_rounds(&args.inputs, &args.out)
            .with_context(|| format!("merging into {}", args.out.display()))?;
        println!(
            "merged {} shards into round {} of {}: {} samples from {} maps (seeds {}..={}); merge {:.2} s",
            args.inputs.len(),
            e.round,
            args.out.display(),
            e.samples,
            e.episodes,
            e.first_map_seed,
            e.last_map_seed,
            started.elapsed().as_secs_f64()
        );
        if let Some(other) = &args.compare_to {
            dataset::compare_datasets(&args.out, other)?;
            println!(
                "{} equals {} apart from wall-clock fields (manifest, every tensor)",
                args.out.display(),
                other.display()
            );
        }
    } else {
        bail!("--inputs mixes partial evaluations and partial datasets");
    }
    Ok(())
}
