//! The expert: a sampling planner with privileged but learnable information, used to drive
//! and label the imitation dataset (design and measured figures: `docs/expert.md`).
//!
//! At each decision it takes the obstacles the sonar could see (within range, in or near the
//! swath, remembered for the length of the CNN's history) with their true velocities, rolls a
//! fan of heading setpoints out through the real controller and vehicle model (cloned, same
//! equations, coarser RK4 substep) for a fixed horizon with the obstacles moved by their
//! velocities, and picks the cheapest: a hard clearance constraint with a margin, a soft
//! clearance penalty, progress towards the target, and a penalty on changing the previous
//! setpoint. The previous plan is kept while it is nearly as good as the best (hysteresis), so
//! the output does not switch back and forth.

use serde::{Deserialize, Serialize};
use shared_types::{MAX_RANGE_M, PolicyKind};
use uuv_control::{ControllerConfig, HeadingSpeedController, Setpoint};
use uuv_dynamics::{State, VehicleParams};
use uuv_inference::policy::{Command, Observation};
use uuv_sonar::geometry::{self, Point};
use uuv_sonar::world::World;

use crate::mission::MissionPolicy;

mod spacetime;
pub use spacetime::SpacetimeConfig;

/// Tuning of the expert; every field has a documented default (`ExpertConfig::default()`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// Rollout horizon, seconds.
    pub horizon_s: f64,
    /// Clearance is checked every this many 0.1 s controller ticks of a rollout.
    pub check_every_ticks: u32,
    /// RK4 substep of the rollouts, seconds (the mission itself uses the vehicle file's step).
    pub rollout_step_s: f64,
    /// Heading changes sampled, degrees, relative to the current heading.
    pub yaw_candidates_deg: Vec<f64>,
    /// Largest commanded yaw change, degrees (the CNN's default command limit is 45 deg, so
    /// every label stays learnable). Rollouts may hold a setpoint further round (a planned
    /// 90 deg turn); the command is clamped, and re-issued each second it turns the vehicle
    /// at the controller's rate limit just the same.
    pub max_yaw_delta_deg: f64,
    /// Speed of the rollouts as a fraction of the cruise speed, tried in order: the next one
    /// only when every heading of the previous one breaks the hard clearance constraint.
    pub speed_fractions: Vec<f64>,
    /// An obstacle is "seen" when its boundary is within this range, metres ...
    pub sensing_range_m: f64,
    /// ... and its closest point lies within this relative bearing, degrees (the swath is
    /// +-60 deg) ...
    pub sensing_half_angle_deg: f64,
    /// ... or when it is closer than this, whatever the bearing, metres.
    pub near_range_m: f64,
    /// A seen obstacle stays in the plan this many decisions (the CNN's history is 10).
    pub memory_decisions: u64,
    /// Hard constraint: clearance (hull to obstacle or map edge) below this is infeasible, m.
    pub hard_margin_m: f64,
    /// Soft penalty applies below this clearance, metres.
    pub soft_clearance_m: f64,
    /// Weight of the soft clearance penalty (per second spent, per metre squared inside).
    pub w_clearance: f64,
    /// Weight of the distance to the target at the end of the rollout (per metre).
    pub w_distance: f64,
    /// Weight of the angle between the final heading and the target bearing (per radian).
    pub w_heading: f64,
    /// Weight of the free distance missing along the final heading (per metre).
    pub w_lookahead: f64,
    /// Free distance wanted along the final heading, metres.
    pub lookahead_m: f64,
    /// Weight of the change of heading setpoint against the previous one (per rad^2).
    pub w_change: f64,
    /// Weight of the commanded yaw change itself (per rad^2).
    pub w_yaw: f64,
    /// Keep the previous setpoint when its cost is within this of the best.
    pub hysteresis: f64,
    /// Plan as if every obstacle were static (ignore the true velocities): what a planner
    /// that only sees positions can do; an ablation for dynamic maps.
    pub assume_static: bool,
    /// What the expert knows of the obstacles: `privileged` (default: true positions and
    /// velocities of the obstacles its sensing rule admits) or `tracked` (only what the
    /// scans showed: see [`Perception::Tracked`]).
    pub perception: Perception,
    /// How the expert plans: `fan` (default: one constant heading and speed held over the
    /// horizon) or `spacetime` (two-segment heading and speed plans against predicted,
    /// uncertainty-swept occupancy: [`SpacetimeConfig`], `docs/expert.md`).
    pub planner: Planner,
    /// Settings of the `spacetime` planner (the `[spacetime]` table; unused by `fan`).
    pub spacetime: SpacetimeConfig,
    /// The obstacle tracker of `perception = "tracked"` (the `[tracker]` table, keys of
    /// `uuv_tracker::TrackerConfig`; default: the runtime tracker's defaults).
    pub tracker: uuv_tracker::TrackerConfig,
}

/// The expert's planner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Planner {
    /// A fan of constant heading setpoints held over the horizon, at cruise speed (the next
    /// of `speed_fractions` only when none is feasible).
    #[default]
    Fan,
    /// The speed-aware space-time search of [`SpacetimeConfig`].
    Spacetime,
}

/// What the expert knows of the obstacles it plans around.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Perception {
    /// The obstacles admitted by the sensing rule (`sensing_range_m`,
    /// `sensing_half_angle_deg`, `near_range_m`, `memory_decisions`) at their true current
    /// positions, moving at their true velocities.
    #[default]
    Privileged,
    /// A function of the sonar history only (a teacher a sonar-fed student can follow): an
    /// obstacle is known once a beam returned from it, with the shape it has; its velocity
    /// is the estimate of the obstacle tracker (`uuv_tracker`, default configuration) fed
    /// with the same scans, of the track nearest to it when it was last seen, tentative
    /// tracks included from their second hit (zero while it has none; on the validation maps
    /// an early, noisy velocity beat waiting for confirmation: docs/expert.md); it stays in
    /// the plan `memory_decisions` after it was last seen, at the position it was last seen at
    /// moved on by that velocity. The sensing-rule fields are not used.
    Tracked,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            horizon_s: 16.0,
            check_every_ticks: 5,
            rollout_step_s: 0.05,
            yaw_candidates_deg: vec![
                -90.0, -60.0, -45.0, -35.0, -25.0, -18.0, -12.0, -7.0, -3.0, 0.0, 3.0, 7.0, 12.0,
                18.0, 25.0, 35.0, 45.0, 60.0, 90.0,
            ],
            max_yaw_delta_deg: 45.0,
            speed_fractions: vec![1.0, 0.5],
            sensing_range_m: 120.0,
            sensing_half_angle_deg: 75.0,
            near_range_m: 30.0,
            memory_decisions: 10,
            hard_margin_m: 4.0,
            soft_clearance_m: 20.0,
            w_clearance: 0.05,
            w_distance: 1.0,
            w_heading: 10.0,
            w_lookahead: 0.3,
            lookahead_m: 40.0,
            w_change: 20.0,
            w_yaw: 2.0,
            hysteresis: 1.0,
            assume_static: false,
            perception: Perception::Privileged,
            planner: Planner::Fan,
            spacetime: SpacetimeConfig::default(),
            tracker: uuv_tracker::TrackerConfig::default(),
        }
    }
}

/// An expert configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ExpertConfigError {
    /// The file could not be read.
    #[error("reading expert config {path}: {source}")]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid `ExpertConfig` TOML document.
    #[error("expert config {path}: {source}")]
    Parse {
        /// The file.
        path: std::path::PathBuf,
        /// The TOML error (names the key and line).
        source: toml::de::Error,
    },
    /// The `[tracker]` table holds a value the tracker refuses.
    #[error("expert config {path}: [tracker]: {source}")]
    Tracker {
        /// The file.
        path: std::path::PathBuf,
        /// The tracker's error (names the key and the rule).
        source: uuv_tracker::ConfigError,
    },
}

impl ExpertConfig {
    /// Reads an expert configuration TOML file (keys of [`ExpertConfig`]; missing keys take
    /// their defaults, unknown keys are an error).
    pub fn load(path: &std::path::Path) -> Result<Self, ExpertConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ExpertConfigError::Read { path: path.to_path_buf(), source })?;
        let cfg: Self = toml::from_str(&text)
            .map_err(|source| ExpertConfigError::Parse { path: path.to_path_buf(), source })?;
        cfg.tracker
            .validate(&path.display().to_string())
            .map_err(|source| ExpertConfigError::Tracker { path: path.to_path_buf(), source })?;
        Ok(cfg)
    }

    /// [`ExpertConfig::load`] for `Some(path)`, the defaults for `None`.
    pub fn load_or_default(path: Option<&std::path::Path>) -> Result<Self, ExpertConfigError> {
        path.map_or_else(|| Ok(Self::default()), Self::load)
    }
}

/// One obstacle the expert plans around: its vertices now and its velocity.
#[derive(Debug, Clone, Copy)]
struct Tracked {
    /// Range into [`Expert::verts`].
    start: usize,
    end: usize,
    velocity: Point,
    /// Bounding circle (now), for quick rejection.
    center: Point,
    radius: f64,
    /// Standard deviation of the velocity estimate, m/s (0: known exactly).
    sigma_v: f64,
    /// Time since it was last seen, seconds (0: seen now).
    age_s: f64,
    /// Range of its centre that keeps its bounding box inside the map, per axis (the
    /// world reflects moving obstacles there): `[lo_x, lo_y]`, `[hi_x, hi_y]`.
    lo: Point,
    hi: Point,
}

/// Result of one rollout.
#[derive(Debug, Clone, Copy)]
struct Rollout {
    heading: f64,
    speed: f64,
    cost: f64,
    feasible: bool,
}

/// The privileged sampling planner (a [`MissionPolicy`]).
#[derive(Debug, Clone)]
pub struct Expert {
    cfg: ExpertConfig,
    rollout_vehicle: VehicleParams,
    controller: HeadingSpeedController,
    hull_radius_m: f64,
    /// Full state given by [`MissionPolicy::observe_state`], if any, for the next decision.
    state: Option<State>,
    /// Heading setpoint of the previous executed command (or the expert's plan behind it).
    prev_heading: Option<f64>,
    /// Speed command executed last (the space-time planner's speed-change term).
    prev_speed: Option<f64>,
    /// Cruise speed of the current mission (set by each label).
    cruise_mps: Option<f64>,
    /// Consecutive executed commands below cruise speed (the space-time planner's growing
    /// cost of waiting).
    slow_decisions: u32,
    /// The last label: (heading at decision, command, planned setpoint).
    last_label: Option<(f64, Command, f64)>,
    /// Last decision each obstacle was seen at (`u64::MAX`: never).
    seen: Vec<u64>,
    verts: Vec<Point>,
    tracked: Vec<Tracked>,
    /// [`Perception::Tracked`]: the tracker and what was last seen of each obstacle.
    perceived: Option<Box<Perceived>>,
    /// The space-time planner's unseen-space field (when `spacetime.w_unseen > 0`).
    unseen: Option<Box<spacetime::UnseenField>>,
}

/// State of [`Perception::Tracked`].
#[derive(Debug, Clone)]
struct Perceived {
    tracker: uuv_tracker::Tracker,
    /// Per obstacle: decision last seen (`u64::MAX`: never), true centroid then, time then,
    /// the velocity estimate then and its standard deviation (m/s).
    last: Vec<(u64, Point, f64, Point, f64)>,
}

/// A speed command below this fraction of cruise speed counts as waiting (the space-time
/// planner's `w_wait_growth`).
const SLOW_FRACTION: f64 = 0.99;

/// A track this close to an obstacle's boundary (or inside it) is that obstacle's,
/// metres.
const TRACK_ASSOCIATION_M: f64 = 8.0;

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w.is_finite() { w } else { 0.0 }
}

impl Expert {
    /// An expert for a vehicle and controller configuration.
    pub fn new(cfg: ExpertConfig, vehicle: &VehicleParams, control: &ControllerConfig) -> Self {
        let cfg_perception = cfg.perception;
        let cfg_tracker = cfg.tracker.clone();
        let use_unseen = cfg.planner == Planner::Spacetime && cfg.spacetime.w_unseen > 0.0;
        let mut rollout_vehicle = vehicle.clone();
        if cfg.rollout_step_s.is_finite() && cfg.rollout_step_s > 0.0 {
            rollout_vehicle.integration_step_s = cfg.rollout_step_s;
        }
        Self {
            controller: HeadingSpeedController::new(control, vehicle),
            hull_radius_m: vehicle.hull_radius_m,
            rollout_vehicle,
            cfg,
            state: None,
            prev_heading: None,
            prev_speed: None,
            cruise_mps: None,
            slow_decisions: 0,
            last_label: None,
            seen: Vec::new(),
            verts: Vec::with_capacity(1024),
            tracked: Vec::with_capacity(128),
            unseen: use_unseen.then(Box::default),
            perceived: (cfg_perception == Perception::Tracked).then(|| {
                Box::new(Perceived {
                    tracker: uuv_tracker::Tracker::new(cfg_tracker.clone()).unwrap_or_else(|e| {
                        // `ExpertConfig::load` refuses such a table; only a configuration
                        // built in code reaches this.
                        tracing::error!(error = %e, "invalid expert [tracker]: using the defaults");
                        uuv_tracker::Tracker::new(uuv_tracker::TrackerConfig::default())
                            .expect("the default tracker configuration is valid")
                    }),
                    last: Vec::new(),
                })
            }),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &ExpertConfig {
        &self.cfg
    }

    /// The obstacles the last decision planned around: (centroid, velocity) each, as the
    /// expert believed them (with [`Perception::Tracked`]: estimated).
    pub fn planned_obstacles(&self) -> impl Iterator<Item = (Point, Point)> + '_ {
        self.tracked.iter().map(|t| (t.center, t.velocity))
    }

    /// Sets the heading setpoint of the command that was actually executed last (for labelling
    /// states a different driver visited: the smoothness term and the hysteresis refer to it).
    pub fn set_previous_command(&mut self, heading_at_decision_rad: f64, command: &Command) {
        // When the executed command is the expert's own last label, its plan (possibly a
        // setpoint beyond the clamp) carries on; otherwise the executed setpoint is the plan.
        self.prev_speed = Some(command.speed_mps);
        if let Some(c) = self.cruise_mps {
            let slow = command.speed_mps < SLOW_FRACTION * c;
            self.slow_decisions = if slow { self.slow_decisions.saturating_add(1) } else { 0 };
        }
        self.prev_heading = match self.last_label.take() {
            Some((psi, c, plan)) if psi == heading_at_decision_rad && c == *command => Some(plan),
            _ => Some(heading_at_decision_rad + command.yaw_delta_rad),
        };
    }

    /// The expert's command for this state without recording it as executed (use
    /// [`Expert::set_previous_command`] with what was executed). `state` is the full vehicle
    /// state at the decision.
    pub fn label(&mut self, obs: &Observation<'_>, world: &World, state: &State) -> Command {
        self.gather(obs, world, state);
        let cruise = {
            let s = world.scenario().start.speed_mps;
            if s.is_finite() && s > 0.0 { s } else { self.rollout_vehicle.cruise_speed_mps }
        };
        self.cruise_mps = Some(cruise);
        let target = [world.scenario().target.x_m, world.scenario().target.y_m];
        let target_radius = world.scenario().target.radius_m;
        let map = [world.scenario().map.height_m, world.scenario().map.width_m];
        let ctx = Ctx { t0: obs.time_s, target, target_radius, map };

        let max_yaw = self.cfg.max_yaw_delta_deg.abs().to_radians();
        if self.cfg.planner == Planner::Spacetime {
            if let Some(field) = self.unseen.as_mut() {
                let pose = ([obs.pose.x_m, obs.pose.y_m], obs.pose.psi_rad);
                field.update(obs.time_s, pose, obs.ranges_m, map, &self.cfg.spacetime);
            }
            let (heading, speed) = self.plan_spacetime(state, &ctx, cruise);
            let yaw = wrap(heading - state.psi).clamp(-max_yaw, max_yaw);
            let cmd = Command { yaw_delta_rad: yaw, speed_mps: speed };
            self.last_label = Some((state.psi, cmd, heading));
            return cmd;
        }
        let mut best: Option<Rollout> = None;
        let mut keep: Option<Rollout> = None;
        let fractions = self.cfg.speed_fractions.clone();
        for &frac in fractions.iter() {
            let speed = cruise * frac;
            let n = self.cfg.yaw_candidates_deg.len();
            for c in 0..n + 1 {
                let delta = if c < n {
                    self.cfg.yaw_candidates_deg[c].to_radians()
                } else {
                    match self.prev_heading {
                        Some(h) => wrap(h - state.psi),
                        None => continue,
                    }
                };
                let heading = state.psi + delta;
                let r = self.rollout(state, heading, speed, &ctx);
                if c == n && frac == fractions[0] {
                    keep = Some(r);
                }
                let better = match &best {
                    None => true,
                    Some(b) => {
                        (r.feasible && !b.feasible) || (r.feasible == b.feasible && r.cost < b.cost)
                    }
                };
                if better {
                    best = Some(r);
                }
            }
            if best.is_some_and(|b| b.feasible) {
                break;
            }
        }
        let mut chosen = best.unwrap_or(Rollout {
            heading: state.psi,
            speed: cruise,
            cost: 0.0,
            feasible: false,
        });
        if let Some(k) = keep
            && k.feasible
            && chosen.feasible
            && k.speed == chosen.speed
            && k.cost <= chosen.cost + self.cfg.hysteresis
        {
            chosen = k;
        }
        let yaw = wrap(chosen.heading - state.psi).clamp(-max_yaw, max_yaw);
        let cmd = Command { yaw_delta_rad: yaw, speed_mps: chosen.speed };
        self.last_label = Some((state.psi, cmd, chosen.heading));
        cmd
    }

    /// Collects the obstacles to plan around into `tracked` / `verts`.
    fn gather(&mut self, obs: &Observation<'_>, world: &World, state: &State) {
        if self.perceived.is_some() {
            self.gather_tracked(obs, world, state);
            return;
        }
        let count = world.obstacle_count();
        if self.seen.len() != count {
            self.seen.clear();
            self.seen.resize(count, u64::MAX);
        }
        self.verts.clear();
        self.tracked.clear();
        let p = [state.x, state.y];
        let half = self.cfg.sensing_half_angle_deg.to_radians();
        for i in 0..count {
            let v = world.obstacle_vertices(i);
            if v.is_empty() {
                continue;
            }
            let center = world.obstacle_centroid(i);
            let radius = world.obstacle_bounding_radius(i);
            let dc = geometry::norm(geometry::sub(center, p));
            if dc - radius <= self.cfg.sensing_range_m {
                // Closest boundary point and its bearing.
                let (d, q) = closest_point(p, v);
                let inside = geometry::point_in_polygon(p, v);
                let bearing = wrap((q[1] - p[1]).atan2(q[0] - p[0]) - state.psi);
                if inside
                    || d <= self.cfg.near_range_m
                    || (d <= self.cfg.sensing_range_m && bearing.abs() <= half)
                {
                    self.seen[i] = obs.cycle;
                }
            }
            let s = self.seen[i];
            if s != u64::MAX && obs.cycle.saturating_sub(s) < self.cfg.memory_decisions.max(1) {
                let start = self.verts.len();
                self.verts.extend_from_slice(v);
                self.tracked.push(Tracked {
                    start,
                    end: self.verts.len(),
                    velocity: if self.cfg.assume_static {
                        [0.0, 0.0]
                    } else {
                        world.obstacle_velocity(i)
                    },
                    center,
                    radius,
                    sigma_v: 0.0,
                    age_s: 0.0,
                    lo: [0.0, 0.0],
                    hi: [0.0, 0.0],
                });
                let map = [world.scenario().map.height_m, world.scenario().map.width_m];
                if let Some(t) = self.tracked.last_mut() {
                    (t.lo, t.hi) = centre_range(v, center, map);
                }
            }
        }
    }

    /// [`Perception::Tracked`]: what the scans showed, with the tracker's velocities.
    fn gather_tracked(&mut self, obs: &Observation<'_>, world: &World, state: &State) {
        let Some(per) = self.perceived.as_mut() else { return };
        let count = world.obstacle_count();
        if per.last.len() != count {
            per.last.clear();
            per.last.resize(count, (u64::MAX, [0.0, 0.0], 0.0, [0.0, 0.0], 0.0));
        }
        let spacetime = self.cfg.planner == Planner::Spacetime;
        let unknown_sigma = self.cfg.spacetime.unknown_velocity_sigma_mps;
        let reflect = spacetime && self.cfg.spacetime.reflect_at_map_edges;
        let map = [world.scenario().map.height_m, world.scenario().map.width_m];
        // A scan the tracker refuses (time not increasing after a reset, non-finite pose)
        // leaves its estimates as they were.
        let _ = per.tracker.update(obs.time_s, obs.pose, obs.ranges_m);
        self.verts.clear();
        self.tracked.clear();
        let p = [state.x, state.y];
        for i in 0..count {
            let v = world.obstacle_vertices(i);
            if v.is_empty() {
                continue;
            }
            let center = world.obstacle_centroid(i);
            let radius = world.obstacle_bounding_radius(i);
            let dc = geometry::norm(geometry::sub(center, p));
            if dc - radius <= MAX_RANGE_M as f64
                && crate::foresight::scan_returned_from(v, state, obs.ranges_m)
            {
                let estimate = per
                    .tracker
                    .tracks()
                    .tracks()
                    .iter()
                    // A track's first hit has no velocity yet.
                    .filter(|t| t.hits >= 2)
                    .map(|t| {
                        let q = t.position();
                        let d = geometry::boundary_distance(q, v);
                        let inside = geometry::point_in_polygon(q, v);
                        let sigma = t.velocity_sigma_mps();
                        (if inside { 0.0 } else { d }, t.velocity(), sigma[0].max(sigma[1]))
                    })
                    .filter(|(d, _, _)| *d <= TRACK_ASSOCIATION_M)
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, v, s)| (v, s));
                // Without a track now (deleted and restarting), the estimate of its last
                // sighting still stands.
                let (before, _, _, previous, previous_sigma) = per.last[i];
                let recent = before != u64::MAX
                    && obs.cycle.saturating_sub(before) < self.cfg.memory_decisions.max(1);
                let (velocity, sigma) = estimate.unwrap_or(if recent {
                    (previous, previous_sigma)
                } else {
                    ([0.0, 0.0], unknown_sigma)
                });
                per.last[i] = (obs.cycle, center, obs.time_s, velocity, sigma);
            }
            let (seen, c_then, t_then, velocity, sigma_v) = per.last[i];
            if seen == u64::MAX
                || obs.cycle.saturating_sub(seen) >= self.cfg.memory_decisions.max(1)
            {
                continue;
            }
            let velocity = if self.cfg.assume_static { [0.0, 0.0] } else { velocity };
            // Where it was last seen, moved on by the estimate; the true shape.
            let dt = obs.time_s - t_then;
            let (lo, hi) = centre_range(v, center, map);
            let (mut now, mut velocity) =
                ([c_then[0] + velocity[0] * dt, c_then[1] + velocity[1] * dt], velocity);
            if reflect {
                // The world reflects moving obstacles at the map edges (known to every
                // policy): the estimate is moved on the same way.
                for k in 0..2 {
                    (now[k], velocity[k]) =
                        spacetime::reflect_axis(c_then[k], velocity[k], dt, lo[k], hi[k]);
                }
            }
            let offset = [now[0] - center[0], now[1] - center[1]];
            let start = self.verts.len();
            self.verts.extend(v.iter().map(|q| [q[0] + offset[0], q[1] + offset[1]]));
            self.tracked.push(Tracked {
                start,
                end: self.verts.len(),
                velocity,
                center: now,
                radius,
                sigma_v,
                age_s: dt.max(0.0),
                lo,
                hi,
            });
        }
    }

    /// Rolls one constant heading/speed setpoint out and scores it.
    fn rollout(&self, s0: &State, heading: f64, speed: f64, ctx: &Ctx) -> Rollout {
        let cfg = &self.cfg;
        let sp = Setpoint { heading_rad: heading, speed_mps: speed };
        let mut ctrl = self.controller.clone();
        ctrl.reset();
        let mut s = *s0;
        let ticks = (cfg.horizon_s * 10.0).round().max(1.0) as u32;
        let every = cfg.check_every_ticks.max(1);
        let dt_check = every as f64 * 0.1;
        let mut soft = 0.0;
        let mut min_clear = f64::INFINITY;
        let mut reached_at: Option<f64> = None;
        let mut tau = 0.0;
        for tick in 1..=ticks {
            let thrust = ctrl.update(&s, &sp);
            s = uuv_dynamics::integrate(&self.rollout_vehicle, &s, thrust, 0.1);
            if tick % every != 0 && tick != ticks {
                continue;
            }
            tau = tick as f64 * 0.1;
            let p = [s.x, s.y];
            let c = self.clearance(p, tau, ctx.map);
            min_clear = min_clear.min(c);
            if c < cfg.soft_clearance_m {
                let e = cfg.soft_clearance_m - c;
                soft += e * e * dt_check;
            }
            if min_clear < cfg.hard_margin_m {
                break;
            }
            if geometry::norm(geometry::sub(p, ctx.target)) <= ctx.target_radius {
                reached_at = Some(tau);
                break;
            }
        }
        let feasible = min_clear >= cfg.hard_margin_m;
        let p = [s.x, s.y];
        let to_target = geometry::sub(ctx.target, p);
        let dist = geometry::norm(to_target);
        let mut cost = cfg.w_clearance * soft;
        if let Some(t) = reached_at {
            // Reaching early is worth the distance it would still have covered.
            cost -= cfg.w_distance * speed * (cfg.horizon_s - t);
        } else {
            cost += cfg.w_distance * dist;
            let bearing = wrap(to_target[1].atan2(to_target[0]) - s.psi);
            cost += cfg.w_heading * bearing.abs();
            let free = self.free_distance(p, s.psi, tau, cfg.lookahead_m.min(dist));
            cost += cfg.w_lookahead * (cfg.lookahead_m.min(dist) - free).max(0.0);
        }
        if let Some(h) = self.prev_heading {
            let d = wrap(heading - h);
            cost += cfg.w_change * d * d;
        }
        let y = wrap(heading - s0.psi);
        cost += cfg.w_yaw * y * y;
        if !feasible {
            // Rank infeasible plans by how badly they break the margin.
            cost += 1e6 + 1e3 * (cfg.hard_margin_m - min_clear);
        }
        Rollout { heading, speed, cost, feasible }
    }

    /// Clearance of the hull at `p`, `tau` seconds ahead, to the tracked obstacles (moved by
    /// their velocities) and to the map edges.
    fn clearance(&self, p: Point, tau: f64, map: [f64; 2]) -> f64 {
        // Distances beyond the soft-penalty band change no cost: cap them, which lets the
        // bounding circles reject most obstacles.
        let cap = self.cfg.soft_clearance_m.max(self.cfg.hard_margin_m) + self.hull_radius_m + 1.0;
        let mut c = p[0].min(map[0] - p[0]).min(p[1]).min(map[1] - p[1]).min(cap);
        for t in &self.tracked {
            let q = [p[0] - t.velocity[0] * tau, p[1] - t.velocity[1] * tau];
            let dc = geometry::norm(geometry::sub(q, t.center));
            if dc - t.radius >= c {
                continue;
            }
            let v = &self.verts[t.start..t.end];
            let d = geometry::boundary_distance(q, v);
            let inside = dc <= t.radius && geometry::point_in_polygon(q, v);
            c = c.min(if inside { -d } else { d });
        }
        c - self.hull_radius_m
    }

    /// Free distance along `psi` from `p` (obstacles at `tau` ahead), capped at `cap`.
    fn free_distance(&self, p: Point, psi: f64, tau: f64, cap: f64) -> f64 {
        let dir = [psi.cos(), psi.sin()];
        let mut best = cap.max(0.0);
        for t in &self.tracked {
            let off = [t.velocity[0] * tau, t.velocity[1] * tau];
            let q = [p[0] - off[0], p[1] - off[1]];
            let dc = geometry::norm(geometry::sub(q, t.center));
            if dc - t.radius - self.hull_radius_m > best {
                continue;
            }
            let v = &self.verts[t.start..t.end];
            let n = v.len();
            for i in 0..n {
                // Widen the ray by the hull: test the centre line and both sides.
                for side in [-1.0, 0.0, 1.0] {
                    let o = [
                        q[0] - dir[1] * side * self.hull_radius_m,
                        q[1] + dir[0] * side * self.hull_radius_m,
                    ];
                    if let Some(d) = geometry::ray_segment(o, dir, v[i], v[(i + 1) % n]) {
                        best = best.min(d);
                    }
                }
            }
        }
        best
    }
}

/// Per-decision constants of the rollouts.
#[derive(Debug, Clone, Copy)]
struct Ctx {
    #[allow(dead_code)]
    t0: f64,
    target: Point,
    target_radius: f64,
    /// `[height_m (x), width_m (y)]`.
    map: [f64; 2],
}

/// The range of a polygon's centre that keeps its bounding box inside a `[height (x), width
/// (y)]` map (where the world reflects it).
fn centre_range(v: &[Point], center: Point, map: [f64; 2]) -> (Point, Point) {
    let (mut min, mut max) = ([0.0f64; 2], [0.0f64; 2]);
    for q in v {
        for k in 0..2 {
            min[k] = min[k].min(q[k] - center[k]);
            max[k] = max[k].max(q[k] - center[k]);
        }
    }
    ([-min[0], -min[1]], [map[0] - max[0], map[1] - max[1]])
}

/// Closest point of a polygon's boundary to `p` and its distance.
fn closest_point(p: Point, v: &[Point]) -> (f64, Point) {
    let n = v.len();
    let mut best = (f64::INFINITY, v[0]);
    for i in 0..n {
        let (a, b) = (v[i], v[(i + 1) % n]);
        let ab = geometry::sub(b, a);
        let l2 = geometry::dot(ab, ab);
        let t = if l2 > 0.0 {
            (geometry::dot(geometry::sub(p, a), ab) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + t * ab[0], a[1] + t * ab[1]];
        let d = geometry::norm(geometry::sub(p, q));
        if d < best.0 {
            best = (d, q);
        }
    }
    best
}

impl MissionPolicy for Expert {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Expert
    }

    fn reset(&mut self) {
        self.state = None;
        self.prev_heading = None;
        self.prev_speed = None;
        self.cruise_mps = None;
        self.slow_decisions = 0;
        self.last_label = None;
        self.seen.clear();
        self.controller.reset();
        if let Some(field) = self.unseen.as_mut() {
            field.reset();
        }
        if let Some(per) = self.perceived.as_mut() {
            per.tracker.reset();
            per.last.clear();
        }
    }

    fn decide(&mut self, obs: &Observation<'_>, world: &World) -> Command {
        let state = self.state.take().unwrap_or(State {
            x: obs.pose.x_m,
            y: obs.pose.y_m,
            psi: obs.pose.psi_rad,
            u: obs.speed_mps,
            v: 0.0,
            r: 0.0,
        });
        let cmd = self.label(obs, world, &state);
        self.set_previous_command(state.psi, &cmd);
        cmd
    }

    fn observe_state(&mut self, state: &State) {
        self.state = Some(*state);
    }
}
