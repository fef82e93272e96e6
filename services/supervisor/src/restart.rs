//! The restart decision: one place decides whether a failed child comes back and when.
//!
//! Policy as configuration (after dora's fault tolerance): `never | on-failure | always`, at
//! most `max_restarts` within a sliding `window_s`, and a backoff doubling from
//! `backoff_initial_s` up to `backoff_max_s` with each restart still in the window.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::config::{RestartConfig, RestartPolicy};

/// Why a child stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// It exited with status 0 on its own.
    CleanExit,
    /// It exited with a non-zero status.
    Crashed(i32),
    /// A signal ended it.
    Killed(i32),
    /// No health report past the liveness timeout (the supervisor killed it).
    Hung,
    /// It did not become ready in time (the supervisor killed it).
    NotReady,
}

impl Failure {
    /// A short description for error lines (`exit code 1`, `killed by signal 9`, ...).
    pub fn describe(self) -> String {
        match self {
            Failure::CleanExit => "exited with code 0".into(),
            Failure::Crashed(c) => format!("exit code {c}"),
            Failure::Killed(s) => format!("killed by signal {s}"),
            Failure::Hung => "hung: no health report past the liveness timeout".into(),
            Failure::NotReady => "not ready within ready_timeout_s".into(),
        }
    }
}

/// What to do about a failed child.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Start it again after this delay.
    Restart(Duration),
    /// Give up: the mission is aborted.
    GiveUp(GiveUpReason),
}

/// Why the supervisor gave up on a child.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GiveUpReason {
    /// The policy does not restart this kind of stop.
    Policy,
    /// Too many restarts within the window.
    TooManyRestarts,
}

/// Restart history of one child.
#[derive(Debug, Clone, Default)]
pub struct RestartTracker {
    history: VecDeque<Instant>,
    total: u32,
}

impl RestartTracker {
    /// A child that never restarted.
    pub fn new() -> Self {
        Self::default()
    }

    /// Restarts so far.
    pub fn total(&self) -> u32 {
        self.total
    }

    /// Decides about a stop at `now`, recording the restart if there is one.
    pub fn decide(&mut self, cfg: &RestartConfig, failure: Failure, now: Instant) -> Decision {
        let restartable = match cfg.policy {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => failure != Failure::CleanExit,
            RestartPolicy::Always => true,
        };
        if !restartable {
            return Decision::GiveUp(GiveUpReason::Policy);
        }
        let window = Duration::from_secs_f64(cfg.window_s);
        while let Some(&t) = self.history.front() {
            if now.duration_since(t) > window {
                self.history.pop_front();
            } else {
                break;
            }
        }
        let recent = self.history.len() as u32;
        if recent >= cfg.max_restarts {
            return Decision::GiveUp(GiveUpReason::TooManyRestarts);
        }
        let delay = (cfg.backoff_initial_s * 2f64.powi(recent as i32)).min(cfg.backoff_max_s);
        self.history.push_back(now);
        self.total += 1;
        Decision::Restart(Duration::from_secs_f64(delay))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(policy: RestartPolicy) -> RestartConfig {
        RestartConfig {
            policy,
            max_restarts: 3,
            window_s: 10.0,
            backoff_initial_s: 0.5,
            backoff_max_s: 1.5,
        }
    }

    #[test]
    fn backoff_doubles_up_to_the_cap_then_gives_up() {
        let c = cfg(RestartPolicy::OnFailure);
        let mut t = RestartTracker::new();
        let t0 = Instant::now();
        let d: Vec<Decision> = (0..4)
            .map(|i| t.decide(&c, Failure::Crashed(1), t0 + Duration::from_secs(i)))
            .collect();
        assert_eq!(d[0], Decision::Restart(Duration::from_millis(500)));
        assert_eq!(d[1], Decision::Restart(Duration::from_millis(1000)));
        assert_eq!(d[2], Decision::Restart(Duration::from_millis(1500)));
        assert_eq!(d[3], Decision::GiveUp(GiveUpReason::TooManyRestarts));
        assert_eq!(t.total(), 3);
        // After the window slid past the old restarts, the budget is back.
        assert_eq!(
            t.decide(&c, Failure::Hung, t0 + Duration::from_secs(30)),
            Decision::Restart(Duration::from_millis(500))
        );
    }

    #[test]
    fn policies_decide_which_stops_restart() {
        let now = Instant::now();
        let mut t = RestartTracker::new();
        assert_eq!(
            t.decide(&cfg(RestartPolicy::Never), Failure::Killed(9), now),
            Decision::GiveUp(GiveUpReason::Policy)
        );
        assert_eq!(
            t.decide(&cfg(RestartPolicy::OnFailure), Failure::CleanExit, now),
            Decision::GiveUp(GiveUpReason::Policy)
        );
        assert!(matches!(
            t.decide(&cfg(RestartPolicy::Always), Failure::CleanExit, now),
            Decision::Restart(_)
        ));
        assert!(matches!(
            t.decide(&cfg(RestartPolicy::OnFailure), Failure::NotReady, now),
            Decision::Restart(_)
        ));
    }
}
