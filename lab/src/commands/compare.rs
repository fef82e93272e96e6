//! `uuv-lab compare`: several evaluations' success per group in one figure, or several
//! policies flown on one scenario (tracks over the map and yaw-change curves, the paper's
//! Figures 5 and 6).

use std::path::PathBuf;

use anyhow::{Context, bail};
use uuv_lab::eval;
use uuv_lab::mission::{MissionSetup, run_policies, write_mission_png};
use uuv_sonar::fls::SonarConfig;

use super::common::Setup;

/// Arguments of `uuv-lab compare`.
///
/// With `--results`: reads the `results.json` of several `uuv-lab eval` runs (files or their
/// folders) and draws their success per group as lines, one line per run, e.g. the success of
/// each policy over the obstacle speeds of a dynamic sweep. Prints the same numbers as a table.
///
/// With `--scenario`: flies each policy of `--policies` once on that scenario (in-process,
/// noise-free sonar) and draws every track over the map and every yaw-change curve in one
/// figure (the paper's Figures 5 and 6); prints one summary line per policy.
///
/// Examples: `uuv-lab compare --results results/dynamic/cnn,results/dynamic/expert --png cmp.png`,
/// `uuv-lab compare --scenario scenarios/static-1.toml --policies cnn,vfh,apf,gap --png f5.png`
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Evaluation results (results.json files or the folders holding them), comma-separated.
    #[arg(long, value_delimiter = ',', required_unless_present = "scenario")]
    pub results: Vec<PathBuf>,
    /// Legend labels, comma-separated, one per result (default: each run's policy).
    #[arg(long, value_delimiter = ',', conflicts_with = "scenario")]
    pub labels: Vec<String>,
    /// Figure title (default: "success per group", or the scenario's name).
    #[arg(long)]
    pub title: Option<String>,
    /// Fly the policies of `--policies` on this scenario (a file, `learning:N:SEED` or
    /// `dynamic:N:M:SEED`) instead of comparing evaluations.
    #[arg(long, conflicts_with = "results")]
    pub scenario: Option<String>,
    /// Policies for `--scenario`, comma-separated (`cnn`, `drl`, `expert`, `straight`, `gap`,
    /// `vfh`, `apf`; the classical planners with their built-in parameters); at most 5.
    #[arg(long, value_delimiter = ',', default_value = "cnn,vfh,apf,gap")]
    pub policies: Vec<String>,
    /// Model file for `cnn` in `--policies` (default models/default.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Model file for `drl` in `--policies` (default models/drl.safetensors).
    #[arg(long)]
    pub drl_model: Option<PathBuf>,
    /// Vehicle, controller and expert configuration (for `--scenario`).
    #[command(flatten)]
    pub setup: super::common::SetupArgs,
    /// Output PNG.
    #[arg(long)]
    pub png: PathBuf,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(spec) = &args.scenario {
        return fly(&args, spec);
    }
    if !args.labels.is_empty() && args.labels.len() != args.results.len() {
        bail!("--labels: {} labels for {} results", args.labels.len(), args.results.len());
    }
    let reports = args
        .results
        .iter()
        .map(|p| eval::load_report(p).with_context(|| format!("--results {}", p.display())))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let title = args.title.as_deref().unwrap_or("success per group");
    eval::write_comparison_png(&reports, &args.labels, title, &args.png)?;
    for (i, r) in reports.iter().enumerate() {
        let label = args.labels.get(i).unwrap_or(&r.policy);
        let cells: Vec<String> =
            r.groups.iter().map(|g| format!("{}: {:.1} %", g.group, g.success_pct)).collect();
        println!("{label}: {}", cells.join(", "));
    }
    println!("wrote {}", args.png.display());
    Ok(())
}

/// `--scenario`: every policy on one scenario, one figure.
fn fly(args: &Args, spec: &str) -> anyhow::Result<()> {
    if args.policies.is_empty() || args.policies.len() > 5 {
        bail!("--policies: give 1 to 5 policies, got {}", args.policies.len());
    }
    let Setup { vehicle, control, expert } = args.setup.load()?;
    let scenario = super::mission::load_scenario(spec, vehicle.hull_radius_m)?;
    // As `uuv-lab mission`: the scenario's start speed is the classical policies' cruise.
    let cruise = if scenario.start.speed_mps > 0.0 {
        scenario.start.speed_mps
    } else {
        vehicle.cruise_speed_mps
    };
    let policies = args
        .policies
        .iter()
        .map(|name| {
            // Each policy's own default model unless given.
            let model = if name == "drl" { &args.drl_model } else { &args.model };
            let p = super::mission::make_policy(
                name,
                model.as_deref(),
                &expert,
                &vehicle,
                &control,
                cruise,
                None,
            )?;
            Ok((name.clone(), p))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let setup =
        MissionSetup { scenario, vehicle, control, sonar: SonarConfig::default(), sonar_seed: 0 };
    let results = run_policies(&setup, policies);
    let title = args
        .title
        .clone()
        .unwrap_or_else(|| format!("{}: {}", setup.scenario.name, args.policies.join(" / ")));
    let series: Vec<(&str, &uuv_lab::mission::MissionResult)> =
        results.iter().map(|(l, r)| (l.as_str(), r)).collect();
    write_mission_png(&args.png, &setup.scenario, &series, &title)
        .with_context(|| format!("writing {}", args.png.display()))?;
    for (label, r) in &results {
        let m = r.metrics();
        println!(
            "{label}: {} path {:.1} m, duration {:.1} s, min clearance {:.2} m, mean |yaw change| \
             {:.2} deg, {:.2} yaw reversals/km",
            m.outcome,
            m.path_length_m,
            m.duration_s,
            m.min_clearance_m,
            m.mean_abs_yaw_delta_deg,
            m.yaw_reversals_per_km
        );
    }
    println!("wrote {}", args.png.display());
    Ok(())
}
