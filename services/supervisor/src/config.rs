//! The runtime configuration (`config/runtime.toml`): binaries, mission files, clock, liveness,
//! restart policy and recording. Every key has a default, so an empty file is valid; unknown
//! keys are an error naming the file.
//!
//! | key | default | meaning |
//! | --- | --- | --- |
//! | `binaries.dir` | directory of `uuv-supervisor` | where the service binaries are |
//! | `binaries.sonar` / `dynamics` / `inference` / `control` / `tracker` | `uuv-<role>` | file names |
//! | `binaries.build_with_cargo` | `true` | under `cargo run`, build the service binaries first |
//! | `mission.scenario` | `scenarios/static-1.toml` | scenario file |
//! | `mission.model` | the policy's own model: `models/default.safetensors` for `cnn`, `models/drl.safetensors` for `drl` (`uuv_inference::default_model_path`) | model file of `cnn` / `drl` |
//! | `mission.vehicle` | `config/vehicles/npsauv.toml` | vehicle parameters |
//! | `mission.control` | `config/control.toml` | controller gains |
//! | `mission.policy` | `cnn` | `uuv-inference --policy` value (`cnn`, `drl`, `straight`, `gap`, `vfh`, `apf`) |
//! | `mission.policy_params` | none | parameter file of `vfh` / `apf` (`uuv-inference --policy-params`, e.g. `config/policies/vfh.toml`); none: built-in |
//! | `mission.sonar_seed` | `1` | seed of the sonar noise |
//! | `mission.tracker` | none | `uuv-tracker`'s configuration (e.g. `services/tracker/robust.toml`); none: built-in (= `services/tracker/tracker.toml`) |
//! | `mission.runs_dir` | `runs` | parent of the per-run folders |
//! | `clock.mode` | `realtime` | `realtime` or `lockstep` |
//! | `clock.time_scale` | `1.0` | simulated seconds per wall second (realtime) |
//! | `clock.cycle_budget_s` | `1.0` | simulated seconds the guidance may take (wall = budget / scale) |
//! | `liveness.heartbeat_interval_s` | `0.1` | health report period of the services |
//! | `liveness.liveness_timeout_s` | `2.0` | no report that long after "ready": hung, killed |
//! | `liveness.ready_timeout_s` | `60.0` | a start (model load) may take that long |
//! | `liveness.supervisor_timeout_s` | `3.0` | clock silence before a service checks for its supervisor |
//! | `liveness.stop_timeout_s` | `3.0` | grace period for children after the stop tick |
//! | `liveness.monitor_interval_s` | `0.05` | period of the supervisor's process checks |
//! | `restart.policy` | `on-failure` | `never`, `on-failure` or `always` |
//! | `restart.max_restarts` | `5` | restarts of one child allowed within `window_s` |
//! | `restart.window_s` | `60.0` | sliding window for `max_restarts` |
//! | `restart.backoff_initial_s` | `0.1` | delay before the first restart, doubled per restart |
//! | `restart.backoff_max_s` | `2.0` | cap of the delay |
//! | `recording.enabled` | `true` | write the MCAP recording (raw `uuv/...` and Foxglove channels: docs/live.md) |
//! | `recording.queue_capacity` | `65536` | messages buffered for the recorder thread (with `--live`, the live view's thread gets queues of its own of this size) |
//! | `ipc.root_base` | `$RUNTIME_DIRECTORY`, else `$XDG_RUNTIME_DIR/uuv`, else `/tmp/uuv-iox2-<uid>` | parent of the runs' iceoryx2 roots, an absolute path only its owner can write (created 0700; a link, a foreign or a group- or world-writable base is refused); leftovers of crashed earlier runs there are removed at start, never through a link |
//! | `faults.inject` | `[]` | faults to inject, `[[faults.inject]]` tables (below) |
//! | `realtime.enabled` | `false` | `SCHED_FIFO` priorities, locked memory, pinning for the supervisor and the five services (`--realtime`) |
//! | `realtime.priority` | `40` | the supervisor's `SCHED_FIFO` priority (6..=99); dynamics, sonar, inference, control, tracker one lower each |
//! | `realtime.lock_memory` | `true` | `mlockall` in every process of the set |
//! | `realtime.cpus` | `[]` | CPUs every process of the set is pinned to; empty: any |
//! | `binaries.mavlink` | `uuv-mavlink` | the MAVLink bridge's file name |
//! | `mavlink.enabled` | `false` | an autopilot over MAVLink is the vehicle: `uuv-mavlink` runs in the dynamics slot (real-time clock only; docs/integration.md, "MAVLink bridge") |
//! | `mavlink.connect` | `udpin:127.0.0.1:14550` | the autopilot: `udpin:HOST:PORT` (listen) or `udpout:HOST:PORT` (send to) |
//! | `mavlink.heartbeat_timeout_s` | `2.0` | no vehicle HEARTBEAT that long (wall seconds): the link is lost, the vehicle told to hold, the mission aborted |
//! | `mavlink.connect_timeout_s` | `30.0` | time to find, arm and switch the vehicle to GUIDED and get a first fix (below `liveness.ready_timeout_s`) |
//! | `mavlink.setpoint_period_s` | `0.5` | the current setpoint is resent this often (wall seconds; ArduSub drops a velocity target after 3 s) |
//! | `mavlink.position` | `local-ned` | `local-ned` (`LOCAL_POSITION_NED`) or `global-int` (`GLOBAL_POSITION_INT`) |
//! | `mavlink.arm` | `true` | arm and set GUIDED at start; `false`: the vehicle must already be armed and in GUIDED |
//! | `mavlink.system_id` | `255` | the bridge's MAVLink system id (ArduSub's `SYSID_MYGCS`) |
//! | `binaries.ros2` | `uuv-ros2` | the ROS 2 bridge's file name |
//! | `ros2.enabled` | `false` | the ROS 2 bridge: `uuv-ros2 --mode publish` reads the bus and publishes sonar, odometry and commands on DDS (docs/integration.md, "ROS 2 bridge") |
//! | `ros2.domain_id` | `0` | the DDS domain (`ROS_DOMAIN_ID`), 0..=232 |
//! | `ros2.input` | `[]` | sources taken from ROS 2 instead of the simulator: `"odom"` (the vehicle state: `uuv-ros2 --mode odom` in the dynamics slot) and/or `"scan"` (the sonar: `uuv-ros2 --mode scan` in the sonar slot); real-time clock only |
//! | `ros2.scan_topic` / `odom_topic` / `cmd_topic` | `/uuv/sonar/scan`, `/uuv/odom`, `/uuv/cmd_vel` | the published topics |
//! | `ros2.odom_in_topic` / `scan_in_topic` | `/uuv/vehicle/odom`, `/uuv/vehicle/sonar/scan` | the topics read with `input` |
//! | `ros2.world_frame` / `base_frame` / `sonar_frame` | `odom`, `base_link`, `sonar` | frame ids of the published messages |
//! | `ros2.stamp` | `wall` | header stamps: `wall` (the wall clock when published) or `sim` (the run's simulated time) |
//! | `ros2.input_timeout_s` | `2.0` | no valid input message that long (wall seconds): the input is lost, the mission aborted |
//! | `ros2.connect_timeout_s` | `30.0` | time for the first valid input message (below `liveness.ready_timeout_s`) |
//! | `ros2.anchor` | `true` | the first odometry fix is the scenario's start (a translation); `false`: the odometry frame is the map |
//!
//! The live view has no key: it is asked for per run on the command line (`uuv-supervisor run
//! --live [ADDR] [--live-wait SECS]`, `uuv-supervisor replay RUN.mcap [--live ADDR] [--speed X]`;
//! docs/live.md), and serves what the recording carries.
//!
//! A `[[faults.inject]]` table: `role` (`sonar`, `dynamics`, `tracker`, `inference`,
//! `control`, `recorder`), `kind` (`exit`, `panic`, `abort`, `hang`, `stall`, `slow`,
//! `corrupt`, `stale-frame`, `repeat-frame` (the last three sonar only), `drop`, `duplicate`,
//! `delay` (messages on an input of the role), `disk-full` (recorder only; the recorder also
//! takes `panic`)), `at_cycle`, and per kind `stall_s` (stall), `delay_ms` and `cycles`
//! (slow), `values` (corrupt: `nan`, `inf`, `-inf`, `negative`, `over-range`, `zero`), `topic`
//! (drop, duplicate, delay: `vehicle-state`, `sonar-frame`, `guidance`, `actuation`),
//! `after_bytes` (disk-full; `at_cycle` optional). Each fault goes to its role's first start,
//! and to a restart of the role only when due after the cycle the restart resumes in.
//! What each does and how the runtime reacts: `docs/faults.md`.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use shared_types::ProcessRole;
use shared_types::ipc::{self, Fault, FaultKind};

/// Default location of the runtime configuration, relative to the repository root.
pub const DEFAULT_RUNTIME_PATH: &str = "config/runtime.toml";

/// Failure to load the runtime configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read runtime config {path}: {source}")]
    Read {
        /// File.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
    /// The TOML is malformed or has unknown keys.
    #[error("invalid runtime config {path}: {detail}")]
    Parse {
        /// File.
        path: String,
        /// Parser message (names the key).
        detail: String,
    },
    /// A value is out of range.
    #[error("invalid runtime config {path}: {field} {detail}")]
    Value {
        /// File.
        path: String,
        /// Key.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// The whole runtime configuration.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Service binaries.
    pub binaries: Binaries,
    /// Mission files.
    pub mission: MissionFiles,
    /// Cycle clock.
    pub clock: ClockConfig,
    /// Liveness and timeouts.
    pub liveness: LivenessConfig,
    /// Restart policy.
    pub restart: RestartConfig,
    /// MCAP recording.
    pub recording: RecordingConfig,
    /// iceoryx2 files.
    pub ipc: IpcConfig,
    /// Fault injection (none by default).
    pub faults: FaultsConfig,
    /// Real-time scheduling of the per-cycle processes (off by default).
    pub realtime: RealtimeConfig,
    /// The MAVLink bridge (off by default).
    pub mavlink: MavlinkConfig,
    /// The ROS 2 bridge (off by default).
    pub ros2: Ros2Config,
}

/// The ROS 2 bridge (`uuv-ros2`): when enabled, a bus reader publishes the sonar, the
/// vehicle state and the commands on DDS; with `input`, ROS 2 topics take the dynamics and/or
/// the sonar slot of the child table (docs/integration.md, "ROS 2 bridge").
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Run the bridge.
    pub enabled: bool,
    /// DDS domain (ROS_DOMAIN_ID).
    pub domain_id: u16,
    /// Sources taken from ROS 2: `odom`, `scan`.
    pub input: Vec<String>,
    /// Published LaserScan topic.
    pub scan_topic: String,
    /// Published Odometry topic.
    pub odom_topic: String,
    /// Published Twist topic.
    pub cmd_topic: String,
    /// Odometry topic read with `input = ["odom"]`.
    pub odom_in_topic: String,
    /// LaserScan topic read with `input = ["scan"]`.
    pub scan_in_topic: String,
    /// Frame of the published odometry's pose.
    pub world_frame: String,
    /// The body frame.
    pub base_frame: String,
    /// The sonar frame.
    pub sonar_frame: String,
    /// `wall` or `sim`.
    pub stamp: String,
    /// Input silence that loses it, wall seconds.
    pub input_timeout_s: f64,
    /// Time for the first valid input message, seconds.
    pub connect_timeout_s: f64,
    /// Anchor the first odometry fix on the scenario's start.
    pub anchor: bool,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            enabled: false,
            domain_id: 0,
            input: Vec::new(),
            scan_topic: "/uuv/sonar/scan".into(),
            odom_topic: "/uuv/odom".into(),
            cmd_topic: "/uuv/cmd_vel".into(),
            odom_in_topic: "/uuv/vehicle/odom".into(),
            scan_in_topic: "/uuv/vehicle/sonar/scan".into(),
            world_frame: "odom".into(),
            base_frame: "base_link".into(),
            sonar_frame: "sonar".into(),
            stamp: "wall".into(),
            input_timeout_s: 2.0,
            connect_timeout_s: 30.0,
            anchor: true,
        }
    }
}

impl Ros2Config {
    /// Whether ROS 2 is the source of `what` (`odom` or `scan`).
    pub fn takes(&self, what: &str) -> bool {
        self.enabled && self.input.iter().any(|i| i == what)
    }

    /// The bridge's command-line options in `mode` (`publish`, `odom`, `scan`; after
    /// `--scenario`).
    pub fn args(&self, mode: &str, time_scale: f64) -> Vec<String> {
        let mut a = vec![
            "--mode".to_string(),
            mode.into(),
            "--domain-id".into(),
            self.domain_id.to_string(),
        ];
        match mode {
            "publish" => {
                for (k, v) in [
                    ("--scan-topic", &self.scan_topic),
                    ("--odom-topic", &self.odom_topic),
                    ("--cmd-topic", &self.cmd_topic),
                    ("--world-frame", &self.world_frame),
                    ("--base-frame", &self.base_frame),
                    ("--sonar-frame", &self.sonar_frame),
                    ("--stamp", &self.stamp),
                ] {
                    a.extend([k.to_string(), v.clone()]);
                }
            }
            _ => {
                let topic = if mode == "odom" { &self.odom_in_topic } else { &self.scan_in_topic };
                let flag = if mode == "odom" { "--odom-in-topic" } else { "--scan-in-topic" };
                a.extend([
                    flag.to_string(),
                    topic.clone(),
                    "--time-scale".into(),
                    time_scale.to_string(),
                    "--input-timeout-s".into(),
                    self.input_timeout_s.to_string(),
                    "--connect-timeout-s".into(),
                    self.connect_timeout_s.to_string(),
                ]);
                if !self.anchor {
                    a.push("--no-anchor".into());
                }
            }
        }
        a
    }
}

/// The MAVLink bridge (`uuv-mavlink`): when enabled, an autopilot over MAVLink is the
/// vehicle, and the bridge takes the dynamics slot of the child table (docs/integration.md).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// Run the bridge instead of the simulated dynamics.
    pub enabled: bool,
    /// `udpin:HOST:PORT` or `udpout:HOST:PORT`.
    pub connect: String,
    /// Heartbeat silence that loses the link, wall seconds.
    pub heartbeat_timeout_s: f64,
    /// Time to connect, arm, set GUIDED and get a first fix, seconds.
    pub connect_timeout_s: f64,
    /// Period of the setpoint's resend, wall seconds.
    pub setpoint_period_s: f64,
    /// `local-ned` or `global-int`.
    pub position: String,
    /// Arm and set GUIDED at start.
    pub arm: bool,
    /// The bridge's MAVLink system id.
    pub system_id: u8,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            connect: "udpin:127.0.0.1:14550".into(),
            heartbeat_timeout_s: 2.0,
            connect_timeout_s: 30.0,
            setpoint_period_s: 0.5,
            position: "local-ned".into(),
            arm: true,
            system_id: 255,
        }
    }
}

impl MavlinkConfig {
    /// The bridge's command-line options (after `--scenario`).
    pub fn args(&self, time_scale: f64) -> Vec<String> {
        let mut a = vec![
            "--connect".to_string(),
            self.connect.clone(),
            "--time-scale".into(),
            time_scale.to_string(),
            "--heartbeat-timeout-s".into(),
            self.heartbeat_timeout_s.to_string(),
            "--connect-timeout-s".into(),
            self.connect_timeout_s.to_string(),
            "--setpoint-period-s".into(),
            self.setpoint_period_s.to_string(),
            "--position".into(),
            self.position.clone(),
            "--system-id".into(),
            self.system_id.to_string(),
        ];
        if !self.arm {
            a.push("--no-arm".into());
        }
        a
    }
}

/// Where the service binaries are.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Binaries {
    /// Directory; `None`: the directory of the running `uuv-supervisor`.
    pub dir: Option<PathBuf>,
    /// Sonar binary name.
    pub sonar: String,
    /// Dynamics binary name.
    pub dynamics: String,
    /// Inference binary name.
    pub inference: String,
    /// Control binary name.
    pub control: String,
    /// Tracker binary name.
    pub tracker: String,
    /// MAVLink bridge binary name (run in the dynamics slot when `[mavlink]` is enabled).
    pub mavlink: String,
    /// ROS 2 bridge binary name (`[ros2]`).
    pub ros2: String,
    /// When started by `cargo run`, build the service binaries (same profile) first.
    pub build_with_cargo: bool,
}

impl Default for Binaries {
    fn default() -> Self {
        Self {
            dir: None,
            sonar: "uuv-sonar".into(),
            dynamics: "uuv-dynamics".into(),
            inference: "uuv-inference".into(),
            control: "uuv-control".into(),
            tracker: "uuv-tracker".into(),
            mavlink: "uuv-mavlink".into(),
            ros2: "uuv-ros2".into(),
            build_with_cargo: true,
        }
    }
}

/// Mission inputs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionFiles {
    /// Scenario file.
    pub scenario: PathBuf,
    /// Model file; `None`: the policy's own ([`MissionFiles::model_path`]).
    pub model: Option<PathBuf>,
    /// Vehicle parameters.
    pub vehicle: PathBuf,
    /// Controller configuration.
    pub control: PathBuf,
    /// Policy of `uuv-inference` (`cnn`, `drl` or a classical policy name).
    pub policy: String,
    /// Parameter file of a classical planner (`vfh`, `apf`); `None`: its built-in parameters.
    pub policy_params: Option<PathBuf>,
    /// Seed of the sonar noise.
    pub sonar_seed: u64,
    /// Configuration of `uuv-tracker` (keys of `uuv_tracker::TrackerConfig`); `None`: its
    /// built-in defaults (= `services/tracker/tracker.toml`).
    pub tracker: Option<PathBuf>,
    /// Parent directory of run folders.
    pub runs_dir: PathBuf,
}

impl Default for MissionFiles {
    fn default() -> Self {
        Self {
            scenario: "scenarios/static-1.toml".into(),
            model: None,
            vehicle: "config/vehicles/npsauv.toml".into(),
            control: "config/control.toml".into(),
            policy: "cnn".into(),
            policy_params: None,
            sonar_seed: 1,
            tracker: None,
            runs_dir: "runs".into(),
        }
    }
}

impl MissionFiles {
    /// The model file `uuv-inference` loads: `model`, else the policy's own
    /// ([`uuv_inference::default_model_path`]: `cnn` -> `models/default.safetensors`, `drl` ->
    /// `models/drl.safetensors`); `None` for a policy without a model (the classical ones).
    pub fn model_path(&self) -> Option<PathBuf> {
        uuv_inference::default_model_path(&self.policy)
            .map(|d| self.model.clone().unwrap_or_else(|| d.into()))
    }
}

/// How the clock runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockModeConfig {
    /// 1 Hz, scaled by `time_scale`.
    Realtime,
    /// Each cycle starts when the previous one completed.
    Lockstep,
}

/// Clock settings.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClockConfig {
    /// Mode.
    pub mode: ClockModeConfig,
    /// Simulated seconds per wall second in realtime mode.
    pub time_scale: f64,
    /// Guidance budget per cycle, simulated seconds.
    pub cycle_budget_s: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self { mode: ClockModeConfig::Realtime, time_scale: 1.0, cycle_budget_s: 1.0 }
    }
}

/// Liveness settings.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LivenessConfig {
    /// Health report period of the services, seconds.
    pub heartbeat_interval_s: f64,
    /// Silence after "ready" that marks a child hung, seconds.
    pub liveness_timeout_s: f64,
    /// Time a child may take to become ready, seconds.
    pub ready_timeout_s: f64,
    /// Clock silence before a service checks whether its supervisor is alive, seconds.
    pub supervisor_timeout_s: f64,
    /// Grace period after the stop tick, seconds.
    pub stop_timeout_s: f64,
    /// Period of the supervisor's process checks, seconds.
    pub monitor_interval_s: f64,
}

impl Default for LivenessConfig {
    fn default() -> Self {
        Self {
            heartbeat_interval_s: 0.1,
            liveness_timeout_s: 2.0,
            ready_timeout_s: 60.0,
            supervisor_timeout_s: 3.0,
            stop_timeout_s: 3.0,
            monitor_interval_s: 0.05,
        }
    }
}

/// When a failed child is restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: a failed child aborts the mission.
    Never,
    /// After a crash, a kill or a hang (not after a clean exit).
    OnFailure,
    /// After any exit.
    Always,
}

/// Restart settings.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartConfig {
    /// Policy.
    pub policy: RestartPolicy,
    /// Restarts of one child allowed within `window_s`.
    pub max_restarts: u32,
    /// Window, seconds.
    pub window_s: f64,
    /// First backoff, seconds.
    pub backoff_initial_s: f64,
    /// Backoff cap, seconds.
    pub backoff_max_s: f64,
}

impl Default for RestartConfig {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::OnFailure,
            max_restarts: 5,
            window_s: 60.0,
            backoff_initial_s: 0.1,
            backoff_max_s: 2.0,
        }
    }
}

/// Recording settings.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordingConfig {
    /// Write the MCAP recording.
    pub enabled: bool,
    /// Messages buffered between the cycle thread and the recorder thread (and, with the
    /// live view, between the cycle thread and the live view's thread: queues of its own).
    pub queue_capacity: usize,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self { enabled: true, queue_capacity: 65536 }
    }
}

/// Where the runs' iceoryx2 files go.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Parent of every run's iceoryx2 root (`<root_base>/<run id>`); at start the supervisor
    /// removes what crashed earlier runs left there. `None`: the per-user default,
    /// [`ipc::default_root_base`].
    pub root_base: Option<PathBuf>,
}

/// Opt-in real-time treatment of the supervisor and the five services (`uuv-supervisor run
/// --realtime` turns it on): `SCHED_FIFO` priorities in pipeline order (the supervisor's
/// clock at `priority`, then dynamics, sonar, inference, control and the tracker one lower
/// each), locked memory and optional CPU pinning. What each process got is read back from the
/// kernel and reported in the summary; a refusal is a warning, never a failure.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Turn it on.
    pub enabled: bool,
    /// `SCHED_FIFO` priority of the supervisor (6..=99); the services follow one lower each.
    pub priority: i32,
    /// Lock every process's memory (`mlockall`).
    pub lock_memory: bool,
    /// CPUs every process of the set is pinned to; empty: any.
    pub cpus: Vec<usize>,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self { enabled: false, priority: 40, lock_memory: true, cpus: Vec::new() }
    }
}

impl RealtimeConfig {
    /// The `SCHED_FIFO` priority of `role` (pipeline order below the supervisor's clock).
    pub fn priority_of(&self, role: ProcessRole) -> i32 {
        let below = match role {
            ProcessRole::Dynamics => 1,
            ProcessRole::Sonar => 2,
            ProcessRole::Inference => 3,
            ProcessRole::Control => 4,
            ProcessRole::Tracker => 5,
            _ => 0,
        };
        self.priority - below
    }
}

/// Fault injection: off unless faults are listed (`[[faults.inject]]`); `uuv-supervisor run
/// --fault ROLE:SPEC` adds more. Each fault goes to its role's first start (and to a restart
/// when due after the cycle it resumes in).
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FaultsConfig {
    /// The faults, in any order.
    pub inject: Vec<FaultInjection>,
}

/// One injected fault, the TOML form of `--fault ROLE:SPEC` (keys: docs/faults.md).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultInjection {
    /// `sonar`, `dynamics`, `tracker`, `inference` or `control`.
    pub role: String,
    /// `exit`, `panic`, `abort`, `hang`, `stall`, `slow`, `corrupt`, `stale-frame`,
    /// `repeat-frame`.
    pub kind: String,
    /// The decision cycle it fires at (required except for `disk-full`).
    #[serde(default)]
    pub at_cycle: Option<u64>,
    /// `stall`: seconds without a response.
    #[serde(default)]
    pub stall_s: Option<f64>,
    /// `slow`: delay per cycle, milliseconds.
    #[serde(default)]
    pub delay_ms: Option<u32>,
    /// `slow`: number of slow cycles.
    #[serde(default)]
    pub cycles: Option<u32>,
    /// `corrupt`: `nan`, `inf`, `-inf`, `negative`, `over-range` or `zero`.
    #[serde(default)]
    pub values: Option<String>,
    /// `drop` / `duplicate` / `delay`: `vehicle-state`, `sonar-frame`, `guidance` or
    /// `actuation` (an input of the role).
    #[serde(default)]
    pub topic: Option<String>,
    /// `disk-full` (recorder): bytes the recording may take.
    #[serde(default)]
    pub after_bytes: Option<u64>,
}

impl FaultInjection {
    /// The `--fault` spec of this entry (`KIND,at_cycle=N[,KEY=VALUE]...`).
    pub fn spec(&self) -> String {
        let mut s = self.kind.clone();
        if let Some(v) = self.at_cycle {
            s += &format!(",at_cycle={v}");
        }
        if let Some(v) = self.stall_s {
            s += &format!(",stall_s={v}");
        }
        if let Some(v) = self.delay_ms {
            s += &format!(",delay_ms={v}");
        }
        if let Some(v) = self.cycles {
            s += &format!(",cycles={v}");
        }
        if let Some(v) = &self.values {
            s += &format!(",values={v}");
        }
        if let Some(v) = &self.topic {
            s += &format!(",topic={v}");
        }
        if let Some(v) = self.after_bytes {
            s += &format!(",after_bytes={v}");
        }
        s
    }
}

/// A `--fault ROLE:SPEC` or `[[faults.inject]]` entry that does not parse.
#[derive(Debug, thiserror::Error)]
pub enum FaultArgError {
    /// No `:` between role and spec.
    #[error("--fault {0:?}: expected ROLE:SPEC (e.g. inference:panic,at_cycle=12)")]
    Shape(String),
    /// The role is not a child role or the recorder.
    #[error(
        "fault {spec:?}: unknown role {role:?} (sonar, dynamics, tracker, inference, control, \
         recorder)"
    )]
    Role {
        /// The whole entry.
        spec: String,
        /// The role given.
        role: String,
    },
    /// The spec does not parse.
    #[error(transparent)]
    Spec(#[from] shared_types::ipc::IpcError),
    /// A fault the role cannot play.
    #[error(transparent)]
    Misfit(#[from] Misfit),
    /// A sonar-frame fault given to another role.
    #[error("fault {spec:?}: {kind} is a sonar fault (role must be sonar, not {role})")]
    SonarOnly {
        /// The whole entry.
        spec: String,
        /// The kind.
        kind: String,
        /// The role given.
        role: String,
    },
}

/// A fault the role cannot play (a message fault on a topic it does not read, a recorder
/// fault given to a service, a service fault given to the recorder).
#[derive(Debug, thiserror::Error)]
#[error("fault {spec:?}: {why}")]
pub struct Misfit {
    /// The whole entry.
    pub spec: String,
    /// Why it does not fit.
    pub why: String,
}

/// The child role of a name (`sonar`, `dynamics`, `tracker`, `inference`, `control`).
pub fn child_role(name: &str) -> Option<ProcessRole> {
    shared_types::ipc::CHILD_ROLES
        .iter()
        .copied()
        .find(|r| shared_types::ipc::role_name(*r) == name)
}

/// Parses a role and a fault spec into what the supervisor hands to the child.
pub fn parse_fault(role: &str, spec: &str) -> Result<(ProcessRole, Fault), FaultArgError> {
    let whole = format!("{role}:{spec}");
    let name = role.trim();
    let r = if name == ipc::role_name(ProcessRole::Recorder) {
        ProcessRole::Recorder
    } else {
        child_role(name)
            .ok_or_else(|| FaultArgError::Role { spec: whole.clone(), role: role.to_string() })?
    };
    let f = Fault::parse(spec)?;
    if f.is_sonar_only() && r != ProcessRole::Sonar {
        let kind = spec.split(',').next().unwrap_or_default().to_string();
        return Err(FaultArgError::SonarOnly { spec: whole, kind, role: role.to_string() });
    }
    let recorder = r == ProcessRole::Recorder;
    let why = match f.kind {
        FaultKind::DiskFull { .. } if !recorder => {
            Some("disk-full is a recorder fault (role must be recorder)".to_string())
        }
        FaultKind::Message { topic, .. } if !ipc::reads_topic(r, topic) => Some(format!(
            "{name} does not read {} (a message fault hits an input of its role)",
            ipc::message_topic_name(topic)
        )),
        FaultKind::DiskFull { .. } | FaultKind::Panic => None,
        _ if recorder => Some("the recorder plays only disk-full and panic".to_string()),
        _ => None,
    };
    match why {
        Some(why) => Err(Misfit { spec: whole, why }.into()),
        None => Ok((r, f)),
    }
}

/// Parses `--fault ROLE:SPEC`.
pub fn parse_fault_arg(arg: &str) -> Result<(ProcessRole, Fault), FaultArgError> {
    let (role, spec) = arg.split_once(':').ok_or_else(|| FaultArgError::Shape(arg.to_string()))?;
    parse_fault(role, spec)
}

/// Largest value of a seconds field (and of `clock.time_scale`): about 31 years.
pub const MAX_SECONDS: f64 = 1e9;
/// Smallest `clock.time_scale` (a decision period then lasts 1e6 wall seconds).
pub const MIN_TIME_SCALE: f64 = 1e-6;

impl RuntimeConfig {
    /// Loads and validates `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: RuntimeConfig = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: origin.to_string(), detail: e.to_string() })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Checks ranges.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        // Every duration becomes a `std::time::Duration` (which panics past ~5.8e11 years),
        // so a huge value is rejected here rather than panicking the supervisor later.
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 && v <= MAX_SECONDS {
                Ok(())
            } else {
                Err(ConfigError::Value {
                    path: origin.to_string(),
                    field,
                    detail: format!(
                        "must be a positive number of at most {MAX_SECONDS:e}, got {v}"
                    ),
                })
            }
        };
        positive("clock.time_scale", self.clock.time_scale)?;
        if self.clock.time_scale < MIN_TIME_SCALE {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "clock.time_scale",
                detail: format!(
                    "must be at least {MIN_TIME_SCALE:e}, got {}",
                    self.clock.time_scale
                ),
            });
        }
        if let Some(base) = &self.ipc.root_base
            && !base.is_absolute()
        {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "ipc.root_base",
                detail: format!("must be an absolute path, got {:?}", base.display().to_string()),
            });
        }
        if !(6..=99).contains(&self.realtime.priority) {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "realtime.priority",
                detail: format!("must be in 6..=99 (SCHED_FIFO), got {}", self.realtime.priority),
            });
        }
        // A CPU this machine lacks is the kernel's to refuse (a warning at start); one beyond
        // any CPU set (CPU_SETSIZE) cannot even be asked for.
        if let Some(c) = self.realtime.cpus.iter().find(|&&c| c >= 1024) {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "realtime.cpus",
                detail: format!("CPU {c} is beyond any CPU set (at most 1023)"),
            });
        }
        positive("clock.cycle_budget_s", self.clock.cycle_budget_s)?;
        positive("liveness.heartbeat_interval_s", self.liveness.heartbeat_interval_s)?;
        positive("liveness.liveness_timeout_s", self.liveness.liveness_timeout_s)?;
        positive("liveness.ready_timeout_s", self.liveness.ready_timeout_s)?;
        positive("liveness.supervisor_timeout_s", self.liveness.supervisor_timeout_s)?;
        positive("liveness.stop_timeout_s", self.liveness.stop_timeout_s)?;
        positive("liveness.monitor_interval_s", self.liveness.monitor_interval_s)?;
        positive("restart.window_s", self.restart.window_s)?;
        positive("restart.backoff_initial_s", self.restart.backoff_initial_s)?;
        positive("restart.backoff_max_s", self.restart.backoff_max_s)?;
        if self.liveness.liveness_timeout_s <= self.liveness.heartbeat_interval_s {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "liveness.liveness_timeout_s",
                detail: "must exceed liveness.heartbeat_interval_s".into(),
            });
        }
        self.injected_faults(origin)?;
        if self.mavlink.enabled {
            positive("mavlink.heartbeat_timeout_s", self.mavlink.heartbeat_timeout_s)?;
            positive("mavlink.connect_timeout_s", self.mavlink.connect_timeout_s)?;
            positive("mavlink.setpoint_period_s", self.mavlink.setpoint_period_s)?;
            let value = |field: &'static str, detail: String| ConfigError::Value {
                path: origin.to_string(),
                field,
                detail,
            };
            if !["local-ned", "global-int"].contains(&self.mavlink.position.as_str()) {
                return Err(value(
                    "mavlink.position",
                    format!("must be local-ned or global-int, got {:?}", self.mavlink.position),
                ));
            }
            if !(self.mavlink.connect.starts_with("udpin:")
                || self.mavlink.connect.starts_with("udpout:"))
            {
                return Err(value(
                    "mavlink.connect",
                    format!(
                        "must be udpin:HOST:PORT or udpout:HOST:PORT, got {:?}",
                        self.mavlink.connect
                    ),
                ));
            }
            if self.mavlink.connect_timeout_s >= self.liveness.ready_timeout_s {
                return Err(value(
                    "mavlink.connect_timeout_s",
                    "must be below liveness.ready_timeout_s (the bridge connects before ready)"
                        .into(),
                ));
            }
            if self.clock.mode == ClockModeConfig::Lockstep {
                return Err(value(
                    "mavlink.enabled",
                    "needs clock.mode = \"realtime\": an outside vehicle cannot wait for a \
                     lockstep clock"
                        .into(),
                ));
            }
        }
        self.validate_ros2(origin)?;
        if self.recording.queue_capacity == 0 {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "recording.queue_capacity",
                detail: "must be at least 1".into(),
            });
        }
        Ok(())
    }

    /// The `[ros2]` section's values.
    fn validate_ros2(&self, origin: &str) -> Result<(), ConfigError> {
        let r = &self.ros2;
        let value = |field: &'static str, detail: String| ConfigError::Value {
            path: origin.to_string(),
            field,
            detail,
        };
        if !r.enabled {
            if !r.input.is_empty() {
                return Err(value("ros2.input", "needs ros2.enabled = true".into()));
            }
            return Ok(());
        }
        if r.domain_id > 232 {
            return Err(value(
                "ros2.domain_id",
                format!("must be in 0..=232 (ROS_DOMAIN_ID), got {}", r.domain_id),
            ));
        }
        for (i, x) in r.input.iter().enumerate() {
            if !["odom", "scan"].contains(&x.as_str()) || r.input[..i].contains(x) {
                return Err(value(
                    "ros2.input",
                    format!(
                        "entries must be \"odom\" and/or \"scan\", each once, got {:?}",
                        r.input
                    ),
                ));
            }
        }
        let topics = [
            ("ros2.scan_topic", &r.scan_topic),
            ("ros2.odom_topic", &r.odom_topic),
            ("ros2.cmd_topic", &r.cmd_topic),
            ("ros2.odom_in_topic", &r.odom_in_topic),
            ("ros2.scan_in_topic", &r.scan_in_topic),
        ];
        for (i, (field, t)) in topics.iter().enumerate() {
            let ok = t.len() > 1
                && t.starts_with('/')
                && !t.ends_with('/')
                && !t.contains("//")
                && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/');
            if !ok {
                return Err(value(
                    field,
                    format!("must be an absolute ROS 2 topic name (/a/b), got {t:?}"),
                ));
            }
            if topics[..i].iter().any(|(_, u)| u == t) {
                return Err(value(field, format!("{t:?} is used by another ros2 topic key")));
            }
        }
        for (field, f) in [
            ("ros2.world_frame", &r.world_frame),
            ("ros2.base_frame", &r.base_frame),
            ("ros2.sonar_frame", &r.sonar_frame),
        ] {
            if f.is_empty() || !f.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
            {
                return Err(value(
                    field,
                    format!("must be a frame id ([A-Za-z0-9_/]+), got {f:?}"),
                ));
            }
        }
        if !["wall", "sim"].contains(&r.stamp.as_str()) {
            return Err(value("ros2.stamp", format!("must be wall or sim, got {:?}", r.stamp)));
        }
        if r.input.is_empty() {
            return Ok(());
        }
        for (field, v) in [
            ("ros2.input_timeout_s", r.input_timeout_s),
            ("ros2.connect_timeout_s", r.connect_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
                return Err(value(field, format!("must be in (0, 3600] seconds, got {v}")));
            }
        }
        if r.connect_timeout_s >= self.liveness.ready_timeout_s {
            return Err(value(
                "ros2.connect_timeout_s",
                "must be below liveness.ready_timeout_s (the bridge waits for its input before ready)"
                    .into(),
            ));
        }
        if self.mavlink.enabled && r.takes("odom") {
            return Err(value(
                "ros2.input",
                "\"odom\" and [mavlink] both want the dynamics slot: enable one of them".into(),
            ));
        }
        if self.clock.mode == ClockModeConfig::Lockstep {
            return Err(value(
                "ros2.input",
                "needs clock.mode = \"realtime\": a ROS 2 vehicle cannot wait for a lockstep clock"
                    .into(),
            ));
        }
        Ok(())
    }

    /// The `[[faults.inject]]` entries as (role, fault); an error names the entry.
    pub fn injected_faults(&self, origin: &str) -> Result<Vec<(ProcessRole, Fault)>, ConfigError> {
        self.faults
            .inject
            .iter()
            .enumerate()
            .map(|(i, f)| {
                parse_fault(&f.role, &f.spec()).map_err(|e| ConfigError::Value {
                    path: origin.to_string(),
                    field: "faults.inject",
                    detail: format!("[{i}]: {e}"),
                })
            })
            .collect()
    }

    /// Wall-clock length of one decision period.
    pub fn period_wall(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(shared_types::DECISION_PERIOD_S / self.clock.time_scale)
    }

    /// Wall-clock guidance budget (lockstep: the budget itself, realtime: scaled).
    pub fn budget_wall(&self, lockstep: bool) -> std::time::Duration {
        let scale = if lockstep { 1.0 } else { self.clock.time_scale };
        std::time::Duration::from_secs_f64(self.clock.cycle_budget_s / scale)
    }
}

/// Where the service binaries are.
pub fn binary_dir(cfg: &RuntimeConfig) -> PathBuf {
    if let Some(d) = &cfg.binaries.dir {
        return d.clone();
    }
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_parses() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/runtime.toml");
        let cfg = RuntimeConfig::load(Path::new(path)).expect("config/runtime.toml");
        assert_eq!(cfg.restart.policy, RestartPolicy::OnFailure);
        assert!(cfg.clock.time_scale >= 1.0);
        assert!(!cfg.mavlink.enabled, "the bridge is off by default");
        assert!(!cfg.ros2.enabled, "the ROS 2 bridge is off by default");
    }

    #[test]
    fn the_ros2_example_parses_and_bad_values_are_named() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/ros2.toml");
        let cfg = RuntimeConfig::load(Path::new(path)).expect("config/ros2.toml");
        assert!(cfg.ros2.enabled && cfg.ros2.input.is_empty());
        let a = cfg.ros2.args("publish", 1.0);
        for (k, v) in [("--mode", "publish"), ("--domain-id", "0"), ("--odom-topic", "/uuv/odom")] {
            let i = a.iter().position(|x| x == k).expect(k);
            assert_eq!(a[i + 1], v);
        }
        let mut on = cfg.clone();
        on.ros2.input = vec!["odom".into()];
        assert!(on.ros2.takes("odom") && !on.ros2.takes("scan"));
        let a = on.ros2.args("odom", 4.0);
        let i = a.iter().position(|x| x == "--odom-in-topic").expect("topic");
        assert_eq!(a[i + 1], "/uuv/vehicle/odom");
        assert!(a.contains(&"4".to_string()));
        let bad = |extra: &str| {
            RuntimeConfig::from_toml_str(&format!("[ros2]\nenabled = true\n{extra}"), "t.toml")
                .expect_err(extra)
                .to_string()
        };
        assert!(bad("domain_id = 233").contains("ros2.domain_id"));
        assert!(bad("input = [\"gps\"]").contains("ros2.input"));
        assert!(bad("input = [\"odom\", \"odom\"]").contains("ros2.input"));
        assert!(bad("odom_topic = \"uuv/odom\"").contains("ros2.odom_topic"));
        assert!(bad("odom_in_topic = \"/uuv/odom\"").contains("ros2.odom_in_topic"));
        assert!(bad("stamp = \"gps\"").contains("ros2.stamp"));
        assert!(bad("sonar_frame = \"\"").contains("ros2.sonar_frame"));
        assert!(bad("input = [\"scan\"]\nconnect_timeout_s = 90.0").contains("ready_timeout_s"));
        assert!(bad("bogus = 1").contains("bogus"));
        let both = RuntimeConfig::from_toml_str(
            "[mavlink]\nenabled = true\n[ros2]\nenabled = true\ninput = [\"odom\"]\n",
            "t.toml",
        )
        .expect_err("both in the dynamics slot");
        assert!(both.to_string().contains("dynamics slot"), "{both}");
        let lockstep = RuntimeConfig::from_toml_str(
            "[clock]\nmode = \"lockstep\"\n[ros2]\nenabled = true\ninput = [\"scan\"]\n",
            "t.toml",
        )
        .expect_err("lockstep");
        assert!(lockstep.to_string().contains("realtime"), "{lockstep}");
        // publishing only reads the bus: lockstep is fine
        RuntimeConfig::from_toml_str("[clock]\nmode = \"lockstep\"\n[ros2]\nenabled = true\n", "t")
            .expect("publisher in lockstep");
        let off = RuntimeConfig::from_toml_str("[ros2]\ninput = [\"odom\"]\n", "t")
            .expect_err("input without enabled");
        assert!(off.to_string().contains("ros2.enabled"), "{off}");
    }

    #[test]
    fn the_mavlink_example_parses_and_bad_values_are_named() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/mavlink.toml");
        let cfg = RuntimeConfig::load(Path::new(path)).expect("config/mavlink.toml");
        assert!(cfg.mavlink.enabled);
        assert_eq!(cfg.mavlink.connect, "udpin:127.0.0.1:14550");
        let a = cfg.mavlink.args(cfg.clock.time_scale);
        for (k, v) in [("--connect", "udpin:127.0.0.1:14550"), ("--heartbeat-timeout-s", "2")] {
            let i = a.iter().position(|x| x == k).expect(k);
            assert_eq!(a[i + 1], v);
        }
        assert!(!a.contains(&"--no-arm".to_string()));
        let bad = |extra: &str| {
            RuntimeConfig::from_toml_str(&format!("[mavlink]\nenabled = true\n{extra}"), "t.toml")
                .expect_err(extra)
                .to_string()
        };
        assert!(bad("heartbeat_timeout_s = 0.0").contains("mavlink.heartbeat_timeout_s"));
        assert!(bad("connect = \"tcp:1.2.3.4:5\"").contains("mavlink.connect"));
        assert!(bad("position = \"gps\"").contains("mavlink.position"));
        assert!(bad("connect_timeout_s = 90.0").contains("ready_timeout_s"));
        assert!(bad("bogus = 1").contains("bogus"));
        let lockstep = RuntimeConfig::from_toml_str(
            "[clock]\nmode = \"lockstep\"\n[mavlink]\nenabled = true\n",
            "t.toml",
        )
        .expect_err("lockstep");
        assert!(lockstep.to_string().contains("realtime"), "{lockstep}");
        // off: nothing of it is checked, lockstep is fine
        RuntimeConfig::from_toml_str(
            "[clock]\nmode = \"lockstep\"\n[mavlink]\nposition = \"x\"\n",
            "t",
        )
        .expect("disabled bridge");
    }

    #[test]
    fn the_model_follows_the_policy_unless_given() {
        let cfg = |text: &str| RuntimeConfig::from_toml_str(text, "rt.toml").unwrap().mission;
        let m = cfg("");
        assert_eq!(m.model, None);
        assert_eq!(m.model_path(), Some(PathBuf::from(uuv_inference::DEFAULT_MODEL_PATH)));
        let m = cfg("[mission]\npolicy = \"drl\"\n");
        assert_eq!(m.model_path(), Some(PathBuf::from("models/drl.safetensors")));
        let m = cfg("[mission]\npolicy = \"drl\"\nmodel = \"models/drl-moving.safetensors\"\n");
        assert_eq!(m.model_path(), Some(PathBuf::from("models/drl-moving.safetensors")));
        // A classical planner loads no model, given or not.
        assert_eq!(cfg("[mission]\npolicy = \"vfh\"\n").model_path(), None);
        // The shipped configuration names no model, so `--policy drl` gets the DQN's.
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/runtime.toml");
        let shipped = RuntimeConfig::load(Path::new(path)).unwrap().mission;
        assert_eq!(shipped.model, None, "config/runtime.toml: leave mission.model to the policy");
    }

    #[test]
    fn empty_file_gives_defaults() {
        let cfg = RuntimeConfig::from_toml_str("", "x").expect("empty");
        assert_eq!(cfg, RuntimeConfig::default());
        assert_eq!(cfg.clock.mode, ClockModeConfig::Realtime);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let e = RuntimeConfig::from_toml_str("[clock]\nspeed = 2\n", "rt.toml").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("rt.toml") && msg.contains("speed"), "{msg}");
        let e =
            RuntimeConfig::from_toml_str("[clock]\ntime_scale = -1.0\n", "rt.toml").unwrap_err();
        assert!(e.to_string().contains("clock.time_scale"), "{e}");
        let e = RuntimeConfig::from_toml_str("[restart]\npolicy = \"sometimes\"\n", "rt.toml")
            .unwrap_err();
        assert!(e.to_string().contains("policy"), "{e}");
    }

    #[test]
    fn realtime_and_ipc_sections_parse_and_bad_values_are_named() {
        let cfg = RuntimeConfig::from_toml_str(
            "[realtime]\nenabled = true\npriority = 50\ncpus = [1]\n[ipc]\nroot_base = \"/srv/uuv\"\n",
            "rt.toml",
        )
        .expect("valid");
        assert!(cfg.realtime.enabled && cfg.realtime.lock_memory);
        assert_eq!(cfg.realtime.cpus, vec![1]);
        let order = [
            ProcessRole::Dynamics,
            ProcessRole::Sonar,
            ProcessRole::Inference,
            ProcessRole::Control,
            ProcessRole::Tracker,
        ]
        .map(|r| cfg.realtime.priority_of(r));
        assert_eq!(order, [49, 48, 47, 46, 45], "pipeline order below the supervisor's 50");
        assert_eq!(cfg.ipc.root_base.as_deref(), Some(Path::new("/srv/uuv")));
        for (text, field) in [
            ("[realtime]\npriority = 3\n", "realtime.priority"),
            ("[realtime]\npriority = 100\n", "realtime.priority"),
            ("[realtime]\ncpus = [4096]\n", "realtime.cpus"),
            ("[ipc]\nroot_base = \"relative/dir\"\n", "ipc.root_base"),
        ] {
            let e = RuntimeConfig::from_toml_str(text, "rt.toml").unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("rt.toml"), "{text}: {e}");
        }
        assert!(RuntimeConfig::from_toml_str("[realtime]\nfifo = 1\n", "rt.toml").is_err());
    }

    #[test]
    fn faults_parse_from_toml_and_bad_entries_are_named() {
        let text = r#"
[[faults.inject]]
role = "inference"
kind = "panic"
at_cycle = 12

[[faults.inject]]
role = "inference"
kind = "slow"
at_cycle = 3
delay_ms = 700
cycles = 2

[[faults.inject]]
role = "sonar"
kind = "corrupt"
at_cycle = 4
values = "-inf"
"#;
        let cfg = RuntimeConfig::from_toml_str(text, "rt.toml").expect("faults");
        let faults = cfg.injected_faults("rt.toml").expect("valid");
        let specs: Vec<String> = faults.iter().map(|(_, f)| f.to_string()).collect();
        assert_eq!(
            specs,
            [
                "panic,at_cycle=12",
                "slow,at_cycle=3,delay_ms=700,cycles=2",
                "corrupt,at_cycle=4,values=-inf"
            ]
        );
        assert_eq!(faults[2].0, ProcessRole::Sonar);
        // Unknown keys, unknown roles, sonar faults elsewhere and bad values are errors that
        // name the file, the entry and the defect.
        for (entry, needle) in [
            ("role = \"sonar\"\nkind = \"exit\"\nat_cycle = 1\ncolour = 2", "colour"),
            ("role = \"radar\"\nkind = \"exit\"\nat_cycle = 1", "radar"),
            ("role = \"control\"\nkind = \"stale-frame\"\nat_cycle = 1", "sonar fault"),
            ("role = \"sonar\"\nkind = \"stall\"\nat_cycle = 1", "stall_s"),
            ("role = \"sonar\"\nkind = \"exit\"", "at_cycle"),
            // a message fault hits an input of its role; recorder faults only the recorder
            (
                "role = \"dynamics\"\nkind = \"drop\"\nat_cycle = 1\ntopic = \"guidance\"",
                "does not read",
            ),
            ("role = \"control\"\nkind = \"delay\"\nat_cycle = 1", "topic"),
            ("role = \"sonar\"\nkind = \"disk-full\"\nafter_bytes = 9", "recorder fault"),
            ("role = \"recorder\"\nkind = \"exit\"\nat_cycle = 1", "only disk-full and panic"),
        ] {
            let e =
                RuntimeConfig::from_toml_str(&format!("[[faults.inject]]\n{entry}\n"), "rt.toml")
                    .expect_err(entry)
                    .to_string();
            assert!(e.contains("rt.toml") && e.contains(needle), "{entry}: {e}");
        }
        assert_eq!(
            parse_fault_arg("tracker:abort,at_cycle=9").expect("arg").1.to_string(),
            "abort,at_cycle=9"
        );
        assert!(parse_fault_arg("tracker").is_err());
        for (arg, role) in [
            ("control:delay,at_cycle=7,topic=guidance", ProcessRole::Control),
            ("inference:drop,at_cycle=2,topic=vehicle-state", ProcessRole::Inference),
            ("recorder:disk-full,after_bytes=4096", ProcessRole::Recorder),
            ("recorder:panic,at_cycle=3", ProcessRole::Recorder),
        ] {
            assert_eq!(parse_fault_arg(arg).expect(arg).0, role, "{arg}");
        }
        let toml =
            "[[faults.inject]]\nrole = \"recorder\"\nkind = \"disk-full\"\nafter_bytes = 64\n";
        let cfg = RuntimeConfig::from_toml_str(toml, "rt.toml").expect("disk-full");
        let f = cfg.injected_faults("rt.toml").expect("valid");
        assert_eq!(f[0].1.to_string(), "disk-full,at_cycle=0,after_bytes=64");
    }
}
