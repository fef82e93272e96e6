//! The MCAP recorder: a thread fed by bounded crossbeam channels. The cycle thread only
//! `try_send`s a copy of each fixed-size message (no allocation, never blocks); when a
//! queue is full the message is dropped and counted. The obstacle tracks (6.7 kB each, one
//! per cycle) have their own short queue ([`TRACKS_QUEUE`]) so the main queue's slots stay
//! small; supervisor events (faults, restarts, start and end) have a third
//! ([`LOG_QUEUE`]). The thread encodes each bus message with [`crate::channels::Encoder`]:
//! its raw JSON channel (`uuv/...`) and its Foxglove channels (`foxglove.LaserScan`, poses,
//! transforms, scenes, `foxglove.Log`, `/command`, `/latency`), so Foxglove opens the file
//! as pictures. The live view ([`Recorder::attach_live`]) gets the same messages through
//! queues and a thread of its own: a slow or absent live view never costs the file or the
//! cycle anything but a `try_send`.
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
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::thread::JoinHandle;

use crossbeam::channel::{Receiver, Sender, TryRecvError, bounded, never, select};
use shared_types::{
    Actuation, ClockTick, Guidance, HealthReport, ObstacleTracks, SonarFrame, VehicleState,
    WorldStatus,
};

use crate::channels::{CHANNELS, Encoded, Encoder, Level, LogEvent};
use crate::live::LiveServer;
use crate::report::FaultEvent;

/// Slots of the obstacle-tracks queue (one message per cycle; 1.7 MB).
pub const TRACKS_QUEUE: usize = 256;

/// Slots of the supervisor-event queue (`/supervisor/log`).
pub const LOG_QUEUE: usize = 1024;

/// One recorded message.
// A sonar frame is 360 bytes and the others < 80: the queue holds fixed-size copies on
// purpose, so the cycle thread never allocates (boxing would).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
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
    /// Messages in the file (every channel: a bus message gives one raw message and its
    /// Foxglove ones).
    pub written: u64,
    /// Bus messages (and supervisor events) whose messages are all in the file.
    pub sources_written: u64,
    /// Bus messages (and supervisor events) the recorder thread took but whose messages are
    /// not in the file (after a failed write or its own crash).
    pub lost: u64,
    /// Size of the file, bytes.
    pub bytes: u64,
    /// Why the recording ended before the mission, if it did.
    pub failure: Option<String>,
    /// The last cycle whose clock tick the recorder had taken when it failed.
    pub failed_at_cycle: Option<u64>,
}

/// The queues from the cycle thread to one consumer thread (the file's or the live view's):
/// bounded, written with `try_send` only.
#[derive(Debug, Default)]
struct Queues {
    tx: Option<Sender<Record>>,
    tracks_tx: Option<Sender<(u64, ObstacleTracks)>>,
    log_tx: Option<Sender<LogEvent>>,
}

/// The consumer's side of [`Queues`].
pub(crate) struct Receivers {
    rx: Receiver<Record>,
    tracks_rx: Receiver<(u64, ObstacleTracks)>,
    log_rx: Receiver<LogEvent>,
}

/// Writes every slot of a new queue once (fills it to capacity, then empties it), so its
/// memory is resident before the first cycle: a queue's slots are allocated at creation but
/// their pages (a track list's slot spans two) are otherwise first touched as the ring fills,
/// a page fault on the cycle thread's `try_send` and a supervisor whose memory climbs through
/// the first lap of every mission (issue 25's soak) although nothing leaks.
fn prefault<T: Clone>(tx: &Sender<T>, rx: &Receiver<T>, value: T) {
    while tx.try_send(value.clone()).is_ok() {}
    while rx.try_recv().is_ok() {}
}

impl Queues {
    fn new(capacity: usize) -> (Self, Receivers) {
        let (tx, rx) = bounded(capacity);
        let (tracks_tx, tracks_rx) = bounded(TRACKS_QUEUE);
        let (log_tx, log_rx) = bounded(LOG_QUEUE);
        let biggest = Record { log_time_ns: 0, msg: Msg::Sonar(SonarFrame::default()) };
        prefault(&tx, &rx, biggest);
        prefault(&tracks_tx, &tracks_rx, (0, ObstacleTracks::default()));
        (
            Self { tx: Some(tx), tracks_tx: Some(tracks_tx), log_tx: Some(log_tx) },
            Receivers { rx, tracks_rx, log_rx },
        )
    }

    /// Whether the message was queued (false: full or closed).
    fn send(&self, rec: Record) -> bool {
        self.tx.as_ref().is_some_and(|tx| tx.try_send(rec).is_ok())
    }

    fn send_tracks(&self, t: (u64, ObstacleTracks)) -> bool {
        self.tracks_tx.as_ref().is_some_and(|tx| tx.try_send(t).is_ok())
    }

    fn send_log(&self, e: LogEvent) -> bool {
        self.log_tx.as_ref().is_some_and(|tx| tx.try_send(e).is_ok())
    }

    fn close(&mut self) {
        *self = Self::default();
    }
}

/// What a consumer thread takes from its [`Receivers`].
// Moved once, in the consumer thread, right from its queue: boxing would only add an
// allocation per message.
#[allow(clippy::large_enum_variant)]
pub(crate) enum Taken {
    /// A bus message.
    Record(Record),
    /// Obstacle tracks with their receive time.
    Tracks(u64, ObstacleTracks),
    /// A supervisor event.
    Log(LogEvent),
}

impl Receivers {
    /// Calls `f` on everything queued until every queue is closed (a closed queue is replaced
    /// by `never`); stops early with `f`'s error.
    pub(crate) fn pump(self, mut f: impl FnMut(Taken) -> Result<(), String>) -> Result<(), String> {
        let Receivers { mut rx, mut tracks_rx, mut log_rx } = self;
        let mut open = [true; 3];
        while open.iter().any(|o| *o) {
            select! {
                recv(rx) -> m => match m {
                    Ok(r) => f(Taken::Record(r))?,
                    Err(_) => { open[0] = false; rx = never(); }
                },
                recv(tracks_rx) -> m => match m {
                    Ok((t, tr)) => f(Taken::Tracks(t, tr))?,
                    Err(_) => { open[1] = false; tracks_rx = never(); }
                },
                recv(log_rx) -> m => match m {
                    Ok(e) => f(Taken::Log(e))?,
                    Err(_) => { open[2] = false; log_rx = never(); }
                },
            }
        }
        Ok(())
    }
}

impl Receivers {
    /// Like [`Receivers::pump`], but woken by a timer instead of by each message: every
    /// `period` it calls `f` on everything queued since (the records, then the tracks, then
    /// the log events; each queue in its order) until every queue is closed and empty. A
    /// sender never has to wake this thread (a receiver blocked in `recv` is woken by every
    /// send: a futex wake on the sender's thread and a thread wake-up per message).
    pub(crate) fn pump_every(
        self,
        period: std::time::Duration,
        mut f: impl FnMut(Taken) -> Result<(), String>,
    ) -> Result<(), String> {
        fn drain<T>(
            rx: &Receiver<T>,
            f: &mut impl FnMut(Taken) -> Result<(), String>,
            wrap: impl Fn(T) -> Taken,
        ) -> Result<bool, String> {
            loop {
                match rx.try_recv() {
                    Ok(m) => f(wrap(m))?,
                    Err(TryRecvError::Empty) => return Ok(false),
                    Err(TryRecvError::Disconnected) => return Ok(true),
                }
            }
        }
        let Receivers { rx, tracks_rx, log_rx } = self;
        loop {
            std::thread::sleep(period);
            let closed = [
                drain(&rx, &mut f, Taken::Record)?,
                drain(&tracks_rx, &mut f, |(t, tr)| Taken::Tracks(t, tr))?,
                drain(&log_rx, &mut f, Taken::Log)?,
            ];
            if closed.iter().all(|c| *c) {
                return Ok(());
            }
        }
    }
}

/// The live view's thread and its queues.
#[derive(Debug)]
struct LiveTap {
    queues: Queues,
    dropped_counter: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

/// Cycle-side handle of the recorder (and of the live view, when one is attached).
#[derive(Debug)]
pub struct Recorder {
    file: Queues,
    live: Option<LiveTap>,
    dropped: Arc<AtomicU64>,
    offered: Arc<AtomicU64>,
    /// Fault events already sent to `/supervisor/log`.
    logged: AtomicUsize,
    thread: Option<JoinHandle<RecordingReport>>,
    report: Option<RecordingReport>,
    path: PathBuf,
}

/// Topic names of the raw channels in the recording (the first channels of
/// [`CHANNELS`]; the Foxglove channels follow).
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

/// Wall clock, ns since the Unix epoch.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The `toml` entry of the `scenario` metadata record, if any.
fn scenario_of(
    metadata: &[(String, std::collections::BTreeMap<String, String>)],
) -> Option<String> {
    metadata.iter().find(|(n, _)| n == "scenario").and_then(|(_, m)| m.get("toml").cloned())
}

impl Recorder {
    /// Starts the recorder thread writing `path`, with a queue of `capacity` messages;
    /// `metadata` records (name, key-values) go first (the supervisor stores the scenario
    /// text under `scenario`, so `uuv-lab plot` can draw the map and the encoder the true
    /// obstacles and the target).
    pub fn start(
        path: &Path,
        capacity: usize,
        metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
        faults: RecorderFaults,
    ) -> Result<Self, String> {
        let file =
            File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let (queues, receivers) = Queues::new(capacity);
        let thread = std::thread::Builder::new()
            .name("uuv-recorder".into())
            .spawn(move || record_thread(file, receivers, metadata, faults))
            .map_err(|e| format!("cannot start the recorder thread: {e}"))?;
        Ok(Self {
            file: queues,
            live: None,
            dropped: Arc::default(),
            offered: Arc::default(),
            logged: AtomicUsize::new(0),
            thread: Some(thread),
            report: None,
            path: path.to_path_buf(),
        })
    }

    /// Feeds the live view too: a thread of its own, with queues of its own (`capacity`
    /// messages), encodes every message the recorder is given (the same channels as the
    /// file) and publishes it on `server`. Full live queues drop (counted apart:
    /// [`Recorder::live_dropped`]); the server itself drops what a slow client cannot take.
    pub fn attach_live(
        &mut self,
        server: LiveServer,
        capacity: usize,
        scenario_toml: Option<String>,
    ) -> Result<(), String> {
        let (queues, receivers) = Queues::new(capacity);
        let thread = std::thread::Builder::new()
            .name("uuv-live".into())
            .spawn(move || crate::live::feed_thread(server, receivers, scenario_toml))
            .map_err(|e| format!("cannot start the live-view thread: {e}"))?;
        self.live = Some(LiveTap { queues, dropped_counter: Arc::default(), thread: Some(thread) });
        Ok(())
    }

    /// Queues an obstacle-tracks message (its own queue); never blocks. A full queue drops
    /// it (counted with the others).
    pub fn record_tracks(&self, tracks: &ObstacleTracks) {
        self.offered.fetch_add(1, Ordering::Relaxed);
        let t = now_ns();
        if !self.file.send_tracks((t, *tracks)) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(l) = &self.live
            && !l.queues.send_tracks((t, *tracks))
        {
            l.dropped_counter.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues a message; never blocks. A full queue drops it (counted).
    pub fn record(&self, msg: Msg) {
        self.offered.fetch_add(1, Ordering::Relaxed);
        let rec = Record { log_time_ns: now_ns(), msg };
        if !self.file.send(rec) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(l) = &self.live
            && !l.queues.send(rec)
        {
            l.dropped_counter.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queues a supervisor event for `/supervisor/log`; never blocks (a full queue drops it,
    /// counted). Events are rare (faults, restarts, start and end), so the message may
    /// allocate.
    pub fn log(&self, cycle: u64, level: Level, name: &str, message: String) {
        self.offered.fetch_add(1, Ordering::Relaxed);
        let e = LogEvent { log_time_ns: now_ns(), cycle, level, name: name.to_string(), message };
        if let Some(l) = &self.live
            && !l.queues.send_log(e.clone())
        {
            l.dropped_counter.fetch_add(1, Ordering::Relaxed);
        }
        if !self.file.send_log(e) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Sends the fault events not sent yet (the run's fault log, in order) to
    /// `/supervisor/log`: a restart or a handled fault as a warning, a start-up error or an
    /// abort as an error.
    pub fn log_faults(&self, events: &[FaultEvent]) {
        let from = self.logged.load(Ordering::Relaxed);
        for e in events.iter().skip(from) {
            let level = if e.reaction.contains("abort") || e.reaction.contains("start-up error") {
                Level::Error
            } else {
                Level::Warning
            };
            self.log(e.cycle, level, &e.role, format!("{} -> {}", e.fault, e.reaction));
        }
        self.logged.store(events.len().max(from), Ordering::Relaxed);
    }

    /// Messages dropped so far (queue full, or the recorder thread gone).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Messages the live view's queues dropped (full), if a live view is attached.
    pub fn live_dropped(&self) -> Option<u64> {
        self.live.as_ref().map(|l| l.dropped_counter.load(Ordering::Relaxed))
    }

    /// Messages handed to the recorder so far (written, dropped or lost).
    pub fn offered(&self) -> u64 {
        self.offered.load(Ordering::Relaxed)
    }

    /// Closes the queues, waits for the thread to write everything and close the file (and
    /// for the live view to publish what it was given and stop); returns how the recording
    /// ended (a second call returns the same).
    pub fn finish(&mut self) -> RecordingReport {
        self.file.close();
        if let Some(l) = self.live.as_mut() {
            l.queues.close();
            if let Some(t) = l.thread.take()
                && t.join().is_err()
            {
                tracing::warn!("live-view thread panicked");
            }
        }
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

/// The recording's file, written in whole batches of messages: the `Write` side (the MCAP
/// writer's) only collects bytes; [`Batches::records_done`] writes a batch once it is
/// [`BATCH_BYTES`] long, so the file ends at a message boundary whatever happens.
#[derive(Debug)]
struct Batches {
    file: File,
    pending: Vec<u8>,
    pending_msgs: u64,
    /// Bus messages (and events) whose messages are all in `pending`.
    pending_sources: u64,
    /// Bytes in the file, all of whole batches.
    good: u64,
    /// Logical stream position (what the MCAP writer has written).
    pos: u64,
    /// Injected disk limit.
    limit: Option<u64>,
    written: u64,
    sources_written: u64,
    lost: u64,
    failure: Option<String>,
}

impl Batches {
    fn new(file: File, limit: Option<u64>) -> Self {
        Self {
            file,
            pending: Vec::with_capacity(2 * BATCH_BYTES),
            pending_msgs: 0,
            pending_sources: 0,
            good: 0,
            pos: 0,
            limit,
            written: 0,
            sources_written: 0,
            lost: 0,
            failure: None,
        }
    }

    /// `msgs` whole messages (0: other records), all those of `sources` bus messages, are in
    /// the batch: write it once it is full.
    fn records_done(&mut self, msgs: u64, sources: u64) {
        self.pending_msgs += msgs;
        self.pending_sources += sources;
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
                    self.sources_written += self.pending_sources;
                    self.pending_msgs = 0;
                    self.pending_sources = 0;
                }
                Err(e) => {
                    tracing::error!(error = %e, bytes = self.good, "recording: write failed, recording ends");
                    self.failure = Some(format!("write failed after {} bytes: {e}", self.good));
                }
            }
        }
        self.lost += self.pending_sources;
        self.pending_msgs = 0;
        self.pending_sources = 0;
        self.pending.clear();
    }

    /// After a failure: the file cut back to its last whole batch and closed as a valid MCAP
    /// without a summary section (data end, footer, magic).
    fn seal(&mut self) {
        self.lost += self.pending_sources;
        self.pending_msgs = 0;
        self.pending_sources = 0;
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

/// The recorder thread: writes until every queue closes; a panic (injected or not) or a
/// failed write ends the recording cleanly ([`Batches::seal`]).
fn record_thread(
    file: File,
    receivers: Receivers,
    metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    faults: RecorderFaults,
) -> RecordingReport {
    let batches = Rc::new(RefCell::new(Batches::new(file, faults.disk_full_after)));
    let sink = BatchSink(batches.clone());
    let mut cycle = None;
    let cycle_ref = &mut cycle;
    let left = Receivers {
        rx: receivers.rx.clone(),
        tracks_rx: receivers.tracks_rx.clone(),
        log_rx: receivers.log_rx.clone(),
    };
    let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        write_loop(sink, &batches, receivers, metadata, faults, cycle_ref)
    }));
    let mut b = batches.borrow_mut();
    if run.is_err() {
        // Whatever is queued or still comes until the end is lost, and counted.
        let mut n = 0;
        let _ = left.pump(|_| {
            n += 1;
            Ok(())
        });
        b.lost += n;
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
        sources_written: b.sources_written,
        lost: b.lost,
        bytes: b.good,
        failed_at_cycle: b.failure.as_ref().and(cycle),
        failure: b.failure.clone(),
    }
}

fn write_loop(
    sink: BatchSink,
    batches: &Rc<RefCell<Batches>>,
    receivers: Receivers,
    metadata: Vec<(String, std::collections::BTreeMap<String, String>)>,
    faults: RecorderFaults,
    cycle: &mut Option<u64>,
) -> Result<(), String> {
    let mut encoder = Encoder::new(scenario_of(&metadata).as_deref());
    let opts = mcap::WriteOptions::new().use_chunks(false);
    let mut w = mcap::Writer::with_options(sink, opts).map_err(|e| e.to_string())?;
    for (name, metadata) in metadata {
        w.write_metadata(&mcap::records::Metadata { name, metadata }).map_err(|e| e.to_string())?;
    }
    let mut channels = [0u16; CHANNELS.len()];
    let mut schema_ids = std::collections::BTreeMap::new();
    for (i, c) in CHANNELS.iter().enumerate() {
        let sid = match schema_ids.get(c.schema_name) {
            Some(id) => *id,
            None => {
                let id = w
                    .add_schema(c.schema_name, "jsonschema", &c.schema_bytes())
                    .map_err(|e| e.to_string())?;
                schema_ids.insert(c.schema_name, id);
                id
            }
        };
        channels[i] =
            w.add_channel(sid, c.topic, "json", &Default::default()).map_err(|e| e.to_string())?;
    }
    batches.borrow_mut().records_done(0, 0);
    let mut seq = [0u32; CHANNELS.len()];
    let mut buf = Vec::with_capacity(4096);
    let mut out: Vec<Encoded> = Vec::with_capacity(64);
    // Writes the messages of one bus message (or event), all or none.
    let mut write = |out: &[Encoded], log_time: u64, sources: u64| {
        if batches.borrow().failure.is_some() {
            batches.borrow_mut().lost += sources;
            return Ok(());
        }
        for e in out {
            buf.clear();
            serde_json::to_writer(&mut buf, &e.value).map_err(|e| e.to_string())?;
            seq[e.channel] += 1;
            let header = mcap::records::MessageHeader {
                channel_id: channels[e.channel],
                sequence: seq[e.channel],
                log_time,
                publish_time: e.publish_time_ns,
            };
            w.write_to_known_channel(&header, &buf).map_err(|e| e.to_string())?;
        }
        batches.borrow_mut().records_done(out.len() as u64, sources);
        Ok::<(), String>(())
    };
    receivers.pump(|taken| {
        out.clear();
        match taken {
            Taken::Record(rec) => {
                if let Msg::Clock(t) = &rec.msg {
                    *cycle = Some(t.cycle);
                    if faults.panic_at_cycle == Some(t.cycle) && t.stop == 0 {
                        batches.borrow_mut().lost += 1; // this tick
                        panic!("fault injection: recorder panic at cycle {}", t.cycle);
                    }
                }
                encoder.encode(&rec.msg, rec.log_time_ns, &mut out);
                write(&out, rec.log_time_ns, 1)
            }
            Taken::Tracks(log_time, t) => {
                encoder.encode_tracks(&t, &mut out);
                write(&out, log_time, 1)
            }
            Taken::Log(e) => {
                encoder.encode_log(&e, &mut out);
                write(&out, e.log_time_ns, 1)
            }
        }
    })?;
    // The latency rows held back, as part of no bus message.
    out.clear();
    encoder.flush(&mut out);
    if !out.is_empty() {
        write(&out, now_ns(), 0)?;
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

    /// Every message of a recording: topic, schema name and JSON.
    fn messages(bytes: &[u8]) -> Vec<(String, String, serde_json::Value)> {
        mcap::MessageStream::new(bytes)
            .expect("stream")
            .map(|m| {
                let m = m.expect("message");
                assert_eq!(m.channel.message_encoding, "json");
                let s = m.channel.schema.as_ref().expect("schema");
                assert_eq!(s.encoding, "jsonschema");
                let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
                (m.channel.topic.clone(), s.name.clone(), v)
            })
            .collect()
    }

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
        r.log(3, Level::Warning, "inference", "no guidance -> fail-safe".into());
        let report = r.finish();
        assert_eq!((report.sources_written, report.lost, report.failure.clone()), (5, 0, None));
        let bytes = std::fs::read(&p).expect("read");
        let all = messages(&bytes);
        assert_eq!(all.len() as u64, report.written);
        let raw: Vec<&(String, String, serde_json::Value)> =
            all.iter().filter(|m| m.0.starts_with("uuv/")).collect();
        assert_eq!(raw.len(), 4, "one raw message per bus message");
        // The tracks come through their own queue: order across the queues is not kept.
        let v = &raw.iter().find(|t| t.0 == "uuv/obstacle_tracks").expect("tracks").2;
        assert_eq!((v["cycle"].as_u64(), v["count"].as_u64()), (Some(3), Some(1)));
        assert_eq!(v["tracks"][0]["id"], 7);
        assert_eq!(v["tracks"][0]["speed_mps"], 4.0);
        assert_eq!(v["tracks"].as_array().map(|a| a.len()), Some(1), "only the valid tracks");
        let raw: Vec<_> = raw.iter().filter(|t| t.0 != "uuv/obstacle_tracks").collect();
        assert_eq!(raw[0].0, "uuv/vehicle_state");
        assert_eq!(raw[0].2["x_m"], 12.5);
        assert_eq!(raw[1].2["fail_safe"], true);
        assert_eq!(raw[2].2["ranges_m"].as_array().map(|a| a.len()), Some(80));
        // The Foxglove channels beside them, under Foxglove's schema names.
        let named = |topic: &str| all.iter().find(|m| m.0 == topic).map(|m| m.1.as_str());
        assert_eq!(named("/sonar/scan"), Some("foxglove.LaserScan"));
        assert_eq!(named("/vehicle/pose"), Some("foxglove.PoseInFrame"));
        assert_eq!(named("/tf"), Some("foxglove.FrameTransform"));
        assert_eq!(named("/tracker/tracks"), Some("foxglove.SceneUpdate"));
        let log = all.iter().find(|m| m.0 == "/supervisor/log").expect("log");
        assert_eq!(log.1, "foxglove.Log");
        assert_eq!((log.2["level"].as_u64(), log.2["name"].as_str()), (Some(3), Some("inference")));
        // Every message validates against the schema stored in the file.
        let summary = mcap::Summary::read(&bytes).expect("summary").expect("a summary");
        for (_, ch) in summary.channels {
            let s = ch.schema.as_ref().expect("schema");
            let schema: serde_json::Value = serde_json::from_slice(&s.data).expect("schema JSON");
            let v = jsonschema::validator_for(&schema).expect("a JSON schema");
            for m in all.iter().filter(|m| m.0 == ch.topic) {
                assert!(v.is_valid(&m.2), "{}: {}", ch.topic, m.2);
            }
        }
    }

    #[test]
    fn fault_events_go_to_the_log_once_each() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("r.mcap");
        let mut r = Recorder::start(&p, 16, Vec::new(), RecorderFaults::default()).expect("start");
        let ev = |cycle: u64, role: &str, reaction: &str| FaultEvent {
            cycle,
            role: role.into(),
            fault: "crashed (exit code 101)".into(),
            reaction: reaction.into(),
        };
        let mut events =
            vec![ev(4, "inference", "restart 1 after 100 ms; the cycle in flight is replayed")];
        r.log_faults(&events);
        r.log_faults(&events);
        events.push(ev(9, "control", "restart policy gives up (TooMany): abort"));
        r.log_faults(&events);
        r.finish();
        let logs: Vec<serde_json::Value> = messages(&std::fs::read(&p).expect("read"))
            .into_iter()
            .filter(|m| m.0 == "/supervisor/log")
            .map(|m| m.2)
            .collect();
        assert_eq!(logs.len(), 2, "{logs:?}");
        assert_eq!(
            (logs[0]["name"].as_str(), logs[0]["level"].as_u64()),
            (Some("inference"), Some(3))
        );
        assert!(logs[0]["message"].as_str().is_some_and(|m| m.contains("restart 1")));
        assert_eq!(logs[0]["timestamp"]["sec"], 4, "at the decision time of its cycle");
        assert_eq!(
            (logs[1]["name"].as_str(), logs[1]["level"].as_u64()),
            (Some("control"), Some(4))
        );
    }

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_blocking() {
        let dir = tempfile::tempdir().expect("tmp");
        let (tx, _rx) = bounded(1);
        let r = Recorder {
            file: Queues { tx: Some(tx), ..Default::default() },
            live: None,
            dropped: Arc::default(),
            offered: Arc::default(),
            logged: AtomicUsize::new(0),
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
        // The header (schemas and channels, Foxglove's included) is about 33 kB.
        let limit = 100_000;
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
        assert_eq!(report.sources_written + report.lost, offered, "every message accounted");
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
        assert_eq!(report.sources_written + report.lost, offered, "{report:?}");
        assert!(report.written > 0);
        assert_eq!(read_all(&bytes), report.written);
    }

    #[test]
    fn without_faults_every_message_is_in_the_file() {
        let (report, bytes, offered) = record_cycles(RecorderFaults::default(), 50);
        assert_eq!(
            (report.sources_written, report.lost, report.failure.clone()),
            (offered, 0, None)
        );
        assert_eq!(read_all(&bytes), report.written);
        assert!(report.written > offered, "the Foxglove channels beside the raw ones");
        // The summary section is there: the writer finished normally.
        assert!(mcap::Summary::read(&bytes).expect("summary").is_some());
    }
}
