//! The child table: one slot per service process (its pid, start count, readiness, last
//! health report, pending restart), how a child is started (arguments, environment, log file,
//! own process group), how a stopped, hung or late child is detected, and the ordered stop at
//! the end. What to do about a stopped child is decided in [`crate::reactions`].

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use shared_types::ipc::{self, Fault, RunIpc, role_name};
use shared_types::{HealthReport, HealthState, ProcessRole, VehicleState, realtime};

use crate::config::RuntimeConfig;
use crate::config::binary_dir;
use crate::report::{RunError, file_err};
use crate::restart::{Failure, RestartTracker};

fn binary_name(cfg: &RuntimeConfig, role: ProcessRole) -> &str {
    match role {
        // The ROS 2 bridge in the sonar slot: a ROS 2 vehicle's LaserScan is the sonar.
        ProcessRole::Sonar if cfg.ros2.takes("scan") => &cfg.binaries.ros2,
        ProcessRole::Sonar => &cfg.binaries.sonar,
        // ... and in the dynamics slot: its Odometry is the vehicle state.
        ProcessRole::Dynamics if cfg.ros2.takes("odom") => &cfg.binaries.ros2,
        // The MAVLink bridge is the vehicle-state source in place of the simulated dynamics.
        ProcessRole::Dynamics if cfg.mavlink.enabled => &cfg.binaries.mavlink,
        ProcessRole::Dynamics => &cfg.binaries.dynamics,
        ProcessRole::Inference => &cfg.binaries.inference,
        ProcessRole::Tracker => &cfg.binaries.tracker,
        _ => &cfg.binaries.control,
    }
}

/// One child process and what the supervisor knows of it.
pub(crate) struct ChildSlot {
    pub(crate) role: ProcessRole,
    pub(crate) child: Option<Child>,
    pub(crate) pid: u32,
    pub(crate) spawned_at: Instant,
    pub(crate) ready: bool,
    pub(crate) last_health: Instant,
    pub(crate) restart_at: Option<Instant>,
    pub(crate) tracker: RestartTracker,
    pub(crate) starts: u32,
    pub(crate) safe_reported: bool,
    /// Reported `Faulted` (lost what it drives from outside: the mission is aborted).
    pub(crate) faulted: bool,
    /// Reported ready at least once (any start).
    pub(crate) ever_ready: bool,
    /// With `[realtime]` on: what the kernel granted at its last ready, and what it refused.
    pub(crate) rt: Option<realtime::Granted>,
    pub(crate) rt_warnings: Vec<String>,
}

/// Every child of the run, in [`shared_types::ipc::CHILD_ROLES`] order.
pub(crate) struct Children {
    pub(crate) slots: Vec<ChildSlot>,
    pub(crate) bin_dir: PathBuf,
    pub(crate) log_dir: PathBuf,
    pub(crate) cfg: RuntimeConfig,
    pub(crate) env: Vec<(String, String)>,
    pub(crate) faults: Vec<(ProcessRole, Fault)>,
    /// A restarted child became ready: the lockstep cycle in flight must be replayed.
    pub(crate) replay_needed: bool,
    /// Services are external (systemd): adopt, do not spawn.
    pub(crate) external: bool,
    pub(crate) progress: bool,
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
    /// The table of every child role, none started yet.
    pub(crate) fn new(
        cfg: &RuntimeConfig,
        log_dir: PathBuf,
        env: Vec<(String, String)>,
        faults: Vec<(ProcessRole, Fault)>,
        external: bool,
        progress: bool,
    ) -> Self {
        let now = Instant::now();
        Self {
            slots: ipc::CHILD_ROLES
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
                    faulted: false,
                    rt: None,
                    rt_warnings: Vec::new(),
                })
                .collect(),
            bin_dir: binary_dir(cfg),
            log_dir,
            cfg: cfg.clone(),
            env,
            faults,
            replay_needed: false,
            external,
            progress,
        }
    }

    /// Starts every child (external services: waits for them to join).
    pub(crate) fn spawn_all(&mut self) -> Result<(), RunError> {
        for i in 0..self.slots.len() {
            self.spawn(i, None)?;
        }
        Ok(())
    }

    /// The log file of a role.
    pub(crate) fn log_path(&self, role: ProcessRole) -> PathBuf {
        self.log_dir.join(format!("{}.log", role_name(role)))
    }

    fn args(&self, role: ProcessRole, resume: Option<&VehicleState>, first: bool) -> Vec<String> {
        let m = &self.cfg.mission;
        let s = |p: &Path| p.display().to_string();
        let mut a = vec!["--scenario".to_string(), s(&m.scenario)];
        match role {
            ProcessRole::Sonar if self.cfg.ros2.takes("scan") => {
                a.extend(self.cfg.ros2.args("scan", self.cfg.clock.time_scale));
                a.extend(["--vehicle".into(), s(&m.vehicle)]);
            }
            ProcessRole::Dynamics if self.cfg.ros2.takes("odom") => {
                a.extend(self.cfg.ros2.args("odom", self.cfg.clock.time_scale));
                if let Some(r) = resume {
                    a.extend(["--resume".into(), ipc::encode_resume(r)]);
                }
            }
            ProcessRole::Sonar => {
                a.extend([
                    "--vehicle".into(),
                    s(&m.vehicle),
                    "--sonar-seed".into(),
                    m.sonar_seed.to_string(),
                ]);
            }
            ProcessRole::Dynamics if self.cfg.mavlink.enabled => {
                a.extend(self.cfg.mavlink.args(self.cfg.clock.time_scale));
                if let Some(r) = resume {
                    a.extend(["--resume".into(), ipc::encode_resume(r)]);
                }
            }
            ProcessRole::Dynamics => {
                a.extend(["--vehicle".into(), s(&m.vehicle)]);
                if let Some(r) = resume {
                    a.extend(["--resume".into(), ipc::encode_resume(r)]);
                }
            }
            ProcessRole::Inference => {
                if let Some(model) = m.model_path() {
                    a.extend(["--model".into(), s(&model)]);
                }
                a.extend(["--policy".into(), m.policy.clone()]);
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
        // The first start gets every fault of its role; a restart those due after the cycle it
        // resumes in (the replayed cycle runs clean, so a fault cannot fire twice).
        let after = if first { None } else { Some(resume.map_or(0, |r| r.cycle)) };
        for (r, fault) in &self.faults {
            if *r == role && after.is_none_or(|k| fault.at_cycle > k) {
                a.extend(["--fault".into(), fault.to_string()]);
            }
        }
        a
    }

    pub(crate) fn spawn(
        &mut self,
        i: usize,
        resume: Option<&VehicleState>,
    ) -> Result<(), RunError> {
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
        let rt = &self.cfg.realtime;
        if rt.enabled && rt.lock_memory {
            cmd.env(realtime::ENV_LOCK_MEMORY, "1");
        }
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
        // Policy and CPU set by pid, before the child gets far; it locks its own memory.
        let rt_warnings = if rt.enabled {
            let req = realtime::Request {
                fifo_priority: Some(rt.priority_of(role)),
                cpus: rt.cpus.clone(),
            };
            realtime::apply(child.id(), &req)
        } else {
            Vec::new()
        };
        for w in &rt_warnings {
            tracing::warn!(role = role_name(role), "real-time: {w}");
        }
        let slot = &mut self.slots[i];
        slot.rt_warnings.extend(rt_warnings);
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

    pub(crate) fn all_ready(&self) -> bool {
        self.slots.iter().all(|s| s.ready && (self.external || s.child.is_some()))
    }

    pub(crate) fn on_health(&mut self, rep: &HealthReport, now: Instant) {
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
            if self.cfg.realtime.enabled {
                slot.rt = Some(realtime::granted(slot.pid));
            }
            tracing::info!(role = role_name(slot.role), pid = slot.pid, "child ready");
            if slot.starts > 1 {
                self.replay_needed = true;
            }
        }
        if rep.state == HealthState::Faulted as u32 && !slot.faulted {
            slot.faulted = true;
            tracing::error!(role = role_name(slot.role), "child reports Faulted");
        }
        if rep.state == HealthState::Safe as u32 && !slot.safe_reported {
            slot.safe_reported = true;
            tracing::warn!(role = role_name(slot.role), "child reports its safe state");
        }
    }

    /// External services (systemd units): a dead or hung service is dropped from the table
    /// (a hung one is killed first) and left to its unit's restart.
    pub(crate) fn check_external(&mut self, now: Instant, run: &RunIpc) {
        let live = Duration::from_secs_f64(self.cfg.liveness.liveness_timeout_s);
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
    }

    /// Whether child `i` has stopped: exited, hung (no health report past the liveness
    /// timeout after ready) or not ready within the ready timeout; a hung or late child is
    /// killed and reaped here. The slot is then empty (`child` and `ready` cleared).
    pub(crate) fn detect(&mut self, i: usize, now: Instant) -> Option<Failure> {
        let live = Duration::from_secs_f64(self.cfg.liveness.liveness_timeout_s);
        let ready_to = Duration::from_secs_f64(self.cfg.liveness.ready_timeout_s);
        let slot = &mut self.slots[i];
        let child = slot.child.as_mut()?;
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
        }?;
        slot.child = None;
        slot.ready = false;
        Some(failure)
    }

    pub(crate) fn spawn_due(
        &mut self,
        now: Instant,
        resume: Option<&VehicleState>,
    ) -> Result<(), RunError> {
        for i in 0..self.slots.len() {
            if self.slots[i].child.is_none() && self.slots[i].restart_at.is_some_and(|t| t <= now) {
                // Only dynamics resumes from the state (`--resume`); every role's restart
                // takes the faults due after its cycle.
                self.spawn(i, resume)?;
            }
        }
        Ok(())
    }

    pub(crate) fn next_restart(&self) -> Option<Instant> {
        self.slots.iter().filter_map(|s| s.restart_at).min()
    }

    /// Waits for the children to exit after the stop tick; escalates to SIGTERM, then SIGKILL.
    pub(crate) fn stop_all(&mut self, grace: Duration) {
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
