//! The decision clock: it owns the clock topic's publisher and decides, on every wake of the
//! supervisor once all children are ready, whether a tick goes out. Real time: cycle k + 1 at
//! its due time (an incomplete cycle k is counted as an overrun); lockstep: as soon as cycle k
//! is complete, the cycle in flight replayed after a restart, and a stalled cycle (nothing
//! completed it within budget + liveness timeout) replayed by the watchdog. A replay is safe
//! because every service treats a repeated tick as "rerun this cycle".

use std::time::{Duration, Instant};

use shared_types::ipc::{self, Outbox};
use shared_types::{ClockMode, ClockTick};

use crate::mission::Mission;
use crate::recorder::{Msg, Recorder};
use crate::report::RunError;

/// What the clock did on one wake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Beat {
    /// Nothing due, or a tick went out.
    Running,
    /// The next cycle would start at or past the scenario's time limit.
    TimeLimit,
}

/// The decision clock of one run.
pub(crate) struct Clock {
    out: Outbox<ClockTick>,
    lockstep: bool,
    period: Duration,
    budget_ns: u64,
    /// A lockstep cycle not complete this long after its tick is replayed.
    stall: Duration,
    next_tick_at: Instant,
}

impl Clock {
    /// A clock publishing on `out`.
    pub(crate) fn new(
        out: Outbox<ClockTick>,
        lockstep: bool,
        period: Duration,
        budget: Duration,
        stall: Duration,
    ) -> Self {
        Self {
            out,
            lockstep,
            period,
            budget_ns: budget.as_nanos() as u64,
            stall,
            next_tick_at: Instant::now(),
        }
    }

    /// The longest the supervisor may sleep before the clock needs it (real time only).
    pub(crate) fn wait_limit(&self, m: &Mission, now: Instant) -> Option<Duration> {
        (!self.lockstep && m.started).then(|| self.next_tick_at.saturating_duration_since(now))
    }

    /// Sends whatever tick is due. `replay_needed`: a restarted child became ready since the
    /// last call (the lockstep cycle in flight must be replayed); cleared here.
    pub(crate) fn beat(
        &mut self,
        m: &mut Mission,
        replay_needed: &mut bool,
        recorder: &Recorder,
        now: Instant,
    ) -> Result<Beat, RunError> {
        if !m.started {
            self.tick(m, recorder, 0)?;
            self.next_tick_at = Instant::now() + self.period;
            *replay_needed = false;
            return Ok(Beat::Running);
        }
        if self.lockstep {
            if std::mem::take(replay_needed) && !m.cycle_complete {
                tracing::info!(cycle = m.cycle, "replaying the cycle interrupted by a restart");
                self.tick(m, recorder, m.cycle)?;
                return Ok(Beat::Running);
            }
            if !m.cycle_complete && now.duration_since(m.tick_sent_at) > self.stall {
                // Watchdog: nothing completed the cycle (no fault seen either).
                m.replays += 1;
                tracing::warn!(cycle = m.cycle, "cycle stalled: replaying it");
                m.faults.push(
                    m.cycle,
                    "supervisor",
                    "cycle not complete within budget + liveness timeout".into(),
                    "cycle replayed".into(),
                );
                self.tick(m, recorder, m.cycle)?;
                return Ok(Beat::Running);
            }
            if m.cycle_complete {
                return self.next_cycle(m, recorder);
            }
        } else if now >= self.next_tick_at {
            *replay_needed = false;
            if !m.cycle_complete {
                m.overruns += 1;
                tracing::warn!(cycle = m.cycle, "cycle not complete when the next tick was due");
                m.faults.push(
                    m.cycle,
                    "supervisor",
                    "cycle not complete when the next tick was due".into(),
                    "overrun counted; the next cycle starts on time".into(),
                );
                m.push_row();
            }
            if self.next_cycle(m, recorder)? == Beat::TimeLimit {
                return Ok(Beat::TimeLimit);
            }
            self.next_tick_at += self.period;
            if self.next_tick_at < now {
                self.next_tick_at = now + self.period;
            }
        }
        Ok(Beat::Running)
    }

    /// The stop tick (the stop flag set, for the current cycle).
    pub(crate) fn stop(&mut self, m: &Mission, recorder: &Recorder) -> Result<(), RunError> {
        let stop = ClockTick { stop: 1, ..self.message(m.cycle) };
        self.out.publish(stop)?;
        recorder.record(Msg::Clock(stop));
        Ok(())
    }

    fn next_cycle(&mut self, m: &mut Mission, recorder: &Recorder) -> Result<Beat, RunError> {
        let k = m.cycle + 1;
        if ipc::decision_time_s(k) >= m.time_limit_s {
            return Ok(Beat::TimeLimit);
        }
        self.tick(m, recorder, k)?;
        Ok(Beat::Running)
    }

    fn tick(&mut self, m: &mut Mission, recorder: &Recorder, cycle: u64) -> Result<(), RunError> {
        m.begin_cycle(cycle);
        let t = self.message(cycle);
        self.out.publish(t)?;
        recorder.record(Msg::Clock(t));
        Ok(())
    }

    fn message(&self, cycle: u64) -> ClockTick {
        ClockTick {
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
        }
    }
}
