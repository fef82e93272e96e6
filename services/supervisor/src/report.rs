//! What a run reports: its outcome, per-stage latencies, the faults seen and their reactions
//! ([`Summary`], written as `summary.json` and printed by [`summary_text`]), and the
//! supervisor's own errors ([`RunError`]). Every other module of the supervisor imports these
//! types from here; this module imports none of them, so the dependency runs one way.

use std::path::{Path, PathBuf};

use shared_types::ipc;

use crate::stats::Percentiles;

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

/// Process wake-ups per decision cycle: the medians over the completed cycles of what each
/// process's loop reported with its completed cycle (`HealthReport::wakes`, every cause:
/// inputs, clock, heartbeat, its own deadline) and of the supervisor's own wakes from a
/// cycle's tick to the next one's. The sequential part (the causal chain of one decision) is
/// the message flow's, `ARCHITECTURE.md`, "The cycle's wake-ups".
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct WakeStats {
    /// Sonar (world) process.
    pub sonar: u32,
    /// Dynamics slot (the simulator, or a bridge in its place).
    pub dynamics: u32,
    /// Tracker.
    pub tracker: u32,
    /// Inference.
    pub inference: u32,
    /// Control.
    pub control: u32,
    /// The supervisor.
    pub supervisor: u32,
    /// The median of the per-cycle sums over every process.
    pub total: u32,
    /// Cycles with a report from every child.
    pub cycles: u64,
}

/// Below this surge speed the vehicle counts as stopped (the lab's evaluation uses the same
/// threshold for "missions that stopped").
pub const STOPPED_BELOW_MPS: f64 = 0.5;

/// Speed over the mission: what the guidance commanded and what the vehicle did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SpeedStats {
    /// Decisions with a commanded speed (fail-safe ones included).
    pub decisions: u64,
    /// Mean commanded speed over the decisions, m/s.
    pub commanded_mean_mps: f64,
    /// Lowest commanded speed, m/s.
    pub commanded_min_mps: f64,
    /// Decisions that commanded a stop (below [`STOPPED_BELOW_MPS`]).
    pub commanded_stops: u64,
    /// Mean surge speed over the 10 Hz states up to the mission's end, m/s.
    pub actual_mean_mps: f64,
    /// Lowest surge speed, m/s.
    pub actual_min_mps: f64,
    /// Highest surge speed, m/s.
    pub actual_max_mps: f64,
    /// Simulated time spent below [`STOPPED_BELOW_MPS`], seconds.
    pub stopped_s: f64,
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
    /// Commanded and actual speed, time stopped.
    pub speed: SpeedStats,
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
    /// Process wake-ups per decision cycle.
    pub wakes: WakeStats,
    /// Messages written to the recording.
    pub recorded: u64,
    /// Messages the recorder dropped (queue full, or the recorder thread gone).
    pub recorder_dropped: u64,
    /// Messages the recorder took but that are not in the file (a full disk, its own crash).
    pub recording_lost: u64,
    /// Size of the recording, bytes.
    pub recording_bytes: u64,
    /// Why the recording ended before the mission (it is then a valid MCAP up to there).
    pub recording_failure: Option<String>,
    /// iceoryx2 files of crashed earlier runs removed at start.
    pub stale_files_removed: u64,
    /// The crashed earlier runs whose files were removed at start.
    pub stale_runs_removed: Vec<String>,
    /// What the cleanups (at start and at the end) left alone, `path: reason` each: symbolic
    /// links (never followed), entries of other users or file systems (docs/security.md).
    pub cleanup_skipped: Vec<String>,
    /// Simulated time at the end, seconds.
    pub sim_time_s: f64,
    /// Last vehicle state.
    pub final_state: [f64; 6],
    /// Wall-clock duration, seconds.
    pub wall_s: f64,
    /// Files of the run left after cleanup (should be empty).
    pub leftovers: Vec<PathBuf>,
    /// Faults injected on purpose (`ROLE:SPEC`, from `[faults]` and `--fault`).
    pub injected: Vec<String>,
    /// Inputs each child rejected or sanitised (values, frames), summed over its restarts.
    pub rejected_inputs: Vec<(String, u64)>,
    /// Every fault the supervisor saw and its reaction, in order of detection.
    pub faults: Vec<FaultEvent>,
    /// Fault events beyond the capacity of `faults` (counted, not listed).
    pub faults_left_out: u64,
    /// With `[realtime]` on: what each process of the set asked for and what the kernel
    /// granted (read back at its last ready); empty when off.
    pub realtime: Vec<RealtimeEntry>,
}

/// What one process got under `[realtime]`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RealtimeEntry {
    /// `supervisor` or the service's role.
    pub role: String,
    /// The `SCHED_FIFO` priority asked for.
    pub requested_priority: i32,
    /// The policy the kernel reports (`SCHED_FIFO`, or `SCHED_OTHER` when refused).
    pub policy: String,
    /// The priority the kernel reports.
    pub priority: i32,
    /// CPUs it may run on.
    pub cpus: Vec<usize>,
    /// Locked memory, KiB (`VmLck`).
    pub locked_kib: u64,
    /// What was refused, one sentence each.
    pub warnings: Vec<String>,
}

impl RealtimeEntry {
    /// The entry of `role` from what the kernel reported.
    pub fn new(
        role: &str,
        requested_priority: i32,
        g: shared_types::realtime::Granted,
        warnings: Vec<String>,
    ) -> Self {
        Self {
            role: role.to_string(),
            requested_priority,
            policy: g.policy,
            priority: g.priority,
            cpus: g.cpus,
            locked_kib: g.locked_kib,
            warnings,
        }
    }
}

/// One fault the supervisor saw and what was done about it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct FaultEvent {
    /// The decision cycle it was seen in (the child's last completed cycle for rejections).
    pub cycle: u64,
    /// The role it concerns (`supervisor` for the clock's own faults).
    pub role: String,
    /// What was detected.
    pub fault: String,
    /// The reaction.
    pub reaction: String,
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
    /// The live view (`--live`) could not start: its error's text (`crate::live::LiveError`,
    /// held as text so that this module imports no other module of the supervisor).
    #[error("{0}")]
    Live(String),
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

/// The last `error: ...` line of a child's log (without the prefix), else the message of
/// its last panic, else its last non-empty line, else a note that the log is empty.
pub fn child_error_line(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    if let Some(l) = lines.iter().rev().find(|l| l.starts_with("error: ")) {
        return l.trim_start_matches("error: ").to_string();
    }
    if let Some(i) = lines.iter().rposition(|l| l.contains("panicked at"))
        && let Some(msg) = lines.get(i + 1)
    {
        return format!("panicked: {msg}");
    }
    match lines.last() {
        Some(l) => (*l).to_string(),
        None => "it printed nothing".to_string(),
    }
}

pub(crate) fn file_err(path: &Path, detail: impl std::fmt::Display) -> RunError {
    RunError::File { path: path.display().to_string(), detail: detail.to_string() }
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
    let v = &s.speed;
    t += &format!(
        "speed (m/s):      commanded mean {:.2} min {:.2} ({} stop commands), actual mean {:.2} min {:.2} max {:.2}, stopped {:.1} s\n",
        v.commanded_mean_mps,
        v.commanded_min_mps,
        v.commanded_stops,
        v.actual_mean_mps,
        v.actual_min_mps,
        v.actual_max_mps,
        v.stopped_s
    );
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
    let w = &s.wakes;
    t += &format!(
        "wake-ups / cycle: {} (median over {} cycles: sonar {}, dynamics {}, tracker {}, inference {}, control {}, supervisor {})\n",
        w.total, w.cycles, w.sonar, w.dynamics, w.tracker, w.inference, w.control, w.supervisor
    );
    if !s.injected.is_empty() {
        t += &format!("injected faults:  {}\n", s.injected.join(" "));
    }
    let rejected: Vec<String> =
        s.rejected_inputs.iter().filter(|(_, n)| *n > 0).map(|(r, n)| format!("{r} {n}")).collect();
    if !rejected.is_empty() {
        t += &format!("rejected inputs:  {}\n", rejected.join(", "));
    }
    const SHOWN: usize = 20;
    if !s.faults.is_empty() {
        t += &format!("faults seen:      {}\n", s.faults.len() as u64 + s.faults_left_out);
        for e in s.faults.iter().take(SHOWN) {
            t += &format!("  cycle {:4} {:<10} {} -> {}\n", e.cycle, e.role, e.fault, e.reaction);
        }
        if s.faults.len() > SHOWN {
            t += &format!("  ... {} more in summary.json\n", s.faults.len() - SHOWN);
        }
    }
    t += &format!("recording:        {} messages, {} dropped", s.recorded, s.recorder_dropped);
    if let Some(p) = &s.recording {
        t += &format!(" -> {}", p.display());
    }
    t += "\n";
    if let Some(why) = &s.recording_failure {
        t += &format!(
            "recording ended:  {why}; {} messages lost, file valid up to {} bytes\n",
            s.recording_lost, s.recording_bytes
        );
    }
    if s.stale_files_removed > 0 {
        t += &format!(
            "stale ipc files:  {} removed at start (crashed runs {})\n",
            s.stale_files_removed,
            s.stale_runs_removed.join(", ")
        );
    }
    for e in &s.realtime {
        t += &format!(
            "real-time:        {:<10} {} {} (asked {}), CPUs {:?}, {} KiB locked\n",
            e.role, e.policy, e.priority, e.requested_priority, e.cpus, e.locked_kib
        );
        for w in &e.warnings {
            t += &format!("warning:          {}: {w}\n", e.role);
        }
    }
    if !s.cleanup_skipped.is_empty() {
        t += &format!(
            "cleanup skipped:  {} (links are never followed)\n",
            s.cleanup_skipped.join("; ")
        );
    }
    t += &format!("run folder:       {}\n", s.run_dir.display());
    t
}
