//! A mission under a CPU hog on every core (issue 14: "the machine is loaded"). Its own test
//! binary, so the hog runs alone (cargo runs test binaries one after another) and cannot
//! turn another test's decision into a fail-safe one. The hog is one busy thread per core
//! (at least two), started by the test for the whole mission. No timing is asserted: the
//! test checks the mission outcome and the fault accounting only (a lockstep run with a 10 s
//! budget, one injected crash), and that no process or file is left.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use uuv_e2e::{events, fixture, run_scenario_with_faults};

#[test]
fn a_mission_under_a_cpu_hog_on_every_core_completes_with_every_fault_accounted() {
    let dir = tempfile::tempdir().expect("tmp");
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get()).max(2);
    let stop = Arc::new(AtomicBool::new(false));
    let spins = Arc::new(AtomicU64::new(0));
    let hogs: Vec<_> = (0..cores)
        .map(|_| {
            let (stop, spins) = (stop.clone(), spins.clone());
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                    spins.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();
    let (done, rows) = run_scenario_with_faults(
        dir.path(),
        &fixture("faults.toml"),
        "straight",
        &fixture("runtime-lockstep.toml"),
        &["inference:abort,at_cycle=5"],
        1,
    );
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().expect("hog thread");
    }
    assert!(spins.load(Ordering::Relaxed) > 0, "the hog did not run");
    let summary = done.summary();
    assert_eq!(done.outcome(), "Reached", "{}", done.stdout);
    assert_eq!(done.restarts("inference"), 1, "{}", done.stdout);
    assert!(
        events(&summary, "inference")
            .iter()
            .any(|e| e["fault"].as_str().is_some_and(|f| f.contains("killed by signal 6"))),
        "{summary}"
    );
    // Whatever the load did to the timing, every miss is counted, listed and in the trace.
    let misses = summary["deadline_misses"].as_u64().expect("misses");
    let listed = events(&summary, "inference")
        .iter()
        .filter(|e| e["fault"] == "no guidance within the cycle budget")
        .count() as u64;
    assert_eq!(listed, misses, "{summary}");
    assert!(rows.iter().filter(|r| r.fail_safe).count() as u64 <= misses, "{summary}");
}
