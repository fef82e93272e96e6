//! Shared by the `uuv-lab infer` tests: the committed models, a scene seen by the sonar, the
//! policy-form line of it, and running the real binary.
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use shared_types::{BEAM_COUNT, HISTORY_T, Pose};
use uuv_sonar::fls::{Sonar, SonarConfig};
use uuv_sonar::scenario::Scenario;
use uuv_sonar::world::World;

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Every committed model file, `models/*.safetensors`, sorted.
pub fn committed_models() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(repo().join("models"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    v.sort();
    assert!(v.len() >= 6, "models/ holds {} model files", v.len());
    v
}

/// One scan of a scene: time, pose, ranges.
pub type Scan = (f64, Pose, [f32; BEAM_COUNT]);

/// The worked example's scene (`docs/model-format.md`, "Running a model"): T noise-free
/// scans of `scenarios/dynamic.toml`, one per second from t = `EXAMPLE_T0_S`, the vehicle
/// going north along y = 400 m at 4 m/s from x = 200 m (a block crossing at 8 kn ahead).
pub const EXAMPLE_T0_S: f64 = 20.0;

/// The scans of `scenarios/dynamic.toml` seen from a vehicle going straight: `n` scans one
/// second apart from `t0_s`, starting at (`x0`, `y0`), heading `psi_rad`, at `speed_mps`.
pub fn scene(n: usize, t0_s: f64, start: Pose, speed_mps: f64) -> Vec<Scan> {
    let scenario = Scenario::load(&repo().join("scenarios/dynamic.toml")).unwrap();
    let mut world = World::new(&scenario);
    let sonar = Sonar::new(SonarConfig::default(), 0);
    (0..n)
        .map(|k| {
            let dt = k as f64;
            let pose = Pose {
                x_m: start.x_m + speed_mps * dt * start.psi_rad.cos(),
                y_m: start.y_m + speed_mps * dt * start.psi_rad.sin(),
                psi_rad: start.psi_rad,
            };
            let t = t0_s + dt;
            world.set_time(t);
            let mut r = [0.0f32; BEAM_COUNT];
            sonar.scan(&world, pose, k as u64, &mut r);
            (t, pose, r)
        })
        .collect()
}

/// The worked example's T scans.
pub fn example_scene() -> Vec<Scan> {
    scene(HISTORY_T, EXAMPLE_T0_S, Pose { x_m: 200.0, y_m: 400.0, psi_rad: 0.0 }, 4.0)
}

/// The policy-form line of the last T scans of `scans`, with this target and feedback;
/// `poses`: whether the line carries the poses and times.
pub fn policy_line(
    scans: &[Scan],
    target_bearing_rad: f32,
    target_distance_m: f32,
    feedback: &[[f32; 2]],
    poses: bool,
) -> serde_json::Value {
    let scans = &scans[scans.len() - HISTORY_T..];
    let mut v = serde_json::json!({
        "sonar_m": scans.iter().map(|s| s.2.to_vec()).collect::<Vec<_>>(),
        "target_bearing_rad": target_bearing_rad,
        "target_distance_m": target_distance_m,
        "feedback": feedback,
    });
    if poses {
        v["poses"] = scans
            .iter()
            .map(|s| serde_json::json!({"x_m": s.1.x_m, "y_m": s.1.y_m, "psi_rad": s.1.psi_rad}))
            .collect();
        v["sim_time_s"] = scans.iter().map(|s| s.0).collect();
    }
    v
}

/// Runs `uuv-lab` with `args` in `dir` on `input`.
pub fn run_lab_in(dir: &Path, args: &[&str], input: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    child.wait_with_output().unwrap()
}

/// Runs `uuv-lab infer --model MODEL` with `extra` flags from the repository root; panics
/// with stderr unless it succeeds; the answer lines as JSON.
pub fn infer_ok(model: &Path, extra: &[&str], input: &str) -> Vec<serde_json::Value> {
    let mut args = vec!["infer", "--model", model.to_str().unwrap()];
    args.extend_from_slice(extra);
    let out = run_lab_in(&repo(), &args, input);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{} {extra:?}: {stderr}", model.display());
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A JSON array of numbers as f32.
pub fn f32s(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}
