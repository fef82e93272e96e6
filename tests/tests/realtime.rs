//! `uuv-supervisor run --realtime` through the real process set (docs/security.md,
//! "Real-time scheduling"): every process of the set asks for `SCHED_FIFO` in pipeline order
//! and locked memory, and the summary lists what each got. Whether the kernel grants it
//! depends on the machine (root, `RLIMIT_RTPRIO`, a container's limits), so the test accepts
//! either outcome per process, but never a silent one: granted means the priority asked
//! for, refused means normal scheduling and a warning; and the mission runs either way.

use std::time::Duration;

use uuv_e2e::{Supervisor, fixture};

/// The priorities the set asks for with the default `realtime.priority = 40`.
pub const PIPELINE: [(&str, i64); 6] = [
    ("supervisor", 40),
    ("dynamics", 39),
    ("sonar", 38),
    ("inference", 37),
    ("control", 36),
    ("tracker", 35),
];

#[test]
fn realtime_reports_what_every_process_got_and_the_mission_runs() {
    let dir = tempfile::tempdir().expect("tmp");
    let (sc, cfg) = (fixture("short.toml"), fixture("runtime-fast.toml"));
    let sup = Supervisor::start(
        dir.path(),
        &[
            "--scenario",
            &sc.display().to_string(),
            "--config",
            &cfg.display().to_string(),
            "--policy",
            "straight",
            "--time-scale",
            "10",
            "--realtime",
        ],
    );
    let done = sup.finish(Duration::from_secs(180));
    assert!(done.status.success(), "{}", done.stdout);
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
    let summary = done.summary();
    let entries = summary["realtime"].as_array().expect("realtime entries");
    for (role, priority) in PIPELINE {
        let e = entries
            .iter()
            .find(|e| e["role"] == role)
            .unwrap_or_else(|| panic!("no real-time entry of {role}: {entries:?}"));
        assert_eq!(e["requested_priority"], priority, "{role}");
        let warnings = e["warnings"].as_array().map(|w| w.len()).unwrap_or(0);
        if e["policy"] == "SCHED_FIFO" {
            assert_eq!(e["priority"], priority, "{role} got another priority: {e}");
        } else {
            assert!(warnings > 0, "{role} was refused without a warning: {e}");
            assert!(
                done.stdout.contains("real-time") || done.stdout.contains("warning"),
                "the refusal of {role} was not printed:\n{}",
                done.stdout
            );
        }
        if e["locked_kib"] == 0 {
            assert!(warnings > 0, "{role}: memory not locked and no warning: {e}");
        }
    }
}
