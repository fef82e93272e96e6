//! `uuv-lab eval`: the paper's statistical experiment (Table 1) or a folder of scenarios.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, bail};
use uuv_inference::engine::process_kernels;
use uuv_inference::model::Model;
use uuv_inference::policy::{CnnPolicy, DqnPolicy, classical_by_name};
use uuv_lab::eval::{self, ReportMeta};
use uuv_lab::shard::Shard;

use super::common::Setup;
use uuv_lab::expert::Expert;
use uuv_lab::mission::{MissionPolicy, MissionSetup, SensorOnly};
use uuv_sonar::fls::SonarConfig;

/// Arguments of `uuv-lab eval`.
///
/// Runs one mission per map (or per scenario file) in parallel, one mission per rayon task,
/// each mission on one core (the CNN takes its batch-1 path), and prints the paper's Table 1
/// (success, average decision time, average path cost of the successful missions) plus what
/// it hides: collision / timeout / out-of-map counts, mean |yaw change|, yaw reversals per km
/// and the closest approach. Writes `DIR/results.json` (summary + every mission),
/// `DIR/results.md`, `DIR/results.png` (success and path-cost bars next to the paper's) and
/// `DIR/failures.png` (tracks of failed missions) or, for `--scenarios`, `DIR/tracks.png`.
/// Random maps use the evaluation seeds 0..MAPS (never used for learning maps). With
/// `--shard I/N` only every N-th mission runs and `DIR/results.json` is a partial result;
/// `uuv-lab merge` joins the N parts into exactly what one process writes.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Obstacle counts of the statistical experiment, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "30,50,80", conflicts_with = "scenarios")]
    pub obstacles: Vec<usize>,
    /// Random maps per obstacle count.
    #[arg(long, default_value_t = 300, conflicts_with = "scenarios")]
    pub maps: usize,
    /// Index of the first random map (maps use evaluation seeds FIRST..FIRST+MAPS), e.g. to
    /// keep a validation range apart from the reported 0..MAPS.
    #[arg(long, default_value_t = 0, conflicts_with = "scenarios")]
    pub first_map: usize,
    /// Make this many rectangles of every random map move (the statistical version of the
    /// paper's dynamic environment: `--obstacles 60 --moving 30`).
    #[arg(long, default_value_t = 0, conflicts_with = "scenarios")]
    pub moving: usize,
    /// Speed of the moving rectangles, m/s (default 8 kn, as the paper's); a comma-separated
    /// list runs one group per speed on the same maps (e.g. `0,1,2,4.1156`).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "4.115555555555556",
        conflicts_with = "scenarios"
    )]
    pub moving_speed_mps: Vec<f64>,
    /// Take the random maps from the learning maps reserved for tuning (seeds
    /// `uuv_lab::seeds::tuning_seed(FIRST..FIRST+MAPS)`) instead of the evaluation seeds: for
    /// tuning a planner's parameters (docs/baselines.md), never for reported figures.
    #[arg(long, conflicts_with = "scenarios")]
    pub tuning_maps: bool,
    /// Evaluate every `*.toml` scenario of this folder instead of random maps.
    #[arg(long)]
    pub scenarios: Option<PathBuf>,
    /// Policy: `cnn`, `drl` (the double-DQN baseline, at the vehicle's cruise speed),
    /// `expert`, or a classical policy (`straight`, `gap`, `vfh`, `apf`).
    #[arg(long)]
    pub policy: String,
    /// Parameter file of a classical planner (`vfh`, `apf`; e.g. config/policies/vfh.toml);
    /// default: its built-in parameters.
    #[arg(long)]
    pub policy_params: Option<PathBuf>,
    /// Model file for `--policy cnn` or `drl`; default: the policy's own model
    /// (`cnn`: models/default.safetensors, `drl`: models/drl.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Output folder (created if missing); default `target/eval/<policy>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Vehicle, controller and expert configuration.
    #[command(flatten)]
    pub setup: super::common::SetupArgs,
    /// Worker threads running missions (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Classify every collision by foresight: was the obstacle that hit ever returned by a
    /// beam, and could an omniscient planner taking over at its first sighting avoid it
    /// (docs/evaluation.md, "What is physically possible"; one replayed mission per collision).
    #[arg(long)]
    pub analyse_collisions: bool,
    /// Run only part I of N (0-based) of the missions (mission k belongs to part k % N) and
    /// write a partial `results.json` for `uuv-lab merge`; `auto` takes the part from a Slurm
    /// array task (SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT) or a Kubernetes Indexed Job
    /// (JOB_COMPLETION_INDEX / UUV_SHARD_COUNT).
    #[arg(long, value_name = "I/N|auto")]
    pub shard: Option<String>,
}

pub type Factory = Box<dyn Fn() -> Box<dyn MissionPolicy> + Sync>;

/// A fresh policy per mission: `policy` is `cnn` or `drl` (the model file `model`, default the
/// policy's own: [`super::common::model_path`]), `expert`, or a classical planner's name (with
/// its parameter file `policy_params`); checked once here.
pub fn policy_factory(
    policy: &str,
    model: Option<&std::path::Path>,
    policy_params: Option<&std::path::Path>,
    setup: &Setup,
) -> anyhow::Result<Factory> {
    let cruise = setup.vehicle.cruise_speed_mps;
    let model_file = super::common::model_path(policy, model);
    let model = model_file.as_deref().unwrap_or(std::path::Path::new(""));
    Ok(match policy {
        "cnn" => {
            let m =
                Model::load(model).with_context(|| format!("loading model {}", model.display()))?;
            CnnPolicy::new(m.clone()).with_context(|| format!("model {}", model.display()))?;
            let m = Arc::new(m);
            Box::new(move || {
                let p = CnnPolicy::new((*m).clone()).expect("model shape checked above");
                Box::new(SensorOnly(p)) as Box<dyn MissionPolicy>
            })
        }
        "drl" => {
            let m =
                Model::load(model).with_context(|| format!("loading model {}", model.display()))?;
            DqnPolicy::new(m.clone(), cruise)
                .with_context(|| format!("model {} for --policy drl", model.display()))?;
            let m = Arc::new(m);
            Box::new(move || {
                let p = DqnPolicy::new((*m).clone(), cruise).expect("model checked above");
                Box::new(SensorOnly(p)) as Box<dyn MissionPolicy>
            })
        }
        "expert" => {
            let (v, c, e) = (setup.vehicle.clone(), setup.control.clone(), setup.expert.clone());
            Box::new(move || Box::new(Expert::new(e.clone(), &v, &c)) as Box<dyn MissionPolicy>)
        }
        other => {
            // Built once to check the name and the parameter file, then cloned per mission.
            classical_by_name(other, &setup.vehicle, cruise, policy_params)
                .with_context(|| format!("--policy `{other}` (or `cnn`, `drl`, `expert`)"))?;
            let (name, vehicle, params) =
                (other.to_string(), setup.vehicle.clone(), policy_params.map(|p| p.to_path_buf()));
            Box::new(move || {
                let p = classical_by_name(&name, &vehicle, cruise, params.as_deref())
                    .expect("name and parameters checked above");
                Box::new(SensorOnly(p)) as Box<dyn MissionPolicy>
            })
        }
    })
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let shard = match &args.shard {
        None => None,
        Some(spec) => Some(Shard::parse(spec, &|k| std::env::var(k).ok())?),
    };
    let setup = args.setup.load()?;
    let expert = setup.expert.clone();
    if args.scenarios.is_none() && (args.obstacles.is_empty() || args.maps == 0) {
        bail!("--obstacles and --maps must name at least one map");
    }
    let cases = match &args.scenarios {
        Some(dir) => eval::scenario_cases(dir, setup.vehicle.hull_radius_m)?,
        None => {
            let moving: Vec<eval::MovingSpec> = if args.moving > 0 {
                args.moving_speed_mps
                    .iter()
                    .map(|&speed_mps| eval::MovingSpec { count: args.moving, speed_mps })
                    .collect()
            } else {
                Vec::new()
            };
            let seeds =
                if args.tuning_maps { eval::MapSeeds::Tuning } else { eval::MapSeeds::Evaluation };
            eval::statistical_cases_on(seeds, &args.obstacles, args.maps, args.first_map, &moving)?
        }
    };
    let model = super::common::model_path(&args.policy, args.model.as_deref());
    let make =
        policy_factory(&args.policy, model.as_deref(), args.policy_params.as_deref(), &setup)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let d = PathBuf::from("target/eval").join(&args.policy);
        match shard {
            Some(s) => d.join(format!("shard-{}-of-{}", s.index, s.count)),
            None => d,
        }
    });
    std::fs::create_dir_all(&out)
        .with_context(|| format!("creating output folder {}", out.display()))?;
    let base = MissionSetup {
        scenario: cases[0].scenario.clone(),
        vehicle: setup.vehicle,
        control: setup.control,
        sonar: SonarConfig::default(),
        sonar_seed: 0,
    };
    let meta = ReportMeta {
        policy: args.policy.clone(),
        model: model.clone(),
        source: match &args.scenarios {
            Some(d) => format!("scenario folder {}", d.display()),
            None => format!(
                "{} random maps per obstacle count ({}{}), {} {}..{}",
                args.maps,
                args.obstacles.iter().map(|n| n.to_string()).collect::<Vec<_>>().join(", "),
                if args.moving > 0 {
                    let v: Vec<String> =
                        args.moving_speed_mps.iter().map(|v| format!("{v:.2}")).collect();
                    format!("; {} moving at {} m/s", args.moving, v.join(" / "))
                } else {
                    String::new()
                },
                if args.tuning_maps {
                    "TUNING maps (learning seeds, uuv_lab::seeds::tuning_seed)"
                } else {
                    "evaluation seeds"
                },
                args.first_map,
                args.first_map + args.maps
            ),
        },
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("starting the mission thread pool")?;
    let to_run = shard.map_or(cases.len(), |s| s.len_of(cases.len()));
    let bar = indicatif::ProgressBar::new(to_run as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} missions ({eta} left)",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let keep_all = args.scenarios.is_some();
    if let Some(shard) = shard {
        // The CNN's model file, or a classical planner's parameter file: shards run with
        // different parameters must not merge.
        let model_bytes = if let Some(m) = &model {
            Some(std::fs::read(m).with_context(|| format!("reading model {}", m.display()))?)
        } else if let Some(p) = &args.policy_params {
            Some(
                std::fs::read(p)
                    .with_context(|| format!("reading policy parameters {}", p.display()))?,
            )
        } else {
            None
        };
        let kernels = matches!(args.policy.as_str(), "cnn" | "drl")
            .then(|| process_kernels().map(|k| k.family.to_string()).unwrap_or_default());
        let fingerprint = eval::EvalFingerprint::new(
            &args.policy,
            model_bytes.as_deref(),
            kernels,
            &meta.source,
            &cases,
            &base,
            &expert,
            keep_all,
            args.analyse_collisions,
        );
        let report = pool.install(|| {
            eval::evaluate_shard(&base, &cases, shard, make.as_ref(), fingerprint, meta, &bar)
        });
        bar.finish_and_clear();
        eval::write_report(&report, &out)?;
        println!(
            "shard {shard} of policy {} on {}: {} of {} missions in {:.1} s on {} threads; wrote \
             the partial result {} (join the shards with `uuv-lab merge`)",
            report.policy,
            report.source,
            report.missions.len(),
            cases.len(),
            report.wall_s,
            report.threads,
            out.join("results.json").display()
        );
        return Ok(());
    }
    let (report, runs) = pool.install(|| {
        eval::evaluate(&base, &cases, make.as_ref(), keep_all, args.analyse_collisions, meta, &bar)
    });
    bar.finish_and_clear();
    eval::write_report(&report, &out)?;
    let figs = eval::write_figures(&report, &runs, &cases, &out)?;
    println!("policy {} on {}", report.policy, report.source);
    print!("{}", eval::text_table(&report.groups));
    let cmp = eval::paper_comparison(&report.groups);
    if !cmp.is_empty() {
        println!("\nagainst the paper's Table 1:\n{cmp}");
    }
    let fs = eval::foresight_table(&report.groups);
    if !fs.is_empty() {
        println!("\ncollisions by foresight:\n{fs}");
    }
    println!(
        "{} missions in {:.1} s on {} threads; wrote {}, {}{}",
        report.missions.len(),
        report.wall_s,
        report.threads,
        out.join("results.json").display(),
        out.join("results.md").display(),
        figs.iter().map(|p| format!(", {}", p.display())).collect::<String>()
    );
    Ok(())
}
