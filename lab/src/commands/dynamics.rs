//! `uuv-lab dynamics`: integrate a CSV of piecewise-constant thrust through the vehicle model
//! and write the state at every row's time. The logic is `uuv_dynamics::thrust_table`.

use std::path::PathBuf;

use anyhow::Context;
use uuv_dynamics::thrust_table::{format_trace, parse_thrust_table, run_thrust_table};
use uuv_dynamics::{DEFAULT_VEHICLE_PATH, State, VehicleParams};

/// Arguments of `uuv-lab dynamics`.
#[derive(Debug, clap::Args)]
#[command(after_help = "IN.csv: header `t,tau_u,tau_r` (s, N, N m), one row per change of \
    thrust; each row holds until the next row's time, and thrust beyond the vehicle's limits \
    is clamped. OUT.csv: header `t,x,y,psi,u,v,r` (s, m, m, rad, m/s, m/s, rad/s), one row \
    per IN row: the state at that time, the first being the initial state at the first row's \
    time. Model and presets: docs/vehicle-model.md.\n\nExample: uuv-lab dynamics --thrust \
    in.csv --out out.csv --initial 0,0,0,4.115,0,0")]
pub struct Args {
    /// Vehicle preset (TOML).
    #[arg(long, value_name = "FILE", default_value = DEFAULT_VEHICLE_PATH)]
    pub vehicle: PathBuf,
    /// Thrust table (CSV `t,tau_u,tau_r`).
    #[arg(long, value_name = "IN.csv")]
    pub thrust: PathBuf,
    /// Output state trace (CSV `t,x,y,psi,u,v,r`).
    #[arg(long, value_name = "OUT.csv")]
    pub out: PathBuf,
    /// RK4 substep (s), replacing the preset's `integration_step_s`.
    #[arg(long, value_name = "S")]
    pub dt: Option<f64>,
    /// Initial state x,y,psi,u,v,r (m, m, rad, m/s, m/s, rad/s); default: at rest at the origin.
    #[arg(long, value_name = "x,y,psi,u,v,r", allow_hyphen_values = true)]
    pub initial: Option<String>,
}

/// Parses `x,y,psi,u,v,r` (six finite numbers).
pub fn parse_initial(text: &str) -> anyhow::Result<State> {
    const NAMES: [&str; 6] = ["x", "y", "psi", "u", "v", "r"];
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    anyhow::ensure!(
        parts.len() == 6,
        "--initial: expected six numbers x,y,psi,u,v,r, got {} in {text:?}",
        parts.len()
    );
    let mut v = [0.0f64; 6];
    for (k, part) in parts.iter().enumerate() {
        let value: f64 = part.parse().map_err(|_| {
            anyhow::anyhow!("--initial: field `{}`: {part:?} is not a number", NAMES[k])
        })?;
        anyhow::ensure!(
            value.is_finite(),
            "--initial: field `{}`: {part:?} is not finite",
            NAMES[k]
        );
        v[k] = value;
    }
    Ok(State { x: v[0], y: v[1], psi: v[2], u: v[3], v: v[4], r: v[5] })
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut params = VehicleParams::load(&args.vehicle)?;
    if let Some(dt) = args.dt {
        params.integration_step_s = dt;
        params
            .validate(&format!("{} with --dt {dt}", args.vehicle.display()))
            .context("--dt: invalid integration step")?;
    }
    let initial = match &args.initial {
        Some(text) => parse_initial(text)?,
        None => State::default(),
    };
    let origin = args.thrust.display().to_string();
    let text = std::fs::read_to_string(&args.thrust)
        .with_context(|| format!("reading thrust table {origin}"))?;
    let rows = parse_thrust_table(&text, &origin)?;
    let trace = run_thrust_table(&params, &rows, initial);
    std::fs::write(&args.out, format_trace(&trace))
        .with_context(|| format!("writing {}", args.out.display()))?;
    tracing::info!(rows = trace.len(), out = %args.out.display(), "state trace written");
    Ok(())
}
