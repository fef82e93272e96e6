//! The MCAP recorder: a thread fed by bounded crossbeam channels. The cycle thread only
//! `try_send`s a copy of each fixed-size message (no allocation, never blocks); when a
//! queue is full the message is dropped and counted. The obstacle tracks (6.7 kB each, one
//! per cycle) have their own short queue ([`TRACKS_QUEUE`]) so the main queue's slots stay
//! small. The thread encodes JSON with a JSON schema per topic, so Foxglove can open and plot
//! the file.
//!
//! The file is written in whole batches of messages ([`BATCH_BYTES`], unchunked MCAP records),
//! so the file always ends at a message boundary. A failed write (a full disk, `ENOSPC`, real
//! or injected by `recorder:disk-full,after_bytes=N`) or a panic of the recorder thread (the
//! injected `recorder:panic,at_cycle=N`) ends the recording cleanly: the file is cut back to
//! the last whole batch and closed with a data-end record and a footer (a valid MCAP without
//! a summary section), every message not in it is counted as lost, and the mission goes on.

use std::cell::RefCell;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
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

/// Bytes of messages collected before they are written to the file in one go.
pub const BATCH_BYTES: usize = 16 * 1024;

/// Bytes of the data-end record, the footer and the closing magic that close a recording cut
/// short (kept free under an injected disk limit).
const TAIL_BYTES: u64 = 13 + 29 + 8;

/// Faults the recorder plays (docs/faults.md; none unless configured).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecorderFaults {
    /// `disk-full,after_bytes=N`: the file system is full once the recording holds N bytes.
    pub disk_full_after: Option<u64>,
    /// `panic,at_cycle=N`: the recorder thread panics at the clock tick of cycle N.
    pub panic_at_cycle: Option<u64>,
}

/// How a recording ended.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordingReport {
    /// Messages in the file.
    pub written: u64,
    /// Messages the recorder thread took but that are not in the file (after a failed write
    /// or its own crash).
    pub lost: u64,
    /// Size of the file, bytes.
    pub bytes: u64,
    /// Why the recording ended before the mission, if it did.
    pub failure: Option<String>,
    /// The last cycle whose clock tick the recorder had taken when it failed.
    pub failed_at_cycle: Option<u64>,
}

/// Cycle-side handle of the recorder.
#[derive(Debug)]
pub struct Recorder {
    tx: Option<Sender<Record>>,
    tracks_tx: Option<Sender<(u64, ObstacleTracks)>>,
    dropped: Arc<AtomicU64>,
    offered: Arc<AtomicU64>,
    thread: Option<JoinHandle<RecordingReport>>,
    report: Option<RecordingReport>,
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
        faults: RecorderFaults,
    ) -> Result<Self, String> {
        let file =
            File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let (tx, rx) = bounded(capacity);
        let (tracks_tx, tracks_rx) = bounded(TRACKS_QUEUE);
        let thread = std::thread::Builder::new()
            .name("uuv-recorder".into())
            .spawn(move || record_thread(file, rx, tracks_rx, metadata, faults))
            .map_err(|e| format!("cannot start the recorder thread: {e}"))?;
        Ok(Self {
            tx: Some(tx),
            tracks_tx: Some(tracks_tx),
            dropped: Arc::default(),
            offered: Arc::default(),
            thread: Some(thread),
            report: None,
            path: path.to_path_buf(),
        })
    }

    /// Queues an obstacle-tracks message (its own queue); never blocks. A full queue drops
    /// it (counted with the others).
    pub fn record_tracks(&self, tracks: &ObstacleTracks) {
        self.offered.fetch_add(1, Ordering::Relaxed);
        if let Some(tx) = &self.tracks_tx
            && tx.try_send((now_ns(), *tracks)).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues a message; never blocks. A full queue drops it (counted).
    pub fn record(&self, msg: Msg) {
        self.offered.fetch_add(1, Ordering::Relaxed);
        if let Some(tx) = &self.tx {
            match tx.try_send(Record { log_time_ns: now_ns(), msg }) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Messages dropped so far (queue full, or the recorder thread gone).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Messages handed to the recorder so far (written, dropped or lost).
    pub fn offered(&self) -> u64 {
        self.offered.load(Ordering::Relaxed)
    }

    /// Closes the queue, waits for the thread to write everything and close the file; returns
    /// how the recording ended (a second call returns the same).
    pub fn finish(&mut self) -> RecordingReport {
        self.tx = None;
        self.tracks_tx = None;
        if let Some(t) = self.thread.take() {
            // The thread catches its own panics; a join error cannot carry a report.
            let r = t.join().unwrap_or_else(|_| RecordingReport {
                failure: Some("recorder thread panicked".into()),
                ..Default::default()
            });
            self.report = Some(r);
        }
        self.report.clone().unwrap_or_default()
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

/// The recording's file, written in whole batches of messages: the `Write` side (the MCAP
/// writer's) only collects bytes; [`Batches::records_done`] writes a batch once it is
/// [`BATCH_BYTES`] long, so the file ends at a message boundary whatever happens.
#[derive(Debug)]
struct Batches {
    file: File,
    pending: Vec<u8>,
    pending_msgs: u64,
    /// Bytes in the file, all of whole batches.
    good: u64,
    /// Logical stream position (what the MCAP writer has written).
    pos: u64,
    /// Injected disk limit.
    limit: Option<u64>,
    written: u64,
    lost: u64,
    failure: Option<String>,
}

impl Batches {
    fn new(file: File, limit: Option<u64>) -> Self {
        Self {
            file,
            pending: Vec::with_capacity(2 * BATCH_BYTES),
            pending_msgs: 0,
            good: 0,
            pos: 0,
            limit,
            written: 0,
            lost: 0,
            failure: None,
        }
    }

    /// `msgs` whole messages (0: other records) are in the batch: write it once it is full.
    fn records_done(&mut self, msgs: u64) {
        self.pending_msgs += msgs;
        if self.pending.len() >= BATCH_BYTES {
            self.write_batch();
        }
    }

    /// Writes the batch; a failed write cuts the file back to its last whole batch and ends
    /// the recording (later messages count as lost).
    fn write_batch(&mut self) {
        let len = self.pending.len() as u64;
        if self.failure.is_none() && len > 0 {
            let fits = self.limit.is_none_or(|l| self.good + len + TAIL_BYTES <= l);
            let r = if fits {
                self.file.write_all(&self.pending)
            } else {
                Err(std::io::Error::from_raw_os_error(libc::ENOSPC))
            };
            match r {
                Ok(()) => {
                    self.good += len;
                    self.written += self.pending_msgs;
                    self.pending_msgs = 0;
                }
                Err(e) => {
                    tracing::error!(error = %e, bytes = self.good, "recording: write failed, recording ends");
                    self.failure = Some(format!("write failed after {} bytes: {e}", self.good));
                }
            }
        }
        self.lost += self.pending_msgs;
        self.pending_msgs = 0;
        self.pending.clear();
    }

    /// After a failure: the file cut back to its last whole batch and closed as a valid MCAP
    /// without a summary section (data end, footer, magic).
    fn seal(&mut self) {
        self.lost += self.pending_msgs;
        self.pending_msgs = 0;
        self.pending.clear();
        let mut tail = Vec::with_capacity(TAIL_BYTES as usize);
        // DataEnd (opcode 0x0F): data_section_crc 0 (not computed).
        tail.push(0x0F);
        tail.extend_from_slice(&4u64.to_le_bytes());
        tail.extend_from_slice(&0u32.to_le_bytes());
        // Footer (opcode 0x02): no summary section, summary CRC 0.
        tail.push(0x02);
        tail.extend_from_slice(&20u64.to_le_bytes());
        tail.extend_from_slice(&[0; 20]);
        tail.extend_from_slice(mcap::MAGIC);
        let r = self
            .file
            .set_len(self.good)
            .and_then(|()| self.file.seek(SeekFrom::Start(self.good)))
            .and_then(|_| self.file.write_all(&tail));
        match r {
            Ok(()) => self.good += tail.len() as u64,
            Err(e) => {
                let f = self.failure.get_or_insert_default();
                *f += &format!("; closing the file failed: {e}");
            }
        }
    }
}

/// The MCAP writer's view of [`Batches`].
#[derive(Debug, Clone)]
struct BatchSink(Rc<RefCell<Batches>>);

impl Write for BatchSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let mut b = self.0.borrow_mut();
        b.pos += buf.len() as u64;
        if b.failure.is_none() {
            b.pending.extend_from_slice(buf);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for BatchSink {
    /// Only the position is asked for (unchunked MCAP never seeks back).
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        match pos {
            SeekFrom::Current(0) => Ok(self.0.borrow().pos),
            _ => Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "recorder: no seeking")),
        }
    }
}

/// The recorder thread: writes until both queues close; a panic (injected or not) or a
/// failed write ends the recording cleanly ([`Batches::seal`]).
fn record_thread(
    file: File,
    rx: Receiver<Record>,
    tracks_rx: Receiver<(u64, ObstacleTracks)>,
    metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    faults: RecorderFaults,
) -> RecordingReport {
    let batches = Rc::new(RefCell::new(Batches::new(file, faults.disk_full_after)));
    let sink = BatchSink(batches.clone());
    let mut cycle = None;
    let cycle_ref = &mut cycle;
    let (rx2, tracks_rx2) = (rx.clone(), tracks_rx.clone());
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        write_loop(sink, &batches, rx2, tracks_rx2, metadata, faults, cycle_ref)
    }));
    let mut b = batches.borrow_mut();
    if run.is_err() {
        // Whatever is queued or still comes until the end is lost, and counted.
        b.lost += rx.iter().count() as u64 + tracks_rx.iter().count() as u64;
    }
    match run {
        Ok(Ok(())) if b.failure.is_none() => {}
        Ok(Ok(())) => b.seal(),
        Ok(Err(e)) => {
            b.failure.get_or_insert(e);
            b.seal();
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            tracing::error!(panic = %what, "recorder thread panicked: recording ends");
            b.failure = Some(format!("recorder thread panicked: {what}"));
            b.seal();
        }
    }
    RecordingReport {
        written: b.written,
        lost: b.lost,
        bytes: b.good,
        failed_at_cycle: b.failure.as_ref().and(cycle),
        failure: b.failure.clone(),
    }
}

fn write_loop(
    sink: BatchSink,
    batches: &Rc<RefCell<Batches>>,
    rx: Receiver<Record>,
    tracks_rx: Receiver<(u64, ObstacleTracks)>,
    metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    faults: RecorderFaults,
    cycle: &mut Option<u64>,
) -> Result<(), String> {
    let opts = mcap::WriteOptions::new().use_chunks(false);
    let mut w = mcap::Writer::with_options(sink, opts).map_err(|e| e.to_string())?;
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
    batches.borrow_mut().records_done(0);
    let mut seq = [0u32; 8];
    let mut buf = Vec::with_capacity(4096);
    let mut write = |i: usize, log_time: u64, sim: f64, value: serde_json::Value| {
        if batches.borrow().failure.is_some() {
            batches.borrow_mut().lost += 1;
            return Ok(());
        }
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
        batches.borrow_mut().records_done(1);
        Ok::<(), String>(())
    };
    // Both queues until both are closed (a closed one is replaced by `never`).
    let (mut rx, mut tracks_rx) = (rx, tracks_rx);
    let (mut open, mut tracks_open) = (true, true);
    while open || tracks_open {
        select! {
            recv(rx) -> rec => match rec {
                Ok(rec) => {
                    if let Msg::Clock(t) = &rec.msg {
                        *cycle = Some(t.cycle);
                        if faults.panic_at_cycle == Some(t.cycle) && t.stop == 0 {
                            batches.borrow_mut().lost += 1; // this tick
                            panic!("fault injection: recorder panic at cycle {}", t.cycle);
                        }
                    }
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
    let mut b = batches.borrow_mut();
    if b.failure.is_none() {
        drop(b);
        // The summary and footer go to the batch, written last.
        w.finish().map_err(|e| e.to_string())?;
        b = batches.borrow_mut();
        b.write_batch();
    }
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
        let mut r = Recorder::start(&p, 16, meta, RecorderFaults::default()).expect("start");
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
        let report = r.finish();
        assert_eq!((report.written, report.lost, report.failure), (4, 0, None));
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
            offered: Arc::default(),
            thread: None,
            report: None,
            path: dir.path().join("x"),
        };
        r.record(Msg::Clock(ClockTick::default()));
        r.record(Msg::Clock(ClockTick::default()));
        r.record(Msg::Clock(ClockTick::default()));
        assert_eq!(r.dropped(), 2);
        assert_eq!(r.offered(), 3);
    }

    /// Records `cycles` cycles of a clock tick, 10 states and a sonar frame each.
    fn record_cycles(faults: RecorderFaults, cycles: u64) -> (RecordingReport, Vec<u8>, u64) {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("r.mcap");
        let mut r = Recorder::start(&p, 1 << 16, Vec::new(), faults).expect("start");
        for k in 0..cycles {
            r.record(Msg::Clock(ClockTick { cycle: k, ..Default::default() }));
            for tick in 0..10 {
                r.record(Msg::State(VehicleState { cycle: k, tick, ..Default::default() }));
            }
            r.record(Msg::Sonar(SonarFrame { cycle: k, ..Default::default() }));
        }
        let report = r.finish();
        let offered = r.offered() - r.dropped();
        (report, std::fs::read(&p).expect("read"), offered)
    }

    /// Every message of a recording, read with the `mcap` reader (an error fails the test).
    fn read_all(bytes: &[u8]) -> u64 {
        let mut n = 0;
        for m in mcap::MessageStream::new(bytes).expect("stream") {
            m.expect("message");
            n += 1;
        }
        n
    }

    #[test]
    fn a_full_disk_ends_the_recording_cleanly_and_counts_the_loss() {
        let limit = 40_000;
        let (report, bytes, offered) = record_cycles(
            RecorderFaults { disk_full_after: Some(limit), ..Default::default() },
            50,
        );
        assert!(
            report.failure.as_deref().is_some_and(|f| f.contains("No space left")),
            "{report:?}"
        );
        assert!(report.bytes <= limit && report.bytes == bytes.len() as u64, "{report:?}");
        assert!(report.written > 0 && report.lost > 0, "{report:?}");
        assert_eq!(report.written + report.lost, offered, "every message accounted");
        assert_eq!(read_all(&bytes), report.written);
        assert!(report.failed_at_cycle.is_some_and(|k| k < 50), "{report:?}");
    }

    #[test]
    fn a_recorder_panic_leaves_a_valid_file_up_to_its_last_batch() {
        let (report, bytes, offered) =
            record_cycles(RecorderFaults { panic_at_cycle: Some(30), ..Default::default() }, 50);
        assert!(report.failure.as_deref().is_some_and(|f| f.contains("panicked")), "{report:?}");
        assert_eq!(report.failed_at_cycle, Some(30));
        // Messages after the panic are counted as lost too.
        assert_eq!(report.written + report.lost, offered, "{report:?}");
        assert!(report.written > 0);
        assert_eq!(read_all(&bytes), report.written);
    }

    #[test]
    fn without_faults_every_message_is_in_the_file() {
        let (report, bytes, offered) = record_cycles(RecorderFaults::default(), 50);
        assert_eq!((report.written, report.lost, report.failure.clone()), (offered, 0, None));
        assert_eq!(read_all(&bytes), offered);
        // The summary section is there: the writer finished normally.
        assert!(mcap::Summary::read(&bytes).expect("summary").is_some());
    }
}
