//! Python on the bus: the `iceoryx2` Python package (a client nobody here wrote), through
//! `python/uuv_bus` and its generated `ctypes` layouts, joins a real run from the supervisor's
//! first line and reads sonar frames, vehicle states and guidance; every value it read must be
//! the one the run recorded (same cycle, same fields, bit for bit). The example
//! `python/examples/live_sonar.py` must print frames of the same run. The peer is installed
//! by `scripts/install-python-peers.sh` (CI runs it and sets `UUV_REQUIRE_PYTHON_PEERS`);
//! without it the test skips with a message.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use serde_json::Value;
use uuv_e2e::{Supervisor, collect_logs, fixture, read_recording, workspace_root};

/// The `PYTHONPATH` that finds `uuv_bus` and the installed `iceoryx2`, or `None` (and a
/// message) when the peer is not installed.
fn python_path() -> Option<String> {
    let root = workspace_root();
    let path =
        format!("{}:{}", root.join("python").display(), root.join(".peers/python").display());
    let ok = Command::new("python3")
        .args(["-c", "import iceoryx2, uuv_bus"])
        .env("PYTHONPATH", &path)
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(path);
    }
    let why = "the Python peer is not installed (python3 with the iceoryx2 package): run \
               scripts/install-python-peers.sh";
    // CI (.ci/run) installs it and sets this: a missing peer there is a failure.
    assert!(std::env::var_os("UUV_REQUIRE_PYTHON_PEERS").is_none(), "{why}");
    eprintln!("SKIPPED: {why}");
    None
}

fn python(path: &str, args: &[&str]) -> std::process::Child {
    Command::new("python3")
        .args(args)
        .current_dir(workspace_root())
        .env("PYTHONPATH", path)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting python3")
}

fn output(c: std::process::Child, what: &str) -> String {
    let Output { status, stdout, stderr } = c.wait_with_output().expect("python3");
    let (out, err) = (String::from_utf8_lossy(&stdout), String::from_utf8_lossy(&stderr));
    assert!(status.success(), "{what} failed: {status}\n{out}\n{err}");
    out.into_owned()
}

/// The recorded message of `topic` with the cycle (and tick) of the Python message `py`.
fn recorded<'a>(rec: &'a [uuv_e2e::Recorded], topic: &str, py: &Value) -> Vec<&'a Value> {
    rec.iter()
        .filter(|m| m.topic == topic)
        .map(|m| &m.value)
        .filter(|v| {
            v["cycle"] == py["cycle"] && (py.get("tick").is_none() || v["tick"] == py["tick"])
        })
        .collect()
}

/// Whether the recorded JSON `r` holds exactly the values the Python peer read as `py`.
fn same_message(topic: &str, py: &Value, r: &Value) -> Result<(), String> {
    let num = |v: &Value, k: &str| v[k].as_f64().ok_or_else(|| format!("{k} missing in {v}"));
    let mut fields: Vec<(&str, Value)> = Vec::new();
    let py = py.as_object().ok_or("not an object")?;
    for (k, v) in py {
        match (topic, k.as_str()) {
            ("uuv/sonar_frame", "pose") => {
                for p in ["x_m", "y_m", "psi_rad"] {
                    fields.push((p, v[p].clone()));
                }
            }
            ("uuv/sonar_frame", "ranges_m") => {
                let a = v.as_array().ok_or("ranges_m")?;
                let b = r["ranges_m"].as_array().ok_or("recorded ranges_m")?;
                if a.len() != shared_types::BEAM_COUNT || a.len() != b.len() {
                    return Err(format!("ranges: {} beams read, {} recorded", a.len(), b.len()));
                }
                for (i, (x, y)) in a.iter().zip(b).enumerate() {
                    // f32 on the bus; the recording writes the f32's shortest decimal
                    let (x, y) =
                        (x.as_f64().ok_or("range")? as f32, y.as_f64().ok_or("range")? as f32);
                    if x.to_bits() != y.to_bits() {
                        return Err(format!("beam {i}: read {x}, recorded {y}"));
                    }
                }
            }
            (_, "fail_safe") => {
                let want = r["fail_safe"].as_bool().ok_or("recorded fail_safe")?;
                if (v.as_u64() != Some(0)) != want {
                    return Err(format!("fail_safe: read {v}, recorded {want}"));
                }
            }
            _ => fields.push((k.as_str(), v.clone())),
        }
    }
    for (k, v) in fields {
        if let Some(u) = v.as_u64() {
            if r[k].as_u64() != Some(u) {
                return Err(format!("{k}: read {u}, recorded {}", r[k]));
            }
        } else {
            let (x, y) = (v.as_f64().ok_or_else(|| format!("{k}: {v}"))?, num(r, k)?);
            if x.to_bits() != y.to_bits() {
                return Err(format!("{k}: read {x:?}, recorded {y:?}"));
            }
        }
    }
    Ok(())
}

/// Tries to open the sonar topic with a `SonarFrame` of 78 beams (352 bytes, not 360: 79 beams
/// would pad to the same 360 and pass, iceoryx2 compares only name, size and alignment);
/// prints what happened.
const WRONG_LAYOUT: &str = r#"
import ctypes, sys
import uuv_bus
from uuv_bus.layouts import Pose
class SonarFrame(ctypes.Structure):
    _fields_ = [("cycle", ctypes.c_uint64), ("sim_time_s", ctypes.c_double), ("pose", Pose),
                ("ranges_m", ctypes.c_float * 78)]
    @staticmethod
    def type_name():
        return "uuv::SonarFrame"
run = uuv_bus.join_run(*uuv_bus.parse_run_line(sys.argv[1]), node_name="uuv-python-wrong")
uuv_bus.TOPICS["uuv/sonar_frame"] = SonarFrame
try:
    run.subscribe("uuv/sonar_frame", open_timeout_s=3.0)
    print("opened with a wrong layout")
except uuv_bus.BusError as e:
    print("refused:", e)
"#;

const COUNT: usize = 4;
const TOPICS: [&str; 3] = ["uuv/sonar_frame", "uuv/vehicle_state", "uuv/guidance"];

#[test]
fn a_python_subscriber_reads_the_values_the_run_recorded() {
    let Some(path) = python_path() else { return };
    let dir = tempfile::tempdir().expect("tmp");
    let s = |p: &Path| p.display().to_string();
    let (sc, cfg) = (s(&fixture("short.toml")), s(&fixture("runtime-fast.toml")));
    let model = s(&workspace_root().join("models/default.safetensors"));
    // Real time, 4x: the 40 s mission takes ~10 s, long enough for Python to join and read
    // several cycles (a late joiner sees no history: history_size is 0).
    let mut sup = Supervisor::start(
        dir.path(),
        &["--scenario", &sc, "--model", &model, "--config", &cfg, "--time-scale", "4"],
    );
    let line = sup.wait_for_line(" ipc root ", Duration::from_secs(60));
    let count = COUNT.to_string();
    let mut args = vec!["-m", "uuv_bus", "--run-line", &line, "--count", &count, "--timeout", "30"];
    args.extend(TOPICS);
    let dump = python(&path, &args);
    let example = python(
        &path,
        &["python/examples/live_sonar.py", "--run-line", &line, "--count", "2", "--no-plot"],
    );
    // A layout of another size than the Rust type (78 beams) is refused by iceoryx2 itself.
    let wrong = python(&path, &["-c", WRONG_LAYOUT, &line]);
    let dumped = output(dump, "python3 -m uuv_bus");
    let refused = output(wrong, "the wrong-layout check");
    assert!(
        refused.contains("refused: cannot open uuv/sonar_frame")
            && refused.contains("IncompatibleTypes"),
        "{refused}"
    );
    let printed = output(example, "live_sonar.py");
    let done = sup.finish(Duration::from_secs(120));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));

    let rec = read_recording(&dir.path().join("recording.mcap"));
    let per_topic = check_dump(&dumped, &rec);
    assert_eq!(per_topic, [COUNT; 3], "messages per topic {TOPICS:?}:\n{dumped}");

    // The example printed two frames of this run, described from the recorded values.
    let frames: Vec<&str> = printed.lines().filter(|l| l.starts_with("cycle ")).collect();
    assert_eq!(frames.len(), 2, "{printed}");
    for f in frames {
        let cycle: u64 = f.split_whitespace().nth(1).and_then(|c| c.parse().ok()).expect("cycle");
        let r = rec
            .iter()
            .find(|m| m.topic == "uuv/sonar_frame" && m.value["cycle"].as_u64() == Some(cycle))
            .unwrap_or_else(|| panic!("example printed cycle {cycle}, not in the recording"));
        let x = format!("x={:7.1}", r.value["x_m"].as_f64().expect("x"));
        assert!(f.contains(&x), "{f} vs recorded {x}");
    }
    eprintln!("python read {per_topic:?} messages of {TOPICS:?}, all as recorded");
}

/// Every line `python3 -m uuv_bus` printed is a recorded message, bit for bit, in cycle order
/// per topic; returns the count per topic of [`TOPICS`].
fn check_dump(dumped: &str, rec: &[uuv_e2e::Recorded]) -> [usize; 3] {
    let mut per_topic = [0usize; 3];
    let mut last_cycle = [None::<(u64, u64)>; 3];
    for l in dumped.lines() {
        let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}"));
        let topic = v["topic"].as_str().expect("topic");
        let i = TOPICS.iter().position(|t| *t == topic).expect("a subscribed topic");
        let msg = &v["msg"];
        let key = (msg["cycle"].as_u64().expect("cycle"), msg["tick"].as_u64().unwrap_or(0));
        assert!(last_cycle[i] < Some(key), "{topic}: {key:?} after {:?}", last_cycle[i]);
        last_cycle[i] = Some(key);
        let candidates = recorded(rec, topic, msg);
        assert!(
            !candidates.is_empty(),
            "{topic}: cycle {key:?} read from Python is not in the recording"
        );
        let errs: Vec<String> =
            candidates.iter().filter_map(|r| same_message(topic, msg, r).err()).collect();
        assert!(
            errs.len() < candidates.len(),
            "{topic} cycle {key:?}: the value read differs from the recording: {errs:?}\n{l}"
        );
        per_topic[i] += 1;
    }
    per_topic
}

/// `uuv-supervisor replay RUN.mcap --bus`: a lockstep run's recording played on a bus of its
/// own reads in Python, from the replay's first line, as the run's own bus did.
#[test]
fn a_python_subscriber_reads_a_replay_as_recorded() {
    let Some(path) = python_path() else { return };
    let dir = tempfile::tempdir().expect("tmp");
    let s = |p: &Path| p.display().to_string();
    let (sc, cfg) = (s(&fixture("short.toml")), s(&fixture("runtime-fast.toml")));
    let sim = Supervisor::start(dir.path(), &["--scenario", &sc, "--config", &cfg, "--lockstep"])
        .finish(Duration::from_secs(120));
    assert!(sim.status.success(), "{}\n{}", sim.stdout, collect_logs(&sim.run_dir));
    let recording = dir.path().join("recording.mcap");
    // 4x: the 35 s mission replays in ~9 s
    let mut replay = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
        .current_dir(workspace_root())
        .arg("replay")
        .arg(&recording)
        .args(["--bus", "--speed", "4", "--config", &cfg])
        .env_remove("CARGO")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("uuv-supervisor replay");
    let mut out = std::io::BufReader::new(replay.stdout.take().expect("stdout"));
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).expect("the run line");
    let line = line.trim().to_string();
    assert!(line.starts_with("run ") && line.contains(" replay of "), "{line}");
    let count = COUNT.to_string();
    let mut args = vec!["-m", "uuv_bus", "--run-line", &line, "--count", &count, "--timeout", "30"];
    args.extend(TOPICS);
    let dumped = output(python(&path, &args), "python3 -m uuv_bus");
    let status = replay.wait().expect("replay");
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut out, &mut rest).expect("stdout");
    assert!(status.success(), "replay: {status}\n{rest}");
    let per_topic = check_dump(&dumped, &read_recording(&recording));
    assert_eq!(per_topic, [COUNT; 3], "messages per topic {TOPICS:?}:\n{dumped}");
    eprintln!("python read {per_topic:?} messages of {TOPICS:?} of the replay, all as recorded");
}

#[test]
fn joining_a_run_that_does_not_exist_is_a_clear_error() {
    let Some(path) = python_path() else { return };
    let gone: PathBuf = tempfile::tempdir().expect("tmp").path().join("no-such-run");
    let c = python(
        &path,
        &[
            "-m",
            "uuv_bus",
            "--run-id",
            "nosuchrun",
            "--root",
            &gone.display().to_string(),
            "uuv/sonar_frame",
        ],
    );
    let o = c.wait_with_output().expect("python3");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("nosuchrun") && err.contains("not a directory"), "{err}");
    let c = python(&path, &["-m", "uuv_bus", "--run-id", "bad/id", "uuv/sonar_frame"]);
    let o = c.wait_with_output().expect("python3");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("invalid run id"), "{err}");
}
