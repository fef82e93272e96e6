//! The channels of a recording and of the live view, and the one encoder that fills them
//! (the recorder thread and the live thread each run their own [`Encoder`] on the same
//! messages, so the file and the live view carry the same channels with the same bytes).
//!
//! Two kinds of channels, all JSON:
//! - the raw channels `uuv/...`: every bus message with its fields, under the project's own
//!   JSON schemas (what the tests and `uuv-lab plot` read);
//! - the Foxglove channels: the same data under Foxglove's well-known schemas
//!   (`foxglove.LaserScan`, `foxglove.PoseInFrame`, `foxglove.FrameTransform`,
//!   `foxglove.SceneUpdate`, `foxglove.Log`; the JSON schema files of `@foxglove/schemas` 2.1.0,
//!   vendored in `deploy/foxglove/schemas/`), plus `/command` and `/latency`, plain JSON that
//!   Foxglove plots.
//!
//! Frames (REP 103): `world` is east-north-up (x east, y north, z up), so the 3D panel shows
//! the map as a chart seen from above; `base_link` is the vehicle, forward-left-up; `sonar` is
//! the sonar head at the vehicle's centre, axes as `base_link`. The simulation's plane is
//! north-east (x north, y east, heading from north towards east, beam bearings positive to
//! starboard): [`enu`] and [`enu_yaw`] convert, [`flu_angle`] turns a bearing into a
//! `base_link` angle. Every Foxglove timestamp is simulated time (seconds from the mission's
//! start), so transforms, scans and scenes agree with each other.

use std::collections::VecDeque;
use std::f64::consts::FRAC_PI_2;

use serde_json::{Value, json};
use shared_types::{
    BEAM_COUNT, HealthReport, ObstacleTracks, ProcessRole, SonarFrame, VehicleState, WorldStatus,
    beam_bearing_rad, ipc,
};
use uuv_sonar::scenario::{Scenario, TargetSpec};
use uuv_sonar::world::World;

use crate::recorder::Msg;

/// Foxglove's JSON schemas (`@foxglove/schemas` 2.1.0, `deploy/foxglove/schemas/`).
pub mod schemas {
    /// `foxglove.LaserScan`.
    pub const LASER_SCAN: &str = include_str!("../../../deploy/foxglove/schemas/LaserScan.json");
    /// `foxglove.PoseInFrame`.
    pub const POSE_IN_FRAME: &str =
        include_str!("../../../deploy/foxglove/schemas/PoseInFrame.json");
    /// `foxglove.FrameTransform`.
    pub const FRAME_TRANSFORM: &str =
        include_str!("../../../deploy/foxglove/schemas/FrameTransform.json");
    /// `foxglove.SceneUpdate`.
    pub const SCENE_UPDATE: &str =
        include_str!("../../../deploy/foxglove/schemas/SceneUpdate.json");
    /// `foxglove.Log`.
    pub const LOG: &str = include_str!("../../../deploy/foxglove/schemas/Log.json");
}

/// One channel: topic, schema name and where its JSON schema comes from.
#[derive(Debug, Clone, Copy)]
pub struct ChannelDef {
    /// Topic.
    pub topic: &'static str,
    /// Schema name (`foxglove.LaserScan`, `uuv.SonarFrame`, ...).
    pub schema_name: &'static str,
    /// The JSON schema.
    schema: SchemaSrc,
}

#[derive(Debug, Clone, Copy)]
enum SchemaSrc {
    /// One of Foxglove's vendored files.
    Foxglove(&'static str),
    /// A project schema: a title and its fields.
    Own(&'static str, &'static [(&'static str, &'static str)]),
}

impl ChannelDef {
    /// The JSON schema, compact (as stored in the recording and advertised live).
    pub fn schema_bytes(&self) -> Vec<u8> {
        match self.schema {
            SchemaSrc::Foxglove(text) => serde_json::from_str::<Value>(text)
                .and_then(|v| serde_json::to_vec(&v))
                .unwrap_or_else(|_| text.as_bytes().to_vec()),
            SchemaSrc::Own(title, fields) => own_schema(title, fields),
        }
    }

    /// Whether its schema is one of Foxglove's well-known ones.
    pub fn is_foxglove(&self) -> bool {
        matches!(self.schema, SchemaSrc::Foxglove(_))
    }
}

const I: &str = "integer";
const N: &str = "number";
const B: &str = "boolean";

/// Every channel, in channel-index order (the raw channels first: their indices are the
/// `TOPICS` order of the recorder).
pub const CHANNELS: [ChannelDef; CHANNEL_COUNT] = [
    own(
        "uuv/clock",
        "uuv.ClockTick",
        "ClockTick",
        &[("cycle", I), ("sim_time_s", N), ("budget_ns", I), ("mode", I), ("stop", B)],
    ),
    own(
        "uuv/vehicle_state",
        "uuv.VehicleState",
        "VehicleState",
        &[
            ("cycle", I),
            ("tick", I),
            ("sim_time_s", N),
            ("x_m", N),
            ("y_m", N),
            ("psi_rad", N),
            ("psi_deg", N),
            ("u_mps", N),
            ("v_mps", N),
            ("r_radps", N),
        ],
    ),
    own(
        "uuv/sonar_frame",
        "uuv.SonarFrame",
        "SonarFrame",
        &[
            ("cycle", I),
            ("sim_time_s", N),
            ("x_m", N),
            ("y_m", N),
            ("psi_rad", N),
            ("min_range_m", N),
            ("ranges_m", "ranges"),
        ],
    ),
    own(
        "uuv/guidance",
        "uuv.Guidance",
        "Guidance",
        &[
            ("cycle", I),
            ("sim_time_s", N),
            ("yaw_delta_rad", N),
            ("yaw_delta_deg", N),
            ("speed_mps", N),
            ("compute_ns", I),
            ("policy", I),
            ("fail_safe", B),
        ],
    ),
    own(
        "uuv/actuation",
        "uuv.Actuation",
        "Actuation",
        &[
            ("cycle", I),
            ("tick", I),
            ("sim_time_s", N),
            ("tau_u_n", N),
            ("tau_r_nm", N),
            ("fail_safe", B),
        ],
    ),
    own(
        "uuv/world_status",
        "uuv.WorldStatus",
        "WorldStatus",
        &[
            ("cycle", I),
            ("sim_time_s", N),
            ("clearance_m", N),
            ("target_distance_m", N),
            ("collision", B),
            ("out_of_map", B),
            ("target_reached", B),
        ],
    ),
    own(
        "uuv/health",
        "uuv.HealthReport",
        "HealthReport",
        &[
            ("role", I),
            ("state", I),
            ("pid", I),
            ("wakes", I),
            ("seq", I),
            ("cycle", I),
            ("last_step_ns", I),
            ("rejected_inputs", I),
            ("deadline_misses", I),
        ],
    ),
    own(
        "uuv/obstacle_tracks",
        "uuv.ObstacleTracks",
        "ObstacleTracks",
        &[
            ("cycle", I),
            ("scan", I),
            ("sim_time_s", N),
            ("x_m", N),
            ("y_m", N),
            ("psi_rad", N),
            ("count", I),
            ("rejected_beams", I),
            ("rejected_beams_total", I),
            ("clusters", I),
            ("dropped_clusters", I),
            ("tracks", "tracks"),
        ],
    ),
    fox("/sonar/scan", "foxglove.LaserScan", schemas::LASER_SCAN),
    fox("/vehicle/pose", "foxglove.PoseInFrame", schemas::POSE_IN_FRAME),
    fox("/tf", "foxglove.FrameTransform", schemas::FRAME_TRANSFORM),
    fox("/world/obstacles", "foxglove.SceneUpdate", schemas::SCENE_UPDATE),
    fox("/world/moving_obstacles", "foxglove.SceneUpdate", schemas::SCENE_UPDATE),
    fox("/tracker/tracks", "foxglove.SceneUpdate", schemas::SCENE_UPDATE),
    fox("/guidance/heading", "foxglove.SceneUpdate", schemas::SCENE_UPDATE),
    own(
        "/command",
        "uuv.Command",
        "Command",
        &[
            ("cycle", I),
            ("sim_time_s", N),
            ("yaw_delta_deg", N),
            ("heading_deg", N),
            ("speed_mps", N),
            ("fail_safe", B),
            ("compute_ms", N),
        ],
    ),
    own(
        "/latency",
        "uuv.Latency",
        "Latency",
        &[
            ("cycle", I),
            ("cycle_ms", N),
            ("sonar_ms", N),
            ("inference_ms", N),
            ("control_ms", N),
            ("dynamics_ms", N),
            ("tracker_ms", N),
        ],
    ),
    fox("/supervisor/log", "foxglove.Log", schemas::LOG),
];

/// Number of channels.
pub const CHANNEL_COUNT: usize = 18;

/// Channel indices.
pub mod ch {
    /// `uuv/clock`.
    pub const CLOCK: usize = 0;
    /// `uuv/vehicle_state`.
    pub const STATE: usize = 1;
    /// `uuv/sonar_frame`.
    pub const SONAR: usize = 2;
    /// `uuv/guidance`.
    pub const GUIDANCE: usize = 3;
    /// `uuv/actuation`.
    pub const ACTUATION: usize = 4;
    /// `uuv/world_status`.
    pub const WORLD: usize = 5;
    /// `uuv/health`.
    pub const HEALTH: usize = 6;
    /// `uuv/obstacle_tracks`.
    pub const TRACKS: usize = 7;
    /// `/sonar/scan`.
    pub const SCAN: usize = 8;
    /// `/vehicle/pose`.
    pub const POSE: usize = 9;
    /// `/tf`.
    pub const TF: usize = 10;
    /// `/world/obstacles`.
    pub const OBSTACLES: usize = 11;
    /// `/world/moving_obstacles`.
    pub const MOVING: usize = 12;
    /// `/tracker/tracks`.
    pub const TRACK_SCENE: usize = 13;
    /// `/guidance/heading`.
    pub const HEADING: usize = 14;
    /// `/command`.
    pub const COMMAND: usize = 15;
    /// `/latency`.
    pub const LATENCY: usize = 16;
    /// `/supervisor/log`.
    pub const LOG: usize = 17;
}

const fn own(
    topic: &'static str,
    schema_name: &'static str,
    title: &'static str,
    fields: &'static [(&'static str, &'static str)],
) -> ChannelDef {
    ChannelDef { topic, schema_name, schema: SchemaSrc::Own(title, fields) }
}

const fn fox(topic: &'static str, schema_name: &'static str, text: &'static str) -> ChannelDef {
    ChannelDef { topic, schema_name, schema: SchemaSrc::Foxglove(text) }
}

fn own_schema(title: &str, fields: &[(&str, &str)]) -> Vec<u8> {
    let mut props = serde_json::Map::new();
    for (name, ty) in fields {
        let v = match *ty {
            "ranges" => json!({"type": "array", "items": {"type": "number"}}),
            "tracks" => json!({"type": "array", "items": {"type": "object", "properties": {
                "id": {"type": "integer"}, "status": {"type": "integer"},
                "x_m": {"type": "number"}, "y_m": {"type": "number"},
                "vx_mps": {"type": "number"}, "vy_mps": {"type": "number"},
                "speed_mps": {"type": "number"},
                "covariance": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
                "age_s": {"type": "number"}, "time_since_update_s": {"type": "number"},
                "hits": {"type": "integer"}, "misses": {"type": "integer"},
                "extent_m": {"type": "number"}, "radius_m": {"type": "number"}}}}),
            _ => json!({ "type": ty }),
        };
        props.insert((*name).to_string(), v);
    }
    serde_json::to_vec(&json!({"title": title, "type": "object", "properties": props}))
        .unwrap_or_default()
}

/// A north-east point of the simulation as an east-north (`world`) point.
pub fn enu(x_north_m: f64, y_east_m: f64) -> (f64, f64) {
    (y_east_m, x_north_m)
}

/// A heading (from north towards east) as a `world` yaw (from east towards north).
pub fn enu_yaw(psi_rad: f64) -> f64 {
    FRAC_PI_2 - psi_rad
}

/// A bearing relative to the heading (positive to starboard) as a `base_link` angle
/// (counter-clockwise about z up: positive to port).
pub fn flu_angle(bearing_rad: f64) -> f64 {
    -bearing_rad
}

/// Foxglove `time` of simulated seconds (0 for a negative or non-finite time).
pub fn time(t_s: f64) -> Value {
    let ns = if t_s.is_finite() && t_s > 0.0 { (t_s * 1e9).round() as u64 } else { 0 };
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A finite number for JSON (`NaN` and infinities would be written as `null`, which no
/// schema's `number` accepts): non-finite values become 0.
fn f(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

fn quat_yaw(yaw: f64) -> Value {
    let h = f(yaw) / 2.0;
    json!({"x": 0.0, "y": 0.0, "z": h.sin(), "w": h.cos()})
}

fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Value {
    json!({"position": {"x": f(x), "y": f(y), "z": f(z)}, "orientation": quat_yaw(yaw)})
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

/// A scene entity with every field the schema requires (empty primitive lists).
fn entity(t_s: f64, id: String, frame: &str) -> serde_json::Map<String, Value> {
    let v = json!({
        "timestamp": time(t_s), "frame_id": frame, "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": []
    });
    match v {
        Value::Object(m) => m,
        _ => serde_json::Map::new(),
    }
}

/// An arrow in `world` from the east-north point `(e, n)` along `yaw`, `length` metres long.
fn arrow(e: f64, n: f64, yaw: f64, length: f64, c: Value) -> Value {
    let length = f(length).max(0.0);
    json!({"pose": pose(e, n, 0.5, yaw), "shaft_length": length * 0.8,
        "shaft_diameter": 0.6, "head_length": length * 0.2 + 0.5, "head_diameter": 1.5,
        "color": c})
}

fn text(e: f64, n: f64, s: String) -> Value {
    json!({"pose": pose(e, n, 3.0, 0.0), "billboard": true, "font_size": 12.0,
        "scale_invariant": true, "color": color(1.0, 1.0, 1.0, 1.0), "text": s})
}

fn line_loop(points: &[(f64, f64)], thickness: f64, c: Value) -> Value {
    let pts: Vec<Value> =
        points.iter().map(|(e, n)| json!({"x": f(*e), "y": f(*n), "z": 0.0})).collect();
    json!({"type": 1, "pose": pose(0.0, 0.0, 0.0, 0.0), "thickness": thickness,
        "scale_invariant": false, "points": pts, "color": c, "colors": [], "indices": []})
}

fn scene(deletions: Vec<Value>, entities: Vec<Value>) -> Value {
    json!({"deletions": deletions, "entities": entities})
}

/// Seconds of motion a velocity arrow shows (its length is speed x this).
pub const ARROW_HORIZON_S: f64 = 10.0;

/// Cycles between two messages of the static scene (`/world/obstacles`: static obstacles, the
/// map's edge and the target), so a client that joins late gets it within this many cycles.
pub const STATIC_SCENE_EVERY: u64 = 10;

/// One encoded message: channel index, publish time (simulated ns) and the JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoded {
    /// Index in [`CHANNELS`].
    pub channel: usize,
    /// Publish time, simulated ns since the mission's start.
    pub publish_time_ns: u64,
    /// The message.
    pub value: Value,
}

/// Simulated seconds as ns (0 for a negative or non-finite time).
pub fn sim_ns(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s >= 0.0 { (t_s * 1e9) as u64 } else { 0 }
}

/// Level of a [`LogEvent`] (the values of `foxglove.LogLevel`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Information.
    Info = 2,
    /// A fault that was handled.
    Warning = 3,
    /// A fault that stopped or aborted the run.
    Error = 4,
}

/// A supervisor event for `/supervisor/log`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogEvent {
    /// Wall clock when it was logged, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// The decision cycle it belongs to.
    pub cycle: u64,
    /// Level.
    pub level: Level,
    /// Who it concerns (`supervisor`, `inference`, ...).
    pub name: String,
    /// What happened.
    pub message: String,
}

/// The latencies of one cycle, as they arrive.
#[derive(Debug, Clone, Copy, Default)]
struct LatencyRow {
    cycle: u64,
    tick_log_ns: Option<u64>,
    cycle_ns: Option<u64>,
    /// sonar, inference, control, dynamics, tracker.
    stages: [Option<u64>; 5],
}

/// Encodes the bus messages of a run into the messages of every channel. Stateful: it keeps
/// the decision state (for the commanded heading), the true world (from the scenario) and the
/// latencies of the cycles not yet published.
#[derive(Debug)]
pub struct Encoder {
    world: Option<World>,
    /// Per obstacle of `world`: whether it moves.
    moving: Vec<bool>,
    target: Option<TargetSpec>,
    map: Option<(f64, f64)>,
    decision_state: Option<VehicleState>,
    last_static_cycle: Option<u64>,
    latency: VecDeque<LatencyRow>,
    /// Latency rows are published this many cycles after their own (late health reports).
    latency_lag: u64,
}

impl Encoder {
    /// An encoder for a run of the scenario `scenario_toml` (none, or one that does not
    /// parse: no true obstacles, no target).
    pub fn new(scenario_toml: Option<&str>) -> Self {
        let scenario = scenario_toml.and_then(|t| match Scenario::from_toml_str(t, "recording") {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!(error = %e, "recording: scenario unreadable, no obstacles in the scene");
                None
            }
        });
        Self {
            world: scenario.as_ref().map(World::new),
            moving: scenario
                .as_ref()
                .map(|s| s.all_obstacles().iter().map(|o| o.is_moving()).collect())
                .unwrap_or_default(),
            target: scenario.as_ref().map(|s| s.target),
            map: scenario.as_ref().map(|s| (s.map.height_m, s.map.width_m)),
            decision_state: None,
            last_static_cycle: None,
            latency: VecDeque::with_capacity(8),
            latency_lag: 2,
        }
    }

    /// The messages of one bus message received at `log_time_ns` (wall clock), appended to
    /// `out`.
    pub fn encode(&mut self, msg: &Msg, log_time_ns: u64, out: &mut Vec<Encoded>) {
        let (channel, sim, value) = encode_raw(msg);
        out.push(Encoded { channel, publish_time_ns: sim_ns(sim), value });
        match msg {
            Msg::Clock(t) => {
                if t.stop == 0 {
                    self.on_tick(t.cycle, t.sim_time_s, log_time_ns, out);
                }
            }
            Msg::State(v) => self.on_state(v, out),
            Msg::Sonar(s) => self.on_sonar(s, out),
            Msg::Guidance(g) => {
                let psi = self.decision_state.filter(|s| s.cycle == g.cycle).map(|s| s.psi_rad);
                if !g.is_fail_safe() {
                    self.stage(g.cycle, 1, g.compute_ns);
                }
                self.on_guidance(g, psi, out);
            }
            Msg::Actuation(_) => {}
            Msg::World(w) => self.on_world(w, log_time_ns),
            Msg::Health(h) => self.on_health(h),
        }
    }

    /// The messages of an obstacle-tracks message.
    pub fn encode_tracks(&mut self, t: &ObstacleTracks, out: &mut Vec<Encoded>) {
        let (sim, value) = encode_tracks_raw(t);
        out.push(Encoded { channel: ch::TRACKS, publish_time_ns: sim_ns(sim), value });
        let mut ents = Vec::with_capacity(t.tracks().len());
        for tr in t.tracks() {
            let (e, n) = enu(tr.x_m, tr.y_m);
            let (ve, vn) = enu(tr.vx_mps, tr.vy_mps);
            let speed = ve.hypot(vn);
            let confirmed = tr.is_confirmed();
            let c = if confirmed { color(1.0, 0.55, 0.0, 0.8) } else { color(0.7, 0.7, 0.7, 0.5) };
            let d = (2.0 * f(tr.radius_m)).max(1.0);
            let mut en = entity(t.time_s, format!("track-{}", tr.id), "world");
            en.insert(
                "cylinders".into(),
                json!([{"pose": pose(e, n, 0.5, 0.0), "size": {"x": d, "y": d, "z": 1.0},
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": c.clone()}]),
            );
            if speed > 0.05 {
                en.insert(
                    "arrows".into(),
                    json!([arrow(e, n, vn.atan2(ve), speed * ARROW_HORIZON_S, c)]),
                );
            }
            en.insert("texts".into(), json!([text(e, n, format!("{} {:.1} m/s", tr.id, speed))]));
            en.insert(
                "metadata".into(),
                json!([
                    {"key": "status", "value": if confirmed { "confirmed" } else { "tentative" }},
                    {"key": "hits", "value": tr.hits.to_string()},
                ]),
            );
            ents.push(Value::Object(en));
        }
        let del = json!([{"timestamp": time(t.time_s), "type": 1, "id": ""}]);
        let value = json!({"deletions": del, "entities": ents});
        out.push(Encoded { channel: ch::TRACK_SCENE, publish_time_ns: sim_ns(t.time_s), value });
    }

    /// The `foxglove.Log` message of a supervisor event.
    pub fn encode_log(&mut self, e: &LogEvent, out: &mut Vec<Encoded>) {
        let t = ipc::decision_time_s(e.cycle);
        let value = json!({"timestamp": time(t), "level": e.level as u8,
            "message": format!("cycle {}: {}", e.cycle, e.message), "name": e.name,
            "file": "", "line": 0});
        out.push(Encoded { channel: ch::LOG, publish_time_ns: sim_ns(t), value });
    }

    /// At the end of the stream: the latency rows still held back.
    pub fn flush(&mut self, out: &mut Vec<Encoded>) {
        while let Some(r) = self.latency.pop_front() {
            push_latency(&r, out);
        }
    }

    fn on_tick(&mut self, cycle: u64, t_s: f64, log_time_ns: u64, out: &mut Vec<Encoded>) {
        // Rows old enough: published (their late health reports had time to come).
        while let Some(r) = self.latency.front() {
            if r.cycle + self.latency_lag <= cycle {
                let r = self.latency.pop_front().unwrap_or_default();
                push_latency(&r, out);
            } else {
                break;
            }
        }
        self.row(cycle).tick_log_ns = Some(log_time_ns);
        let due = match self.last_static_cycle {
            None => true,
            Some(k) => cycle >= k + STATIC_SCENE_EVERY || cycle < k,
        };
        if due {
            self.last_static_cycle = Some(cycle);
            self.static_scene(t_s, out);
        }
    }

    fn row(&mut self, cycle: u64) -> &mut LatencyRow {
        let i = match self.latency.iter().position(|r| r.cycle == cycle) {
            Some(i) => i,
            None => {
                if self.latency.len() >= 8 {
                    self.latency.pop_front();
                }
                self.latency.push_back(LatencyRow { cycle, ..Default::default() });
                self.latency.len() - 1
            }
        };
        &mut self.latency[i]
    }

    /// Records a stage's compute time for a cycle still held back.
    fn stage(&mut self, cycle: u64, stage: usize, ns: u64) {
        if ns == 0 {
            return;
        }
        if let Some(r) = self.latency.iter_mut().find(|r| r.cycle == cycle) {
            r.stages[stage] = Some(ns);
        }
    }

    fn on_health(&mut self, h: &HealthReport) {
        let stage = match ProcessRole::from_code(h.role) {
            Some(ProcessRole::Sonar) => 0,
            Some(ProcessRole::Control) => 2,
            Some(ProcessRole::Dynamics) => 3,
            Some(ProcessRole::Tracker) => 4,
            _ => return,
        };
        self.stage(h.cycle, stage, h.last_step_ns);
    }

    fn on_world(&mut self, w: &WorldStatus, log_time_ns: u64) {
        let end = ipc::tick_time_s(w.cycle, shared_types::CONTROL_TICKS_PER_DECISION);
        if w.sim_time_s == end
            && let Some(r) = self.latency.iter_mut().find(|r| r.cycle == w.cycle)
            && r.cycle_ns.is_none()
            && let Some(t0) = r.tick_log_ns
        {
            r.cycle_ns = Some(log_time_ns.saturating_sub(t0).max(1));
        }
    }

    fn on_state(&mut self, v: &VehicleState, out: &mut Vec<Encoded>) {
        if v.tick == 0 {
            self.decision_state = Some(*v);
        }
        let (e, n) = enu(v.x_m, v.y_m);
        let yaw = enu_yaw(v.psi_rad);
        let t = sim_ns(v.sim_time_s);
        out.push(Encoded {
            channel: ch::POSE,
            publish_time_ns: t,
            value: json!({"timestamp": time(v.sim_time_s), "frame_id": "world",
                "pose": pose(e, n, 0.0, yaw)}),
        });
        out.push(Encoded {
            channel: ch::TF,
            publish_time_ns: t,
            value: transform(v.sim_time_s, "world", "base_link", e, n, yaw),
        });
    }

    fn on_sonar(&mut self, s: &SonarFrame, out: &mut Vec<Encoded>) {
        let t = sim_ns(s.sim_time_s);
        // Beam i has bearing b_i (positive to starboard); in `sonar` (z up) its angle is -b_i,
        // so the ranges go in reverse beam order for the angles to increase.
        let ranges: Vec<f64> = s.ranges_m.iter().rev().map(|r| f(f64::from(*r))).collect();
        out.push(Encoded {
            channel: ch::TF,
            publish_time_ns: t,
            value: transform(s.sim_time_s, "base_link", "sonar", 0.0, 0.0, 0.0),
        });
        out.push(Encoded {
            channel: ch::SCAN,
            publish_time_ns: t,
            value: json!({"timestamp": time(s.sim_time_s), "frame_id": "sonar",
                "pose": pose(0.0, 0.0, 0.0, 0.0),
                "start_angle": flu_angle(beam_bearing_rad(BEAM_COUNT - 1)),
                "end_angle": flu_angle(beam_bearing_rad(0)),
                "ranges": ranges, "intensities": []}),
        });
        // The true moving obstacles at the scan's time.
        if let Some(w) = self.world.as_mut() {
            w.set_time(f(s.sim_time_s).max(0.0));
            let mut ents = Vec::new();
            for i in 0..w.obstacle_count() {
                if self.moving.get(i).copied().unwrap_or(false) {
                    ents.push(obstacle_entity(w, i, s.sim_time_s, Some(w.obstacle_velocity(i))));
                }
            }
            if !ents.is_empty() {
                out.push(Encoded {
                    channel: ch::MOVING,
                    publish_time_ns: t,
                    value: scene(Vec::new(), ents),
                });
            }
        }
    }

    fn on_guidance(
        &mut self,
        g: &shared_types::Guidance,
        psi: Option<f64>,
        out: &mut Vec<Encoded>,
    ) {
        let t = sim_ns(g.sim_time_s);
        let heading = psi.map(|p| p + g.yaw_delta_rad);
        let mut cmd = json!({"cycle": g.cycle, "sim_time_s": f(g.sim_time_s),
            "yaw_delta_deg": f(g.yaw_delta_rad.to_degrees()),
            "speed_mps": f(g.speed_mps), "fail_safe": g.is_fail_safe(),
            "compute_ms": g.compute_ns as f64 / 1e6});
        if let Some(h) = heading {
            cmd["heading_deg"] = json!(f(h.to_degrees().rem_euclid(360.0)));
        }
        out.push(Encoded { channel: ch::COMMAND, publish_time_ns: t, value: cmd });
        if let (Some(h), Some(s)) = (heading, self.decision_state.filter(|s| s.cycle == g.cycle)) {
            let (e, n) = enu(s.x_m, s.y_m);
            let c = if g.is_fail_safe() {
                color(1.0, 0.1, 0.1, 0.9)
            } else {
                color(0.1, 0.9, 0.3, 0.9)
            };
            let mut en = entity(g.sim_time_s, "commanded-heading".into(), "world");
            let len = g.speed_mps.max(0.5) * ARROW_HORIZON_S;
            en.insert("arrows".into(), json!([arrow(e, n, enu_yaw(h), len, c)]));
            out.push(Encoded {
                channel: ch::HEADING,
                publish_time_ns: t,
                value: scene(Vec::new(), vec![Value::Object(en)]),
            });
        }
    }

    /// `/world/obstacles`: the static obstacles, the map's edge and the target.
    fn static_scene(&mut self, t_s: f64, out: &mut Vec<Encoded>) {
        let mut ents = Vec::new();
        if let Some((h, w)) = self.map {
            let mut en = entity(t_s, "map-edge".into(), "world");
            let corners = [enu(0.0, 0.0), enu(h, 0.0), enu(h, w), enu(0.0, w)];
            en.insert("lines".into(), json!([line_loop(&corners, 1.0, color(0.5, 0.6, 1.0, 1.0))]));
            ents.push(Value::Object(en));
        }
        if let Some(tg) = self.target {
            let (e, n) = enu(tg.x_m, tg.y_m);
            let d = 2.0 * f(tg.radius_m);
            let mut en = entity(t_s, "target".into(), "world");
            en.insert(
                "cylinders".into(),
                json!([{"pose": pose(e, n, 0.0, 0.0), "size": {"x": d, "y": d, "z": 0.5},
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color(0.1, 0.8, 0.1, 0.6)}]),
            );
            en.insert("texts".into(), json!([text(e, n, "target".into())]));
            ents.push(Value::Object(en));
        }
        if let Some(w) = self.world.as_ref() {
            for i in 0..w.obstacle_count() {
                if self.moving.get(i).copied().unwrap_or(false) {
                    continue;
                }
                ents.push(obstacle_entity(w, i, t_s, None));
            }
        }
        if !ents.is_empty() {
            out.push(Encoded {
                channel: ch::OBSTACLES,
                publish_time_ns: sim_ns(t_s),
                value: scene(Vec::new(), ents),
            });
        }
    }
}

fn obstacle_entity(w: &World, i: usize, t_s: f64, velocity: Option<[f64; 2]>) -> Value {
    let pts: Vec<(f64, f64)> = w.obstacle_vertices(i).iter().map(|p| enu(p[0], p[1])).collect();
    let mut en = entity(t_s, format!("obstacle-{i}"), "world");
    let c = if velocity.is_some() { color(1.0, 0.2, 0.8, 1.0) } else { color(0.9, 0.9, 0.9, 1.0) };
    en.insert("lines".into(), json!([line_loop(&pts, 0.8, c.clone())]));
    if let Some(v) = velocity {
        let c0 = w.obstacle_centroid(i);
        let (e, n) = enu(c0[0], c0[1]);
        let (ve, vn) = enu(v[0], v[1]);
        let speed = ve.hypot(vn);
        if speed > 0.0 {
            en.insert(
                "arrows".into(),
                json!([arrow(e, n, vn.atan2(ve), speed * ARROW_HORIZON_S, c)]),
            );
        }
    }
    Value::Object(en)
}

fn transform(t_s: f64, parent: &str, child: &str, x: f64, y: f64, yaw: f64) -> Value {
    json!({"timestamp": time(t_s), "parent_frame_id": parent, "child_frame_id": child,
        "translation": {"x": f(x), "y": f(y), "z": 0.0}, "rotation": quat_yaw(yaw)})
}

fn push_latency(r: &LatencyRow, out: &mut Vec<Encoded>) {
    let ms = |ns: Option<u64>| ns.map(|n| json!(n as f64 / 1e6));
    let mut v = serde_json::Map::new();
    v.insert("cycle".into(), json!(r.cycle));
    let names = ["sonar_ms", "inference_ms", "control_ms", "dynamics_ms", "tracker_ms"];
    if let Some(x) = ms(r.cycle_ns) {
        v.insert("cycle_ms".into(), x);
    }
    for (k, name) in names.iter().enumerate() {
        if let Some(x) = ms(r.stages[k]) {
            v.insert((*name).into(), x);
        }
    }
    out.push(Encoded {
        channel: ch::LATENCY,
        publish_time_ns: sim_ns(ipc::decision_time_s(r.cycle)),
        value: Value::Object(v),
    });
}

/// JSON of an obstacle-tracks message on `uuv/obstacle_tracks` (the `count` valid tracks),
/// with its simulated time.
pub fn encode_tracks_raw(m: &ObstacleTracks) -> (f64, Value) {
    let tracks: Vec<Value> = m
        .tracks()
        .iter()
        .map(|t| {
            json!({"id": t.id, "status": t.status, "x_m": t.x_m, "y_m": t.y_m,
                "vx_mps": t.vx_mps, "vy_mps": t.vy_mps, "speed_mps": t.speed_mps(),
                "covariance": t.covariance, "age_s": t.age_s,
                "time_since_update_s": t.time_since_update_s, "hits": t.hits,
                "misses": t.misses, "extent_m": t.extent_m, "radius_m": t.radius_m})
        })
        .collect();
    (
        m.time_s,
        json!({"cycle": m.cycle, "scan": m.scan, "sim_time_s": m.time_s, "x_m": m.pose.x_m,
            "y_m": m.pose.y_m, "psi_rad": m.pose.psi_rad, "count": m.count,
            "rejected_beams": m.rejected_beams, "rejected_beams_total": m.rejected_beams_total,
            "clusters": m.clusters, "dropped_clusters": m.dropped_clusters, "tracks": tracks}),
    )
}

/// JSON of one message on its raw channel: the channel index, its simulated time, the JSON.
pub fn encode_raw(msg: &Msg) -> (usize, f64, Value) {
    match msg {
        Msg::Clock(m) => (
            ch::CLOCK,
            m.sim_time_s,
            json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "budget_ns": m.budget_ns, "mode": m.mode, "stop": m.stop != 0}),
        ),
        Msg::State(m) => (
            ch::STATE,
            m.sim_time_s,
            json!({"cycle": m.cycle, "tick": m.tick, "sim_time_s": m.sim_time_s, "x_m": m.x_m, "y_m": m.y_m, "psi_rad": m.psi_rad, "psi_deg": m.psi_rad.to_degrees(), "u_mps": m.u_mps, "v_mps": m.v_mps, "r_radps": m.r_radps}),
        ),
        Msg::Sonar(m) => {
            let min = m.ranges_m.iter().copied().fold(f32::INFINITY, f32::min);
            (
                ch::SONAR,
                m.sim_time_s,
                json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "x_m": m.pose.x_m, "y_m": m.pose.y_m, "psi_rad": m.pose.psi_rad, "min_range_m": min, "ranges_m": m.ranges_m.to_vec()}),
            )
        }
        Msg::Guidance(m) => (
            ch::GUIDANCE,
            m.sim_time_s,
            json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "yaw_delta_rad": m.yaw_delta_rad, "yaw_delta_deg": m.yaw_delta_rad.to_degrees(), "speed_mps": m.speed_mps, "compute_ns": m.compute_ns, "policy": m.policy, "fail_safe": m.fail_safe != 0}),
        ),
        Msg::Actuation(m) => (
            ch::ACTUATION,
            m.sim_time_s,
            json!({"cycle": m.cycle, "tick": m.tick, "sim_time_s": m.sim_time_s, "tau_u_n": m.tau_u_n, "tau_r_nm": m.tau_r_nm, "fail_safe": m.fail_safe != 0}),
        ),
        Msg::World(m) => (
            ch::WORLD,
            m.sim_time_s,
            json!({"cycle": m.cycle, "sim_time_s": m.sim_time_s, "clearance_m": m.clearance_m, "target_distance_m": m.target_distance_m, "collision": m.collision != 0, "out_of_map": m.out_of_map != 0, "target_reached": m.target_reached != 0}),
        ),
        Msg::Health(m) => (
            ch::HEALTH,
            0.0,
            json!({"role": m.role, "state": m.state, "pid": m.pid, "wakes": m.wakes, "seq": m.seq, "cycle": m.cycle, "last_step_ns": m.last_step_ns, "rejected_inputs": m.rejected_inputs, "deadline_misses": m.deadline_misses}),
        ),
    }
}

/// The message of one raw bus channel's JSON ([`encode_raw`]'s inverse) for the channels a
/// replay puts back on the bus: `uuv/clock`, `uuv/vehicle_state`, `uuv/sonar_frame`,
/// `uuv/guidance`, `uuv/actuation` and `uuv/world_status` (`Ok(None)` for any other topic).
/// Numbers are read back bit for bit (JSON numbers print the shortest round-trip form); the
/// derived fields (`psi_deg`, `min_range_m`, ...) are ignored. A missing field, a wrong type or
/// a sonar frame without its 80 ranges is an error naming the field.
pub fn decode_raw(topic: &str, v: &Value) -> Result<Option<Msg>, String> {
    let f = |k: &str| {
        v.get(k).and_then(Value::as_f64).ok_or_else(|| format!("field {k:?}: not a number"))
    };
    let u = |k: &str| {
        v.get(k)
            .and_then(Value::as_u64)
            .ok_or_else(|| format!("field {k:?}: not an unsigned integer"))
    };
    let u32f = |k: &str| {
        u(k).and_then(|x| u32::try_from(x).map_err(|_| format!("field {k:?}: {x} out of range")))
    };
    let b = |k: &str| {
        v.get(k)
            .and_then(Value::as_bool)
            .map(u8::from)
            .ok_or_else(|| format!("field {k:?}: not a boolean"))
    };
    Ok(Some(match topic {
        "uuv/clock" => Msg::Clock(shared_types::ClockTick {
            cycle: u("cycle")?,
            sim_time_s: f("sim_time_s")?,
            budget_ns: u("budget_ns")?,
            mode: u32f("mode")?,
            stop: b("stop")?,
            _pad: [0; 3],
        }),
        "uuv/vehicle_state" => Msg::State(VehicleState {
            cycle: u("cycle")?,
            tick: u32f("tick")?,
            _pad: 0,
            sim_time_s: f("sim_time_s")?,
            x_m: f("x_m")?,
            y_m: f("y_m")?,
            psi_rad: f("psi_rad")?,
            u_mps: f("u_mps")?,
            v_mps: f("v_mps")?,
            r_radps: f("r_radps")?,
        }),
        "uuv/sonar_frame" => {
            let r = v
                .get("ranges_m")
                .and_then(Value::as_array)
                .ok_or("field \"ranges_m\": not an array")?;
            if r.len() != shared_types::BEAM_COUNT {
                return Err(format!(
                    "field \"ranges_m\": {} ranges, not {}",
                    r.len(),
                    shared_types::BEAM_COUNT
                ));
            }
            let mut ranges_m = [0f32; shared_types::BEAM_COUNT];
            for (i, (o, x)) in ranges_m.iter_mut().zip(r).enumerate() {
                *o = x.as_f64().ok_or_else(|| format!("field \"ranges_m\"[{i}]: not a number"))?
                    as f32;
            }
            Msg::Sonar(SonarFrame {
                cycle: u("cycle")?,
                sim_time_s: f("sim_time_s")?,
                pose: shared_types::Pose { x_m: f("x_m")?, y_m: f("y_m")?, psi_rad: f("psi_rad")? },
                ranges_m,
            })
        }
        "uuv/guidance" => Msg::Guidance(shared_types::Guidance {
            cycle: u("cycle")?,
            sim_time_s: f("sim_time_s")?,
            yaw_delta_rad: f("yaw_delta_rad")?,
            speed_mps: f("speed_mps")?,
            compute_ns: u("compute_ns")?,
            policy: u32f("policy")?,
            fail_safe: b("fail_safe")?,
            _pad: [0; 3],
        }),
        "uuv/actuation" => Msg::Actuation(shared_types::Actuation {
            cycle: u("cycle")?,
            tick: u32f("tick")?,
            fail_safe: b("fail_safe")?,
            _pad: [0; 3],
            sim_time_s: f("sim_time_s")?,
            tau_u_n: f("tau_u_n")?,
            tau_r_nm: f("tau_r_nm")?,
        }),
        "uuv/world_status" => Msg::World(WorldStatus {
            cycle: u("cycle")?,
            sim_time_s: f("sim_time_s")?,
            clearance_m: f("clearance_m")?,
            target_distance_m: f("target_distance_m")?,
            collision: b("collision")?,
            out_of_map: b("out_of_map")?,
            target_reached: b("target_reached")?,
            _pad: [0; 5],
        }),
        _ => return Ok(None),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::{ClockTick, Guidance, Pose, TrackEstimate};

    const SCENARIO: &str = r#"
name = "t"
time_limit_s = 40.0
[map]
width_m = 800.0
height_m = 1200.0
[start]
x_m = 100.0
y_m = 400.0
[target]
x_m = 250.0
y_m = 400.0
[[obstacles]]
shape = "rectangle"
center = [170.0, 430.0]
size = [20.0, 20.0]
[[obstacles]]
shape = "rectangle"
center = [200.0, 360.0]
size = [30.0, 20.0]
velocity = [0.0, 0.5]
"#;

    /// Every bus message a replay decodes reads back from its raw JSON as it was, bit for bit.
    #[test]
    fn raw_channels_decode_back_to_their_messages() {
        let ranges: [f32; BEAM_COUNT] =
            core::array::from_fn(|i| if i % 7 == 0 { 120.0 } else { 0.1 + i as f32 * 1.37 });
        let msgs = [
            Msg::Clock(ClockTick {
                cycle: 4,
                sim_time_s: 4.0,
                budget_ns: 250_000_000,
                mode: 1,
                stop: 1,
                _pad: [0; 3],
            }),
            Msg::State(VehicleState {
                cycle: 7,
                tick: 3,
                _pad: 0,
                sim_time_s: 7.3,
                x_m: 0.1 + 0.2,
                y_m: -1e-300,
                psi_rad: 12.566_370_614_359_172,
                u_mps: 2.057_777_777_777_778,
                v_mps: -0.0,
                r_radps: f64::MIN_POSITIVE,
            }),
            Msg::Sonar(SonarFrame {
                cycle: 9,
                sim_time_s: 9.0,
                pose: Pose { x_m: 101.25, y_m: 399.999_999_999_9, psi_rad: -3.0 },
                ranges_m: ranges,
            }),
            Msg::Guidance(Guidance {
                cycle: 9,
                sim_time_s: 9.0,
                yaw_delta_rad: -0.261_799_387_799_149_4,
                speed_mps: 1.5,
                compute_ns: 123_456,
                policy: 2,
                fail_safe: 1,
                _pad: [0; 3],
            }),
            Msg::Actuation(shared_types::Actuation {
                cycle: 9,
                tick: 9,
                fail_safe: 0,
                _pad: [0; 3],
                sim_time_s: 9.9,
                tau_u_n: 1234.5,
                tau_r_nm: -77.125,
            }),
            Msg::World(WorldStatus {
                cycle: 9,
                sim_time_s: 10.0,
                clearance_m: 33.3,
                target_distance_m: 1e3 / 3.0,
                collision: 0,
                out_of_map: 1,
                target_reached: 0,
                _pad: [0; 5],
            }),
        ];
        for m in &msgs {
            let (c, _, v) = encode_raw(m);
            // through the text, as the file holds it
            let text = serde_json::to_vec(&v).expect("json");
            let back: Value = serde_json::from_slice(&text).expect("parse");
            let got = decode_raw(CHANNELS[c].topic, &back).expect("decodes").expect("a bus topic");
            assert_eq!(&got, m, "{}", CHANNELS[c].topic);
            if let (Msg::State(a), Msg::State(b)) = (&got, m) {
                assert_eq!(a.v_mps.to_bits(), b.v_mps.to_bits(), "-0.0 kept");
            }
        }
        assert_eq!(decode_raw("/sonar/scan", &json!({})), Ok(None));
        let (_, _, mut v) = encode_raw(&msgs[2]);
        v["ranges_m"].as_array_mut().expect("ranges").pop();
        let e = decode_raw("uuv/sonar_frame", &v).expect_err("79 ranges");
        assert!(e.contains("79 ranges, not 80"), "{e}");
        let (_, _, mut v) = encode_raw(&msgs[1]);
        v["x_m"] = json!("north");
        let e = decode_raw("uuv/vehicle_state", &v).expect_err("a string");
        assert!(e.contains("\"x_m\""), "{e}");
    }

    fn validators() -> Vec<jsonschema::Validator> {
        CHANNELS
            .iter()
            .map(|c| {
                let v: Value = serde_json::from_slice(&c.schema_bytes()).expect("schema JSON");
                jsonschema::validator_for(&v)
                    .unwrap_or_else(|e| panic!("{}: not a JSON schema: {e}", c.topic))
            })
            .collect()
    }

    /// Two cycles of every kind of message, as the supervisor drains them.
    fn sample_run(enc: &mut Encoder) -> Vec<Encoded> {
        let mut out = Vec::new();
        for k in 0..4u64 {
            let t = ipc::decision_time_s(k);
            let log0 = 1_000_000_000 * (k + 1);
            enc.encode(
                &Msg::Clock(ClockTick { cycle: k, sim_time_s: t, ..Default::default() }),
                log0,
                &mut out,
            );
            let state = VehicleState {
                cycle: k,
                tick: 0,
                sim_time_s: t,
                x_m: 100.0 + 2.0 * k as f64,
                y_m: 400.0,
                psi_rad: 0.1,
                u_mps: 2.0,
                ..Default::default()
            };
            enc.encode(&Msg::State(state), log0 + 10, &mut out);
            let mut frame = SonarFrame {
                cycle: k,
                sim_time_s: t,
                pose: Pose { x_m: state.x_m, y_m: state.y_m, psi_rad: state.psi_rad },
                ..Default::default()
            };
            frame.ranges_m[3] = 42.5;
            enc.encode(&Msg::Sonar(frame), log0 + 20, &mut out);
            let g = Guidance {
                cycle: k,
                sim_time_s: t,
                yaw_delta_rad: 0.2,
                speed_mps: 2.0,
                compute_ns: 1_500_000,
                fail_safe: u8::from(k == 2),
                ..Default::default()
            };
            enc.encode(&Msg::Guidance(g), log0 + 30, &mut out);
            enc.encode(
                &Msg::Actuation(shared_types::Actuation { cycle: k, ..Default::default() }),
                log0 + 40,
                &mut out,
            );
            enc.encode(
                &Msg::Health(HealthReport {
                    role: ProcessRole::Control as u32,
                    cycle: k,
                    last_step_ns: 300_000,
                    ..Default::default()
                }),
                log0 + 50,
                &mut out,
            );
            enc.encode(
                &Msg::World(WorldStatus {
                    cycle: k,
                    sim_time_s: ipc::tick_time_s(k, shared_types::CONTROL_TICKS_PER_DECISION),
                    ..Default::default()
                }),
                log0 + 5_000_000,
                &mut out,
            );
            let mut tracks = ObstacleTracks { cycle: k, time_s: t, count: 2, ..Default::default() };
            tracks.tracks[0] = TrackEstimate {
                id: 1,
                x_m: 200.0,
                y_m: 360.0,
                vy_mps: 0.5,
                radius_m: 10.0,
                ..Default::default()
            };
            tracks.tracks[1] =
                TrackEstimate { id: 2, x_m: 170.0, y_m: 430.0, ..Default::default() };
            enc.encode_tracks(&tracks, &mut out);
        }
        enc.encode_log(
            &LogEvent {
                log_time_ns: 9,
                cycle: 2,
                level: Level::Warning,
                name: "inference".into(),
                message: "no guidance within the cycle budget -> fail-safe".into(),
            },
            &mut out,
        );
        enc.flush(&mut out);
        out
    }

    #[test]
    fn every_channel_is_written_and_every_message_validates_against_its_schema() {
        let vals = validators();
        let mut enc = Encoder::new(Some(SCENARIO));
        let out = sample_run(&mut enc);
        let mut seen = [0usize; CHANNEL_COUNT];
        for e in &out {
            seen[e.channel] += 1;
            let errors: Vec<String> =
                vals[e.channel].iter_errors(&e.value).map(|er| er.to_string()).collect();
            assert!(
                errors.is_empty(),
                "{} message does not follow {}: {errors:?}\n{}",
                CHANNELS[e.channel].topic,
                CHANNELS[e.channel].schema_name,
                e.value
            );
        }
        for (i, n) in seen.iter().enumerate() {
            assert!(*n > 0, "no message on {}", CHANNELS[i].topic);
        }
        // The validators do reject what breaks a schema (a required field missing, a wrong
        // type), so the check above is not vacuous.
        let scan = out.iter().find(|e| e.channel == ch::SCAN).expect("scan");
        let mut bad = scan.value.clone();
        bad.as_object_mut().expect("object").remove("frame_id");
        assert!(!vals[ch::SCAN].is_valid(&bad));
        let mut bad = scan.value.clone();
        bad["ranges"] = json!("far");
        assert!(!vals[ch::SCAN].is_valid(&bad));
    }

    #[test]
    fn channel_table_is_consistent() {
        assert_eq!(
            &CHANNELS[..8].iter().map(|c| c.topic).collect::<Vec<_>>()[..],
            &crate::recorder::TOPICS[..]
        );
        let mut topics: Vec<&str> = CHANNELS.iter().map(|c| c.topic).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), CHANNEL_COUNT, "topics are unique");
        for c in CHANNELS.iter().filter(|c| c.is_foxglove()) {
            let v: Value = serde_json::from_slice(&c.schema_bytes()).expect("schema");
            assert_eq!(
                v["title"], c.schema_name,
                "{}: the vendored file is the named schema",
                c.topic
            );
        }
        let named = [
            (ch::SCAN, "foxglove.LaserScan"),
            (ch::POSE, "foxglove.PoseInFrame"),
            (ch::TF, "foxglove.FrameTransform"),
            (ch::OBSTACLES, "foxglove.SceneUpdate"),
            (ch::TRACK_SCENE, "foxglove.SceneUpdate"),
            (ch::LOG, "foxglove.Log"),
        ];
        for (i, name) in named {
            assert_eq!(CHANNELS[i].schema_name, name);
        }
    }

    /// A point of the scan, through the transforms of the messages, lands where the
    /// simulation's geometry puts the return (beam bearing from the heading, positive to
    /// starboard, in the north-east plane).
    #[test]
    fn a_scan_return_lands_on_the_simulated_point_through_the_frames() {
        let mut enc = Encoder::new(None);
        let mut out = Vec::new();
        let (x, y, psi) = (300.0, 500.0, 0.7);
        enc.encode(
            &Msg::State(VehicleState {
                x_m: x,
                y_m: y,
                psi_rad: psi,
                sim_time_s: 5.0,
                ..Default::default()
            }),
            1,
            &mut out,
        );
        let mut frame = SonarFrame { sim_time_s: 5.0, ..Default::default() };
        let beam = 12;
        frame.ranges_m[beam] = 40.0;
        enc.encode(&Msg::Sonar(frame), 2, &mut out);
        let get = |c: usize, child: Option<&str>| {
            out.iter()
                .find(|e| e.channel == c && child.is_none_or(|k| e.value["child_frame_id"] == k))
                .expect("message")
                .value
                .clone()
        };
        let scan = get(ch::SCAN, None);
        let tf_vehicle = get(ch::TF, Some("base_link"));
        let tf_sonar = get(ch::TF, Some("sonar"));
        assert_eq!(
            (tf_vehicle["parent_frame_id"].as_str(), tf_sonar["parent_frame_id"].as_str()),
            (Some("world"), Some("base_link"))
        );
        assert_eq!(scan["frame_id"], "sonar");
        let n = scan["ranges"].as_array().expect("ranges").len();
        assert_eq!(n, BEAM_COUNT);
        // Foxglove's reading of a LaserScan: angle_j = start + j (end - start) / (n - 1).
        let (a0, a1) = (scan["start_angle"].as_f64().unwrap(), scan["end_angle"].as_f64().unwrap());
        assert!(a0 < a1);
        let j = scan["ranges"]
            .as_array()
            .unwrap()
            .iter()
            .position(|r| r.as_f64() == Some(40.0))
            .expect("the return");
        let a = a0 + j as f64 * (a1 - a0) / (n - 1) as f64;
        let (px, py) = (40.0 * a.cos(), 40.0 * a.sin());
        let yaw_of = |q: &Value| 2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap());
        let rot = |yaw: f64, (u, v): (f64, f64)| {
            (u * yaw.cos() - v * yaw.sin(), u * yaw.sin() + v * yaw.cos())
        };
        // sonar -> base_link -> world
        let ys = yaw_of(&tf_sonar["rotation"]);
        let (bx, by) = rot(ys, (px, py));
        let (bx, by) = (
            bx + tf_sonar["translation"]["x"].as_f64().unwrap(),
            by + tf_sonar["translation"]["y"].as_f64().unwrap(),
        );
        let yv = yaw_of(&tf_vehicle["rotation"]);
        let (wx, wy) = rot(yv, (bx, by));
        let (wx, wy) = (
            wx + tf_vehicle["translation"]["x"].as_f64().unwrap(),
            wy + tf_vehicle["translation"]["y"].as_f64().unwrap(),
        );
        // The simulation: the return of beam `beam` at 40 m (x north, y east).
        let b = psi + beam_bearing_rad(beam);
        let (north, east) = (x + 40.0 * b.cos(), y + 40.0 * b.sin());
        assert!(
            (wx - east).abs() < 1e-9 && (wy - north).abs() < 1e-9,
            "({wx}, {wy}) vs east {east} north {north}"
        );
        // The pose is the same as the transform.
        let pose = get(ch::POSE, None);
        assert_eq!(pose["pose"]["position"]["x"].as_f64(), Some(y));
        assert_eq!(pose["pose"]["position"]["y"].as_f64(), Some(x));
        assert!((yaw_of(&pose["pose"]["orientation"]) - enu_yaw(psi)).abs() < 1e-12);
    }

    #[test]
    fn the_commanded_heading_is_the_decision_heading_plus_the_yaw_change() {
        let mut enc = Encoder::new(None);
        let mut out = Vec::new();
        enc.encode(
            &Msg::State(VehicleState { cycle: 4, psi_rad: 0.3, ..Default::default() }),
            1,
            &mut out,
        );
        let g = Guidance { cycle: 4, yaw_delta_rad: 0.2, speed_mps: 2.0, ..Default::default() };
        enc.encode(&Msg::Guidance(g), 2, &mut out);
        let cmd = out.iter().find(|e| e.channel == ch::COMMAND).expect("command");
        let want = (0.3f64 + 0.2).to_degrees();
        assert!((cmd.value["heading_deg"].as_f64().unwrap() - want).abs() < 1e-9, "{}", cmd.value);
        let arrow = &out.iter().find(|e| e.channel == ch::HEADING).expect("heading").value["entities"]
            [0]["arrows"][0];
        let q = &arrow["pose"]["orientation"];
        let yaw = 2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap());
        assert!((yaw - enu_yaw(want.to_radians())).abs() < 1e-9);
        // A guidance of another cycle than the decision state's has no heading (unknown).
        out.clear();
        enc.encode(&Msg::Guidance(Guidance { cycle: 5, ..g }), 3, &mut out);
        let cmd = out.iter().find(|e| e.channel == ch::COMMAND).expect("command");
        assert!(cmd.value.get("heading_deg").is_none());
        assert!(!out.iter().any(|e| e.channel == ch::HEADING));
    }

    #[test]
    fn latencies_are_published_two_cycles_late_with_what_arrived() {
        let mut enc = Encoder::new(Some(SCENARIO));
        let out = sample_run(&mut enc);
        let rows: Vec<&Value> =
            out.iter().filter(|e| e.channel == ch::LATENCY).map(|e| &e.value).collect();
        assert_eq!(
            rows.iter().map(|r| r["cycle"].as_u64().unwrap()).collect::<Vec<_>>(),
            [0, 1, 2, 3]
        );
        // tick at log0, end-of-cycle status 5 ms later; control's report; inference's compute.
        assert_eq!(rows[0]["cycle_ms"].as_f64(), Some(5.0));
        assert_eq!(rows[0]["control_ms"].as_f64(), Some(0.3));
        assert_eq!(rows[0]["inference_ms"].as_f64(), Some(1.5));
        // A fail-safe cycle has no inference time; the sonar never reported.
        assert!(rows[2].get("inference_ms").is_none());
        assert!(rows[0].get("sonar_ms").is_none());
    }

    #[test]
    fn the_scene_has_the_true_obstacles_the_target_and_moving_ones_each_cycle() {
        let mut enc = Encoder::new(Some(SCENARIO));
        let out = sample_run(&mut enc);
        let statics: Vec<&Value> =
            out.iter().filter(|e| e.channel == ch::OBSTACLES).map(|e| &e.value).collect();
        assert_eq!(statics.len(), 1, "once per {STATIC_SCENE_EVERY} cycles");
        let ids: Vec<&str> = statics[0]["entities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["id"].as_str().unwrap())
            .collect();
        assert_eq!(ids, ["map-edge", "target", "obstacle-0"]);
        // The static obstacle's corners, in the east-north world (centre (170 N, 430 E), 20 m).
        let pts = &statics[0]["entities"][2]["lines"][0]["points"];
        let xs: Vec<f64> =
            pts.as_array().unwrap().iter().map(|p| p["x"].as_f64().unwrap()).collect();
        let ys: Vec<f64> =
            pts.as_array().unwrap().iter().map(|p| p["y"].as_f64().unwrap()).collect();
        assert_eq!(xs.iter().cloned().fold(f64::INFINITY, f64::min), 420.0);
        assert_eq!(ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max), 180.0);
        let moving: Vec<&Value> =
            out.iter().filter(|e| e.channel == ch::MOVING).map(|e| &e.value).collect();
        assert_eq!(moving.len(), 4, "one per scan");
        // It moves east at 0.5 m/s: its centre's east coordinate grows 0.5 m per cycle.
        let east = |v: &Value| {
            let p = v["entities"][0]["lines"][0]["points"].as_array().unwrap();
            p.iter().map(|q| q["x"].as_f64().unwrap()).sum::<f64>() / p.len() as f64
        };
        assert!((east(moving[3]) - east(moving[0]) - 1.5).abs() < 1e-9);
        assert_eq!(moving[0]["entities"][0]["arrows"].as_array().map(Vec::len), Some(1));
        // Tracks: all replaced each message, with a velocity arrow for the moving one only.
        let tr = &out.iter().rev().find(|e| e.channel == ch::TRACK_SCENE).unwrap().value;
        assert_eq!(tr["deletions"][0]["type"], 1);
        assert_eq!(tr["entities"][0]["arrows"].as_array().map(Vec::len), Some(1));
        assert_eq!(tr["entities"][1]["arrows"].as_array().map(Vec::len), Some(0));
        let a = &tr["entities"][0]["arrows"][0];
        assert!(
            (a["shaft_length"].as_f64().unwrap() + a["head_length"].as_f64().unwrap()
                - 0.5
                - 0.5 * ARROW_HORIZON_S)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn non_finite_values_never_reach_a_foxglove_message_as_null() {
        let mut enc = Encoder::new(None);
        let mut out = Vec::new();
        let mut frame = SonarFrame { sim_time_s: f64::NAN, ..Default::default() };
        frame.ranges_m[0] = f32::NAN;
        frame.ranges_m[1] = f32::INFINITY;
        enc.encode(&Msg::Sonar(frame), 1, &mut out);
        enc.encode(
            &Msg::State(VehicleState {
                x_m: f64::NAN,
                psi_rad: f64::INFINITY,
                ..Default::default()
            }),
            1,
            &mut out,
        );
        let vals = validators();
        for e in out.iter().filter(|e| CHANNELS[e.channel].is_foxglove()) {
            assert!(
                vals[e.channel].is_valid(&e.value),
                "{}: {}",
                CHANNELS[e.channel].topic,
                e.value
            );
        }
    }

    #[test]
    fn the_layout_names_only_channels_of_the_recording() {
        let text = include_str!("../../../deploy/foxglove/uuv-layout.json");
        let v: Value = serde_json::from_str(text).expect("layout JSON");
        let mut topics = Vec::new();
        fn walk(v: &Value, out: &mut Vec<String>) {
            match v {
                Value::String(s) if s.starts_with('/') || s.starts_with("uuv/") => {
                    out.push(s.split('.').next().unwrap_or(s).to_string())
                }
                Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
                Value::Object(m) => {
                    for (k, x) in m {
                        if k.starts_with('/') {
                            out.push(k.clone());
                        }
                        walk(x, out);
                    }
                }
                _ => {}
            }
        }
        walk(&v, &mut topics);
        assert!(topics.len() >= 6, "{topics:?}");
        for t in &topics {
            assert!(CHANNELS.iter().any(|c| c.topic == t), "layout names {t}, not a channel");
        }
        for needed in ["/sonar/scan", "/latency", "/tracker/tracks", "/world/obstacles"] {
            assert!(topics.iter().any(|t| t == needed), "layout lacks {needed}");
        }
    }
}
