//! Artificial potential field (Khatib 1986) on the 80 sonar beams, with a virtual sub-goal
//! escape from local minima.
//!
//! Forces in the vehicle frame (forward, starboard), per decision:
//!
//! - **attraction**: `attraction_gain` towards the goal (a conic potential: constant
//!   magnitude, so a far target does not drown the obstacles);
//! - **repulsion**: every return `i` at clearance `d = range - hull radius -
//!   safety_distance_m` (at least `min_distance_m`) inside `influence_m` pushes straight away
//!   from its beam with `repulsion_gain (1/d - 1/influence_m) / d^2` (the gradient of
//!   Khatib's `1/2 k (1/d - 1/d0)^2`: inverse-square near the obstacle, zero at `d0`). Returns
//!   farther than the target are behind it and ignored.
//!
//! The command is the direction of the total force, clamped to `max_yaw_delta_deg`. A force
//! pointing backwards turns at the limit towards its lateral side; a force straight back
//! (lateral part below 1 % of its size) is the symmetric local minimum, where the field
//! gives no side: the heading is held (slowly) until the escape fires. Speed: `slow_speed_mps`
//! when a return within `ahead_half_width_deg` of the heading is nearer than `slow_range_m`
//! or the force points backwards, else cruise.
//!
//! **Escape from local minima** (deterministic, no random stream): the best target distance
//! so far is kept; when it has not improved by `stall_progress_m` for `stall_decisions`
//! decisions, the goal becomes a virtual sub-goal `escape_offset_m` abeam of the line to the
//! target, on the side the vehicle is already turned away to (the target more than 5 deg to
//! port: starboard, and the reverse), or with the target ahead on the side with more open
//! water (sum of ranges per half swath; a tie: starboard). The field then pulls to the
//! sub-goal (the repulsion unchanged) until the vehicle is within `escape_reach_m` of it,
//! has beaten its best target distance by `stall_progress_m`, or `escape_max_decisions` have
//! passed; then the target is the goal again and the stall count restarts.
//!
//! `decide` is allocation-free and sanitises the scan like the other classical policies
//! (NaN = obstacle at 0 m, counted in `rejected_inputs`).

use serde::{Deserialize, Serialize};
use shared_types::{BEAM_COUNT, MAX_RANGE_M, PolicyKind, beam_bearing_rad};
use uuv_dynamics::VehicleParams;

use super::params::{Checker, ParamsError, Validate};
use super::{Command, Observation, Policy, PolicyError, sanitize};
use crate::policy_input::{target_relative, wrap_angle};

/// Default location of the APF parameters, relative to the repository root.
pub const DEFAULT_APF_PATH: &str = "config/policies/apf.toml";

/// Parameters of [`PotentialField`] (`config/policies/apf.toml` documents every key; every
/// key is optional and defaults to that file's value).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApfConfig {
    /// Size of the attractive force (constant: a conic potential).
    pub attraction_gain: f64,
    /// Gain of the repulsive force per return, N-like units times m^3.
    pub repulsion_gain: f64,
    /// Clearance beyond which a return does not repel (Khatib's `d0`), metres.
    pub influence_m: f64,
    /// Subtracted from a range, with the hull radius, to get the clearance, metres.
    pub safety_distance_m: f64,
    /// Smallest clearance used in the force (caps the force of a touching return), metres.
    pub min_distance_m: f64,
    /// Largest heading change per decision, degrees.
    pub max_yaw_delta_deg: f64,
    /// A return nearer than this within the sector ahead slows the vehicle, metres.
    pub slow_range_m: f64,
    /// Half-width of the sector ahead, degrees.
    pub ahead_half_width_deg: f64,
    /// Slow speed setpoint, m/s.
    pub slow_speed_mps: f64,
    /// Decisions without `stall_progress_m` of progress that start an escape.
    pub stall_decisions: u32,
    /// Progress (decrease of the best target distance) that counts, metres.
    pub stall_progress_m: f64,
    /// Distance of the escape's sub-goal from the vehicle, abeam of the target line, metres.
    pub escape_offset_m: f64,
    /// The escape ends within this distance of its sub-goal, metres.
    pub escape_reach_m: f64,
    /// The escape ends after this many decisions at the latest.
    pub escape_max_decisions: u32,
}

impl Default for ApfConfig {
    fn default() -> Self {
        Self {
            attraction_gain: 1.0,
            repulsion_gain: 6400.0,
            influence_m: 120.0,
            safety_distance_m: 0.0,
            min_distance_m: 0.5,
            max_yaw_delta_deg: 45.0,
            slow_range_m: 25.0,
            ahead_half_width_deg: 15.0,
            slow_speed_mps: 2.0,
            stall_decisions: 30,
            stall_progress_m: 10.0,
            escape_offset_m: 150.0,
            escape_reach_m: 20.0,
            escape_max_decisions: 60,
        }
    }
}

impl Validate for ApfConfig {
    fn validate(&self, origin: &str) -> Result<(), ParamsError> {
        let c = Checker { origin };
        c.positive("attraction_gain", self.attraction_gain)?;
        c.non_negative("repulsion_gain", self.repulsion_gain)?;
        c.positive("influence_m", self.influence_m)?;
        c.non_negative("safety_distance_m", self.safety_distance_m)?;
        c.positive("min_distance_m", self.min_distance_m)?;
        if self.min_distance_m >= self.influence_m {
            return Err(c.fail("min_distance_m", self.min_distance_m, "must be below influence_m"));
        }
        c.within("max_yaw_delta_deg", self.max_yaw_delta_deg, 1e-3, 180.0, "must be in (0, 180]")?;
        c.non_negative("slow_range_m", self.slow_range_m)?;
        c.within(
            "ahead_half_width_deg",
            self.ahead_half_width_deg,
            0.0,
            60.0,
            "must be in [0, 60]",
        )?;
        c.non_negative("slow_speed_mps", self.slow_speed_mps)?;
        if self.stall_decisions == 0 {
            return Err(c.fail("stall_decisions", 0.0, "must be >= 1"));
        }
        c.positive("stall_progress_m", self.stall_progress_m)?;
        c.positive("escape_offset_m", self.escape_offset_m)?;
        c.non_negative("escape_reach_m", self.escape_reach_m)?;
        if self.escape_max_decisions == 0 {
            return Err(c.fail("escape_max_decisions", 0.0, "must be >= 1"));
        }
        Ok(())
    }
}

impl ApfConfig {
    /// Reads and validates a parameter file.
    pub fn load(path: &std::path::Path) -> Result<Self, ParamsError> {
        super::params::load(path)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ParamsError> {
        super::params::from_toml_str(text, origin)
    }
}

/// An escape under way.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Escape {
    goal_x_m: f64,
    goal_y_m: f64,
    decisions: u32,
}

/// The potential-field policy (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct PotentialField {
    cfg: ApfConfig,
    cruise_speed_mps: f64,
    hull_radius_m: f64,
    clean: [f32; BEAM_COUNT],
    best_distance_m: f64,
    since_best: u32,
    escape: Option<Escape>,
    escapes: u64,
    rejected: u64,
}

impl PotentialField {
    /// APF with `cfg` for `vehicle` (hull radius) cruising at `cruise_speed_mps`.
    pub fn new(
        cfg: ApfConfig,
        vehicle: &VehicleParams,
        cruise_speed_mps: f64,
    ) -> Result<Self, PolicyError> {
        cfg.validate("APF parameters")?;
        Ok(Self {
            cfg,
            cruise_speed_mps,
            hull_radius_m: vehicle.hull_radius_m,
            clean: [0.0; BEAM_COUNT],
            best_distance_m: f64::INFINITY,
            since_best: 0,
            escape: None,
            escapes: 0,
            rejected: 0,
        })
    }

    /// Whether an escape (virtual sub-goal) is under way.
    pub fn escape_active(&self) -> bool {
        self.escape.is_some()
    }

    /// Escapes started since construction.
    pub fn escapes(&self) -> u64 {
        self.escapes
    }

    /// The total force (forward, starboard) towards the relative bearing `goal`, ignoring
    /// returns beyond `horizon_m`.
    fn force(&self, goal: f64, horizon_m: f64) -> (f64, f64) {
        let c = &self.cfg;
        let (mut fx, mut fy) = (c.attraction_gain * goal.cos(), c.attraction_gain * goal.sin());
        let d0 = c.influence_m;
        for i in 0..BEAM_COUNT {
            let range = self.clean[i] as f64;
            if range >= MAX_RANGE_M as f64 || range > horizon_m {
                continue;
            }
            let d = (range - self.hull_radius_m - c.safety_distance_m).max(c.min_distance_m);
            if d >= d0 {
                continue;
            }
            let m = c.repulsion_gain * (1.0 / d - 1.0 / d0) / (d * d);
            let b = beam_bearing_rad(i);
            fx -= m * b.cos();
            fy -= m * b.sin();
        }
        (fx, fy)
    }

    /// Updates the stall count and the escape; returns the goal's relative bearing.
    fn goal_bearing(&mut self, obs: &Observation<'_>, target: f64, dist: f64) -> f64 {
        let c = &self.cfg;
        let pose = obs.pose;
        if !(pose.x_m.is_finite() && pose.y_m.is_finite() && pose.psi_rad.is_finite()) {
            return target;
        }
        let improved = dist < self.best_distance_m - c.stall_progress_m;
        if improved || self.best_distance_m.is_infinite() {
            self.best_distance_m = dist;
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        if let Some(e) = &mut self.escape {
            e.decisions += 1;
            let reached = (e.goal_x_m - pose.x_m).hypot(e.goal_y_m - pose.y_m) < c.escape_reach_m;
            if reached || improved || e.decisions >= c.escape_max_decisions {
                self.escape = None;
                self.best_distance_m = dist;
                self.since_best = 0;
            }
        } else if self.since_best >= c.stall_decisions {
            let side = if target < -5f64.to_radians() {
                1.0
            } else if target > 5f64.to_radians() {
                -1.0
            } else {
                let port: f32 = self.clean[..BEAM_COUNT / 2].iter().sum();
                let stbd: f32 = self.clean[BEAM_COUNT / 2..].iter().sum();
                if stbd >= port { 1.0 } else { -1.0 }
            };
            let dir = pose.psi_rad + target + side * std::f64::consts::FRAC_PI_2;
            self.escape = Some(Escape {
                goal_x_m: pose.x_m + c.escape_offset_m * dir.cos(),
                goal_y_m: pose.y_m + c.escape_offset_m * dir.sin(),
                decisions: 0,
            });
            self.escapes += 1;
        }
        match &self.escape {
            Some(e) => {
                let b = (e.goal_y_m - pose.y_m).atan2(e.goal_x_m - pose.x_m);
                wrap_angle(b - pose.psi_rad)
            }
            None => target,
        }
    }
}

impl Policy for PotentialField {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Classical
    }

    fn reset(&mut self) {
        self.best_distance_m = f64::INFINITY;
        self.since_best = 0;
        self.escape = None;
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        self.rejected += sanitize(obs.ranges_m, &[0.0; BEAM_COUNT], &mut self.clean);
        let (mut target, mut dist) = target_relative(obs.pose, obs.target_x_m, obs.target_y_m);
        if !target.is_finite() || !dist.is_finite() {
            self.rejected += 1;
            target = 0.0;
            dist = f64::INFINITY;
        }
        let goal = self.goal_bearing(obs, target, dist);
        let c = &self.cfg;
        let (fx, fy) = self.force(goal, dist + self.hull_radius_m + c.safety_distance_m);
        let max = c.max_yaw_delta_deg.to_radians();
        let backwards = fx < 0.0;
        let dir = if backwards && fy.abs() < 0.01 * fx.hypot(fy) { 0.0 } else { fy.atan2(fx) };
        let half = c.ahead_half_width_deg.to_radians() + 1e-12;
        let near_ahead = (0..BEAM_COUNT)
            .filter(|&k| beam_bearing_rad(k).abs() <= half)
            .any(|k| (self.clean[k] as f64) < c.slow_range_m);
        let speed = if near_ahead || backwards {
            c.slow_speed_mps.min(self.cruise_speed_mps)
        } else {
            self.cruise_speed_mps
        };
        Command {
            yaw_delta_rad: if dir.is_finite() { dir.clamp(-max, max) } else { 0.0 },
            speed_mps: speed,
        }
    }

    fn rejected_inputs(&self) -> u64 {
        self.rejected
    }
}
