//! VFH+ and the potential field end to end through `uuv-lab`: a few missions of each on the
//! tuning maps and a designed scenario, chosen with `--policy` (and `--policy-params`); a
//! bad parameter file failing with one line naming the file and the field; shards with
//! different parameter files refusing to merge; `compare --scenario` flying several policies.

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
    let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("classical_{name}"));
    let _ = std::fs::remove_dir_all(&p);
    p
}

#[test]
fn vfh_and_apf_fly_missions_on_tuning_maps() {
    for (policy, params) in
        [("vfh", "config/policies/vfh.toml"), ("apf", "config/policies/apf.toml")]
    {
        let dir = out_dir(&format!("eval_{policy}"));
        let out = run(&[
            "eval",
            "--tuning-maps",
            "--obstacles",
            "30,80",
            "--maps",
            "3",
            "--policy",
            policy,
            "--policy-params",
            params,
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{policy}: {}", String::from_utf8_lossy(&out.stderr));
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap())
                .unwrap();
        assert_eq!(json["policy"], policy);
        assert!(json["source"].as_str().unwrap().contains("TUNING"), "{}", json["source"]);
        let missions = json["missions"].as_array().unwrap();
        assert_eq!(missions.len(), 6);
        // Learning seeds, never evaluation seeds.
        for m in missions {
            assert!(m["map_seed"].as_u64().unwrap() >= uuv_lab::seeds::LEARNING_SEED_START);
        }
        let reached = missions.iter().filter(|m| m["outcome"] == "reached").count();
        assert!(reached >= 1, "{policy}: no mission reached the target");

        let dir = out_dir(&format!("mission_{policy}"));
        let out = run(&[
            "mission",
            "--scenario",
            "scenarios/static-1.toml",
            "--policy",
            policy,
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{policy}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(dir.join("trace.csv").exists() && dir.join("mission.png").exists());
    }
}

#[test]
fn a_bad_parameter_file_is_one_error_naming_file_and_field() {
    let dir = out_dir("bad_params");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("vfh.toml");
    std::fs::write(&file, "window_m = -3.0\n").unwrap();
    let out = run(&[
        "eval",
        "--obstacles",
        "30",
        "--maps",
        "1",
        "--policy",
        "vfh",
        "--policy-params",
        file.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    assert!(err.contains("vfh.toml") && err.contains("window_m"), "{err}");
    let out = run(&[
        "mission",
        "--scenario",
        "learning:30:1000000",
        "--policy",
        "gap",
        "--policy-params",
        "config/policies/vfh.toml",
        "--out",
        dir.join("m").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("takes no parameter file"), "{err}");
}

#[test]
fn shards_run_with_different_parameter_files_do_not_merge() {
    let dir = out_dir("shards");
    std::fs::create_dir_all(&dir).unwrap();
    let tuned = std::fs::read_to_string(repo().join("config/policies/vfh.toml")).unwrap();
    let other = dir.join("vfh-other.toml");
    std::fs::write(&other, tuned.replace("mu_previous = 2.0", "mu_previous = 3.0")).unwrap();
    let mut parts = Vec::new();
    for (i, params) in [(0, "config/policies/vfh.toml"), (1, other.to_str().unwrap())] {
        let part = dir.join(format!("part{i}"));
        let out = run(&[
            "eval",
            "--tuning-maps",
            "--obstacles",
            "30",
            "--maps",
            "2",
            "--policy",
            "vfh",
            "--policy-params",
            params,
            "--shard",
            &format!("{i}/2"),
            "--out",
            part.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        parts.push(part.to_str().unwrap().to_string());
    }
    let merged = dir.join("merged");
    let out = run(&["merge", "--inputs", &parts[0], &parts[1], "--out", merged.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    // The parameter file is part of the run's fingerprint (as a CNN's model file is).
    assert!(err.contains("another run") && err.contains("model_fnv1a64"), "{err}");
}

#[test]
fn compare_flies_every_policy_on_one_scenario() {
    let png = out_dir("compare").with_extension("png");
    let out = run(&[
        "compare",
        "--scenario",
        "scenarios/static-1.toml",
        "--policies",
        "vfh,apf,gap",
        "--png",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for p in ["vfh: ", "apf: ", "gap: "] {
        assert!(stdout.contains(p), "{stdout}");
    }
    assert!(std::fs::metadata(&png).unwrap().len() > 0);
    let out = run(&["compare", "--scenario", "scenarios/static-1.toml", "--policies", "dwa"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("panicked"), "{err}");
    let out = run(&[
        "compare",
        "--scenario",
        "scenarios/static-1.toml",
        "--policies",
        "dwa",
        "--png",
        png.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("dwa"), "{err}");
}
