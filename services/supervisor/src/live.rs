//! The live view: the recording's channels served over the Foxglove WebSocket protocol by the
//! `foxglove` crate's server (`uuv-supervisor run --live [ADDR]`, `uuv-supervisor replay`).
//!
//! The cycle never waits for it: [`feed_thread`] takes the bus messages from queues of its own
//! (filled with `try_send` beside the recorder's, [`crate::recorder::Recorder::attach_live`]),
//! encodes them with the recorder's encoder and logs each on its channel; the server keeps a
//! bounded queue per client and drops the oldest messages of a client that does not keep up
//! (the `foxglove` crate's lossy data plane), so a slow or stalled client loses messages and
//! never slows the run.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};

use crate::channels::{CHANNELS, Encoded, Encoder};
use crate::recorder::{Receivers, Taken};

/// Default address of the live view (loopback only).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages a client's queue holds before the server drops its oldest ones.
pub const CLIENT_BACKLOG: usize = 1024;

/// Failure to start the live view.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The server could not start (address in use, no permission, ...).
    #[error("live view on {addr}: {detail}")]
    Start {
        /// The address asked for.
        addr: SocketAddr,
        /// What went wrong.
        detail: String,
    },
    /// A channel could not be created.
    #[error("live view: channel {topic}: {detail}")]
    Channel {
        /// Topic.
        topic: String,
        /// What went wrong.
        detail: String,
    },
}

/// Notes that a client subscribed to something (replay starts then).
#[derive(Debug, Default)]
struct Subscribed(AtomicBool);

impl ServerListener for Subscribed {
    fn on_subscribe(&self, _client: Client, _channel: ChannelView) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A running Foxglove WebSocket server and its channels.
pub struct LiveServer {
    ctx: Arc<Context>,
    handle: Option<foxglove::WebSocketServerHandle>,
    channels: Vec<Arc<RawChannel>>,
    subscribed: Arc<Subscribed>,
    addr: SocketAddr,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("addr", &self.addr)
            .field("channels", &self.channels.len())
            .finish()
    }
}

impl LiveServer {
    /// Starts the server on `addr` (port 0: any free port, see [`LiveServer::local_addr`]),
    /// with no channel yet.
    pub fn start(addr: SocketAddr) -> Result<Self, LiveError> {
        let ctx = Context::new();
        let subscribed = Arc::new(Subscribed::default());
        let handle = WebSocketServer::new()
            .name("uuv-supervisor")
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(CLIENT_BACKLOG)
            .listener(subscribed.clone())
            .context(&ctx)
            .start_blocking()
            .map_err(|e| LiveError::Start { addr, detail: e.to_string() })?;
        let local = SocketAddr::new(addr.ip(), handle.port());
        Ok(Self { ctx, handle: Some(handle), channels: Vec::new(), subscribed, addr: local })
    }

    /// [`LiveServer::start`] from a helper thread at nice [`LIVE_NICE`], so the server's own
    /// threads (its runtime's, started there) inherit the lower priority: serving clients
    /// yields the CPU to the cycle's processes.
    pub fn start_low_priority(addr: SocketAddr) -> Result<Self, LiveError> {
        std::thread::scope(|s| {
            s.spawn(|| {
                lower_thread_priority(LIVE_NICE);
                Self::start(addr)
            })
            .join()
            .unwrap_or_else(|_| {
                Err(LiveError::Start { addr, detail: "the starting thread panicked".into() })
            })
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Whether any client has subscribed to a channel since the start.
    pub fn has_subscriber(&self) -> bool {
        self.subscribed.0.load(Ordering::Relaxed)
    }

    /// Connected clients.
    pub fn client_count(&self) -> usize {
        self.handle.as_ref().map_or(0, |h| h.client_count())
    }

    /// Adds (advertises) a JSON channel; returns its index for [`LiveServer::publish`].
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: Vec<u8>,
    ) -> Result<usize, LiveError> {
        let c = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .message_encoding("json")
            .schema(Schema::new(schema_name, schema_encoding, schema))
            .build_raw()
            .map_err(|e| LiveError::Channel { topic: topic.into(), detail: e.to_string() })?;
        self.channels.push(c);
        Ok(self.channels.len() - 1)
    }

    /// Adds every channel of [`CHANNELS`], in order (index = channel index); does nothing if
    /// the server has channels already.
    pub fn add_recording_channels(&mut self) -> Result<(), LiveError> {
        if !self.channels.is_empty() {
            return Ok(());
        }
        for c in CHANNELS {
            self.add_channel(c.topic, c.schema_name, "jsonschema", c.schema_bytes())?;
        }
        Ok(())
    }

    /// Logs one message on channel `channel` to the clients subscribed to it; never blocks
    /// (a client's full queue loses its oldest message). Unknown channels are ignored.
    pub fn publish(&self, channel: usize, data: &[u8], log_time_ns: u64) {
        if let Some(c) = self.channels.get(channel)
            && c.has_sinks()
        {
            c.log_with_meta(data, PartialMetadata { log_time: Some(log_time_ns) });
        }
    }

    /// Stops the server (clients are disconnected).
    pub fn stop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The nice value of the live view's threads (the feed and the server's), below the cycle's
/// processes (nice 0): like the ROS 2 publisher's.
pub const LIVE_NICE: i32 = 10;

/// The live view's feed thread wakes this often and publishes what was queued since, instead
/// of being woken by each of the cycle's ~50 messages (a viewer sees them at most 50 ms late).
pub const LIVE_BATCH: std::time::Duration = std::time::Duration::from_millis(50);

/// Lowers the calling thread's scheduling priority to `nice` (Linux sets it per thread; the
/// threads it starts afterwards inherit it). Best effort: a refusal is logged, not fatal.
pub fn lower_thread_priority(nice: i32) {
    // SAFETY: `gettid` has no preconditions; `setpriority` on this thread's own id.
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, libc::gettid() as libc::id_t, nice) };
    if r != 0 {
        tracing::debug!(error = %std::io::Error::last_os_error(), nice, "live view: priority unchanged");
    }
}

/// The live view's thread: every message of `receivers` encoded as the recorder does and
/// published, in batches every [`LIVE_BATCH`], until the queues close; then the server stops.
pub(crate) fn feed_thread(
    mut server: LiveServer,
    receivers: Receivers,
    scenario_toml: Option<String>,
) {
    lower_thread_priority(LIVE_NICE);
    if let Err(e) = server.add_recording_channels() {
        tracing::error!(error = %e, "live view: no channels; it shows nothing");
    }
    let mut encoder = Encoder::new(scenario_toml.as_deref());
    let mut out: Vec<Encoded> = Vec::with_capacity(64);
    let mut buf = Vec::with_capacity(4096);
    let mut publish = |out: &[Encoded], log_time: u64| {
        for e in out {
            buf.clear();
            if serde_json::to_writer(&mut buf, &e.value).is_ok() {
                server.publish(e.channel, &buf, log_time);
            }
        }
    };
    let _ = receivers.pump_every(LIVE_BATCH, |taken| {
        out.clear();
        match taken {
            Taken::Record(r) => {
                encoder.encode(&r.msg, r.log_time_ns, &mut out);
                publish(&out, r.log_time_ns);
            }
            Taken::Tracks(t, tr) => {
                encoder.encode_tracks(&tr, &mut out);
                publish(&out, t);
            }
            Taken::Log(e) => {
                encoder.encode_log(&e, &mut out);
                publish(&out, e.log_time_ns);
            }
        }
        Ok(())
    });
    out.clear();
    encoder.flush(&mut out);
    publish(&out, crate::recorder::now_ns());
    // Give the clients' queues a moment to go out before the connections close.
    std::thread::sleep(std::time::Duration::from_millis(200));
    server.stop();
}
