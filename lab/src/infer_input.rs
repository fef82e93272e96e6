//! The input lines of `uuv-lab infer` (one JSON object per line, see `uuv-lab infer --help`):
//! parsing and validation into the network input, kept in the library so the property tests
//! (`lab/tests/infer_props.rs`) can feed it arbitrary lines.

use anyhow::Context;
use serde::Deserialize;

/// One input line.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    sonar_m: Vec<Vec<f32>>,
    target_bearing_rad: f32,
    target_distance_m: f32,
    feedback: Vec<[f32; 2]>,
}

/// Parses and validates one line into the network input of a model with `h` beams and `t`
/// scans: `grid` (`h * t`, beam-major) and `side` (`2 + 2 t`). Any line gives `Ok` or an error
/// naming the field; `grid` and `side` must have those lengths (a shorter buffer panics).
pub fn parse_line(
    line: &str,
    h: usize,
    t: usize,
    grid: &mut [f32],
    side: &mut [f32],
) -> anyhow::Result<()> {
    let r: Request = serde_json::from_str(line).context("invalid JSON request")?;
    anyhow::ensure!(
        r.sonar_m.len() == t,
        "`sonar_m` has {} scans, the model needs {t}",
        r.sonar_m.len()
    );
    for (k, scan) in r.sonar_m.iter().enumerate() {
        anyhow::ensure!(
            scan.len() == h,
            "`sonar_m[{k}]` has {} ranges, the model needs {h}",
            scan.len()
        );
        for (b, &v) in scan.iter().enumerate() {
            anyhow::ensure!(
                v.is_finite() && v >= 0.0,
                "`sonar_m[{k}][{b}]` = {v} is not a range >= 0"
            );
            grid[b * t + k] = v;
        }
    }
    anyhow::ensure!(r.target_bearing_rad.is_finite(), "`target_bearing_rad` is not finite");
    anyhow::ensure!(
        r.target_distance_m.is_finite() && r.target_distance_m >= 0.0,
        "`target_distance_m` = {} is not a distance >= 0",
        r.target_distance_m
    );
    anyhow::ensure!(
        r.feedback.len() == t,
        "`feedback` has {} pairs, the model needs {t}",
        r.feedback.len()
    );
    side[0] = r.target_bearing_rad;
    side[1] = r.target_distance_m;
    for (k, p) in r.feedback.iter().enumerate() {
        anyhow::ensure!(p[0].is_finite() && p[1].is_finite(), "`feedback[{k}]` is not finite");
        side[2 + 2 * k] = p[0];
        side[3 + 2 * k] = p[1];
    }
    Ok(())
}
