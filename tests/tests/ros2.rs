//! The ROS 2 bridge against a DDS stack nobody here wrote: Eclipse Cyclone DDS through the
//! `cyclonedds` Python package (`python/tools/ros2_peer.py`, the ROS 2 types as IDL
//! dataclasses, topics `rt/<name>` with the ROS 2 type names), in both directions:
//!
//! - out: a run of `tests/fixtures/short.toml` with the bridge publishing; the peer's
//!   LaserScan, Odometry and Twist messages must decode and equal the run's recording (beam
//!   for beam, the pose through the peer's own ENU -> NED conversion);
//! - in: the peer replays a simulated run's decision states and scans (its odometry frame
//!   37 m north and 12 m west of the map) as Odometry + LaserScan, one cycle per command it
//!   receives; the set (bridge in the dynamics and the sonar slots) must decide on exactly
//!   those inputs the CNN's commands of the simulated run, publish them as Twists the peer
//!   receives, count the malformed messages it is sent, and end the mission as the simulated
//!   run did;
//! - odometry only: the same replay with the sonar simulated from the peer's odometry gives
//!   the simulated run's scans and commands;
//! - a vehicle that goes quiet: the bridge sees it past its 2 s timeout and the mission is
//!   aborted;
//! - replay: a recording played with `uuv-supervisor replay --ros2` reaches the peer as the
//!   live run's messages do.
//!
//! The peer is installed by `scripts/install-python-peers.sh` (CI runs it and sets
//! `UUV_REQUIRE_PYTHON_PEERS`); without it the tests skip with a message.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::{Value, json};
use uuv_e2e::{Supervisor, collect_logs, fixture, read_recording, workspace_root};

/// The `PYTHONPATH` that finds cyclonedds, or `None` (and a message) when it is not installed.
fn python_path() -> Option<String> {
    let path = workspace_root().join(".peers/python").display().to_string();
    let ok = Command::new("python3")
        .args(["-c", "import cyclonedds.domain"])
        .env("PYTHONPATH", &path)
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(path);
    }
    let why = "the Python peer is not installed (python3 with cyclonedds): run \
               scripts/install-python-peers.sh";
    // CI (.ci/run) installs it and sets this: a missing peer there is a failure.
    assert!(std::env::var_os("UUV_REQUIRE_PYTHON_PEERS").is_none(), "{why}");
    eprintln!("SKIPPED: {why}");
    None
}

/// A DDS domain of this test process (four tests, four domains; parallel test binaries
/// of other processes get others).
fn domain(offset: u16) -> u16 {
    100 + (std::process::id() % 25) as u16 * 5 + offset
}

/// The peer, started with `args`, once it printed "ready" (its readers and writers exist).
fn peer(path: &str, args: &[&str]) -> Child {
    let mut c = Command::new("python3")
        .arg("python/tools/ros2_peer.py")
        .args(args)
        .current_dir(workspace_root())
        .env("PYTHONPATH", path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting the ROS 2 peer");
    let out = c.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    match rx.recv_timeout(Duration::from_secs(30)) {
        Ok(l) if l == "ready" => c,
        other => {
            let _ = c.kill();
            panic!("the ROS 2 peer did not start: {other:?}");
        }
    }
}

/// The peer listening on the three topics of domain `d`, writing what it receives to `rx`.
fn listen(path: &str, d: u16, rx: &Path) -> Child {
    let (d, rx) = (d.to_string(), rx.display().to_string());
    peer(path, &["listen", "--domain", &d, "--out", &rx, "--duration", "120", "--idle", "3"])
}

/// Waits for the peer to end by itself (it stops a few seconds after the last message), at
/// most `limit`, then kills it.
fn finish_peer(mut c: Child, limit: Duration) {
    let end = std::time::Instant::now() + limit;
    while std::time::Instant::now() < end {
        if let Ok(Some(_)) = c.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    let _ = c.wait();
    panic!("the ROS 2 peer did not end within {limit:?}");
}

/// The e2e runtime fixture with the guidance budget of one period (the CNN decides within it
/// on a loaded machine) and `extra` appended.
fn runtime(dir: &Path, extra: &str) -> PathBuf {
    let base = std::fs::read_to_string(fixture("runtime-fast.toml")).expect("fixture");
    let base = base.replace("cycle_budget_s = 0.3", "cycle_budget_s = 1.0");
    let p = dir.join("runtime.toml");
    std::fs::write(&p, format!("{base}\n{extra}")).expect("runtime.toml");
    p
}

fn lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

/// A received range (a number, or "inf" / "-inf" for REP 117's infinities) as f32.
fn range(v: &Value) -> f32 {
    match v.as_str() {
        Some("inf") => f32::INFINITY,
        Some("-inf") => f32::NEG_INFINITY,
        Some(s) => panic!("range {s}"),
        None => v.as_f64().expect("range") as f32,
    }
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("no {k} in {v}"))
}

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

#[test]
fn a_cyclone_dds_peer_reads_the_sonar_odometry_and_commands_of_a_run() {
    let Some(path) = python_path() else { return };
    uuv_e2e::ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    let d = domain(0);
    let rx = dir.path().join("rx.jsonl");
    let listener = listen(&path, d, &rx);
    let cfg =
        runtime(dir.path(), &format!("[ros2]\nenabled = true\ndomain_id = {d}\nstamp = \"sim\"\n"));
    let sc = fixture("short.toml").display().to_string();
    let sup = Supervisor::start(
        &dir.path().join("run"),
        &["--scenario", &sc, "--config", &cfg.display().to_string(), "--time-scale", "10"],
    );
    let done = sup.finish(Duration::from_secs(120));
    let logs = collect_logs(&done.run_dir);
    assert!(done.status.success(), "{}\n{logs}", done.stdout);
    finish_peer(listener, Duration::from_secs(30));
    let rec = read_recording(&done.run_dir.join("recording.mcap"));
    let seen = check_received(&rx, &rec);
    eprintln!("ros2 out: {seen}; wall {:.1} s", done.summary()["wall_s"].as_f64().unwrap_or(0.0));
}

/// What the peer wrote to `rx` against the recording `rec`: every scan, odometry message and
/// command received is a recorded one, converted back by the peer's own code; from the first
/// of each received on, none is lost; at least half of each arrived. Returns the counts.
fn check_received(rx: &Path, rec: &[uuv_e2e::Recorded]) -> String {
    let got = lines(rx);
    let of = |topic: &str| got.iter().filter(|m| m["topic"] == topic).collect::<Vec<_>>();
    let (scans, odom, cmds) = (of("/uuv/sonar/scan"), of("/uuv/odom"), of("/uuv/cmd_vel"));
    let rec_of = |topic: &str| rec.iter().filter(|m| m.topic == topic).collect::<Vec<_>>();
    let (frames, states, guidance) =
        (rec_of("uuv/sonar_frame"), rec_of("uuv/vehicle_state"), rec_of("uuv/guidance"));
    assert!(frames.len() > 20, "{} frames recorded", frames.len());

    // LaserScan: every one received is a recorded frame (its stamp is the frame's simulated
    // time), beam j = the runtime's beam 79 - j, REP 117 infinities for no return and contact
    for s in &scans {
        assert_eq!(s["frame_id"], "sonar");
        assert_eq!(s["intensities"], 0);
        assert!((num(s, "angle_min") + 59.25f64.to_radians()).abs() < 1e-6, "{s}");
        assert!((num(s, "angle_max") - 59.25f64.to_radians()).abs() < 1e-6, "{s}");
        assert!((num(s, "angle_increment") - 1.5f64.to_radians()).abs() < 1e-6, "{s}");
        assert_eq!((num(s, "range_min"), num(s, "range_max")), (0.0, 120.0));
        let t = num(s, "stamp");
        let f = frames
            .iter()
            .find(|f| (num(&f.value, "sim_time_s") - t).abs() < 1e-6)
            .unwrap_or_else(|| panic!("no recorded frame at {t}"));
        let want: Vec<f32> = f.value["ranges_m"]
            .as_array()
            .expect("ranges")
            .iter()
            .map(|r| r.as_f64().expect("r") as f32)
            .collect();
        let ranges = s["ranges"].as_array().expect("ranges");
        assert_eq!(ranges.len(), 80);
        for (j, r) in ranges.iter().enumerate() {
            let w = want[79 - j];
            let expect = if w >= 120.0 {
                f32::INFINITY
            } else if w <= 0.0 {
                f32::NEG_INFINITY
            } else {
                w
            };
            assert_eq!(range(r), expect, "scan at {t}, beam {j}");
        }
    }
    // the messages before the DDS discovery matched the peer (volatile QoS: no history) are
    // missed; from the first one received on, every one (reliable QoS)
    let after = |all: &[&uuv_e2e::Recorded], first: f64| {
        all.iter().filter(|m| num(&m.value, "sim_time_s") >= first - 1e-9).count()
    };
    let first_scan = scans.iter().map(|s| num(s, "stamp")).fold(f64::INFINITY, f64::min);
    assert_eq!(scans.len(), after(&frames, first_scan), "scans lost after the first one");
    assert!(scans.len() * 2 >= frames.len(), "{} of {} scans received", scans.len(), frames.len());
    assert!(
        scans.iter().any(|s| s["ranges"]
            .as_array()
            .expect("r")
            .iter()
            .any(|r| range(r).is_finite())),
        "some scan saw an obstacle"
    );

    // Odometry: the peer's own ENU -> NED conversion of every message gives a recorded state
    let mut worst: f64 = 0.0;
    for o in &odom {
        assert_eq!(
            (o["frame_id"].as_str(), o["child_frame_id"].as_str()),
            (Some("odom"), Some("base_link"))
        );
        assert_eq!(o["cov"], 72);
        assert_eq!(num(o, "z"), 0.0);
        let t = num(o, "stamp");
        let err = states
            .iter()
            .filter(|s| (num(&s.value, "sim_time_s") - t).abs() < 1e-6)
            .map(|s| {
                let v = &s.value;
                [
                    (num(o, "north") - num(v, "x_m")).abs(),
                    (num(o, "east") - num(v, "y_m")).abs(),
                    wrap(num(o, "psi") - num(v, "psi_rad")).abs(),
                    (num(o, "u") - num(v, "u_mps")).abs(),
                    (num(o, "v") - num(v, "v_mps")).abs(),
                    (num(o, "r") - num(v, "r_radps")).abs(),
                ]
                .into_iter()
                .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(err);
    }
    assert!(worst < 1e-6, "an odometry message is {worst} off every recorded state of its time");
    // (the tick-10 state of a cycle and the next cycle's decision state are the same state:
    // the first one received is either of them, found by its values in the order the states
    // were published)
    let o0 = odom.first().expect("odometry received");
    let first = (0..states.len())
        .find(|&i| {
            let s = &states[i].value;
            (num(s, "sim_time_s") - num(o0, "stamp")).abs() < 1e-6
                && (num(s, "x_m") - num(o0, "north")).abs() < 1e-6
                && (num(s, "y_m") - num(o0, "east")).abs() < 1e-6
        })
        .expect("the first odometry is a recorded state");
    // RustDDS's reliable writer, just matched with the reader, can still lose a burst within
    // the first simulated second after the first sample it delivered (seen once in six
    // replays: the nine states after the first); from then on nothing may be lost
    let t_first = num(o0, "stamp");
    let missing: Vec<f64> = states[first..]
        .iter()
        .map(|s| num(&s.value, "sim_time_s"))
        .filter(|t| !odom.iter().any(|o| (num(o, "stamp") - t).abs() < 1e-6))
        .collect();
    let late: Vec<f64> = missing.iter().copied().filter(|t| *t > t_first + 1.0 + 1e-9).collect();
    assert!(
        late.is_empty(),
        "odometry lost after the first second: {} received, {} recorded from the first one (of {}); none at {late:?}",
        odom.len(),
        states.len() - first,
        states.len()
    );
    assert!(odom.len() * 2 >= states.len(), "{} of {} states received", odom.len(), states.len());

    // Twist: the recorded decisions in order (speed forward, the heading change as a
    // counter-clockwise rate over one period)
    let want: Vec<(f64, f64)> = guidance
        .iter()
        .map(|g| (num(&g.value, "speed_mps"), -num(&g.value, "yaw_delta_rad")))
        .collect();
    let first = want
        .iter()
        .position(|w| cmds.first().is_some_and(|c| (num(c, "linear_x"), num(c, "angular_z")) == *w))
        .expect("the first command received is a recorded guidance");
    for (i, c) in cmds.iter().enumerate() {
        let w = want.get(first + i).unwrap_or_else(|| panic!("command {i} beyond the recording"));
        assert_eq!((num(c, "linear_x"), num(c, "angular_z")), *w, "command {i}");
        assert_eq!((num(c, "linear_y"), num(c, "angular_x"), num(c, "angular_y")), (0.0, 0.0, 0.0));
    }
    assert_eq!(first + cmds.len(), want.len(), "commands lost after the first one");
    assert!(cmds.len() * 2 >= want.len(), "{} of {} commands received", cmds.len(), want.len());
    format!(
        "{} cycles; the Cyclone DDS peer received {}/{} scans, {}/{} odometry messages \
         (worst pose error {worst:.2e}; {} lost in the first second), {}/{} commands",
        frames.len(),
        scans.len(),
        frames.len(),
        odom.len(),
        states.len(),
        missing.len(),
        cmds.len(),
        want.len(),
    )
}

/// A simulated run (lockstep) of the short fixture and the trace a ROS 2 vehicle replays.
struct Simulated {
    run: uuv_e2e::Finished,
    states: std::collections::BTreeMap<u64, Value>,
    frames: std::collections::BTreeMap<u64, Value>,
    guidance: std::collections::BTreeMap<u64, Value>,
    trace: PathBuf,
}

fn simulate(dir: &Path) -> Simulated {
    let sc = fixture("short.toml").display().to_string();
    let cfg0 = runtime(dir, "");
    let sim = Supervisor::start(
        &dir.join("sim"),
        &["--scenario", &sc, "--config", &cfg0.display().to_string(), "--lockstep"],
    )
    .finish(Duration::from_secs(120));
    assert!(sim.status.success(), "{}\n{}", sim.stdout, collect_logs(&sim.run_dir));
    let rec0 = read_recording(&sim.run_dir.join("recording.mcap"));
    let by_cycle = |topic: &str| {
        let mut m = std::collections::BTreeMap::new();
        for r in rec0.iter().filter(|r| r.topic == topic) {
            if topic != "uuv/vehicle_state" || r.value["tick"] == 0 {
                m.entry(r.value["cycle"].as_u64().expect("cycle")).or_insert(r.value.clone());
            }
        }
        m
    };
    let (states, frames, guidance) =
        (by_cycle("uuv/vehicle_state"), by_cycle("uuv/sonar_frame"), by_cycle("uuv/guidance"));
    let last = rec0.iter().rev().find(|r| r.topic == "uuv/vehicle_state").expect("a state");
    let cycles: Vec<Value> = frames
        .iter()
        .map(|(k, f)| json!({"cycle": k, "state": states[k], "ranges": f["ranges_m"]}))
        .collect();
    assert!(cycles.len() > 20, "{} cycles simulated", cycles.len());
    let trace = dir.join("trace.json");
    std::fs::write(&trace, json!({"cycles": cycles, "final_state": last.value}).to_string())
        .expect("trace");
    Simulated { run: sim, states, frames, guidance, trace }
}

/// The ROS 2 vehicle replaying `trace` (its odometry frame 37 m north and 12 m west of the
/// map; `extra` peer options) and the set taking its odometry and scans in domain `d`; the
/// run and the vehicle's log.
fn fly_replay(
    dir: &Path,
    path: &str,
    d: u16,
    trace: &Path,
    extra: &[&str],
) -> (uuv_e2e::Finished, PathBuf) {
    fly_replay_input(dir, path, d, trace, extra, r#"["odom", "scan"]"#)
}

/// [`fly_replay`] with `[ros2] input = <input>`.
fn fly_replay_input(
    dir: &Path,
    path: &str,
    d: u16,
    trace: &Path,
    extra: &[&str],
    input: &str,
) -> (uuv_e2e::Finished, PathBuf) {
    let log = dir.join("vehicle.jsonl");
    let (ds, ts, ls) = (d.to_string(), trace.display().to_string(), log.display().to_string());
    let mut args = vec![
        "replay",
        "--domain",
        &ds,
        "--trace",
        &ts,
        "--out",
        &ls,
        "--north",
        "37",
        "--east",
        "-12",
        "--duration",
        "120",
        "--idle",
        "4",
    ];
    args.extend(extra);
    let vehicle = peer(path, &args);
    let cfg = runtime(
        dir,
        &format!(
            "[ros2]\nenabled = true\ndomain_id = {d}\nstamp = \"sim\"\ninput = {input}\n\
             connect_timeout_s = 20.0\n"
        ),
    );
    let sc = fixture("short.toml").display().to_string();
    let done = Supervisor::start(
        &dir.join("ros"),
        &["--scenario", &sc, "--config", &cfg.display().to_string(), "--time-scale", "4"],
    )
    .finish(Duration::from_secs(120));
    finish_peer(vehicle, Duration::from_secs(30));
    (done, log)
}

#[test]
fn the_cnn_decides_on_a_ros2_vehicles_odometry_and_scans() {
    let Some(path) = python_path() else { return };
    uuv_e2e::ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    // 1. a simulated run: the trace the ROS 2 vehicle replays
    let Simulated { run: sim, states: states0, frames: frames0, guidance: guid0, trace } =
        simulate(dir.path());
    // 2. the ROS 2 vehicle, with a malformed pair every 5th cycle
    let (done, log) = fly_replay(dir.path(), &path, domain(1), &trace, &["--bad-every", "5"]);
    let logs = collect_logs(&done.run_dir);
    assert_eq!(done.status.code(), sim.status.code(), "{}\n{logs}", done.stdout);
    assert_eq!(done.outcome(), sim.outcome(), "{}\n{logs}", done.stdout);

    // 3. what the set decided on is the vehicle's data, and its decisions are the simulated
    // run's
    let rec = read_recording(&done.run_dir.join("recording.mcap"));
    let (mut n_frames, mut n_states, mut worst_pose, mut worst_cmd) = (0, 0, 0.0f64, 0.0f64);
    for r in &rec {
        let k = r.value["cycle"].as_u64().unwrap_or(u64::MAX);
        match r.topic.as_str() {
            "uuv/sonar_frame" => {
                assert_eq!(r.value["ranges_m"], frames0[&k]["ranges_m"], "frame {k}");
                n_frames += 1;
            }
            "uuv/vehicle_state" if r.value["tick"] == 0 => {
                let (a, b) = (&r.value, &states0[&k]);
                for key in ["x_m", "y_m", "u_mps", "v_mps", "r_radps"] {
                    worst_pose = worst_pose.max((num(a, key) - num(b, key)).abs());
                }
                worst_pose = worst_pose.max(wrap(num(a, "psi_rad") - num(b, "psi_rad")).abs());
                n_states += 1;
            }
            "uuv/guidance" => {
                let (a, b) = (&r.value, &guid0[&k]);
                assert_eq!(a["fail_safe"], false, "cycle {k}: {a}");
                worst_cmd = worst_cmd
                    .max((num(a, "yaw_delta_rad") - num(b, "yaw_delta_rad")).abs())
                    .max((num(a, "speed_mps") - num(b, "speed_mps")).abs());
            }
            _ => {}
        }
    }
    assert_eq!(n_frames, frames0.len(), "every cycle decided on the vehicle's scan");
    assert_eq!(n_states, states0.len(), "every decision state from the vehicle's odometry");
    assert!(worst_pose < 1e-6, "a decision state is {worst_pose} off the vehicle's (anchored)");
    assert!(worst_cmd < 1e-5, "a command differs by {worst_cmd} from the simulated run's");

    // 4. the vehicle received those commands as Twists, in order
    let ev = lines(&log);
    let cmds: Vec<&Value> = ev.iter().filter(|e| e["event"] == "cmd").collect();
    let guid: Vec<&Value> =
        rec.iter().filter(|r| r.topic == "uuv/guidance").map(|r| &r.value).collect();
    assert_eq!(cmds.len(), guid.len(), "one Twist per recorded guidance");
    for (c, g) in cmds.iter().zip(&guid) {
        assert_eq!(num(c, "linear_x"), num(g, "speed_mps"));
        assert_eq!(num(c, "angular_z"), -num(g, "yaw_delta_rad"));
        assert_eq!(c["cycle"], g["cycle"], "the Twist answered the cycle the vehicle was in");
    }

    // 5. malformed input: counted, never fatal
    let bad = ev.iter().filter(|e| e["event"] == "bad").count() as u64;
    let summary = done.summary();
    let (rd, rs) = (uuv_e2e::rejected(&summary, "dynamics"), uuv_e2e::rejected(&summary, "sonar"));
    assert!(bad >= 4, "{bad} malformed pairs sent");
    for (who, n) in [("dynamics", rd), ("sonar", rs)] {
        assert!(n * 10 >= bad * 9 && n <= bad, "{who} rejected {n} of {bad} malformed messages");
    }
    eprintln!(
        "ros2 in: {} cycles decided on the Cyclone DDS vehicle's data (outcome {}), worst \
         decision-state error {worst_pose:.2e}, worst command difference {worst_cmd:.2e} from \
         the simulated run, {} Twists received, malformed {bad} sent, rejected {rd} (odometry) \
         {rs} (scan); wall {:.1} s",
        n_frames,
        done.outcome(),
        cmds.len(),
        summary["wall_s"].as_f64().unwrap_or(0.0)
    );
}

/// Without ANSI colour codes (the services' log lines may carry them).
fn plain(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c == '\u{1b}' {
            for d in it.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

fn field(line: &str, key: &str) -> Option<f64> {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
        .and_then(|v| v.trim_matches(|c: char| !(c.is_ascii_digit() || c == '.')).parse().ok())
}

#[test]
fn a_ros2_vehicle_that_goes_quiet_aborts_the_mission_within_the_timeout() {
    let Some(path) = python_path() else { return };
    uuv_e2e::ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    let sim = simulate(dir.path());
    // the vehicle publishes nothing more once cycle 8 was sent
    let (done, log) = fly_replay(dir.path(), &path, domain(2), &sim.trace, &["--stop-after", "8"]);
    let logs = collect_logs(&done.run_dir);
    assert_eq!(done.status.code(), Some(3), "aborted: exit 3\n{}\n{logs}", done.stdout);
    let outcome = done.outcome();
    let reason = outcome["Aborted"].as_str().unwrap_or_else(|| panic!("{outcome}"));
    assert!(
        reason.contains("vehicle lost")
            && reason.contains("ROS 2 bridge")
            && reason.contains("Faulted"),
        "{reason}"
    );
    let ev = lines(&log);
    let stopped = ev.iter().find(|e| e["event"] == "stopped").expect("stopped event");
    let quiet_at = num(stopped, "unix_s");
    // the first bridge to see it: odometry (its watchdog has its own deadline) or the scan
    // (checked at each decision)
    let mut seen = Vec::new();
    for (role, what) in [("dynamics", "vehicle odometry lost"), ("sonar", "vehicle sonar lost")] {
        let text = plain(
            &std::fs::read_to_string(done.run_dir.join(format!("logs/{role}.log"))).expect("log"),
        );
        if let Some(l) = text.lines().find(|l| l.contains(what)) {
            seen.push((role, field(l, "unix_s").unwrap_or_else(|| panic!("no unix_s in {l}"))));
        }
    }
    let (role, at) = seen
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or_else(|| panic!("no loss line in the bridges' logs\n{logs}"));
    let after = at - quiet_at;
    assert!(
        after > 2.0 && after <= 3.0,
        "{role} saw the loss {after:.3} s after the vehicle went quiet (timeout 2 s)"
    );
    assert!(reason.starts_with(role) || seen.len() == 2, "{reason}: {seen:?}");
    eprintln!(
        "ros2 quiet: the vehicle went quiet after cycle {}; {role} saw it {after:.3} s later \
         ({seen:?}); mission {outcome}",
        stopped["cycle"]
    );
}

/// `input = ["odom"]` alone, as the MAVLink bridge does: the vehicle's odometry is the state,
/// the sonar simulates the scenario's map from it. Replaying the simulated run's decision
/// states, the simulated sonar must see exactly that run's scans (same world, pose, cycle and
/// noise seed), and the CNN must give that run's commands.
#[test]
fn the_simulated_sonar_scans_the_map_from_a_ros2_vehicles_odometry() {
    let Some(path) = python_path() else { return };
    uuv_e2e::ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    let sim = simulate(dir.path());
    let (done, _log) =
        fly_replay_input(dir.path(), &path, domain(3), &sim.trace, &[], r#"["odom"]"#);
    let logs = collect_logs(&done.run_dir);
    assert_eq!(done.outcome(), sim.run.outcome(), "{}\n{logs}", done.stdout);
    let rec = read_recording(&done.run_dir.join("recording.mcap"));
    let (mut frames, mut worst_cmd) = (0, 0.0f64);
    for r in &rec {
        let k = r.value["cycle"].as_u64().unwrap_or(u64::MAX);
        match r.topic.as_str() {
            "uuv/sonar_frame" => {
                // the pose is the anchored odometry (~1e-14 off): the ranges the same f32s
                assert_eq!(
                    r.value["ranges_m"],
                    sim.frames[&k]["ranges_m"],
                    "frame {k}: scanned from ({}, {}, {}), the simulated run's from ({}, {}, {})",
                    r.value["x_m"],
                    r.value["y_m"],
                    r.value["psi_rad"],
                    sim.frames[&k]["x_m"],
                    sim.frames[&k]["y_m"],
                    sim.frames[&k]["psi_rad"]
                );
                frames += 1;
            }
            "uuv/guidance" => {
                let (a, b) = (&r.value, &sim.guidance[&k]);
                worst_cmd = worst_cmd
                    .max((num(a, "yaw_delta_rad") - num(b, "yaw_delta_rad")).abs())
                    .max((num(a, "speed_mps") - num(b, "speed_mps")).abs());
            }
            _ => {}
        }
    }
    assert_eq!(frames, sim.frames.len());
    assert!(worst_cmd < 1e-5, "a command differs by {worst_cmd} from the simulated run's");
    eprintln!(
        "ros2 odom only: {frames} frames simulated from the Cyclone DDS vehicle's odometry equal \
         the simulated run's, worst command difference {worst_cmd:.2e}; outcome {}",
        done.outcome()
    );
}

/// `uuv-supervisor replay RUN.mcap --ros2`: a lockstep run's recording, played on a bus of its
/// own through the bridge's publisher (no service, no simulation), reaches the Cyclone DDS
/// peer as the live run's messages do: every scan, odometry message and command a recorded
/// one, none lost after the first.
#[test]
fn a_replay_plays_the_recording_through_the_ros2_bridge() {
    let Some(path) = python_path() else { return };
    let dir = tempfile::tempdir().expect("tmp");
    let sim = simulate(dir.path());
    let recording = sim.run.run_dir.join("recording.mcap");
    let d = domain(4);
    let rx = dir.path().join("rx.jsonl");
    let listener = listen(&path, d, &rx);
    let cfg = runtime(dir.path(), &format!("[ros2]\ndomain_id = {d}\nstamp = \"sim\"\n"));
    let out = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
        .current_dir(workspace_root())
        .arg("replay")
        .arg(&recording)
        .args(["--ros2", "--no-build", "--speed", "5", "--config"])
        .arg(&cfg)
        .env_remove("CARGO")
        .env("RUST_LOG", "info")
        .output()
        .expect("uuv-supervisor replay");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "replay: {}\n{stdout}\n{stderr}", out.status);
    assert!(!stdout.contains("live view"), "no live view unless asked for: {stdout}");
    let published = stdout
        .lines()
        .find_map(|l| l.strip_prefix("bus: ")?.strip_suffix(" messages published"))
        .and_then(|n| n.parse::<u64>().ok())
        .unwrap_or_else(|| panic!("no bus count: {stdout}"));
    finish_peer(listener, Duration::from_secs(30));
    let rec = read_recording(&recording);
    let replayed = uuv_supervisor::replay_bus::REPLAYED_TOPICS;
    let on_bus = rec.iter().filter(|m| replayed.contains(&m.topic.as_str())).count() as u64;
    assert_eq!(published, on_bus, "every bus message of the recording published");
    let seen = check_received(&rx, &rec);
    eprintln!("ros2 replay: {seen}");
    // the replay's run (its first line, in a run's form) was removed
    let first = stdout.lines().next().expect("a first line");
    assert!(first.starts_with("run ") && first.contains(" replay of "), "{first}");
    let root = first.split(" ipc root ").nth(1).and_then(|r| r.split(" prefix ").next());
    let root = PathBuf::from(root.expect("root"));
    let prefix = first.rsplit(" prefix ").next().expect("prefix");
    let left = uuv_e2e::run_files(prefix, &root);
    assert!(left.is_empty(), "the replay left {left:?}");
}
