//! `uuv-lab infer`: run the CNN on JSON lines from stdin, one decision per line.
//!
//! Input, one JSON object per line (T = the model's history length, 10; oldest first):
//! `{"sonar_m": [[80 ranges] x T], "target_bearing_rad": a, "target_distance_m": d,
//!   "feedback": [[yaw_delta_rad, speed_mps] x T]}`.
//! Output, one line per good input line, in order:
//! `{"yaw_delta_rad": .., "speed_mps": ..}` (the de-normalised network output, which the
//! tanh output layer keeps inside the model's command limits).
//! A bad line (invalid JSON, unknown key, wrong lengths, NaN/infinite or negative values)
//! gets `error: line N: ...` on stderr and no output; the other lines are still answered.
//! Blank lines are skipped. The exit status is non-zero if any line was bad.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use anyhow::Context;
use serde::Serialize;
use uuv_inference::Model;
use uuv_lab::infer_input::parse_line;

/// Arguments of `uuv-lab infer`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Input (stdin), one JSON object per line, oldest scan first:\n  \
    {\"sonar_m\": [[80 ranges] x 10], \"target_bearing_rad\": a, \"target_distance_m\": d, \
    \"feedback\": [[yaw_delta_rad, speed_mps] x 10]}\n\
    Output (stdout), one line per good input line: {\"yaw_delta_rad\": .., \"speed_mps\": ..}\n\
    Bad lines are reported on stderr with their line number; exit status 1 if any.")]
pub struct Args {
    /// Model file (safetensors, docs/model-format.md).
    #[arg(long, default_value = uuv_inference::DEFAULT_MODEL_PATH)]
    pub model: PathBuf,
}

/// One output line.
#[derive(Debug, Serialize)]
struct Response {
    yaw_delta_rad: f32,
    speed_mps: f32,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let model = Model::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let c = model.network().config();
    let (h, t) = (c.input_height, c.input_width);
    anyhow::ensure!(
        c.side_inputs == 2 + 2 * t && c.outputs == 2,
        "{}: model side inputs {} / outputs {} are not the policy layout (2 + 2T, 2)",
        args.model.display(),
        c.side_inputs,
        c.outputs
    );
    let mut ws = model.workspace();
    let mut grid = vec![0.0f32; h * t];
    let mut side = vec![0.0f32; c.side_inputs];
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
        match parse_line(&line, h, t, &mut grid, &mut side) {
            Ok(()) => {
                let mut y = [0.0f32; 2];
                model.forward(&mut ws, &grid, &side, &mut y);
                let resp = Response { yaw_delta_rad: y[0], speed_mps: y[1] };
                writeln!(out, "{}", serde_json::to_string(&resp)?).context("writing stdout")?;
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
