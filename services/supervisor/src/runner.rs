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

use shared_types::ipc::{Fault, FaultKind};
use shared_types::{ProcessRole, realtime};

pub use crate::config::binary_dir;
pub use crate::report::{
    FaultEvent, Outcome, RealtimeEntry, RunError, StageStats, Summary, child_error_line,
    summary_text,
};

use crate::channels::Level;
use crate::children::Children;
use crate::clock::{Beat, Clock};
use crate::config::RuntimeConfig;
use crate::mission::Mission;
use crate::ports::Ports;
use crate::reactions::{self, Verdict};
use crate::recorder::{Recorder, RecorderFaults};
use crate::report::file_err;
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

/// Under `cargo run` (the `CARGO` variable is set), builds the service binaries and
/// `uuv-lab` with the profile of the running supervisor, so one command works on a fresh clone;
/// `uuv-mavlink` too when the MAVLink bridge is on, `uuv-ros2` when the ROS 2 bridge is.
pub fn build_services_with_cargo(mavlink: bool, ros2: bool) -> Result<bool, RunError> {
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
    if mavlink {
        cmd.arg("-p").arg("uuv-mavlink");
    }
    if ros2 {
        cmd.arg("-p").arg("uuv-ros2");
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
    // it. Otherwise every run gets its own prefix and root under a base only this user can
    // write (created 0700; a link, a foreign or a group- or world-writable base is refused).
    let base = opts.config.ipc.root_base.clone().unwrap_or_else(ipc::default_root_base);
    let run = if opts.external {
        RunIpc::from_env()?
    } else {
        RunIpc::with_root_base(&format!("{}-{}", stamp, std::process::id()), &base)?
    };
    run.secure_root((!opts.external).then_some(base.as_path()))?;
    let run_id = run.run_id().to_string();
    // A previous run with the same id cannot exist (pid + second), but a crashed earlier
    // supervisor may have left this root: start clean. Runs of crashed earlier supervisors
    // under the same base (no live process) are removed too. Neither follows a link.
    let mut skipped = run.remove_leftovers().skipped;
    run.secure_root(None)?;
    let stale = if opts.external {
        ipc::StaleRuns::default()
    } else {
        RunIpc::remove_stale_runs(&base, &run_id)
    };
    skipped.extend(stale.skipped.iter().cloned());
    if opts.progress {
        for (id, n) in &stale.cleaned {
            println!("removed {n} stale iceoryx2 files of crashed run {id}");
        }
        for s in &skipped {
            println!("warning: cleanup left alone {s}");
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
    let removal = run.remove_leftovers();
    let leftovers = run.leftovers();
    if removal.files > 0 {
        tracing::debug!(files = removal.files, "removed files left by iceoryx2");
    }
    skipped.extend(removal.skipped);
    let mut summary = result?;
    summary.stale_files_removed = stale.cleaned.iter().map(|(_, n)| *n as u64).sum();
    summary.stale_runs_removed = stale.cleaned.into_iter().map(|(id, _)| id).collect();
    summary.cleanup_skipped = skipped.iter().map(|s| s.to_string()).collect();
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
        let live_err = |e: crate::live::LiveError| RunError::Live(e.to_string());
        let mut server = crate::live::LiveServer::start_low_priority(addr).map_err(live_err)?;
        // Advertised now, so a client can subscribe during the wait below.
        server.add_recording_channels().map_err(live_err)?;
        if opts.progress {
            println!("live view: ws://{} (Foxglove: Open connection)", server.local_addr());
        }
        if let Some(w) = opts.live_wait {
            let until = Instant::now() + w;
            while !server.has_subscriber() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(20));
            }
            let subscribed = server.has_subscriber();
            tracing::info!(subscribed, "live view: wait over");
            if opts.progress {
                if subscribed {
                    println!("live view: a client subscribed; starting the services");
                } else {
                    println!(
                        "live view: no client subscribed within {:.0} s; starting the services",
                        w.as_secs_f64()
                    );
                }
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

    // Real-time (opt-in): the supervisor's own thread, after the recorder thread started (so
    // it keeps normal scheduling: writing the file must not preempt the cycle), before the
    // children (each gets its own priority by pid when spawned).
    let own_rt = cfg.realtime.enabled.then(|| supervisor_realtime(cfg));
    // The ROS 2 publisher reads the bus from the first cycle on (off the cycle's path).
    let mut ros2 = if cfg.ros2.enabled && !opts.external {
        Some(crate::ros2::Publisher::start(
            cfg,
            &children.bin_dir,
            &children.log_dir,
            &children.env,
        )?)
    } else {
        None
    };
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
        m.note_supervisor_wake();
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
    if let Some(why) = ros2.as_mut().and_then(|p| p.stop(Duration::from_secs(1))) {
        tracing::warn!(status = %why, "the ROS 2 publisher failed (logs/ros2.log); the mission was not affected");
        if opts.progress {
            println!("warning: the ROS 2 publisher failed ({why}; logs/ros2.log)");
        }
    }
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
    let speed = m.speed(fs.sim_time_s);
    Ok(Summary {
        outcome,
        run_dir: run_dir.to_path_buf(),
        recording,
        cycles: if m.started { m.cycle + 1 } else { 0 },
        path_length_m,
        speed,
        deadline_misses: m.misses,
        cycle_overruns: m.overruns,
        cycle_replays: m.replays,
        restarts: children
            .slots
            .iter()
            .map(|s| (role_name(s.role).to_string(), s.tracker.total()))
            .collect(),
        stages: m.stats(),
        wakes: m.wake_stats(),
        recorded: rec.written,
        recorder_dropped: dropped,
        recording_lost: rec.lost,
        recording_bytes: rec.bytes,
        recording_failure: rec.failure,
        stale_files_removed: 0,
        stale_runs_removed: Vec::new(),
        cleanup_skipped: Vec::new(),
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
        realtime: realtime_report(own_rt, &children),
    })
}

/// Applies `[realtime]` to the calling (supervisor) thread; returns what it got.
fn supervisor_realtime(cfg: &RuntimeConfig) -> (realtime::Granted, Vec<String>) {
    let rt = &cfg.realtime;
    let req = realtime::Request { fifo_priority: Some(rt.priority), cpus: rt.cpus.clone() };
    // pid 0: the calling thread only (the recorder thread keeps normal scheduling)
    let mut warnings = realtime::apply(0, &req);
    if rt.lock_memory
        && let Err(e) = realtime::lock_own_memory()
    {
        warnings.push(e);
    }
    for w in &warnings {
        tracing::warn!("real-time: {w}");
    }
    (realtime::granted(0), warnings)
}

/// What every process of the set got under `[realtime]` (empty when it is off).
fn realtime_report(
    own: Option<(realtime::Granted, Vec<String>)>,
    children: &Children,
) -> Vec<RealtimeEntry> {
    let Some((g, warnings)) = own else { return Vec::new() };
    let requested = children.cfg.realtime.priority;
    let mut out = vec![RealtimeEntry::new("supervisor", requested, g, warnings)];
    for s in &children.slots {
        let g = s.rt.clone().unwrap_or_default();
        let asked = children.cfg.realtime.priority_of(s.role);
        out.push(RealtimeEntry::new(role_name(s.role), asked, g, s.rt_warnings.clone()));
    }
    out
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
