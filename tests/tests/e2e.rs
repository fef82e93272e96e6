//! End-to-end tests: each spawns `uuv-supervisor` with the real five services.
//!
//! Fixtures (tests/fixtures/): `short.toml` (a 40 s mission), `long.toml` (open water, does not
//! end while the test runs), `runtime-fast.toml` (short budget and liveness windows, for the
//! fault tests), `runtime-lockstep.toml` (default budget, generous liveness: bit-for-bit tests). Faulty
//! services are the real binaries with a `--fault` passed by the supervisor at a child's first
//! start: `abort` (no cleanup, as if killed), `hang` (stops responding), `repeat-frame` (the
//! sonar publishes a frame twice). The other fault classes: `tests/faults.rs`.

use std::time::Duration;

use shared_types::ipc::CHILD_ROLES;

use uuv_e2e::{
    Supervisor, assert_same_trace, collect_logs, fixture, in_process_classical, in_process_drl,
    in_process_mission, outcome_name, random_model, random_q_model, run_files, wait_until_gone,
};

fn s(p: &std::path::Path) -> String {
    p.display().to_string()
}

#[test]
fn lockstep_run_equals_in_process_mission() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = random_model();
    let scenario = fixture("short.toml");
    let expected = in_process_mission(&scenario, &model);
    assert!(expected.steps.len() > 3, "fixture too short: {:?}", expected.outcome);

    let (sc, mo, cfg) = (s(&scenario), s(&model), s(&fixture("runtime-lockstep.toml")));
    let mut sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--model", &mo, "--config", &cfg, "--lockstep"],
    );
    let (prefix, root) = sup.ipc_files();
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    assert_eq!(done.outcome(), outcome_name(expected.outcome), "{}", done.stdout);
    assert_same_trace(&done.run_dir, &expected);
    let summary = done.summary();
    assert_eq!(summary["deadline_misses"], 0);
    // Wake-ups per cycle: each of the ten actuations reaches dynamics only after it published
    // the state the actuation answers, and each state after it reaches control, so both wake
    // at least ten times a cycle; every child reported (nearly) every cycle.
    let w = &summary["wakes"];
    let n = |k: &str| w[k].as_u64().unwrap_or_else(|| panic!("wakes.{k}: {w}"));
    assert!(n("dynamics") >= 10 && n("control") >= 10, "{w}");
    assert!(n("sonar") >= 1 && n("inference") >= 1 && n("tracker") >= 1, "{w}");
    assert!(n("total") >= 25 && n("total") < 200, "{w}");
    assert!(
        n("cycles") + 2 >= expected.steps.len() as u64,
        "{w} vs {} steps",
        expected.steps.len()
    );
    // The summary ends where the in-process mission ended (not at the stop tick).
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    let path = summary["path_length_m"].as_f64().expect("path");
    assert!(close(path, expected.path_length_m), "path {path} vs {}", expected.path_length_m);
    let fx = summary["final_state"][0].as_f64().expect("final x");
    assert!(close(fx, expected.final_state.x), "final x {fx} vs {}", expected.final_state.x);
    // Speed: the commands are the in-process mission's, the surge speed stays within what
    // the states showed, and a mission that never slowed has no time stopped.
    let speed = &summary["speed"];
    let n = expected.steps.len() as f64;
    let mean_cmd = expected.steps.iter().map(|s| s.command.speed_mps).sum::<f64>() / n;
    assert_eq!(speed["decisions"], expected.steps.len() as u64, "{speed}");
    assert!(
        close(speed["commanded_mean_mps"].as_f64().unwrap(), mean_cmd),
        "{speed} vs {mean_cmd}"
    );
    let (lo, hi) =
        (speed["actual_min_mps"].as_f64().unwrap(), speed["actual_max_mps"].as_f64().unwrap());
    let mean = speed["actual_mean_mps"].as_f64().unwrap();
    assert!(lo <= mean && mean <= hi && hi < 10.0, "{speed}");
    if lo >= 0.5 {
        assert_eq!(speed["stopped_s"], 0.0, "{speed}");
    }
    assert!(dir.path().join("recording.mcap").is_file());
    // A finished run leaves nothing in shared memory or under its iceoryx2 root.
    assert_eq!(run_files(&prefix, &root), Vec::<std::path::PathBuf>::new());
    // The recording has what `uuv-lab plot` needs for the track and yaw figures.
    let figs = dir.path().join("figures");
    let st = std::process::Command::new(uuv_e2e::bin_dir().join("uuv-lab"))
        .args(["plot", "--recording"])
        .arg(dir.path().join("recording.mcap"))
        .arg("--out")
        .arg(&figs)
        .output()
        .expect("uuv-lab plot");
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    for f in ["mission.png", "yaw.png"] {
        let len = std::fs::metadata(figs.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 10_000, "{f}: {len} bytes");
    }
    // The tracker process published, for every decision, exactly what the tracker library
    // computes from the in-process mission's scans (one implementation, bit for bit).
    let bytes = std::fs::read(dir.path().join("recording.mcap")).expect("recording");
    let mut recorded = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("mcap message");
        if m.channel.topic == "uuv/obstacle_tracks" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            recorded.insert(v["cycle"].as_u64().expect("cycle"), v);
        }
    }
    let mut tracker = uuv_tracker::Tracker::new(Default::default()).expect("tracker");
    let mut confirmed = 0;
    for st in &expected.steps {
        let pose = uuv_lab::mission::pose_of(&st.state);
        tracker.update(st.time_s, pose, &st.ranges_m).expect("tracker update");
        let want = tracker.tracks();
        let got =
            recorded.get(&st.cycle).unwrap_or_else(|| panic!("no tracks for cycle {}", st.cycle));
        assert_eq!(got["scan"].as_u64(), Some(want.scan), "cycle {}", st.cycle);
        assert_eq!(got["count"].as_u64(), Some(want.count as u64), "cycle {}", st.cycle);
        for (g, w) in got["tracks"].as_array().expect("tracks").iter().zip(want.tracks()) {
            assert_eq!(g["id"].as_u64(), Some(w.id as u64));
            assert_eq!(g["status"].as_u64(), Some(w.status as u64));
            for (key, val) in
                [("x_m", w.x_m), ("y_m", w.y_m), ("vx_mps", w.vx_mps), ("vy_mps", w.vy_mps)]
            {
                let x = g[key].as_f64().expect(key);
                assert_eq!(x.to_bits(), val.to_bits(), "cycle {} track {} {key}", st.cycle, w.id);
            }
        }
        confirmed += want.confirmed().count();
    }
    assert!(confirmed > 0, "the fixture's obstacles give confirmed tracks");
    assert!(summary["stages"]["tracker"]["count"].as_u64().unwrap_or(0) > 0, "tracker latency");
}

#[test]
fn lockstep_run_equals_in_process_mission_for_the_motion_aware_cnn() {
    // Predicted scans: inference runs the tracker on the frames' times and poses; the runtime
    // must feed it exactly what the in-process mission does.
    let dir = tempfile::tempdir().expect("tmp");
    let model = uuv_e2e::random_motion_model();
    let scenario = fixture("short.toml");
    let expected = in_process_mission(&scenario, &model);
    assert!(expected.steps.len() > 3, "fixture too short: {:?}", expected.outcome);
    let (sc, mo, cfg) = (s(&scenario), s(&model), s(&fixture("runtime-lockstep.toml")));
    let sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--model", &mo, "--config", &cfg, "--lockstep"],
    );
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    assert_eq!(done.outcome(), outcome_name(expected.outcome), "{}", done.stdout);
    assert_same_trace(&done.run_dir, &expected);
}

#[test]
fn lockstep_run_equals_in_process_mission_for_vfh_apf_and_drl() {
    let scenario = fixture("short.toml");
    let root = uuv_e2e::workspace_root();
    for policy in ["vfh", "apf"] {
        let dir = tempfile::tempdir().expect("tmp");
        let params = root.join(format!("config/policies/{policy}.toml"));
        let expected = in_process_classical(&scenario, policy, Some(&params));
        assert!(expected.steps.len() > 3, "fixture too short: {:?}", expected.outcome);
        let (sc, pa, cfg) = (s(&scenario), s(&params), s(&fixture("runtime-lockstep.toml")));
        let sup = Supervisor::start(
            dir.path(),
            &[
                "--scenario",
                &sc,
                "--policy",
                policy,
                "--policy-params",
                &pa,
                "--config",
                &cfg,
                "--lockstep",
            ],
        );
        let done = sup.finish(Duration::from_secs(90));
        assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
        assert_eq!(done.outcome(), outcome_name(expected.outcome), "{policy}: {}", done.stdout);
        assert_same_trace(&done.run_dir, &expected);
    }
    // The DQN baseline (a seeded random Q-network: any valid one serves the equality).
    let dir = tempfile::tempdir().expect("tmp");
    let model = random_q_model();
    let expected = in_process_drl(&scenario, &model);
    assert!(expected.steps.len() > 3, "fixture too short: {:?}", expected.outcome);
    let (sc, mo, cfg) = (s(&scenario), s(&model), s(&fixture("runtime-lockstep.toml")));
    let sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--policy", "drl", "--model", &mo, "--config", &cfg, "--lockstep"],
    );
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    assert_eq!(done.outcome(), outcome_name(expected.outcome), "drl: {}", done.stdout);
    assert_same_trace(&done.run_dir, &expected);
}

/// `--policy drl` without `--model` runs the DQN's own default, `models/drl.safetensors`
/// (not the CNN's `models/default.safetensors`, which a Q-network policy refuses): the
/// lockstep run equals the in-process mission of that file.
#[test]
fn policy_drl_without_a_model_runs_the_dqn_default() {
    let scenario = fixture("short.toml");
    let root = uuv_e2e::workspace_root();
    let expected =
        in_process_drl(&scenario, &root.join(uuv_inference::policy::dqn::DRL_MODEL_PATH));
    assert!(expected.steps.len() > 3, "fixture too short: {:?}", expected.outcome);
    let dir = tempfile::tempdir().expect("tmp");
    let (sc, cfg) = (s(&scenario), s(&fixture("runtime-lockstep.toml")));
    let sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--policy", "drl", "--config", &cfg, "--lockstep"],
    );
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    assert_eq!(done.outcome(), outcome_name(expected.outcome), "drl: {}", done.stdout);
    assert_same_trace(&done.run_dir, &expected);
}

#[test]
fn killed_child_and_repeated_frame_leave_the_mission_bit_for_bit() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = random_model();
    let scenario = fixture("short.toml");
    let expected = in_process_mission(&scenario, &model);
    assert!(expected.steps.len() > 9, "fixture too short for faults at cycles 5 and 8");

    let (sc, mo, cfg) = (s(&scenario), s(&model), s(&fixture("runtime-lockstep.toml")));
    let sup = Supervisor::start(
        dir.path(),
        &[
            "--scenario",
            &sc,
            "--model",
            &mo,
            "--config",
            &cfg,
            "--lockstep",
            "--fault",
            "dynamics:abort,at_cycle=5",
            // The frame of cycle 8 arrives twice: inference and tracker answer the second
            // from their cache, so the policy's history sees it once (else the trace differs).
            "--fault",
            "sonar:repeat-frame,at_cycle=8",
        ],
    );
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    assert!(
        done.stdout.contains("started dynamics") && done.stdout.contains("(restart)"),
        "{}",
        done.stdout
    );
    assert_eq!(done.restarts("dynamics"), 1, "{}", done.stdout);
    // Dynamics resumed from the supervisor's last state and the cycle was replayed: the
    // mission is still the in-process one, bit for bit.
    assert_eq!(done.outcome(), outcome_name(expected.outcome), "{}", done.stdout);
    assert_same_trace(&done.run_dir, &expected);
    let summary = done.summary();
    assert_eq!(summary["injected"].as_array().map(Vec::len), Some(2), "{summary}");
    assert_eq!(summary["deadline_misses"], 0);
    // A repeated frame is not a corrupt one: nothing rejected.
    for e in summary["rejected_inputs"].as_array().expect("rejected_inputs") {
        assert_eq!(e[1], 0, "{summary}");
    }
}

#[test]
fn hung_child_is_killed_and_restarted() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = random_model();
    let (sc, mo, cfg) = (s(&fixture("short.toml")), s(&model), s(&fixture("runtime-fast.toml")));
    let sup = Supervisor::start(
        dir.path(),
        &[
            "--scenario",
            &sc,
            "--model",
            &mo,
            "--config",
            &cfg,
            "--lockstep",
            "--fault",
            "inference:hang,at_cycle=3",
        ],
    );
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    assert_eq!(done.restarts("inference"), 1, "{}", done.stdout);
    assert!(done.stdout.contains("Hung"), "{}", done.stdout);
    let summary = done.summary();
    let hung = summary["faults"].as_array().expect("faults").iter().any(|e| {
        e["role"] == "inference"
            && e["fault"].as_str().is_some_and(|f| f.starts_with("hung"))
            && e["reaction"].as_str().is_some_and(|r| r.starts_with("restart 1"))
    });
    assert!(hung, "{summary}");
    // The controller held the deadline without guidance: fail-safe commands, counted.
    let misses = done.summary()["deadline_misses"].as_u64().expect("misses");
    assert!(misses >= 1, "{}", done.stdout);
    let rows = uuv_supervisor::trace::read_trace(&dir.path().join("trace.csv")).expect("trace");
    let fail_safe: Vec<u64> = rows.iter().filter(|r| r.fail_safe).map(|r| r.cycle).collect();
    assert!(fail_safe.contains(&3), "cycle 3 had no guidance: {fail_safe:?}");
    assert!(rows.iter().any(|r| r.cycle > 3 && !r.fail_safe), "guidance never came back");
    assert!(done.outcome().is_string(), "mission not completed: {}", done.outcome());
}

#[test]
fn sigterm_stops_everything_and_leaves_no_files() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = random_model();
    let (sc, mo, cfg) = (s(&fixture("long.toml")), s(&model), s(&fixture("runtime-fast.toml")));
    let mut sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--model", &mo, "--config", &cfg, "--time-scale", "5"],
    );
    let (prefix, root) = sup.ipc_files();
    sup.wait_for_line("clock starts", Duration::from_secs(60));
    sup.wait_for_cycle(10, Duration::from_secs(60));
    let pids: Vec<u32> = sup.child_pids().into_iter().map(|(_, p)| p).collect();
    assert_eq!(pids.len(), CHILD_ROLES.len());
    sup.signal(libc::SIGTERM);
    let done = sup.finish(Duration::from_secs(30));
    assert_eq!(done.status.code(), Some(2), "{}", done.stdout);
    assert_eq!(done.outcome(), "Interrupted");
    wait_until_gone(&pids, Duration::from_secs(10), &done.stdout);
    assert_eq!(run_files(&prefix, &root), Vec::<std::path::PathBuf>::new());
    assert!(dir.path().join("trace.csv").is_file() && dir.path().join("recording.mcap").is_file());
}

#[test]
fn killed_supervisor_children_go_safe_and_exit() {
    let dir = tempfile::tempdir().expect("tmp");
    let model = random_model();
    let (sc, mo, cfg) = (s(&fixture("long.toml")), s(&model), s(&fixture("runtime-fast.toml")));
    let mut sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--model", &mo, "--config", &cfg, "--time-scale", "2"],
    );
    let (prefix, root) = sup.ipc_files();
    sup.wait_for_line("clock starts", Duration::from_secs(60));
    let pids: Vec<u32> = sup.child_pids().into_iter().map(|(_, p)| p).collect();
    assert_eq!(pids.len(), CHILD_ROLES.len());
    sup.signal(libc::SIGKILL);
    let done = sup.finish(Duration::from_secs(10));
    assert!(!done.status.success());
    wait_until_gone(&pids, Duration::from_secs(20), &collect_logs(dir.path()));
    let logs = collect_logs(dir.path());
    assert!(logs.contains("supervisor lost"), "{logs}");
    // The controller's safe state is zero thrust; every child went safe before exiting.
    assert_eq!(logs.matches("supervisor lost").count(), CHILD_ROLES.len(), "{logs}");
    // The children removed the dead supervisor's shared memory and their own; only
    // iceoryx2's 16-byte global management file stays (nobody is left to know it is unused).
    let left: Vec<_> =
        run_files(&prefix, &root).into_iter().filter(|p| p.starts_with("/dev/shm")).collect();
    assert!(left.iter().all(|p| p.to_string_lossy().ends_with(".global_mgmt")), "{left:?}");
    for p in left {
        let _ = std::fs::remove_file(p);
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_child_failing_before_ready_stops_the_start_with_its_error_and_no_restart() {
    // One bad input file per kind a child reads; each run must stop at once with exit 1, the
    // child's own error line on the supervisor's stderr, the child started exactly once, and
    // nothing left in shared memory.
    let tmp = tempfile::tempdir().expect("tmp");
    let good_model = std::fs::read(random_model()).expect("model bytes");
    let truncated = tmp.path().join("truncated.safetensors");
    std::fs::write(&truncated, &good_model[..good_model.len() / 2]).expect("write");
    let bad_vehicle = tmp.path().join("vehicle.toml");
    std::fs::write(&bad_vehicle, "mass_kg = \"heavy\"\n").expect("write");
    let bad_control = tmp.path().join("control.toml");
    std::fs::write(&bad_control, "no_such_gain = 1.0\n").expect("write");
    let bad_tracker = tmp.path().join("tracker.toml");
    std::fs::write(&bad_tracker, "gate_chi2 = -1.0\n").expect("write");
    let runtime = |name: &str, mission: &str| {
        let p = tmp.path().join(format!("runtime-{name}.toml"));
        let base = std::fs::read_to_string(fixture("runtime-lockstep.toml")).expect("fixture");
        std::fs::write(&p, format!("{base}\n[mission]\n{mission}\n")).expect("write");
        p
    };
    let model = random_model();
    // (kind, the children that read it, model, runtime config)
    let cases: Vec<(&str, &[&str], std::path::PathBuf, std::path::PathBuf)> = vec![
        ("model", &["inference"], truncated.clone(), runtime("model", "")),
        (
            "vehicle",
            &["dynamics", "sonar", "control"],
            model.clone(),
            runtime("vehicle", &format!("vehicle = {:?}", s(&bad_vehicle))),
        ),
        (
            "control",
            &["control"],
            model.clone(),
            runtime("control", &format!("control = {:?}", s(&bad_control))),
        ),
        (
            "tracker",
            &["tracker"],
            model.clone(),
            runtime("tracker", &format!("tracker = {:?}", s(&bad_tracker))),
        ),
    ];
    for (kind, roles, model, cfg) in cases {
        let dir = tmp.path().join(format!("run-{kind}"));
        let (sc, mo, cf) = (s(&fixture("short.toml")), s(&model), s(&cfg));
        let sup = Supervisor::start(
            &dir,
            &["--scenario", &sc, "--model", &mo, "--config", &cf, "--lockstep"],
        );
        let done = sup.finish(Duration::from_secs(60));
        let stderr = std::fs::read_to_string(dir.join("supervisor.log")).unwrap_or_default();
        let logs = collect_logs(&dir);
        assert_eq!(done.status.code(), Some(1), "{kind}: {}\n{stderr}\n{logs}", done.stdout);
        let line = stderr.lines().find(|l| l.starts_with("error: ")).unwrap_or_default();
        let role = roles
            .iter()
            .find(|r| line.contains(&format!("{r} failed to start")))
            .unwrap_or_else(|| panic!("{kind}: {line}\n{logs}"));
        // The child's own error names the file it could not use.
        let file_name = match kind {
            "model" => "truncated.safetensors",
            "vehicle" => "vehicle.toml",
            "control" => "control.toml",
            _ => "tracker.toml",
        };
        assert!(line.contains(file_name), "{kind}: {line}");
        let child_log = std::fs::read_to_string(dir.join("logs").join(format!("{role}.log")))
            .unwrap_or_default();
        assert_eq!(child_log.matches("error: ").count(), 1, "{kind}: started once\n{child_log}");
        assert!(!done.stdout.contains("restart scheduled"), "{kind}: {}", done.stdout);
    }
    // The scenario is read by the supervisor itself first: its own one-line error, exit 1.
    let bad_scenario = tmp.path().join("scenario.toml");
    std::fs::write(&bad_scenario, "name = 3\n").expect("write");
    let dir = tmp.path().join("run-scenario");
    let (sc, mo, cf) = (s(&bad_scenario), s(&random_model()), s(&fixture("runtime-lockstep.toml")));
    let done = Supervisor::start(&dir, &["--scenario", &sc, "--model", &mo, "--config", &cf])
        .finish(Duration::from_secs(60));
    let stderr = std::fs::read_to_string(dir.join("supervisor.log")).unwrap_or_default();
    assert_eq!(done.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("scenario.toml"), "{stderr}");
}
