//! One supervised mission: create the run's services, start the children, wait until they are
//! ready, drive the clock, watch the children (exit, iceoryx2 dead node, missing health
//! reports), restart them under the policy, end the mission, stop everything and remove the
//! run's files.
//!
//! The supervisor wakes only on the end-of-cycle (or mission-ending) world status, on health
//! heartbeats (each attached with the liveness timeout as an iceoryx2 deadline) and on its
//! monitor interval; all other topics are drained on those wakes without waking it, so the
//! recorder costs the cycle nothing but a `try_send` per message.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shared_types::ipc::{
    self, CHILD_ROLES, ENV_HEARTBEAT_MS, ENV_SUPERVISOR_TIMEOUT_MS, Inbox, Open, RunIpc, Topic,
    TopicServices, Wake, role_name,
};
use shared_types::{
    Actuation, ClockMode, ClockTick, Guidance, HealthReport, HealthState, ObstacleTracks,
    ProcessRole, SonarFrame, VehicleState, WorldStatus,
};

use crate::config::RuntimeConfig;
use crate::recorder::{Msg, Recorder};
use crate::restart::{Decision, Failure, RestartTracker};
use crate::stats::{Percentiles, Samples};
use crate::trace::{TraceRow, write_trace};

/// Options of one `uuv-supervisor run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The runtime configuration (already merged with command-line overrides).
    pub config: RuntimeConfig,
    /// Lockstep instead of real time.
    pub lockstep: bool,
    /// MCAP file; `None`: `<run dir>/recording.mcap`.
    pub record: Option<PathBuf>,
    /// Run folder; `None`: `<runs_dir>/<UTC timestamp>`.
    pub run_dir: Option<PathBuf>,
    /// Test-only faults handed to a child at its first start (`role`, `spec`).
    pub faults: Vec<(ProcessRole, String)>,
    /// Print progress lines to stdout.
    pub progress: bool,
    /// Build the service binaries with cargo first (when started by `cargo run`).
    pub build: bool,
    /// The services are started by someone else (systemd units): adopt them by their health
    /// reports instead of spawning; a hung one is killed and left to its unit's restart.
    pub external: bool,
}

/// How the mission ended.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub enum Outcome {
    /// The vehicle reached the target.
    Reached,
    /// The hull touched an obstacle.
    Collision,
    /// The vehicle left the map.
    OutOfMap,
    /// The scenario's time limit passed.
    Timeout,
    /// SIGINT / SIGTERM stopped the run.
    Interrupted,
    /// A child failed beyond the restart policy.
    Aborted(String),
}

impl Outcome {
    /// Short name (`reached`, `collision`, ...).
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::Reached => "reached",
            Outcome::Collision => "collision",
            Outcome::OutOfMap => "out-of-map",
            Outcome::Timeout => "timeout",
            Outcome::Interrupted => "interrupted",
            Outcome::Aborted(_) => "aborted",
        }
    }
}

/// Per-stage latency statistics.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StageStats {
    /// Whole cycle, wall clock: clock tick sent -> end-of-cycle status received.
    pub cycle: Percentiles,
    /// Sonar decision step (world status + scan).
    pub sonar: Percentiles,
    /// Policy decision.
    pub inference: Percentiles,
    /// Ten controller updates.
    pub control: Percentiles,
    /// Ten 0.1 s integrations.
    pub dynamics: Percentiles,
    /// Obstacle tracker update (in parallel with inference, off the cycle's critical path).
    pub tracker: Percentiles,
    /// Cycle minus the four critical-path stages' own compute (sonar, inference, control,
    /// dynamics): what the IPC and scheduling cost.
    pub overhead: Percentiles,
}

/// Result of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    /// Outcome.
    pub outcome: Outcome,
    /// Run folder.
    pub run_dir: PathBuf,
    /// Recording (if any).
    pub recording: Option<PathBuf>,
    /// Decision cycles started.
    pub cycles: u64,
    /// Path length over the 10 Hz states, metres.
    pub path_length_m: f64,
    /// Guidance deadline misses (fail-safe commands).
    pub deadline_misses: u64,
    /// Real-time cycles not complete when the next tick was due.
    pub cycle_overruns: u64,
    /// Lockstep cycles replayed by the stall watchdog (not after a restart).
    pub cycle_replays: u64,
    /// Restarts per child role.
    pub restarts: Vec<(String, u32)>,
    /// Latency statistics.
    pub stages: StageStats,
    /// Messages written to the recording.
    pub recorded: u64,
    /// Messages the recorder dropped (queue full).
    pub recorder_dropped: u64,
    /// Simulated time at the end, seconds.
    pub sim_time_s: f64,
    /// Last vehicle state.
    pub final_state: [f64; 6],
    /// Wall-clock duration, seconds.
    pub wall_s: f64,
    /// Files of the run left after cleanup (should be empty).
    pub leftovers: Vec<PathBuf>,
}

/// Failure of the supervisor itself (not of the mission).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// IPC setup failed.
    #[error(transparent)]
    Ipc(#[from] ipc::IpcError),
    /// A file could not be read or written.
    #[error("{path}: {detail}")]
    File {
        /// File.
        path: String,
        /// What went wrong.
        detail: String,
    },
    /// A child binary could not be started.
    #[error("cannot start {role} ({path}): {detail}")]
    Spawn {
        /// Role.
        role: &'static str,
        /// Binary.
        path: String,
        /// OS error.
        detail: String,
    },
    /// Building the service binaries failed.
    #[error("building the service binaries failed: {0}")]
    Build(String),
    /// iceoryx2's WaitSet failed.
    #[error("waitset: {0}")]
    WaitSet(String),
    /// A child failed before it ever reported ready at its first start: a configuration or
    /// input error (bad model, scenario, vehicle or config file), not a transient fault, so
    /// it is not restarted.
    #[error("{role} failed to start ({failure}): {line} (log: {log})")]
    StartUp {
        /// Role.
        role: &'static str,
        /// How it ended (exit code, signal, ready timeout).
        failure: String,
        /// The child's own error line (the last `error:` line of its log), or a note.
        line: String,
        /// The child's log file.
        log: String,
    },
}

/// The last `error: ...` line of a child's log (without the prefix), else its last
/// non-empty line, else a note that the log is empty.
pub fn child_error_line(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    if let Some(l) = lines.iter().rev().find(|l| l.starts_with("error: ")) {
        return l.trim_start_matches("error: ").to_string();
    }
    match lines.last() {
        Some(l) => (*l).to_string(),
        None => "it printed nothing".to_string(),
    }
}

fn file_err(path: &Path, detail: impl std::fmt::Display) -> RunError {
    RunError::File { path: path.display().to_string(), detail: detail.to_string() }
}

/// UTC timestamp `YYYYMMDDTHHMMSSZ` of now (no time-zone database needed).
pub fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let days = (secs / 86400) as i64;
    let rem = secs % 86400;
    // Civil-from-days (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z", rem / 3600, (rem / 60) % 60, rem % 60)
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

fn binary_name(cfg: &RuntimeConfig, role: ProcessRole) -> &str {
    match role {
        ProcessRole::Sonar => &cfg.binaries.sonar,
        ProcessRole::Dynamics => &cfg.binaries.dynamics,
        ProcessRole::Inference => &cfg.binaries.inference,
        ProcessRole::Tracker => &cfg.binaries.tracker,
        _ => &cfg.binaries.control,
    }
}

/// Under `cargo run` (the `CARGO` variable is set), builds the service binaries and
/// `uuv-lab` with the profile of the running supervisor, so one command works on a fresh clone.
pub fn build_services_with_cargo() -> Result<bool, RunError> {
    let Ok(cargo) = std::env::var("CARGO") else {
        return Ok(false);
    };
    let exe = std::env::current_exe().map_err(|e| RunError::Build(e.to_string()))?;
    let release = exe.components().any(|c| c.as_os_str() == "release");
    let mut cmd = Command::new(cargo);
    cmd.arg("build").arg("--bins");
    if release {
        cmd.arg("--release");
    }
    for p in ["uuv-sonar", "uuv-dynamics", "uuv-tracker", "uuv-inference", "uuv-control", "uuv-lab"]
    {
        cmd.arg("-p").arg(p);
    }
    let status = cmd.status().map_err(|e| RunError::Build(e.to_string()))?;
    if !status.success() {
        return Err(RunError::Build(format!("cargo exited with {status}")));
    }
    Ok(true)
}

struct ChildSlot {
    role: ProcessRole,
    child: Option<Child>,
    pid: u32,
    spawned_at: Instant,
    ready: bool,
    last_health: Instant,
    restart_at: Option<Instant>,
    tracker: RestartTracker,
    starts: u32,
    safe_reported: bool,
    /// Reported ready at least once (any start).
    ever_ready: bool,
}

struct Children {
    slots: Vec<ChildSlot>,
    bin_dir: PathBuf,
    log_dir: PathBuf,
    cfg: RuntimeConfig,
    env: Vec<(String, String)>,
    faults: Vec<(ProcessRole, String)>,
    /// A restarted child became ready: the lockstep cycle in flight must be replayed.
    replay_needed: bool,
    /// Services are external (systemd): adopt, do not spawn.
    external: bool,
    progress: bool,
    /// A child failed before its first ready: the run stops with this error (exit 1).
    start_failure: Option<RunError>,
}

fn classify(status: std::process::ExitStatus) -> Failure {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(0), _) => Failure::CleanExit,
        (Some(c), _) => Failure::Crashed(c),
        (None, Some(s)) => Failure::Killed(s),
        (None, None) => Failure::Crashed(-1),
    }
}

impl Children {
    fn args(&self, role: ProcessRole, resume: Option<&VehicleState>, first: bool) -> Vec<String> {
        let m = &self.cfg.mission;
        let s = |p: &Path| p.display().to_string();
        let mut a = vec!["--scenario".to_string(), s(&m.scenario)];
        match role {
            ProcessRole::Sonar => {
                a.extend([
                    "--vehicle".into(),
                    s(&m.vehicle),
                    "--sonar-seed".into(),
                    m.sonar_seed.to_string(),
                ]);
            }
            ProcessRole::Dynamics => {
                a.extend(["--vehicle".into(), s(&m.vehicle)]);
                if let Some(r) = resume {
                    a.extend(["--resume".into(), ipc::encode_resume(r)]);
                }
            }
            ProcessRole::Inference => {
                a.extend(["--model".into(), s(&m.model), "--policy".into(), m.policy.clone()]);
                // The classical policies take cruise speed, hull and turning radius from it.
                a.extend(["--vehicle".into(), s(&m.vehicle)]);
                if let Some(p) = &m.policy_params {
                    a.extend(["--policy-params".into(), s(p)]);
                }
            }
            ProcessRole::Tracker => {
                if let Some(t) = &m.tracker {
                    a.extend(["--config".into(), s(t)]);
                }
            }
            _ => {
                a.extend(["--vehicle".into(), s(&m.vehicle), "--control".into(), s(&m.control)]);
            }
        }
        if first {
            for (r, spec) in &self.faults {
                if *r == role {
                    a.extend(["--fault".into(), spec.clone()]);
                }
            }
        }
        a
    }

    fn spawn(&mut self, i: usize, resume: Option<&VehicleState>) -> Result<(), RunError> {
        if self.external {
            let slot = &mut self.slots[i];
            slot.spawned_at = Instant::now();
            slot.restart_at = None;
            return Ok(());
        }
        let role = self.slots[i].role;
        let first = self.slots[i].starts == 0;
        let path = self.bin_dir.join(binary_name(&self.cfg, role));
        let args = self.args(role, resume, first);
        let log_path = self.log_dir.join(format!("{}.log", role_name(role)));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| file_err(&log_path, e))?;
        let log2 = log.try_clone().map_err(|e| file_err(&log_path, e))?;
        let mut cmd = Command::new(&path);
        cmd.args(&args)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2);
        // Own process group: a terminal's Ctrl-C reaches only the supervisor, which then
        // stops the children in order.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let child = cmd.spawn().map_err(|e| RunError::Spawn {
            role: role_name(role),
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        let now = Instant::now();
        let slot = &mut self.slots[i];
        slot.pid = child.id();
        slot.child = Some(child);
        slot.spawned_at = now;
        slot.last_health = now;
        slot.ready = false;
        slot.restart_at = None;
        slot.starts += 1;
        slot.safe_reported = false;
        tracing::info!(
            role = role_name(role),
            pid = slot.pid,
            start = slot.starts,
            "child started"
        );
        if self.progress {
            println!(
                "started {} pid={}{}",
                role_name(role),
                slot.pid,
                if first { "" } else { " (restart)" }
            );
        }
        Ok(())
    }

    fn all_ready(&self) -> bool {
        self.slots.iter().all(|s| s.ready && (self.external || s.child.is_some()))
    }

    fn on_health(&mut self, rep: &HealthReport, now: Instant) {
        if self.external
            && let Some(slot) =
                self.slots.iter_mut().find(|s| s.role as u32 == rep.role && s.pid != rep.pid)
        {
            // A (re)started external service: adopt its pid.
            tracing::info!(role = role_name(slot.role), pid = rep.pid, "service joined");
            if self.progress {
                println!("joined {} pid={}", role_name(slot.role), rep.pid);
            }
            slot.pid = rep.pid;
            slot.ready = false;
            slot.starts += 1;
        }
        let Some(slot) =
            self.slots.iter_mut().find(|s| s.role as u32 == rep.role && s.pid == rep.pid)
        else {
            return;
        };
        slot.last_health = now;
        if rep.state == HealthState::Ready as u32 && !slot.ready {
            slot.ready = true;
            slot.ever_ready = true;
            tracing::info!(role = role_name(slot.role), pid = slot.pid, "child ready");
            if slot.starts > 1 {
                self.replay_needed = true;
            }
        }
        if rep.state == HealthState::Safe as u32 && !slot.safe_reported {
            slot.safe_reported = true;
            tracing::warn!(role = role_name(slot.role), "child reports its safe state");
        }
    }

    /// Checks every child; returns an abort reason when the policy gives up.
    fn check(&mut self, now: Instant, run: &RunIpc) -> Option<String> {
        let live = Duration::from_secs_f64(self.cfg.liveness.liveness_timeout_s);
        let ready_to = Duration::from_secs_f64(self.cfg.liveness.ready_timeout_s);
        if self.external {
            for slot in &mut self.slots {
                let dead = run
                    .node_liveness(ipc::node_name(slot.role))
                    .is_ok_and(|l| l == ipc::NodeLiveness::Dead);
                let hung = slot.ready && now.duration_since(slot.last_health) > live;
                if slot.pid != 0 && (dead || hung) {
                    tracing::warn!(
                        role = role_name(slot.role),
                        pid = slot.pid,
                        dead,
                        hung,
                        "service lost; its unit restarts it"
                    );
                    if hung {
                        // SAFETY: kill(2) of the pid the service reported; its unit restarts it.
                        unsafe { libc::kill(slot.pid as i32, libc::SIGKILL) };
                    }
                    let _ = run.cleanup_dead_nodes();
                    slot.ready = false;
                    slot.pid = 0;
                }
            }
            return None;
        }
        for slot in &mut self.slots {
            let Some(child) = slot.child.as_mut() else { continue };
            let failure = match child.try_wait() {
                Ok(Some(status)) => Some(classify(status)),
                Ok(None) if slot.ready && now.duration_since(slot.last_health) > live => {
                    tracing::warn!(
                        role = role_name(slot.role),
                        pid = slot.pid,
                        "no health report past the liveness timeout: killing the hung child"
                    );
                    let _ = child.kill();
                    let _ = child.wait();
                    Some(Failure::Hung)
                }
                Ok(None) if !slot.ready && now.duration_since(slot.spawned_at) > ready_to => {
                    tracing::warn!(
                        role = role_name(slot.role),
                        pid = slot.pid,
                        "not ready within the ready timeout: killing it"
                    );
                    let _ = child.kill();
                    let _ = child.wait();
                    Some(Failure::NotReady)
                }
                _ => None,
            };
            let Some(failure) = failure else { continue };
            slot.child = None;
            slot.ready = false;
            // Remove what the dead process left in shared memory; iceoryx2 then wakes the
            // listeners of its services with the dead-notifier event.
            match run.cleanup_dead_nodes() {
                Ok(names) if !names.is_empty() => {
                    tracing::info!(?names, "stale resources of dead nodes removed")
                }
                _ => {}
            }
            tracing::warn!(role = role_name(slot.role), pid = slot.pid, ?failure, "child stopped");
            if !slot.ever_ready && slot.starts == 1 {
                // Never ready at its first start: a start-up error, not a fault to restart.
                let log = self.log_dir.join(format!("{}.log", role_name(slot.role)));
                self.start_failure = Some(RunError::StartUp {
                    role: role_name(slot.role),
                    failure: failure.describe(),
                    line: child_error_line(&log),
                    log: log.display().to_string(),
                });
                return Some(format!("{} failed to start", role_name(slot.role)));
            }
            if self.progress {
                println!(
                    "child {} (pid {}) stopped: {:?}",
                    role_name(slot.role),
                    slot.pid,
                    failure
                );
            }
            match slot.tracker.decide(&self.cfg.restart, failure, now) {
                Decision::Restart(delay) => {
                    tracing::info!(role = role_name(slot.role), ?delay, "restart scheduled");
                    slot.restart_at = Some(now + delay);
                }
                Decision::GiveUp(reason) => {
                    return Some(format!(
                        "{} stopped ({failure:?}); restart policy gives up ({reason:?})",
                        role_name(slot.role)
                    ));
                }
            }
        }
        None
    }

    fn spawn_due(&mut self, now: Instant, resume: Option<&VehicleState>) -> Result<(), RunError> {
        for i in 0..self.slots.len() {
            if self.slots[i].child.is_none() && self.slots[i].restart_at.is_some_and(|t| t <= now) {
                let r = if self.slots[i].role == ProcessRole::Dynamics { resume } else { None };
                self.spawn(i, r)?;
            }
        }
        Ok(())
    }

    fn next_restart(&self) -> Option<Instant> {
        self.slots.iter().filter_map(|s| s.restart_at).min()
    }

    /// Waits for the children to exit after the stop tick; escalates to SIGTERM, then SIGKILL.
    fn stop_all(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        let mut term_sent = false;
        loop {
            let mut running = 0;
            for slot in &mut self.slots {
                if let Some(c) = slot.child.as_mut() {
                    match c.try_wait() {
                        Ok(Some(_)) | Err(_) => slot.child = None,
                        Ok(None) => running += 1,
                    }
                }
            }
            if running == 0 {
                return;
            }
            let now = Instant::now();
            if now >= deadline && !term_sent {
                for slot in &self.slots {
                    if slot.child.is_some() {
                        tracing::warn!(role = role_name(slot.role), "did not stop: SIGTERM");
                        // SAFETY: kill(2) with a pid we spawned and have not reaped yet.
                        unsafe { libc::kill(slot.pid as i32, libc::SIGTERM) };
                    }
                }
                term_sent = true;
            } else if now >= deadline + Duration::from_secs(1) {
                for slot in &mut self.slots {
                    if let Some(mut c) = slot.child.take() {
                        tracing::warn!(role = role_name(slot.role), "did not stop: SIGKILL");
                        let _ = c.kill();
                        let _ = c.wait();
                    }
                }
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for slot in &mut self.slots {
            if let Some(mut c) = slot.child.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// Mission bookkeeping from the messages the supervisor drains.
struct Mission {
    lockstep: bool,
    budget_ns: u64,
    time_limit_s: f64,
    cycle: u64,
    started: bool,
    tick_sent_at: Instant,
    cycle_complete: bool,
    end: Option<Outcome>,
    resume: Option<VehicleState>,
    last_state: Option<VehicleState>,
    /// Every new state with the path length up to it (preallocated), to cut the summary at
    /// the state where the mission ended: the services may integrate a few ticks more before
    /// the stop tick reaches them.
    track: Vec<(VehicleState, f64)>,
    end_time_s: Option<f64>,
    last_key: (u64, u32),
    path_length_m: f64,
    rows: Vec<TraceRow>,
    row: Option<TraceRow>,
    row_has_cmd: bool,
    misses: u64,
    overruns: u64,
    replays: u64,
    cycle_ns: Vec<u64>,
    stage_ns: Vec<[u64; STAGES]>,
    progress: bool,
}

const STAGE_SONAR: usize = 0;
const STAGE_INFERENCE: usize = 1;
const STAGE_CONTROL: usize = 2;
const STAGE_DYNAMICS: usize = 3;
/// Off the critical path: not subtracted from the cycle in the overhead.
const STAGE_TRACKER: usize = 4;
const STAGES: usize = 5;
const CRITICAL_STAGES: usize = 4;

impl Mission {
    fn slot(v: &mut [[u64; STAGES]], cycle: u64) -> Option<&mut [u64; STAGES]> {
        let i = cycle as usize;
        if i < v.len() { Some(&mut v[i]) } else { None }
    }

    fn on_state(&mut self, v: &VehicleState) {
        if v.tick == 0 || v.tick == shared_types::CONTROL_TICKS_PER_DECISION {
            let mut r = *v;
            if v.tick != 0 {
                r.cycle += 1;
                r.tick = 0;
                r.sim_time_s = ipc::decision_time_s(r.cycle);
            }
            self.resume = Some(r);
        }
        let key = (v.cycle, v.tick);
        let key_n =
            if v.tick == shared_types::CONTROL_TICKS_PER_DECISION { (v.cycle + 1, 0) } else { key };
        if key_n > self.last_key || self.last_state.is_none() {
            if let Some(p) = self.last_state
                && key_n > self.last_key
            {
                self.path_length_m += (v.x_m - p.x_m).hypot(v.y_m - p.y_m);
            }
            self.last_key = key_n;
            self.last_state = Some(*v);
            if self.track.len() < self.track.capacity() {
                self.track.push((*v, self.path_length_m));
            }
        }
        if v.tick == 0 && v.cycle == self.cycle {
            let row = self.row.get_or_insert_with(TraceRow::default);
            row.cycle = v.cycle;
            row.time_s = v.sim_time_s;
            row.state = [v.x_m, v.y_m, v.psi_rad, v.u_mps, v.v_mps, v.r_radps];
        }
    }

    fn on_guidance(&mut self, g: &Guidance) {
        if g.cycle != self.cycle {
            return;
        }
        let row = self.row.get_or_insert_with(TraceRow::default);
        if g.is_fail_safe() {
            if !row.fail_safe {
                self.misses += 1;
                tracing::warn!(
                    cycle = g.cycle,
                    "guidance deadline missed: controller in fail-safe"
                );
            }
            row.fail_safe = true;
            row.yaw_delta_rad = g.yaw_delta_rad;
            row.speed_mps = g.speed_mps;
            self.row_has_cmd = true;
        } else if !self.row_has_cmd {
            row.yaw_delta_rad = g.yaw_delta_rad;
            row.speed_mps = g.speed_mps;
            self.row_has_cmd = true;
        }
        if let Some(s) = Self::slot(&mut self.stage_ns, g.cycle)
            && !g.is_fail_safe()
        {
            s[STAGE_INFERENCE] = g.compute_ns;
        }
    }

    fn on_health(&mut self, rep: &HealthReport) {
        let stage = match ProcessRole::from_code(rep.role) {
            Some(ProcessRole::Sonar) => STAGE_SONAR,
            Some(ProcessRole::Control) => STAGE_CONTROL,
            Some(ProcessRole::Dynamics) => STAGE_DYNAMICS,
            Some(ProcessRole::Tracker) => STAGE_TRACKER,
            _ => return,
        };
        if rep.last_step_ns > 0
            && let Some(s) = Self::slot(&mut self.stage_ns, rep.cycle)
        {
            s[stage] = rep.last_step_ns;
        }
    }

    fn on_world(&mut self, w: &WorldStatus, now: Instant) {
        if w.cycle == self.cycle && w.sim_time_s == ipc::decision_time_s(self.cycle) {
            let row = self.row.get_or_insert_with(TraceRow::default);
            row.clearance_m = w.clearance_m;
            row.target_distance_m = w.target_distance_m;
        }
        if self.end.is_none() && w.cycle <= self.cycle + 1 {
            let end = if w.is_collision() {
                Some(Outcome::Collision)
            } else if w.is_out_of_map() {
                Some(Outcome::OutOfMap)
            } else if w.is_target_reached() {
                Some(Outcome::Reached)
            } else {
                None
            };
            if let Some(o) = end {
                tracing::info!(
                    cycle = w.cycle,
                    t = w.sim_time_s,
                    outcome = o.name(),
                    "mission ends"
                );
                self.end = Some(o);
                self.end_time_s = Some(w.sim_time_s);
                // The decision of this cycle was taken only if the status ending it came after
                // the decision time (run_mission checks before deciding).
                if w.sim_time_s != ipc::decision_time_s(w.cycle) {
                    self.push_row();
                }
                return;
            }
        }
        if w.cycle == self.cycle
            && !self.cycle_complete
            && w.sim_time_s
                == ipc::tick_time_s(self.cycle, shared_types::CONTROL_TICKS_PER_DECISION)
        {
            self.cycle_complete = true;
            let ns = now.duration_since(self.tick_sent_at).as_nanos() as u64;
            if let Some(c) = self.cycle_ns.get_mut(self.cycle as usize) {
                *c = ns;
            }
            self.push_row();
            if self.progress
                && self.cycle.is_multiple_of(10)
                && let Some(s) = self.last_state
            {
                {
                    println!(
                        "cycle {:4}  t={:6.1}s  x={:7.1} y={:6.1}  target {:6.1} m  clearance {:6.1} m",
                        self.cycle, w.sim_time_s, s.x_m, s.y_m, w.target_distance_m, w.clearance_m
                    );
                }
            }
        }
    }

    fn push_row(&mut self) {
        if let Some(r) = self.row.take()
            && self.row_has_cmd
        {
            self.rows.push(r);
        }
        self.row_has_cmd = false;
    }

    fn tick(
        &mut self,
        out: &mut ipc::Outbox<ClockTick>,
        recorder: &Recorder,
        cycle: u64,
    ) -> Result<(), RunError> {
        if cycle != self.cycle || !self.started {
            self.row = None;
            self.row_has_cmd = false;
        } else if let Some(r) = self.row.as_mut() {
            // Replay of the current cycle: the command will be sent again.
            r.fail_safe = false;
            self.row_has_cmd = false;
        }
        self.cycle = cycle;
        self.cycle_complete = false;
        self.started = true;
        self.tick_sent_at = Instant::now();
        let t = ClockTick {
            cycle,
            sim_time_s: ipc::decision_time_s(cycle),
            budget_ns: self.budget_ns,
            mode: if self.lockstep {
                ClockMode::Lockstep as u32
            } else {
                ClockMode::RealTime as u32
            },
            stop: 0,
            _pad: [0; 3],
        };
        out.publish(t)?;
        recorder.record(Msg::Clock(t));
        Ok(())
    }

    fn stats(&self) -> StageStats {
        let n = self.cycle_ns.len();
        // [cycle, the STAGES stages, overhead]
        let mut st: [Samples; STAGES + 2] = Default::default();
        for s in st.iter_mut() {
            *s = Samples::with_capacity(n);
        }
        for (k, &c) in self.cycle_ns.iter().enumerate() {
            let sn = self.stage_ns[k];
            for (j, &v) in sn.iter().enumerate() {
                if v > 0 {
                    st[j + 1].push(v);
                }
            }
            if c > 0 {
                st[0].push(c);
                let critical = &sn[..CRITICAL_STAGES];
                if critical.iter().all(|&v| v > 0) {
                    st[STAGES + 1].push(c.saturating_sub(critical.iter().sum()));
                }
            }
        }
        StageStats {
            cycle: st[0].percentiles(),
            sonar: st[1 + STAGE_SONAR].percentiles(),
            inference: st[1 + STAGE_INFERENCE].percentiles(),
            control: st[1 + STAGE_CONTROL].percentiles(),
            dynamics: st[1 + STAGE_DYNAMICS].percentiles(),
            tracker: st[1 + STAGE_TRACKER].percentiles(),
            overhead: st[STAGES + 1].percentiles(),
        }
    }
}

/// Reads the scenario's time limit (seconds) without depending on the world library:
/// the `time_limit_s` key at the top level, default 600 s.
fn scenario_time_limit(path: &Path) -> Result<f64, RunError> {
    let text = std::fs::read_to_string(path).map_err(|e| file_err(path, e))?;
    let v: toml::Value = toml::from_str(&text).map_err(|e| file_err(path, e))?;
    match v.get("time_limit_s") {
        None => Ok(600.0),
        Some(x) => x
            .as_float()
            .or_else(|| x.as_integer().map(|i| i as f64))
            .filter(|t| t.is_finite() && *t > 0.0)
            .ok_or_else(|| file_err(path, "time_limit_s must be a positive number")),
    }
}

/// Runs one mission; the run's shared-memory files are removed before this returns.
pub fn run(opts: RunOptions) -> Result<Summary, RunError> {
    let stamp = utc_stamp();
    let run_dir = match &opts.run_dir {
        Some(d) => d.clone(),
        None => opts.config.mission.runs_dir.join(&stamp),
    };
    std::fs::create_dir_all(run_dir.join("logs")).map_err(|e| file_err(&run_dir, e))?;
    // External services (systemd) name the run in their environment; the supervisor joins
    // it. Otherwise every run gets its own prefix and root.
    let run = if opts.external {
        RunIpc::from_env()?
    } else {
        RunIpc::with_default_root(&format!("{}-{}", stamp, std::process::id()))?
    };
    let run_id = run.run_id().to_string();
    // A previous run with the same id cannot exist (pid + second), but a crashed earlier
    // supervisor may have left this root: start clean.
    run.remove_leftovers();
    if opts.progress {
        println!(
            "run {} folder {} ipc root {} prefix {}",
            run_id,
            run_dir.display(),
            run.root().display(),
            run.prefix()
        );
    }
    let started = Instant::now();
    let result = run_inner(&opts, &run, &run_dir);
    let leftovers_removed = run.remove_leftovers();
    let leftovers = run.leftovers();
    if leftovers_removed > 0 {
        tracing::debug!(leftovers_removed, "removed files left by iceoryx2");
    }
    let mut summary = result?;
    summary.wall_s = started.elapsed().as_secs_f64();
    summary.leftovers = leftovers;
    let json = serde_json::to_string_pretty(&summary).unwrap_or_default();
    let p = run_dir.join("summary.json");
    std::fs::write(&p, json).map_err(|e| file_err(&p, e))?;
    Ok(summary)
}

fn run_inner(opts: &RunOptions, run: &RunIpc, run_dir: &Path) -> Result<Summary, RunError> {
    let cfg = &opts.config;
    let lockstep = opts.lockstep;
    let period = cfg.period_wall();
    let budget = cfg.budget_wall(lockstep);
    let liveness = Duration::from_secs_f64(cfg.liveness.liveness_timeout_s);
    let monitor = Duration::from_secs_f64(cfg.liveness.monitor_interval_s);
    // A lockstep cycle that has not completed this long after its tick is replayed.
    let stall = budget + liveness;
    let time_limit_s = scenario_time_limit(&cfg.mission.scenario)?;
    let max_cycles = (time_limit_s / shared_types::DECISION_PERIOD_S).ceil() as usize + 2;

    let node = run.node(ipc::SUPERVISOR_NODE, true)?;
    let create = |deadline| Open::Create { deadline };
    let clock_s = TopicServices::<ClockTick>::open(&node, Topic::Clock, create(None))?;
    let vs_s = TopicServices::<VehicleState>::open(&node, Topic::VehicleState, create(None))?;
    let sonar_s = TopicServices::<SonarFrame>::open(&node, Topic::SonarFrame, create(None))?;
    // The guidance event service carries the budget as its iceoryx2 deadline: a guidance
    // stream silent for longer than budget + period is a deadline violation.
    let guid_s =
        TopicServices::<Guidance>::open(&node, Topic::Guidance, create(Some(budget + period)))?;
    let act_s = TopicServices::<Actuation>::open(&node, Topic::Actuation, create(None))?;
    let world_s = TopicServices::<WorldStatus>::open(&node, Topic::WorldStatus, create(None))?;
    let tracks_s =
        TopicServices::<ObstacleTracks>::open(&node, Topic::ObstacleTracks, create(None))?;
    let mut health_s = Vec::new();
    for role in CHILD_ROLES {
        health_s.push(TopicServices::<HealthReport>::open(
            &node,
            Topic::Health(role),
            create(Some(liveness)),
        )?);
    }
    let mut clock_out = clock_s.outbox()?;
    let big = ipc::MAX_SUBSCRIBER_BUFFER;
    let vs_in = vs_s.inbox(big, false)?;
    let sonar_in = sonar_s.inbox(256, false)?;
    let guid_in = guid_s.inbox(256, false)?;
    let act_in = act_s.inbox(big, false)?;
    let world_in = world_s.inbox(big, true)?;
    let tracks_in = tracks_s.inbox(256, false)?;
    let health_in: Vec<Inbox<HealthReport>> =
        health_s.iter().map(|s| s.inbox(256, true)).collect::<Result<_, _>>()?;

    let recording = if cfg.recording.enabled {
        Some(opts.record.clone().unwrap_or_else(|| run_dir.join("recording.mcap")))
    } else {
        None
    };
    let scenario_text = std::fs::read_to_string(&cfg.mission.scenario)
        .map_err(|e| file_err(&cfg.mission.scenario, e))?;
    let meta = vec![(
        "scenario".to_string(),
        [
            ("path".to_string(), cfg.mission.scenario.display().to_string()),
            ("toml".to_string(), scenario_text),
        ]
        .into(),
    )];
    let mut recorder = match &recording {
        Some(p) => {
            Recorder::start(p, cfg.recording.queue_capacity, meta).map_err(|e| file_err(p, e))?
        }
        None => Recorder::start(Path::new("/dev/null"), 1, Vec::new())
            .map_err(|e| file_err(Path::new("/dev/null"), e))?,
    };

    let ws = WaitSetBuilder::new()
        .create::<iceoryx2::service::ipc::Service>()
        .map_err(|e| RunError::WaitSet(format!("{e:?}")))?;
    let wserr = |e| RunError::WaitSet(format!("{e:?}"));
    let world_listener =
        world_in.listener().ok_or_else(|| RunError::WaitSet("no world listener".into()))?;
    let _world_guard = ws.attach_notification(world_listener).map_err(wserr)?;
    let mut health_guards = Vec::new();
    for h in &health_in {
        let l = h.listener().ok_or_else(|| RunError::WaitSet("no health listener".into()))?;
        health_guards.push(ws.attach_deadline(l, liveness).map_err(wserr)?);
    }
    let _monitor_guard = ws.attach_interval(monitor).map_err(wserr)?;

    let mut env: Vec<(String, String)> =
        run.env_vars().iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    env.push((
        ENV_HEARTBEAT_MS.into(),
        ((cfg.liveness.heartbeat_interval_s * 1000.0).round() as u64).max(1).to_string(),
    ));
    env.push((
        ENV_SUPERVISOR_TIMEOUT_MS.into(),
        ((cfg.liveness.supervisor_timeout_s * 1000.0).round() as u64).max(1).to_string(),
    ));
    let now = Instant::now();
    let mut children = Children {
        slots: CHILD_ROLES
            .iter()
            .map(|&role| ChildSlot {
                role,
                child: None,
                pid: 0,
                spawned_at: now,
                ready: false,
                last_health: now,
                restart_at: None,
                tracker: RestartTracker::new(),
                starts: 0,
                ever_ready: false,
                safe_reported: false,
            })
            .collect(),
        bin_dir: binary_dir(cfg),
        log_dir: run_dir.join("logs"),
        cfg: cfg.clone(),
        env,
        faults: opts.faults.clone(),
        replay_needed: false,
        external: opts.external,
        progress: opts.progress,
        start_failure: None,
    };
    for i in 0..children.slots.len() {
        children.spawn(i, None)?;
    }
    let mut m = Mission {
        lockstep,
        budget_ns: budget.as_nanos() as u64,
        time_limit_s,
        cycle: 0,
        started: false,
        tick_sent_at: now,
        cycle_complete: false,
        end: None,
        resume: None,
        last_state: None,
        track: Vec::with_capacity(
            max_cycles * (shared_types::CONTROL_TICKS_PER_DECISION as usize + 1) + 16,
        ),
        end_time_s: None,
        last_key: (0, 0),
        path_length_m: 0.0,
        rows: Vec::with_capacity(max_cycles),
        row: None,
        row_has_cmd: false,
        misses: 0,
        overruns: 0,
        replays: 0,
        cycle_ns: vec![0; max_cycles],
        stage_ns: vec![[0; STAGES]; max_cycles],
        progress: opts.progress,
    };
    let mut next_tick_at = now;
    let mut announced_ready = false;

    let outcome = loop {
        let now = Instant::now();
        let mut timeout = monitor;
        if !lockstep && m.started {
            timeout = timeout.min(next_tick_at.saturating_duration_since(now));
        }
        if let Some(t) = children.next_restart() {
            timeout = timeout.min(t.saturating_duration_since(now));
        }
        let mut missed = false;
        let r = ws.wait_and_process_once_with_timeout(
            |id| {
                if health_guards.iter().any(|g| id.has_missed_deadline(g)) {
                    missed = true;
                }
                CallbackProgression::Continue
            },
            timeout,
        );
        match ipc::wake_of(r) {
            Ok(Wake::Continue) => {}
            Ok(Wake::Signal) => {
                tracing::info!("signal received: stopping the run");
                break Outcome::Interrupted;
            }
            Err(e) => return Err(RunError::WaitSet(e)),
        }
        let now = Instant::now();
        for h in &health_in {
            h.take(|rep| {
                children.on_health(rep, now);
                m.on_health(rep);
                recorder.record(Msg::Health(*rep));
            })?;
        }
        if missed {
            // As in iceoryx2's health_monitoring example: a missed deadline may be a dead node.
            let _ = run.cleanup_dead_nodes();
        }
        vs_in.take(|v| {
            m.on_state(v);
            recorder.record(Msg::State(*v));
        })?;
        sonar_in.take(|s| recorder.record(Msg::Sonar(*s)))?;
        guid_in.take(|g| {
            m.on_guidance(g);
            recorder.record(Msg::Guidance(*g));
        })?;
        act_in.take(|a| recorder.record(Msg::Actuation(*a)))?;
        world_in.take(|w| {
            m.on_world(w, now);
            recorder.record(Msg::World(*w));
        })?;
        tracks_in.take(|t| recorder.record_tracks(t))?;
        if let Some(o) = m.end.clone() {
            break o;
        }
        if let Some(reason) = children.check(now, run) {
            if let Some(e) = children.start_failure.take() {
                // The other children are killed when `children` drops; the caller removes
                // the run's iceoryx2 files.
                return Err(e);
            }
            break Outcome::Aborted(reason);
        }
        children.spawn_due(now, m.resume.as_ref())?;
        if !children.all_ready() {
            continue;
        }
        if !announced_ready {
            announced_ready = true;
            tracing::info!("all children ready: starting the clock");
            if opts.progress {
                println!(
                    "all services ready ({}), clock starts",
                    if lockstep { "lockstep" } else { "real time" }
                );
            }
        }
        if !m.started {
            m.tick(&mut clock_out, &recorder, 0)?;
            next_tick_at = Instant::now() + period;
            children.replay_needed = false;
            continue;
        }
        if lockstep {
            if children.replay_needed {
                children.replay_needed = false;
                if !m.cycle_complete {
                    tracing::info!(cycle = m.cycle, "replaying the cycle interrupted by a restart");
                    let k = m.cycle;
                    m.tick(&mut clock_out, &recorder, k)?;
                    continue;
                }
            }
            if !m.cycle_complete && now.duration_since(m.tick_sent_at) > stall {
                // Watchdog: nothing completed the cycle (no fault seen either). Replaying it is
                // safe: every service treats a repeated tick as "restart this cycle".
                m.replays += 1;
                tracing::warn!(cycle = m.cycle, "cycle stalled: replaying it");
                let k = m.cycle;
                m.tick(&mut clock_out, &recorder, k)?;
                continue;
            }
            if m.cycle_complete {
                let k = m.cycle + 1;
                if ipc::decision_time_s(k) >= m.time_limit_s {
                    break Outcome::Timeout;
                }
                m.tick(&mut clock_out, &recorder, k)?;
            }
        } else if now >= next_tick_at {
            children.replay_needed = false;
            if !m.cycle_complete {
                m.overruns += 1;
                tracing::warn!(cycle = m.cycle, "cycle not complete when the next tick was due");
                m.push_row();
            }
            let k = m.cycle + 1;
            if ipc::decision_time_s(k) >= m.time_limit_s {
                break Outcome::Timeout;
            }
            m.tick(&mut clock_out, &recorder, k)?;
            next_tick_at += period;
            if next_tick_at < now {
                next_tick_at = now + period;
            }
        }
    };
    if opts.progress {
        println!("mission over: {}; stopping the services", outcome.name());
    }

    // Stop: one last tick with the stop flag, then wait for the children.
    let stop = ClockTick {
        cycle: m.cycle,
        sim_time_s: ipc::decision_time_s(m.cycle),
        budget_ns: m.budget_ns,
        mode: if lockstep { ClockMode::Lockstep as u32 } else { ClockMode::RealTime as u32 },
        stop: 1,
        _pad: [0; 3],
    };
    clock_out.publish(stop)?;
    recorder.record(Msg::Clock(stop));
    children.stop_all(Duration::from_secs_f64(cfg.liveness.stop_timeout_s));
    let _ = run.cleanup_dead_nodes();
    // Last messages published before the children stopped.
    vs_in.take(|v| {
        m.on_state(v);
        recorder.record(Msg::State(*v));
    })?;
    sonar_in.take(|s| recorder.record(Msg::Sonar(*s)))?;
    guid_in.take(|g| recorder.record(Msg::Guidance(*g)))?;
    act_in.take(|a| recorder.record(Msg::Actuation(*a)))?;
    world_in.take(|w| recorder.record(Msg::World(*w)))?;
    tracks_in.take(|t| recorder.record_tracks(t))?;
    for h in &health_in {
        h.take(|rep| recorder.record(Msg::Health(*rep)))?;
    }
    let dropped = recorder.dropped();
    let recorded = recorder.finish().map_err(|e| file_err(recorder.path(), e))?;

    let trace_path = run_dir.join("trace.csv");
    write_trace(&trace_path, &m.rows).map_err(|e| file_err(&trace_path, e))?;
    let end_time = match outcome {
        Outcome::Timeout => Some(ipc::decision_time_s(m.cycle + 1)),
        _ => m.end_time_s,
    };
    let (fs, path_length_m) = match end_time {
        Some(t) => m
            .track
            .iter()
            .rev()
            .find(|(v, _)| v.sim_time_s <= t)
            .copied()
            .unwrap_or((m.last_state.unwrap_or_default(), m.path_length_m)),
        None => (m.last_state.unwrap_or_default(), m.path_length_m),
    };
    tracing::debug!(?end_time, track = m.track.len(), final_t = fs.sim_time_s, "summary cut");
    Ok(Summary {
        outcome,
        run_dir: run_dir.to_path_buf(),
        recording,
        cycles: if m.started { m.cycle + 1 } else { 0 },
        path_length_m,
        deadline_misses: m.misses,
        cycle_overruns: m.overruns,
        cycle_replays: m.replays,
        restarts: children
            .slots
            .iter()
            .map(|s| (role_name(s.role).to_string(), s.tracker.total()))
            .collect(),
        stages: m.stats(),
        recorded,
        recorder_dropped: dropped,
        sim_time_s: fs.sim_time_s,
        final_state: [fs.x_m, fs.y_m, fs.psi_rad, fs.u_mps, fs.v_mps, fs.r_radps],
        wall_s: 0.0,
        leftovers: Vec::new(),
    })
}

/// The summary as the text `uuv-supervisor run` prints.
pub fn summary_text(s: &Summary) -> String {
    use crate::stats::us;
    let mut t = String::new();
    let reason = match &s.outcome {
        Outcome::Aborted(r) => format!(" ({r})"),
        _ => String::new(),
    };
    t += &format!("outcome:          {}{}\n", s.outcome.name(), reason);
    t += &format!(
        "cycles:           {} (sim time {:.1} s, wall {:.2} s)\n",
        s.cycles, s.sim_time_s, s.wall_s
    );
    t += &format!("path length:      {:.1} m\n", s.path_length_m);
    t += &format!(
        "deadline misses:  {} (cycle overruns {}, stalled cycles replayed {})\n",
        s.deadline_misses, s.cycle_overruns, s.cycle_replays
    );
    let restarts: Vec<String> = s.restarts.iter().map(|(r, n)| format!("{r} {n}")).collect();
    t += &format!("restarts:         {}\n", restarts.join(", "));
    t += "latency (us)          p50      p99      max   n\n";
    for (name, p) in [
        ("cycle", s.stages.cycle),
        ("sonar", s.stages.sonar),
        ("inference", s.stages.inference),
        ("control x10", s.stages.control),
        ("dynamics x10", s.stages.dynamics),
        ("tracker", s.stages.tracker),
        ("ipc overhead", s.stages.overhead),
    ] {
        t += &format!(
            "  {:<14} {:>8} {:>8} {:>8}   {}\n",
            name,
            us(p.p50_ns),
            us(p.p99_ns),
            us(p.max_ns),
            p.count
        );
    }
    t += &format!("recording:        {} messages, {} dropped", s.recorded, s.recorder_dropped);
    if let Some(p) = &s.recording {
        t += &format!(" -> {}", p.display());
    }
    t += "\n";
    t += &format!("run folder:       {}\n", s.run_dir.display());
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamp_has_the_fixed_shape() {
        let s = utc_stamp();
        assert_eq!(s.len(), 16, "{s}");
        assert_eq!(&s[8..9], "T");
        assert!(s.ends_with('Z'));
        assert!(s[..4].parse::<u32>().expect("year") >= 2024);
    }

    #[test]
    fn scenario_time_limit_defaults_and_validates() {
        let dir = tempfile::tempdir().expect("tmp");
        let a = dir.path().join("a.toml");
        std::fs::write(&a, "name = \"x\"\n").expect("write");
        assert_eq!(scenario_time_limit(&a).expect("default"), 600.0);
        std::fs::write(&a, "time_limit_s = 42\n").expect("write");
        assert_eq!(scenario_time_limit(&a).expect("int"), 42.0);
        std::fs::write(&a, "time_limit_s = -1.0\n").expect("write");
        assert!(scenario_time_limit(&a).unwrap_err().to_string().contains("time_limit_s"));
    }
}
