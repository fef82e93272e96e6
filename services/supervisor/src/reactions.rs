//! Fault reactions: the one place that decides what a stopped child means for the run (after
//! copper-rs's monitor, where every task error goes to one monitor that returns a decision).
//!
//! A child that stopped before it ever reported ready at its first start is a start-up error
//! (its own error line, exit 1, no restart); any later stop goes to the restart policy
//! ([`crate::restart`]): a restart after the backoff, or the mission aborted when the policy
//! gives up. Detection (exit, hang, ready timeout) is the child table's
//! ([`crate::children::Children::detect`]).

use std::time::Instant;

use shared_types::ipc::{RunIpc, role_name};

use crate::children::Children;
use crate::report::{FaultEvent, RunError, child_error_line};
use crate::restart::{Decision, Failure};

/// The fault events of a run, for the summary: bounded, so a fault storm cannot grow it
/// without limit (events past the capacity are counted).
#[derive(Debug)]
pub(crate) struct FaultLog {
    pub(crate) events: Vec<FaultEvent>,
    pub(crate) left_out: u64,
}

impl FaultLog {
    const CAPACITY: usize = 4096;

    pub(crate) fn new() -> Self {
        Self { events: Vec::with_capacity(64), left_out: 0 }
    }

    /// Records a fault and its reaction.
    pub(crate) fn push(&mut self, cycle: u64, role: &str, fault: String, reaction: String) {
        if self.events.len() < Self::CAPACITY {
            self.events.push(FaultEvent { cycle, role: role.to_string(), fault, reaction });
        } else {
            self.left_out += 1;
        }
    }
}

/// What the run does after the children were checked.
#[derive(Debug)]
pub(crate) enum Verdict {
    /// Every child is running or has a restart scheduled.
    Continue,
    /// A child failed before its first ready: the run stops with this error (exit 1).
    StartUp(RunError),
    /// The restart policy gave up on a child: the mission is aborted with this reason.
    Abort(String),
}

/// Checks every child and reacts to each one that stopped.
pub(crate) fn check(
    children: &mut Children,
    run: &RunIpc,
    now: Instant,
    log: &mut FaultLog,
    cycle: u64,
) -> Verdict {
    // A child that lost what it drives from outside the set (the MAVLink bridge: the vehicle's
    // heartbeat) is in its safe state and cannot be restarted out of it: abort.
    let mavlink = children.cfg.mavlink.enabled;
    if let Some(slot) = children.slots.iter().find(|s| s.faulted) {
        let role = role_name(slot.role);
        let hold = "the vehicle was told to hold (zero velocity, last heading); mission aborted";
        let (what, then) = if mavlink && slot.role == shared_types::ProcessRole::Dynamics {
            (
                format!(
                    "vehicle lost: the MAVLink bridge reports Faulted (no HEARTBEAT for more than \
                     {} s, or the vehicle left GUIDED or was disarmed; its log says which)",
                    children.cfg.mavlink.heartbeat_timeout_s
                ),
                hold,
            )
        } else if children.cfg.ros2.takes(match slot.role {
            shared_types::ProcessRole::Dynamics => "odom",
            shared_types::ProcessRole::Sonar => "scan",
            _ => "",
        }) {
            let kind = if slot.role == shared_types::ProcessRole::Dynamics {
                "Odometry"
            } else {
                "LaserScan"
            };
            (
                format!(
                    "vehicle lost: the ROS 2 bridge reports Faulted (no valid {kind} for more than \
                     {} s; its log names the topic)",
                    children.cfg.ros2.input_timeout_s
                ),
                "no more states or frames from ROS 2; mission aborted",
            )
        } else {
            ("reports Faulted".to_string(), hold)
        };
        log.push(cycle, role, what.clone(), then.into());
        return Verdict::Abort(format!("{role}: {what}"));
    }
    if children.external {
        children.check_external(now, run);
        return Verdict::Continue;
    }
    for i in 0..children.slots.len() {
        let Some(failure) = children.detect(i, now) else { continue };
        // Remove what the dead process left in shared memory; iceoryx2 then wakes the
        // listeners of its services with the dead-notifier event.
        match run.cleanup_dead_nodes() {
            Ok(names) if !names.is_empty() => {
                tracing::info!(?names, "stale resources of dead nodes removed")
            }
            _ => {}
        }
        let log_file = children.log_path(children.slots[i].role);
        let progress = children.progress;
        let cfg_restart = children.cfg.restart.clone();
        let slot = &mut children.slots[i];
        let role = role_name(slot.role);
        tracing::warn!(role, pid = slot.pid, ?failure, "child stopped");
        let mut what = failure.describe();
        if matches!(failure, Failure::Crashed(_) | Failure::Killed(_)) {
            what = format!("{what}; its log: {}", child_error_line(&log_file));
        }
        if !slot.ever_ready && slot.starts == 1 {
            log.push(cycle, role, what, "start-up error: the run stops (exit 1)".into());
            // Never ready at its first start: a start-up error, not a fault to restart.
            return Verdict::StartUp(RunError::StartUp {
                role,
                failure: failure.describe(),
                line: child_error_line(&log_file),
                log: log_file.display().to_string(),
            });
        }
        if progress {
            println!("child {} (pid {}) stopped: {:?}", role, slot.pid, failure);
        }
        match slot.tracker.decide(&cfg_restart, failure, now) {
            Decision::Restart(delay) => {
                tracing::info!(role, ?delay, "restart scheduled");
                slot.restart_at = Some(now + delay);
                let reaction = format!(
                    "restart {} after {} ms; the cycle in flight is replayed",
                    slot.tracker.total(),
                    delay.as_millis()
                );
                log.push(cycle, role, what, reaction);
            }
            Decision::GiveUp(reason) => {
                log.push(cycle, role, what, format!("restart policy gives up ({reason:?}): abort"));
                return Verdict::Abort(format!(
                    "{role} stopped ({failure:?}); restart policy gives up ({reason:?})"
                ));
            }
        }
    }
    Verdict::Continue
}
