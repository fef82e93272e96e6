//! Replay: a recording played back (`uuv-supervisor replay RUN.mcap`), paced by the messages'
//! simulated time (their MCAP publish time) divided by the speed factor, to any of three
//! outputs ([`Outputs`]): the live view (every channel of the file with its own schema), the
//! bus ([`crate::replay_bus`]: the bus channels decoded back into their messages, for the ROS 2
//! bridge and Python readers) and a MAVLink ground station (every vehicle state as a
//! vehicle's telemetry, [`uuv_mavlink::telemetry`]).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::live::{LiveError, LiveServer};
use crate::recorder::Msg;
use crate::replay_bus::{BusError, ReplayBus};

/// Failure of a replay.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error("{path}: {detail}")]
    Read {
        /// File.
        path: String,
        /// What went wrong.
        detail: String,
    },
    /// The file is not a (readable) MCAP recording, or is malformed after some messages.
    #[error("{path}: not a valid MCAP recording after {messages} message(s): {detail}")]
    Invalid {
        /// File.
        path: String,
        /// Messages replayed before the defect.
        messages: u64,
        /// The reader's error.
        detail: String,
    },
    /// A message's channel has no schema or an encoding the live view cannot serve.
    #[error("{path}: channel {topic}: {detail}")]
    Channel {
        /// File.
        path: String,
        /// Topic.
        topic: String,
        /// What is wrong.
        detail: String,
    },
    /// The live view failed.
    #[error(transparent)]
    Live(#[from] LiveError),
    /// The bus or the bridge on it failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The speed factor is not a positive finite number.
    #[error("--speed must be a positive finite number, got {0}")]
    Speed(f64),
    /// No output was given.
    #[error("nothing to replay to: no live view, no bus, no MAVLink stream")]
    NoOutput,
}

/// Where a replay goes; at least one.
#[derive(Default)]
pub struct Outputs<'a> {
    /// The live view: every channel.
    pub live: Option<&'a mut LiveServer>,
    /// The bus: the bus channels as messages.
    pub bus: Option<&'a mut ReplayBus>,
    /// A ground station: the vehicle states as MAVLink telemetry.
    pub mavlink: Option<&'a mut uuv_mavlink::telemetry::VehicleStream>,
}

impl std::fmt::Debug for Outputs<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outputs")
            .field("live", &self.live.is_some())
            .field("bus", &self.bus.is_some())
            .field("mavlink", &self.mavlink.is_some())
            .finish()
    }
}

/// Options of one replay.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Simulated seconds per wall second (1: as recorded).
    pub speed: f64,
    /// Wait until a client subscribes before playing (at most this long; `None`: start at
    /// once).
    pub wait_for_client: Option<Duration>,
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayReport {
    /// Messages published.
    pub messages: u64,
    /// Channels advertised.
    pub channels: usize,
    /// Simulated seconds covered.
    pub sim_s: f64,
    /// Wall seconds it took (the wait for a client not included).
    pub wall_s: f64,
    /// Messages decoded from the bus channels (for the bus and the MAVLink stream).
    pub bus_messages: u64,
    /// The last decision cycle of a clock tick in the file.
    pub last_cycle: u64,
}

/// Plays `path` to `out`: on the live view every channel advertised before the start (and
/// waited on, `opts.wait_for_client`), every message published when its simulated time comes
/// (scaled by the speed); on the bus and the MAVLink stream the bus channels' messages at the
/// same moments. Messages without a simulated time (the health reports) go out at the pace of
/// those before them.
pub fn replay(
    path: &Path,
    out: &mut Outputs<'_>,
    opts: &ReplayOptions,
) -> Result<ReplayReport, ReplayError> {
    if !(opts.speed.is_finite() && opts.speed > 0.0) {
        return Err(ReplayError::Speed(opts.speed));
    }
    if out.live.is_none() && out.bus.is_none() && out.mavlink.is_none() {
        return Err(ReplayError::NoOutput);
    }
    let p = path.display().to_string();
    let bytes = std::fs::read(path)
        .map_err(|e| ReplayError::Read { path: p.clone(), detail: e.to_string() })?;
    let invalid = |messages: u64, e: mcap::McapError| ReplayError::Invalid {
        path: p.clone(),
        messages,
        detail: e.to_string(),
    };
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| invalid(0, e))?;
    // Every channel advertised before the wait, so a client can subscribe to any (a first
    // pass up to the end or the first defect, which the second pass reports).
    let mut live_of: BTreeMap<u16, usize> = BTreeMap::new();
    let mut report = ReplayReport::default();
    if let Some(server) = out.live.as_deref_mut() {
        for m in mcap::MessageStream::new(&bytes).map_err(|e| invalid(0, e))? {
            let Ok(m) = m else { break };
            if let std::collections::btree_map::Entry::Vacant(e) = live_of.entry(m.channel.id) {
                e.insert(advertise(server, &p, &m.channel)?);
                report.channels += 1;
            }
        }
        if let Some(limit) = opts.wait_for_client {
            let until = Instant::now() + limit;
            while !server.has_subscriber() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
    let decode = out.bus.is_some() || out.mavlink.is_some();
    let started = Instant::now();
    let mut first: Option<u64> = None;
    let mut pace = 0u64;
    for m in stream {
        let m = m.map_err(|e| invalid(report.messages, e))?;
        let ch = &m.channel;
        // decoded before the wait, so a defect is reported before anything of the message went
        // out
        let msg = if decode && ch.topic.starts_with("uuv/") {
            let bad = |detail: String| ReplayError::Channel {
                path: p.clone(),
                topic: ch.topic.clone(),
                detail: format!("message {} of the file: {detail}", report.messages + 1),
            };
            let v: serde_json::Value =
                serde_json::from_slice(&m.data).map_err(|e| bad(format!("not JSON: {e}")))?;
            crate::channels::decode_raw(&ch.topic, &v).map_err(bad)?
        } else {
            None
        };
        if m.publish_time > 0 {
            pace = pace.max(m.publish_time);
        }
        let t0 = *first.get_or_insert(pace);
        let due = Duration::from_secs_f64(pace.saturating_sub(t0) as f64 / 1e9 / opts.speed);
        let now = started.elapsed();
        if due > now {
            std::thread::sleep(due - now);
        }
        if let Some(server) = out.live.as_deref_mut() {
            let live = match live_of.get(&ch.id) {
                Some(i) => *i,
                None => {
                    let i = advertise(server, &p, ch)?;
                    live_of.insert(ch.id, i);
                    report.channels += 1;
                    i
                }
            };
            server.publish(live, &m.data, crate::recorder::now_ns());
        }
        if let Some(msg) = msg {
            if let Msg::Clock(t) = msg {
                report.last_cycle = report.last_cycle.max(t.cycle);
            }
            if let Some(bus) = out.bus.as_deref_mut() {
                bus.publish(&msg)?;
            }
            if let (Some(stream), Msg::State(s)) = (out.mavlink.as_deref_mut(), &msg) {
                stream.send_state(s);
            }
            report.bus_messages += 1;
        }
        report.messages += 1;
        report.sim_s = pace.saturating_sub(t0) as f64 / 1e9;
    }
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Advertises a recording's channel on the live view; a channel that is not JSON with a
/// schema is refused by name.
fn advertise(
    server: &mut LiveServer,
    path: &str,
    ch: &mcap::Channel<'_>,
) -> Result<usize, ReplayError> {
    if ch.message_encoding != "json" {
        return Err(ReplayError::Channel {
            path: path.to_string(),
            topic: ch.topic.clone(),
            detail: format!("message encoding {:?}, not json", ch.message_encoding),
        });
    }
    let Some(s) = ch.schema.as_ref() else {
        return Err(ReplayError::Channel {
            path: path.to_string(),
            topic: ch.topic.clone(),
            detail: "no schema".into(),
        });
    };
    Ok(server.add_channel(&ch.topic, &s.name, &s.encoding, s.data.to_vec())?)
}
