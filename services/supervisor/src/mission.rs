//! Mission bookkeeping: what the supervisor learns from the messages it drains. The current
//! cycle and whether it is complete, the mission's end (collision, out of map, target), the
//! state a restarted dynamics resumes from, the path length, one trace row per decision
//! (real guidance or fail-safe), the deadline misses, overruns and replays, and the per-stage
//! latencies behind the summary's statistics. Every buffer is sized at the start of the run.

use std::time::Instant;

use shared_types::ipc::{self, CHILD_ROLES};
use shared_types::realtime::prefault_spare;
use shared_types::{Guidance, HealthReport, ProcessRole, VehicleState, WorldStatus};

use crate::reactions::FaultLog;
use crate::report::{Outcome, STOPPED_BELOW_MPS, SpeedStats, StageStats, WakeStats};
use crate::stats::Samples;
use crate::trace::TraceRow;

/// Mission bookkeeping from the messages the supervisor drains.
pub(crate) struct Mission {
    pub(crate) time_limit_s: f64,
    pub(crate) cycle: u64,
    pub(crate) started: bool,
    pub(crate) tick_sent_at: Instant,
    pub(crate) cycle_complete: bool,
    pub(crate) end: Option<Outcome>,
    pub(crate) resume: Option<VehicleState>,
    pub(crate) last_state: Option<VehicleState>,
    /// Every new state with the path length up to it (preallocated), to cut the summary at
    /// the state where the mission ended: the services may integrate a few ticks more before
    /// the stop tick reaches them.
    pub(crate) track: Vec<(VehicleState, f64)>,
    pub(crate) end_time_s: Option<f64>,
    pub(crate) last_key: (u64, u32),
    pub(crate) path_length_m: f64,
    pub(crate) rows: Vec<TraceRow>,
    pub(crate) row: Option<TraceRow>,
    pub(crate) row_has_cmd: bool,
    pub(crate) misses: u64,
    pub(crate) overruns: u64,
    pub(crate) replays: u64,
    pub(crate) cycle_ns: Vec<u64>,
    pub(crate) stage_ns: Vec<[u64; STAGES]>,
    /// Per cycle: the wake-ups each child reported with it plus one ([`CHILD_ROLES`] order; 0:
    /// no report) and the supervisor's own.
    pub(crate) wakes: Vec<[u32; CHILD_ROLES.len() + 1]>,
    pub(crate) progress: bool,
    /// Faults seen and the reactions, for the summary.
    pub(crate) faults: FaultLog,
    /// Per role code: (pid of the last report, its rejected-input count, the counts of
    /// earlier processes of the role).
    rejected: [(u32, u64, u64); 8],
}

const STAGE_SONAR: usize = 0;
const STAGE_INFERENCE: usize = 1;
const STAGE_CONTROL: usize = 2;
const STAGE_DYNAMICS: usize = 3;
/// Off the critical path: not subtracted from the cycle in the overhead.
const STAGE_TRACKER: usize = 4;
const STAGES: usize = 5;
const CRITICAL_STAGES: usize = 4;

/// `v` with its reserved capacity made resident ([`prefault_spare`]): the mission's buffers
/// are sized for its longest run up front and filled a cycle at a time, so without this the
/// supervisor's memory would climb through every mission by first touches (and the cycle
/// would take their page faults).
fn resident<T>(mut v: Vec<T>) -> Vec<T> {
    prefault_spare(&mut v);
    v
}

/// `n` default values in resident memory (not `vec![0; n]`, whose zeroed allocation the kernel
/// maps lazily).
fn resident_zeroed<T: Clone + Default>(n: usize) -> Vec<T> {
    let mut v = resident(Vec::with_capacity(n));
    v.resize(n, T::default());
    v
}

impl Mission {
    /// A mission of at most `max_cycles` decisions, not started.
    pub(crate) fn new(time_limit_s: f64, max_cycles: usize, progress: bool) -> Self {
        Self {
            time_limit_s,
            cycle: 0,
            started: false,
            tick_sent_at: Instant::now(),
            cycle_complete: false,
            end: None,
            resume: None,
            last_state: None,
            track: resident(Vec::with_capacity(
                max_cycles * (shared_types::CONTROL_TICKS_PER_DECISION as usize + 1) + 16,
            )),
            end_time_s: None,
            last_key: (0, 0),
            path_length_m: 0.0,
            rows: resident(Vec::with_capacity(max_cycles)),
            row: None,
            row_has_cmd: false,
            misses: 0,
            overruns: 0,
            replays: 0,
            cycle_ns: resident_zeroed(max_cycles),
            stage_ns: resident_zeroed(max_cycles),
            wakes: resident_zeroed(max_cycles),
            progress,
            faults: FaultLog::new(),
            rejected: [(0, 0, 0); 8],
        }
    }

    /// Counts the inputs a child rejected (its report holds its process's running total) and
    /// records each increase as a fault.
    pub(crate) fn note_rejections(&mut self, rep: &HealthReport) {
        let Some(r) = self.rejected.get_mut(rep.role as usize) else { return };
        if r.0 != rep.pid {
            // A new process of the role (restart): its count starts again at 0.
            r.2 += r.1;
            r.1 = 0;
            r.0 = rep.pid;
        }
        if rep.rejected_inputs > r.1 {
            let n = rep.rejected_inputs - r.1;
            r.1 = rep.rejected_inputs;
            let role = ProcessRole::from_code(rep.role).map_or("?", ipc::role_name);
            self.faults.push(
                self.cycle,
                role,
                format!("{n} input(s) rejected (corrupt, stale or out of order)"),
                "sanitised or dropped by the receiver and counted, never used raw".into(),
            );
        }
    }

    /// Inputs a role's processes rejected in all, over its restarts.
    pub(crate) fn rejected_total(&self, role: ProcessRole) -> u64 {
        self.rejected.get(role as usize).map_or(0, |r| r.1 + r.2)
    }

    fn slot(v: &mut [[u64; STAGES]], cycle: u64) -> Option<&mut [u64; STAGES]> {
        let i = cycle as usize;
        if i < v.len() { Some(&mut v[i]) } else { None }
    }

    pub(crate) fn on_state(&mut self, v: &VehicleState) {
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

    pub(crate) fn on_guidance(&mut self, g: &Guidance) {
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
                self.faults.push(
                    g.cycle,
                    "inference",
                    "no guidance within the cycle budget".into(),
                    "control's fail-safe command (hold heading, slow down)".into(),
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

    pub(crate) fn on_health(&mut self, rep: &HealthReport) {
        self.note_rejections(rep);
        if rep.last_step_ns > 0
            && let Some(i) = CHILD_ROLES.iter().position(|r| *r as u32 == rep.role)
            && let Some(w) = self.wakes.get_mut(rep.cycle as usize)
        {
            w[i] = rep.wakes.saturating_add(1);
        }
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

    pub(crate) fn on_world(&mut self, w: &WorldStatus, now: Instant) {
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

    pub(crate) fn push_row(&mut self) {
        if let Some(r) = self.row.take()
            && self.row_has_cmd
        {
            self.rows.push(r);
        }
        self.row_has_cmd = false;
    }

    /// Cycle `cycle` starts now (its tick is being sent): a new cycle gets a new trace row; a
    /// replay of the current one keeps the row, whose command will be sent again.
    pub(crate) fn begin_cycle(&mut self, cycle: u64) {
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
    }

    /// Counts one wake of the supervisor's loop, for the cycle in flight.
    pub(crate) fn note_supervisor_wake(&mut self) {
        if self.started
            && let Some(w) = self.wakes.get_mut(self.cycle as usize)
        {
            w[CHILD_ROLES.len()] = w[CHILD_ROLES.len()].saturating_add(1);
        }
    }

    /// The medians of the wake-ups per cycle over the cycles every child reported.
    pub(crate) fn wake_stats(&self) -> WakeStats {
        let full: Vec<&[u32; CHILD_ROLES.len() + 1]> =
            self.wakes.iter().filter(|w| w[..CHILD_ROLES.len()].iter().all(|&n| n > 0)).collect();
        let median = |f: &dyn Fn(&[u32; CHILD_ROLES.len() + 1]) -> u32| {
            let mut v: Vec<u32> = full.iter().map(|w| f(w)).collect();
            // (the children's counts are stored plus one)
            v.sort_unstable();
            v.get(v.len() / 2).copied().unwrap_or(0)
        };
        let role = |r: ProcessRole| {
            let i = CHILD_ROLES.iter().position(|x| *x == r).unwrap_or(0);
            median(&|w| w[i] - 1)
        };
        WakeStats {
            sonar: role(ProcessRole::Sonar),
            dynamics: role(ProcessRole::Dynamics),
            tracker: role(ProcessRole::Tracker),
            inference: role(ProcessRole::Inference),
            control: role(ProcessRole::Control),
            supervisor: median(&|w| w[CHILD_ROLES.len()]),
            total: median(&|w| w.iter().sum::<u32>() - CHILD_ROLES.len() as u32),
            cycles: full.len() as u64,
        }
    }

    pub(crate) fn stats(&self) -> StageStats {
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
impl Mission {
    /// Commanded speed over the trace's decisions and actual surge speed over the states up to
    /// `end_time_s` (the mission's cut), with the time spent below [`STOPPED_BELOW_MPS`].
    pub(crate) fn speed(&self, end_time_s: f64) -> SpeedStats {
        let mut v = SpeedStats::default();
        let cmds = self.rows.iter().map(|r| r.speed_mps).filter(|s| s.is_finite());
        let (mut sum, mut min) = (0.0, f64::INFINITY);
        for c in cmds {
            v.decisions += 1;
            sum += c;
            min = min.min(c);
            v.commanded_stops += u64::from(c < STOPPED_BELOW_MPS);
        }
        if v.decisions > 0 {
            v.commanded_mean_mps = sum / v.decisions as f64;
            v.commanded_min_mps = min;
        }
        let (mut n, mut sum, mut lo, mut hi) = (0u64, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        let mut prev: Option<&VehicleState> = None;
        let states = self.track.iter().map(|(s, _)| s);
        for s in states.filter(|s| s.sim_time_s <= end_time_s + 1e-9 && s.u_mps.is_finite()) {
            n += 1;
            sum += s.u_mps;
            lo = lo.min(s.u_mps);
            hi = hi.max(s.u_mps);
            if let Some(p) = prev
                && p.u_mps < STOPPED_BELOW_MPS
            {
                v.stopped_s += (s.sim_time_s - p.sim_time_s).max(0.0);
            }
            prev = Some(s);
        }
        if n > 0 {
            v.actual_mean_mps = sum / n as f64;
            v.actual_min_mps = lo;
            v.actual_max_mps = hi;
        }
        v
    }

    /// The state the mission ended at and the path length up to it: the last recorded state
    /// at or before the end time (a timeout ends at the next decision time), so the few ticks
    /// the services integrate before the stop tick reaches them do not count.
    pub(crate) fn final_cut(&self, outcome: &Outcome) -> (VehicleState, f64) {
        let end_time = match outcome {
            Outcome::Timeout => Some(ipc::decision_time_s(self.cycle + 1)),
            _ => self.end_time_s,
        };
        let last = (self.last_state.unwrap_or_default(), self.path_length_m);
        let cut = match end_time {
            Some(t) => {
                self.track.iter().rev().find(|(v, _)| v.sim_time_s <= t).copied().unwrap_or(last)
            }
            None => last,
        };
        tracing::debug!(
            ?end_time,
            track = self.track.len(),
            final_t = cut.0.sim_time_s,
            "summary cut"
        );
        cut
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(role: ProcessRole, pid: u32, rejected_inputs: u64) -> HealthReport {
        HealthReport { role: role as u32, pid, rejected_inputs, ..Default::default() }
    }

    #[test]
    fn wake_ups_are_the_medians_of_the_cycles_every_child_reported() {
        let mut m = Mission::new(100.0, 10, false);
        let wake = |m: &mut Mission, role: ProcessRole, cycle: u64, wakes: u32| {
            m.on_health(&HealthReport {
                role: role as u32,
                cycle,
                wakes,
                last_step_ns: 1,
                ..Default::default()
            });
        };
        for k in 0..3u64 {
            m.begin_cycle(k);
            for _ in 0..=k {
                m.note_supervisor_wake();
            }
            for (i, r) in CHILD_ROLES.iter().enumerate() {
                // dynamics 10, 11, 12; the others their index, and 0 once (a cycle completed
                // in the wake of the previous one still counts as reported)
                let n = if *r == ProcessRole::Dynamics {
                    10 + k as u32
                } else {
                    i as u32 * (k as u32).min(1)
                };
                wake(&mut m, *r, k, n);
            }
        }
        // cycle 3: the tracker never reported, so the cycle is left out
        m.begin_cycle(3);
        for r in CHILD_ROLES.iter().filter(|r| **r != ProcessRole::Tracker) {
            wake(&mut m, *r, 3, 100);
        }
        // a heartbeat (no completed cycle yet: last_step_ns 0) is not a cycle's report
        m.on_health(&HealthReport {
            role: ProcessRole::Tracker as u32,
            cycle: 3,
            wakes: 7,
            ..Default::default()
        });
        let w = m.wake_stats();
        let idx = |r: ProcessRole| CHILD_ROLES.iter().position(|x| *x == r).expect("role") as u32;
        assert_eq!(w.cycles, 3);
        assert_eq!(w.dynamics, 11);
        assert_eq!(w.sonar, idx(ProcessRole::Sonar));
        assert_eq!(w.control, idx(ProcessRole::Control));
        assert_eq!(w.supervisor, 2);
        // per cycle: 10 + 0 + 1 / 11 + sum(i != dyn) + 2 / 12 + ... + 3: the middle one
        let others: u32 = (0..CHILD_ROLES.len() as u32).sum::<u32>() - idx(ProcessRole::Dynamics);
        assert_eq!(w.total, 11 + others + 2);
    }

    #[test]
    fn speed_counts_commands_states_up_to_the_cut_and_time_stopped() {
        let mut m = Mission::new(100.0, 10, false);
        for (k, cmd) in [4.0, 0.0, 2.0].into_iter().enumerate() {
            m.rows.push(TraceRow { cycle: k as u64, speed_mps: cmd, ..TraceRow::default() });
        }
        // 10 Hz states: 4 m/s, then 0.2 m/s (stopped) for 1 s, then 3 m/s; and one after the cut.
        let us = [4.0; 5].into_iter().chain([0.2; 10]).chain([3.0; 5]).chain([9.0]);
        for (i, u) in us.enumerate() {
            let s =
                VehicleState { sim_time_s: i as f64 * 0.1, u_mps: u, ..VehicleState::default() };
            m.track.push((s, 0.0));
        }
        let v = m.speed(1.95);
        assert_eq!((v.decisions, v.commanded_stops), (3, 1));
        assert!((v.commanded_mean_mps - 2.0).abs() < 1e-12 && v.commanded_min_mps == 0.0);
        assert_eq!((v.actual_min_mps, v.actual_max_mps), (0.2, 4.0));
        assert!((v.actual_mean_mps - (20.0 + 2.0 + 15.0) / 20.0).abs() < 1e-12, "{v:?}");
        assert!((v.stopped_s - 1.0).abs() < 1e-9, "{v:?}");
    }

    #[test]
    fn rejections_are_summed_over_restarts_and_each_increase_is_a_fault() {
        let mut m = Mission::new(40.0, 42, false);
        m.note_rejections(&report(ProcessRole::Inference, 10, 0));
        assert!(m.faults.events.is_empty(), "nothing rejected yet");
        m.note_rejections(&report(ProcessRole::Inference, 10, 80));
        m.note_rejections(&report(ProcessRole::Inference, 10, 80));
        m.note_rejections(&report(ProcessRole::Inference, 10, 81));
        // A restarted inference counts from 0 again; the run's total keeps the old count.
        m.note_rejections(&report(ProcessRole::Inference, 11, 2));
        m.note_rejections(&report(ProcessRole::Tracker, 12, 5));
        assert_eq!(m.rejected_total(ProcessRole::Inference), 83);
        assert_eq!(m.rejected_total(ProcessRole::Tracker), 5);
        assert_eq!(m.rejected_total(ProcessRole::Control), 0);
        let faults: Vec<(&str, &str)> =
            m.faults.events.iter().map(|e| (e.role.as_str(), e.fault.as_str())).collect();
        assert_eq!(faults.len(), 4, "{faults:?}");
        assert!(faults[0].1.starts_with("80 input(s)"), "{faults:?}");
        assert_eq!(
            faults[2],
            ("inference", "2 input(s) rejected (corrupt, stale or out of order)")
        );
        assert_eq!(faults[3].0, "tracker");
    }

    #[test]
    fn a_fail_safe_guidance_is_one_miss_and_one_fault_per_cycle() {
        let mut m = Mission::new(40.0, 42, false);
        m.begin_cycle(3);
        let g = Guidance { cycle: 3, fail_safe: 1, ..Default::default() };
        m.on_guidance(&g);
        m.on_guidance(&g);
        // Guidance of another cycle is not this cycle's.
        m.on_guidance(&Guidance { cycle: 2, fail_safe: 1, ..Default::default() });
        assert_eq!(m.misses, 1);
        assert_eq!(m.faults.events.len(), 1);
        assert_eq!(m.faults.events[0].cycle, 3);
    }
}
