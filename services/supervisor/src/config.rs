//! The runtime configuration (`config/runtime.toml`): binaries, mission files, clock, liveness,
//! restart policy and recording. Every key has a default, so an empty file is valid; unknown
//! keys are an error naming the file.
//!
//! | key | default | meaning |
//! | --- | --- | --- |
//! | `binaries.dir` | directory of `uuv-supervisor` | where the service binaries are |
//! | `binaries.sonar` / `dynamics` / `inference` / `control` | `uuv-<role>` | file names |
//! | `binaries.build_with_cargo` | `true` | under `cargo run`, build the service binaries first |
//! | `mission.scenario` | `scenarios/static-1.toml` | scenario file |
//! | `mission.model` | `models/default.safetensors` | CNN model |
//! | `mission.vehicle` | `config/vehicles/npsauv.toml` | vehicle parameters |
//! | `mission.control` | `config/control.toml` | controller gains |
//! | `mission.policy` | `cnn` | `uuv-inference --policy` value (`cnn`, `straight`, `gap`, `vfh`, `apf`) |
//! | `mission.policy_params` | none | parameter file of `vfh` / `apf` (`uuv-inference --policy-params`, e.g. `config/policies/vfh.toml`); none: built-in |
//! | `mission.sonar_seed` | `1` | seed of the sonar noise |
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
//! | `recording.enabled` | `true` | write the MCAP recording |
//! | `recording.queue_capacity` | `65536` | messages buffered for the recorder thread |

use std::path::{Path, PathBuf};

use serde::Deserialize;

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
    /// Model file.
    pub model: PathBuf,
    /// Vehicle parameters.
    pub vehicle: PathBuf,
    /// Controller configuration.
    pub control: PathBuf,
    /// Policy of `uuv-inference` (`cnn` or a classical policy name).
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
            model: "models/default.safetensors".into(),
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
    /// Messages buffered between the cycle thread and the recorder thread.
    pub queue_capacity: usize,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self { enabled: true, queue_capacity: 65536 }
    }
}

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
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Value {
                    path: origin.to_string(),
                    field,
                    detail: format!("must be a positive number, got {v}"),
                })
            }
        };
        positive("clock.time_scale", self.clock.time_scale)?;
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
        if self.recording.queue_capacity == 0 {
            return Err(ConfigError::Value {
                path: origin.to_string(),
                field: "recording.queue_capacity",
                detail: "must be at least 1".into(),
            });
        }
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_parses() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/runtime.toml");
        let cfg = RuntimeConfig::load(Path::new(path)).expect("config/runtime.toml");
        assert_eq!(cfg.restart.policy, RestartPolicy::OnFailure);
        assert!(cfg.clock.time_scale >= 1.0);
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
}
