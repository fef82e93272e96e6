//! Evaluation of a policy: the paper's statistical experiment (Table 1: random maps with 30 /
//! 50 / 80 obstacles) and any folder of scenario files.
//!
//! Missions run in parallel with rayon, one mission per task, each mission single-threaded
//! (the CNN takes its batch-1 path inside the mission loop), so a decision time is the time one
//! core spent in the policy. The summary reports the paper's three columns (success, average
//! decision time, average path cost) and what they hide: how the failures ended, how much and
//! how often the policy turns, and how close it came to an obstacle.
//!
//! Metric definitions (also in docs/evaluation.md):
//! - *success*: the mission ended `Reached`;
//! - *decision time*: wall-clock nanoseconds of `decide()` per decision, measured by the mission
//!   loop; the group figure is the mean over all decisions of all missions;
//! - *path cost*: length of the travelled path, mean over the successful missions only;
//! - *mean |yaw change|*: mean of `|yaw_delta_rad|` over all commands, degrees;
//! - *yaw reversals per km*: sign changes between consecutive commands whose `|yaw_delta|` is at
//!   more than [`REVERSAL_DEADBAND_DEG`], summed over missions and divided by the kilometres travelled;
//! - *closest approach*: the smallest hull-to-obstacle clearance seen (at every 10 Hz tick).

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use uuv_sonar::scenario::{Scenario, learning_map};
use uuv_sonar::world::World;

use crate::figures::{EvalBar, TrackPanel};
use crate::foresight::{CollisionAnalysis, ForesightCounts, analyse_collision};
use crate::mission::{MissionPolicy, MissionResult, MissionSetup, Outcome, run_mission};
use crate::shard::{Shard, fnv1a64_json, shard_order};

/// Commands with a `|yaw_delta|` up to this are ignored when counting reversals: a policy that
/// dithers by a fraction of a degree around straight ahead is not swinging.
pub const REVERSAL_DEADBAND_DEG: f64 = 0.5;

/// The paper's Table 1, for comparison in the written report: (obstacles, success %,
/// average time-consumption ms, average path cost m).
pub const PAPER_TABLE1: [(usize, f64, f64, f64); 3] =
    [(30, 100.0, 142.66, 1006.5), (50, 99.0, 143.52, 1029.33), (80, 95.0, 145.36, 1051.17)];

/// How a mission ended (the mission loop's outcome, in a serialisable form).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// The vehicle reached the target circle.
    Reached,
    /// The hull touched an obstacle.
    Collision,
    /// The vehicle left the map.
    OutOfMap,
    /// The scenario's time limit passed first.
    Timeout,
}

impl From<Outcome> for EndReason {
    fn from(o: Outcome) -> Self {
        match o {
            Outcome::Reached => EndReason::Reached,
            Outcome::Collision => EndReason::Collision,
            Outcome::OutOfMap => EndReason::OutOfMap,
            Outcome::Timeout => EndReason::Timeout,
        }
    }
}

impl EndReason {
    /// Lower-case label used in tables and file names.
    pub fn label(self) -> &'static str {
        match self {
            EndReason::Reached => "reached",
            EndReason::Collision => "collision",
            EndReason::OutOfMap => "out_of_map",
            EndReason::Timeout => "timeout",
        }
    }
}

/// What one mission contributes to the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionRecord {
    /// Group the mission belongs to (e.g. `30 obstacles` or the scenario folder name).
    pub group: String,
    /// Scenario name (map seed for random maps).
    pub scenario: String,
    /// Number of obstacles on the map.
    pub obstacles: usize,
    /// Seed the map was generated from, if it is a random map.
    pub map_seed: Option<u64>,
    /// How the mission ended.
    pub outcome: EndReason,
    /// Simulated duration, seconds.
    pub duration_s: f64,
    /// Length of the travelled path, metres.
    pub path_length_m: f64,
    /// Number of decisions taken.
    pub decisions: usize,
    /// Mean decision time, nanoseconds.
    pub mean_decision_ns: f64,
    /// Largest decision time, nanoseconds.
    pub max_decision_ns: u64,
    /// Sum of `|yaw_delta|` over the commands, degrees.
    pub sum_abs_yaw_delta_deg: f64,
    /// Sign changes between consecutive significant yaw commands.
    pub yaw_reversals: usize,
    /// Smallest hull-to-obstacle clearance seen, metres.
    pub min_clearance_m: f64,
    /// For a collision analysed with `--analyse-collisions`: what hit the vehicle and whether
    /// it could have been foreseen ([`crate::foresight`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub collision: Option<CollisionAnalysis>,
    /// Lowest surge speed at a decision, m/s (a policy that stopped: below 0.5 m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_speed_mps: Option<f64>,
    /// Median and 99th percentile of the mission's decision times, nanoseconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decision_ns_p50_p99: Option<[u64; 2]>,
}

/// Counts sign changes between consecutive commands with `|yaw_delta| > deadband`.
pub fn count_reversals(yaw_deltas_rad: &[f64], deadband_deg: f64) -> usize {
    let deadband = deadband_deg.to_radians();
    let mut last_sign = 0.0_f64;
    let mut count = 0;
    for &d in yaw_deltas_rad {
        if d.abs() <= deadband || !d.is_finite() {
            continue;
        }
        let s = d.signum();
        if last_sign != 0.0 && s != last_sign {
            count += 1;
        }
        last_sign = s;
    }
    count
}

impl MissionRecord {
    /// Builds the metrics of one mission from its per-decision commands and timings.
    pub fn from_parts(
        group: &str,
        scenario: &str,
        obstacles: usize,
        map_seed: Option<u64>,
        outcome: EndReason,
        duration_s: f64,
        path_length_m: f64,
        min_clearance_m: f64,
        yaw_deltas_rad: &[f64],
        decision_ns: &[u64],
    ) -> Self {
        let decisions = yaw_deltas_rad.len();
        let mean_decision_ns = if decision_ns.is_empty() {
            0.0
        } else {
            decision_ns.iter().map(|&n| n as f64).sum::<f64>() / decision_ns.len() as f64
        };
        MissionRecord {
            group: group.to_string(),
            scenario: scenario.to_string(),
            obstacles,
            map_seed,
            outcome,
            duration_s,
            path_length_m,
            decisions,
            mean_decision_ns,
            max_decision_ns: decision_ns.iter().copied().max().unwrap_or(0),
            sum_abs_yaw_delta_deg: yaw_deltas_rad.iter().map(|d| d.abs().to_degrees()).sum(),
            yaw_reversals: count_reversals(yaw_deltas_rad, REVERSAL_DEADBAND_DEG),
            min_clearance_m,
            collision: None,
            min_speed_mps: None,
            decision_ns_p50_p99: None,
        }
    }
}

/// One row of the summary table: a group of missions (an obstacle count, or a scenario folder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupSummary {
    /// Group label.
    pub group: String,
    /// Obstacle count of the group when all its maps share one, else `None`.
    pub obstacles: Option<usize>,
    /// Missions run.
    pub missions: usize,
    /// Missions that reached the target.
    pub reached: usize,
    /// Missions that ended in a collision.
    pub collisions: usize,
    /// Missions that left the map.
    pub out_of_map: usize,
    /// Missions that ran out of time.
    pub timeouts: usize,
    /// `reached / missions`, percent.
    pub success_pct: f64,
    /// Mean decision time over all decisions, milliseconds.
    pub mean_decision_ms: f64,
    /// Largest single decision time, milliseconds.
    pub max_decision_ms: f64,
    /// Mean path length of the successful missions, metres (`None` when none succeeded).
    pub mean_path_cost_m: Option<f64>,
    /// Mean `|yaw change|` per decision over all decisions, degrees.
    pub mean_abs_yaw_delta_deg: f64,
    /// Yaw reversals per kilometre travelled (all missions).
    pub yaw_reversals_per_km: f64,
    /// Smallest clearance over all missions, metres.
    pub min_clearance_m: f64,
    /// Mean over missions of each mission's smallest clearance, metres.
    pub mean_min_clearance_m: f64,
    /// The group's collisions by foresight class, when they were analysed
    /// (`--analyse-collisions`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foresight: Option<ForesightCounts>,
    /// Mean simulated duration of the successful missions, seconds (slowing down costs
    /// time; `None` when none succeeded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_time_s: Option<f64>,
    /// Missions whose lowest surge speed at a decision was below [`STOPPED_MPS`] (`None`
    /// when no mission recorded its speeds, e.g. reports written before they were).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped: Option<usize>,
}

/// A mission "stopped" when its surge speed at some decision was below this, m/s.
pub const STOPPED_MPS: f64 = 0.5;

/// Summarises the missions of one group.
pub fn summarize(group: &str, missions: &[&MissionRecord]) -> GroupSummary {
    let n = missions.len();
    let count = |r: EndReason| missions.iter().filter(|m| m.outcome == r).count();
    let reached = count(EndReason::Reached);
    let decisions: usize = missions.iter().map(|m| m.decisions).sum();
    let total_decision_ns: f64 =
        missions.iter().map(|m| m.mean_decision_ns * m.decisions as f64).sum();
    let ok: Vec<f64> = missions
        .iter()
        .filter(|m| m.outcome == EndReason::Reached)
        .map(|m| m.path_length_m)
        .collect();
    let times: Vec<f64> =
        missions.iter().filter(|m| m.outcome == EndReason::Reached).map(|m| m.duration_s).collect();
    let stopped = missions.iter().any(|m| m.min_speed_mps.is_some()).then(|| {
        missions.iter().filter(|m| m.min_speed_mps.is_some_and(|v| v < STOPPED_MPS)).count()
    });
    let km: f64 = missions.iter().map(|m| m.path_length_m).sum::<f64>() / 1000.0;
    let reversals: usize = missions.iter().map(|m| m.yaw_reversals).sum();
    let obstacles = match missions.first() {
        Some(first) if missions.iter().all(|m| m.obstacles == first.obstacles) => {
            Some(first.obstacles)
        }
        _ => None,
    };
    GroupSummary {
        group: group.to_string(),
        obstacles,
        missions: n,
        reached,
        collisions: count(EndReason::Collision),
        out_of_map: count(EndReason::OutOfMap),
        timeouts: count(EndReason::Timeout),
        success_pct: if n == 0 { 0.0 } else { 100.0 * reached as f64 / n as f64 },
        mean_decision_ms: if decisions == 0 {
            0.0
        } else {
            total_decision_ns / decisions as f64 / 1e6
        },
        max_decision_ms: missions.iter().map(|m| m.max_decision_ns).max().unwrap_or(0) as f64 / 1e6,
        mean_path_cost_m: if ok.is_empty() {
            None
        } else {
            Some(ok.iter().sum::<f64>() / ok.len() as f64)
        },
        mean_abs_yaw_delta_deg: if decisions == 0 {
            0.0
        } else {
            missions.iter().map(|m| m.sum_abs_yaw_delta_deg).sum::<f64>() / decisions as f64
        },
        yaw_reversals_per_km: if km > 0.0 { reversals as f64 / km } else { 0.0 },
        min_clearance_m: missions.iter().map(|m| m.min_clearance_m).fold(f64::INFINITY, f64::min),
        mean_min_clearance_m: if n == 0 {
            0.0
        } else {
            missions.iter().map(|m| m.min_clearance_m).sum::<f64>() / n as f64
        },
        foresight: missions
            .iter()
            .any(|m| m.collision.is_some())
            .then(|| ForesightCounts::of(missions.iter().filter_map(|m| m.collision.as_ref()))),
        mean_time_s: (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64),
        stopped,
    }
}

/// The groups' mission time and stopping as Markdown (`| group | mean time (reached) |
/// missions that stopped |`); empty when no group recorded its speeds.
pub fn speed_table(groups: &[GroupSummary]) -> String {
    let mut rows = String::new();
    for g in groups {
        let Some(stopped) = g.stopped else { continue };
        let pct = if g.missions == 0 { 0.0 } else { 100.0 * stopped as f64 / g.missions as f64 };
        rows.push_str(&format!(
            "| {} | {} s | {stopped} ({pct:.1} %) |\n",
            g.group,
            fmt_opt(g.mean_time_s, 1),
        ));
    }
    if rows.is_empty() {
        return rows;
    }
    format!(
        "| group | mean mission time (reached) | missions that stopped (below {STOPPED_MPS} m/s at a \
         decision) |\n|---|---:|---:|\n{rows}"
    )
}

/// Groups missions by their `group` label (in order of first appearance) and summarises each.
pub fn summarize_groups(missions: &[MissionRecord]) -> Vec<GroupSummary> {
    let mut order: Vec<&str> = Vec::new();
    for m in missions {
        if !order.contains(&m.group.as_str()) {
            order.push(&m.group);
        }
    }
    order
        .iter()
        .map(|g| {
            let members: Vec<&MissionRecord> = missions.iter().filter(|m| m.group == *g).collect();
            summarize(g, &members)
        })
        .collect()
}

/// Everything an evaluation run measured, as written to `results.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalReport {
    /// Policy name as given on the command line (`cnn`, `expert`, a classical policy).
    pub policy: String,
    /// Model file, for the CNN policy.
    pub model: Option<PathBuf>,
    /// What was evaluated: `statistical` or the scenario folder.
    pub source: String,
    /// Worker threads that ran missions in parallel.
    pub threads: usize,
    /// Wall-clock time of the whole evaluation, seconds.
    pub wall_s: f64,
    /// One summary per group.
    pub groups: Vec<GroupSummary>,
    /// Every mission's metrics.
    pub missions: Vec<MissionRecord>,
    /// Set in the partial result of one shard (`uuv-lab eval --shard I/N`): which part, the
    /// run's fingerprint and the tracks the figures need. Never set in a whole or merged run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardPart>,
}

/// What a shard's partial `results.json` carries beyond its missions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardPart {
    /// Which part of the cases this is (case `k` belongs to shard `k % count`).
    pub shard: Shard,
    /// What the whole run is; every shard of one run has the same.
    pub fingerprint: EvalFingerprint,
    /// The tracks the figures of the whole run may draw from this shard's missions (at most
    /// [`MAX_FAILURE_PANELS`], in case order), with their maps.
    pub tracks: Vec<KeptTrack>,
}

/// A mission's track kept for the figures, with the map it was flown on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeptTrack {
    /// Index of the mission in the whole run's case order.
    pub case: usize,
    /// The map.
    pub scenario: Scenario,
    /// `(x north, y east)`, one point per decision plus the final state.
    pub track: Vec<(f64, f64)>,
}

/// Everything a mission's result depends on, as hashes where the value is large: shards
/// merge only when these are equal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalFingerprint {
    /// [`crate::shard::code_version`] of the binary that ran the shard.
    pub code_version: String,
    /// Policy name.
    pub policy: String,
    /// FNV-1a 64 of the model file (CNN policy).
    pub model_fnv1a64: Option<String>,
    /// CNN convolution kernel family (CNN policy): the families agree to 1e-5, not bit for bit.
    pub cnn_kernels: Option<String>,
    /// The run's description (obstacle counts, maps, seed range, moving obstacles).
    pub source: String,
    /// Number of missions of the whole run.
    pub cases: usize,
    /// FNV-1a 64 of every case (group, map seed, scenario) in order.
    pub cases_fnv1a64: String,
    /// FNV-1a 64 of the vehicle model.
    pub vehicle_fnv1a64: String,
    /// FNV-1a 64 of the controller configuration.
    pub control_fnv1a64: String,
    /// FNV-1a 64 of the sonar configuration.
    pub sonar_fnv1a64: String,
    /// FNV-1a 64 of the expert configuration.
    pub expert_fnv1a64: String,
    /// Whether every mission's track is drawn (scenario folders) or only the failures'.
    pub keep_all_tracks: bool,
    /// Whether collisions are classified by foresight (`--analyse-collisions`).
    #[serde(default)]
    pub analyse_collisions: bool,
}

impl EvalFingerprint {
    /// The fingerprint of evaluating `cases` with `policy` (`model_bytes`: the CNN's model file
    /// or a classical planner's `--policy-params` file)
    /// on the vehicle, controller and sonar of `base` and the `expert` configuration.
    pub fn new(
        policy: &str,
        model_bytes: Option<&[u8]>,
        cnn_kernels: Option<String>,
        source: &str,
        cases: &[EvalCase],
        base: &MissionSetup,
        expert: &crate::expert::ExpertConfig,
        keep_all_tracks: bool,
        analyse_collisions: bool,
    ) -> Self {
        let listed: Vec<(&str, Option<u64>, &Scenario)> =
            cases.iter().map(|c| (c.group.as_str(), c.map_seed, &c.scenario)).collect();
        EvalFingerprint {
            code_version: crate::shard::code_version().to_string(),
            policy: policy.to_string(),
            model_fnv1a64: model_bytes.map(|b| format!("{:016x}", crate::shard::fnv1a64(b))),
            cnn_kernels,
            source: source.to_string(),
            cases: cases.len(),
            cases_fnv1a64: fnv1a64_json(&listed),
            vehicle_fnv1a64: fnv1a64_json(&base.vehicle),
            control_fnv1a64: fnv1a64_json(&base.control),
            sonar_fnv1a64: fnv1a64_json(&base.sonar),
            expert_fnv1a64: fnv1a64_json(expert),
            keep_all_tracks,
            analyse_collisions,
        }
    }
}

fn fmt_opt(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(x) => format!("{x:.decimals$}"),
        None => "-".to_string(),
    }
}

/// The summary as a Markdown table (the paper's three columns first, then the hidden ones).
pub fn markdown_table(groups: &[GroupSummary]) -> String {
    let mut s = String::new();
    s.push_str(
        "| group | missions | success | avg decision time | avg path cost | collisions | \
         timeouts | out of map | mean abs yaw change | yaw reversals / km | closest approach | \
         mean closest approach |\n",
    );
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for g in groups {
        s.push_str(&format!(
            "| {} | {} | {:.1} % | {:.4} ms | {} m | {} | {} | {} | {:.2} deg | {:.2} | {:.1} m | {:.1} m |\n",
            g.group,
            g.missions,
            g.success_pct,
            g.mean_decision_ms,
            fmt_opt(g.mean_path_cost_m, 1),
            g.collisions,
            g.timeouts,
            g.out_of_map,
            g.mean_abs_yaw_delta_deg,
            g.yaw_reversals_per_km,
            g.min_clearance_m,
            g.mean_min_clearance_m,
        ));
    }
    s
}

/// The groups' collisions by foresight class (`--analyse-collisions`) as Markdown; empty when
/// no group was analysed.
pub fn foresight_table(groups: &[GroupSummary]) -> String {
    let mut rows = String::new();
    for g in groups {
        let Some(c) = g.foresight else { continue };
        let pct = |k: usize| {
            if g.missions == 0 { 0.0 } else { 100.0 * k as f64 / g.missions as f64 }
        };
        rows.push_str(&format!(
            "| {} | {:.1} % | {} | {} | {} | {} | {} | {:.1} % | {:.1} % |\n",
            g.group,
            g.success_pct,
            c.analysed,
            c.moving,
            c.unseen,
            c.late,
            c.avoidable,
            pct(c.unforeseeable()),
            (g.success_pct + pct(c.unforeseeable())).min(100.0),
        ));
    }
    if rows.is_empty() {
        return rows;
    }
    format!(
        "| group | success | collisions | with a moving obstacle | never seen | seen too late | \
         avoidable | unforeseeable (share of missions) | success + unforeseeable |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|\n{rows}"
    )
}

/// The paper's Table 1 next to the measured rows that share its obstacle counts, as Markdown.
/// Empty when no group has 30, 50 or 80 obstacles.
pub fn paper_comparison(groups: &[GroupSummary]) -> String {
    let mut rows = String::new();
    for (obst, succ, ms, cost) in PAPER_TABLE1 {
        if let Some(g) =
            groups.iter().find(|g| g.obstacles == Some(obst) && g.group.ends_with("obstacles"))
        {
            rows.push_str(&format!(
                "| {obst} | {succ:.0} % | {:.1} % | {ms:.2} ms | {:.4} ms | {cost:.2} m | {} m |\n",
                g.success_pct,
                g.mean_decision_ms,
                fmt_opt(g.mean_path_cost_m, 2),
            ));
        }
    }
    if rows.is_empty() {
        return rows;
    }
    format!(
        "| obstacles | paper success | measured success | paper time | measured time | \
         paper path cost | measured path cost |\n|---:|---:|---:|---:|---:|---:|---:|\n{rows}"
    )
}

/// The full `results.md`: header, summary table, comparison with the paper, failures.
pub fn markdown_report(report: &EvalReport) -> String {
    let mut s = format!("# Evaluation: policy `{}` on {}\n\n", report.policy, report.source);
    if let Some(m) = &report.model {
        s.push_str(&format!("Model: `{}`\n\n", m.display()));
    }
    s.push_str(&format!(
        "{} missions on {} worker threads, wall time {:.1} s. Decision time is the policy's \
         `decide()` only, one core per mission.\n\n",
        report.missions.len(),
        report.threads,
        report.wall_s
    ));
    s.push_str(&markdown_table(&report.groups));
    let cmp = paper_comparison(&report.groups);
    if !cmp.is_empty() {
        s.push_str("\n## Against the paper's Table 1\n\n");
        s.push_str(&cmp);
    }
    let sp = speed_table(&report.groups);
    if !sp.is_empty() {
        s.push_str("\n## Speed and time\n\n");
        s.push_str(&sp);
    }
    let fs = foresight_table(&report.groups);
    if !fs.is_empty() {
        s.push_str(
            "\n## Collisions by foresight\n\nThe obstacle that was hit, by whether any sonar \
             beam had returned from it before contact and, if so, whether an omniscient planner \
             taking over at the first sighting still hit it (docs/evaluation.md, \"What is \
             physically possible\"). *Unforeseeable* = never seen + seen too late.\n\n",
        );
        s.push_str(&fs);
    }
    let failures: Vec<&MissionRecord> =
        report.missions.iter().filter(|m| m.outcome != EndReason::Reached).collect();
    if !failures.is_empty() {
        s.push_str("\n## Failed missions\n\n| group | scenario | outcome | time | path | obstacle hit |\n|---|---|---|---:|---:|---|\n");
        for m in failures {
            let hit = match &m.collision {
                Some(c) => format!(
                    "#{} at {:.1} m/s, bearing {:.0} deg: {}{}",
                    c.obstacle,
                    c.obstacle_speed_mps,
                    c.bearing_at_contact_deg,
                    c.foresight.label(),
                    match (c.warning_s, c.last_seen_s) {
                        (Some(w), Some(l)) => format!(
                            " (first seen {w:.0} s, last seen {:.0} s before)",
                            c.contact_s - l
                        ),
                        (Some(w), None) => format!(" (first seen {w:.0} s before)"),
                        _ => String::new(),
                    }
                ),
                None => "-".to_string(),
            };
            s.push_str(&format!(
                "| {} | {} | {} | {:.0} s | {:.0} m | {} |\n",
                m.group,
                m.scenario,
                m.outcome.label(),
                m.duration_s,
                m.path_length_m,
                hit
            ));
        }
    }
    s
}

/// The summary as a fixed-width text table for the terminal.
pub fn text_table(groups: &[GroupSummary]) -> String {
    let mut s = format!(
        "{:<16} {:>6} {:>8} {:>10} {:>10} {:>5} {:>5} {:>5} {:>9} {:>8} {:>9}\n",
        "group",
        "runs",
        "success",
        "decision",
        "path cost",
        "coll",
        "tout",
        "oom",
        "|dyaw|",
        "rev/km",
        "min clr"
    );
    for g in groups {
        s.push_str(&format!(
            "{:<16} {:>6} {:>7.1}% {:>7.4} ms {:>8} m {:>5} {:>5} {:>5} {:>5.2} deg {:>8.2} {:>7.1} m\n",
            g.group,
            g.missions,
            g.success_pct,
            g.mean_decision_ms,
            fmt_opt(g.mean_path_cost_m, 1),
            g.collisions,
            g.timeouts,
            g.out_of_map,
            g.mean_abs_yaw_delta_deg,
            g.yaw_reversals_per_km,
            g.min_clearance_m,
        ));
    }
    s
}

/// One mission to run: a scenario and the group it is reported in.
#[derive(Debug, Clone)]
pub struct EvalCase {
    /// Group label (`30 obstacles`, or the scenario folder's name).
    pub group: String,
    /// The scenario.
    pub scenario: Scenario,
    /// The seed of a random map.
    pub map_seed: Option<u64>,
}

/// The paper's statistical experiment: for each obstacle count, `maps` random maps of the
/// learning distribution ([`learning_map`]) with the evaluation seeds of [`crate::seeds`]
/// (map `i` has seed `eval_seed(i)` for every count, `i` from `first_map`; never a learning
/// seed). With `moving` (one group per entry), the maps are
/// [`uuv_sonar::scenario::dynamic_map`]s: that many of each map's rectangles move at that speed
/// (group `N obstacles, M moving at S m/s`); an entry with count 0 is the static map.
pub fn statistical_cases(
    obstacles: &[usize],
    maps: usize,
    first_map: usize,
    moving: &[MovingSpec],
) -> Result<Vec<EvalCase>, EvalError> {
    statistical_cases_on(MapSeeds::Evaluation, obstacles, maps, first_map, moving)
}

/// Which seeds the random maps of [`statistical_cases_on`] take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapSeeds {
    /// Evaluation seeds ([`crate::seeds::eval_seed`]): the reported experiment.
    Evaluation,
    /// Learning maps reserved for tuning ([`crate::seeds::tuning_seed`]): never reported as
    /// an evaluation.
    Tuning,
}

/// [`statistical_cases`] on the evaluation or the tuning seeds (map `i` has seed
/// `eval_seed(i)` or `tuning_seed(i)`).
pub fn statistical_cases_on(
    seeds: MapSeeds,
    obstacles: &[usize],
    maps: usize,
    first_map: usize,
    moving: &[MovingSpec],
) -> Result<Vec<EvalCase>, EvalError> {
    let variants: Vec<Option<MovingSpec>> = if moving.is_empty() {
        vec![None]
    } else {
        moving.iter().map(|&m| (m.count > 0).then_some(m)).collect()
    };
    let mut cases = Vec::with_capacity(obstacles.len() * variants.len() * maps);
    for &n in obstacles {
        if n > uuv_sonar::scenario::MAX_RANDOM_COUNT {
            return Err(EvalError::Arg(format!(
                "--obstacles {n}: at most {} obstacles",
                uuv_sonar::scenario::MAX_RANDOM_COUNT
            )));
        }
        for &variant in &variants {
            if let Some(m) = variant {
                if m.count > n {
                    return Err(EvalError::Arg(format!(
                        "--moving {}: more moving obstacles than the {n} on the map",
                        m.count
                    )));
                }
                if !(m.speed_mps.is_finite() && m.speed_mps >= 0.0) {
                    return Err(EvalError::Arg(format!(
                        "--moving-speed-mps {}: must be a finite speed >= 0",
                        m.speed_mps
                    )));
                }
            }
            for i in first_map..first_map.saturating_add(maps) {
                let seed = match seeds {
                    MapSeeds::Evaluation => crate::seeds::eval_seed(i as u64),
                    MapSeeds::Tuning => crate::seeds::tuning_seed(i as u64),
                }
                .ok_or_else(|| {
                    EvalError::Arg(format!(
                        "--first-map {first_map} --maps {maps}: past the last {} seed",
                        if seeds == MapSeeds::Tuning { "tuning" } else { "evaluation" }
                    ))
                })?;
                let (mut scenario, group) = match variant {
                    Some(m) => (
                        uuv_sonar::scenario::dynamic_map(n, m.count, m.speed_mps, seed),
                        format!("{n} obstacles, {} moving at {:.2} m/s", m.count, m.speed_mps),
                    ),
                    None => (learning_map(n, seed), format!("{n} obstacles")),
                };
                scenario.name = match variant {
                    Some(m) => format!("map{n}-{}m-{:.2}mps-{seed}", m.count, m.speed_mps),
                    None => format!("map{n}-{seed}"),
                };
                cases.push(EvalCase { group, scenario, map_seed: Some(seed) });
            }
        }
    }
    Ok(cases)
}

/// Moving obstacles of a dynamic statistical experiment ([`uuv_sonar::scenario::dynamic_map`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingSpec {
    /// How many of the map's rectangles move.
    pub count: usize,
    /// Their speed, m/s.
    pub speed_mps: f64,
}

/// Every `*.toml` scenario in `dir` (sorted by file name), validated for a hull of
/// `hull_radius_m`; the group is the folder's name.
pub fn scenario_cases(dir: &Path, hull_radius_m: f64) -> Result<Vec<EvalCase>, EvalError> {
    let read = std::fs::read_dir(dir)
        .map_err(|source| EvalError::Read { path: dir.to_path_buf(), source })?;
    let mut files: Vec<PathBuf> = Vec::new();
    for e in read {
        let e = e.map_err(|source| EvalError::Read { path: dir.to_path_buf(), source })?;
        let p = e.path();
        if p.extension().is_some_and(|x| x == "toml") && p.is_file() {
            files.push(p);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(EvalError::Arg(format!("{}: no *.toml scenario files", dir.display())));
    }
    let group = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    files
        .iter()
        .map(|f| {
            let bad = |reason: String| EvalError::Scenario { path: f.clone(), reason };
            let s = Scenario::load(f).map_err(|e| bad(e.to_string()))?;
            s.validate(hull_radius_m).map_err(|e| bad(e.to_string()))?;
            Ok(EvalCase { group: group.clone(), scenario: s, map_seed: None })
        })
        .collect()
}

/// A finished mission: its metrics and, when kept, its track (`(x north, y east)`, one point
/// per decision plus the final state).
#[derive(Debug, Clone)]
pub struct MissionRun {
    /// The metrics.
    pub record: MissionRecord,
    /// The track, kept for failures (and for every mission with `keep_all_tracks`).
    pub track: Option<Vec<(f64, f64)>>,
}

fn record_of(case: &EvalCase, obstacles: usize, r: &MissionResult) -> MissionRecord {
    let yaws: Vec<f64> = r.steps.iter().map(|s| s.command.yaw_delta_rad).collect();
    let ns: Vec<u64> = r.steps.iter().map(|s| s.decision_ns).collect();
    let mut sorted = ns.clone();
    sorted.sort_unstable();
    let pct = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
    let timing = (!sorted.is_empty()).then(|| [pct(0.5), pct(0.99)]);
    let min_speed = r.steps.iter().map(|s| s.state.u).reduce(f64::min);
    let mut record = MissionRecord::from_parts(
        &case.group,
        &case.scenario.name,
        obstacles,
        case.map_seed,
        r.outcome.into(),
        r.duration_s,
        r.path_length_m,
        r.min_clearance_m,
        &yaws,
        &ns,
    );
    record.min_speed_mps = min_speed;
    record.decision_ns_p50_p99 = timing;
    record
}

/// Runs every case in parallel on the current rayon pool, one mission per task, a fresh
/// policy from `policy_for` per mission; results in case order. `base` supplies vehicle,
/// controller and sonar (its scenario is replaced; the sonar seed is the map seed, or
/// `base.sonar_seed` for scenario files). With `analyse_collisions`, every collision is
/// classified by [`analyse_collision`] (one more mission replayed per collision).
/// `progress` advances once per mission.
pub fn run_cases(
    base: &MissionSetup,
    cases: &[EvalCase],
    policy_for: &(dyn Fn() -> Box<dyn MissionPolicy> + Sync),
    keep_all_tracks: bool,
    analyse_collisions: bool,
    progress: &indicatif::ProgressBar,
) -> Vec<MissionRun> {
    cases
        .par_iter()
        .map(|case| {
            let setup = MissionSetup {
                scenario: case.scenario.clone(),
                sonar_seed: case.map_seed.unwrap_or(base.sonar_seed),
                ..base.clone()
            };
            let obstacles = World::new(&case.scenario).obstacle_count();
            let mut policy = policy_for();
            let result = run_mission(&setup, &mut policy);
            let mut record = record_of(case, obstacles, &result);
            if analyse_collisions {
                record.collision = analyse_collision(&setup, &result, policy_for);
            }
            let track = (keep_all_tracks || result.outcome != Outcome::Reached).then(|| {
                let mut t: Vec<(f64, f64)> =
                    result.steps.iter().map(|s| (s.state.x, s.state.y)).collect();
                t.push((result.final_state.x, result.final_state.y));
                t
            });
            progress.inc(1);
            MissionRun { record, track }
        })
        .collect()
}

/// Runs the cases and assembles the report (wall time measured here).
pub fn evaluate(
    base: &MissionSetup,
    cases: &[EvalCase],
    policy_for: &(dyn Fn() -> Box<dyn MissionPolicy> + Sync),
    keep_all_tracks: bool,
    analyse_collisions: bool,
    meta: ReportMeta,
    progress: &indicatif::ProgressBar,
) -> (EvalReport, Vec<MissionRun>) {
    let t0 = Instant::now();
    let runs = run_cases(base, cases, policy_for, keep_all_tracks, analyse_collisions, progress);
    let wall_s = t0.elapsed().as_secs_f64();
    let missions: Vec<MissionRecord> = runs.iter().map(|r| r.record.clone()).collect();
    let report = EvalReport {
        policy: meta.policy,
        model: meta.model,
        source: meta.source,
        threads: rayon::current_num_threads(),
        wall_s,
        groups: summarize_groups(&missions),
        missions,
        shard: None,
    };
    (report, runs)
}

/// Descriptive fields of a report.
#[derive(Debug, Clone)]
pub struct ReportMeta {
    /// Policy name.
    pub policy: String,
    /// Model file of the CNN policy.
    pub model: Option<PathBuf>,
    /// What was evaluated.
    pub source: String,
}

fn moving(s: &Scenario) -> bool {
    let w = World::new(s);
    (0..w.obstacle_count()).any(|i| w.obstacle_velocity(i) != [0.0, 0.0])
}

/// Most failure tracks drawn into `failures.png`.
pub const MAX_FAILURE_PANELS: usize = 12;

/// The tracks [`write_figures`] draws from `runs` (flown on `cases`): the first
/// [`MAX_FAILURE_PANELS`] kept tracks of failed missions, or of every mission when all kept
/// theirs (scenario folders), in case order. `case_index(j)` is the whole run's index of
/// `runs[j]` (the identity for a whole run, [`Shard::global`] for a shard).
pub fn figure_tracks(
    runs: &[MissionRun],
    cases: &[EvalCase],
    case_index: &dyn Fn(usize) -> usize,
) -> Vec<KeptTrack> {
    let all_kept = runs.iter().all(|r| r.track.is_some());
    runs.iter()
        .zip(cases)
        .enumerate()
        .filter(|(_, (r, _))| {
            r.track.is_some() && (all_kept || r.record.outcome != EndReason::Reached)
        })
        .take(MAX_FAILURE_PANELS)
        .map(|(j, (r, c))| KeptTrack {
            case: case_index(j),
            scenario: c.scenario.clone(),
            track: r.track.clone().unwrap_or_default(),
        })
        .collect()
}

/// Writes the figures of an evaluation into `dir`: `results.png` (success and path-cost bars
/// per group, next to the paper's Table 1 where it has the same obstacle count), and
/// `failures.png` (the tracks of up to [`MAX_FAILURE_PANELS`] failed missions) or, when every
/// mission kept its track (scenario folders), `tracks.png`. Returns the files written.
pub fn write_figures(
    report: &EvalReport,
    runs: &[MissionRun],
    cases: &[EvalCase],
    dir: &Path,
) -> Result<Vec<PathBuf>, EvalError> {
    let all_kept = runs.iter().all(|r| r.track.is_some());
    write_figures_from_tracks(report, &figure_tracks(runs, cases, &|j| j), all_kept, dir)
}

/// [`write_figures`] from the selected tracks ([`figure_tracks`]; `tracks[i].case` indexes
/// `report.missions`): what `uuv-lab merge` draws from the shards' tracks. `all_kept` names
/// the track figure `tracks.png` instead of `failures.png`.
pub fn write_figures_from_tracks(
    report: &EvalReport,
    tracks: &[KeptTrack],
    all_kept: bool,
    dir: &Path,
) -> Result<Vec<PathBuf>, EvalError> {
    let fig = |path: &Path, e: crate::figures::FigureError| EvalError::Figure {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let mut written = Vec::new();
    let bars: Vec<EvalBar> = report
        .groups
        .iter()
        .map(|g| {
            let paper = PAPER_TABLE1
                .iter()
                .find(|p| Some(p.0) == g.obstacles && g.group.ends_with("obstacles"));
            EvalBar {
                label: g.group.clone(),
                success_pct: g.success_pct,
                path_cost_m: g.mean_path_cost_m,
                paper_success_pct: paper.map(|p| p.1),
                paper_path_cost_m: paper.map(|p| p.3),
            }
        })
        .collect();
    let png = dir.join("results.png");
    crate::figures::eval_bars_png(&png, &bars, &report.policy).map_err(|e| fig(&png, e))?;
    written.push(png);
    let mut panels: Vec<TrackPanel> = Vec::with_capacity(tracks.len());
    for t in tracks.iter().take(MAX_FAILURE_PANELS) {
        let r = report.missions.get(t.case).ok_or_else(|| {
            EvalError::Arg(format!(
                "a kept track names mission {} of a report with {} missions",
                t.case,
                report.missions.len()
            ))
        })?;
        panels.push(TrackPanel {
            scenario: t.scenario.clone(),
            track: t.track.clone(),
            caption: if moving(&t.scenario) {
                format!(
                    "{}: {} (obstacles at t = {:.0} s)",
                    t.scenario.name,
                    r.outcome.label(),
                    r.duration_s
                )
            } else {
                format!("{}: {}", t.scenario.name, r.outcome.label())
            },
            time_s: r.duration_s,
        });
    }
    if !panels.is_empty() {
        let name = if all_kept { "tracks.png" } else { "failures.png" };
        let png = dir.join(name);
        crate::figures::tracks_grid_png(&png, &panels, 4).map_err(|e| fig(&png, e))?;
        written.push(png);
    }
    Ok(written)
}

/// Runs the cases `shard` owns (case `k` with `k % N == I`) and assembles its partial report:
/// the missions of those cases in order, their group summaries, and a [`ShardPart`] with the
/// fingerprint and the tracks the whole run's figures may need.
pub fn evaluate_shard(
    base: &MissionSetup,
    cases: &[EvalCase],
    shard: Shard,
    policy_for: &(dyn Fn() -> Box<dyn MissionPolicy> + Sync),
    fingerprint: EvalFingerprint,
    meta: ReportMeta,
    progress: &indicatif::ProgressBar,
) -> EvalReport {
    let keep_all = fingerprint.keep_all_tracks;
    let analyse = fingerprint.analyse_collisions;
    let mine: Vec<EvalCase> =
        cases.iter().enumerate().filter(|(k, _)| shard.owns(*k)).map(|(_, c)| c.clone()).collect();
    let (mut report, runs) = evaluate(base, &mine, policy_for, keep_all, analyse, meta, progress);
    let tracks = figure_tracks(&runs, &mine, &|j| shard.global(j));
    report.shard = Some(ShardPart { shard, fingerprint, tracks });
    report
}

/// A merged evaluation: the report a single process would have written, and what its figures
/// draw.
#[derive(Debug, Clone)]
pub struct MergedEval {
    /// The whole run's report (`threads`: the shards' sum; `wall_s`: the slowest shard's).
    pub report: EvalReport,
    /// The tracks of the figures ([`write_figures_from_tracks`]).
    pub tracks: Vec<KeptTrack>,
    /// Whether every mission's track was kept (`tracks.png`).
    pub all_kept: bool,
    /// The shards' wall times in shard order, seconds.
    pub shard_wall_s: Vec<f64>,
}

/// Joins the partial reports of one sharded run (each with the folder it was read from, for
/// the errors) into the report of the whole run: missions back in case order, groups
/// summarised by [`summarize_groups`] as a single run does. Fails, naming the shard, on a
/// report that is not a shard, shards of different counts or fingerprints (other seeds,
/// model, policy, configuration or code version), a duplicated or missing shard, or a shard
/// holding the wrong number of missions.
pub fn merge_reports(parts: &[(PathBuf, EvalReport)]) -> Result<MergedEval, EvalError> {
    let merr = |path: &Path, reason: String| EvalError::Merge { path: path.to_path_buf(), reason };
    let Some((first_dir, first)) = parts.first() else {
        return Err(EvalError::Arg("merge: no shard folders given".into()));
    };
    let part_of = |dir: &Path, r: &EvalReport| -> Result<ShardPart, EvalError> {
        r.shard.clone().ok_or_else(|| {
            merr(dir, "results.json is not a shard's partial result (no `shard` field)".into())
        })
    };
    let p0 = part_of(first_dir, first)?;
    let count = p0.shard.count;
    let shard_parts: Vec<ShardPart> =
        parts.iter().map(|(dir, r)| part_of(dir, r)).collect::<Result<_, _>>()?;
    let listed: Vec<(&Path, Shard, &EvalFingerprint)> = parts
        .iter()
        .zip(&shard_parts)
        .map(|((dir, _), p)| (dir.as_path(), p.shard, &p.fingerprint))
        .collect();
    let order = shard_order(&listed, "run").map_err(|(dir, reason)| merr(dir, reason))?;
    for ((dir, r), p) in parts.iter().zip(&shard_parts) {
        let want = p.shard.len_of(p.fingerprint.cases);
        if r.missions.len() != want {
            return Err(merr(
                dir,
                format!(
                    "shard {} holds {} missions, but owns {want} of the run's {}",
                    p.shard,
                    r.missions.len(),
                    p.fingerprint.cases
                ),
            ));
        }
    }
    let slots: Vec<(&Path, &EvalReport, ShardPart)> = order
        .into_iter()
        .map(|k| (parts[k].0.as_path(), &parts[k].1, shard_parts[k].clone()))
        .collect();
    let total = p0.fingerprint.cases;
    let missions: Vec<MissionRecord> =
        (0..total).map(|k| slots[k % count].1.missions[k / count].clone()).collect();
    let mut tracks: Vec<KeptTrack> =
        slots.iter().flat_map(|(_, _, p)| p.tracks.iter().cloned()).collect();
    tracks.sort_by_key(|t| t.case);
    let all_kept =
        p0.fingerprint.keep_all_tracks || missions.iter().all(|m| m.outcome != EndReason::Reached);
    tracks.retain(|t| {
        all_kept || missions.get(t.case).is_some_and(|m| m.outcome != EndReason::Reached)
    });
    tracks.truncate(MAX_FAILURE_PANELS);
    let shard_wall_s: Vec<f64> = slots.iter().map(|(_, r, _)| r.wall_s).collect();
    let report = EvalReport {
        policy: first.policy.clone(),
        model: first.model.clone(),
        source: first.source.clone(),
        threads: slots.iter().map(|(_, r, _)| r.threads).sum(),
        wall_s: shard_wall_s.iter().copied().fold(0.0, f64::max),
        groups: summarize_groups(&missions),
        missions,
        shard: None,
    };
    Ok(MergedEval { report, tracks, all_kept, shard_wall_s })
}

/// `report` with its wall-clock fields zeroed (`wall_s`, `threads`, every decision time):
/// two runs of the same evaluation are equal after this.
pub fn without_wall_clock(report: &EvalReport) -> EvalReport {
    let mut r = report.clone();
    r.wall_s = 0.0;
    r.threads = 0;
    for m in &mut r.missions {
        m.mean_decision_ns = 0.0;
        m.max_decision_ns = 0;
        m.decision_ns_p50_p99 = None;
    }
    for g in &mut r.groups {
        g.mean_decision_ms = 0.0;
        g.max_decision_ms = 0.0;
    }
    r
}

fn first_json_difference(
    path: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
) -> Option<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                let vb = y.get(k).unwrap_or(&Value::Null);
                if let Some(d) = first_json_difference(&format!("{path}.{k}"), va, vb) {
                    return Some(d);
                }
            }
            y.keys()
                .find(|k| !x.contains_key(*k))
                .map(|k| format!("{path}.{k}: missing in the first"))
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                return Some(format!("{path}: {} entries against {}", x.len(), y.len()));
            }
            x.iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (va, vb))| first_json_difference(&format!("{path}[{i}]"), va, vb))
        }
        _ => (a != b).then(|| format!("{path}: {a} against {b}")),
    }
}

/// Checks that two evaluation folders hold the same result apart from wall-clock fields: the
/// `results.json` reports after [`without_wall_clock`] (exact, bit for bit in every number),
/// and `results.png`, `failures.png` and `tracks.png` byte for byte (present in both or in
/// neither). The error names the first difference.
pub fn compare_outputs(a: &Path, b: &Path) -> Result<(), EvalError> {
    let (ra, rb) = (load_report(a)?, load_report(b)?);
    let json = |r: &EvalReport, dir: &Path| {
        serde_json::to_value(without_wall_clock(r))
            .map_err(|source| EvalError::Json { path: dir.join("results.json"), source })
    };
    if let Some(d) = first_json_difference("results.json", &json(&ra, a)?, &json(&rb, b)?) {
        return Err(EvalError::Differ {
            a: a.to_path_buf(),
            b: b.to_path_buf(),
            what: format!("{d} (wall-clock fields ignored)"),
        });
    }
    for name in ["results.png", "failures.png", "tracks.png"] {
        let read = |dir: &Path| std::fs::read(dir.join(name)).ok();
        let (fa, fb) = (read(a), read(b));
        if fa != fb {
            let what = match (&fa, &fb) {
                (Some(_), None) | (None, Some(_)) => format!("{name} exists in only one"),
                _ => format!("{name} differs"),
            };
            return Err(EvalError::Differ { a: a.to_path_buf(), b: b.to_path_buf(), what });
        }
    }
    Ok(())
}

/// Errors of preparing or writing an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A command-line value is unusable.
    #[error("{0}")]
    Arg(String),
    /// A scenario folder could not be listed.
    #[error("{path}: {source}")]
    Read {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A scenario file is invalid.
    #[error("{path}: {reason}")]
    Scenario {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A figure could not be drawn.
    #[error("{path}: {reason}")]
    Figure {
        /// The PNG.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// An output file could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Partial results do not form one run (`uuv-lab merge`).
    #[error("merging {path}: {reason}")]
    Merge {
        /// The shard's folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Two evaluations differ (`uuv-lab merge --compare-to`).
    #[error("{a} and {b} differ: {what}")]
    Differ {
        /// The first folder.
        a: PathBuf,
        /// The second folder.
        b: PathBuf,
        /// The first difference.
        what: String,
    },
    /// The report could not be serialised.
    #[error("serialising {path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
}

/// Writes `results.json` and `results.md` into `dir` (created if missing).
pub fn write_report(report: &EvalReport, dir: &Path) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir)
        .map_err(|source| EvalError::Write { path: dir.to_path_buf(), source })?;
    let json_path = dir.join("results.json");
    let json = serde_json::to_string_pretty(report)
        .map_err(|source| EvalError::Json { path: json_path.clone(), source })?;
    std::fs::write(&json_path, json + "\n")
        .map_err(|source| EvalError::Write { path: json_path.clone(), source })?;
    let md_path = dir.join("results.md");
    std::fs::write(&md_path, markdown_report(report))
        .map_err(|source| EvalError::Write { path: md_path.clone(), source })?;
    Ok(())
}

/// Reads a `results.json` written by [`write_report`] (a file, or the folder holding it).
pub fn load_report(path: &Path) -> Result<EvalReport, EvalError> {
    let file = if path.is_dir() { path.join("results.json") } else { path.to_path_buf() };
    let text = std::fs::read_to_string(&file)
        .map_err(|source| EvalError::Read { path: file.clone(), source })?;
    serde_json::from_str(&text).map_err(|source| EvalError::Json { path: file, source })
}

/// Draws the success of several evaluations per group as lines (`uuv-lab compare`): the
/// x axis is the union of their group labels in first-seen order (shortened to the part after
/// ` at ` when every label has one, e.g. the speeds of a dynamic sweep), one line per report
/// labelled `labels[i]` (default: the report's policy).
pub fn write_comparison_png(
    reports: &[EvalReport],
    labels: &[String],
    caption: &str,
    png: &Path,
) -> Result<(), EvalError> {
    let mut groups: Vec<String> = Vec::new();
    for r in reports {
        for g in &r.groups {
            if !groups.contains(&g.group) {
                groups.push(g.group.clone());
            }
        }
    }
    if groups.is_empty() {
        return Err(EvalError::Arg("the reports hold no groups to compare".into()));
    }
    let short = groups.iter().all(|g| g.contains(" at "));
    let categories: Vec<String> = groups
        .iter()
        .map(|g| if short { g.rsplit(" at ").next().unwrap_or(g).to_string() } else { g.clone() })
        .collect();
    let series: Vec<crate::figures::CategorySeries> = reports
        .iter()
        .enumerate()
        .map(|(i, r)| crate::figures::CategorySeries {
            label: labels.get(i).cloned().unwrap_or_else(|| r.policy.clone()),
            values: groups
                .iter()
                .map(|g| r.groups.iter().find(|x| &x.group == g).map(|x| x.success_pct))
                .collect(),
        })
        .collect();
    let x_desc = if short {
        format!("{} at ...", groups[0].rsplit_once(" at ").map_or("", |(a, _)| a))
    } else {
        "group".to_string()
    };
    crate::figures::category_lines_png(png, &categories, &series, caption, &x_desc, "success (%)")
        .map_err(|e| EvalError::Figure { path: png.to_path_buf(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(
        group: &str,
        outcome: EndReason,
        len: f64,
        clr: f64,
        yaws: &[f64],
        ns: &[u64],
    ) -> MissionRecord {
        MissionRecord::from_parts(group, "s", 30, Some(1), outcome, 100.0, len, clr, yaws, ns)
    }

    #[test]
    fn reversals_ignore_the_deadband_and_count_sign_changes() {
        let d = 1.0_f64.to_radians();
        // + + (tiny -) + - - + : the tiny one is ignored -> changes at +->- and -->+ = 2
        let yaws = [d, d, -0.1_f64.to_radians(), d, -d, -d, d];
        assert_eq!(count_reversals(&yaws, 0.5), 2);
        assert_eq!(count_reversals(&[0.0; 5], 0.5), 0);
        assert_eq!(count_reversals(&[d, -d, d, -d], 0.5), 3);
    }

    #[test]
    fn summary_counts_outcomes_and_averages_path_cost_over_successes_only() {
        let d = 2.0_f64.to_radians();
        let ms = vec![
            m("30 obstacles", EndReason::Reached, 1000.0, 5.0, &[d, -d], &[100, 300]),
            m("30 obstacles", EndReason::Reached, 1020.0, 7.0, &[0.0, 0.0], &[200, 200]),
            m("30 obstacles", EndReason::Collision, 400.0, 0.0, &[d, d], &[100, 100]),
            m("50 obstacles", EndReason::Timeout, 2000.0, 3.0, &[d], &[1000]),
        ];
        let g = summarize_groups(&ms);
        assert_eq!(g.len(), 2);
        let a = &g[0];
        assert_eq!(
            (a.missions, a.reached, a.collisions, a.timeouts, a.out_of_map),
            (3, 2, 1, 0, 0)
        );
        assert!((a.success_pct - 200.0 / 3.0).abs() < 1e-9);
        assert_eq!(a.mean_path_cost_m, Some(1010.0));
        // 6 decisions: 1000 ns total -> 166.67 ns = 1.6667e-4 ms
        assert!((a.mean_decision_ms - 1000.0 / 6.0 / 1e6).abs() < 1e-12);
        assert!((a.max_decision_ms - 300.0 / 1e6).abs() < 1e-15);
        // |yaw| sum = 4 * 2 deg over 6 decisions
        assert!((a.mean_abs_yaw_delta_deg - 8.0 / 6.0).abs() < 1e-9);
        // one reversal over 2.42 km
        assert!((a.yaw_reversals_per_km - 1.0 / 2.42).abs() < 1e-9);
        assert_eq!(a.min_clearance_m, 0.0);
        assert!((a.mean_min_clearance_m - 4.0).abs() < 1e-12);
        assert_eq!(a.obstacles, Some(30));
        assert_eq!(g[1].mean_path_cost_m, None);
        assert_eq!(g[1].success_pct, 0.0);
    }

    #[test]
    fn markdown_has_one_row_per_group_and_the_paper_comparison() {
        let ms = vec![
            m("30 obstacles", EndReason::Reached, 1000.0, 5.0, &[0.0], &[100_000]),
            m("scenarios", EndReason::OutOfMap, 10.0, 5.0, &[0.0], &[100_000]),
        ];
        let report = EvalReport {
            policy: "cnn".into(),
            model: None,
            source: "test".into(),
            threads: 1,
            wall_s: 1.0,
            groups: summarize_groups(&ms),
            missions: ms,
            shard: None,
        };
        let md = markdown_report(&report);
        assert!(md.contains("| 30 obstacles | 1 | 100.0 % | 0.1000 ms | 1000.0 m |"), "{md}");
        assert!(
            md.contains("| 30 | 100 % | 100.0 % | 142.66 ms | 0.1000 ms | 1006.50 m | 1000.00 m |"),
            "{md}"
        );
        assert!(md.contains("| scenarios | s | out_of_map |"), "{md}");
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["groups"][1]["out_of_map"], 1);
        assert_eq!(json["missions"][1]["outcome"], "out_of_map");
        assert!(!md.contains("## Speed and time"), "no speeds recorded: no table\n{md}");
    }

    #[test]
    fn mission_time_and_stopping_are_summarised_per_group() {
        let mut ms = vec![
            m("g", EndReason::Reached, 1000.0, 5.0, &[0.0], &[1]),
            m("g", EndReason::Reached, 1000.0, 5.0, &[0.0], &[1]),
            m("g", EndReason::Collision, 10.0, 0.0, &[0.0], &[1]),
            m("old", EndReason::Reached, 1000.0, 5.0, &[0.0], &[1]),
        ];
        ms[0].duration_s = 250.0;
        ms[1].duration_s = 300.0;
        ms[2].duration_s = 40.0; // not reached: not in the mean time
        ms[0].min_speed_mps = Some(4.1);
        ms[1].min_speed_mps = Some(0.2); // stopped
        ms[2].min_speed_mps = Some(0.49); // stopped too
        let g = summarize_groups(&ms);
        assert_eq!((g[0].mean_time_s, g[0].stopped), (Some(275.0), Some(2)));
        // A group without recorded speeds has no stop count (and no table row).
        assert_eq!((g[1].mean_time_s, g[1].stopped), (Some(100.0), None));
        let t = speed_table(&g);
        assert!(t.contains("| g | 275.0 s | 2 (66.7 %) |"), "{t}");
        assert!(!t.contains("| old |"), "{t}");
        // Reports written before these fields load, with neither.
        let mut json = serde_json::to_value(&g[0]).unwrap();
        let o = json.as_object_mut().unwrap();
        o.remove("mean_time_s");
        o.remove("stopped");
        let back: GroupSummary = serde_json::from_value(json).unwrap();
        assert_eq!((back.mean_time_s, back.stopped), (None, None));
    }
}
