//! The MCAP recorder: a thread fed by bounded crossbeam channels. The cycle thread only
//! `try_send`s a copy of each fixed-size message (no allocation, never blocks); when a
//! queue is full the message is dropped and counted. The obstacle tracks (6.7 kB each, one
//! per cycle) have their own short queue ([`TRACKS_QUEUE`]) so the main queue's slots stay
//! small. The thread encodes JSON with a JSON schema per topic, so Foxglove can open and plot
//! the file.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;

use crossbeam::channel::{Receiver, Sender, TrySendError, bounded, never, select};
use serde_json::json;
use shared_types::{
    Actuation, ClockTick, Guidance, HealthReport, ObstacleTracks, SonarFrame, VehicleState,
    WorldStatus,
};

/// Slots of the obstacle-tracks queue (one message per cycle; 1.7 MB).
pub const TRACKS_QUEUE: usize = 256;

/// Channel index of the obstacle tracks in [`TOPICS`].
const TRACKS_CHANNEL: usize = 7;

/// One recorded message.
// A sonar frame is 360 bytes and the others < 80: the queue holds fixed-size copies on
// purpose, so the cycle thread never allocates (boxing would).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Msg {
    /// Clock tick.
    Clock(ClockTick),
    /// Vehicle state.
    State(VehicleState),
    /// Sonar frame.
    Sonar(SonarFrame),
    /// Guidance.
    Guidance(Guidance),
    /// Actuation.
    Actuation(Actuation),
    /// World status.
    World(WorldStatus),
    /// Health report.
    Health(HealthReport),
}

/// A message with its receive time (wall clock, ns since the Unix epoch).
#[derive(Debug, Clone, Copy)]
pub struct Record {
    /// Receive time, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// The message.
    pub msg: Msg,
}

/// Cycle-side handle of the recorder.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<Sender<Record>>,
    tracks_tx: Option<Sender<(u64, ObstacleTracks)>>,
    dropped: Arc<AtomicU64>,
    written: Arc<AtomicU64>,
    thread: Option<JoinHandle<Result<(), String>>>,
    path: PathBuf,
}

/// Topic names in the recording.
pub const TOPICS: [&str; 8] = [
    "uuv/clock",
    "uuv/vehicle_state",
    "uuv/sonar_frame",
    "uuv/guidance",
    "uuv/actuation",
    "uuv/world_status",
    "uuv/health",
    "uuv/obstacle_tracks",
];

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl Recorder {
    /// Starts the recorder thread writing `path`, with a queue of `capacity` messages;
    /// `metadata` records (name, key-values) go first (the supervisor stores the scenario
    /// text under `scenario`, so `uuv-lab plot` can draw the map).
    pub fn start(
        path: &Path,
        capacity: usize,
        metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    ) -> Result<Self, String> {
        let file =
            File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let (tx, rx) = bounded(capacity);
        let (tracks_tx, tracks_rx) = bounded(TRACKS_QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let written = Arc::new(AtomicU64::new(0));
        let w = written.clone();
        let shown = path.display().to_string();
        let thread = std::thread::Builder::new()
            .name("uuv-recorder".into())
            .spawn(move || {
                write_loop(BufWriter::new(file), rx, tracks_rx, w, metadata)
                    .map_err(|e| format!("{shown}: {e}"))
            })
            .map_err(|e| format!("cannot start the recorder thread: {e}"))?;
        Ok(Self {
            tx: Some(tx),
            tracks_tx: Some(tracks_tx),
            dropped,
            written,
            thread: Some(thread),
            path: path.to_path_buf(),
        })
    }

    /// Queues an obstacle-tracks message (its own queue); never blocks. A full queue drops
    /// it (counted with the others).
    pub fn record_tracks(&self, tracks: &ObstacleTracks) {
        if let Some(tx) = &self.tracks_tx
            && tx.try_send((now_ns(), *tracks)).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues a message; never blocks. A full queue drops it (counted).
    pub fn record(&self, msg: Msg) {
        if let Some(tx) = &self.tx {
            match tx.try_send(Record { log_time_ns: now_ns(), msg }) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Messages dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Closes the queue, waits for the thread to write everything; returns messages written.
    pub fn finish(&mut self) -> Result<u64, String> {
        self.tx = None;
        self.tracks_tx = None;
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| "recorder thread panicked".to_string())??;
        }
        Ok(self.written.load(Ordering::Relaxed))
    }

    /// The recording's file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

fn schema(title: &str, fields: &[(&str, &str)]) -> Vec<u8> {
    let mut props = serde_json::Map::new();
    for (name, ty) in fields {
        let v = match *ty {
            "ranges" => json!({"type": "array", "items": {"type": "number"}}),
            "tracks" => json!({"type": "array", "items": {"type": "object", "properties": {
                "id": {"type": "integer"}, "status": {"type": "integer"},
                "x_m": {"type": "number"}, "y_m": {"type": "number"},
                "vx_mps": {"type": "number"}, "vy_mps": {"type": "number"},
                "speed_mps": {"type": "number"},
                "covariance": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
                "age_s": {"type": "number"}, "time_since_update_s": {"type": "number"},
                "hits": {"type": "integer"}, "misses": {"type": "integer"},
                "extent_m": {"type": "number"}, "radius_m": {"type": "number"}}}}),
            _ => json!({ "type": ty }),
        };
        props.insert((*name).to_string(), v);
    }
    serde_json::to_vec(&json!({"title": title, "type": "object", "properties": props}))
        .unwrap_or_default()
}

fn schemas() -> [(&'static str, Vec<u8>); 8] {
    let i = "integer";
    let n = "number";
    let b = "boolean";
    [
        (
            "uuv.ClockTick",
            schema(
                "ClockTick",
                &[("cycle", i), ("sim_time_s", n), ("budget_ns", i), ("mode", i), ("stop", b)],
            ),
        ),
        (
            "uuv.VehicleState",
            schema(
                "VehicleState",
                &[
                    ("cycle", i),
                    ("tick", i),
                    ("sim_time_s", n),
                    ("x_m", n),
                    ("y_m", n),
                    ("psi_rad", n),
                    ("psi_deg", n),
                    ("u_mps", n),
                    ("v_mps", n),
                    ("r_radps", n),
                ],
            ),
        ),
        (
            "uuv.SonarFrame",
            schema(
                "SonarFrame",
                &[
                    ("cycle", i),
                    ("sim_time_s", n),
                    ("x_m", n),
                    ("y_m", n),
                    ("psi_rad", n),
                    ("min_range_m", n),
                    ("ranges_m", "ranges"),
                ],
            ),
        ),
        (
            "uuv.Guidance",
            schema(
                "Guidance",
                &[
                    ("cycle", i),
                    ("sim_time_s", n),
                    ("yaw_delta_rad", n),
                    ("yaw_delta_deg", n),
                    ("speed_mps", n),
                    ("compute_ns", i),
                    ("policy", i),
                    ("fail_safe", b),
                ],
            ),
        ),
        (
            "uuv.Actuation",
            schema(
                "Actuation",
                &[
                    ("cycle", i),
                    ("tick", i),
                    ("sim_time_s", n),
                    ("tau_u_n", n),
                    ("tau_r_nm", n),
                    ("fail_safe", b),
                ],
            ),
        ),
        (
            "uuv.WorldStatus",
            schema(
                "WorldStatus",
                &[
                    ("cycle", i),
                    ("sim_time_s", n),
                    ("clearance_m", n),
                    ("target_distance_m", n),
                    ("collision", b),
                    ("out_of_map", b),
                    ("target_reached", b),
                ],
            ),
        ),
        (
            "uuv.HealthReport",
            schema(
                "HealthReport",
                &[
                    ("role", i),
                    ("state", i),
                    ("pid", i),
                    ("seq", i),
                    ("cycle", i),
                    ("last_step_ns", i),
                    ("rejected_inputs", i),
                    ("deadline_misses", i),
                ],
            ),
        ),
        (
            "uuv.ObstacleTracks",
            schema(
                "ObstacleTracks",
                &[
                    ("cycle", i),
                    ("scan", i),
                    ("sim_time_s", n),
                    ("x_m", n),
                    ("y_m", n),
                    ("psi_rad", n),
                    ("count", i),
                    ("rejected_beams", i),
                    ("rejected_beams_total", i),
                    ("clusters", i),
                    ("dropped_clusters", i),
                    ("tracks", "tracks"),
                ],
            ),
        ),
    ]
}

/// JSON of an obstacle-tracks message (the `count` valid tracks), with its simulated time.
pub fn encode_tracks(m: &ObstacleTracks) -> (f64, serde_json::Value) {
    let tracks: Vec<serde_json::Value> = m
        .tracks()
        .iter()
        .map(|t| {
            json!({"id": t.id, "status": t.status, "x_m": t.x_m, "y_m": t.y_m,
                "vx_mps": t.vx_mps, "vy_mps": t.vy_mps, "speed_mps": t.speed_mps(),
                "covariance": t.covariance, "age_s": t.age_s,
                "time_since_update_s": t.time_since_update_s, "hits": t.hits,
                "misses": t.misses, "extent_m": t.extent_m, "radius_m": t.radius_m})
        })
        .collect();
    (
        m.time_s,
        json!({"cycle": m.cycle, "scan": m.scan, "sim_time_s": m.time_s, "x_m": m.pose.x_m,
            "y_m": m.pose.y_m, "psi_rad": m.pose.psi_rad, "count": m.count,
            "rejected_beams": m.rejected_beams, "rejected_beams_total": m.rejected_beams_total,
            "clusters": m.clusters, "dropped_clusters": m.dropped_clusters, "tracks": tracks}),
    )
}

/// JSON of one message and its channel index in [`TOPICS`], plus its simulated time.
pub fn encode(msg: &Msg) -> (usize, f64, serde_json::Value) {
    match msg {
        Msg::Clock(m) => (
            0,
            m.sim_time_s,
            json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "budget_ns": m.budget_ns, "mode": m.mode, "stop": m.stop != 0}),
        ),
        Msg::State(m) => (
            1,
            m.sim_time_s,
            json!({"cycle": m.cycle, "tick": m.tick, "sim_time_s": m.sim_time_s, "x_m": m.x_m, "y_m": m.y_m, "psi_rad": m.psi_rad, "psi_deg": m.psi_rad.to_degrees(), "u_mps": m.u_mps, "v_mps": m.v_mps, "r_radps": m.r_radps}),
        ),
        Msg::Sonar(m) => {
            let min = m.ranges_m.iter().copied().fold(f32::INFINITY, f32::min);
            (
                2,
                m.sim_time_s,
                json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "x_m": m.pose.x_m, "y_m": m.pose.y_m, "psi_rad": m.pose.psi_rad, "min_range_m": min, "ranges_m": m.ranges_m.to_vec()}),
            )
        }
        Msg::Guidance(m) => (
            3,
            m.sim_time_s,
            json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "yaw_delta_rad": m.yaw_delta_rad, "yaw_delta_deg": m.yaw_delta_rad.to_degrees(), "speed_mps": m.speed_mps, "compute_ns": m.compute_ns, "policy": m.policy, "fail_safe": m.fail_safe != 0}),
        ),
        Msg::Actuation(m) => (
            4,
            m.sim_time_s,
            json!({"cycle": m.cycle, "tick": m.tick, "sim_time_s": m.sim_time_s, "tau_u_n": m.tau_u_n, "tau_r_nm": m.tau_r_nm, "fail_safe": m.fail_safe != 0}),
        ),
        Msg::World(m) => (
            5,
            m.sim_time_s,
            json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "clearance_m": m.clearance_m, "target_distance_m": m.target_distance_m, "collision": m.collision != 0, "out_of_map": m.out_of_map != 0, "target_reached": m.target_reached != 0}),
        ),
        Msg::Health(m) => (
            6,
            0.0,
            json!({"role": m.role, "state": m.state, "pid": m.pid, "seq": m.seq, "cycle": m.cycle, "last_step_ns": m.last_step_ns, "rejected_inputs": m.rejected_inputs, "deadline_misses": m.deadline_misses}),
        ),
    }
}

fn write_loop(
    out: BufWriter<File>,
    rx: Receiver<Record>,
    tracks_rx: Receiver<(u64, ObstacleTracks)>,
    written: Arc<AtomicU64>,
    metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
) -> Result<(), String> {
    let mut w = mcap::Writer::new(out).map_err(|e| e.to_string())?;
    for (name, metadata) in metadata {
        w.write_metadata(&mcap::records::Metadata { name, metadata }).map_err(|e| e.to_string())?;
    }
    let mut channels = [0u16; 8];
    for (i, (name, data)) in schemas().iter().enumerate() {
        let sid = w.add_schema(name, "jsonschema", data).map_err(|e| e.to_string())?;
        channels[i] = w
            .add_channel(sid, TOPICS[i], "json", &Default::default())
            .map_err(|e| e.to_string())?;
    }
    let mut seq = [0u32; 8];
    let mut buf = Vec::with_capacity(4096);
    let mut write = |i: usize, log_time: u64, sim: f64, value: serde_json::Value| {
        buf.clear();
        serde_json::to_writer(&mut buf, &value).map_err(|e| e.to_string())?;
        seq[i] += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channels[i],
            sequence: seq[i],
            log_time,
            publish_time: if sim.is_finite() && sim >= 0.0 { (sim * 1e9) as u64 } else { 0 },
        };
        w.write_to_known_channel(&header, &buf).map_err(|e| e.to_string())?;
        written.fetch_add(1, Ordering::Relaxed);
        Ok::<(), String>(())
    };
    // Both queues until both are closed (a closed one is replaced by `never`).
    let (mut rx, mut tracks_rx) = (rx, tracks_rx);
    let (mut open, mut tracks_open) = (true, true);
    while open || tracks_open {
        select! {
            recv(rx) -> rec => match rec {
                Ok(rec) => {
                    let (i, sim, value) = encode(&rec.msg);
                    write(i, rec.log_time_ns, sim, value)?;
                }
                Err(_) => {
                    open = false;
                    rx = never();
                }
            },
            recv(tracks_rx) -> rec => match rec {
                Ok((log_time, t)) => {
                    let (sim, value) = encode_tracks(&t);
                    write(TRACKS_CHANNEL, log_time, sim, value)?;
                }
                Err(_) => {
                    tracks_open = false;
                    tracks_rx = never();
                }
            },
        }
    }
    w.finish().map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recording_has_every_message_with_schemas() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("r.mcap");
        let meta = vec![(
            "scenario".to_string(),
            [("toml".to_string(), "name = \"x\"".to_string())].into(),
        )];
        let mut r = Recorder::start(&p, 16, meta).expect("start");
        r.record(Msg::State(VehicleState { cycle: 3, x_m: 12.5, ..Default::default() }));
        r.record(Msg::Guidance(Guidance {
            cycle: 3,
            yaw_delta_rad: 0.25,
            fail_safe: 1,
            ..Default::default()
        }));
        r.record(Msg::Sonar(SonarFrame::default()));
        let mut tracks = ObstacleTracks { cycle: 3, count: 1, ..Default::default() };
        tracks.tracks[0].id = 7;
        tracks.tracks[0].vx_mps = 4.0;
        r.record_tracks(&tracks);
        assert_eq!(r.finish().expect("finish"), 4);
        let bytes = std::fs::read(&p).expect("read");
        let mut topics = Vec::new();
        for m in mcap::MessageStream::new(&bytes).expect("stream") {
            let m = m.expect("message");
            assert_eq!(m.channel.message_encoding, "json");
            assert_eq!(m.channel.schema.as_ref().map(|s| s.encoding.as_str()), Some("jsonschema"));
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            topics.push((m.channel.topic.clone(), v));
        }
        assert_eq!(topics.len(), 4);
        // The tracks come through their own queue: order across the queues is not kept.
        let (t, v) =
            topics.remove(topics.iter().position(|t| t.0 == "uuv/obstacle_tracks").unwrap());
        assert_eq!(t, "uuv/obstacle_tracks");
        assert_eq!((v["cycle"].as_u64(), v["count"].as_u64()), (Some(3), Some(1)));
        assert_eq!(v["tracks"][0]["id"], 7);
        assert_eq!(v["tracks"][0]["speed_mps"], 4.0);
        assert_eq!(v["tracks"].as_array().map(|a| a.len()), Some(1), "only the valid tracks");
        assert_eq!(topics[0].0, "uuv/vehicle_state");
        assert_eq!(topics[0].1["x_m"], 12.5);
        assert_eq!(topics[1].1["fail_safe"], true);
        assert_eq!(topics[2].1["ranges_m"].as_array().map(|a| a.len()), Some(80));
    }

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_blocking() {
        let dir = tempfile::tempdir().expect("tmp");
        let (tx, _rx) = bounded(1);
        let r = Recorder {
            tx: Some(tx),
            tracks_tx: None,
            dropped: Arc::default(),
            written: Arc::default(),
            thread: None,
            path: dir.path().join("x"),
        };
        r.record(Msg::Clock(ClockTick::default()));
        r.record(Msg::Clock(ClockTick::default()));
        r.record(Msg::Clock(ClockTick::default()));
        assert_eq!(r.dropped(), 2);
    }
}
