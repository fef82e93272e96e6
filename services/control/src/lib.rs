//! Heading and speed tracking at 10 Hz within the vehicle's actuator limits.
//!
//! The heading loop is a cascade: the wrapped heading error sets a yaw-rate reference
//! (proportional, plus an integral term active only near the setpoint, clamped to a turn-rate
//! limit), and an inner loop makes the yaw rate follow it through the model's own yaw equation
//! (computed torque: the moment that gives `r' = k_r (r_ref - r)` given the current `u, v, r`).
//! Inverting the yaw equation cancels the vehicle's sway-yaw coupling, so the loop is stable
//! whether or not the open-loop sway-yaw dynamics are; what remains, sway under a held yaw
//! rate, decays at `d22 / m22 > 0` (checked by preset validation). The turn-rate limit keeps
//! the rate reference inside what the moment limit can hold, so large heading steps are flown
//! as a steady turn followed by a critically damped capture instead of a saturated overshoot.
//!
//! The heading integral only runs while a disturbance holds the error (the vehicle is not
//! closing it), so steps are flown without overshoot.
//!
//! The speed loop is a PI on the speed error with the steady-state feedforward `d11 u_sp`.
//! Both integrators run only near their setpoint and stop while their actuator is saturated
//! (anti-windup); with the model's own feedforward they only trim residual error.
//!
//! [`HeadingSpeedController::update`] allocates nothing and never returns a command outside
//! the actuator limits or a NaN, whatever its input.
#![warn(missing_docs)]

use std::f64::consts::PI;
use std::path::Path;

use serde::{Deserialize, Serialize};
use uuv_dynamics::{State, Thrust, VehicleParams};

/// Default controller configuration file, relative to the repository root.
pub const DEFAULT_CONTROL_PATH: &str = "config/control.toml";

/// Controller period: one tick at 10 Hz, s.
pub const CONTROL_DT_S: f64 = 0.1;

/// Errors of loading or validating a controller configuration.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// The configuration file could not be read.
    #[error("reading controller config {path}: {source}")]
    Io {
        /// The file that was opened.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The text is not valid TOML for [`ControllerConfig`] (syntax, unknown key, wrong type).
    #[error("controller config {origin}: {message}")]
    Parse {
        /// File name (or other origin) of the text.
        origin: String,
        /// The TOML decoder's message, naming the key.
        message: String,
    },
    /// A field holds a value outside its valid range.
    #[error("controller config {origin}: field `{field}` = {value}: {reason}")]
    Invalid {
        /// File name (or other origin) of the text.
        origin: String,
        /// The offending field.
        field: &'static str,
        /// The value found.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
}

/// Gains and limits of [`HeadingSpeedController`]; the file `config/control.toml` holds
/// exactly [`ControllerConfig::default`]. Every key is optional in the file (missing keys take
/// the default), unknown keys are an error.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Yaw-rate reference per radian of heading error, 1/s.
    pub heading_gain_per_s: f64,
    /// Integral gain of the heading error into the yaw-rate reference, 1/s^2.
    pub heading_integral_gain_per_s2: f64,
    /// The heading integral runs only while `|error|` is below this, rad.
    pub heading_integral_zone_rad: f64,
    /// Bound on the integral's contribution to the yaw-rate reference, rad/s.
    pub heading_integral_limit_rad_s: f64,
    /// Bandwidth of the inner yaw-rate loop (`r' = k_r (r_ref - r)`), 1/s.
    pub yaw_rate_gain_per_s: f64,
    /// Absolute cap on the yaw-rate reference, rad/s.
    pub max_turn_rate_rad_s: f64,
    /// Cap on the yaw-rate reference as a fraction of the steady turn rate the vehicle
    /// reaches at its moment limit (at the current speed), leaving moment for the capture.
    pub turn_rate_fraction: f64,
    /// The same fraction for a vehicle whose sway-yaw dynamics are open-loop unstable at the
    /// current speed: its steady turn needs counter-moment, and stopping the turn needs more
    /// of it, so it gets a larger reserve.
    pub unstable_turn_rate_fraction: f64,
    /// Speed-error gain (acceleration per m/s of error), 1/s.
    pub speed_gain_per_s: f64,
    /// Speed-error integral gain, 1/s^2.
    pub speed_integral_gain_per_s2: f64,
    /// Bound on the speed integral (an acceleration), m/s^2.
    pub speed_integral_limit_mps2: f64,
    /// The speed integral runs only while `|speed error|` is below this, m/s.
    pub speed_integral_zone_mps: f64,
    /// Fail-safe speed as a fraction of the vehicle's cruise speed.
    pub fail_safe_speed_fraction: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            heading_gain_per_s: 0.5,
            heading_integral_gain_per_s2: 0.01,
            heading_integral_zone_rad: 0.035,
            heading_integral_limit_rad_s: 0.01,
            yaw_rate_gain_per_s: 2.0,
            max_turn_rate_rad_s: 0.3,
            turn_rate_fraction: 0.8,
            unstable_turn_rate_fraction: 0.5,
            speed_gain_per_s: 0.5,
            speed_integral_gain_per_s2: 0.05,
            speed_integral_limit_mps2: 0.05,
            speed_integral_zone_mps: 0.1,
            fail_safe_speed_fraction: 0.5,
        }
    }
}

impl ControllerConfig {
    /// Reads and validates a configuration file.
    pub fn load(path: &Path) -> Result<Self, ControlError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ControlError::Io { path: path.display().to_string(), source })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates a configuration from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ControlError> {
        let cfg: ControllerConfig = toml::from_str(text).map_err(|e| ControlError::Parse {
            origin: origin.to_string(),
            message: uuv_dynamics::toml_message(text, &e),
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Checks that every gain is finite, proportional gains and limits positive, integral
    /// gains non-negative and the fractions within (0, 1].
    pub fn validate(&self, origin: &str) -> Result<(), ControlError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(ControlError::Invalid { origin: origin.to_string(), field, value, reason })
        };
        let positive = [
            ("heading_gain_per_s", self.heading_gain_per_s),
            ("heading_integral_zone_rad", self.heading_integral_zone_rad),
            ("heading_integral_limit_rad_s", self.heading_integral_limit_rad_s),
            ("yaw_rate_gain_per_s", self.yaw_rate_gain_per_s),
            ("max_turn_rate_rad_s", self.max_turn_rate_rad_s),
            ("speed_gain_per_s", self.speed_gain_per_s),
            ("speed_integral_limit_mps2", self.speed_integral_limit_mps2),
            ("speed_integral_zone_mps", self.speed_integral_zone_mps),
        ];
        for (field, value) in positive {
            if !value.is_finite() || value <= 0.0 {
                return bad(field, value, "must be a finite number > 0");
            }
        }
        let non_negative = [
            ("heading_integral_gain_per_s2", self.heading_integral_gain_per_s2),
            ("speed_integral_gain_per_s2", self.speed_integral_gain_per_s2),
        ];
        for (field, value) in non_negative {
            if !value.is_finite() || value < 0.0 {
                return bad(field, value, "must be a finite number >= 0");
            }
        }
        let fractions = [
            ("turn_rate_fraction", self.turn_rate_fraction),
            ("unstable_turn_rate_fraction", self.unstable_turn_rate_fraction),
            ("fail_safe_speed_fraction", self.fail_safe_speed_fraction),
        ];
        for (field, value) in fractions {
            if !value.is_finite() || value <= 0.0 || value > 1.0 {
                return bad(field, value, "must be in (0, 1]");
            }
        }
        if self.yaw_rate_gain_per_s * CONTROL_DT_S >= 1.0 {
            return bad(
                "yaw_rate_gain_per_s",
                self.yaw_rate_gain_per_s,
                "must be < 1/dt = 10 1/s (discrete rate loop)",
            );
        }
        Ok(())
    }
}

/// What the controller tracks: an absolute heading and a speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Setpoint {
    /// Commanded heading, rad (any branch: the error is wrapped).
    pub heading_rad: f64,
    /// Commanded surge speed, m/s.
    pub speed_mps: f64,
}

/// Wraps an angle into `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// The 10 Hz heading and speed controller of one vehicle (see the module documentation).
#[derive(Clone, Debug)]
pub struct HeadingSpeedController {
    cfg: ControllerConfig,
    vehicle: VehicleParams,
    heading_integral: f64,
    speed_integral: f64,
}

impl HeadingSpeedController {
    /// A controller for `vehicle` with gains `cfg`, integrators at zero.
    pub fn new(cfg: &ControllerConfig, vehicle: &VehicleParams) -> Self {
        Self {
            cfg: cfg.clone(),
            vehicle: vehicle.clone(),
            heading_integral: 0.0,
            speed_integral: 0.0,
        }
    }

    /// Clears the integrators (start of a mission).
    pub fn reset(&mut self) {
        self.heading_integral = 0.0;
        self.speed_integral = 0.0;
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// The yaw-rate reference limit at surge speed `u`, rad/s: the smaller of the configured
    /// cap and `turn_rate_fraction` times the rate of the steady turn the moment limit can
    /// hold (for an open-loop unstable vehicle that turn is an unstable equilibrium, the
    /// fraction is `unstable_turn_rate_fraction`, and the margin is what the loop keeps for
    /// stabilising and stopping it).
    pub fn turn_rate_limit(&self, u: f64) -> f64 {
        let cap = self.cfg.max_turn_rate_rad_s;
        let fraction = if self.vehicle.sway_yaw_is_stable(u) {
            self.cfg.turn_rate_fraction
        } else {
            self.cfg.unstable_turn_rate_fraction
        };
        match self.vehicle.steady_turn_rate(u, self.vehicle.tau_r_max_nm) {
            Some(r) if r.is_finite() && r != 0.0 => cap.min(fraction * r.abs()),
            _ => cap,
        }
    }

    /// One 10 Hz tick (dt = [`CONTROL_DT_S`]): the thrust to hold until the next tick, within
    /// the actuator limits. A non-finite setpoint component is ignored (heading: no turn;
    /// speed: hold the current speed); a non-finite state gives zero thrust.
    pub fn update(&mut self, s: &State, sp: &Setpoint) -> Thrust {
        let p = &self.vehicle;
        if !s.is_finite() {
            return Thrust::default();
        }
        let dt = CONTROL_DT_S;

        // Heading: outer loop -> yaw-rate reference.
        let error =
            if sp.heading_rad.is_finite() { wrap_angle(sp.heading_rad - s.psi) } else { 0.0 };
        let r_lim = self.turn_rate_limit(s.u);
        let r_unclamped = self.cfg.heading_gain_per_s * error + self.heading_integral;
        let r_ref = r_unclamped.clamp(-r_lim, r_lim);

        // Inner loop: computed torque on the paper's yaw equation.
        let r_dot_des = self.cfg.yaw_rate_gain_per_s * (r_ref - s.r);
        let det = p.sway_yaw_inertia_det();
        let a = -p.d22 * s.v + (p.d23 - s.u * p.c23) * s.r;
        let b_needed = (r_dot_des * det + a * p.m23) / p.m22;
        let tau_r_raw = b_needed - (p.d32 - s.u * p.c32) * s.v + p.d33 * s.r;
        let tau_r = tau_r_raw.clamp(-p.tau_r_max_nm, p.tau_r_max_nm);

        // Heading integral: near the setpoint only, frozen while saturated, and only while the
        // vehicle is not already closing the error at half the proportional rate or more
        // (a nominal capture closes faster than that, so the integral only acts on an error a
        // disturbance holds, and adds no overshoot to a step).
        let saturated = tau_r != tau_r_raw || r_ref != r_unclamped;
        let closing_rate = s.r * error.signum();
        let closing = closing_rate >= 0.5 * self.cfg.heading_gain_per_s * error.abs();
        if error.abs() < self.cfg.heading_integral_zone_rad && !saturated && !closing {
            let lim = self.cfg.heading_integral_limit_rad_s;
            self.heading_integral = (self.heading_integral
                + self.cfg.heading_integral_gain_per_s2 * error * dt)
                .clamp(-lim, lim);
        }

        // Speed: PI with feedforward d11 * u_sp.
        let u_max = p.tau_u_max_n / p.d11;
        let speed_sp = if sp.speed_mps.is_finite() { sp.speed_mps.clamp(0.0, u_max) } else { s.u };
        let speed_error = speed_sp - s.u;
        let tau_u_raw = p.d11 * speed_sp
            + p.m11 * (self.cfg.speed_gain_per_s * speed_error + self.speed_integral);
        let tau_u = tau_u_raw.clamp(-p.tau_u_max_n, p.tau_u_max_n);
        let pushing_further =
            (tau_u_raw > tau_u && speed_error > 0.0) || (tau_u_raw < tau_u && speed_error < 0.0);
        if !pushing_further && speed_error.abs() < self.cfg.speed_integral_zone_mps {
            let lim = self.cfg.speed_integral_limit_mps2;
            self.speed_integral = (self.speed_integral
                + self.cfg.speed_integral_gain_per_s2 * speed_error * dt)
                .clamp(-lim, lim);
        }

        p.saturate(Thrust { tau_u, tau_r })
    }

    /// The setpoint to fly when guidance has been missed `misses` times in a row.
    ///
    /// - `misses == 0`: guidance is fresh; `last` is returned unchanged (or, with no `last`,
    ///   the current heading at cruise speed).
    /// - first miss: hold the heading the vehicle has *now* (not the stale setpoint, which
    ///   may be the middle of a turn) and slow to the safe speed
    ///   (`fail_safe_speed_fraction * cruise_speed_mps`, or the last commanded speed if lower).
    /// - further misses: keep holding. The caller passes the setpoint this function returned
    ///   on the previous miss as `last`, so the heading latched at the first miss is kept
    ///   (rather than re-latching a heading that drifts); without `last` the current heading
    ///   is held.
    ///
    /// Escalation beyond holding (surfacing, stopping) is the supervisor's decision.
    pub fn fail_safe_setpoint(&self, s: &State, last: Option<&Setpoint>, misses: u32) -> Setpoint {
        let safe_speed = self.cfg.fail_safe_speed_fraction * self.vehicle.cruise_speed_mps;
        let current_heading = if s.psi.is_finite() { s.psi } else { 0.0 };
        let finite = |sp: &Setpoint| sp.heading_rad.is_finite() && sp.speed_mps.is_finite();
        match (misses, last) {
            (0, Some(sp)) if finite(sp) => *sp,
            (0, _) => {
                Setpoint { heading_rad: current_heading, speed_mps: self.vehicle.cruise_speed_mps }
            }
            (1, Some(sp)) if finite(sp) => Setpoint {
                heading_rad: current_heading,
                speed_mps: safe_speed.min(sp.speed_mps.max(0.0)),
            },
            (1, _) => Setpoint { heading_rad: current_heading, speed_mps: safe_speed },
            (_, Some(sp)) if finite(sp) => Setpoint {
                heading_rad: sp.heading_rad,
                speed_mps: safe_speed.min(sp.speed_mps.max(0.0)),
            },
            (_, _) => Setpoint { heading_rad: current_heading, speed_mps: safe_speed },
        }
    }
}
