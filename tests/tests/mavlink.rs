//! The MAVLink bridge against a vehicle nobody here wrote the protocol of: a fake ArduSub
//! (`python/tools/fake_ardusub.py`, pymavlink on loopback UDP) that follows the setpoints with
//! first-order kinematics. The CNN must steer it to the target of `scenarios/static-1.toml`
//! through the bridge (the fake vehicle's own position ends at the target, and its log holds
//! the commanded headings of the recording), and a heartbeat the fake vehicle stops mid-run
//! must be detected within 3 s, the vehicle told to hold and the mission aborted. The other
//! direction: a recording replayed as a vehicle's telemetry reaches a ground station written
//! with pymavlink (`python/tools/mavlink_gcs.py`) state for state.
//!
//! Real time scaled by [`SCALE`] (the fake vehicle integrates at the same scale). The peer is
//! installed by `scripts/install-python-peers.sh` (CI runs it and sets
//! `UUV_REQUIRE_PYTHON_PEERS`); without it the tests skip with a message.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;
use uuv_e2e::{Supervisor, collect_logs, fixture, read_recording, workspace_root};

/// Simulated seconds per wall second, of the supervisor's clock and of the fake vehicle.
const SCALE: &str = "10";

/// The `PYTHONPATH` that finds pymavlink, or `None` (and a message) when it is not installed.
fn python_path() -> Option<String> {
    let path = workspace_root().join(".peers/python").display().to_string();
    let ok = Command::new("python3")
        .args(["-c", "import pymavlink.mavutil"])
        .env("PYTHONPATH", &path)
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(path);
    }
    let why = "the Python peer is not installed (python3 with pymavlink): run \
               scripts/install-python-peers.sh";
    // CI (.ci/run) installs it and sets this: a missing peer there is a failure.
    assert!(std::env::var_os("UUV_REQUIRE_PYTHON_PEERS").is_none(), "{why}");
    eprintln!("SKIPPED: {why}");
    None
}

/// A loopback UDP port free right now.
fn free_port() -> u16 {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    s.local_addr().expect("addr").port()
}

/// The fake vehicle, started before the supervisor, 37 m north and 12 m west of its EKF
/// origin (so the bridge's anchoring is exercised), heading north like the scenario.
fn fake_vehicle(path: &str, port: u16, log: &Path, extra: &[&str]) -> Child {
    let connect = format!("udpout:127.0.0.1:{port}");
    let log = log.display().to_string();
    let mut args = vec![
        "python/tools/fake_ardusub.py",
        "--connect",
        &connect,
        "--time-scale",
        SCALE,
        "--north",
        "37",
        "--east",
        "-12",
        "--heading-deg",
        "0",
        "--duration",
        "240",
        "--log",
        &log,
    ];
    args.extend(extra);
    Command::new("python3")
        .args(&args)
        .current_dir(workspace_root())
        .env("PYTHONPATH", path)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting the fake vehicle")
}

/// A runtime configuration with the bridge on, listening on `port`, positions from
/// `position` (`local-ned`: `LOCAL_POSITION_NED`, or `global-int`: `GLOBAL_POSITION_INT`).
fn runtime(dir: &Path, port: u16, position: &str) -> PathBuf {
    let base = std::fs::read_to_string(fixture("runtime-fast.toml")).expect("fixture");
    // the default guidance budget (one period): the CNN decides within it on a loaded machine
    let base = base.replace("cycle_budget_s = 0.3", "cycle_budget_s = 1.0");
    let text = format!(
        "{base}\n[mavlink]\nenabled = true\nconnect = \"udpin:127.0.0.1:{port}\"\n\
         heartbeat_timeout_s = 2.0\nconnect_timeout_s = 20.0\nposition = \"{position}\"\n"
    );
    let p = dir.join("runtime.toml");
    std::fs::write(&p, text).expect("runtime.toml");
    p
}

fn events(log: &Path) -> Vec<Value> {
    std::fs::read_to_string(log)
        .unwrap_or_else(|e| panic!("{}: {e}", log.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

fn stop(mut c: Child) {
    // SAFETY: kill(2) on the pid of a child this test started and has not reaped.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    for _ in 0..100 {
        if let Ok(Some(_)) = c.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = c.kill();
    let _ = c.wait();
}

/// One mission of `scenarios/static-1.toml` through the bridge: the fake vehicle (with
/// `fake_args`) started first, then the supervisor with the bridge on and positions from
/// `position`; the vehicle runs on a moment after the supervisor ends (so what the bridge
/// sent last reaches its log) and is stopped. The temporary folder holds the run and the
/// vehicle's log (`vehicle.jsonl`).
fn fly(
    path: &str,
    fake_args: &[&str],
    position: &str,
    timeout: Duration,
) -> (tempfile::TempDir, PathBuf, uuv_e2e::Finished) {
    // built before the fake vehicle's clock starts
    uuv_e2e::ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    let port = free_port();
    let log = dir.path().join("vehicle.jsonl");
    let vehicle = fake_vehicle(path, port, &log, fake_args);
    let cfg = runtime(dir.path(), port, position).display().to_string();
    let sc = workspace_root().join("scenarios/static-1.toml").display().to_string();
    let sup = Supervisor::start(
        &dir.path().join("run"),
        &["--scenario", &sc, "--config", &cfg, "--time-scale", SCALE],
    );
    let done = sup.finish(timeout);
    std::thread::sleep(Duration::from_millis(300));
    stop(vehicle);
    (dir, log, done)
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

/// The largest distance from a recorded vehicle state to the fake vehicle's own track (its
/// positions when it received each setpoint, moved onto the map by the anchoring: its first
/// fix 37 m N, -12 m E is the scenario's start 100 m N, 400 m E), in metres. A wrong axis,
/// sign or origin in the bridge's conversion puts the recorded track metres to tens of metres
/// off the vehicle's.
fn track_error(rec: &[uuv_e2e::Recorded], ev: &[Value]) -> (f64, usize) {
    let track: Vec<(f64, f64)> = ev
        .iter()
        .filter(|e| e["event"] == "setpoint")
        .map(|e| {
            let (n, e) = (e["north"].as_f64().expect("north"), e["east"].as_f64().expect("east"));
            (n - 37.0 + 100.0, e + 12.0 + 400.0)
        })
        .collect();
    assert!(track.len() > 10, "{} setpoints", track.len());
    let seg = |p: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 {
            (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        ((p.0 - a.0 - t * dx).powi(2) + (p.1 - a.1 - t * dy).powi(2)).sqrt()
    };
    let states: Vec<(f64, f64)> = rec
        .iter()
        .filter(|m| m.topic == "uuv/vehicle_state")
        .map(|m| (m.value["x_m"].as_f64().expect("x"), m.value["y_m"].as_f64().expect("y")))
        .collect();
    let worst = states
        .iter()
        .map(|&p| track.windows(2).map(|w| seg(p, w[0], w[1])).fold(f64::INFINITY, f64::min))
        .fold(0.0, f64::max);
    (worst, states.len())
}

#[test]
fn the_cnn_steers_a_mavlink_vehicle_to_the_target() {
    let Some(path) = python_path() else { return };
    // and malformed input every wall second, which the bridge must count and survive
    let (_dir, log, done) =
        fly(&path, &["--bad-input-every", "1"], "local-ned", Duration::from_secs(240));
    let logs = collect_logs(&done.run_dir);
    assert!(done.status.success(), "{}\n{logs}", done.stdout);
    assert_eq!(done.outcome(), "Reached", "{}\n{logs}", done.stdout);
    let summary = done.summary();

    // The fake vehicle itself went there: its own last position, moved by the anchoring (its
    // first fix 37 m N, -12 m E is the scenario's start 100 m N, 400 m E), is at the target.
    let ev = events(&log);
    let exit = ev.iter().rev().find(|e| e["event"] == "exit").expect("exit event");
    let (n, e) = (exit["north"].as_f64().expect("north"), exit["east"].as_f64().expect("east"));
    let (x, y) = (n - 37.0 + 100.0, e + 12.0 + 400.0);
    let to_target = ((x - 1100.0).powi(2) + (y - 400.0).powi(2)).sqrt();
    // radius 10 m, plus what it moved after the bridge's last state (it holds after the stop)
    assert!(to_target < 25.0, "the fake vehicle ended {to_target:.1} m from the target ({x}, {y})");
    assert!(ev.iter().any(|e| e["event"] == "armed"), "the bridge armed the vehicle");
    assert!(
        ev.iter().any(|e| e["event"] == "mode" && e["custom_mode"] == 4),
        "the bridge set GUIDED"
    );
    for id in [30, 32] {
        assert!(
            ev.iter().any(|e| e["event"] == "message interval" && e["id"] == id),
            "the bridge asked for message {id}"
        );
    }

    // Every malformed message the vehicle sent before the bridge stopped was counted: the
    // bridge's last line says how many it rejected (guidance rejections apart).
    let bridge_log =
        plain(&std::fs::read_to_string(done.run_dir.join("logs/dynamics.log")).expect("log"));
    let line =
        bridge_log.lines().find(|l| l.contains("stopped: the vehicle holds")).expect("stop line");
    let (rejected, stopped_at) =
        (field(line, "rejected").expect("rejected"), field(line, "unix_s").expect("unix_s"));
    let bad: Vec<&Value> = ev.iter().filter(|e| e["event"] == "bad input").collect();
    let sent_before = 3 * bad
        .iter()
        .filter(|e| e["unix_s"].as_f64().is_some_and(|t| t < stopped_at - 0.1))
        .count();
    let sent = 3 * bad.len();
    assert!(sent_before >= 30, "{sent_before} malformed messages sent during the run");
    assert!(
        (sent_before as f64..=sent as f64).contains(&rejected),
        "the bridge rejected {rejected}; the vehicle sent {sent_before} before its stop, {sent} in all"
    );
    assert!(uuv_e2e::rejected(&summary, "dynamics") >= sent_before as u64, "{summary}");

    // Every setpoint: MAV_FRAME_LOCAL_NED, the documented mask, accepted in GUIDED.
    let sps: Vec<&Value> = ev.iter().filter(|e| e["event"] == "setpoint").collect();
    assert!(sps.iter().all(|s| s["frame"] == 1 && s["type_mask"] == 2503 && s["accepted"] == true));
    let yaws: Vec<f32> = sps.iter().map(|s| s["yaw"].as_f64().expect("yaw") as f32).collect();

    // The recorded guidance of each cycle, applied to the recorded decision heading, is a yaw
    // the fake vehicle received over MAVLink.
    let rec = read_recording(&done.run_dir.join("recording.mcap"));
    let mut psi_k = std::collections::HashMap::new();
    for m in rec.iter().filter(|m| m.topic == "uuv/vehicle_state" && m.value["tick"] == 0) {
        psi_k.insert(m.value["cycle"].as_u64().expect("cycle"), m.value["psi_rad"].as_f64());
    }
    let (mut found, mut total) = (0, 0);
    for g in rec.iter().filter(|m| m.topic == "uuv/guidance") {
        let k = g.value["cycle"].as_u64().expect("cycle");
        let Some(Some(psi)) = psi_k.get(&k) else { continue };
        total += 1;
        let want =
            uuv_control::wrap_angle(psi + g.value["yaw_delta_rad"].as_f64().expect("yaw_delta"))
                as f32;
        if yaws.iter().any(|&y| (y - want).abs() < 1e-5) {
            found += 1;
        }
    }
    assert!(total > 100, "{total} guidance messages recorded");
    // and the recorded states lie on the fake vehicle's own track (LOCAL_POSITION_NED)
    let (worst, n_states) = track_error(&rec, &ev);
    assert!(worst < 3.0, "a recorded state is {worst:.2} m off the vehicle's track");
    // a guidance that arrives after the next tick is rejected by the bridge (and counted):
    // allow a few on a loaded machine
    assert!(found * 100 >= total * 95, "{found} of {total} commanded headings reached the vehicle");
    eprintln!(
        "mavlink: reached in {} cycles, {} setpoints received by the fake vehicle, \
         {found}/{total} recorded commands found among them, {rejected} of {sent} malformed \
         messages rejected, {n_states} states within {worst:.2} m of the vehicle's track, \
         wall {:.1} s",
        summary["cycles"],
        sps.len(),
        summary["wall_s"].as_f64().unwrap_or(0.0)
    );
}

#[test]
fn a_stopped_heartbeat_is_detected_within_3_s_and_the_vehicle_holds() {
    let Some(path) = python_path() else { return };
    // heartbeat off 3 wall seconds after the first setpoint (30 simulated seconds in); the
    // fake vehicle goes on a moment after the run, so the hold after the loss reaches its log
    let (_dir, log, done) =
        fly(&path, &["--stop-heartbeat-after", "3"], "local-ned", Duration::from_secs(120));
    let logs = collect_logs(&done.run_dir);
    assert_eq!(done.status.code(), Some(3), "aborted: exit 3\n{}\n{logs}", done.stdout);
    let outcome = done.outcome();
    let reason = outcome["Aborted"].as_str().unwrap_or_else(|| panic!("{outcome}"));
    assert!(reason.contains("vehicle lost") && reason.contains("Faulted"), "{reason}");
    let summary = done.summary();
    let faults = uuv_e2e::events(&summary, "dynamics");
    assert!(
        faults.iter().any(|f| f["fault"].as_str().is_some_and(|s| s.contains("HEARTBEAT"))),
        "{faults:?}"
    );

    let ev = events(&log);
    let stopped = ev.iter().find(|e| e["event"] == "heartbeat stopped").expect("stopped event");
    let last_hb = stopped["last_heartbeat_unix_s"].as_f64().expect("last heartbeat time");
    let bridge_log =
        plain(&std::fs::read_to_string(done.run_dir.join("logs/dynamics.log")).expect("log"));
    let line = bridge_log
        .lines()
        .find(|l| l.contains("vehicle link lost"))
        .unwrap_or_else(|| panic!("no loss line in the bridge's log:\n{bridge_log}"));
    let detected = field(line, "unix_s").unwrap_or_else(|| panic!("no unix_s in {line}"));
    let silence = field(line, "silence_s").unwrap_or_else(|| panic!("no silence_s in {line}"));
    let after = detected - last_hb;
    eprintln!(
        "mavlink: heartbeat loss detected {after:.3} s after the last heartbeat (silence {silence:.3} s)"
    );
    // "After the timeout" is the bridge's own clock (the silence since it received the last
    // heartbeat); across the two processes the fake stamps its heartbeat when it writes it,
    // a little after the bytes left, so `after` may read a hair under the silence.
    assert!(silence > 2.0, "detected before the 2 s timeout: {line}");
    assert!(after > 1.95 && after <= 3.0, "detected {after:.3} s after the last heartbeat: {line}");

    // After the loss the vehicle was told to hold: zero-velocity setpoints while its
    // heartbeat was off, and no moving setpoint once the bridge knew (what it sent just before
    // may be logged a little after).
    let setpoints: Vec<&Value> = ev.iter().filter(|e| e["event"] == "setpoint").collect();
    let t = |e: &Value| e["unix_s"].as_f64().expect("unix_s");
    let holds: Vec<&&Value> = setpoints
        .iter()
        .filter(|s| s["vx"] == 0.0 && s["vy"] == 0.0 && s["heartbeat"] == false)
        .collect();
    assert!(!holds.is_empty() && holds.iter().all(|h| t(h) > last_hb), "no hold after the loss");
    let moving_after: Vec<&&Value> = setpoints
        .iter()
        .filter(|s| t(s) > detected + 0.1 && !(s["vx"] == 0.0 && s["vy"] == 0.0))
        .collect();
    assert!(moving_after.is_empty(), "moving setpoints after the loss: {moving_after:?}");
    let moving_before = setpoints.iter().filter(|s| s["vx"] != 0.0 || s["vy"] != 0.0).count();
    assert!(moving_before > 10, "the mission was under way: {moving_before} moving setpoints");
    eprintln!("mavlink: {} hold setpoints after the loss", holds.len());
}

#[test]
fn a_vehicle_that_leaves_guided_ends_the_mission() {
    let Some(path) = python_path() else { return };
    // a pilot switches to MANUAL 2 wall seconds after the first setpoint; heartbeats go on;
    // positions from GLOBAL_POSITION_INT this time
    let (_dir, log, done) =
        fly(&path, &["--leave-guided-after", "2"], "global-int", Duration::from_secs(120));
    let logs = collect_logs(&done.run_dir);
    assert_eq!(done.status.code(), Some(3), "aborted: exit 3\n{}\n{logs}", done.stdout);
    let bridge_log =
        plain(&std::fs::read_to_string(done.run_dir.join("logs/dynamics.log")).expect("log"));
    let line = bridge_log
        .lines()
        .find(|l| l.contains("left GUIDED"))
        .unwrap_or_else(|| panic!("no mode line in the bridge's log:\n{bridge_log}"));
    assert!(line.contains("custom_mode=19"), "{line}");
    assert!(!bridge_log.contains("vehicle link lost"), "the heartbeat never stopped");
    let detected = field(line, "unix_s").expect("unix_s");
    let ev = events(&log);
    let left = ev.iter().find(|e| e["event"] == "left guided").expect("left event");
    let left_at = left["unix_s"].as_f64().expect("unix_s");
    // seen at the next heartbeat (1 Hz) plus one wake of the bridge
    assert!(
        detected > left_at && detected - left_at <= 1.5,
        "detected {:.3} s after",
        detected - left_at
    );
    let moving_after = ev
        .iter()
        .filter(|e| {
            e["event"] == "setpoint" && e["unix_s"].as_f64().is_some_and(|t| t > detected + 0.1)
        })
        .filter(|e| !(e["vx"] == 0.0 && e["vy"] == 0.0))
        .count();
    assert_eq!(moving_after, 0, "moving setpoints after the bridge saw the mode change");
    // GLOBAL_POSITION_INT, converted to metres from its first fix, puts the recorded states
    // on the vehicle's own track too
    let rec = read_recording(&done.run_dir.join("recording.mcap"));
    let (worst, n_states) = track_error(&rec, &ev);
    eprintln!("mavlink: global-int: {n_states} states within {worst:.2} m of the vehicle's track");
    assert!(worst < 3.0, "a recorded state is {worst:.2} m off the vehicle's track");
}

/// `uuv-supervisor replay RUN.mcap --mavlink udpout:...`: a lockstep run's recording streamed
/// as a vehicle's telemetry to a ground station written with pymavlink
/// (`python/tools/mavlink_gcs.py`, which converts with its own code): one heartbeat per cycle
/// from a submarine, and per recorded state, in order, an ATTITUDE, a LOCAL_POSITION_NED and a
/// GLOBAL_POSITION_INT that give that state back.
#[test]
fn a_replay_streams_the_recorded_vehicle_to_a_ground_station() {
    let Some(path) = python_path() else { return };
    let dir = tempfile::tempdir().expect("tmp");
    let sc = fixture("short.toml").display().to_string();
    let cfg = fixture("runtime-fast.toml").display().to_string();
    let sim = Supervisor::start(
        &dir.path().join("sim"),
        &["--scenario", &sc, "--config", &cfg, "--lockstep"],
    )
    .finish(Duration::from_secs(120));
    assert!(sim.status.success(), "{}\n{}", sim.stdout, collect_logs(&sim.run_dir));
    let recording = sim.run_dir.join("recording.mcap");
    let port = free_port();
    let rx = dir.path().join("gcs.jsonl");
    let mut gcs = Command::new("python3")
        .args(["python/tools/mavlink_gcs.py", "--listen"])
        .arg(format!("udpin:127.0.0.1:{port}"))
        .args(["--origin", "47.5,-122.25", "--idle", "3", "--duration", "120", "--out"])
        .arg(&rx)
        .current_dir(workspace_root())
        .env("PYTHONPATH", &path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting the ground station");
    let mut ready = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(gcs.stdout.take().expect("stdout")),
        &mut ready,
    )
    .expect("ready line");
    assert_eq!(ready.trim(), "ready");
    let out = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
        .current_dir(workspace_root())
        .arg("replay")
        .arg(&recording)
        .arg("--mavlink")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .args(["--origin", "47.5,-122.25", "--system-id", "7", "--speed", "10", "--no-build"])
        .env_remove("CARGO")
        .output()
        .expect("uuv-supervisor replay");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "replay: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let end = std::time::Instant::now() + Duration::from_secs(30);
    while gcs.try_wait().expect("gcs").is_none() {
        assert!(std::time::Instant::now() < end, "the ground station did not stop");
        std::thread::sleep(Duration::from_millis(50));
    }
    let rec = read_recording(&recording);
    let states: Vec<&Value> =
        rec.iter().filter(|m| m.topic == "uuv/vehicle_state").map(|m| &m.value).collect();
    assert!(states.len() > 200, "{} states recorded", states.len());
    assert!(
        stdout.contains(&format!("MAVLink: {} states streamed (0 skipped", states.len())),
        "{stdout}"
    );
    let got = events(&rx);
    let of = |t: &str| got.iter().filter(|m| m["type"] == t).collect::<Vec<_>>();
    let (hb, att, local, global) =
        (of("HEARTBEAT"), of("ATTITUDE"), of("LOCAL_POSITION_NED"), of("GLOBAL_POSITION_INT"));
    let cycles: std::collections::BTreeSet<u64> =
        states.iter().map(|s| s["cycle"].as_u64().expect("cycle")).collect();
    assert_eq!(hb.len(), cycles.len(), "one heartbeat per cycle");
    for h in &hb {
        // MAV_TYPE_SUBMARINE 12, MAV_AUTOPILOT_GENERIC 0, SAFETY_ARMED 128, ACTIVE 4
        assert_eq!((h["sysid"].as_u64(), h["mavtype"].as_u64()), (Some(7), Some(12)), "{h}");
        assert_eq!(h["autopilot"].as_u64(), Some(0), "{h}");
        assert!(h["base_mode"].as_u64().is_some_and(|b| b & 128 != 0), "{h}");
        assert_eq!(h["system_status"].as_u64(), Some(4), "{h}");
    }
    assert_eq!(
        (att.len(), local.len(), global.len()),
        (states.len(), states.len(), states.len()),
        "every state, whole, over loopback"
    );
    let num = |v: &Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("no {k} in {v}"));
    let wrap = |a: f64| a.sin().atan2(a.cos());
    let mut worst_global: f64 = 0.0;
    for (i, s) in states.iter().enumerate() {
        let t_ms = (num(s, "sim_time_s") * 1000.0).round();
        let (a, l, g) = (att[i], local[i], global[i]);
        for m in [a, l, g] {
            assert_eq!(num(m, "t_ms"), t_ms, "state {i}: {m}");
        }
        let (x, y) = (num(s, "x_m"), num(s, "y_m"));
        assert!(wrap(num(a, "yaw") - num(s, "psi_rad")).abs() < 1e-6, "state {i}: {a} vs {s}");
        assert!((num(a, "yawspeed") - num(s, "r_radps")).abs() < 1e-6, "state {i}");
        assert_eq!((num(a, "roll"), num(a, "pitch")), (0.0, 0.0));
        // f32 positions and velocities
        assert!((num(l, "north") - x).abs() <= 1e-4 * x.abs().max(1.0), "state {i}: {l} vs {s}");
        assert!((num(l, "east") - y).abs() <= 1e-4 * y.abs().max(1.0), "state {i}: {l} vs {s}");
        assert_eq!(num(l, "z"), 0.0);
        assert!((num(l, "u") - num(s, "u_mps")).abs() < 1e-4, "state {i}: {l} vs {s}");
        assert!((num(l, "v") - num(s, "v_mps")).abs() < 1e-4, "state {i}: {l} vs {s}");
        // 1e-7 degrees: about a centimetre
        let e = (num(g, "north") - x).abs().max((num(g, "east") - y).abs());
        worst_global = worst_global.max(e);
        let hdg = num(s, "psi_rad").to_degrees().rem_euclid(360.0) * 100.0;
        let d = (num(g, "hdg_cdeg") - hdg).abs();
        assert!(d <= 1.0 || d >= 35_999.0, "state {i}: heading {g} vs {hdg}");
    }
    assert!(worst_global < 0.02, "a global fix is {worst_global} m off its state");
    eprintln!(
        "mavlink replay: {} states, {} heartbeats; worst global fix error {worst_global:.4} m",
        states.len(),
        hb.len()
    );
}
