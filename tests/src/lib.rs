//! Helpers for the end-to-end tests in `tests/tests/` that spawn the real process set:
//! building the binaries once, fixtures (scenarios, a seeded random model, a runtime config
//! with short timeouts), starting `uuv-supervisor` and waiting for it under a watchdog.
//!
//! No test asserts a duration: every wait is bounded by a watchdog that kills the process set
//! and fails the test with the logs, so a hang cannot stall CI.
#![warn(missing_docs)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant};

/// The repository root.
pub fn workspace_root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .canonicalize()
        .expect("workspace root")
}

/// A fixture file of this crate.
pub fn fixture(name: &str) -> PathBuf {
    workspace_root().join("tests/fixtures").join(name)
}

/// Directory of the binaries of the profile the tests were built with.
pub fn bin_dir() -> PathBuf {
    // target/<profile>/deps/uuv_e2e-<hash> -> target/<profile>
    let exe = std::env::current_exe().expect("test executable");
    let deps = exe.parent().expect("deps dir");
    deps.parent().expect("profile dir").to_path_buf()
}

static BUILD: Once = Once::new();

/// Builds the supervisor, the five services and `uuv-lab` (every binary of the workspace, same
/// profile as the tests) once per test binary, so plain `cargo test --workspace` works on a fresh clone.
pub fn ensure_binaries() {
    BUILD.call_once(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let profile_dir = bin_dir();
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let mut cmd = Command::new(cargo);
        // Every binary of the workspace, with the workspace's feature set: after
        // `cargo test --workspace` this only links (a `-p` list would resolve features
        // differently and rebuild shared crates).
        cmd.current_dir(workspace_root()).args(["build", "--workspace", "--bins"]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("running cargo build for the service binaries");
        assert!(status.success(), "cargo build of the service binaries failed: {status}");
    });
}

static MODEL: Mutex<Option<PathBuf>> = Mutex::new(None);

/// A seeded random CNN written once per test binary (any valid model serves the runtime).
pub fn random_model() -> PathBuf {
    cached_model(&MODEL, "random.safetensors", &|| {
        uuv_inference::model::Model::random(uuv_inference::engine::NetworkConfig::default(), 7)
            .expect("random model")
    })
}

static Q_MODEL: Mutex<Option<PathBuf>> = Mutex::new(None);

/// A seeded random Q-network (the DQN baseline's architecture) written once per test binary.
pub fn random_q_model() -> PathBuf {
    cached_model(&Q_MODEL, "random-q.safetensors", &|| {
        let config = uuv_inference::policy::dqn::q_network_config();
        uuv_inference::policy::dqn::random_q_model(config, 11).expect("random Q-network")
    })
}

/// The model `make` builds, written once per test binary as `file` (its path kept in `slot`).
fn cached_model(
    slot: &Mutex<Option<PathBuf>>,
    file: &str,
    make: &dyn Fn() -> uuv_inference::model::Model,
) -> PathBuf {
    let mut guard = slot.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = guard.as_ref() {
        return p.clone();
    }
    let dir = std::env::temp_dir().join(format!("uuv-e2e-model-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("model dir");
    let path = dir.join(file);
    make().save(&path).expect("saving the random model");
    *guard = Some(path.clone());
    path
}

static MOTION_MODEL: Mutex<Option<PathBuf>> = Mutex::new(None);

/// A seeded random motion-aware CNN (format version 2: predicted scans at 4, 8, 12 and 16 s)
/// written once per test binary.
pub fn random_motion_model() -> PathBuf {
    cached_model(&MOTION_MODEL, "random-motion.safetensors", &|| {
        let layout = uuv_inference::prediction::InputLayout::predicted(&[4.0, 8.0, 12.0, 16.0]);
        let config = uuv_inference::engine::NetworkConfig {
            input_width: layout.grid_width(),
            ..Default::default()
        };
        uuv_inference::model::Model::random(config, 7)
            .expect("random model")
            .with_inputs(layout)
            .expect("layout fits")
    })
}

/// What a supervisor run printed and how it ended.
#[derive(Debug)]
pub struct Finished {
    /// Exit status.
    pub status: ExitStatus,
    /// Everything printed on stdout.
    pub stdout: String,
    /// The run folder.
    pub run_dir: PathBuf,
}

impl Finished {
    /// The run's `summary.json`.
    pub fn summary(&self) -> serde_json::Value {
        let p = self.run_dir.join("summary.json");
        let text = std::fs::read_to_string(&p)
            .unwrap_or_else(|e| panic!("{}: {e}\n{}", p.display(), self.stdout));
        serde_json::from_str(&text).expect("summary.json")
    }

    /// Restarts of one role from the summary.
    pub fn restarts(&self, role: &str) -> u64 {
        let s = self.summary();
        s["restarts"]
            .as_array()
            .and_then(|a| a.iter().find(|e| e[0] == role))
            .and_then(|e| e[1].as_u64())
            .unwrap_or_else(|| panic!("no restart count for {role}: {s}"))
    }

    /// The outcome name in the summary (`"Reached"`, `"Collision"`, ... or `{"Aborted": ..}`).
    pub fn outcome(&self) -> serde_json::Value {
        self.summary()["outcome"].clone()
    }
}

/// A running `uuv-supervisor` with its stdout lines streamed to the test.
#[derive(Debug)]
pub struct Supervisor {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
    /// The run folder.
    pub run_dir: PathBuf,
}

impl Supervisor {
    /// Starts `uuv-supervisor run` with `args` (plus `--run-dir`, `--no-build`, `--no-figures`)
    /// from the repository root.
    pub fn start(run_dir: &Path, args: &[&str]) -> Supervisor {
        Self::start_as(run_dir, args, None)
    }

    /// [`Supervisor::start`] as the user and group `uid` (the test must run as root), with
    /// that user's default root base (no `XDG_RUNTIME_DIR` or `RUNTIME_DIRECTORY` of ours),
    /// from `run_dir` (every path in `args` and the config must then be absolute).
    pub fn start_as(run_dir: &Path, args: &[&str], uid: Option<u32>) -> Supervisor {
        ensure_binaries();
        std::fs::create_dir_all(run_dir).expect("run dir");
        let log = std::fs::File::create(run_dir.join("supervisor.log")).expect("supervisor.log");
        let mut cmd = Command::new(bin_dir().join("uuv-supervisor"));
        cmd.current_dir(workspace_root())
            .arg("run")
            .args(args)
            .arg("--run-dir")
            .arg(run_dir)
            .args(["--no-build", "--no-figures"])
            .env_remove("CARGO")
            // The tests read the children's info lines and inject faults themselves: a
            // developer's RUST_LOG or UUV_FAULT must not change what they see.
            .env("RUST_LOG", "info")
            .env_remove("UUV_FAULT");
        if let Some(uid) = uid {
            std::os::unix::process::CommandExt::uid(&mut cmd, uid);
            std::os::unix::process::CommandExt::gid(&mut cmd, uid);
            // another user may not reach this checkout: every path it needs is absolute
            cmd.current_dir(run_dir);
            cmd.env_remove("XDG_RUNTIME_DIR").env_remove("RUNTIME_DIRECTORY").env("HOME", "/");
        }
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .expect("starting uuv-supervisor");
        let out = child.stdout.take().expect("stdout");
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Supervisor { child, lines: rx, seen: Vec::new(), run_dir: run_dir.to_path_buf() }
    }

    /// The supervisor's pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Waits (watchdog `limit`) for a stdout line containing `needle`; returns it.
    pub fn wait_for_line(&mut self, needle: &str, limit: Duration) -> String {
        self.wait_for(&format!("{needle:?}"), |l| l.contains(needle), limit)
    }

    /// Waits (watchdog `limit`) for a progress line (`cycle N ...`, printed every 10 cycles
    /// that complete in time) with `N >= cycle`; returns it. A loaded machine may skip a
    /// cycle's line, so no exact cycle is awaited.
    pub fn wait_for_cycle(&mut self, cycle: u64, limit: Duration) -> String {
        let reached = |l: &str| {
            l.strip_prefix("cycle ")
                .and_then(|r| r.split_whitespace().next())
                .and_then(|n| n.parse::<u64>().ok())
                .is_some_and(|n| n >= cycle)
        };
        self.wait_for(&format!("progress at cycle >= {cycle}"), reached, limit)
    }

    /// Waits (watchdog `limit`) for a stdout line for which `pred` holds; returns it.
    fn wait_for(&mut self, what: &str, pred: impl Fn(&str) -> bool, limit: Duration) -> String {
        let end = Instant::now() + limit;
        loop {
            if let Some(l) = self.seen.iter().find(|l| pred(l)) {
                return l.clone();
            }
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left.min(Duration::from_millis(200))) {
                Ok(l) => self.seen.push(l),
                Err(_) if Instant::now() >= end => {
                    let _ = self.child.kill();
                    panic!(
                        "watchdog: no line with {what} within {limit:?}; output so far:\n{}\n{}",
                        self.seen.join("\n"),
                        self.logs()
                    );
                }
                Err(_) => {}
            }
        }
    }

    /// Child pids announced on stdout (`started <role> pid=<n>`), by role.
    pub fn child_pids(&self) -> Vec<(String, u32)> {
        self.seen
            .iter()
            .filter_map(|l| {
                let rest = l.strip_prefix("started ")?;
                let (role, pid) = rest.split_once(" pid=")?;
                let pid: u32 = pid.split_whitespace().next()?.parse().ok()?;
                Some((role.to_string(), pid))
            })
            .collect()
    }

    /// The run's iceoryx2 prefix and root, from the first stdout line.
    pub fn ipc_files(&mut self) -> (String, PathBuf) {
        let l = self.wait_for_line(" prefix ", Duration::from_secs(30));
        let root =
            l.split(" ipc root ").nth(1).and_then(|r| r.split(" prefix ").next()).expect("root");
        let prefix = l.rsplit(" prefix ").next().expect("prefix");
        (prefix.to_string(), PathBuf::from(root))
    }

    /// Sends `sig` to the supervisor.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on the pid of a child this test started and has not reaped.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Waits for the supervisor to exit, under a watchdog of `limit`.
    pub fn finish(mut self, limit: Duration) -> Finished {
        let end = Instant::now() + limit;
        loop {
            while let Ok(l) = self.lines.try_recv() {
                self.seen.push(l);
            }
            match self.child.try_wait().expect("try_wait") {
                Some(status) => {
                    // Drain what is left of stdout.
                    while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(200)) {
                        self.seen.push(l);
                    }
                    return Finished {
                        status,
                        stdout: self.seen.join("\n"),
                        run_dir: self.run_dir.clone(),
                    };
                }
                None if Instant::now() >= end => {
                    let _ = self.child.kill();
                    panic!(
                        "watchdog: supervisor still running after {limit:?}; output:\n{}\n{}",
                        self.seen.join("\n"),
                        self.logs()
                    );
                }
                None => std::thread::sleep(Duration::from_millis(20)),
            }
        }
    }

    fn logs(&self) -> String {
        collect_logs(&self.run_dir)
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The children's log files of a run, concatenated (for failure messages).
pub fn collect_logs(run_dir: &Path) -> String {
    let mut s = String::new();
    if let Ok(entries) = std::fs::read_dir(run_dir.join("logs")) {
        for e in entries.flatten() {
            s += &format!(
                "--- {}\n{}\n",
                e.path().display(),
                std::fs::read_to_string(e.path()).unwrap_or_default()
            );
        }
    }
    let sup = run_dir.join("supervisor.log");
    s += &format!("--- {}\n{}\n", sup.display(), std::fs::read_to_string(&sup).unwrap_or_default());
    s
}

/// Whether a process exists and is not a zombie.
pub fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            // state is the field after the parenthesised command name
            let state = stat.rsplit(')').next().and_then(|r| r.split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        }
        Err(_) => false,
    }
}

/// Waits (watchdog `limit`) until none of `pids` is alive.
pub fn wait_until_gone(pids: &[u32], limit: Duration, context: &str) {
    let end = Instant::now() + limit;
    while pids.iter().any(|&p| process_alive(p)) {
        if Instant::now() >= end {
            let alive: Vec<u32> = pids.iter().copied().filter(|&p| process_alive(p)).collect();
            for p in &alive {
                // SAFETY: kill(2) of a leftover test process; the test fails anyway.
                unsafe { libc::kill(*p as i32, libc::SIGKILL) };
            }
            panic!("watchdog: processes {alive:?} still alive after {limit:?}\n{context}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Files of a run still present: `/dev/shm/<prefix>*` and anything under the root.
pub fn run_files(prefix: &str, root: &Path) -> Vec<PathBuf> {
    // listed without following links (a link there is listed, not entered)
    let shm = shared_types::safe_fs::list_entries(Path::new("/dev/shm"), &|n| {
        n.as_encoded_bytes().starts_with(prefix.as_bytes())
    });
    let tree = shared_types::safe_fs::list_tree(root);
    let mut out = shm.files;
    out.extend(tree.files);
    out.extend(shm.skipped.into_iter().chain(tree.skipped).map(|s| s.path));
    out
}

/// The in-process mission (`uuv_lab::mission::run_mission`) of a scenario with the CNN of
/// `model`, the default vehicle, controller and noise-free sonar with seed 1: what a lockstep
/// run of the process set must reproduce.
pub fn in_process_mission(scenario: &Path, model: &Path) -> uuv_lab::mission::MissionResult {
    let root = workspace_root();
    let setup = uuv_lab::mission::MissionSetup {
        scenario: uuv_sonar::Scenario::load(scenario).expect("scenario"),
        vehicle: uuv_dynamics::VehicleParams::load(&root.join("config/vehicles/npsauv.toml"))
            .expect("vehicle"),
        control: uuv_control::ControllerConfig::load(&root.join("config/control.toml"))
            .expect("control"),
        sonar: uuv_sonar::SonarConfig::default(),
        sonar_seed: 1,
    };
    let model = uuv_inference::model::Model::load(model).expect("model");
    let mut policy =
        uuv_lab::mission::SensorOnly(uuv_inference::policy::CnnPolicy::new(model).expect("cnn"));
    uuv_lab::mission::run_mission(&setup, &mut policy)
}

/// The in-process mission of a scenario with the classical policy `name` (parameters from
/// `params`, or built in), set up as `uuv-inference` sets it up: the default vehicle and its
/// cruise speed.
pub fn in_process_classical(
    scenario: &Path,
    name: &str,
    params: Option<&Path>,
) -> uuv_lab::mission::MissionResult {
    in_process_sensor_policy(scenario, &|vehicle| {
        uuv_inference::policy::classical_by_name(name, vehicle, vehicle.cruise_speed_mps, params)
            .expect("classical policy")
    })
}

/// The in-process mission of a scenario with the DQN of `model` at the default vehicle's
/// cruise speed, as `uuv-inference --policy drl` sets it up.
pub fn in_process_drl(scenario: &Path, model: &Path) -> uuv_lab::mission::MissionResult {
    let model = uuv_inference::model::Model::load(model).expect("model");
    in_process_sensor_policy(scenario, &|vehicle| {
        let p = uuv_inference::policy::DqnPolicy::new(model.clone(), vehicle.cruise_speed_mps);
        Box::new(p.expect("Q-network"))
    })
}

/// The in-process mission of a scenario with the sensor-only policy `make` builds for the
/// default vehicle.
fn in_process_sensor_policy(
    scenario: &Path,
    make: &dyn Fn(&uuv_dynamics::VehicleParams) -> Box<dyn uuv_inference::policy::Policy>,
) -> uuv_lab::mission::MissionResult {
    let root = workspace_root();
    let vehicle = uuv_dynamics::VehicleParams::load(&root.join("config/vehicles/npsauv.toml"))
        .expect("vehicle");
    let policy = make(&vehicle);
    let setup = uuv_lab::mission::MissionSetup {
        scenario: uuv_sonar::Scenario::load(scenario).expect("scenario"),
        vehicle,
        control: uuv_control::ControllerConfig::load(&root.join("config/control.toml"))
            .expect("control"),
        sonar: uuv_sonar::SonarConfig::default(),
        sonar_seed: 1,
    };
    let mut policy = uuv_lab::mission::SensorOnly(policy);
    uuv_lab::mission::run_mission(&setup, &mut policy)
}

/// Asserts that a run's `trace.csv` equals an in-process mission bit for bit: same number of
/// decisions, same state at each decision, same command.
pub fn assert_same_trace(run_dir: &Path, expected: &uuv_lab::mission::MissionResult) {
    let rows = uuv_supervisor::trace::read_trace(&run_dir.join("trace.csv")).expect("trace.csv");
    assert_eq!(
        rows.len(),
        expected.steps.len(),
        "number of decisions differs\n{}",
        collect_logs(run_dir)
    );
    for (r, s) in rows.iter().zip(&expected.steps) {
        assert_eq!(r.cycle, s.cycle);
        let want = [s.state.x, s.state.y, s.state.psi, s.state.u, s.state.v, s.state.r];
        for (i, (a, b)) in r.state.iter().zip(want.iter()).enumerate() {
            assert_eq!(
                a.to_bits(),
                b.to_bits(),
                "cycle {} state component {i}: {a} vs {b}",
                r.cycle
            );
        }
        assert_eq!(
            r.yaw_delta_rad.to_bits(),
            s.command.yaw_delta_rad.to_bits(),
            "cycle {} yaw",
            r.cycle
        );
        assert_eq!(r.speed_mps.to_bits(), s.command.speed_mps.to_bits(), "cycle {} speed", r.cycle);
        assert!(!r.fail_safe, "cycle {} used the fail-safe", r.cycle);
    }
}

/// The summary outcome name an in-process outcome corresponds to.
pub fn outcome_name(o: uuv_lab::mission::Outcome) -> &'static str {
    match o {
        uuv_lab::mission::Outcome::Reached => "Reached",
        uuv_lab::mission::Outcome::Collision => "Collision",
        uuv_lab::mission::Outcome::OutOfMap => "OutOfMap",
        uuv_lab::mission::Outcome::Timeout => "Timeout",
    }
}

/// One message of a recording: its topic and its JSON (the supervisor's census type).
pub use uuv_supervisor::census::Message as Recorded;

/// Every message of an MCAP recording, read with the `mcap` reader library
/// (`uuv_supervisor::census::read_recording`); any error (a truncated or malformed file, a
/// message that is not JSON) fails the test.
pub fn read_recording(path: &Path) -> Vec<Recorded> {
    uuv_supervisor::census::read_recording(path).unwrap_or_else(|e| panic!("{e}"))
}

/// Checks that a run accounts for every cycle: the trace has one row for every cycle from 0
/// to its last (in real time, a cycle missing from it must be an overrun in `summary.json`
/// with its tick in the recording), the recording (a valid MCAP) holds a guidance of each
/// row, and each fail-safe cycle has a fail-safe guidance in the recording and a fault event
/// of that cycle in `summary.json` (its cause). Returns the recording.
pub fn assert_every_cycle_accounted(
    run_dir: &Path,
    rows: &[uuv_supervisor::trace::TraceRow],
    summary: &serde_json::Value,
) -> Vec<Recorded> {
    let rec = read_recording(&run_dir.join("recording.mcap"));
    assert_eq!(
        rec.len() as u64,
        summary["recorded"].as_u64().unwrap_or(0),
        "messages in the file vs the summary's count"
    );
    let events = summary["faults"].as_array().cloned().unwrap_or_default();
    // A real-time cycle that a stopped or dead process kept from completing took no decision
    // (no trace row, no guidance); it must be an overrun event of its own cycle, and its tick
    // must be in the recording. Lockstep runs have no overruns, so no gap at all.
    let overrun = |k: u64| {
        events.iter().any(|e| {
            e["cycle"] == k
                && e["role"] == "supervisor"
                && e["fault"]
                    .as_str()
                    .is_some_and(|f| f.contains("not complete when the next tick"))
        })
    };
    let ticked = |k: u64| rec.iter().any(|m| m.topic == "uuv/clock" && m.value["cycle"] == k);
    let mut expected = 0;
    for r in rows {
        assert!(r.cycle >= expected, "the trace repeats cycle {} or goes back", r.cycle);
        for k in expected..r.cycle {
            assert!(overrun(k), "cycle {k} is neither in the trace nor an overrun: {events:?}");
            assert!(ticked(k), "overrun cycle {k} has no clock tick in the recording");
        }
        expected = r.cycle + 1;
    }
    let guidance = |k: u64, fail_safe: Option<bool>| {
        rec.iter().any(|m| {
            m.topic == "uuv/guidance"
                && m.value["cycle"] == k
                && fail_safe.is_none_or(|f| m.value["fail_safe"] == f)
        })
    };
    for r in rows {
        assert!(guidance(r.cycle, None), "cycle {} has no guidance in the recording", r.cycle);
        if r.fail_safe {
            assert!(guidance(r.cycle, Some(true)), "cycle {}: no fail-safe record", r.cycle);
            assert!(
                events.iter().any(|e| e["cycle"] == r.cycle),
                "fail-safe cycle {} has no cause in summary.json: {events:?}",
                r.cycle
            );
        }
    }
    rec
}

/// The messages of a recording up to its first error (a recording whose writer was killed has
/// no footer): what the `mcap` reader reads, and the error it stopped at, if any.
pub fn read_recording_prefix(path: &Path) -> (Vec<Recorded>, Option<String>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut out = Vec::new();
    let stream = match mcap::MessageStream::new(&bytes) {
        Ok(s) => s,
        Err(e) => return (out, Some(e.to_string())),
    };
    for m in stream {
        match m {
            Ok(m) => {
                let value = serde_json::from_slice(&m.data)
                    .unwrap_or_else(|e| panic!("{}: message not JSON: {e}", path.display()));
                out.push(Recorded { topic: m.channel.topic.clone(), value });
            }
            Err(e) => return (out, Some(e.to_string())),
        }
    }
    (out, None)
}

/// Every child pid the supervisor announced (`started <role> pid=<n>`), restarts included.
pub fn all_child_pids(stdout: &str) -> Vec<u32> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix("started ")?.split_once(" pid=")?.1.split(' ').next())
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// The summary's fault events of one role.
pub fn events<'a>(summary: &'a serde_json::Value, role: &str) -> Vec<&'a serde_json::Value> {
    summary["faults"].as_array().expect("faults").iter().filter(|e| e["role"] == role).collect()
}

/// The inputs a role rejected, from the summary.
pub fn rejected(summary: &serde_json::Value, role: &str) -> u64 {
    summary["rejected_inputs"]
        .as_array()
        .and_then(|a| a.iter().find(|e| e[0] == role))
        .and_then(|e| e[1].as_u64())
        .unwrap_or_else(|| panic!("no rejected_inputs for {role}: {summary}"))
}

/// A copy of the fixture `runtime-faults.toml` in `dir` with each (from, to) replaced (the
/// fixture must hold every `from`) and `extra` appended.
pub fn runtime_with(dir: &Path, replace: &[(&str, &str)], extra: &str) -> PathBuf {
    let mut text = std::fs::read_to_string(fixture("runtime-faults.toml")).expect("fixture");
    for (from, to) in replace {
        assert!(text.contains(from), "fixture changed: no {from:?}");
        text = text.replace(from, to);
    }
    let p = dir.join("runtime.toml");
    std::fs::write(&p, format!("{text}\n{extra}")).expect("runtime.toml");
    p
}

/// The cycles of a trace that got control's fail-safe.
pub fn fail_safe_cycles(rows: &[uuv_supervisor::trace::TraceRow]) -> Vec<u64> {
    rows.iter().filter(|r| r.fail_safe).map(|r| r.cycle).collect()
}

/// Runs a lockstep mission of `scenario` with `faults` (`--fault` values) and the given
/// policy in the run folder `dir`; checks what every fault test needs: a clean exit, a
/// finished mission, no process and no file left, and a recording (read with the `mcap`
/// reader) that accounts for every cycle, or, when the recording ended early (a recorder
/// fault), is valid up to there. `injected`: the faults the summary must list (`faults` plus
/// the runtime file's `[[faults.inject]]` entries). Returns the run and its trace.
pub fn run_scenario_with_faults(
    dir: &Path,
    scenario: &Path,
    policy: &str,
    runtime: &Path,
    faults: &[&str],
    injected: usize,
) -> (Finished, Vec<uuv_supervisor::trace::TraceRow>) {
    let s = |p: &Path| p.display().to_string();
    let (sc, mo, cfg) = (s(scenario), s(&random_model()), s(runtime));
    let mut args: Vec<&str> =
        vec!["--scenario", &sc, "--model", &mo, "--config", &cfg, "--policy", policy, "--lockstep"];
    for f in faults {
        args.extend(["--fault", f]);
    }
    let mut sup = Supervisor::start(dir, &args);
    let (prefix, root) = sup.ipc_files();
    let done = sup.finish(Duration::from_secs(180));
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
    let rows = uuv_supervisor::trace::read_trace(&dir.join("trace.csv")).expect("trace.csv");
    if summary["recording_failure"].is_null() {
        assert_every_cycle_accounted(dir, &rows, &summary);
    } else {
        let n = read_recording(&dir.join("recording.mcap")).len() as u64;
        assert_eq!(Some(n), summary["recorded"].as_u64(), "{summary}");
    }
    (done, rows)
}
