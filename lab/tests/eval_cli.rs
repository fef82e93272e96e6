//! `uuv-lab eval` and `uuv-lab train` as a user runs them: a small statistical run and a
//! scenario-folder run write the files they promise with consistent numbers; bad input fails
//! with one error line naming the culprit, a non-zero exit and no panic.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_uuv-lab");

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .current_dir(repo())
        .output()
        .expect("spawn uuv-lab")
}

fn out_dir(name: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("eval_cli_{name}"));
    let _ = std::fs::remove_dir_all(&p);
    p
}

/// Asserts a clean failure and returns stderr.
fn fails(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "expected failure, stderr: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    err
}

#[test]
fn statistical_run_writes_json_markdown_and_figures() {
    let dir = out_dir("stat");
    let d = dir.to_str().unwrap();
    let out =
        run(&["eval", "--obstacles", "30,50", "--maps", "3", "--policy", "straight", "--out", d]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("30 obstacles") && stdout.contains("against the paper"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let groups = json["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2);
    let missions = json["missions"].as_array().unwrap();
    assert_eq!(missions.len(), 6);
    // Map seeds are the evaluation seeds 0..3 for every obstacle count.
    let seeds: Vec<u64> = missions.iter().map(|m| m["map_seed"].as_u64().unwrap()).collect();
    assert_eq!(seeds, vec![0, 1, 2, 0, 1, 2]);
    for g in groups {
        let n = g["missions"].as_u64().unwrap();
        let sum: u64 = ["reached", "collisions", "timeouts", "out_of_map"]
            .iter()
            .map(|k| g[k].as_u64().unwrap())
            .sum();
        assert_eq!((n, sum), (3, 3), "outcome counts must add up: {g}");
    }
    // The straight-to-target policy never turns on these maps (target due north).
    assert_eq!(groups[0]["yaw_reversals_per_km"].as_f64(), Some(0.0));
    let md = std::fs::read_to_string(dir.join("results.md")).unwrap();
    assert!(md.contains("| 30 obstacles | 3 |") && md.contains("Against the paper"), "{md}");
    assert!(std::fs::metadata(dir.join("results.png")).unwrap().len() > 1000);
}

#[test]
fn scenario_folder_run_draws_every_track() {
    let dir = out_dir("scen");
    let out = run(&[
        "eval",
        "--scenarios",
        "scenarios",
        "--policy",
        "gap",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let names: Vec<&str> = json["missions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["scenario"].as_str().unwrap())
        .collect();
    let tomls = std::fs::read_dir(repo().join("scenarios"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "toml"))
        .count();
    assert_eq!(names.len(), tomls);
    assert!(names.contains(&"dynamic"));
    assert_eq!(json["groups"][0]["group"], "scenarios");
    assert!(dir.join("tracks.png").is_file());
}

#[test]
fn dynamic_statistical_run_moves_obstacles_and_takes_the_seed_range() {
    let dir = out_dir("dyn");
    let d = dir.to_str().unwrap();
    let args = ["--obstacles", "60", "--moving", "30", "--maps", "2", "--first-map", "7"];
    let out = run(&[&["eval"][..], &args, &["--policy", "expert", "--out", d]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("60 obstacles, 30 moving"), "{stdout}");
    // No 60-obstacle row in the paper's table, and a dynamic group never borrows one.
    assert!(!stdout.contains("against the paper"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let seeds: Vec<u64> = json["missions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["map_seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds, vec![7, 8]);
    assert!(json["source"].as_str().unwrap().contains("30 moving"), "{}", json["source"]);
    // The same maps without motion: the expert, which sees the velocities, drives differently.
    let stat = out_dir("dyn_static");
    let s = stat.to_str().unwrap();
    let out = run(&[
        "eval",
        "--obstacles",
        "60",
        "--maps",
        "2",
        "--first-map",
        "7",
        "--policy",
        "expert",
        "--out",
        s,
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let js: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(stat.join("results.json")).unwrap()).unwrap();
    let key = |j: &serde_json::Value| -> Vec<(String, String)> {
        j["missions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| (m["outcome"].to_string(), m["path_length_m"].to_string()))
            .collect()
    };
    assert_ne!(key(&json), key(&js), "moving obstacles must change the missions");
    // More moving than obstacles, or a bad speed, is refused.
    let e = fails(&run(&[
        "eval",
        "--obstacles",
        "30",
        "--moving",
        "31",
        "--maps",
        "1",
        "--policy",
        "gap",
    ]));
    assert!(e.contains("--moving 31"), "{e}");
    let e = fails(&run(&[
        "eval",
        "--obstacles",
        "30",
        "--moving",
        "3",
        "--moving-speed-mps=-1",
        "--maps",
        "1",
        "--policy",
        "gap",
    ]));
    assert!(e.contains("--moving-speed-mps"), "{e}");
}

#[test]
fn compare_draws_several_evaluations_and_rejects_bad_input() {
    let (a, b) = (out_dir("cmp_a"), out_dir("cmp_b"));
    for (dir, policy) in [(&a, "straight"), (&b, "gap")] {
        let out = run(&[
            "eval",
            "--obstacles",
            "30",
            "--moving",
            "10",
            "--moving-speed-mps",
            "0,2",
            "--maps",
            "2",
            "--policy",
            policy,
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let png = out_dir("cmp_png").with_extension("png");
    let results = format!("{},{}", a.display(), b.join("results.json").display());
    let out =
        run(&["compare", "--results", &results, "--labels", "s,g", "--png", png.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    // Both runs, both speed groups, the numbers of their results.json.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("results.json")).unwrap()).unwrap();
    let g1 = &json["groups"][1];
    assert!(g1["group"].as_str().unwrap().ends_with("at 2.00 m/s"), "{g1}");
    let cell =
        format!("{}: {:.1} %", g1["group"].as_str().unwrap(), g1["success_pct"].as_f64().unwrap());
    assert!(stdout.contains("s: ") && stdout.contains("g: ") && stdout.contains(&cell), "{stdout}");
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    let e = fails(&run(&[
        "compare",
        "--results",
        &results,
        "--labels",
        "one",
        "--png",
        png.to_str().unwrap(),
    ]));
    assert!(e.contains("--labels"), "{e}");
    let e = fails(&run(&["compare", "--results", "no/such/run", "--png", png.to_str().unwrap()]));
    assert!(e.contains("no/such/run"), "{e}");
}

#[test]
fn bad_input_fails_cleanly_naming_the_culprit() {
    let d = out_dir("bad");
    let d = d.to_str().unwrap();
    let e = fails(&run(&["eval", "--maps", "2", "--policy", "teleport", "--out", d]));
    assert!(e.contains("teleport"), "{e}");
    let e = fails(&run(&["eval", "--scenarios", "no/such/folder", "--policy", "gap", "--out", d]));
    assert!(e.contains("no/such/folder"), "{e}");
    let e = fails(&run(&[
        "eval",
        "--maps",
        "2",
        "--policy",
        "cnn",
        "--model",
        "no/such.safetensors",
        "--out",
        d,
    ]));
    assert!(e.contains("no/such.safetensors"), "{e}");
    let e = fails(&run(&["eval", "--obstacles", "30,x", "--policy", "gap"]));
    assert!(e.contains("--obstacles"), "{e}");
    let e = fails(&run(&["train", "--data", "no/such/data", "--out", d]));
    assert!(e.contains("no/such/data"), "{e}");
    let e = fails(&run(&["train", "--data", "x", "--out", d, "--resume", "--batch", "8"]));
    assert!(e.contains("--resume"), "{e}");
}

/// Each policy loads its own model when `--model` is not given: `drl` the DQN of
/// `models/drl.safetensors` (the CNN's file does not fit a Q-network policy), `cnn`
/// `models/default.safetensors`; the report names the file.
#[test]
fn each_policy_defaults_to_its_own_model() {
    for (policy, model) in
        [("drl", "models/drl.safetensors"), ("cnn", "models/default.safetensors")]
    {
        let dir = out_dir(&format!("default_model_{policy}"));
        let d = dir.to_str().unwrap();
        let out =
            run(&["eval", "--obstacles", "30", "--maps", "1", "--policy", policy, "--out", d]);
        assert!(out.status.success(), "{policy}: {}", String::from_utf8_lossy(&out.stderr));
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap())
                .unwrap();
        assert_eq!(json["model"], model, "{policy}");
        assert_eq!(json["missions"].as_array().unwrap().len(), 1);
    }
    // The CNN's default given to the DQN is refused, naming the file.
    let dir = out_dir("default_model_mismatch");
    let out = run(&[
        "eval",
        "--obstacles",
        "30",
        "--maps",
        "1",
        "--policy",
        "drl",
        "--model",
        "models/default.safetensors",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let e = fails(&out);
    assert!(e.contains("models/default.safetensors") && e.contains("--policy drl"), "{e}");
}
