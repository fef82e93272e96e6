//! `uuv-lab infer`: run a model file on JSON lines from stdin, one answer per line.
//!
//! Two input forms (`docs/model-format.md`, "Running a model: `uuv-lab infer`"; the parsing
//! and the answer are `uuv_lab::infer_input`):
//! - the policy form (default): what a policy sees, T = 10 scans oldest first,
//!   `{"sonar_m": [[80 ranges] x T], "target_bearing_rad": a, "target_distance_m": d,
//!   "feedback": [[yaw_delta_rad, speed_mps] x T], "poses": [{"x_m", "y_m", "psi_rad"} x T],
//!   "sim_time_s": [T times]}` (`poses` required by a motion-aware model, format version 2;
//!   `sim_time_s` optional: one scan per second); answered with `{"yaw_delta_rad",
//!   "speed_mps"}` (a DQN file: `{"yaw_delta_rad", "q_values"}`), plus with `--emit-inputs`
//!   the network input (`inputs`, a raw-form line) and the predicted scans;
//! - the raw form (`--raw`, any model): `{"grid_m": [[W values] x H], "side": [S values]}`,
//!   the network's input as the architecture says; answered with `{"outputs": [..]}`.
//!
//! A bad line (invalid JSON, unknown key, wrong lengths, missing poses, NaN/infinite or
//! out-of-range values) gets `error: line N: ...` naming the field on stderr and no output;
//! the other lines are still answered. Blank lines are skipped. The exit status is non-zero
//! if any line was bad.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use anyhow::Context;
use uuv_inference::Model;
use uuv_lab::infer_input::Infer;

/// Arguments of `uuv-lab infer`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Input (stdin), one JSON object per line, oldest scan first \
    (docs/model-format.md, \"Running a model\"):\n  \
    policy form: {\"sonar_m\": [[80 ranges] x 10], \"target_bearing_rad\": a, \
    \"target_distance_m\": d, \"feedback\": [[yaw_delta_rad, speed_mps] x 10], \
    \"poses\": [{\"x_m\": x, \"y_m\": y, \"psi_rad\": psi} x 10], \"sim_time_s\": [10 times]}\n    \
    (poses: required by a motion-aware model, format version 2, whose tracker runs on the \
    line's scans; sim_time_s: optional, default one scan per second)\n  \
    raw form (--raw): {\"grid_m\": [[W values] x H], \"side\": [S values]}\n\
    Output (stdout), one line per good input line: {\"yaw_delta_rad\": .., \"speed_mps\": ..} \
    (a DQN file: {\"yaw_delta_rad\": .., \"q_values\": [..]}; --emit-inputs adds \"inputs\", a \
    raw-form line, and for version 2 \"predicted_horizons_s\" and \"predicted_m\"); with --raw \
    {\"outputs\": [..]}.\n\
    Bad lines are reported on stderr with their line number and field; exit status 1 if any.")]
pub struct Args {
    /// Model file (safetensors, docs/model-format.md), format version 1 or 2.
    #[arg(long, default_value = uuv_inference::DEFAULT_MODEL_PATH)]
    pub model: PathBuf,
    /// Read the network's input as is (`grid_m` [H][W] in metres, `side`), for any model.
    #[arg(long)]
    pub raw: bool,
    /// Add the assembled network input (and a version-2 model's predicted scans) to every
    /// answer (policy form).
    #[arg(long, conflicts_with = "raw")]
    pub emit_inputs: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let model = Model::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let mut infer = Infer::new(model, args.raw, args.emit_inputs)
        .with_context(|| format!("model {}", args.model.display()))?;
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let (mut bad, mut total) = (0usize, 0usize);
    for (i, line) in stdin.lock().lines().enumerate() {
        let n = i + 1;
        let line = line.with_context(|| format!("reading stdin line {n}"))?;
        if line.trim().is_empty() {
            continue;
        }
        total += 1;
        match infer.answer(&line) {
            Ok(answer) => {
                writeln!(out, "{answer}").context("writing stdout")?;
                out.flush().context("writing stdout")?;
            }
            Err(e) => {
                bad += 1;
                eprintln!("error: line {n}: {}", shared_types::ipc::error_line(e.as_ref()));
            }
        }
    }
    anyhow::ensure!(bad == 0, "{bad} of {total} input lines were bad (see the errors above)");
    Ok(())
}
