//! `uuv-supervisor soak` through the real process set (docs/security.md, "Soak"): missions
//! back to back with a restart injected into each, every process sampled, every recording
//! counted against the cycles. A short soak here; the 10,000-cycle one is `bench/soak.sh`.

use std::process::Command;

use uuv_e2e::{bin_dir, ensure_binaries, fixture, workspace_root};

#[test]
fn a_short_soak_samples_every_process_and_loses_no_message_across_restarts() {
    ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("soak");
    let output = Command::new(bin_dir().join("uuv-supervisor"))
        .current_dir(workspace_root())
        .args(["soak", "--cycles", "90", "--time-scale", "10", "--sample-ms", "20"])
        .args(["--warmup-s", "0.3", "--no-build", "--no-figures"])
        .arg("--scenario")
        .arg(fixture("short.toml"))
        .arg("--config")
        .arg(fixture("runtime-fast.toml"))
        .arg("--out")
        .arg(&out)
        .env_remove("CARGO")
        .env_remove("UUV_FAULT")
        .output()
        .expect("running uuv-supervisor soak");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    // Exit 0 (passed) or 4 (a check failed); which checks may fail is asserted below.
    let code = output.status.code();
    assert!(matches!(code, Some(0) | Some(4)), "exit {code:?}\n{stdout}\n{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json")).unwrap()).unwrap();
    let missions = report["missions"].as_array().expect("missions");
    assert!(missions.len() >= 2, "{stdout}");
    assert!(report["cycles"].as_u64().unwrap() >= 90);
    for m in missions {
        let c = &m["census"];
        assert_eq!(c["lost"], serde_json::json!([]), "mission {}: {stdout}", m["index"]);
        assert_eq!(c["duplicated"], serde_json::json!([]), "mission {}", m["index"]);
        assert!(c["messages"].as_u64().unwrap() > 0 && c["health_reports"].as_u64().unwrap() > 0);
        assert_eq!(m["leftovers"], 0);
        // Each mission had its restart, in a different service each time.
        assert!(m["injected"].as_str().is_some_and(|s| s.contains(":exit,at_cycle=")));
        assert_eq!(m["restarts"], 1, "mission {}: {m}", m["index"]);
        // A clean census removes the recording; the rest of the run folder stays.
        let run = out.join("missions").join(format!("{:04}", m["index"].as_u64().unwrap()));
        assert!(run.join("summary.json").exists() && !run.join("recording.mcap").exists());
    }
    let roles: Vec<&str> = missions
        .iter()
        .map(|m| m["injected"].as_str().unwrap().split(':').next().unwrap())
        .collect();
    assert_eq!(roles[..2], ["sonar", "dynamics"]);
    // Every process of the set was sampled, each restarted service as two processes.
    let samples = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    for role in ["supervisor", "sonar", "dynamics", "tracker", "inference", "control"] {
        assert!(samples.lines().any(|l| l.split(',').nth(4) == Some(role)), "no {role} samples");
    }
    let trend = |role: &str, metric: &str| {
        report["trends"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["role"] == role && t["metric"] == metric)
            .cloned()
            .unwrap_or_else(|| panic!("no trend of {role} {metric}"))
    };
    // The sonar restarted in mission 0: one more sonar process than missions was sampled.
    let mut sonar_pids: Vec<&str> = samples
        .lines()
        .filter(|l| l.split(',').nth(4) == Some("sonar"))
        .filter_map(|l| l.split(',').nth(3))
        .collect();
    sonar_pids.sort();
    sonar_pids.dedup();
    assert!(sonar_pids.len() > missions.len(), "{sonar_pids:?}");
    assert!(trend("sonar", "rss_kib")["processes"].as_u64().unwrap() >= 1);
    assert_eq!(trend("supervisor", "fds")["processes"], 1);
    // Whatever failed, it was not a message, a leftover or the supervisor's growth: with
    // missions of a few seconds the slopes are what may be noisy on a loaded machine.
    for f in report["failures"].as_array().unwrap() {
        let f = f.as_str().unwrap();
        assert!(f.contains("is not flat"), "unexpected soak failure: {f}\n{stdout}");
    }
    assert!(out.join("soak.md").exists() && out.join("missions.csv").exists());
}
