//! The live view and the replay, checked with a client nobody here wrote: the official
//! Foxglove WebSocket client (`@foxglove/ws-protocol` under Node, `tests/live/foxglove_client.cjs`)
//! subscribes to the sonar and pose channels; every message it receives must decode and be a
//! message of the run's recording, in the recording's order; a stalled client holds up neither
//! the publisher nor another client. The peers are installed by
//! `scripts/install-peers.sh` (CI runs it); without them these tests skip with a message.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;
use uuv_e2e::{Supervisor, collect_logs, fixture, random_model, read_recording, workspace_root};

/// The Node modules of the peers, or `None` (and a message) when the script has not run.
fn peers() -> Option<PathBuf> {
    let m = workspace_root().join(".peers/node/node_modules");
    let ok = ["@foxglove/ws-protocol", "@foxglove/schemas", "ws"]
        .iter()
        .all(|p| m.join(p).join("package.json").is_file());
    let node = Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    if ok && node {
        return Some(m);
    }
    let why = "the test peers are not installed (node, @foxglove/ws-protocol): run \
               scripts/install-peers.sh";
    // CI (.ci/run) installs them and sets this: a missing peer there is a failure.
    assert!(std::env::var_os("UUV_REQUIRE_NODE_PEERS").is_none(), "{why}");
    eprintln!("SKIPPED: {why}");
    None
}

const TOPICS: &str = "/sonar/scan,/vehicle/pose,uuv/sonar_frame";

/// The official client running, its output read as it comes (a client whose stdout pipe
/// fills stops reading its socket: it would be a stalled client, and lose messages).
struct Client {
    child: std::process::Child,
    stdout: std::thread::JoinHandle<String>,
    stderr: std::thread::JoinHandle<String>,
}

/// Starts the official client on `url`, subscribed to the sonar and pose channels.
fn client(modules: &Path, url: &str) -> Client {
    let mut child = client_of(modules, url, TOPICS);
    let read = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            s
        })
    };
    let stdout = read(Box::new(child.stdout.take().expect("stdout")));
    let stderr = read(Box::new(child.stderr.take().expect("stderr")));
    Client { child, stdout, stderr }
}

/// Starts the official client on `url`, subscribed to `topics` (comma-separated); its output
/// is the caller's to read.
fn client_of(modules: &Path, url: &str, topics: &str) -> std::process::Child {
    Command::new("node")
        .arg(workspace_root().join("tests/live/foxglove_client.cjs"))
        .args([url, topics, "120000"])
        .env("NODE_PATH", modules)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting node")
}

/// What the client printed: the advertisements and the messages (topic, JSON) in order.
fn client_output(mut c: Client) -> (BTreeMap<String, Value>, Vec<(String, Value)>) {
    let status = c.child.wait().expect("node");
    let stdout = c.stdout.join().expect("stdout reader");
    let stderr = c.stderr.join().expect("stderr reader");
    assert!(status.success(), "client failed: {status}\n{stderr}");
    let mut ads = BTreeMap::new();
    let mut msgs = Vec::new();
    for line in stdout.lines() {
        let v: Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{line}: {e}"));
        if let Some(t) = v["advertise"].as_str() {
            ads.insert(t.to_string(), v);
        } else {
            msgs.push((v["topic"].as_str().expect("topic").to_string(), v["data"].clone()));
        }
    }
    (ads, msgs)
}

/// The live URL from a `live view: ws://...` line.
fn url_of(line: &str) -> String {
    line.split_whitespace().find(|w| w.starts_with("ws://")).expect("ws:// in the line").to_string()
}

/// The same JSON, numbers compared as f64 (JavaScript writes the float 120.0 as `120`).
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

/// Every received message is one of the recording's on its topic, in the recording's order
/// (the live view may drop messages for a slow client, never change or reorder them), and
/// each subscribed topic got messages. Returns the count per topic.
fn assert_subsequence_of_recording(
    recording: &Path,
    got: &[(String, Value)],
) -> BTreeMap<String, usize> {
    let rec = read_recording(recording);
    let mut counts = BTreeMap::new();
    for topic in TOPICS.split(',') {
        let want: Vec<&Value> = rec.iter().filter(|m| m.topic == topic).map(|m| &m.value).collect();
        let live: Vec<&Value> = got.iter().filter(|m| m.0 == topic).map(|m| &m.1).collect();
        assert!(!live.is_empty(), "no live message on {topic}");
        let mut i = 0;
        for m in &live {
            while i < want.len() && !same(want[i], m) {
                i += 1;
            }
            assert!(
                i < want.len(),
                "{topic}: live message not in the recording (or out of order): {m}"
            );
            i += 1;
        }
        counts.insert(topic.to_string(), live.len());
    }
    counts
}

/// The recording's message count on each topic of [`TOPICS`].
fn recorded_counts(recording: &Path) -> BTreeMap<String, usize> {
    let rec = read_recording(recording);
    TOPICS
        .split(',')
        .map(|t| (t.to_string(), rec.iter().filter(|m| m.topic == t).count()))
        .collect()
}

fn assert_advertised_schemas(ads: &BTreeMap<String, Value>) {
    let scan = &ads["/sonar/scan"];
    assert_eq!(scan["schemaName"], "foxglove.LaserScan");
    assert_eq!(
        (scan["encoding"].as_str(), scan["schemaEncoding"].as_str()),
        (Some("json"), Some("jsonschema"))
    );
    // The advertised schema is Foxglove's own (the vendored file of @foxglove/schemas).
    let schema: Value =
        serde_json::from_str(scan["schema"].as_str().expect("schema")).expect("JSON");
    let vendored: Value =
        serde_json::from_str(uuv_supervisor::channels::schemas::LASER_SCAN).expect("vendored");
    assert_eq!(schema, vendored);
    assert_eq!(ads["/vehicle/pose"]["schemaName"], "foxglove.PoseInFrame");
}

#[test]
fn the_official_client_sees_the_run_live_and_again_in_the_replay() {
    let Some(modules) = peers() else { return };
    let dir = tempfile::tempdir().expect("tmp");
    let s = |p: &Path| p.display().to_string();
    let (sc, mo) = (s(&fixture("short.toml")), s(&random_model()));
    let cfg = s(&fixture("runtime-lockstep.toml"));
    // Port 0: any free port (printed); the run waits for the client's subscription (at most
    // 300 s: only as long as a loaded machine needs to start Node), so it sees every cycle.
    let mut sup = Supervisor::start(
        dir.path(),
        &[
            "--scenario",
            &sc,
            "--model",
            &mo,
            "--config",
            &cfg,
            "--lockstep",
            "--live",
            "127.0.0.1:0",
            "--live-wait",
            "300",
        ],
    );
    let url = url_of(&sup.wait_for_line("live view: ws://", Duration::from_secs(60)));
    let c = client(&modules, &url);
    let done = sup.finish(Duration::from_secs(120));
    assert!(done.status.success(), "{}\n{}", done.stdout, collect_logs(&done.run_dir));
    let (ads, got) = client_output(c);
    assert_advertised_schemas(&ads);
    let rec = dir.path().join("recording.mcap");
    let counts = assert_subsequence_of_recording(&rec, &got);
    eprintln!("live: {counts:?}");
    // The client subscribed before the services started, and its topics' messages are fewer
    // than its queue on the server holds, so the lossy path cannot have dropped any: it got
    // every one of them.
    assert!(done.stdout.contains("live view: a client subscribed"), "{}", done.stdout);
    let recorded = recorded_counts(&rec);
    assert!(
        recorded.values().sum::<usize>() < uuv_supervisor::live::CLIENT_BACKLOG,
        "{recorded:?}"
    );
    assert_eq!(counts, recorded, "live messages per topic vs the recording's\n{}", done.stdout);
    // Every live LaserScan follows Foxglove's schema (validated by a third-party validator).
    let schema: Value =
        serde_json::from_str(uuv_supervisor::channels::schemas::LASER_SCAN).expect("schema");
    let v = jsonschema::validator_for(&schema).expect("validator");
    for (_, m) in got.iter().filter(|m| m.0 == "/sonar/scan") {
        assert!(v.is_valid(m), "{m}");
        assert_eq!(m["ranges"].as_array().map(Vec::len), Some(shared_types::BEAM_COUNT));
    }

    // The replay of that recording, through the live view, at 50 times the recorded pace.
    let mut replay = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
        .args(["replay"])
        .arg(&rec)
        .args(["--live", "127.0.0.1:0", "--speed", "50"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("uuv-supervisor replay");
    let mut lines =
        std::io::BufRead::lines(std::io::BufReader::new(replay.stdout.take().expect("stdout")));
    let first = lines.next().expect("a line").expect("utf-8");
    let c = client(&modules, &url_of(&first));
    let status = replay.wait().expect("replay");
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(status.success(), "replay: {status}\n{first}\n{rest:?}");
    assert!(rest.iter().any(|l| l.starts_with("replayed ")), "{rest:?}");
    let (ads, got) = client_output(c);
    assert_advertised_schemas(&ads);
    let counts = assert_subsequence_of_recording(&rec, &got);
    eprintln!("replay: {counts:?}");
}

#[test]
fn replay_of_a_file_that_is_not_a_recording_fails_with_its_name() {
    uuv_e2e::ensure_binaries();
    let dir = tempfile::tempdir().expect("tmp");
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file").expect("write");
    let out = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
        .arg("replay")
        .arg(&bad)
        .args(["--live", "127.0.0.1:0", "--no-wait"])
        .output()
        .expect("replay");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("bad.mcap") && err.contains("not a valid MCAP"), "{err}");
    let out = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
        .arg("replay")
        .arg(&bad)
        .args(["--live", "localhost", "--speed", "2"])
        .output()
        .expect("replay");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "clap usage error: {err}");
    assert!(err.contains("not an IP:PORT address"), "{err}");
    // the other outputs' options: named, never a start
    let run = |args: &[&str]| {
        let out = Command::new(uuv_e2e::bin_dir().join("uuv-supervisor"))
            .arg("replay")
            .arg(&bad)
            .args(args)
            .output()
            .expect("replay");
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (code, err) = run(&["--mavlink", "udpout:127.0.0.1:9", "--origin", "95,0"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("latitude must be in -90..=90"), "{err}");
    let (code, err) = run(&["--mavlink", "tcp:127.0.0.1:9"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("MAVLink address \"tcp:127.0.0.1:9\""), "{err}");
    let (code, err) = run(&["--bus", "--delay", "700"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--delay must be 0 to 600 seconds"), "{err}");
}

/// A child killed (SIGKILL, also when stopped) and reaped when dropped, so a failing test
/// leaves no process behind.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The lines a child prints on stdout, read by a thread of their own.
fn stdout_lines(c: &mut std::process::Child) -> mpsc::Receiver<String> {
    let out = std::io::BufReader::new(c.stdout.take().expect("stdout"));
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in out.lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

/// Publishes message `seq` on `ch` until `lines` shows a message (every 20 ms, at most 60 s);
/// returns the line.
fn publish_until_received(
    server: &uuv_supervisor::live::LiveServer,
    ch: usize,
    lines: &mpsc::Receiver<String>,
    seq: u64,
) -> String {
    let until = Instant::now() + Duration::from_secs(60);
    let msg = format!("{{\"seq\":{seq}}}");
    while Instant::now() < until {
        server.publish(ch, msg.as_bytes(), uuv_supervisor::recorder::now_ns());
        while let Ok(l) = lines.recv_timeout(Duration::from_millis(20)) {
            if l.contains("\"topic\"") {
                return l;
            }
        }
    }
    panic!("the client received no message in 60 s");
}

/// A client that stops reading (SIGSTOP: its socket fills, then the server's queue for it)
/// never holds up publishing, which the supervisor's live thread does for every message, nor
/// another client: the server drops the stalled client's oldest messages (or the client)
/// instead of waiting. 4000 messages of 32 KiB (125 MiB) are far more than the loopback
/// socket buffers and the client's 1024-message queue hold, so a server that waited on the
/// client would block here for good (caught by the watchdog, not by a duration).
#[test]
fn a_stalled_client_never_holds_up_publishing_or_the_other_clients() {
    let Some(modules) = peers() else { return };
    let mut server = uuv_supervisor::live::LiveServer::start("127.0.0.1:0".parse().expect("addr"))
        .expect("server");
    let ch = server
        .add_channel("/big", "big", "jsonschema", br#"{"type":"object"}"#.to_vec())
        .expect("channel");
    let url = format!("ws://{}", server.local_addr());
    let mut stalled = KillOnDrop(client_of(&modules, &url, "/big"));
    let stalled_lines = stdout_lines(&mut stalled.0);
    let first = publish_until_received(&server, ch, &stalled_lines, 0);
    assert!(first.contains("\"seq\":0"), "{first}");
    // Stopped: it reads nothing from now on (SIGKILL below works on a stopped process).
    unsafe { libc::kill(stalled.0.id() as i32, libc::SIGSTOP) };

    // The publisher thread gets the server and hands it back when done.
    let (done_tx, done_rx) = mpsc::channel();
    std::thread::spawn(move || {
        let pad = "x".repeat(32 * 1024);
        let started = Instant::now();
        for seq in 1..=4000u64 {
            let m = format!("{{\"seq\":{seq},\"pad\":\"{pad}\"}}");
            server.publish(ch, m.as_bytes(), uuv_supervisor::recorder::now_ns());
        }
        let _ = done_tx.send((started.elapsed(), server));
    });
    let (took, mut server) = done_rx
        .recv_timeout(Duration::from_secs(300))
        .expect("publishing blocked behind a stalled client");
    eprintln!("4000 x 32 KiB published past a stalled client in {took:?}");

    // Another client connects and is served while the stalled one is still there.
    let mut other = client_of(&modules, &url, "/big");
    let other_lines = stdout_lines(&mut other);
    let got = publish_until_received(&server, ch, &other_lines, 5000);
    assert!(got.contains("\"seq\":5000"), "{got}");
    drop(stalled);
    server.stop();
    let status = other.wait().expect("client");
    assert!(status.success(), "the second client ends cleanly when the server closes: {status}");
}
