//! VFH+ (Ulrich & Borenstein, "VFH+: Reliable obstacle avoidance for fast mobile robots",
//! ICRA 1998) on the 80 sonar beams.
//!
//! The paper's sectors are the beams (alpha = 1.5 deg, the swath's 120 deg); each beam's
//! return is one obstacle cell of certainty 1 at its range. The four stages, per decision:
//!
//! 1. **Polar density** `H_p(k) = sum_i m_i` over the returns `i` whose enlarged extent
//!    covers sector `k`: a return at range `d` inside the active window `W` has magnitude
//!    `m = 1 - (d / W)^2` (the paper's `a - b d^2`, scaled to 1 at the vehicle and 0 at the
//!    window's edge) and covers every sector within `asin(r_rs / d)` of its beam, with
//!    `r_rs` = hull radius + safety distance (the whole half plane when `d <= r_rs`). A
//!    return farther than the target (plus `r_rs`) is behind the target and ignored.
//! 2. **Binary histogram with hysteresis**: blocked above `threshold_high`, free below
//!    `threshold_low`, otherwise as at the previous decision. The previous histogram is kept
//!    in the world frame: sector `k` now looks where the previous decision's sector
//!    `k + round((psi - psi_prev) / alpha)` looked (outside the previous swath: free).
//! 3. **Masking by the turning radius**: the vehicle's left and right turning circles (radius
//!    `R`, centres abeam) make an obstacle within `R + r_rs` of a circle's centre block every
//!    direction beyond it on that side (the paper's `phi_r` / `phi_l`). `R` is the vehicle's
//!    controlled turning radius at cruise speed: cruise / (`turn_rate_fraction` x the steady
//!    turn rate at the moment limit), or `turning_radius_m` when given.
//! 4. **Candidates and cost**: every opening (run of free masked sectors) narrower than
//!    `wide_opening_sectors` gives its centre; a wide one gives its two borders moved
//!    `wide_opening_sectors / 2` inwards (an opening that reaches the swath's edge keeps the
//!    edge sector: the edge is no obstacle border) and the target direction when it lies
//!    between them. The candidate of least
//!    `mu_target |c - target| + mu_heading |c| + mu_previous |c - previous choice|` wins.
//!
//! Speed (the paper's speed rule): `cruise (1 - min(h_c, slow_density) / slow_density)`,
//! at least `min_speed_mps`, with `h_c` the largest polar density within
//! `ahead_half_width_deg` of the heading. With no opening at all the vehicle turns at the yaw
//! limit to the side with more open water, at `min_speed_mps`.
//!
//! `decide` works in fixed arrays (allocation-free) and sanitises the scan like the other
//! classical policies (NaN = obstacle at 0 m, counted in `rejected_inputs`).

use serde::{Deserialize, Serialize};
use shared_types::{BEAM_COUNT, BEAM_SPACING_DEG, MAX_RANGE_M, PolicyKind, beam_bearing_rad};
use uuv_dynamics::VehicleParams;

use super::params::{Checker, ParamsError, Validate};
use super::{Command, Observation, Policy, PolicyError, sanitize};
use crate::policy_input::{target_relative, wrap_angle};

/// Default location of the VFH+ parameters, relative to the repository root.
pub const DEFAULT_VFH_PATH: &str = "config/policies/vfh.toml";

/// Parameters of [`VfhPlus`] (`config/policies/vfh.toml` documents every key; every key is
/// optional and defaults to that file's value).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VfhConfig {
    /// Radius of the active window: returns beyond it add no density, metres.
    pub window_m: f64,
    /// Added to the hull radius for the enlargement angle and the masking, metres.
    pub safety_distance_m: f64,
    /// Polar density below which a sector becomes free.
    pub threshold_low: f64,
    /// Polar density above which a sector becomes blocked.
    pub threshold_high: f64,
    /// Openings of at least this many sectors are wide (the paper's `s_max`).
    pub wide_opening_sectors: usize,
    /// Cost weight of the angle between a candidate and the target direction.
    pub mu_target: f64,
    /// Cost weight of the angle between a candidate and the current heading.
    pub mu_heading: f64,
    /// Cost weight of the angle between a candidate and the previous choice.
    pub mu_previous: f64,
    /// Turning radius used by the masking, metres; absent: from the vehicle.
    pub turning_radius_m: Option<f64>,
    /// Share of the steady full-moment turn rate the controller flies (as
    /// `config/control.toml`'s `turn_rate_fraction`), for the turning radius.
    pub turn_rate_fraction: f64,
    /// Largest heading change per decision, degrees.
    pub max_yaw_delta_deg: f64,
    /// Polar density ahead at which the speed rule reaches its minimum (`h_m`).
    pub slow_density: f64,
    /// Half-width of the sector "ahead" of the speed rule, degrees.
    pub ahead_half_width_deg: f64,
    /// Lowest speed setpoint, m/s.
    pub min_speed_mps: f64,
}

impl Default for VfhConfig {
    fn default() -> Self {
        Self {
            window_m: 90.0,
            safety_distance_m: 8.0,
            threshold_low: 1.0,
            threshold_high: 2.0,
            wide_opening_sectors: 16,
            mu_target: 5.0,
            mu_heading: 2.0,
            mu_previous: 2.0,
            turning_radius_m: None,
            turn_rate_fraction: 0.8,
            max_yaw_delta_deg: 45.0,
            slow_density: 8.0,
            ahead_half_width_deg: 6.0,
            min_speed_mps: 1.0,
        }
    }
}

impl Validate for VfhConfig {
    fn validate(&self, origin: &str) -> Result<(), ParamsError> {
        let c = Checker { origin };
        c.positive("window_m", self.window_m)?;
        c.non_negative("safety_distance_m", self.safety_distance_m)?;
        c.non_negative("threshold_low", self.threshold_low)?;
        c.positive("threshold_high", self.threshold_high)?;
        if self.threshold_low > self.threshold_high {
            return Err(c.fail(
                "threshold_low",
                self.threshold_low,
                "must not exceed threshold_high",
            ));
        }
        if self.wide_opening_sectors < 2 || self.wide_opening_sectors > BEAM_COUNT {
            return Err(c.fail(
                "wide_opening_sectors",
                self.wide_opening_sectors as f64,
                "must be within 2..=80",
            ));
        }
        c.non_negative("mu_target", self.mu_target)?;
        c.non_negative("mu_heading", self.mu_heading)?;
        c.non_negative("mu_previous", self.mu_previous)?;
        if self.mu_target + self.mu_heading + self.mu_previous <= 0.0 {
            return Err(c.fail("mu_target", self.mu_target, "the three weights must not all be 0"));
        }
        if let Some(r) = self.turning_radius_m {
            c.positive("turning_radius_m", r)?;
        }
        c.within("turn_rate_fraction", self.turn_rate_fraction, 1e-3, 1.0, "must be in (0, 1]")?;
        c.within("max_yaw_delta_deg", self.max_yaw_delta_deg, 1e-3, 180.0, "must be in (0, 180]")?;
        c.positive("slow_density", self.slow_density)?;
        c.within(
            "ahead_half_width_deg",
            self.ahead_half_width_deg,
            0.0,
            60.0,
            "must be in [0, 60]",
        )?;
        c.non_negative("min_speed_mps", self.min_speed_mps)
    }
}

impl VfhConfig {
    /// Reads and validates a parameter file.
    pub fn load(path: &std::path::Path) -> Result<Self, ParamsError> {
        super::params::load(path)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ParamsError> {
        super::params::from_toml_str(text, origin)
    }
}

/// The vehicle's controlled turning radius at `speed_mps`: the steady turn under the full
/// moment, flown at `turn_rate_fraction` of its rate; `None` when the model gives no turn.
pub fn controlled_turning_radius_m(
    vehicle: &VehicleParams,
    speed_mps: f64,
    turn_rate_fraction: f64,
) -> Option<f64> {
    let r = vehicle.steady_turn_rate(speed_mps, vehicle.tau_r_max_nm)?.abs() * turn_rate_fraction;
    let radius = speed_mps / r;
    (radius.is_finite() && radius > 0.0).then_some(radius)
}

/// What the previous decision leaves for the next.
#[derive(Clone, Debug, PartialEq)]
struct Memory {
    heading_rad: f64,
    binary: [bool; BEAM_COUNT],
    choice_world_rad: f64,
}

/// The VFH+ policy (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct VfhPlus {
    cfg: VfhConfig,
    cruise_speed_mps: f64,
    enlarge_m: f64,
    turning_radius_m: f64,
    clean: [f32; BEAM_COUNT],
    polar: [f64; BEAM_COUNT],
    binary: [bool; BEAM_COUNT],
    masked: [bool; BEAM_COUNT],
    memory: Option<Memory>,
    escapes: u64,
    rejected: u64,
}

impl VfhPlus {
    /// VFH+ with `cfg` for `vehicle` (hull radius, turning radius) cruising at
    /// `cruise_speed_mps`.
    pub fn new(
        cfg: VfhConfig,
        vehicle: &VehicleParams,
        cruise_speed_mps: f64,
    ) -> Result<Self, PolicyError> {
        cfg.validate("VFH+ parameters")?;
        let turning_radius_m = match cfg.turning_radius_m {
            Some(r) => r,
            None => controlled_turning_radius_m(vehicle, cruise_speed_mps, cfg.turn_rate_fraction)
                .ok_or_else(|| {
                    PolicyError::Setup(format!(
                        "VFH+: the vehicle `{}` gives no turning radius at {cruise_speed_mps} \
                         m/s; set turning_radius_m",
                        vehicle.name
                    ))
                })?,
        };
        Ok(Self {
            enlarge_m: vehicle.hull_radius_m + cfg.safety_distance_m,
            cfg,
            cruise_speed_mps,
            turning_radius_m,
            clean: [0.0; BEAM_COUNT],
            polar: [0.0; BEAM_COUNT],
            binary: [false; BEAM_COUNT],
            masked: [false; BEAM_COUNT],
            memory: None,
            escapes: 0,
            rejected: 0,
        })
    }

    /// The turning radius the masking uses, metres.
    pub fn turning_radius_m(&self) -> f64 {
        self.turning_radius_m
    }

    /// The last decision's polar obstacle density, per sector (beam order).
    pub fn polar_histogram(&self) -> &[f64; BEAM_COUNT] {
        &self.polar
    }

    /// The last decision's binary histogram (true = blocked), after hysteresis.
    pub fn binary_histogram(&self) -> &[bool; BEAM_COUNT] {
        &self.binary
    }

    /// The last decision's masked histogram (true = blocked or cut off by a turning circle).
    pub fn masked_histogram(&self) -> &[bool; BEAM_COUNT] {
        &self.masked
    }

    /// Decisions that found no opening (hard turn to the freer side) since construction.
    pub fn no_opening_decisions(&self) -> u64 {
        self.escapes
    }

    fn polar_density(&mut self, target_distance_m: f64) {
        self.polar = [0.0; BEAM_COUNT];
        let w = self.cfg.window_m;
        let horizon = target_distance_m + self.enlarge_m;
        for i in 0..BEAM_COUNT {
            let d = self.clean[i] as f64;
            if d >= MAX_RANGE_M as f64 || d >= w || d > horizon {
                continue;
            }
            let m = 1.0 - (d / w) * (d / w);
            let gamma = if d <= self.enlarge_m {
                std::f64::consts::FRAC_PI_2
            } else {
                (self.enlarge_m / d).asin()
            };
            let bi = beam_bearing_rad(i);
            for (k, h) in self.polar.iter_mut().enumerate() {
                if (beam_bearing_rad(k) - bi).abs() <= gamma + 1e-12 {
                    *h += m;
                }
            }
        }
    }

    fn binary_with_hysteresis(&mut self, psi: f64) {
        let alpha = BEAM_SPACING_DEG.to_radians();
        let shift = match &self.memory {
            Some(m) if psi.is_finite() => Some((wrap_angle(psi - m.heading_rad) / alpha).round()),
            _ => None,
        };
        for k in 0..BEAM_COUNT {
            let h = self.polar[k];
            self.binary[k] = if h > self.cfg.threshold_high {
                true
            } else if h < self.cfg.threshold_low {
                false
            } else {
                match (&self.memory, shift) {
                    (Some(m), Some(s)) => {
                        let j = k as f64 + s;
                        j >= 0.0 && j < BEAM_COUNT as f64 && m.binary[j as usize]
                    }
                    _ => false,
                }
            };
        }
    }

    fn mask(&mut self) {
        let (r, rs) = (self.turning_radius_m, self.enlarge_m);
        let (mut right_limit, mut left_limit) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..BEAM_COUNT {
            let d = self.clean[i] as f64;
            if d >= MAX_RANGE_M as f64 {
                continue;
            }
            let b = beam_bearing_rad(i);
            let (fwd, stbd) = (d * b.cos(), d * b.sin());
            // Right (starboard) turning centre at (0, R), left at (0, -R).
            if b >= 0.0 && fwd.hypot(stbd - r) < r + rs {
                right_limit = right_limit.min(b);
            }
            if b <= 0.0 && fwd.hypot(stbd + r) < r + rs {
                left_limit = left_limit.max(b);
            }
        }
        for k in 0..BEAM_COUNT {
            let b = beam_bearing_rad(k);
            self.masked[k] = self.binary[k] || b > right_limit || b < left_limit;
        }
    }

    /// The best candidate direction (relative bearing), or `None` without an opening.
    fn choose(&self, target: f64, previous: f64) -> Option<f64> {
        let c = &self.cfg;
        let cost = |dir: f64| {
            c.mu_target * wrap_angle(dir - target).abs()
                + c.mu_heading * dir.abs()
                + c.mu_previous * wrap_angle(dir - previous).abs()
        };
        let mut best: Option<(f64, f64)> = None;
        let mut consider = |dir: f64| {
            let g = cost(dir);
            if best.is_none_or(|(bg, _)| g < bg) {
                best = Some((g, dir));
            }
        };
        let half = c.wide_opening_sectors / 2;
        let (first, last) = (beam_bearing_rad(0), beam_bearing_rad(BEAM_COUNT - 1));
        let mut k = 0;
        while k < BEAM_COUNT {
            if self.masked[k] {
                k += 1;
                continue;
            }
            let l = k;
            while k + 1 < BEAM_COUNT && !self.masked[k + 1] {
                k += 1;
            }
            let r = k;
            k += 1;
            let (at_left_edge, at_right_edge) = (l == 0, r == BEAM_COUNT - 1);
            // Beyond an edge the opening reaches, the target is a candidate too.
            if (at_left_edge && target < first) || (at_right_edge && target > last) {
                consider(target);
            }
            if r - l + 1 < c.wide_opening_sectors {
                consider(0.5 * (beam_bearing_rad(l) + beam_bearing_rad(r)));
                continue;
            }
            let cl = if at_left_edge { l } else { l + half };
            let cr = if at_right_edge { r } else { r - half };
            if cl > cr {
                consider(0.5 * (beam_bearing_rad(l) + beam_bearing_rad(r)));
                continue;
            }
            let (bl, br) = (beam_bearing_rad(cl), beam_bearing_rad(cr));
            consider(bl);
            consider(br);
            if target >= bl && target <= br {
                consider(target);
            }
        }
        best.map(|(_, dir)| dir)
    }
}

impl Policy for VfhPlus {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Classical
    }

    fn reset(&mut self) {
        self.memory = None;
    }

    fn decide(&mut self, obs: &Observation<'_>) -> Command {
        self.rejected += sanitize(obs.ranges_m, &[0.0; BEAM_COUNT], &mut self.clean);
        let (mut target, mut dist) = target_relative(obs.pose, obs.target_x_m, obs.target_y_m);
        if !target.is_finite() || !dist.is_finite() {
            self.rejected += 1;
            target = 0.0;
            dist = f64::INFINITY;
        }
        let psi = obs.pose.psi_rad;
        self.polar_density(dist);
        self.binary_with_hysteresis(psi);
        self.mask();
        let previous = match &self.memory {
            Some(m) if psi.is_finite() => wrap_angle(m.choice_world_rad - psi),
            _ => 0.0,
        };
        let max = self.cfg.max_yaw_delta_deg.to_radians();
        let min_speed = self.cfg.min_speed_mps.min(self.cruise_speed_mps);
        let (dir, speed) = match self.choose(target, previous) {
            Some(dir) => {
                let half = self.cfg.ahead_half_width_deg.to_radians() + 1e-12;
                let h_c = (0..BEAM_COUNT)
                    .filter(|&k| beam_bearing_rad(k).abs() <= half)
                    .map(|k| self.polar[k])
                    .fold(0.0, f64::max);
                let hm = self.cfg.slow_density;
                let v = self.cruise_speed_mps * (1.0 - h_c.min(hm) / hm);
                (dir, v.max(min_speed))
            }
            None => {
                self.escapes += 1;
                let port: f32 = self.clean[..BEAM_COUNT / 2].iter().sum();
                let stbd: f32 = self.clean[BEAM_COUNT / 2..].iter().sum();
                (if stbd >= port { max } else { -max }, min_speed)
            }
        };
        self.memory = psi.is_finite().then_some(Memory {
            heading_rad: psi,
            binary: self.binary,
            choice_world_rad: psi + dir,
        });
        Command { yaw_delta_rad: dir.clamp(-max, max), speed_mps: speed }
    }

    fn rejected_inputs(&self) -> u64 {
        self.rejected
    }
}
