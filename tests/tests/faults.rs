//! Fault injection through the real process set: one supervisor run per group of fault
//! classes (docs/faults.md names the test of every row). Each run uses the real binaries with
//! faults passed by `uuv-supervisor run --fault ROLE:SPEC` (a child's first start only), its
//! own iceoryx2 root, and watchdogs instead of time limits; each checks detection (the
//! summary's `faults` and counts), the reaction (restart, fail-safe command, rejection), the
//! mission outcome and that no child process or shared-memory file is left.
//!
//! Fixtures: `faults.toml` (the short mission with a 90 s limit, so fail-safe cycles cannot
//! turn it into a timeout), `short.toml` (40 s: the outside-signal test), `runtime-faults.toml` (a 0.25 s guidance budget
//! and a 2.5 s liveness window, so an 0.8 s stall or slow cycle misses the budget by far and is
//! never taken for a hang), `runtime-fast.toml` (1.5 s liveness: the outside-signal test).

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;
use uuv_e2e::{
    Finished, Supervisor, collect_logs, fixture, random_model, run_files, wait_until_gone,
};
use uuv_supervisor::trace::{TraceRow, read_trace};

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Every child pid the supervisor announced (`started <role> pid=<n>`), restarts included.
fn all_child_pids(stdout: &str) -> Vec<u32> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix("started ")?.split_once(" pid=")?.1.split(' ').next())
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The summary's fault events of one role.
fn events<'a>(summary: &'a Value, role: &str) -> Vec<&'a Value> {
    summary["faults"].as_array().expect("faults").iter().filter(|e| e["role"] == role).collect()
}

fn rejected(summary: &Value, role: &str) -> u64 {
    summary["rejected_inputs"]
        .as_array()
        .and_then(|a| a.iter().find(|e| e[0] == role))
        .and_then(|e| e[1].as_u64())
        .unwrap_or_else(|| panic!("no rejected_inputs for {role}: {summary}"))
}

/// Runs a lockstep mission with `faults` and the given policy; checks what every fault test
/// needs: a clean exit, a finished mission, no process and no file left. Returns the run and
/// its trace.
/// `injected`: the faults the summary must list (`faults` plus the runtime file's
/// `[[faults.inject]]` entries).
fn run_with_faults(
    dir: &Path,
    policy: &str,
    runtime: &Path,
    faults: &[&str],
    injected: usize,
) -> (Finished, Vec<TraceRow>) {
    let (sc, mo, cfg) = (s(&fixture("faults.toml")), s(&random_model()), s(runtime));
    let mut args: Vec<&str> =
        vec!["--scenario", &sc, "--model", &mo, "--config", &cfg, "--policy", policy, "--lockstep"];
    for f in faults {
        args.extend(["--fault", f]);
    }
    let mut sup = Supervisor::start(dir, &args);
    let (prefix, root) = sup.ipc_files();
    let done = sup.finish(Duration::from_secs(120));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    let outcome = done.outcome();
    assert!(
        ["Reached", "Collision", "OutOfMap", "Timeout"].iter().any(|o| outcome == *o),
        "mission not finished: {outcome}\n{}",
        done.stdout
    );
    wait_until_gone(&all_child_pids(&done.stdout), Duration::from_secs(10), &done.stdout);
    assert_eq!(run_files(&prefix, &root), Vec::<PathBuf>::new());
    let summary = done.summary();
    let listed = summary["injected"].as_array().map_or(0, Vec::len);
    assert_eq!(listed, injected, "{summary}");
    let rows = read_trace(&dir.join("trace.csv")).expect("trace.csv");
    (done, rows)
}

#[test]
fn crashes_by_exit_panic_and_abort_are_restarted_and_the_mission_completes() {
    let dir = tempfile::tempdir().expect("tmp");
    // Two faults from the command line, one from the runtime TOML: both ways reach the child.
    let runtime = dir.path().join("runtime.toml");
    let base = std::fs::read_to_string(fixture("runtime-faults.toml")).expect("fixture");
    let toml = "[[faults.inject]]\nrole = \"tracker\"\nkind = \"abort\"\nat_cycle = 6\n";
    std::fs::write(&runtime, format!("{base}\n{toml}")).expect("runtime.toml");
    let (done, rows) = run_with_faults(
        dir.path(),
        "straight",
        &runtime,
        &["control:exit,at_cycle=2", "inference:panic,at_cycle=4"],
        3,
    );
    let summary = done.summary();
    // Detection: each crash seen as what it was; reaction: one restart each.
    for (role, how) in [
        ("control", "exit code 101"),
        ("inference", "panicked: fault injection: panic at cycle 4"),
        ("tracker", "killed by signal 6"),
    ] {
        assert_eq!(done.restarts(role), 1, "{role}\n{}", done.stdout);
        let e = events(&summary, role);
        assert!(
            e.iter().any(|e| e["fault"].as_str().is_some_and(|f| f.contains(how))
                && e["reaction"].as_str().is_some_and(|r| r.starts_with("restart 1"))),
            "{role}: {e:?}"
        );
    }
    for role in ["sonar", "dynamics"] {
        assert_eq!(done.restarts(role), 0, "{role}");
    }
    // The straight-to-target policy reaches the target of the short mission whatever the
    // restarts; every decision after the crashes has a command.
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
    assert!(rows.iter().any(|r| r.cycle > 6), "the mission went on after the crashes");
}

#[test]
fn stall_and_slow_inference_give_fail_safe_commands_then_guidance_resumes() {
    let dir = tempfile::tempdir().expect("tmp");
    let (done, rows) = run_with_faults(
        dir.path(),
        "straight",
        &fixture("runtime-faults.toml"),
        &[
            "inference:stall,at_cycle=2,stall_s=0.8",
            "inference:slow,at_cycle=9,delay_ms=800,cycles=2",
        ],
        2,
    );
    let summary = done.summary();
    // A stall shorter than the liveness window and a slow cycle are not hangs: no restart.
    assert_eq!(done.restarts("inference"), 0, "{}", done.stdout);
    // Detection within the cycle's budget: control's fail-safe for the stalled cycle and the
    // two slow ones, each counted as a deadline miss and listed with its reaction.
    let fail_safe: Vec<u64> = rows.iter().filter(|r| r.fail_safe).map(|r| r.cycle).collect();
    for k in [2, 9, 10] {
        assert!(fail_safe.contains(&k), "cycle {k} had guidance: fail-safe {fail_safe:?}");
    }
    let misses = summary["deadline_misses"].as_u64().expect("misses");
    assert_eq!(misses, fail_safe.len() as u64, "{}", done.stdout);
    let listed = events(&summary, "inference")
        .iter()
        .filter(|e| e["fault"] == "no guidance within the cycle budget")
        .count();
    assert_eq!(listed as u64, misses, "{summary}");
    // Recovery: real guidance again between the two faults and after the slow cycles.
    let guided =
        |from: u64, to: u64| rows.iter().any(|r| r.cycle > from && r.cycle < to && !r.fail_safe);
    assert!(guided(2, 9), "no guidance after the stall: fail-safe {fail_safe:?}");
    assert!(guided(10, u64::MAX), "no guidance after the slow cycles: fail-safe {fail_safe:?}");
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
}

#[test]
fn corrupt_stale_and_zero_sonar_frames_are_rejected_counted_and_kept_from_the_network() {
    let dir = tempfile::tempdir().expect("tmp");
    let corrupt = ["nan", "inf", "-inf", "negative", "over-range"];
    let mut faults: Vec<String> = corrupt
        .iter()
        .enumerate()
        .map(|(i, v)| format!("sonar:corrupt,at_cycle={},values={v}", i + 2))
        .collect();
    faults.push("sonar:corrupt,at_cycle=7,values=zero".into());
    faults.push("sonar:stale-frame,at_cycle=8".into());
    let faults: Vec<&str> = faults.iter().map(String::as_str).collect();
    // The fail-safe cycles are asserted exactly, so a loaded machine must not turn a slow
    // decision into one: a 1 s budget here (the two refused frames wait it out).
    let runtime = dir.path().join("runtime.toml");
    let base = std::fs::read_to_string(fixture("runtime-faults.toml")).expect("fixture");
    assert!(base.contains("cycle_budget_s = 0.25"), "fixture changed");
    let generous = base.replace("cycle_budget_s = 0.25", "cycle_budget_s = 1.0");
    std::fs::write(&runtime, generous).expect("runtime.toml");
    let (done, rows) = run_with_faults(dir.path(), "cnn", &runtime, &faults, faults.len());
    let summary = done.summary();
    assert!(rows.iter().any(|r| r.cycle > 8), "mission too short for the faults: {}", done.stdout);
    // Every corrupt value (80 beams x 5 frames) is sanitised by the CNN policy and rejected by
    // the tracker beam by beam; the all-zero frame is refused whole by both, and the stale one
    // (frame 7 again in cycle 8) by inference. The tracker, off the critical path, judges
    // staleness by sequence alone: it never answered 7 (all zero), so the clean copy is its
    // frame 7. Nothing else is rejected.
    let per_value = 80 * corrupt.len() as u64;
    assert_eq!(rejected(&summary, "inference"), per_value + 2, "{summary}");
    assert_eq!(rejected(&summary, "tracker"), per_value + 1, "{summary}");
    // The sanitised frames still got the network's answer in time; the two refused ones got
    // none, so control's budget gave the fail-safe there, and only there.
    let fail_safe: Vec<u64> = rows.iter().filter(|r| r.fail_safe).map(|r| r.cycle).collect();
    assert_eq!(fail_safe, [7, 8], "{}", done.stdout);
    assert_eq!(summary["deadline_misses"], 2);
    for r in rows.iter().filter(|r| (2..=6).contains(&r.cycle)) {
        assert!(r.yaw_delta_rad.is_finite() && r.speed_mps.is_finite(), "cycle {}", r.cycle);
    }
    assert!(!events(&summary, "inference").is_empty() && !events(&summary, "tracker").is_empty());
    for role in ["sonar", "dynamics", "tracker", "inference", "control"] {
        assert_eq!(done.restarts(role), 0, "{role}");
    }
}

#[test]
fn outside_sigkill_and_sigstop_are_detected_and_the_children_restarted() {
    let dir = tempfile::tempdir().expect("tmp");
    let (sc, mo, cfg) =
        (s(&fixture("short.toml")), s(&random_model()), s(&fixture("runtime-fast.toml")));
    let mut sup = Supervisor::start(
        dir.path(),
        &[
            "--scenario",
            &sc,
            "--model",
            &mo,
            "--config",
            &cfg,
            "--policy",
            "straight",
            "--time-scale",
            "5",
        ],
    );
    let (prefix, root) = sup.ipc_files();
    sup.wait_for_line("clock starts", Duration::from_secs(60));
    sup.wait_for_cycle(10, Duration::from_secs(60));
    let pids = sup.child_pids();
    let pid = |role: &str| pids.iter().find(|(r, _)| r == role).map(|(_, p)| *p).expect(role);
    // SAFETY: kill(2) on children of the supervisor this test started, still running.
    unsafe {
        libc::kill(pid("tracker") as i32, libc::SIGKILL);
        libc::kill(pid("inference") as i32, libc::SIGSTOP);
    }
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    let summary = done.summary();
    // kill -9: seen as the signal; SIGSTOP: seen as a hang (no health report past the
    // liveness timeout), killed; both restarted once, and the mission finished.
    assert_eq!(done.restarts("tracker"), 1, "{}", done.stdout);
    assert_eq!(done.restarts("inference"), 1, "{}", done.stdout);
    let has = |role: &str, what: &str| {
        events(&summary, role).iter().any(|e| e["fault"].as_str().is_some_and(|f| f.contains(what)))
    };
    assert!(has("tracker", "killed by signal 9"), "{summary}");
    assert!(has("inference", "hung"), "{summary}");
    // While inference was stopped, control held the deadline with its fail-safe.
    assert!(summary["deadline_misses"].as_u64().unwrap_or(0) >= 1, "{}", done.stdout);
    let outcome = done.outcome();
    assert!(["Reached", "Timeout"].iter().any(|o| outcome == *o), "{outcome}\n{}", done.stdout);
    wait_until_gone(&all_child_pids(&done.stdout), Duration::from_secs(10), &done.stdout);
    assert_eq!(run_files(&prefix, &root), Vec::<PathBuf>::new());
}
