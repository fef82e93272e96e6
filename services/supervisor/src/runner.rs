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
use std::process::Command;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use shared_types::ipc::{
    self, ENV_HEARTBEAT_MS, ENV_SUPERVISOR_TIMEOUT_MS, RunIpc, Wake, role_name,
};

use shared_types::ProcessRole;
use shared_types::ipc::{Fault, FaultKind};

use crate::channels::Level;
use crate::children::Children;
use crate::clock::{Beat, Clock};
use crate::config::RuntimeConfig;
use crate::mission::Mission;
use crate::ports::Ports;
use crate::reactions::{self, Verdict};
use crate::recorder::{Recorder, RecorderFaults};
use crate::stats::Percentiles;
use crate::trace::write_trace;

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
    /// Faults handed to a child at its first start (`[faults]` of the config and `--fault`).
    pub faults: Vec<(ProcessRole, Fault)>,
    /// Print progress lines to stdout.
    pub progress: bool,
    /// Build the service binaries with cargo first (when started by `cargo run`).
    pub build: bool,
    /// The services are started by someone else (systemd units): adopt them by their health
    /// reports instead of spawning; a hung one is killed and left to its unit's restart.
    pub external: bool,
    /// Serve the live view (Foxglove WebSocket) on this address during the run.
    pub live: Option<std::net::SocketAddr>,
    /// Before starting the services, wait at most this long for a live-view client to
    /// subscribe (so it sees the run from its first cycle).
    pub live_wait: Option<Duration>,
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
    /// The live view could not start.
    #[error(transparent)]
    Live(#[from] crate::live::LiveError),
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
            // the scenario library's limit (`uuv_sonar::scenario::MAX_TIME_LIMIT_S`): the
            // per-cycle tables are sized from it
            .filter(|t| t.is_finite() && *t > 0.0 && *t <= 86_400.0)
            .ok_or_else(|| {
                file_err(path, "time_limit_s must be a positive number of at most 86400 s")
            }),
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
    let base = &opts.config.ipc.root_base;
    let run = if opts.external {
        RunIpc::from_env()?
    } else {
        RunIpc::with_root_base(&format!("{}-{}", stamp, std::process::id()), base)?
    };
    let run_id = run.run_id().to_string();
    // A previous run with the same id cannot exist (pid + second), but a crashed earlier
    // supervisor may have left this root: start clean. Runs of crashed earlier supervisors
    // under the same base (no live process) are removed too.
    run.remove_leftovers();
    let stale = if opts.external { Vec::new() } else { RunIpc::remove_stale_runs(base, &run_id) };
    if opts.progress {
        for (id, n) in &stale {
            println!("removed {n} stale iceoryx2 files of crashed run {id}");
        }
    }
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
    summary.stale_files_removed = stale.iter().map(|(_, n)| *n as u64).sum();
    summary.stale_runs_removed = stale.into_iter().map(|(id, _)| id).collect();
    summary.wall_s = started.elapsed().as_secs_f64();
    summary.leftovers = leftovers;
    let json = serde_json::to_string_pretty(&summary).unwrap_or_default();
    let p = run_dir.join("summary.json");
    std::fs::write(&p, json).map_err(|e| file_err(&p, e))?;
    Ok(summary)
}

/// What one run is made of, set up before the first child starts.
struct Setup {
    period: Duration,
    liveness: Duration,
    monitor: Duration,
    recording: Option<PathBuf>,
    recorder: Recorder,
    children: Children,
    mission: Mission,
}

fn setup(opts: &RunOptions, run: &RunIpc, run_dir: &Path) -> Result<Setup, RunError> {
    let cfg = &opts.config;
    let time_limit_s = scenario_time_limit(&cfg.mission.scenario)?;
    let max_cycles = (time_limit_s / shared_types::DECISION_PERIOD_S).ceil() as usize + 2;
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
    let mut faults = RecorderFaults::default();
    for (_, f) in opts.faults.iter().filter(|(r, _)| *r == ProcessRole::Recorder) {
        match f.kind {
            FaultKind::DiskFull { after_bytes } => faults.disk_full_after = Some(after_bytes),
            _ => faults.panic_at_cycle = Some(f.at_cycle),
        }
    }
    let mut recorder = match &recording {
        Some(p) => Recorder::start(p, cfg.recording.queue_capacity, meta, faults)
            .map_err(|e| file_err(p, e))?,
        None => Recorder::start(Path::new("/dev/null"), 1, Vec::new(), RecorderFaults::default())
            .map_err(|e| file_err(Path::new("/dev/null"), e))?,
    };
    if let Some(addr) = opts.live {
        let mut server = crate::live::LiveServer::start(addr)?;
        // Advertised now, so a client can subscribe during the wait below.
        server.add_recording_channels()?;
        if opts.progress {
            println!("live view: ws://{} (Foxglove: Open connection)", server.local_addr());
        }
        if let Some(w) = opts.live_wait {
            let until = Instant::now() + w;
            while !server.has_subscriber() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let text = std::fs::read_to_string(&cfg.mission.scenario).ok();
        recorder
            .attach_live(server, cfg.recording.queue_capacity, text)
            .map_err(|e| file_err(&cfg.mission.scenario, e))?;
    }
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
    let children = Children::new(
        cfg,
        run_dir.join("logs"),
        env,
        opts.faults.clone(),
        opts.external,
        opts.progress,
    );
    Ok(Setup {
        period: cfg.period_wall(),
        liveness: Duration::from_secs_f64(cfg.liveness.liveness_timeout_s),
        monitor: Duration::from_secs_f64(cfg.liveness.monitor_interval_s),
        recording,
        recorder,
        children,
        mission: Mission::new(time_limit_s, max_cycles, opts.progress),
    })
}

fn run_inner(opts: &RunOptions, run: &RunIpc, run_dir: &Path) -> Result<Summary, RunError> {
    let cfg = &opts.config;
    let budget = cfg.budget_wall(opts.lockstep);
    let node = run.node(ipc::SUPERVISOR_NODE, true)?;
    let Setup { period, liveness, monitor, recording, mut recorder, mut children, mut mission } =
        setup(opts, run, run_dir)?;
    let m = &mut mission;
    let (ports, clock_out) = Ports::create(&node, budget + period, liveness)?;
    // A lockstep cycle that has not completed this long after its tick is replayed.
    let mut clock = Clock::new(clock_out, opts.lockstep, period, budget, budget + liveness);

    fn wserr(e: impl std::fmt::Debug) -> RunError {
        RunError::WaitSet(format!("{e:?}"))
    }
    let ws = WaitSetBuilder::new().create::<iceoryx2::service::ipc::Service>().map_err(wserr)?;
    let no_listener = || RunError::WaitSet("no listener".into());
    let _world_guard = ws
        .attach_notification(ports.world_in.listener().ok_or_else(no_listener)?)
        .map_err(wserr)?;
    let mut health_guards = Vec::new();
    for h in &ports.health_in {
        let l = h.listener().ok_or_else(no_listener)?;
        health_guards.push(ws.attach_deadline(l, liveness).map_err(wserr)?);
    }
    let _monitor_guard = ws.attach_interval(monitor).map_err(wserr)?;

    children.spawn_all()?;
    let mut announced_ready = false;
    let outcome = loop {
        // Sleep until an event, the monitor interval, the next real-time tick or restart.
        let now = Instant::now();
        let timeout = [
            clock.wait_limit(m, now),
            children.next_restart().map(|t| t.saturating_duration_since(now)),
        ]
        .into_iter()
        .flatten()
        .fold(monitor, Duration::min);
        let mut missed = false;
        let r = ws.wait_and_process_once_with_timeout(
            |id| {
                missed |= health_guards.iter().any(|g| id.has_missed_deadline(g));
                CallbackProgression::Continue
            },
            timeout,
        );
        if ipc::wake_of(r).map_err(RunError::WaitSet)? == Wake::Signal {
            tracing::info!("signal received: stopping the run");
            break Outcome::Interrupted;
        }
        let now = Instant::now();
        ports.drain(m, &mut children, &recorder, now)?;
        recorder.log_faults(&m.faults.events);
        if missed {
            // As in iceoryx2's health_monitoring example: a missed deadline may be a dead node.
            let _ = run.cleanup_dead_nodes();
        }
        if let Some(o) = m.end.clone() {
            break o;
        }
        match reactions::check(&mut children, run, now, &mut m.faults, m.cycle) {
            Verdict::Continue => {}
            // The other children are killed when `children` drops; the caller removes the
            // run's iceoryx2 files.
            Verdict::StartUp(e) => return Err(e),
            Verdict::Abort(reason) => break Outcome::Aborted(reason),
        }
        children.spawn_due(now, m.resume.as_ref())?;
        if !children.all_ready() {
            continue;
        }
        if !std::mem::replace(&mut announced_ready, true) {
            tracing::info!("all children ready: starting the clock");
            recorder.log(
                m.cycle,
                Level::Info,
                "supervisor",
                "all services ready, clock starts".into(),
            );
            if opts.progress {
                let mode = if opts.lockstep { "lockstep" } else { "real time" };
                println!("all services ready ({mode}), clock starts");
            }
        }
        if clock.beat(m, &mut children.replay_needed, &recorder, now)? == Beat::TimeLimit {
            break Outcome::Timeout;
        }
    };
    if opts.progress {
        println!("mission over: {}; stopping the services", outcome.name());
    }
    recorder.log_faults(&m.faults.events);
    recorder.log(m.cycle, Level::Info, "supervisor", format!("mission over: {}", outcome.name()));

    // Stop: one last tick with the stop flag, then wait for the children.
    clock.stop(m, &recorder)?;
    children.stop_all(Duration::from_secs_f64(cfg.liveness.stop_timeout_s));
    let _ = run.cleanup_dead_nodes();
    ports.drain_final(m, &recorder)?;
    recorder.log_faults(&m.faults.events);
    let rec = recorder.finish();
    let dropped = recorder.dropped();
    if let Some(n) = recorder.live_dropped() {
        tracing::info!(dropped = n, "live view: messages its queues dropped");
    }
    if let Some(why) = &rec.failure {
        m.faults.push(
            rec.failed_at_cycle.unwrap_or(m.cycle),
            "recorder",
            why.clone(),
            format!(
                "recording ended cleanly at {} bytes (a valid MCAP up to there); {} later \
                 messages lost and counted; the mission went on",
                rec.bytes, rec.lost
            ),
        );
    }

    let trace_path = run_dir.join("trace.csv");
    write_trace(&trace_path, &m.rows).map_err(|e| file_err(&trace_path, e))?;
    let (fs, path_length_m) = m.final_cut(&outcome);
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
        recorded: rec.written,
        recorder_dropped: dropped,
        recording_lost: rec.lost,
        recording_bytes: rec.bytes,
        recording_failure: rec.failure,
        stale_files_removed: 0,
        stale_runs_removed: Vec::new(),
        sim_time_s: fs.sim_time_s,
        final_state: [fs.x_m, fs.y_m, fs.psi_rad, fs.u_mps, fs.v_mps, fs.r_radps],
        wall_s: 0.0,
        leftovers: Vec::new(),
        injected: opts.faults.iter().map(|(r, f)| format!("{}:{f}", role_name(*r))).collect(),
        rejected_inputs: children
            .slots
            .iter()
            .map(|s| (role_name(s.role).to_string(), m.rejected_total(s.role)))
            .collect(),
        faults_left_out: m.faults.left_out,
        faults: std::mem::take(&mut m.faults.events),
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
