//! `uuv-lab mission`: one in-process mission, its trace CSV, figure and a one-line summary.

use std::path::{Path, PathBuf};

use super::common::Setup;

use anyhow::{Context, bail};
use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::model::Model;
use uuv_inference::policy::{CnnPolicy, DqnPolicy, classical_by_name};
use uuv_lab::expert::{Expert, ExpertConfig};
use uuv_lab::mission::{
    DynPolicy, MissionPolicy, MissionSetup, SensorOnly, run_mission, write_mission_png,
    write_trace_csv,
};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::{Scenario, learning_map};

/// Arguments of `uuv-lab mission`.
///
/// Writes `DIR/trace.csv` (one row per decision: cycle, time_s, x_m, y_m, psi_rad, u_mps,
/// v_mps, r_radps, yaw_delta_rad, speed_cmd_mps, heading_setpoint_rad, clearance_m,
/// target_distance_m, min_range_m, decision_ns) and `DIR/mission.png` (track over the map and
/// yaw change against time), and prints one summary line: outcome, path length, duration,
/// minimum clearance, mean |yaw change|, yaw reversals per km, mean decision time.
/// The mission ends on reaching the target, a collision, leaving the map, or the scenario's
/// `time_limit_s` (default 600 s).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario TOML file, `learning:N:SEED` for the paper's learning map with N obstacles,
    /// or `dynamic:N:M:SEED` for that map with M of them moving at 8 kn.
    #[arg(long)]
    pub scenario: String,
    /// Policy: `cnn`, `drl` (the double-DQN baseline, at cruise speed), `expert`, or a
    /// classical policy (`straight`, `gap`, `vfh`, `apf`).
    #[arg(long)]
    pub policy: String,
    /// Parameter file of a classical planner (`vfh`, `apf`; e.g. config/policies/vfh.toml);
    /// default: its built-in parameters.
    #[arg(long)]
    pub policy_params: Option<PathBuf>,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Model file for `--policy cnn` or `drl`; default: the policy's own model (`cnn`:
    /// models/default.safetensors, `drl`: models/drl.safetensors).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Vehicle, controller and expert configuration.
    #[command(flatten)]
    pub setup: super::common::SetupArgs,
    /// Seed of the sonar noise (noise is off by default, so this only matters with noise).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Parses `--scenario`: a file, `learning:N:SEED`, or `dynamic:N:M:SEED` (N rectangles of
/// which M move at 8 kn, [`uuv_sonar::scenario::dynamic_map`]).
pub fn load_scenario(spec: &str, hull_radius_m: f64) -> anyhow::Result<Scenario> {
    if let Some(rest) = spec.strip_prefix("dynamic:") {
        let parts: Vec<&str> = rest.split(':').collect();
        let [n, m, seed] = parts[..] else {
            bail!("--scenario `{spec}`: expected dynamic:N:M:SEED");
        };
        let n: usize =
            n.parse().with_context(|| format!("--scenario `{spec}`: obstacle count N"))?;
        let m: usize = m.parse().with_context(|| format!("--scenario `{spec}`: moving count M"))?;
        let seed: u64 = seed.parse().with_context(|| format!("--scenario `{spec}`: SEED"))?;
        if n > uuv_sonar::scenario::MAX_RANDOM_COUNT || m > n {
            bail!("--scenario `{spec}`: need M <= N <= {}", uuv_sonar::scenario::MAX_RANDOM_COUNT);
        }
        return Ok(uuv_sonar::scenario::dynamic_map(
            n,
            m,
            uuv_sonar::scenario::EIGHT_KNOTS_MPS,
            seed,
        ));
    }
    if let Some(rest) = spec.strip_prefix("learning:") {
        let (n, seed) = rest
            .split_once(':')
            .with_context(|| format!("--scenario `{spec}`: expected learning:N:SEED"))?;
        let n: usize =
            n.parse().with_context(|| format!("--scenario `{spec}`: obstacle count N"))?;
        let seed: u64 = seed.parse().with_context(|| format!("--scenario `{spec}`: SEED"))?;
        if n > uuv_sonar::scenario::MAX_RANDOM_COUNT {
            bail!(
                "--scenario `{spec}`: at most {} obstacles",
                uuv_sonar::scenario::MAX_RANDOM_COUNT
            );
        }
        return Ok(learning_map(n, seed));
    }
    let path = Path::new(spec);
    let s = Scenario::load(path).with_context(|| format!("loading scenario {spec}"))?;
    s.validate(hull_radius_m)
        .with_context(|| format!("scenario {spec} with this vehicle's hull"))?;
    Ok(s)
}

/// Builds the policy named `name` (`cnn` and `drl` from `model`, default the policy's own:
/// [`super::common::model_path`]).
pub fn make_policy(
    name: &str,
    model: Option<&Path>,
    expert: &ExpertConfig,
    vehicle: &VehicleParams,
    control: &ControllerConfig,
    cruise_speed_mps: f64,
    policy_params: Option<&Path>,
) -> anyhow::Result<Box<dyn MissionPolicy>> {
    let model_file = super::common::model_path(name, model);
    let model = model_file.as_deref().unwrap_or(Path::new(""));
    Ok(match name {
        "expert" => Box::new(Expert::new(expert.clone(), vehicle, control)),
        "cnn" => {
            let m =
                Model::load(model).with_context(|| format!("loading model {}", model.display()))?;
            let p = CnnPolicy::new(m).with_context(|| format!("model {}", model.display()))?;
            Box::new(SensorOnly(p))
        }
        "drl" => {
            let m =
                Model::load(model).with_context(|| format!("loading model {}", model.display()))?;
            let p = DqnPolicy::new(m, cruise_speed_mps)
                .with_context(|| format!("model {} for --policy drl", model.display()))?;
            Box::new(SensorOnly(p))
        }
        other => {
            let p = classical_by_name(other, vehicle, cruise_speed_mps, policy_params)
                .with_context(|| format!("--policy `{other}` (or `cnn`, `drl`, `expert`)"))?;
            Box::new(SensorOnly(DynPolicy(p)))
        }
    })
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Setup { vehicle, control, expert } = args.setup.load()?;
    let scenario = load_scenario(&args.scenario, vehicle.hull_radius_m)?;
    let cruise = if scenario.start.speed_mps > 0.0 {
        scenario.start.speed_mps
    } else {
        vehicle.cruise_speed_mps
    };
    let mut policy = make_policy(
        &args.policy,
        args.model.as_deref(),
        &expert,
        &vehicle,
        &control,
        cruise,
        args.policy_params.as_deref(),
    )?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating output folder {}", args.out.display()))?;
    let setup = MissionSetup {
        scenario,
        vehicle,
        control,
        sonar: SonarConfig::default(),
        sonar_seed: args.seed,
    };
    let result = run_mission(&setup, &mut policy);
    let csv = args.out.join("trace.csv");
    write_trace_csv(&result, &csv).with_context(|| format!("writing {}", csv.display()))?;
    let png = args.out.join("mission.png");
    let caption = format!("{} / {}", setup.scenario.name, args.policy);
    write_mission_png(&png, &setup.scenario, &[(args.policy.as_str(), &result)], &caption)
        .with_context(|| format!("writing {}", png.display()))?;
    let m = result.metrics();
    println!(
        "{}: {} path {:.1} m, duration {:.1} s, min clearance {:.2} m, mean |yaw change| {:.2} deg, \
         {:.2} yaw reversals/km, decision {:.0} us mean ({} decisions); wrote {} and {}",
        setup.scenario.name,
        m.outcome,
        m.path_length_m,
        m.duration_s,
        m.min_clearance_m,
        m.mean_abs_yaw_delta_deg,
        m.yaw_reversals_per_km,
        m.mean_decision_us,
        m.decisions,
        csv.display(),
        png.display()
    );
    Ok(())
}
