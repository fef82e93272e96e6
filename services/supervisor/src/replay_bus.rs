//! A replay on the bus: the recording's bus channels (`uuv/clock`, `uuv/vehicle_state`,
//! `uuv/sonar_frame`, `uuv/guidance`, `uuv/actuation`, `uuv/world_status`), decoded back into
//! their `repr(C)` messages ([`crate::channels::decode_raw`]) and published on a run of their
//! own, so every reader of a run's bus reads the replay as it read the run: the ROS 2 bridge's
//! publisher (`uuv-ros2 --mode publish`, the same binary and arguments as in a run, started
//! by [`crate::ros2::Publisher`]) and a Python subscriber (`docs/integration.md`, "Python on
//! the bus", with the run's `UUV_RUN_ID` and `UUV_IPC_ROOT` that the replay prints).
//!
//! The replay is that run's supervisor: its node is [`ipc::SUPERVISOR_NODE`], the run's root
//! is under the configuration's `ipc.root_base` with the same checks as a run's
//! ([`RunIpc::secure_root`]), and its files are removed at the end. Nothing of the cycle
//! runs: no service is started, no deadline is kept; the messages go out in the recording's
//! order at its pace, and a stop tick ends it (the recording's own, held back to the end, or
//! one sent then).

use std::path::Path;
use std::time::Duration;

use shared_types::ipc::{self, IpcError, Open, Outbox, RunIpc, Topic, TopicServices};
use shared_types::{Actuation, ClockTick, Guidance, SonarFrame, VehicleState, WorldStatus};

use crate::config::RuntimeConfig;
use crate::recorder::Msg;

/// The recording's channels a replay puts on the bus: the first six raw channels of
/// [`crate::recorder::TOPICS`] (clock, state, frame, guidance, actuation, world status); the
/// health reports, the tracks and the Foxglove channels are not replayed there.
pub const REPLAYED_TOPICS: &[&str] = crate::recorder::TOPICS.as_slice().split_at(6).0;

/// Failure of the replay's bus or of the bridge it started.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The run's iceoryx2 setup or a publish failed.
    #[error("the replay's bus: {0}")]
    Ipc(#[from] IpcError),
    /// The ROS 2 bridge could not be started.
    #[error("the ROS 2 bridge: {0}")]
    Bridge(String),
}

/// What the bus side of a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BusReport {
    /// Messages published on the bus.
    pub published: u64,
    /// The ROS 2 publisher's exit status when it failed (`None`: clean, or not started).
    pub ros2_failure: Option<String>,
}

/// The topic services of the bus (kept alive while the ports on them are).
type Services = (
    TopicServices<ClockTick>,
    TopicServices<VehicleState>,
    TopicServices<SonarFrame>,
    TopicServices<Guidance>,
    TopicServices<Actuation>,
    TopicServices<WorldStatus>,
);

struct Ports {
    clock: Outbox<ClockTick>,
    state: Outbox<VehicleState>,
    frame: Outbox<SonarFrame>,
    guidance: Outbox<Guidance>,
    actuation: Outbox<Actuation>,
    world: Outbox<WorldStatus>,
    // after the outboxes: the services outlive the ports on them
    _services: Services,
    _node: iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
}

/// The bus of one replay, and the ROS 2 bridge reading it when asked for.
pub struct ReplayBus {
    ports: Option<Ports>,
    ros2: Option<crate::ros2::Publisher>,
    published: u64,
    stop: Option<ClockTick>,
    run: RunIpc,
}

impl ReplayBus {
    /// Creates the replay's run (`<stamp>-<pid>` under the configuration's root base,
    /// checked and cleaned as a run's) and its topics; with `ros2`, starts the ROS 2 bridge's
    /// publisher with the configuration's `[ros2]` settings, its log in `log_dir/ros2.log`.
    pub fn open(cfg: &RuntimeConfig, ros2: bool, log_dir: &Path) -> Result<Self, BusError> {
        let base = cfg.ipc.root_base.clone().unwrap_or_else(ipc::default_root_base);
        // A run's id (`<stamp>-<pid>`): the iceoryx2 socket paths, which hold it twice, stay
        // within the 108 bytes of a Unix socket address, and a crashed replay's files are
        // removed by the next run as a crashed run's are (its pid gone).
        let id = format!("{}-{}", crate::runner::utc_stamp(), std::process::id());
        let run = RunIpc::with_root_base(&id, &base)?;
        run.secure_root(Some(&base))?;
        for skipped in run.remove_leftovers().skipped {
            tracing::warn!(%skipped, "replay start-up cleanup left alone");
        }
        run.secure_root(None)?;
        let node = run.node(ipc::SUPERVISOR_NODE, true)?;
        let create = || Open::Create { deadline: None };
        let clock = TopicServices::<ClockTick>::open(&node, Topic::Clock, create())?;
        let vs = TopicServices::<VehicleState>::open(&node, Topic::VehicleState, create())?;
        let sonar = TopicServices::<SonarFrame>::open(&node, Topic::SonarFrame, create())?;
        let guid = TopicServices::<Guidance>::open(&node, Topic::Guidance, create())?;
        let act = TopicServices::<Actuation>::open(&node, Topic::Actuation, create())?;
        let world = TopicServices::<WorldStatus>::open(&node, Topic::WorldStatus, create())?;
        let ports = Ports {
            clock: clock.outbox()?,
            state: vs.outbox()?,
            frame: sonar.outbox()?,
            guidance: guid.outbox()?,
            actuation: act.outbox()?,
            world: world.outbox()?,
            _services: (clock, vs, sonar, guid, act, world),
            _node: node,
        };
        let mut bus = Self { ports: Some(ports), ros2: None, published: 0, stop: None, run };
        if ros2 {
            std::fs::create_dir_all(log_dir)
                .map_err(|e| BusError::Bridge(format!("{}: {e}", log_dir.display())))?;
            let env: Vec<(String, String)> =
                bus.env_vars().into_iter().map(|(k, v)| (k.to_string(), v)).collect();
            let bin_dir = crate::config::binary_dir(cfg);
            let p = crate::ros2::Publisher::start(cfg, &bin_dir, log_dir, &env)
                .map_err(|e| BusError::Bridge(e.to_string()))?;
            bus.ros2 = Some(p);
        }
        Ok(bus)
    }

    /// The environment a process needs to join the replay's run (`UUV_RUN_ID`,
    /// `UUV_IPC_ROOT`).
    pub fn env_vars(&self) -> [(&'static str, String); 2] {
        self.run.env_vars()
    }

    /// The replay's run line, in the form of a run's first line (`run <id> ... ipc root
    /// <root> prefix <prefix>`), which `uuv_bus.parse_run_line` reads.
    pub fn run_line(&self, recording: &Path) -> String {
        format!(
            "run {} replay of {} ipc root {} prefix {}",
            self.run.run_id(),
            recording.display(),
            self.run.root().display(),
            self.run.prefix()
        )
    }

    /// Publishes one message of the recording (the channels without a bus message, the
    /// health reports and the Foxglove channels, are not published here).
    pub fn publish(&mut self, m: &Msg) -> Result<(), BusError> {
        let Some(p) = self.ports.as_mut() else { return Ok(()) };
        match *m {
            // The stop tick is held back to the end: what the recording holds after it (the
            // last control ticks' states, in flight when the mission ended) goes out first,
            // as readers stop on it.
            Msg::Clock(t) if t.stop != 0 => {
                self.stop = Some(t);
                return Ok(());
            }
            Msg::Clock(t) => p.clock.publish(t)?,
            Msg::State(s) => p.state.publish(s)?,
            Msg::Sonar(f) => p.frame.publish(f)?,
            Msg::Guidance(g) => p.guidance.publish(g)?,
            Msg::Actuation(a) => p.actuation.publish(a)?,
            Msg::World(w) => p.world.publish(w)?,
            Msg::Health(_) => return Ok(()),
        }
        self.published += 1;
        Ok(())
    }

    /// Ends the replay: the recording's stop tick (or, if it has none, one for `last_cycle`,
    /// the last cycle it ticked), the bridge given `grace` to stop on it, the run's files
    /// removed.
    pub fn finish(mut self, last_cycle: u64, grace: Duration) -> Result<BusReport, BusError> {
        let stop = self.stop.take();
        if let Some(p) = self.ports.as_mut() {
            let t = stop.unwrap_or(ClockTick {
                cycle: last_cycle,
                sim_time_s: ipc::decision_time_s(last_cycle),
                stop: 1,
                ..Default::default()
            });
            p.clock.publish(t)?;
            self.published += u64::from(stop.is_some());
        }
        let ros2_failure = self.ros2.as_mut().and_then(|r| r.stop(grace));
        self.close();
        Ok(BusReport { published: self.published, ros2_failure })
    }

    fn close(&mut self) {
        self.ports = None;
        let removal = self.run.remove_leftovers();
        for skipped in removal.skipped {
            tracing::warn!(%skipped, "replay cleanup left alone");
        }
    }
}

impl std::fmt::Debug for ReplayBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReplayBus")
            .field("run", &self.run.run_id())
            .field("ros2", &self.ros2.is_some())
            .field("published", &self.published)
            .finish_non_exhaustive()
    }
}

impl Drop for ReplayBus {
    fn drop(&mut self) {
        if self.ports.is_some() {
            self.ros2 = None; // killed by its own Drop
            self.close();
        }
    }
}
