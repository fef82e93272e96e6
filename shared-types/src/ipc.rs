//! iceoryx2 plumbing shared by every process of the runtime: the per-run configuration
//! (root path + file prefix), one service name per topic, ports that publish loaned samples
//! and wake their readers, health reporting, fault injection hooks and the cycle's time base.
//!
//! Every topic is a publish-subscribe service plus an event service of the same name: the
//! publisher writes a loaned sample in place and then notifies, so a reader sleeps on a
//! [`iceoryx2::prelude::WaitSet`] instead of polling (five processes share two cores). The
//! supervisor creates every service first (with the deadlines of its configuration); the
//! services only open them, so a service cannot silently create a topic with other settings.
//!
//! Each run gets its own root path and file prefix ([`RunIpc`]), so two missions or parallel
//! tests on one machine never see each other's shared memory, and the supervisor can remove
//! whatever a killed process left behind ([`RunIpc::remove_leftovers`]).

use core::time::Duration;
use std::path::{Path, PathBuf};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::safe_fs::{Removal, SkipReason, Skipped};
use crate::{
    CONTROL_TICKS_PER_DECISION, DECISION_PERIOD_S, HealthReport, HealthState, ProcessRole,
};

/// Environment variable carrying the run identifier (file prefix of the run).
pub const ENV_RUN_ID: &str = "UUV_RUN_ID";
/// Environment variable carrying the run's iceoryx2 root path.
pub const ENV_IPC_ROOT: &str = "UUV_IPC_ROOT";
/// Environment variable with faults to inject (`--fault` specs separated by `;`), read when
/// a service gets no `--fault`.
pub const ENV_FAULT: &str = "UUV_FAULT";
/// Environment variable: heartbeat (health report) period of a service, milliseconds.
pub const ENV_HEARTBEAT_MS: &str = "UUV_HEARTBEAT_MS";
/// Environment variable: how long a service waits for a clock tick before checking whether
/// the supervisor is still there, milliseconds.
pub const ENV_SUPERVISOR_TIMEOUT_MS: &str = "UUV_SUPERVISOR_TIMEOUT_MS";

/// Heartbeat and supervisor-loss timing of a service, from the environment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServiceTiming {
    /// Health report period.
    pub heartbeat: Duration,
    /// Clock silence after which the service checks for a lost supervisor.
    pub supervisor_timeout: Duration,
}

impl ServiceTiming {
    /// From `UUV_HEARTBEAT_MS` (default 100) and `UUV_SUPERVISOR_TIMEOUT_MS` (default 3000).
    pub fn from_env() -> Self {
        let ms = |var: &str, default: u64| {
            std::env::var(var)
                .ok()
                .and_then(|v| v.parse::<u64>().ok())
                .filter(|v| *v > 0)
                .unwrap_or(default)
        };
        Self {
            heartbeat: Duration::from_millis(ms(ENV_HEARTBEAT_MS, 100)),
            supervisor_timeout: Duration::from_millis(ms(ENV_SUPERVISOR_TIMEOUT_MS, 3000)),
        }
    }
}

/// Environment variable systemd sets for a unit with `RuntimeDirectory=` (the first path is
/// the default root base there).
pub const ENV_SYSTEMD_RUNTIME_DIRECTORY: &str = "RUNTIME_DIRECTORY";

/// The directory under which per-run root paths are created when none is configured, the
/// first that applies: systemd's `RuntimeDirectory=` (`$RUNTIME_DIRECTORY`, e.g. `/run/uuv`),
/// `$XDG_RUNTIME_DIR/uuv` (the user's own runtime directory, `/run/user/<uid>`), otherwise
/// `/tmp/uuv-iox2-<uid>`. Each is a per-user directory: [`crate::safe_fs::ensure_private_dir`]
/// creates it `0700` and refuses it when a link, foreign or writable by others.
pub fn default_root_base() -> PathBuf {
    let var = |name: &str| std::env::var_os(name).map(PathBuf::from).filter(|p| p.is_absolute());
    if let Some(dirs) = std::env::var_os(ENV_SYSTEMD_RUNTIME_DIRECTORY) {
        // systemd lists several directories separated by ':' when the unit names several
        let first = dirs.to_string_lossy().split(':').next().map(PathBuf::from);
        if let Some(d) = first.filter(|p| p.is_absolute()) {
            return d;
        }
    }
    if let Some(xdg) = var("XDG_RUNTIME_DIR") {
        return xdg.join("uuv");
    }
    PathBuf::from(format!("/tmp/uuv-iox2-{}", crate::safe_fs::effective_uid()))
}
/// Directory holding POSIX shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";
/// Node name of the supervisor; services watch this node to detect a lost supervisor.
pub const SUPERVISOR_NODE: &str = "uuv-supervisor";

/// Event id a publisher sends after each sample.
pub const EVENT_SAMPLE: usize = 1;
/// Event id iceoryx2 emits when a dead notifier of the service was cleaned up.
pub const EVENT_NOTIFIER_DEAD: usize = 2;

/// Depth of a subscriber queue; samples beyond it overwrite the oldest (safe overflow).
pub const SUBSCRIBER_BUFFER: usize = 64;
/// Maximum queue depth a subscriber may request (the recorder asks for this).
pub const MAX_SUBSCRIBER_BUFFER: usize = 1024;

/// Failure of an IPC operation; each variant names the topic or resource.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// The run identifier is empty or has characters not allowed in a file name.
    #[error("invalid run id {0:?}: use letters, digits, '-', '_' or '.'")]
    InvalidRunId(String),
    /// The root path is not a valid iceoryx2 path.
    #[error("invalid iceoryx2 root path {0}")]
    InvalidRoot(String),
    /// An environment variable the service needs is not set.
    #[error("environment variable {0} is not set (services are started by uuv-supervisor)")]
    MissingEnv(&'static str),
    /// Creating the process's iceoryx2 node failed.
    #[error("cannot create iceoryx2 node {name}: {detail}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Creating or opening a service (topic) failed.
    #[error("cannot open service {service}: {detail}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Creating a port (publisher, subscriber, notifier, listener) failed.
    #[error("cannot create {port} on {service}: {detail}")]
    Port {
        /// Kind of port.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Publishing or receiving a sample failed.
    #[error("{op} on {service} failed: {detail}")]
    Transfer {
        /// Operation (loan, send, receive, notify).
        op: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Listing nodes of the run failed.
    #[error("cannot list iceoryx2 nodes: {0}")]
    NodeList(String),
    /// Creating, attaching to or waiting on a WaitSet failed.
    #[error("waitset {op} failed: {detail}")]
    WaitSet {
        /// Operation (create, attach ..., wait).
        op: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A root base or run root that others could write, or that is a link or not ours.
    #[error(transparent)]
    UnsafeDirectory(#[from] crate::safe_fs::UnsafeDir),
    /// A `--fault` specification could not be parsed.
    #[error(
        "invalid fault {spec:?}: {why} (expected KIND,at_cycle=N[,KEY=VALUE]..., docs/faults.md)"
    )]
    InvalidFault {
        /// The spec as given.
        spec: String,
        /// What is wrong in it.
        why: String,
    },
}

/// The iceoryx2 identity of one run: file prefix and root path, shared by all its processes.
#[derive(Debug, Clone)]
pub struct RunIpc {
    run_id: String,
    root: PathBuf,
    config: Config,
}

impl RunIpc {
    /// A run with identifier `run_id` (letters, digits, `-`, `_`, `.`) and root path `root`.
    pub fn new(run_id: &str, root: &Path) -> Result<Self, IpcError> {
        let valid = !run_id.is_empty()
            && run_id.len() <= 64
            && run_id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if !valid {
            return Err(IpcError::InvalidRunId(run_id.to_string()));
        }
        let prefix = format!("uuv{run_id}_");
        let mut config = Config::default();
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| IpcError::InvalidRunId(run_id.to_string()))?;
        let root_text = root.to_string_lossy().into_owned();
        let root_path = iceoryx2::prelude::Path::new(root_text.as_bytes())
            .map_err(|_| IpcError::InvalidRoot(root_text.clone()))?;
        config.global.set_root_path(&root_path);
        Ok(Self { run_id: run_id.to_string(), root: root.to_path_buf(), config })
    }

    /// A run with identifier `run_id` under the default root base
    /// ([`default_root_base`]`/<id>`).
    pub fn with_default_root(run_id: &str) -> Result<Self, IpcError> {
        Self::new(run_id, &default_root_base().join(run_id))
    }

    /// A run with identifier `run_id` under the root base `base` (`<base>/<id>`).
    pub fn with_root_base(run_id: &str, base: &Path) -> Result<Self, IpcError> {
        Self::new(run_id, &base.join(run_id))
    }

    /// Removes what crashed earlier runs left under the root base `base`: every run folder
    /// other than `own` whose supervisor (the pid its id ends with, `<stamp>-<pid>`) is gone
    /// and none of whose iceoryx2 nodes is alive loses its dead nodes' resources, its
    /// `/dev/shm` files and its root. A run of another shape (external services) or with a
    /// live process is left alone; so is anything that is a symbolic link, not a directory
    /// or not owned by this user (reported in [`StaleRuns::skipped`] and logged). Nothing is
    /// followed through a link and nothing outside a run's own root and `/dev/shm` files is
    /// removed ([`crate::safe_fs`]).
    pub fn remove_stale_runs(base: &Path, own: &str) -> StaleRuns {
        let mut out = StaleRuns::default();
        let Ok(entries) = std::fs::read_dir(base) else { return out };
        let me = crate::safe_fs::effective_uid();
        for e in entries.flatten() {
            let id = e.file_name().to_string_lossy().into_owned();
            let pid = id.rsplit_once('-').and_then(|(_, p)| p.parse::<u32>().ok());
            let Some(pid) = pid else { continue };
            if id == own {
                continue;
            }
            // DirEntry::metadata does not follow a link
            let path = e.path();
            let why = match e.metadata() {
                Err(err) => Some(SkipReason::Io(format!("cannot examine: {err}"))),
                Ok(m) if m.file_type().is_symlink() => Some(SkipReason::Link),
                Ok(m) if !m.is_dir() => None,
                Ok(m) if std::os::unix::fs::MetadataExt::uid(&m) != me => {
                    Some(SkipReason::ForeignOwner { uid: std::os::unix::fs::MetadataExt::uid(&m) })
                }
                Ok(_) if pid_alive(pid) => None,
                Ok(_) => {
                    let Ok(run) = Self::new(&id, &path) else { continue };
                    if run.any_node_alive() {
                        continue;
                    }
                    // Counted before iceoryx2 removes the dead nodes' resources itself.
                    let n = run.listing().files.len();
                    let _ = run.cleanup_dead_nodes();
                    let removal = run.remove_leftovers();
                    out.skipped.extend(removal.skipped);
                    tracing::warn!(run = %id, files = n, "removed the iceoryx2 files of a crashed earlier run");
                    out.cleaned.push((id, n));
                    None
                }
            };
            if let Some(reason) = why {
                tracing::warn!(path = %path.display(), %reason, "left alone by the stale-run cleanup");
                out.skipped.push(Skipped { path, reason });
            }
        }
        out
    }

    /// Whether any iceoryx2 node of the run is alive (an error counts as alive: hands off).
    fn any_node_alive(&self) -> bool {
        let mut alive = false;
        let r = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(_) = state {
                alive = true;
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        alive || r.is_err()
    }

    /// The run a service belongs to, from `UUV_RUN_ID` and `UUV_IPC_ROOT` (set by the
    /// supervisor or the systemd unit; the root defaults to [`default_root_base`]`/<id>`).
    pub fn from_env() -> Result<Self, IpcError> {
        let id = std::env::var(ENV_RUN_ID).map_err(|_| IpcError::MissingEnv(ENV_RUN_ID))?;
        match std::env::var(ENV_IPC_ROOT) {
            Ok(root) if !root.is_empty() => Self::new(&id, Path::new(&root)),
            _ => Self::with_default_root(&id),
        }
    }

    /// The environment variables a child process needs to join this run.
    pub fn env_vars(&self) -> [(&'static str, String); 2] {
        [
            (ENV_RUN_ID, self.run_id.clone()),
            (ENV_IPC_ROOT, self.root.to_string_lossy().into_owned()),
        ]
    }

    /// Makes the run's root safe to use before any process of the run starts: the root base
    /// `base` (when given) and the root must be directories only this user can write
    /// ([`crate::safe_fs::ensure_private_dir`]: created `0700` when missing; refused, with
    /// the path, owner and mode, when a link, foreign, or group- or world-writable).
    pub fn secure_root(&self, base: Option<&Path>) -> Result<(), IpcError> {
        if let Some(base) = base {
            crate::safe_fs::ensure_private_dir(base, "iceoryx2 root base")?;
        }
        crate::safe_fs::ensure_private_dir(&self.root, "iceoryx2 run root")?;
        Ok(())
    }

    /// The run identifier.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The run's iceoryx2 root path.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The prefix of every file iceoryx2 creates for this run.
    pub fn prefix(&self) -> String {
        format!("uuv{}_", self.run_id)
    }

    /// The iceoryx2 configuration of the run.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Creates this process's node. `signals` decides whether iceoryx2 handles SIGINT/SIGTERM
    /// (then [`WaitSet`] waits return `Interrupt`/`TerminationRequest`).
    ///
    /// The process's umask becomes `077` first: iceoryx2 creates some of its directories
    /// `0755` and leaves the rest to the umask, so without it others could list a run's
    /// services; with it every file and directory of the run is private to its user.
    pub fn node(&self, name: &str, signals: bool) -> Result<Node<ipc::Service>, IpcError> {
        rustix::process::umask(rustix::fs::Mode::from_raw_mode(0o077));
        let err = |d: String| IpcError::Node { name: name.to_string(), detail: d };
        let node_name = NodeName::new(name).map_err(|e| err(format!("{e:?}")))?;
        let mode = if signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(mode)
            .create::<ipc::Service>()
            .map_err(|e| err(format!("{e:?}")))?;
        // iceoryx2 0.10 makes the run's node-counter segment (`/dev/shm/<prefix>*
        // .global_mgmt`) 0666 on purpose; a run is one user's, so take group and others off.
        let prefix = self.prefix();
        crate::safe_fs::restrict_entries(Path::new(SHM_DIR), &|n| {
            n.as_encoded_bytes().starts_with(prefix.as_bytes())
        });
        Ok(node)
    }

    /// The liveness of the node named `name` in this run.
    pub fn node_liveness(&self, name: &str) -> Result<NodeLiveness, IpcError> {
        let mut result = NodeLiveness::Absent;
        Node::<ipc::Service>::list(&self.config, |state| {
            let (is_alive, details) = match &state {
                NodeState::Alive(v) => (true, v.details().clone()),
                NodeState::Dead(v) => (false, v.details().clone()),
                _ => return CallbackProgression::Continue,
            };
            if details.as_ref().is_some_and(|d| d.name().as_str() == name) {
                if is_alive {
                    result = NodeLiveness::Alive;
                    return CallbackProgression::Stop;
                }
                result = NodeLiveness::Dead;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| IpcError::NodeList(format!("{e:?}")))?;
        Ok(result)
    }

    /// Removes the stale resources of every dead node of the run; returns the names of the
    /// nodes cleaned up (iceoryx2 then wakes listeners with [`EVENT_NOTIFIER_DEAD`]).
    pub fn cleanup_dead_nodes(&self) -> Result<Vec<String>, IpcError> {
        let mut dead = Vec::new();
        Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_string())
                    .unwrap_or_else(|| "<unnamed>".to_string());
                if view.try_remove_stale_resources().is_ok() {
                    dead.push(name);
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| IpcError::NodeList(format!("{e:?}")))?;
        Ok(dead)
    }

    /// Files of this run still present: shared memory under `/dev/shm` with the run's prefix
    /// and anything under the run's root path, reached without following a link (a link or
    /// a foreign file there is listed too: it is left behind).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let l = self.listing();
        l.files.into_iter().chain(l.skipped.into_iter().map(|s| s.path)).collect()
    }

    /// What [`RunIpc::remove_leftovers`] would remove and skip.
    fn listing(&self) -> crate::safe_fs::Listing {
        let prefix = self.prefix();
        let mut l = crate::safe_fs::list_entries(Path::new(SHM_DIR), &|n| {
            n.as_encoded_bytes().starts_with(prefix.as_bytes())
        });
        let root = crate::safe_fs::list_tree(&self.root);
        l.files.extend(root.files);
        l.skipped.extend(root.skipped);
        l
    }

    /// Removes every file of the run (after all its processes stopped): shared memory with the
    /// run's prefix and the root path, never through a symbolic link and never outside them
    /// ([`crate::safe_fs::remove_tree`]). What was left alone is in [`Removal::skipped`].
    pub fn remove_leftovers(&self) -> Removal {
        let prefix = self.prefix();
        let mut r = crate::safe_fs::remove_entries(Path::new(SHM_DIR), &|n| {
            n.as_encoded_bytes().starts_with(prefix.as_bytes())
        });
        let root = crate::safe_fs::remove_tree(&self.root);
        r.files += root.files;
        r.dirs += root.dirs;
        r.skipped.extend(root.skipped);
        r
    }
}

/// What [`RunIpc::remove_stale_runs`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StaleRuns {
    /// (run id, files removed) per crashed earlier run cleaned.
    pub cleaned: Vec<(String, usize)>,
    /// Entries left alone: links, foreign or unreadable entries of the base, and whatever
    /// a cleaned run's removal skipped.
    pub skipped: Vec<Skipped>,
}

/// Whether process `pid` exists and is not a zombie.
fn pid_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // the state is the first field after the parenthesised command name
        Ok(stat) => !matches!(
            stat.rsplit(')').next().and_then(|r| r.split_whitespace().next()),
            Some("Z") | Some("X")
        ),
        Err(_) => false,
    }
}

/// What iceoryx2 knows about a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeLiveness {
    /// The node's process is alive.
    Alive,
    /// The node's process died without cleaning up.
    Dead,
    /// No node of that name exists.
    Absent,
}

/// The topics of the runtime, one publish-subscribe + event service pair each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `ClockTick`, supervisor -> all.
    Clock,
    /// `VehicleState`, dynamics -> sonar, inference, control.
    VehicleState,
    /// `SonarFrame`, sonar -> inference.
    SonarFrame,
    /// `Guidance`, inference (and control's fail-safe) -> control.
    Guidance,
    /// `Actuation`, control -> dynamics.
    Actuation,
    /// `WorldStatus`, sonar -> supervisor.
    WorldStatus,
    /// `ObstacleTracks`, tracker -> supervisor (recorder).
    ObstacleTracks,
    /// `HealthReport` of one process -> supervisor.
    Health(ProcessRole),
}

impl Topic {
    /// Every data topic (not health), in the order the recorder lists them.
    pub const DATA: [Topic; 7] = [
        Topic::Clock,
        Topic::VehicleState,
        Topic::SonarFrame,
        Topic::Guidance,
        Topic::Actuation,
        Topic::WorldStatus,
        Topic::ObstacleTracks,
    ];

    /// The service name of the topic.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Clock => "uuv/clock",
            Topic::VehicleState => "uuv/vehicle_state",
            Topic::SonarFrame => "uuv/sonar_frame",
            Topic::Guidance => "uuv/guidance",
            Topic::Actuation => "uuv/actuation",
            Topic::WorldStatus => "uuv/world_status",
            Topic::ObstacleTracks => "uuv/obstacle_tracks",
            Topic::Health(role) => match role {
                ProcessRole::Sonar => "uuv/health/sonar",
                ProcessRole::Dynamics => "uuv/health/dynamics",
                ProcessRole::Inference => "uuv/health/inference",
                ProcessRole::Control => "uuv/health/control",
                ProcessRole::Supervisor => "uuv/health/supervisor",
                ProcessRole::Tracker => "uuv/health/tracker",
                _ => "uuv/health/recorder",
            },
        }
    }
}

/// The child process roles, in start order.
pub const CHILD_ROLES: [ProcessRole; 5] = [
    ProcessRole::Dynamics,
    ProcessRole::Sonar,
    ProcessRole::Tracker,
    ProcessRole::Inference,
    ProcessRole::Control,
];

/// Short lower-case name of a role (`sonar`, `dynamics`, ...), used for nodes and files.
pub fn role_name(role: ProcessRole) -> &'static str {
    match role {
        ProcessRole::Sonar => "sonar",
        ProcessRole::Dynamics => "dynamics",
        ProcessRole::Inference => "inference",
        ProcessRole::Control => "control",
        ProcessRole::Supervisor => "supervisor",
        ProcessRole::Tracker => "tracker",
        _ => "recorder",
    }
}

/// Node name of a role's process (`uuv-sonar`, ...).
pub fn node_name(role: ProcessRole) -> &'static str {
    match role {
        ProcessRole::Sonar => "uuv-sonar",
        ProcessRole::Dynamics => "uuv-dynamics",
        ProcessRole::Inference => "uuv-inference",
        ProcessRole::Control => "uuv-control",
        ProcessRole::Supervisor => SUPERVISOR_NODE,
        _ => "uuv-recorder",
    }
}

/// Whether a service is created (supervisor, with deadlines) or only opened (services).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Open {
    /// Create or open; the event service gets `deadline` if given.
    Create {
        /// Deadline of the event service: notifications must come at least this often.
        deadline: Option<Duration>,
    },
    /// Open an existing service, retrying until `timeout` (the supervisor creates it).
    Existing {
        /// How long to keep retrying.
        timeout: Duration,
    },
}

type PubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventSvc = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// The two services of a topic.
#[derive(Debug)]
pub struct TopicServices<T: core::fmt::Debug + ZeroCopySend + 'static> {
    topic: Topic,
    pubsub: PubSub<T>,
    event: EventSvc,
}

impl<T: core::fmt::Debug + ZeroCopySend + Copy + 'static> TopicServices<T> {
    /// Opens (or creates) the publish-subscribe and event services of `topic`.
    pub fn open(node: &Node<ipc::Service>, topic: Topic, how: Open) -> Result<Self, IpcError> {
        let name = topic.name();
        let err = |d: String| IpcError::Service { service: name.to_string(), detail: d };
        let service_name = ServiceName::new(name).map_err(|e| err(format!("{e:?}")))?;
        let started = std::time::Instant::now();
        loop {
            let pubsub = node
                .service_builder(&service_name)
                .publish_subscribe::<T>()
                .max_publishers(8)
                .max_subscribers(8)
                .max_nodes(16)
                .subscriber_max_buffer_size(MAX_SUBSCRIBER_BUFFER)
                .subscriber_max_borrowed_samples(4)
                .history_size(0)
                .enable_safe_overflow(true);
            let pubsub = match how {
                Open::Create { .. } => pubsub.open_or_create().map_err(|e| format!("{e:?}")),
                Open::Existing { .. } => pubsub.open().map_err(|e| format!("{e:?}")),
            };
            let event = pubsub.and_then(|ps| {
                let ev = node
                    .service_builder(&service_name)
                    .event()
                    .max_notifiers(8)
                    .max_listeners(8)
                    .max_nodes(16)
                    .notifier_dead_event(EventId::new(EVENT_NOTIFIER_DEAD));
                let ev = match how {
                    Open::Create { deadline } => {
                        let ev = match deadline {
                            Some(d) => ev.deadline(d),
                            None => ev,
                        };
                        ev.open_or_create().map_err(|e| format!("{e:?}"))
                    }
                    Open::Existing { .. } => ev.open().map_err(|e| format!("{e:?}")),
                };
                ev.map(|ev| (ps, ev))
            });
            match (event, how) {
                (Ok((pubsub, event)), _) => return Ok(Self { topic, pubsub, event }),
                (Err(e), Open::Existing { timeout }) if started.elapsed() < timeout => {
                    tracing::debug!(service = name, error = %e, "service not there yet, retrying");
                    let _ = node.wait(Duration::from_millis(20));
                }
                (Err(e), _) => return Err(err(e)),
            }
        }
    }

    /// The topic.
    pub fn topic(&self) -> Topic {
        self.topic
    }

    /// A publisher that notifies readers after each sample.
    pub fn outbox(&self) -> Result<Outbox<T>, IpcError> {
        let service = self.topic.name();
        let port_err = |port: &'static str, d: String| IpcError::Port {
            port,
            service: service.to_string(),
            detail: d,
        };
        let publisher = self
            .pubsub
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| port_err("publisher", format!("{e:?}")))?;
        let notifier = self
            .event
            .notifier_builder()
            .default_event_id(EventId::new(EVENT_SAMPLE))
            .create()
            .map_err(|e| port_err("notifier", format!("{e:?}")))?;
        Ok(Outbox { topic: self.topic, publisher, notifier, sent: 0 })
    }

    /// A subscriber with a queue of `buffer` samples; with `wake` it also gets a listener to
    /// attach to a [`WaitSet`].
    pub fn inbox(&self, buffer: usize, wake: bool) -> Result<Inbox<T>, IpcError> {
        let service = self.topic.name();
        let port_err = |port: &'static str, d: String| IpcError::Port {
            port,
            service: service.to_string(),
            detail: d,
        };
        let subscriber = self
            .pubsub
            .subscriber_builder()
            .buffer_size(buffer.clamp(1, MAX_SUBSCRIBER_BUFFER))
            .create()
            .map_err(|e| port_err("subscriber", format!("{e:?}")))?;
        let listener = if wake {
            Some(
                self.event
                    .listener_builder()
                    .create()
                    .map_err(|e| port_err("listener", format!("{e:?}")))?,
            )
        } else {
            None
        };
        Ok(Inbox {
            topic: self.topic,
            subscriber,
            listener,
            dead_notifiers: core::cell::Cell::new(0),
        })
    }
}

/// Publishing end of a topic: loans a sample in shared memory, writes it, sends, notifies.
#[derive(Debug)]
pub struct Outbox<T: core::fmt::Debug + ZeroCopySend + 'static> {
    topic: Topic,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    sent: u64,
}

impl<T: core::fmt::Debug + ZeroCopySend + Copy + 'static> Outbox<T> {
    /// Publishes `value` (zero copy: written once into a loaned sample) and wakes the readers.
    pub fn publish(&mut self, value: T) -> Result<(), IpcError> {
        self.publish_quiet(value)?;
        // A notifier reports MissedDeadline after delivering when the previous notification
        // was too long ago; the readers got it, so that is not a failure of this send.
        let _ = self.notifier.notify();
        Ok(())
    }

    /// Publishes `value` without waking anyone (readers drain it on their next wake).
    pub fn publish_quiet(&mut self, value: T) -> Result<(), IpcError> {
        let service = self.topic.name();
        let sample = self.publisher.loan_uninit().map_err(|e| IpcError::Transfer {
            op: "loan",
            service: service.to_string(),
            detail: format!("{e:?}"),
        })?;
        let sample = sample.write_payload(value);
        sample.send().map_err(|e| IpcError::Transfer {
            op: "send",
            service: service.to_string(),
            detail: format!("{e:?}"),
        })?;
        self.sent += 1;
        Ok(())
    }

    /// Samples sent so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

/// Receiving end of a topic.
#[derive(Debug)]
pub struct Inbox<T: core::fmt::Debug + ZeroCopySend + 'static> {
    topic: Topic,
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
    dead_notifiers: core::cell::Cell<u64>,
}

impl<T: core::fmt::Debug + ZeroCopySend + Copy + 'static> Inbox<T> {
    /// The listener to attach to a [`WaitSet`] (None for a quiet inbox).
    pub fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.listener.as_ref()
    }

    /// Consumes pending notifications (the WaitSet is level-triggered: this must run on every
    /// wake). Returns how many notifications said a publisher of the topic died.
    pub fn clear_events(&self) -> u64 {
        let mut dead = 0;
        if let Some(l) = &self.listener {
            let _ = l.try_wait(|a| {
                if a.id == EventId::new(EVENT_NOTIFIER_DEAD) {
                    dead += 1;
                }
            });
        }
        self.dead_notifiers.set(self.dead_notifiers.get() + dead);
        dead
    }

    /// Calls `f` on every pending sample, oldest first; returns how many there were.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> Result<usize, IpcError> {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    f(sample.payload());
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(e) => {
                    return Err(IpcError::Transfer {
                        op: "receive",
                        service: self.topic.name().to_string(),
                        detail: format!("{e:?}"),
                    });
                }
            }
        }
    }

    /// Clears events, then drains samples (the order every service uses on a wake).
    pub fn take(&self, f: impl FnMut(&T)) -> Result<usize, IpcError> {
        self.clear_events();
        self.drain(f)
    }

    /// [`Inbox::take`] into a fixed buffer, oldest first; returns how many `buf` now holds.
    /// Samples past `buf.len()` are drained and dropped (a buffer of [`SUBSCRIBER_BUFFER`]
    /// holds everything one wake of a default subscriber can bring).
    pub fn take_into(&self, buf: &mut [T]) -> Result<usize, IpcError>
    where
        T: Copy,
    {
        let mut n = 0;
        self.take(|v| {
            if let Some(slot) = buf.get_mut(n) {
                *slot = *v;
                n += 1;
            }
        })?;
        Ok(n)
    }

    /// Dead-publisher notifications seen so far.
    pub fn dead_notifiers(&self) -> u64 {
        self.dead_notifiers.get()
    }
}

/// Periodic [`HealthReport`] publisher of one process.
#[derive(Debug)]
pub struct HealthReporter {
    outbox: Outbox<HealthReport>,
    report: HealthReport,
    /// Wake-ups since the last completed cycle.
    wakes: u32,
}

impl HealthReporter {
    /// A reporter for `role` on the health topic of that role.
    pub fn new(node: &Node<ipc::Service>, role: ProcessRole, how: Open) -> Result<Self, IpcError> {
        let services = TopicServices::<HealthReport>::open(node, Topic::Health(role), how)?;
        let outbox = services.outbox()?;
        let report = HealthReport {
            role: role as u32,
            state: HealthState::Starting as u32,
            pid: std::process::id(),
            ..Default::default()
        };
        Ok(Self { outbox, report, wakes: 0 })
    }

    /// Counts one wake-up of the process's loop (reported with the next completed cycle).
    pub fn note_wake(&mut self) {
        self.wakes = self.wakes.saturating_add(1);
    }

    /// The report that will be sent next (update its counters freely).
    pub fn report_mut(&mut self) -> &mut HealthReport {
        &mut self.report
    }

    /// Sets the lifecycle state and sends a report at once.
    pub fn set_state(&mut self, state: HealthState) -> Result<(), IpcError> {
        self.report.state = state as u32;
        self.beat()
    }

    /// Sends one report (heartbeat) and wakes the supervisor.
    pub fn beat(&mut self) -> Result<(), IpcError> {
        self.report.seq += 1;
        self.outbox.publish(self.report)
    }

    /// Records that `cycle` is complete with `step_ns` of compute and sends a report without
    /// waking the supervisor (it reads these on its next wake, for the per-stage statistics).
    pub fn cycle_done(&mut self, cycle: u64, step_ns: u64) -> Result<(), IpcError> {
        self.report.cycle = cycle;
        self.report.last_step_ns = step_ns;
        self.report.wakes = std::mem::take(&mut self.wakes);
        self.report.seq += 1;
        self.outbox.publish_quiet(self.report)
    }
}

/// Exit code of a service that lost its supervisor and went to its safe state.
pub const EXIT_SUPERVISOR_LOST: u8 = 4;

/// What every service process holds: its run, node, timing, health reporter, supervisor
/// watch and the faults it plays.
#[derive(Debug)]
pub struct ServiceCore {
    /// Role of the process.
    pub role: ProcessRole,
    /// The run it belongs to.
    pub run: RunIpc,
    /// Its iceoryx2 node (handles SIGINT/SIGTERM).
    pub node: Node<ipc::Service>,
    /// Heartbeat and supervisor-loss timing.
    pub timing: ServiceTiming,
    /// Health reports.
    pub health: HealthReporter,
    /// Lost-supervisor detection.
    pub watch: SupervisorWatch,
    /// Faults to play (empty unless configured).
    pub faults: FaultPlan,
}

impl ServiceCore {
    /// Joins the run from the environment, creates the node and reports `Starting`.
    pub fn start(role: ProcessRole, fault_args: &[String]) -> Result<Self, IpcError> {
        let watch = SupervisorWatch::new();
        let faults = FaultPlan::from_args_or_env(fault_args)?;
        let run = RunIpc::from_env()?;
        let timing = ServiceTiming::from_env();
        let node = run.node(node_name(role), true)?;
        let mut health =
            HealthReporter::new(&node, role, Open::Existing { timeout: Duration::from_secs(10) })?;
        health.set_state(HealthState::Starting)?;
        Ok(Self { role, run, node, timing, health, watch, faults })
    }

    /// Opens an existing topic of the run.
    pub fn open<T: core::fmt::Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: Topic,
    ) -> Result<TopicServices<T>, IpcError> {
        TopicServices::open(&self.node, topic, Open::Existing { timeout: Duration::from_secs(10) })
    }

    /// Sends a heartbeat; returns true when the supervisor is lost.
    pub fn heartbeat(&mut self) -> Result<bool, IpcError> {
        self.health.beat()?;
        Ok(self.watch.lost(&self.run))
    }

    /// After a silent clock: removes dead nodes' resources; returns true when the supervisor
    /// is lost.
    pub fn clock_silent(&mut self) -> bool {
        let _ = self.run.cleanup_dead_nodes();
        self.watch.lost(&self.run)
    }

    /// Plays the process faults cycle `cycle`'s tick fires ([`FaultPlan::at_tick`]).
    pub fn fault_at(&mut self, cycle: u64) {
        self.faults.at_tick(cycle);
    }

    /// Reports the safe state and removes the dead supervisor's stale resources.
    pub fn enter_safe_state(&mut self) {
        tracing::error!(role = role_name(self.role), "supervisor lost: safe state, exiting");
        let _ = self.health.set_state(HealthState::Safe);
        let _ = self.run.cleanup_dead_nodes();
    }
}

/// How a service's wait ended, from [`iceoryx2::waitset::WaitSetRunResult`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Events were handled (or the timeout passed): go on.
    Continue,
    /// SIGINT or SIGTERM: stop cleanly.
    Signal,
}

/// Maps a WaitSet result to [`Wake`]; an error is returned as text for the caller's context.
pub fn wake_of(
    r: Result<iceoryx2::waitset::WaitSetRunResult, iceoryx2::waitset::WaitSetRunError>,
) -> Result<Wake, String> {
    use iceoryx2::waitset::WaitSetRunResult as R;
    match r {
        Ok(R::AllEventsHandled) | Ok(R::StopRequest) => Ok(Wake::Continue),
        Ok(R::Interrupt) | Ok(R::TerminationRequest) => Ok(Wake::Signal),
        Err(e) => Err(format!("{e:?}")),
    }
}

/// Detects a lost supervisor: the parent process changed (the supervisor died and the child
/// was re-parented) or the supervisor's iceoryx2 node is dead or gone after it was seen.
#[derive(Debug)]
pub struct SupervisorWatch {
    parent: u32,
    seen: bool,
}

impl SupervisorWatch {
    /// Starts watching; call at process start, before the parent could have died.
    pub fn new() -> Self {
        Self { parent: std::os::unix::process::parent_id(), seen: false }
    }

    /// Whether the supervisor is lost. Checks the parent pid (cheap) and the node list.
    pub fn lost(&mut self, run: &RunIpc) -> bool {
        if self.parent != 1 && std::os::unix::process::parent_id() != self.parent {
            return true;
        }
        match run.node_liveness(SUPERVISOR_NODE) {
            Ok(NodeLiveness::Alive) => {
                self.seen = true;
                false
            }
            Ok(NodeLiveness::Dead) => true,
            Ok(NodeLiveness::Absent) => self.seen,
            Err(_) => false,
        }
    }
}

impl Default for SupervisorWatch {
    fn default() -> Self {
        Self::new()
    }
}

/// A fault a service plays on purpose at a decision cycle: off unless configured (the
/// runtime TOML's `[[faults.inject]]` or `uuv-supervisor run --fault ROLE:SPEC`), handed to
/// the child as `--fault SPEC` (or `UUV_FAULT`, specs separated by `;`) at its first start
/// only, so a restarted child runs clean. SPEC is `KIND,at_cycle=N[,KEY=VALUE]...` with the
/// keys of the TOML form ([`Fault::parse`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    /// What happens.
    pub kind: FaultKind,
    /// The decision cycle whose tick (crash, stall, slow) or frame (sonar faults) fires it.
    pub at_cycle: u64,
}

/// The fault classes a service can play (docs/faults.md: detection, reaction, recovery, test).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum FaultKind {
    /// `exit`: exit at once with code [`EXIT_FAULT`] (no destructors: iceoryx2 resources stay
    /// stale, as after a crash).
    Exit,
    /// `panic`: a Rust panic in the service loop (exit code 101, the message in the log).
    Panic,
    /// `abort`: SIGABRT, no cleanup at all (as if killed).
    Abort,
    /// `hang`: stop responding for good (no step, no health report).
    Hang,
    /// `stall,stall_s=S`: stop responding for S seconds, once, then resume.
    Stall {
        /// Length of the stall.
        stall_s: f64,
    },
    /// `slow,delay_ms=D,cycles=N`: D ms late on each of N cycles from `at_cycle` (the
    /// step runs D ms after its tick).
    Slow {
        /// Delay per cycle, milliseconds.
        delay_ms: u32,
        /// Number of cycles.
        cycles: u32,
    },
    /// `corrupt,values=V` (sonar): the cycle's frame carries corrupt ranges on every beam.
    Corrupt(Corruption),
    /// `stale-frame` (sonar): the previous frame (previous sequence number) is published
    /// again instead of the cycle's own.
    StaleFrame,
    /// `repeat-frame` (sonar): the cycle's frame is published twice (same sequence number).
    RepeatFrame,
    /// `drop` / `duplicate` / `delay` with `topic=T`: the first message of cycle `at_cycle`
    /// on the receiving service's input `T` is lost, delivered twice, or held back until the
    /// service has seen a tick of a later cycle (delayed by one cycle).
    Message {
        /// What happens to the message.
        fault: MessageFault,
        /// The input topic (one the receiving role reads).
        topic: Topic,
    },
    /// `disk-full,after_bytes=N` (recorder): the recording's file system is full after N
    /// bytes (the write past them fails with ENOSPC). `at_cycle` is not used (0 if omitted).
    DiskFull {
        /// Bytes the recording may take.
        after_bytes: u64,
    },
}

/// What a message fault does to the message ([`FaultKind::Message`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageFault {
    /// `drop`: the message never arrives.
    Drop,
    /// `duplicate`: it arrives twice.
    Duplicate,
    /// `delay`: it arrives one cycle late (after the next cycle's tick).
    Delay,
}

impl MessageFault {
    /// The kind's name in a spec.
    pub fn name(self) -> &'static str {
        match self {
            MessageFault::Drop => "drop",
            MessageFault::Duplicate => "duplicate",
            MessageFault::Delay => "delay",
        }
    }
}

/// The data topics a message fault may name (`topic=`), with their names in a spec.
pub const MESSAGE_FAULT_TOPICS: [(&str, Topic); 4] = [
    ("vehicle-state", Topic::VehicleState),
    ("sonar-frame", Topic::SonarFrame),
    ("guidance", Topic::Guidance),
    ("actuation", Topic::Actuation),
];

/// The `topic=` name of a topic a message fault may name.
pub fn message_topic_name(t: Topic) -> &'static str {
    MESSAGE_FAULT_TOPICS.iter().find(|(_, x)| *x == t).map_or("?", |(n, _)| n)
}

/// Whether a service of `role` reads `topic` (a message fault can only hit an input).
pub fn reads_topic(role: ProcessRole, topic: Topic) -> bool {
    matches!(
        (role, topic),
        (ProcessRole::Sonar, Topic::VehicleState)
            | (ProcessRole::Dynamics, Topic::Actuation)
            | (ProcessRole::Tracker, Topic::SonarFrame)
            | (ProcessRole::Inference, Topic::VehicleState | Topic::SonarFrame)
            | (ProcessRole::Control, Topic::VehicleState | Topic::Guidance)
    )
}

/// What a corrupt sonar frame holds on every beam (`values=` of [`FaultKind::Corrupt`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Corruption {
    /// `nan`.
    Nan,
    /// `inf`: +infinity.
    Inf,
    /// `-inf`.
    NegInf,
    /// `negative`: -1 m.
    Negative,
    /// `over-range`: 1.5 x the maximum range (180 m).
    OverRange,
    /// `zero`: 0 m everywhere (no real frame reads this: the head inside an obstacle is a
    /// collision, which ends the mission before the scan).
    Zero,
}

impl Corruption {
    const NAMES: [(&'static str, Corruption); 6] = [
        ("nan", Corruption::Nan),
        ("inf", Corruption::Inf),
        ("-inf", Corruption::NegInf),
        ("negative", Corruption::Negative),
        ("over-range", Corruption::OverRange),
        ("zero", Corruption::Zero),
    ];

    /// The value every beam gets.
    pub fn value(self) -> f32 {
        match self {
            Corruption::Nan => f32::NAN,
            Corruption::Inf => f32::INFINITY,
            Corruption::NegInf => f32::NEG_INFINITY,
            Corruption::Negative => -1.0,
            Corruption::OverRange => 1.5 * crate::MAX_RANGE_M,
            Corruption::Zero => 0.0,
        }
    }

    /// The `values=` name.
    pub fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(_, c)| *c == self).map_or("?", |(n, _)| n)
    }
}

/// What a sonar does with the frame of a cycle a fault fires in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameFault {
    /// Overwrite every range.
    Corrupt(Corruption),
    /// Publish the previous frame instead.
    Stale,
    /// Publish the frame twice.
    Repeat,
}

/// Exit code of the `exit` fault.
pub const EXIT_FAULT: i32 = 101;

impl Fault {
    /// Parses `KIND,at_cycle=N[,KEY=VALUE]...`: KIND one of `exit`, `panic`, `abort`, `hang`,
    /// `stall` (`stall_s=S`, S > 0), `slow` (`delay_ms=D`, `cycles=N`, both > 0),
    /// `corrupt` (`values=nan|inf|-inf|negative|over-range|zero`), `stale-frame`,
    /// `repeat-frame`, `drop` / `duplicate` / `delay` (`topic=vehicle-state|sonar-frame|
    /// guidance|actuation`), `disk-full` (`after_bytes=N`, N > 0; `at_cycle` optional). The
    /// older `hang-at-cycle=N`, `exit-at-cycle=N` and `kill-at-cycle=N` (= abort) are accepted
    /// too. The error names the spec and what is wrong in it.
    pub fn parse(text: &str) -> Result<Self, IpcError> {
        let bad = |why: String| IpcError::InvalidFault { spec: text.to_string(), why };
        let t = text.trim();
        for (old, kind) in [
            ("hang-at-cycle=", FaultKind::Hang),
            ("exit-at-cycle=", FaultKind::Exit),
            ("kill-at-cycle=", FaultKind::Abort),
        ] {
            if let Some(n) = t.strip_prefix(old) {
                let at_cycle = n.trim().parse().map_err(|_| bad(format!("cycle {n:?}")))?;
                return Ok(Fault { kind, at_cycle });
            }
        }
        let mut parts = t.split(',').map(str::trim);
        let kind = parts.next().unwrap_or_default();
        let (mut at_cycle, mut stall_s, mut delay_ms, mut cycles, mut values) =
            (None, None, None, None, None);
        let (mut topic, mut after_bytes) = (None, None);
        for p in parts {
            let (k, v) = p.split_once('=').ok_or_else(|| bad(format!("{p:?} is not KEY=VALUE")))?;
            let (k, v) = (k.trim(), v.trim());
            let num = |what: &str| bad(format!("{what} {v:?} is not a valid number"));
            match k {
                "at_cycle" => at_cycle = Some(v.parse::<u64>().map_err(|_| num(k))?),
                "stall_s" => stall_s = Some(v.parse::<f64>().map_err(|_| num(k))?),
                "delay_ms" => delay_ms = Some(v.parse::<u32>().map_err(|_| num(k))?),
                "cycles" => cycles = Some(v.parse::<u32>().map_err(|_| num(k))?),
                "values" => values = Some(v),
                "topic" => topic = Some(v),
                "after_bytes" => after_bytes = Some(v.parse::<u64>().map_err(|_| num(k))?),
                _ => return Err(bad(format!("unknown key {k:?}"))),
            }
        }
        let at_cycle = match (at_cycle, kind) {
            (Some(n), _) => n,
            (None, "disk-full") => 0,
            (None, _) => return Err(bad("at_cycle=N is missing".into())),
        };
        let need = |present: bool, key: &str| {
            if present { Ok(()) } else { Err(bad(format!("{key} is missing for {kind}"))) }
        };
        let only = |allowed: &[&str]| -> Result<(), IpcError> {
            for (key, set) in [
                ("stall_s", stall_s.is_some()),
                ("delay_ms", delay_ms.is_some()),
                ("cycles", cycles.is_some()),
                ("values", values.is_some()),
                ("topic", topic.is_some()),
                ("after_bytes", after_bytes.is_some()),
            ] {
                if set && !allowed.contains(&key) {
                    return Err(bad(format!("{key} does not apply to {kind}")));
                }
            }
            Ok(())
        };
        let kind = match kind {
            "exit" | "panic" | "abort" | "hang" | "stale-frame" | "repeat-frame" => {
                only(&[])?;
                match kind {
                    "exit" => FaultKind::Exit,
                    "panic" => FaultKind::Panic,
                    "abort" => FaultKind::Abort,
                    "hang" => FaultKind::Hang,
                    "stale-frame" => FaultKind::StaleFrame,
                    _ => FaultKind::RepeatFrame,
                }
            }
            "stall" => {
                only(&["stall_s"])?;
                need(stall_s.is_some(), "stall_s")?;
                let s = stall_s.unwrap_or_default();
                if !(s.is_finite() && s > 0.0 && s <= 3600.0) {
                    return Err(bad(format!("stall_s {s} must be in (0, 3600]")));
                }
                FaultKind::Stall { stall_s: s }
            }
            "slow" => {
                only(&["delay_ms", "cycles"])?;
                need(delay_ms.is_some(), "delay_ms")?;
                need(cycles.is_some(), "cycles")?;
                let (d, n) = (delay_ms.unwrap_or_default(), cycles.unwrap_or_default());
                if d == 0 || n == 0 {
                    return Err(bad("delay_ms and cycles must be positive".into()));
                }
                FaultKind::Slow { delay_ms: d, cycles: n }
            }
            "corrupt" => {
                only(&["values"])?;
                let v = values.ok_or_else(|| bad("values=... is missing for corrupt".into()))?;
                let c = Corruption::NAMES.iter().find(|(n, _)| *n == v).map(|(_, c)| *c);
                FaultKind::Corrupt(c.ok_or_else(|| {
                    bad(format!(
                        "values {v:?}: expected nan, inf, -inf, negative, over-range or zero"
                    ))
                })?)
            }
            "drop" | "duplicate" | "delay" => {
                only(&["topic"])?;
                let v = topic.ok_or_else(|| bad(format!("topic=... is missing for {kind}")))?;
                let topic = MESSAGE_FAULT_TOPICS.iter().find(|(n, _)| *n == v).map(|(_, t)| *t);
                let topic = topic.ok_or_else(|| {
                    bad(format!(
                        "topic {v:?}: expected vehicle-state, sonar-frame, guidance or actuation"
                    ))
                })?;
                let fault = match kind {
                    "drop" => MessageFault::Drop,
                    "duplicate" => MessageFault::Duplicate,
                    _ => MessageFault::Delay,
                };
                FaultKind::Message { fault, topic }
            }
            "disk-full" => {
                only(&["after_bytes"])?;
                match after_bytes {
                    Some(n) if n > 0 => FaultKind::DiskFull { after_bytes: n },
                    Some(_) => return Err(bad("after_bytes must be positive".into())),
                    None => return Err(bad("after_bytes=N is missing for disk-full".into())),
                }
            }
            other => {
                return Err(bad(format!(
                    "unknown kind {other:?} (exit, panic, abort, hang, stall, slow, corrupt, \
                     stale-frame, repeat-frame, drop, duplicate, delay, disk-full)"
                )));
            }
        };
        Ok(Fault { kind, at_cycle })
    }

    /// Whether only the sonar can play this fault (it is about the sonar's frames).
    pub fn is_sonar_only(&self) -> bool {
        matches!(self.kind, FaultKind::Corrupt(_) | FaultKind::StaleFrame | FaultKind::RepeatFrame)
    }
}

impl core::fmt::Display for Fault {
    /// The canonical spec ([`Fault::parse`] reads it back).
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let n = self.at_cycle;
        match self.kind {
            FaultKind::Exit => write!(f, "exit,at_cycle={n}"),
            FaultKind::Panic => write!(f, "panic,at_cycle={n}"),
            FaultKind::Abort => write!(f, "abort,at_cycle={n}"),
            FaultKind::Hang => write!(f, "hang,at_cycle={n}"),
            FaultKind::Stall { stall_s } => write!(f, "stall,at_cycle={n},stall_s={stall_s}"),
            FaultKind::Slow { delay_ms, cycles } => {
                write!(f, "slow,at_cycle={n},delay_ms={delay_ms},cycles={cycles}")
            }
            FaultKind::Corrupt(c) => write!(f, "corrupt,at_cycle={n},values={}", c.name()),
            FaultKind::StaleFrame => write!(f, "stale-frame,at_cycle={n}"),
            FaultKind::RepeatFrame => write!(f, "repeat-frame,at_cycle={n}"),
            FaultKind::Message { fault, topic } => {
                write!(f, "{},at_cycle={n},topic={}", fault.name(), message_topic_name(topic))
            }
            FaultKind::DiskFull { after_bytes } => {
                write!(f, "disk-full,at_cycle={n},after_bytes={after_bytes}")
            }
        }
    }
}

/// The faults one service process plays, each at most once per cycle it fires in (a stall
/// once at all), as given at its start.
#[derive(Debug, Clone, Default)]
pub struct FaultPlan {
    faults: Vec<(Fault, bool)>,
}

impl FaultPlan {
    /// The plan of `--fault` values, or else of `UUV_FAULT` (specs separated by `;`).
    pub fn from_args_or_env(args: &[String]) -> Result<Self, IpcError> {
        let specs: Vec<String> = if args.is_empty() {
            match std::env::var(ENV_FAULT) {
                Ok(v) => {
                    v.split(';').filter(|s| !s.trim().is_empty()).map(str::to_string).collect()
                }
                Err(_) => Vec::new(),
            }
        } else {
            args.to_vec()
        };
        let faults =
            specs.iter().map(|s| Fault::parse(s).map(|f| (f, false))).collect::<Result<_, _>>()?;
        Ok(Self { faults })
    }

    /// A plan of these faults.
    pub fn new(faults: &[Fault]) -> Self {
        Self { faults: faults.iter().map(|f| (*f, false)).collect() }
    }

    /// Whether no fault is planned.
    pub fn is_empty(&self) -> bool {
        self.faults.is_empty()
    }

    /// Plays the process faults that cycle `cycle`'s tick fires: exit, panic, abort and hang
    /// never return; a stall or a slow cycle sleeps, then returns.
    pub fn at_tick(&mut self, cycle: u64) {
        for (f, fired) in &mut self.faults {
            let n = f.at_cycle;
            match f.kind {
                FaultKind::Exit if n == cycle => {
                    tracing::warn!(cycle, "fault injection: exiting abruptly");
                    std::process::exit(EXIT_FAULT);
                }
                FaultKind::Panic if n == cycle => {
                    tracing::warn!(cycle, "fault injection: panicking");
                    panic!("fault injection: panic at cycle {cycle}");
                }
                FaultKind::Abort if n == cycle => {
                    tracing::warn!(cycle, "fault injection: aborting");
                    std::process::abort();
                }
                FaultKind::Hang if n == cycle => {
                    tracing::warn!(cycle, "fault injection: hanging for good");
                    loop {
                        std::thread::sleep(Duration::from_secs(3600));
                    }
                }
                FaultKind::Stall { stall_s } if n == cycle && !*fired => {
                    *fired = true;
                    tracing::warn!(cycle, stall_s, "fault injection: stalling");
                    std::thread::sleep(Duration::from_secs_f64(stall_s));
                    tracing::warn!(cycle, "fault injection: stall over, resuming");
                }
                FaultKind::Slow { delay_ms, cycles }
                    if cycle >= n && cycle < n + u64::from(cycles) =>
                {
                    tracing::warn!(cycle, delay_ms, "fault injection: slow cycle");
                    std::thread::sleep(Duration::from_millis(u64::from(delay_ms)));
                }
                _ => {}
            }
        }
    }

    /// The message faults of input `topic`: (what, the cycle of the message it hits).
    pub fn message_faults(&self, topic: Topic) -> impl Iterator<Item = (MessageFault, u64)> + '_ {
        self.faults.iter().filter_map(move |(f, _)| match f.kind {
            FaultKind::Message { fault, topic: t } if t == topic => Some((fault, f.at_cycle)),
            _ => None,
        })
    }

    /// The topics of every message fault planned.
    pub fn message_topics(&self) -> impl Iterator<Item = Topic> + '_ {
        self.faults.iter().filter_map(|(f, _)| match f.kind {
            FaultKind::Message { topic, .. } => Some(topic),
            _ => None,
        })
    }

    /// The frame fault of cycle `cycle`, once per cycle (a replayed cycle's frame is clean).
    pub fn frame_fault(&mut self, cycle: u64) -> Option<FrameFault> {
        for (f, fired) in &mut self.faults {
            if f.at_cycle != cycle || *fired {
                continue;
            }
            let ff = match f.kind {
                FaultKind::Corrupt(c) => FrameFault::Corrupt(c),
                FaultKind::StaleFrame => FrameFault::Stale,
                FaultKind::RepeatFrame => FrameFault::Repeat,
                _ => continue,
            };
            *fired = true;
            tracing::warn!(cycle, fault = %f, "fault injection: sonar frame");
            return Some(ff);
        }
        None
    }
}

/// The `tracing` target of the decision-latency probes: at `debug` level, the sonar logs
/// `latency_point="frame"` for frame k (the clock read just before it is published) and
/// dynamics logs `latency_point="actuation"` for the actuation (k, 0) (read as it is
/// applied), each with `cycle` and the
/// wall clock `wall_ns` (ns since the Unix epoch, comparable across the processes of one
/// machine). Off unless `RUST_LOG` enables it (`uuv_latency=debug`); `bench/examples/
/// decision_latency.rs` reads the two logs.
pub const LATENCY_TARGET: &str = "uuv_latency";

/// The wall clock (ns since the Unix epoch) for a decision-latency probe, read only when
/// [`LATENCY_TARGET`] is enabled at `debug` (else `None`, at the cost of one level check).
pub fn latency_clock() -> Option<u64> {
    tracing::enabled!(target: "uuv_latency", tracing::Level::DEBUG).then(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64)
    })
}

/// Logs a decision-latency probe taken with [`latency_clock`] (nothing for `None`).
pub fn latency_point(point: &'static str, cycle: u64, wall_ns: Option<u64>) {
    if let Some(wall_ns) = wall_ns {
        tracing::debug!(target: "uuv_latency", latency_point = point, cycle, wall_ns, "latency probe");
    }
}

/// Encodes a vehicle state exactly (f64 bit patterns) for `uuv-dynamics --resume`.
pub fn encode_resume(s: &crate::VehicleState) -> String {
    format!(
        "{}:{:016x}:{:016x}:{:016x}:{:016x}:{:016x}:{:016x}",
        s.cycle,
        s.x_m.to_bits(),
        s.y_m.to_bits(),
        s.psi_rad.to_bits(),
        s.u_mps.to_bits(),
        s.v_mps.to_bits(),
        s.r_radps.to_bits()
    )
}

/// Decodes [`encode_resume`]'s text: the state at the start of its cycle (tick 0).
pub fn decode_resume(text: &str) -> Result<crate::VehicleState, String> {
    let f: Vec<&str> = text.split(':').collect();
    if f.len() != 7 {
        return Err(format!(
            "--resume {text:?}: expected cycle and 6 hex f64 fields separated by ':'"
        ));
    }
    let cycle = f[0].parse::<u64>().map_err(|e| format!("--resume cycle {:?}: {e}", f[0]))?;
    let mut v = [0f64; 6];
    for i in 0..6 {
        let bits = u64::from_str_radix(f[i + 1], 16)
            .map_err(|e| format!("--resume field {} {:?}: {e}", i + 1, f[i + 1]))?;
        v[i] = f64::from_bits(bits);
        if !v[i].is_finite() {
            return Err(format!("--resume field {} is not finite", i + 1));
        }
    }
    Ok(crate::VehicleState {
        cycle,
        tick: 0,
        _pad: 0,
        sim_time_s: decision_time_s(cycle),
        x_m: v[0],
        y_m: v[1],
        psi_rad: v[2],
        u_mps: v[3],
        v_mps: v[4],
        r_radps: v[5],
    })
}

/// Simulated time of decision `cycle`, seconds: the same expression as the in-process
/// mission loop, so both call `World::set_time` with identical bits.
pub fn decision_time_s(cycle: u64) -> f64 {
    cycle as f64 * DECISION_PERIOD_S
}

/// Controller period, seconds.
pub const CONTROL_DT_S: f64 = DECISION_PERIOD_S / CONTROL_TICKS_PER_DECISION as f64;

/// Simulated time after `tick` controller steps of cycle `cycle` (tick 0 = decision time,
/// tick 10 = end of the cycle), seconds; same expression as the in-process mission loop.
pub fn tick_time_s(cycle: u64, tick: u32) -> f64 {
    if tick == 0 {
        decision_time_s(cycle)
    } else {
        decision_time_s(cycle) + tick as f64 * CONTROL_DT_S
    }
}

/// One line for an error and its causes, `outer: cause: cause`, leaving out a cause whose
/// text the line already ends with (error types that print their source in their own
/// message would otherwise repeat it).
pub fn error_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut line = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !line.ends_with(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        cause = c.source();
    }
    line
}

/// The `main` of every service binary: sets up `tracing` on stderr (level from `RUST_LOG`,
/// `info` by default; colour only on a terminal), runs the service and turns an error into
/// one `error: ...` line (with its causes, [`error_line`]) and a failure exit code.
pub fn run_service<E: AsRef<dyn std::error::Error + Send + Sync + 'static>>(
    run: impl FnOnce() -> Result<std::process::ExitCode, E>,
) -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_line(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ClockTick, Guidance};
    use std::os::unix::fs::PermissionsExt;

    #[derive(Debug)]
    struct Wrapped(std::io::Error, bool);
    impl std::fmt::Display for Wrapped {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            if self.1 {
                write!(f, "reading x.toml: {}", self.0)
            } else {
                write!(f, "reading x.toml")
            }
        }
    }
    impl std::error::Error for Wrapped {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn error_line_names_every_cause_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        // A message that already ends with its source is not repeated ...
        assert_eq!(error_line(&Wrapped(io(), true)), "reading x.toml: no such file");
        // ... one that does not gets it appended.
        assert_eq!(error_line(&Wrapped(io(), false)), "reading x.toml: no such file");
        let plain = io();
        assert_eq!(error_line(&plain), "no such file");
    }

    fn unique_run(tag: &str) -> RunIpc {
        let id = format!(
            "t{}-{}-{}",
            tag,
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.subsec_nanos())
                .unwrap_or(0)
        );
        let run = RunIpc::with_default_root(&id).expect("valid run id");
        run.secure_root(Some(&default_root_base())).expect("private root");
        run
    }

    #[test]
    fn run_ids_are_validated() {
        assert!(RunIpc::with_default_root("").is_err());
        assert!(RunIpc::with_default_root("a/b").is_err());
        let r = RunIpc::with_default_root("20260101-1").expect("valid");
        assert_eq!(r.prefix(), "uuv20260101-1_");
        assert_eq!(r.root(), default_root_base().join("20260101-1"));
    }

    #[test]
    fn the_default_root_base_is_per_user() {
        // whichever applies here: systemd's, the session's, or /tmp/uuv-iox2-<uid>
        let base = default_root_base();
        assert!(base.is_absolute());
        let per_user = std::env::var_os(ENV_SYSTEMD_RUNTIME_DIRECTORY).is_some()
            || std::env::var_os("XDG_RUNTIME_DIR").is_some()
            || base == Path::new(&format!("/tmp/uuv-iox2-{}", crate::safe_fs::effective_uid()));
        assert!(per_user, "{}", base.display());
    }

    #[test]
    fn faults_parse() {
        let f = |kind, at_cycle| Some(Fault { kind, at_cycle });
        assert_eq!(Fault::parse("hang-at-cycle=3").ok(), f(FaultKind::Hang, 3));
        assert_eq!(Fault::parse("exit-at-cycle=12").ok(), f(FaultKind::Exit, 12));
        assert_eq!(Fault::parse("kill-at-cycle=5").ok(), f(FaultKind::Abort, 5));
        assert!(Fault::parse("explode=1").is_err());
        assert!(Fault::parse("exit-at-cycle=x").is_err());
        // Every kind round-trips through its canonical spec.
        for spec in [
            "exit,at_cycle=1",
            "panic,at_cycle=2",
            "abort,at_cycle=3",
            "hang,at_cycle=4",
            "stall,at_cycle=5,stall_s=1.5",
            "slow,at_cycle=6,delay_ms=700,cycles=3",
            "corrupt,at_cycle=7,values=nan",
            "corrupt,at_cycle=7,values=inf",
            "corrupt,at_cycle=7,values=-inf",
            "corrupt,at_cycle=7,values=negative",
            "corrupt,at_cycle=7,values=over-range",
            "corrupt,at_cycle=7,values=zero",
            "stale-frame,at_cycle=8",
            "repeat-frame,at_cycle=9",
            "drop,at_cycle=10,topic=guidance",
            "duplicate,at_cycle=11,topic=actuation",
            "delay,at_cycle=12,topic=sonar-frame",
            "drop,at_cycle=13,topic=vehicle-state",
            "disk-full,at_cycle=0,after_bytes=4096",
        ] {
            let parsed = Fault::parse(spec).unwrap_or_else(|e| panic!("{spec}: {e}"));
            assert_eq!(parsed.to_string(), spec);
        }
        assert_eq!(
            Fault::parse("disk-full,after_bytes=9").ok(),
            f(FaultKind::DiskFull { after_bytes: 9 }, 0)
        );
        // Errors name the spec and the defect.
        for (spec, why) in [
            ("panic", "at_cycle"),
            ("panic,at_cycle=2,stall_s=1", "does not apply"),
            ("stall,at_cycle=2", "stall_s is missing"),
            ("stall,at_cycle=2,stall_s=-1", "stall_s"),
            ("stall,at_cycle=2,stall_s=NaN", "stall_s"),
            ("slow,at_cycle=1,delay_ms=0,cycles=2", "positive"),
            ("corrupt,at_cycle=1,values=purple", "purple"),
            ("corrupt,at_cycle=1", "values"),
            ("explode,at_cycle=1", "unknown kind"),
            ("exit,at_cycle=1,color=red", "unknown key"),
            ("exit,at_cycle=-1", "at_cycle"),
            ("drop,at_cycle=1", "topic"),
            ("delay,at_cycle=1,topic=clock", "clock"),
            ("duplicate,at_cycle=1,topic=guidance,values=nan", "does not apply"),
            ("disk-full", "after_bytes"),
            ("disk-full,after_bytes=0", "positive"),
        ] {
            let e = Fault::parse(spec).expect_err(spec).to_string();
            assert!(e.contains(spec) && e.contains(why), "{spec}: {e}");
        }
    }

    #[test]
    fn resume_text_is_exact() {
        let s = crate::VehicleState {
            cycle: 9,
            x_m: 0.1 + 0.2,
            y_m: -1.0 / 3.0,
            psi_rad: 1e-300,
            u_mps: 2.0,
            v_mps: -0.0,
            r_radps: 5.5,
            ..Default::default()
        };
        let back = decode_resume(&encode_resume(&s)).expect("decode");
        assert_eq!(back.cycle, 9);
        assert_eq!(back.x_m.to_bits(), s.x_m.to_bits());
        assert_eq!(back.y_m.to_bits(), s.y_m.to_bits());
        assert_eq!(back.v_mps.to_bits(), s.v_mps.to_bits());
        assert!(decode_resume("1:2").is_err());
    }

    #[test]
    fn tick_times_start_at_the_decision_time() {
        assert_eq!(tick_time_s(7, 0).to_bits(), 7.0f64.to_bits());
        assert!((tick_time_s(7, 10) - 8.0).abs() < 1e-12);
        assert!((tick_time_s(0, 3) - 0.3).abs() < 1e-12);
    }

    #[test]
    fn samples_cross_and_the_run_leaves_no_files() {
        let run = unique_run("x");
        {
            let node = run.node("ipc-test", false).expect("node");
            let clock = TopicServices::<ClockTick>::open(
                &node,
                Topic::Clock,
                Open::Create { deadline: None },
            )
            .expect("clock");
            let guidance = TopicServices::<Guidance>::open(
                &node,
                Topic::Guidance,
                Open::Create { deadline: Some(Duration::from_secs(1)) },
            )
            .expect("guidance");
            let inbox = clock.inbox(8, true).expect("inbox");
            let mut outbox = clock.outbox().expect("outbox");
            let _g = guidance.outbox().expect("guidance outbox");
            for k in 0..3 {
                outbox.publish(ClockTick { cycle: k, ..Default::default() }).expect("publish");
            }
            let mut got = Vec::new();
            let n = inbox.take(|t| got.push(t.cycle)).expect("take");
            assert_eq!(n, 3);
            assert_eq!(got, vec![0, 1, 2]);
            // take_into: oldest first into a fixed buffer; what does not fit is drained too.
            for k in 10..15 {
                outbox.publish(ClockTick { cycle: k, ..Default::default() }).expect("publish");
            }
            let mut buf = [ClockTick::default(); 3];
            assert_eq!(inbox.take_into(&mut buf).expect("take_into"), 3);
            assert_eq!(buf.map(|t| t.cycle), [10, 11, 12]);
            assert_eq!(inbox.take_into(&mut buf).expect("take_into"), 0, "overflow was drained");
            assert_eq!(run.node_liveness("ipc-test").expect("list"), NodeLiveness::Alive);
            assert_eq!(run.node_liveness("nobody").expect("list"), NodeLiveness::Absent);
            assert!(!run.leftovers().is_empty(), "a live run has files");
            // iceoryx2's files: 0600 / 0750 or tighter (nothing for others, no group write)
            for f in run.leftovers() {
                let mode =
                    std::fs::symlink_metadata(&f).expect("stat").permissions().mode() & 0o7777;
                assert_eq!(mode & 0o027, 0, "{} has mode {mode:04o}", f.display());
            }
            let root_mode = std::fs::metadata(run.root()).expect("root").permissions().mode();
            assert_eq!(root_mode & 0o077, 0, "run root mode {root_mode:o}");
        }
        run.remove_leftovers();
        assert!(run.leftovers().is_empty(), "left behind: {:?}", run.leftovers());
    }
}
