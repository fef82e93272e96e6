//! `uuv-lab infer`: JSON lines through the real binary, against the library's forward pass and
//! the runtime's policies, on a random model and on every committed model file.

mod infer_support;

use std::io::Write;
use std::process::{Command, Stdio};

use infer_support::{
    committed_models, example_scene, f32s, infer_ok, policy_line, repo, run_lab_in, scene,
};
use shared_types::{BEAM_COUNT, HISTORY_T, Pose};
use uuv_inference::policy::dqn::{action_yaw_rad, greedy_action};
use uuv_inference::policy::{CnnPolicy, DqnPolicy, Observation, Policy, check_cnn_model};
use uuv_inference::policy_input::target_relative;
use uuv_inference::{Model, NetworkConfig};

/// The target of `scenarios/dynamic.toml`.
const TARGET: (f64, f64) = (1100.0, 400.0);

fn request(seed: u32) -> (String, Vec<f32>, Vec<f32>) {
    let sonar: Vec<Vec<f32>> = (0..10)
        .map(|t| {
            (0..80).map(|b| ((b * 7 + t * 13 + seed as usize * 5) % 120) as f32 + 0.5).collect()
        })
        .collect();
    let feedback: Vec<[f32; 2]> =
        (0..10).map(|t| [0.01 * t as f32 - 0.03, 3.5 + 0.05 * seed as f32]).collect();
    let (bearing, dist) = (0.3 - 0.1 * seed as f32, 400.0 + seed as f32);
    let mut grid = vec![0.0; 800];
    for t in 0..10 {
        for b in 0..80 {
            grid[b * 10 + t] = sonar[t][b];
        }
    }
    let mut side = vec![bearing, dist];
    for p in &feedback {
        side.extend_from_slice(p);
    }
    let line = serde_json::json!({
        "sonar_m": sonar, "target_bearing_rad": bearing, "target_distance_m": dist, "feedback": feedback
    })
    .to_string();
    (line, grid, side)
}

#[test]
fn infer_answers_good_lines_and_names_bad_ones() {
    let dir = std::env::temp_dir().join(format!("uuv-lab-infer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    let model = Model::random(NetworkConfig::default(), 21).unwrap();
    model.save(&path).unwrap();

    let (l1, g1, s1) = request(1);
    let (l3, g3, s3) = request(3);
    let bad_len =
        l1.replace("\"target_distance_m\"", "\"feedback_extra\": 1, \"target_distance_m\"");
    let input = format!("{l1}\n{{\"sonar_m\": [[1.0]]}}\n\n{l3}\nnot json\n{bad_len}\n");
    let mut child = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(["infer", "--model"])
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8(out.stdout).unwrap();
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success(), "bad lines must give a non-zero exit");
    assert!(stderr.contains("line 2:"), "{stderr}");
    assert!(stderr.contains("line 5:"), "{stderr}");
    assert!(stderr.contains("line 6:") && stderr.contains("feedback_extra"), "{stderr}");
    assert!(!stderr.contains("line 3:") && !stderr.contains("line 4:"), "{stderr}");
    let lines: Vec<serde_json::Value> =
        stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2, "{stdout}");
    let mut ws = model.workspace();
    for (v, (g, s)) in lines.iter().zip([(g1, s1), (g3, s3)]) {
        let mut want = [0.0f32; 2];
        model.forward(&mut ws, &g, &s, &mut want);
        assert_eq!(v["yaw_delta_rad"].as_f64().unwrap() as f32, want[0]);
        assert_eq!(v["speed_mps"].as_f64().unwrap() as f32, want[1]);
    }
    // the two good lines differ, so the model really read them
    assert_ne!(lines[0], lines[1]);

    // all-good input: exit 0
    let mut child = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(["infer", "--model"])
        .arg(&path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(format!("{l1}\n").as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // missing model file: clear error naming the file
    let out = Command::new(env!("CARGO_BIN_EXE_uuv-lab"))
        .args(["infer", "--model"])
        .arg(dir.join("absent.safetensors"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("absent.safetensors"));
    std::fs::remove_dir_all(&dir).ok();
}

/// The policy-form line of the worked example's scene (poses and times included), cruising
/// straight at 4 m/s towards the scenario's target.
fn example_line() -> (Vec<infer_support::Scan>, String) {
    let scans = example_scene();
    let (b, d) = target_relative(scans[HISTORY_T - 1].1, TARGET.0, TARGET.1);
    let line = policy_line(&scans, b as f32, d as f32, &[[0.0, 4.0]; HISTORY_T], true);
    (scans, line.to_string())
}

/// Every committed model answers the policy form (with `--emit-inputs`) and the raw form; the
/// emitted input is the line's scans and side vector (then the predicted scans), the raw form
/// on it gives the same outputs, and both equal the library's forward pass.
#[test]
fn every_committed_model_runs_in_both_forms() {
    let (scans, line) = example_line();
    let (mut cnn_v1, mut cnn_v2, mut dqn) = (0, 0, 0);
    for path in committed_models() {
        let name = path.display().to_string();
        let model = Model::load(&path).unwrap();
        let c = model.network().config();
        let (w, k) = (c.input_width, model.inputs().predicted_horizons_s.len());
        let a = &infer_ok(&path, &["--emit-inputs"], &format!("{line}\n"))[0];
        let inputs = &a["inputs"];
        let rows = inputs["grid_m"].as_array().unwrap();
        assert_eq!(rows.len(), BEAM_COUNT, "{name}");
        let mut grid = Vec::new();
        for (b, row) in rows.iter().enumerate() {
            let row = f32s(row);
            assert_eq!(row.len(), w, "{name}");
            for t in 0..HISTORY_T {
                assert_eq!(row[t], scans[t].2[b], "{name}: beam {b} scan {t}");
            }
            grid.extend(row);
        }
        let side = f32s(&inputs["side"]);
        assert_eq!(side.len(), 2 + 2 * HISTORY_T, "{name}");
        assert_eq!(&side[2..4], &[0.0, 4.0], "{name}: feedback");
        let mut want = vec![0.0f32; c.outputs];
        model.forward(&mut model.workspace(), &grid, &side, &mut want);

        // The raw form on the emitted input: the same outputs.
        let raw = &infer_ok(&path, &["--raw"], &format!("{inputs}\n"))[0];
        assert_eq!(f32s(&raw["outputs"]), want, "{name}: raw form");

        if check_cnn_model(&model).is_ok() {
            let (yaw, speed) = (a["yaw_delta_rad"].as_f64().unwrap(), a["speed_mps"].as_f64());
            assert_eq!(yaw as f32, want[0], "{name}");
            assert_eq!(speed.unwrap() as f32, want[1], "{name}");
            let (lo, hi) = model.output_range(1);
            assert!((lo..=hi).contains(&want[1]), "{name}: speed {} in [{lo}, {hi}]", want[1]);
            if k == 0 {
                cnn_v1 += 1;
                assert!(a.get("predicted_m").is_none(), "{name}");
            } else {
                cnn_v2 += 1;
                let horizons = f32s(&a["predicted_horizons_s"]);
                assert_eq!(horizons, model.inputs().predicted_horizons_s, "{name}");
                let predicted = a["predicted_m"].as_array().unwrap();
                assert_eq!(predicted.len(), k, "{name}");
                let newest = &scans[HISTORY_T - 1].2;
                let mut moved = 0;
                for (j, p) in predicted.iter().enumerate() {
                    let p = f32s(p);
                    assert_eq!(p.len(), BEAM_COUNT);
                    for b in 0..BEAM_COUNT {
                        assert_eq!(p[b], grid[b * w + HISTORY_T + j], "{name}: column {j}");
                    }
                    moved += (0..BEAM_COUNT).filter(|&b| (p[b] - newest[b]).abs() > 1.0).count();
                }
                // The block crossing ahead is tracked and drawn elsewhere by the prediction.
                assert!(moved > 0, "{name}: no predicted scan differs from the newest scan");
            }
        } else {
            dqn += 1;
            assert!(a.get("speed_mps").is_none(), "{name}");
            let q = f32s(&a["q_values"]);
            assert_eq!(q, want, "{name}");
            let yaw = a["yaw_delta_rad"].as_f64().unwrap() as f32;
            assert_eq!(yaw, action_yaw_rad(greedy_action(&q)) as f32, "{name}");
        }
    }
    assert!(cnn_v1 >= 2 && cnn_v2 >= 2 && dqn >= 2, "v1 {cnn_v1}, v2 {cnn_v2}, dqn {dqn}");
}

/// The policy form is the runtime's policy: `uuv-lab infer` on the T scans a fresh
/// `CnnPolicy` / `DqnPolicy` decided on (with the commands it fed back) answers its last
/// command bit for bit, for every committed model (the version-2 ones through the same
/// tracker and prediction).
#[test]
fn policy_form_answers_what_the_runtime_policy_decides() {
    let scans = example_scene();
    for path in committed_models() {
        let name = path.display().to_string();
        let model = Model::load(&path).unwrap();
        let is_cnn = check_cnn_model(&model).is_ok();
        let mut policy: Box<dyn Policy> = if is_cnn {
            Box::new(CnnPolicy::new(model).unwrap())
        } else {
            Box::new(DqnPolicy::new(model, 4.0).unwrap())
        };
        // The commands fed back before each decision: (0, speed at the first decision), then
        // the policy's own.
        let mut fed_back: Vec<[f32; 2]> = vec![[0.0, 4.0]; HISTORY_T];
        let mut last = None;
        for (k, (t, pose, ranges)) in scans.iter().enumerate() {
            let obs = Observation {
                cycle: k as u64,
                time_s: *t,
                pose: *pose,
                speed_mps: 4.0,
                ranges_m: ranges,
                target_x_m: TARGET.0,
                target_y_m: TARGET.1,
            };
            let cmd = policy.decide(&obs);
            if k + 1 < scans.len() {
                fed_back.remove(0);
                fed_back.push([cmd.yaw_delta_rad as f32, cmd.speed_mps as f32]);
            }
            last = Some(cmd);
        }
        let cmd = last.unwrap();
        let (b, d) = target_relative(scans[HISTORY_T - 1].1, TARGET.0, TARGET.1);
        let line = policy_line(&scans, b as f32, d as f32, &fed_back, true);
        let a = &infer_ok(&path, &[], &format!("{line}\n"))[0];
        assert_eq!(a["yaw_delta_rad"].as_f64().unwrap() as f32, cmd.yaw_delta_rad as f32, "{name}");
        if is_cnn {
            assert_eq!(a["speed_mps"].as_f64().unwrap() as f32, cmd.speed_mps as f32, "{name}");
        }
    }
}

/// `uuv-lab infer` with no flags loads `models/default.safetensors` of the working folder,
/// whatever its format version: the committed default, and a motion-aware (version 2) file
/// in that place, each answer a line carrying poses (which every model accepts), exactly as
/// `--model` on the same file; a version-2 default asks for the poses by name.
#[test]
fn no_flags_runs_the_default_model_whatever_its_version() {
    let (_, line) = example_line();
    let input = format!("{line}\n");
    let answer = |dir: &std::path::Path| {
        let out = run_lab_in(dir, &["infer"], &input);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let default = repo().join(uuv_inference::DEFAULT_MODEL_PATH);
    assert_eq!(answer(&repo()), infer_ok(&default, &[], &input)[0]);

    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("models")).unwrap();
    let motion = repo().join("models/motion-paper-scale.safetensors");
    assert!(!Model::load(&motion).unwrap().inputs().is_standard());
    std::fs::copy(&motion, dir.path().join(uuv_inference::DEFAULT_MODEL_PATH)).unwrap();
    let a = answer(dir.path());
    assert_eq!(a, infer_ok(&motion, &[], &input)[0]);
    assert!(a["yaw_delta_rad"].is_number() && a["speed_mps"].is_number(), "{a}");

    let mut no_poses: serde_json::Value = serde_json::from_str(&line).unwrap();
    no_poses.as_object_mut().unwrap().remove("poses");
    let out = run_lab_in(dir.path(), &["infer"], &format!("{no_poses}\n"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("line 1: `poses` is missing"), "{stderr}");
}

/// Bad lines for a version-2 model and for the raw form: each error names the line and the
/// field, the exit status is non-zero, and the good lines are still answered.
#[test]
fn bad_lines_name_the_line_and_the_field() {
    let (_, line) = example_line();
    let good: serde_json::Value = serde_json::from_str(&line).unwrap();
    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut v = good.clone();
        f(&mut v);
        v.to_string()
    };
    // A number the JSON text cannot hold (as Python's `json.dumps` writes NaN, or an f64
    // overflow), put where a sentinel value was.
    let text_at =
        |f: &dyn Fn(&mut serde_json::Value), text: &str| edit(f).replacen("98765.25", text, 1);
    let sentinel = serde_json::json!(98765.25);
    let cases: Vec<(String, &str)> = vec![
        (edit(&|v| _ = v.as_object_mut().unwrap().remove("poses")), "`poses` is missing"),
        (
            edit(&|v| _ = v["poses"].as_array_mut().unwrap().pop()),
            "`poses` has 9 poses, `sonar_m` has 10 scans",
        ),
        (
            edit(&|v| v["sonar_m"][3] = serde_json::json!(vec![1.0; 79])),
            "`sonar_m[3]` has 79 ranges",
        ),
        (edit(&|v| v["sonar_m"][3][17] = serde_json::json!(-1.0)), "`sonar_m[3][17]` = -1"),
        (edit(&|v| v["sonar_m"][3][17] = serde_json::json!(121.0)), "`sonar_m[3][17]` = 121"),
        (
            edit(&|v| v["sim_time_s"][4] = serde_json::json!(0.0)),
            "`sim_time_s[4]` = 0 is not after",
        ),
        (edit(&|v| v["poses"][2]["psi_rad"] = serde_json::json!("north")), "`poses`: invalid type"),
        (edit(&|v| v["feedback"][1][0] = serde_json::json!(1e39)), "`feedback[1]` is not finite"),
        (text_at(&|v| v["poses"][2]["x_m"] = sentinel.clone(), "1e999"), "`poses[2].x_m`"),
        (
            text_at(&|v| v["poses"][2]["y_m"] = sentinel.clone(), "NaN"),
            "invalid JSON request in `poses[2].y_m`",
        ),
        (
            text_at(&|v| v["sonar_m"][0][7] = sentinel.clone(), "NaN"),
            "invalid JSON request in `sonar_m[0][7]`",
        ),
        (edit(&|v| v["extra"] = serde_json::json!(1)), "unknown field `extra`"),
    ];
    let motion = repo().join("models/motion.safetensors");
    let mut input = format!("{line}\n");
    for (l, _) in &cases {
        input.push_str(l);
        input.push('\n');
    }
    input.push_str(&line);
    let out = run_lab_in(&repo(), &["infer", "--model", motion.to_str().unwrap()], &input);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 2, "{stderr}");
    for (i, (_, want)) in cases.iter().enumerate() {
        let n = i + 2;
        let err = stderr.lines().find(|l| l.starts_with(&format!("error: line {n}:")));
        let err = err.unwrap_or_else(|| panic!("no error for line {n}: {stderr}"));
        assert!(err.contains(want), "line {n}: want {want:?}: {err}");
    }

    // The raw form: shapes and non-finite values named.
    let grid = vec![vec![50.0f32; 14]; 80];
    let raw = |g: &serde_json::Value, s: &serde_json::Value| {
        serde_json::json!({"grid_m": g, "side": s}).to_string()
    };
    let side = serde_json::json!(vec![0.0; 22]);
    let g = serde_json::json!(grid);
    let mut short = grid.clone();
    short[5].pop();
    let cases = [
        (
            raw(&serde_json::json!(grid[..79]), &side),
            "`grid_m` has 79 rows, the model's grid is 80 x 14",
        ),
        (raw(&serde_json::json!(short), &side), "`grid_m[5]` has 13 values"),
        (raw(&g, &serde_json::json!(vec![0.0; 21])), "`side` has 21 values, the model has 22"),
        (raw(&g, &side).replacen("50.0", "NaN", 1), "invalid JSON request in `grid_m[0][0]`"),
        (raw(&g, &side).replacen("[0.0", "[1e39", 1), "`side[0]` = inf is not finite"),
        (raw(&serde_json::json!(vec![vec![50.0f32; 10]; 80]), &side), "`grid_m[0]` has 10 values"),
    ];
    let input: String = cases.iter().map(|(l, _)| format!("{l}\n")).collect();
    let out = run_lab_in(&repo(), &["infer", "--raw", "--model", motion.to_str().unwrap()], &input);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && out.stdout.is_empty(), "{stderr}");
    for (i, (_, want)) in cases.iter().enumerate() {
        let n = i + 1;
        let err = stderr.lines().find(|l| l.starts_with(&format!("error: line {n}:"))).unwrap();
        assert!(err.contains(want), "line {n}: want {want:?}: {err}");
    }

    // A model that fits no policy: the policy form says to use --raw; the raw form runs it.
    let dir = tempfile::tempdir().unwrap();
    let odd = dir.path().join("odd.safetensors");
    let config = NetworkConfig { side_inputs: 3, outputs: 4, ..NetworkConfig::default() };
    let model = Model::random(config, 5).unwrap();
    model.save(&odd).unwrap();
    let out =
        run_lab_in(&repo(), &["infer", "--model", odd.to_str().unwrap()], &format!("{line}\n"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("--raw") && stderr.contains("odd.safetensors"),
        "{stderr}"
    );
    let line =
        raw(&serde_json::json!(vec![vec![50.0f32; 10]; 80]), &serde_json::json!([1.0, 2.0, 3.0]));
    let a = &infer_ok(&odd, &["--raw"], &format!("{line}\n"))[0];
    let mut want = vec![0.0f32; 4];
    model.forward(&mut model.workspace(), &[50.0; 800], &[1.0, 2.0, 3.0], &mut want);
    assert_eq!(f32s(&a["outputs"]), want);
}

/// A version-1 model answers a line the same with or without poses (so a client can always
/// send them); a version-2 model refuses the line without.
#[test]
fn version_one_models_take_lines_with_or_without_poses() {
    let scans = scene(HISTORY_T, 5.0, Pose { x_m: 150.0, y_m: 420.0, psi_rad: 0.1 }, 3.0);
    let with = policy_line(&scans, 0.1, 800.0, &[[0.01, 3.0]; HISTORY_T], true);
    let without = policy_line(&scans, 0.1, 800.0, &[[0.01, 3.0]; HISTORY_T], false);
    let v1 = repo().join("models/paper-scale.safetensors");
    let a = infer_ok(&v1, &[], &format!("{with}\n{without}\n"));
    assert_eq!(a[0], a[1]);
    let out = run_lab_in(
        &repo(),
        &["infer", "--model", repo().join("models/motion.safetensors").to_str().unwrap()],
        &format!("{with}\n{without}\n"),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("line 2: `poses` is missing"), "{stderr}");
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
}
