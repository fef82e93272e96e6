//! The ROS 2 bridge's publisher (`uuv-ros2 --mode publish`, `[ros2] enabled`): a read-only
//! reader of the bus that publishes the sonar, the vehicle state and the commands on DDS. It is
//! not a process of the cycle (no slot in the child table, no health topic, no restart): the
//! cycle never waits for it, like the recorder, and its failure never stops the mission (it
//! is logged, with its exit status, at the end). It is started before the services, so it
//! reads the run from its first cycle, and stopped after them. `[ros2] input` puts the same
//! binary in the dynamics and/or sonar slot instead ([`crate::children`]).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::config::RuntimeConfig;
use crate::report::{RunError, file_err};

/// The running publisher.
pub(crate) struct Publisher {
    child: Option<Child>,
}

impl Publisher {
    /// Starts `uuv-ros2 --mode publish` with the run's environment, its log in
    /// `logs/ros2.log`, in its own process group.
    pub(crate) fn start(
        cfg: &RuntimeConfig,
        bin_dir: &Path,
        log_dir: &Path,
        env: &[(String, String)],
    ) -> Result<Self, RunError> {
        let path = bin_dir.join(&cfg.binaries.ros2);
        let log_path = log_dir.join("ros2.log");
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| file_err(&log_path, e))?;
        let log2 = log.try_clone().map_err(|e| file_err(&log_path, e))?;
        let mut cmd = Command::new(&path);
        cmd.args(cfg.ros2.args("publish", cfg.clock.time_scale))
            .envs(env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2);
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let child = cmd.spawn().map_err(|e| RunError::Spawn {
            role: "ros2",
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        tracing::info!(pid = child.id(), "ROS 2 publisher started");
        Ok(Self { child: Some(child) })
    }

    /// After the stop tick (on which it exits): waits up to `grace`, then SIGTERM, then
    /// SIGKILL a second later. Returns its exit status, when it failed, for the log.
    pub(crate) fn stop(&mut self, grace: Duration) -> Option<String> {
        let mut c = self.child.take()?;
        let deadline = Instant::now() + grace;
        let mut term_sent = false;
        loop {
            match c.try_wait() {
                Ok(Some(status)) if status.success() => return None,
                Ok(Some(status)) => return Some(status.to_string()),
                Err(e) => return Some(e.to_string()),
                Ok(None) => {}
            }
            let now = Instant::now();
            if now >= deadline && !term_sent {
                tracing::warn!("ROS 2 publisher did not stop: SIGTERM");
                // SAFETY: kill(2) with a pid we spawned and have not reaped yet.
                unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
                term_sent = true;
            } else if now >= deadline + Duration::from_secs(1) {
                tracing::warn!("ROS 2 publisher did not stop: SIGKILL");
                let _ = c.kill();
                let _ = c.wait();
                return Some("killed after the stop".into());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Publisher {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
