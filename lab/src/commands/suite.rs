//! `uuv-lab suite`: the whole evaluation suite of one policy into one report.

use std::path::PathBuf;

use anyhow::Context;
use uuv_lab::mission::MissionSetup;
use uuv_lab::suite::{self, SuiteConfig, SuiteReport};
use uuv_sonar::fls::SonarConfig;

/// Arguments of `uuv-lab suite`.
///
/// Runs, for one policy, the paper's Table 1 (30 / 50 / 80 static rectangles), the same
/// counts with rotated rectangles, the dynamic experiment (60 rectangles, 30 moving, at each
/// `--speeds-mps`, collisions classified), the Table 1 maps through the noisy sonar, and the
/// designed scenarios; writes `suite.json`, `suite.md` and `suite.png` into `--out`
/// (docs/evaluation.md, "The evaluation suite").
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `cnn` or `drl` (the model of --model), `expert`, or a classical planner (`vfh`, `apf`,
    /// `gap`, `straight`).
    #[arg(long, required_unless_present = "replot", default_value = "")]
    pub policy: String,
    /// Model file of `cnn` or `drl`; default: the policy's own model (`cnn`:
    /// models/default.safetensors, `drl`: models/drl.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Parameter file of a classical planner.
    #[arg(long)]
    pub policy_params: Option<PathBuf>,
    /// Random maps per group.
    #[arg(long, default_value_t = 300)]
    pub maps: usize,
    /// Index of the first map (evaluation seeds).
    #[arg(long, default_value_t = 0)]
    pub first_map: usize,
    /// Speeds of the dynamic section, m/s.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2,3,4.115555555555556")]
    pub speeds_mps: Vec<f64>,
    /// Range noise of the noise section, metres (one sigma).
    #[arg(long, default_value_t = suite::NOISE_LEVELS.range_sigma_m)]
    pub range_sigma: f64,
    /// Missed-return probability of the noise section.
    #[arg(long, default_value_t = suite::NOISE_LEVELS.dropout_probability)]
    pub dropout: f64,
    /// False-return probability per beam of the noise section.
    #[arg(long, default_value_t = suite::NOISE_LEVELS.false_return_probability)]
    pub false_return: f64,
    /// Folder of designed scenarios.
    #[arg(long, default_value = "scenarios")]
    pub scenarios: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Vehicle, controller and expert configuration.
    #[command(flatten)]
    pub setup: super::common::SetupArgs,
    /// Mission threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run nothing: rewrite `suite.md` and `suite.png` from the `suite.json` in `--out`.
    #[arg(long)]
    pub replot: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.replot {
        let report = suite::load_suite(&args.out.join("suite.json"))?;
        suite::write_suite(&report, &args.out)?;
        println!("rewrote {}/suite.{{md,png}}", args.out.display());
        return Ok(());
    }
    let setup = args.setup.load()?;
    let model = super::common::model_path(&args.policy, args.model.as_deref());
    let make = super::eval::policy_factory(
        &args.policy,
        model.as_deref(),
        args.policy_params.as_deref(),
        &setup,
    )?;
    let cfg = SuiteConfig {
        maps: args.maps,
        first_map: args.first_map,
        speeds_mps: args.speeds_mps.clone(),
        noise: SonarConfig {
            range_sigma_m: args.range_sigma,
            dropout_probability: args.dropout,
            false_return_probability: args.false_return,
        },
        scenarios: Some(args.scenarios.clone()),
        ..SuiteConfig::default()
    };
    let first = uuv_sonar::scenario::learning_map(30, 0);
    let base = MissionSetup {
        scenario: first,
        vehicle: setup.vehicle.clone(),
        control: setup.control.clone(),
        sonar: SonarConfig::default(),
        sonar_seed: 0,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("starting the mission thread pool")?;
    let bar = indicatif::ProgressBar::new(0).with_style(
        indicatif::ProgressStyle::with_template(
            "{msg:10} {elapsed_precise} [{bar:40}] {pos}/{len} missions ({eta} left)",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let sections = pool.install(|| {
        suite::run_suite(
            &base,
            &cfg,
            make.as_ref(),
            setup.vehicle.hull_radius_m,
            &bar,
            &mut |name, n| {
                bar.set_message(name.to_string());
                bar.set_position(0);
                bar.set_length(n as u64);
            },
        )
    })?;
    bar.finish_and_clear();
    let report = SuiteReport {
        policy: args.policy.clone(),
        model,
        config: cfg,
        threads: pool.current_num_threads(),
        sections,
    };
    suite::write_suite(&report, &args.out)?;
    for s in &report.sections {
        let groups: Vec<String> =
            s.groups.iter().map(|g| format!("{} {:.1} %", g.group, g.success_pct)).collect();
        println!("{:9} {:6.1} s  {}", s.name, s.wall_s, groups.join(" | "));
    }
    println!("wrote {}/suite.{{json,md,png}}", args.out.display());
    Ok(())
}
