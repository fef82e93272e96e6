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

use uuv_e2e::{
    Finished, Supervisor, all_child_pids, assert_every_cycle_accounted, collect_logs, events,
    fail_safe_cycles, fixture, random_model, read_recording_prefix, rejected, run_files,
    run_scenario_with_faults, runtime_with, wait_until_gone,
};
use uuv_supervisor::trace::{TraceRow, read_trace};

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The fault tests' runtime with a 1 s guidance budget: the tests that assert their
/// fail-safe cycles exactly use it, so a loaded machine cannot turn a slow decision into one.
fn generous_runtime(dir: &Path) -> PathBuf {
    runtime_with(dir, &[("cycle_budget_s = 0.25", "cycle_budget_s = 1.0")], "")
}

/// A lockstep run of the fault fixture mission (`faults.toml`) with `faults`.
fn run_with_faults(
    dir: &Path,
    policy: &str,
    runtime: &Path,
    faults: &[&str],
    injected: usize,
) -> (Finished, Vec<TraceRow>) {
    run_scenario_with_faults(dir, &fixture("faults.toml"), policy, runtime, faults, injected)
}

#[test]
fn crashes_by_exit_panic_and_abort_are_restarted_and_the_mission_completes() {
    let dir = tempfile::tempdir().expect("tmp");
    // Two faults from the command line, one from the runtime TOML: both ways reach the child.
    let toml = "[[faults.inject]]\nrole = \"tracker\"\nkind = \"abort\"\nat_cycle = 6\n";
    let runtime = runtime_with(dir.path(), &[], toml);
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
    let fail_safe = fail_safe_cycles(&rows);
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
    // The fail-safe cycles are asserted exactly: a 1 s budget (the two refused frames wait
    // it out).
    let runtime = generous_runtime(dir.path());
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
    let fail_safe = fail_safe_cycles(&rows);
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

/// Starts a real-time (x5) run of `scenario` with the straight policy and waits until it is
/// past cycle 10; returns it with its iceoryx2 prefix and root.
fn start_at_cycle_10(dir: &Path, scenario: &Path, runtime: &Path) -> (Supervisor, String, PathBuf) {
    let (sc, mo, cfg) = (s(scenario), s(&random_model()), s(runtime));
    let mut sup = Supervisor::start(
        dir,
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
    (sup, prefix, root)
}

/// A real-time run of `short.toml` in which, past cycle 10, every role of `killed` gets
/// `kill -9` and every role of `stopped` gets `SIGSTOP` from outside (from this test, not from
/// an injection point), all at once. Each is detected as what it was (`killed by signal 9`;
/// no health report past the liveness window: `hung`), restarted once, and the mission goes on
/// to its end; nothing is left behind.
fn outside_signals_are_detected_and_the_children_restarted(killed: &[&str], stopped: &[&str]) {
    let dir = tempfile::tempdir().expect("tmp");
    let (sup, prefix, root) =
        start_at_cycle_10(dir.path(), &fixture("short.toml"), &fixture("runtime-fast.toml"));
    let pids = sup.child_pids();
    let pid = |role: &str| pids.iter().find(|(r, _)| r == role).map(|(_, p)| *p).expect(role);
    for (roles, signal) in [(killed, libc::SIGKILL), (stopped, libc::SIGSTOP)] {
        for role in roles {
            // SAFETY: kill(2) on a child of the supervisor this test started, still running
            // (no child has been restarted yet, so the pid is the first start's).
            unsafe { libc::kill(pid(role) as i32, signal) };
        }
    }
    let done = sup.finish(Duration::from_secs(90));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    let summary = done.summary();
    let has = |role: &str, what: &str| {
        events(&summary, role).iter().any(|e| e["fault"].as_str().is_some_and(|f| f.contains(what)))
    };
    for (roles, seen_as) in [(killed, "killed by signal 9"), (stopped, "hung")] {
        for role in roles {
            assert_eq!(done.restarts(role), 1, "{role}\n{}", done.stdout);
            assert!(has(role, seen_as), "{role}: no '{seen_as}' event\n{summary}");
        }
    }
    // While a stopped child was silent the cycles did not complete in time: counted (as
    // deadline misses with control's fail-safe, or as overruns when control or dynamics
    // itself was stopped), and every cycle is in the trace and the recording all the same.
    let late = ["deadline_misses", "cycle_overruns"].map(|k| summary[k].as_u64().unwrap_or(0));
    assert!(late.iter().sum::<u64>() >= 1, "{}", done.stdout);
    let rows = read_trace(&done.run_dir.join("trace.csv")).expect("trace.csv");
    assert_every_cycle_accounted(&done.run_dir, &rows, &summary);
    let outcome = done.outcome();
    assert!(["Reached", "Timeout"].iter().any(|o| outcome == *o), "{outcome}\n{}", done.stdout);
    wait_until_gone(&all_child_pids(&done.stdout), Duration::from_secs(10), &done.stdout);
    assert_eq!(run_files(&prefix, &root), Vec::<PathBuf>::new());
}

#[test]
fn outside_sigkill_of_tracker_sonar_control_and_sigstop_of_inference_dynamics() {
    outside_signals_are_detected_and_the_children_restarted(
        &["tracker", "sonar", "control"],
        &["inference", "dynamics"],
    );
}

#[test]
fn outside_sigkill_of_dynamics_inference_and_sigstop_of_sonar_tracker_control() {
    outside_signals_are_detected_and_the_children_restarted(
        &["dynamics", "inference"],
        &["sonar", "tracker", "control"],
    );
}

#[test]
fn dropped_duplicated_and_delayed_messages_are_detected_and_the_mission_completes() {
    let dir = tempfile::tempdir().expect("tmp");
    let faults = [
        // guidance at control: lost, twice, one cycle late
        "control:drop,at_cycle=3,topic=guidance",
        "control:duplicate,at_cycle=5,topic=guidance",
        "control:delay,at_cycle=7,topic=guidance",
        // the sonar frame at inference: lost, one cycle late
        "inference:drop,at_cycle=9,topic=sonar-frame",
        "inference:delay,at_cycle=11,topic=sonar-frame",
        // the first actuation of a cycle at dynamics: twice, lost
        "dynamics:duplicate,at_cycle=13,topic=actuation",
        "dynamics:drop,at_cycle=15,topic=actuation",
        // the decision state at the sonar: lost (no scan in that cycle)
        "sonar:drop,at_cycle=18,topic=vehicle-state",
    ];
    let runtime = generous_runtime(dir.path());
    let (done, rows) = run_with_faults(dir.path(), "straight", &runtime, &faults, faults.len());
    let summary = done.summary();
    assert!(rows.iter().any(|r| r.cycle > 18), "mission too short for the faults: {}", done.stdout);
    // A lost or late guidance, a lost or late frame and a lost decision state: control's
    // budget gives the fail-safe in exactly those cycles, each counted and listed with its
    // cause. A duplicate changes nothing.
    assert_eq!(fail_safe_cycles(&rows), [3, 7, 9, 11, 18], "{}", done.stdout);
    assert_eq!(summary["deadline_misses"], 5, "{summary}");
    // The late copies are rejected and counted by their receivers: the guidance of cycle 7
    // by control, the frame of cycle 11 by inference (stale); the second actuation (13, 0)
    // by dynamics (out of order).
    for role in ["control", "inference", "dynamics"] {
        assert_eq!(rejected(&summary, role), 1, "{role}: {summary}");
    }
    for role in ["sonar", "tracker"] {
        assert_eq!(rejected(&summary, role), 0, "{role}: {summary}");
    }
    // A lost actuation stalls the lockstep cycle: the supervisor's watchdog replays it once.
    assert_eq!(summary["cycle_replays"], 1, "{summary}");
    assert!(
        events(&summary, "supervisor")
            .iter()
            .any(|e| e["cycle"] == 15 && e["reaction"] == "cycle replayed"),
        "{summary}"
    );
    for role in ["sonar", "dynamics", "tracker", "inference", "control"] {
        assert_eq!(done.restarts(role), 0, "{role}");
    }
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
}

/// A recorder fault ends the recording early: the file is a valid MCAP up to there (every
/// message in it read back), the loss counted, the fault listed, and the mission goes on.
fn recording_ends_cleanly(fault: &str, why: &str) {
    let dir = tempfile::tempdir().expect("tmp");
    let (done, rows) =
        run_with_faults(dir.path(), "straight", &fixture("runtime-faults.toml"), &[fault], 1);
    let summary = done.summary();
    let failure = summary["recording_failure"].as_str().unwrap_or_default();
    assert!(failure.contains(why), "{summary}");
    assert!(summary["recording_lost"].as_u64().unwrap_or(0) > 0, "{summary}");
    let bytes = std::fs::metadata(dir.path().join("recording.mcap")).expect("file").len();
    assert_eq!(Some(bytes), summary["recording_bytes"].as_u64(), "{summary}");
    assert!(
        events(&summary, "recorder").iter().any(|e| e["reaction"]
            .as_str()
            .is_some_and(|r| r.starts_with("recording ended cleanly"))),
        "{summary}"
    );
    // The mission did not notice: no miss, no restart, the target reached, every decision
    // in the trace.
    assert_eq!(summary["deadline_misses"], 0, "{summary}");
    assert!(rows.iter().all(|r| !r.fail_safe));
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
    assert!(done.stdout.contains("recording ended:"), "{}", done.stdout);
}

#[test]
fn a_full_disk_ends_the_recording_cleanly_while_the_mission_goes_on() {
    recording_ends_cleanly("recorder:disk-full,after_bytes=60000", "No space left on device");
}

#[test]
fn a_recorder_crash_leaves_a_valid_recording_and_the_mission_goes_on() {
    recording_ends_cleanly("recorder:panic,at_cycle=10", "recorder thread panicked");
}

#[test]
fn stale_files_of_a_crashed_run_are_removed_at_the_next_start() {
    let dir = tempfile::tempdir().expect("tmp");
    // An isolated root base for both runs, so only the first run's leftovers can be there.
    let base = dir.path().join("iox2");
    let runtime = runtime_with(dir.path(), &[], &format!("[ipc]\nroot_base = {:?}\n", s(&base)));
    // Run 1, real time x5: the supervisor and every child killed with SIGKILL mid-mission.
    let run1 = dir.path().join("run1");
    let (sup, prefix1, root1) = start_at_cycle_10(&run1, &fixture("long.toml"), &runtime);
    let pids: Vec<u32> = sup.child_pids().into_iter().map(|(_, p)| p).collect();
    sup.signal(libc::SIGKILL);
    for p in &pids {
        // SAFETY: kill(2) on children of the supervisor this test started.
        unsafe { libc::kill(*p as i32, libc::SIGKILL) };
    }
    let killed = sup.finish(Duration::from_secs(30));
    assert!(!killed.status.success());
    wait_until_gone(&pids, Duration::from_secs(10), &killed.stdout);
    let left = run_files(&prefix1, &root1);
    assert!(!left.is_empty(), "the crashed run left nothing to clean");
    // The killed supervisor's recording has no footer, but every message up to its last
    // whole batch reads back with the mcap reader.
    let (msgs, _) = read_recording_prefix(&run1.join("recording.mcap"));
    assert!(!msgs.is_empty(), "nothing readable in the crashed run's recording");
    let id1 = prefix1.trim_start_matches("uuv").trim_end_matches('_').to_string();
    // Run 2: finds them, removes them (logged, counted), and leaves nothing itself.
    let run2 = dir.path().join("run2");
    let (done, rows) = run_with_faults(&run2, "straight", &runtime, &[], 0);
    let summary = done.summary();
    assert_eq!(summary["stale_files_removed"].as_u64(), Some(left.len() as u64), "{summary}");
    assert_eq!(summary["stale_runs_removed"], serde_json::json!([id1]), "{summary}");
    let line = format!("removed {} stale iceoryx2 files of crashed run {id1}", left.len());
    assert!(done.stdout.contains(&line), "{}", done.stdout);
    assert_eq!(run_files(&prefix1, &root1), Vec::<PathBuf>::new());
    assert_eq!(
        run_files("uuv-no-such-prefix", &base),
        Vec::<PathBuf>::new(),
        "files under the base"
    );
    assert_eq!(done.outcome(), "Reached");
    assert!(!rows.is_empty());
}

#[test]
fn seeded_chaos_kills_or_stalls_a_random_service_every_ten_cycles_and_the_target_is_reached() {
    use rand::{Rng, SeedableRng};
    let dir = tempfile::tempdir().expect("tmp");
    // Seeded: the same faults every run. Every ~10 cycles a random service is killed (abort:
    // SIGABRT, no cleanup) or stalled past the budget (1.5 s, inside the liveness window); a
    // restarted service gets the faults due after the cycle it resumes in.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(14);
    let roles = ["sonar", "dynamics", "tracker", "inference", "control"];
    let mut faults = Vec::new();
    let mut fault_cycles = Vec::new();
    let mut kills = 0;
    for k in (5..60).step_by(10) {
        let k = k + rng.random_range(0..3);
        let role = roles[rng.random_range(0..roles.len())];
        if rng.random_bool(0.5) {
            faults.push(format!("{role}:abort,at_cycle={k}"));
            kills += 1;
        } else {
            faults.push(format!("{role}:stall,at_cycle={k},stall_s=1.5"));
        }
        fault_cycles.push(k);
    }
    // A 1 s budget (only a fault misses it), and restarts enough for any draw.
    let runtime = runtime_with(
        dir.path(),
        &[
            ("cycle_budget_s = 0.25", "cycle_budget_s = 1.0"),
            ("max_restarts = 3", "max_restarts = 20"),
        ],
        "",
    );
    let f: Vec<&str> = faults.iter().map(String::as_str).collect();
    let (done, rows) = run_scenario_with_faults(
        dir.path(),
        &fixture("chaos.toml"),
        "straight",
        &runtime,
        &f,
        f.len(),
    );
    let summary = done.summary();
    assert_eq!(done.outcome(), "Reached", "{faults:?}\n{}", done.stdout);
    let last = fault_cycles.last().copied().unwrap_or(0);
    assert!(rows.iter().any(|r| r.cycle > last), "mission ended before its last fault: {faults:?}");
    // Every kill seen and restarted.
    let restarts: u64 = roles.iter().map(|r| done.restarts(r)).sum();
    assert_eq!(restarts, kills, "{faults:?}\n{}", done.stdout);
    // Deadline misses only where a fault was injected.
    for k in fail_safe_cycles(&rows) {
        assert!(fault_cycles.contains(&k), "fail-safe in cycle {k} without a fault: {faults:?}");
    }
    for e in events(&summary, "inference") {
        if e["fault"] == "no guidance within the cycle budget" {
            let k = e["cycle"].as_u64().unwrap_or(u64::MAX);
            assert!(fault_cycles.contains(&k), "miss in cycle {k} without a fault: {faults:?}");
        }
    }
}
