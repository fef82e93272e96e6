//! The message census of one run: every message of its MCAP recording counted per topic and
//! cycle, against what the cycle's message flow publishes (see the crate docs), to show that
//! nothing was lost or duplicated between the services and the file.
//!
//! What one complete decision cycle `k` leaves in the recording: one clock tick (the mission's
//! last cycle also its stop tick), one sonar frame, one guidance, one obstacle-track list,
//! [`CONTROL_TICKS_PER_DECISION`] actuations (ticks `0..10`) and one more vehicle state and
//! world status than that (ticks `0..=10`). Every health report carries its process's
//! sequence number, increasing by one from 1: the recorded reports of one process must have
//! no gap and no repeat. These rules read the raw `uuv/...` channels; the Foxglove channels
//! the same bus messages are also encoded on (`crate::channels`) count in the file's total only.
//!
//! Rules (each violation is one line of [`Census::lost`] or [`Census::duplicated`]):
//! - every cycle `0..cycles` has exactly one clock tick (and the stop tick is there);
//! - no message key repeats: (topic, cycle, tick) for the 10 Hz topics, (topic, cycle) for
//!   the others (world status: one per vehicle state, so (cycle, position); guidance: (cycle,
//!   fail-safe), since a cycle whose guidance missed the budget has the controller's fail-safe
//!   record and may also have the policy's late one);
//! - a cycle that is neither the last one (the mission may end within it) nor a cycle with a
//!   fault event (an overrun, a restart: that cycle is abandoned or redone, by design) is
//!   complete;
//! - the recording holds as many messages as the summary says were written, and the recorder
//!   dropped and lost none;
//! - health sequence numbers are consecutive per process, from 1.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use shared_types::CONTROL_TICKS_PER_DECISION;

/// One recorded message: topic and JSON.
#[derive(Debug, Clone)]
pub struct Message {
    /// Topic (`uuv/guidance`, ...).
    pub topic: String,
    /// The JSON message.
    pub value: serde_json::Value,
}

/// The result of a census.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Census {
    /// Messages in the recording.
    pub messages: u64,
    /// Cycles that ticked.
    pub cycles: u64,
    /// Cycles exempt from completeness (fault cycles and the last cycle).
    pub exempt_cycles: Vec<u64>,
    /// Health reports checked (all processes).
    pub health_reports: u64,
    /// Every missing message or count mismatch, one line each.
    pub lost: Vec<String>,
    /// Every repeated message key, one line each.
    pub duplicated: Vec<String>,
}

impl Census {
    /// Whether nothing was lost or duplicated.
    pub fn clean(&self) -> bool {
        self.lost.is_empty() && self.duplicated.is_empty()
    }
}

/// Failure to read a recording.
#[derive(Debug, thiserror::Error)]
pub enum CensusError {
    /// The file could not be read.
    #[error("cannot read recording {path}: {detail}")]
    Read {
        /// File.
        path: String,
        /// OS or MCAP error.
        detail: String,
    },
}

/// Every message of an MCAP recording; a truncated or malformed file, or a message that is not
/// JSON, is an error naming the file.
pub fn read_recording(path: &Path) -> Result<Vec<Message>, CensusError> {
    let err = |detail: String| CensusError::Read { path: path.display().to_string(), detail };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| err(e.to_string()))?;
    let mut out = Vec::new();
    for m in stream {
        let m = m.map_err(|e| err(e.to_string()))?;
        let value = serde_json::from_slice(&m.data).map_err(|e| {
            err(format!("message {} on {} is not JSON: {e}", out.len(), m.channel.topic))
        })?;
        out.push(Message { topic: m.channel.topic.clone(), value });
    }
    Ok(out)
}

/// What the summary says about the run, for the census.
#[derive(Debug, Clone, Default)]
pub struct RunFacts {
    /// Cycles started (`Summary::cycles`).
    pub cycles: u64,
    /// Messages written (`Summary::recorded`).
    pub recorded: u64,
    /// Messages the recorder dropped.
    pub dropped: u64,
    /// Messages taken but not in the file.
    pub lost_in_recorder: u64,
    /// Cycles with a fault event (`Summary::faults`).
    pub fault_cycles: BTreeSet<u64>,
}

/// Per-cycle topics and how many messages a complete cycle has on each.
const PER_CYCLE: [(&str, usize); 6] = [
    ("uuv/vehicle_state", CONTROL_TICKS_PER_DECISION as usize + 1),
    ("uuv/world_status", CONTROL_TICKS_PER_DECISION as usize + 1),
    ("uuv/actuation", CONTROL_TICKS_PER_DECISION as usize),
    ("uuv/sonar_frame", 1),
    ("uuv/guidance", 1),
    ("uuv/obstacle_tracks", 1),
];

/// Counts the messages of a run against its cycles (the rules of the module docs).
pub fn census(messages: &[Message], facts: &RunFacts) -> Census {
    let mut c = Census { messages: messages.len() as u64, ..Census::default() };
    if c.messages != facts.recorded {
        c.lost.push(format!(
            "the file holds {} messages, the summary says {} were written",
            c.messages, facts.recorded
        ));
    }
    if facts.dropped > 0 {
        c.lost.push(format!("the recorder dropped {} messages (queue full)", facts.dropped));
    }
    if facts.lost_in_recorder > 0 {
        c.lost.push(format!(
            "{} messages taken by the recorder are not in the file",
            facts.lost_in_recorder
        ));
    }
    let cycle_of = |v: &serde_json::Value| v.get("cycle").and_then(|c| c.as_u64());
    // Clock: one tick per cycle, plus the stop tick.
    let mut ticks: BTreeMap<u64, u32> = BTreeMap::new();
    let mut stops = 0u32;
    // Per topic: count per cycle, and the keys seen (cycle, tick or position).
    let mut counts: HashMap<&str, BTreeMap<u64, usize>> = HashMap::new();
    let mut keys: HashMap<&str, HashMap<(u64, u64), u32>> = HashMap::new();
    let mut health: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for m in messages {
        let t = m.topic.as_str();
        if t == "uuv/health" {
            if let (Some(pid), Some(seq)) = (
                m.value.get("pid").and_then(|p| p.as_u64()),
                m.value.get("seq").and_then(|s| s.as_u64()),
            ) {
                health.entry(pid).or_default().push(seq);
            } else {
                c.lost.push(format!("a health report without pid or seq: {}", m.value));
            }
            continue;
        }
        let Some(k) = cycle_of(&m.value) else { continue };
        if t == "uuv/clock" {
            let stop = m.value.get("stop");
            if stop.and_then(|s| s.as_bool()) == Some(true)
                || stop.and_then(|s| s.as_u64()) == Some(1)
            {
                stops += 1;
            } else {
                *ticks.entry(k).or_default() += 1;
            }
            continue;
        }
        let Some(&(name, _)) = PER_CYCLE.iter().find(|(n, _)| *n == t) else { continue };
        let n = counts.entry(name).or_default().entry(k).or_default();
        // The 10 Hz topics carry their tick; world status is one per state, in order; a
        // guidance is the policy's or the controller's fail-safe record of a missed budget
        // (both may exist for one cycle: the policy's came late, and was not applied).
        let sub = match m.value.get("tick").and_then(|x| x.as_u64()) {
            Some(tick) => tick,
            None if name == "uuv/world_status" => *n as u64,
            None if name == "uuv/guidance" => {
                u64::from(m.value.get("fail_safe").and_then(|f| f.as_bool()) == Some(true))
            }
            None => 0,
        };
        *n += 1;
        *keys.entry(name).or_default().entry((k, sub)).or_default() += 1;
    }
    c.cycles = facts.cycles;
    for k in 0..facts.cycles {
        match ticks.get(&k).copied().unwrap_or(0) {
            1 => {}
            0 => c.lost.push(format!("cycle {k}: no clock tick")),
            n => c.duplicated.push(format!("cycle {k}: {n} clock ticks")),
        }
    }
    if let Some((&k, _)) = ticks.range(facts.cycles..).next() {
        c.duplicated
            .push(format!("a clock tick of cycle {k}, beyond the {} cycles run", facts.cycles));
    }
    if facts.cycles > 0 && stops != 1 {
        c.lost.push(format!("{stops} stop ticks (one expected)"));
    }
    for (&name, ks) in &keys {
        for (&(k, sub), &n) in ks {
            if n > 1 {
                c.duplicated.push(format!("{name} cycle {k} tick {sub}: {n} copies"));
            }
        }
    }
    let last = facts.cycles.saturating_sub(1);
    let exempt = |k: u64| k == last || facts.fault_cycles.contains(&k);
    c.exempt_cycles = (0..facts.cycles).filter(|&k| exempt(k)).collect();
    for (name, want) in PER_CYCLE {
        let per = counts.get(name);
        for k in (0..facts.cycles).filter(|&k| !exempt(k)) {
            let got = per.and_then(|p| p.get(&k)).copied().unwrap_or(0);
            if got < want {
                c.lost.push(format!("{name} cycle {k}: {got} of {want} messages"));
            }
        }
        // World status has no tick to key on: more than a cycle's share is a duplicate.
        if name == "uuv/world_status" {
            for (&k, &got) in per.into_iter().flatten() {
                if got > want {
                    c.duplicated.push(format!("{name} cycle {k}: {got} of {want} messages"));
                }
            }
        }
    }
    for (pid, seqs) in &health {
        c.health_reports += seqs.len() as u64;
        if seqs.first() != Some(&1) {
            c.lost.push(format!(
                "health of pid {pid}: the first recorded report is {:?}, not 1",
                seqs.first()
            ));
        }
        for w in seqs.windows(2) {
            if w[1] == w[0] {
                c.duplicated.push(format!("health of pid {pid}: report {} twice", w[0]));
            } else if w[1] != w[0] + 1 {
                c.lost.push(format!(
                    "health of pid {pid}: reports {}..{} missing",
                    w[0] + 1,
                    w[1] - 1
                ));
            }
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn msg(topic: &str, value: serde_json::Value) -> Message {
        Message { topic: topic.into(), value }
    }

    /// A run of `cycles` complete cycles and two processes' health reports.
    fn run(cycles: u64) -> Vec<Message> {
        let mut v = Vec::new();
        for k in 0..cycles {
            v.push(msg("uuv/clock", json!({"cycle": k, "stop": false})));
            for t in 0..=10 {
                v.push(msg("uuv/vehicle_state", json!({"cycle": k, "tick": t})));
                v.push(msg("uuv/world_status", json!({"cycle": k})));
            }
            for t in 0..10 {
                v.push(msg("uuv/actuation", json!({"cycle": k, "tick": t})));
            }
            for t in ["uuv/sonar_frame", "uuv/guidance", "uuv/obstacle_tracks"] {
                v.push(msg(t, json!({"cycle": k})));
            }
        }
        v.push(msg("uuv/clock", json!({"cycle": cycles - 1, "stop": true})));
        for pid in [10, 11] {
            for s in 1..=5 {
                v.push(msg("uuv/health", json!({"pid": pid, "seq": s})));
            }
        }
        v
    }

    fn facts(m: &[Message], cycles: u64) -> RunFacts {
        RunFacts { cycles, recorded: m.len() as u64, ..RunFacts::default() }
    }

    #[test]
    fn a_complete_run_is_clean() {
        let m = run(5);
        let c = census(&m, &facts(&m, 5));
        assert!(c.clean(), "{c:?}");
        assert_eq!(c.health_reports, 10);
        assert_eq!(c.exempt_cycles, vec![4]);
    }

    #[test]
    fn a_missing_actuation_is_lost_unless_the_cycle_had_a_fault() {
        let mut m = run(5);
        let i = m
            .iter()
            .position(|x| {
                x.topic == "uuv/actuation" && x.value["cycle"] == 2 && x.value["tick"] == 7
            })
            .unwrap();
        m.remove(i);
        let f = facts(&m, 5);
        let c = census(&m, &f);
        assert_eq!(c.lost, vec!["uuv/actuation cycle 2: 9 of 10 messages".to_string()]);
        let mut f = f;
        f.fault_cycles.insert(2);
        assert!(census(&m, &f).clean());
    }

    #[test]
    fn a_late_guidance_beside_the_fail_safe_record_is_not_a_duplicate() {
        let mut m = run(5);
        m.push(msg("uuv/guidance", json!({"cycle": 2, "fail_safe": true})));
        let c = census(&m, &facts(&m, 5));
        assert!(c.clean(), "{c:?}");
        m.push(msg("uuv/guidance", json!({"cycle": 2, "fail_safe": true})));
        assert_eq!(census(&m, &facts(&m, 5)).duplicated.len(), 1);
    }

    #[test]
    fn a_repeated_message_is_a_duplicate_even_in_a_fault_cycle() {
        let mut m = run(5);
        m.push(msg("uuv/guidance", json!({"cycle": 3})));
        m.push(msg("uuv/vehicle_state", json!({"cycle": 1, "tick": 4})));
        m.push(msg("uuv/world_status", json!({"cycle": 0})));
        let mut f = facts(&m, 5);
        f.fault_cycles.insert(3);
        let c = census(&m, &f);
        assert_eq!(c.duplicated.len(), 3, "{c:?}");
        assert!(c.lost.is_empty());
    }

    #[test]
    fn a_health_gap_or_repeat_and_the_recorder_counts_are_reported() {
        let mut m = run(3);
        let i = m.iter().position(|x| x.topic == "uuv/health" && x.value["seq"] == 3).unwrap();
        m[i] = msg("uuv/health", json!({"pid": 10, "seq": 2}));
        let j = m.iter().rposition(|x| x.topic == "uuv/health" && x.value["seq"] == 3).unwrap();
        m.remove(j);
        let mut f = facts(&m, 3);
        f.recorded += 1;
        f.dropped = 2;
        let c = census(&m, &f);
        assert_eq!(c.duplicated, vec!["health of pid 10: report 2 twice".to_string()]);
        assert_eq!(c.lost.len(), 4, "{c:?}");
        assert!(c.lost.iter().any(|l| l.contains("reports 3..3 missing")));
        assert!(c.lost.iter().any(|l| l.contains("dropped 2")));
    }

    #[test]
    fn a_missing_or_double_tick_and_a_missing_stop_are_reported() {
        let mut m = run(4);
        let i = m.iter().position(|x| x.topic == "uuv/clock" && x.value["cycle"] == 1).unwrap();
        m.remove(i);
        m.retain(|x| !(x.topic == "uuv/clock" && x.value["stop"] == true));
        m.push(msg("uuv/clock", json!({"cycle": 2, "stop": false})));
        let c = census(&m, &facts(&m, 4));
        assert!(c.lost.contains(&"cycle 1: no clock tick".to_string()), "{c:?}");
        assert!(c.lost.contains(&"0 stop ticks (one expected)".to_string()));
        assert_eq!(c.duplicated, vec!["cycle 2: 2 clock ticks".to_string()]);
    }
}
