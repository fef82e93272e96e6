//! The paper's 3-DOF vehicle model (equations 1-4), a fixed-step RK4 integrator with actuator
//! saturation, and vehicle presets loaded from TOML (`config/vehicles/`).
//!
//! The model is exactly the paper's equation (1) with `A`, `B` of equation (2):
//!
//! ```text
//! x' = u cos(psi) - v sin(psi)      u' = (-d11 u + tau_u) / m11
//! y' = u sin(psi) + v cos(psi)      v' = (A m33 - B m23) / (m22 m33 - m23^2)
//! psi' = r                          r' = (B m22 - A m23) / (m22 m33 - m23^2)
//! A = -d22 v + (d23 - u c23) r      B = (d32 - u c32) v - d33 r + tau_r
//! ```
//!
//! No current is modelled, so the paper's relative velocities `u_r, v_r` equal `u, v`.
//! The coefficients are never written in code: they come from a preset file whose derivation
//! (from the published hydrodynamic derivatives via the paper's equations 3-4) is in
//! `docs/vehicle-model.md`. The heading `psi` is integrated continuously (not wrapped), so a
//! trace of it has no jumps; consumers wrap where they compare angles.
//!
//! ```
//! use uuv_dynamics::{State, Thrust, VehicleParams, integrate};
//! let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"),
//!     "/../../config/vehicles/npsauv.toml")).unwrap();
//! let p = VehicleParams::from_toml_str(&text, "npsauv.toml").unwrap();
//! let s = integrate(&p, &State::default(), Thrust { tau_u: 500.0, tau_r: 0.0 }, 1.0);
//! assert!(s.u > 0.0 && s.x > 0.0);
//! ```
#![warn(missing_docs)]

use std::path::Path;

use serde::{Deserialize, Serialize};

pub mod thrust_table;

/// Default vehicle preset, relative to the repository root.
pub const DEFAULT_VEHICLE_PATH: &str = "config/vehicles/npsauv.toml";

/// Errors of loading or validating a vehicle preset.
#[derive(Debug, thiserror::Error)]
pub enum DynamicsError {
    /// The preset file could not be read.
    #[error("reading vehicle preset {path}: {source}")]
    Io {
        /// The file that was opened.
        path: String,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The preset is not valid TOML for [`VehicleParams`] (syntax, missing or unknown key,
    /// wrong type); the message names the key.
    #[error("vehicle preset {origin}: {message}")]
    Parse {
        /// File name (or other origin) of the text.
        origin: String,
        /// The TOML decoder's message, naming the offending key and position.
        message: String,
    },
    /// A field holds a value outside its valid range.
    #[error("vehicle preset {origin}: field `{field}` = {value}: {reason}")]
    Invalid {
        /// File name (or other origin) of the text.
        origin: String,
        /// The offending field (for a combined condition, the fields involved).
        field: &'static str,
        /// The value found.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
}

/// Coefficients and limits of one vehicle in the paper's model form (equations 1-2).
///
/// Units: masses kg, `m23` kg m, `m33` kg m^2, `d11`/`d22` N s/m, `d23` N s, `d32` N s,
/// `d33` N m s, `c23` kg, `c32` kg (they multiply `u r` and `u v`), thrust N, moment N m.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Human-readable vehicle name.
    pub name: String,
    /// Surge inertia `m - X_udot`, kg.
    pub m11: f64,
    /// Sway inertia `m - Y_vdot`, kg.
    pub m22: f64,
    /// Sway-yaw inertia coupling `m x_g - Y_rdot` (= `m x_g - N_vdot`), kg m.
    pub m23: f64,
    /// Yaw inertia `I_z - N_rdot`, kg m^2.
    pub m33: f64,
    /// Surge damping, N s/m.
    pub d11: f64,
    /// Sway damping (enters `A` as `-d22 v`), N s/m.
    pub d22: f64,
    /// Sway force per yaw rate (enters `A` as `+d23 r`), N s.
    pub d23: f64,
    /// Yaw moment per sway velocity (enters `B` as `+d32 v`), N s.
    pub d32: f64,
    /// Yaw damping (enters `B` as `-d33 r`), N m s.
    pub d33: f64,
    /// Coefficient of the `-u c23 r` term in `A` (Coriolis + added mass), kg.
    pub c23: f64,
    /// Coefficient of the `-u c32 v` term in `B` (Munk moment), kg.
    pub c32: f64,
    /// Surge thrust limit: `|tau_u| <= tau_u_max_n`, N.
    pub tau_u_max_n: f64,
    /// Yaw moment limit: `|tau_r| <= tau_r_max_nm`, N m.
    pub tau_r_max_nm: f64,
    /// Radius of the circle that stands for the hull in collision checks, m.
    pub hull_radius_m: f64,
    /// Overall length, m.
    pub length_m: f64,
    /// Cruise speed, m/s (must be reachable: `d11 * cruise_speed_mps <= tau_u_max_n`).
    pub cruise_speed_mps: f64,
    /// Fixed RK4 substep used by [`integrate`], s.
    pub integration_step_s: f64,
}

/// Vehicle state in the North-East frame: position (m), heading (rad, from north towards
/// east, not wrapped) and body velocities `u`, `v` (m/s) and yaw rate `r` (rad/s).
///
/// [`derivatives`] returns its time derivative in the same struct.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct State {
    /// North position, m.
    pub x: f64,
    /// East position, m.
    pub y: f64,
    /// Heading, rad.
    pub psi: f64,
    /// Surge velocity, m/s.
    pub u: f64,
    /// Sway velocity, m/s.
    pub v: f64,
    /// Yaw rate, rad/s.
    pub r: f64,
}

impl State {
    /// The state a mission starts in: at `(x_m, y_m)` heading `heading_deg`, surging at
    /// `speed_mps`, with no sway and no yaw rate. The lab's missions and the dynamics
    /// service both start here, so their first states agree bit for bit.
    pub fn at_start(x_m: f64, y_m: f64, heading_deg: f64, speed_mps: f64) -> Self {
        Self { x: x_m, y: y_m, psi: heading_deg.to_radians(), u: speed_mps, v: 0.0, r: 0.0 }
    }
}

/// Actuator command: surge force and yaw moment.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Thrust {
    /// Surge force, N.
    pub tau_u: f64,
    /// Yaw moment, N m (positive turns towards starboard, increasing `psi`).
    pub tau_r: f64,
}

impl State {
    fn axpy(&self, k: f64, d: &State) -> State {
        State {
            x: self.x + k * d.x,
            y: self.y + k * d.y,
            psi: self.psi + k * d.psi,
            u: self.u + k * d.u,
            v: self.v + k * d.v,
            r: self.r + k * d.r,
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        [self.x, self.y, self.psi, self.u, self.v, self.r].iter().all(|c| c.is_finite())
    }
}

impl VehicleParams {
    /// Reads and validates a preset file.
    pub fn load(path: &Path) -> Result<Self, DynamicsError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| DynamicsError::Io { path: path.display().to_string(), source })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates a preset from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, DynamicsError> {
        let p: VehicleParams = toml::from_str(text).map_err(|e| DynamicsError::Parse {
            origin: origin.to_string(),
            message: toml_message(text, &e),
        })?;
        p.validate(origin)?;
        Ok(p)
    }

    /// Checks every field: all finite; inertias, direct damping terms, limits, sizes and step
    /// positive; the sway-yaw inertia matrix positive definite; cruise reachable.
    pub fn validate(&self, origin: &str) -> Result<(), DynamicsError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(DynamicsError::Invalid { origin: origin.to_string(), field, value, reason })
        };
        let fields: [(&'static str, f64); 17] = [
            ("m11", self.m11),
            ("m22", self.m22),
            ("m23", self.m23),
            ("m33", self.m33),
            ("d11", self.d11),
            ("d22", self.d22),
            ("d23", self.d23),
            ("d32", self.d32),
            ("d33", self.d33),
            ("c23", self.c23),
            ("c32", self.c32),
            ("tau_u_max_n", self.tau_u_max_n),
            ("tau_r_max_nm", self.tau_r_max_nm),
            ("hull_radius_m", self.hull_radius_m),
            ("length_m", self.length_m),
            ("cruise_speed_mps", self.cruise_speed_mps),
            ("integration_step_s", self.integration_step_s),
        ];
        for (field, value) in fields {
            if !value.is_finite() {
                return bad(field, value, "must be a finite number");
            }
        }
        let positive = [
            ("m11", self.m11, "surge inertia must be > 0"),
            ("m22", self.m22, "sway inertia must be > 0"),
            ("m33", self.m33, "yaw inertia must be > 0"),
            ("d11", self.d11, "surge damping must be > 0 (steady speed tau_u/d11)"),
            ("d22", self.d22, "sway damping must be > 0"),
            ("d33", self.d33, "yaw damping must be > 0"),
            ("tau_u_max_n", self.tau_u_max_n, "thrust limit must be > 0"),
            ("tau_r_max_nm", self.tau_r_max_nm, "moment limit must be > 0"),
            ("hull_radius_m", self.hull_radius_m, "must be > 0"),
            ("length_m", self.length_m, "must be > 0"),
            ("cruise_speed_mps", self.cruise_speed_mps, "must be > 0"),
            ("integration_step_s", self.integration_step_s, "must be > 0"),
        ];
        for (field, value, reason) in positive {
            if value <= 0.0 {
                return bad(field, value, reason);
            }
        }
        let det = self.m22 * self.m33 - self.m23 * self.m23;
        if det <= 0.0 {
            return bad("m23", self.m23, "m22*m33 - m23^2 must be > 0 (positive-definite inertia)");
        }
        if !det.is_finite() {
            // huge m22 and m33 overflow the determinant: the model would divide by infinity
            return bad("m22", self.m22, "m22*m33 - m23^2 overflows (inertias too large)");
        }
        if self.integration_step_s > 0.1 {
            return bad(
                "integration_step_s",
                self.integration_step_s,
                "must be <= 0.1 s (one controller tick)",
            );
        }
        if self.d11 * self.cruise_speed_mps > self.tau_u_max_n {
            return bad(
                "cruise_speed_mps",
                self.cruise_speed_mps,
                "needs d11*cruise_speed_mps <= tau_u_max_n (cruise within the thrust limit)",
            );
        }
        if self.name.trim().is_empty() {
            return bad("name", f64::NAN, "must not be empty");
        }
        Ok(())
    }

    /// Clamps a command to the actuator limits; a NaN component becomes 0 (no thrust), so
    /// a corrupted command can never poison the state.
    pub fn saturate(&self, t: Thrust) -> Thrust {
        let clamp = |x: f64, lim: f64| if x.is_nan() { 0.0 } else { x.clamp(-lim, lim) };
        Thrust { tau_u: clamp(t.tau_u, self.tau_u_max_n), tau_r: clamp(t.tau_r, self.tau_r_max_nm) }
    }

    /// `m22 m33 - m23^2`, the determinant of the sway-yaw inertia matrix.
    pub fn sway_yaw_inertia_det(&self) -> f64 {
        self.m22 * self.m33 - self.m23 * self.m23
    }

    /// The linear sway-yaw system at constant surge speed `u`: `[v', r'] = F [v, r] + g tau_r`.
    /// Returns `(F, g)` with `F` row-major. Equation (1)-(2) is linear in `(v, r)` once `u`
    /// is fixed, so this is exact, not an approximation.
    pub fn sway_yaw_system(&self, u: f64) -> ([[f64; 2]; 2], [f64; 2]) {
        let det = self.sway_yaw_inertia_det();
        // A = a_v v + a_r r ; B = b_v v + b_r r + tau_r
        let (a_v, a_r) = (-self.d22, self.d23 - u * self.c23);
        let (b_v, b_r) = (self.d32 - u * self.c32, -self.d33);
        let f = [
            [(a_v * self.m33 - b_v * self.m23) / det, (a_r * self.m33 - b_r * self.m23) / det],
            [(b_v * self.m22 - a_v * self.m23) / det, (b_r * self.m22 - a_r * self.m23) / det],
        ];
        let g = [-self.m23 / det, self.m22 / det];
        (f, g)
    }

    /// True when the sway-yaw system at surge speed `u` is open-loop stable (both eigenvalues
    /// of `F` in the open left half-plane: `det F > 0` and `trace F < 0`).
    pub fn sway_yaw_is_stable(&self, u: f64) -> bool {
        let (f, _) = self.sway_yaw_system(u);
        let det_f = f[0][0] * f[1][1] - f[0][1] * f[1][0];
        det_f > 0.0 && f[0][0] + f[1][1] < 0.0
    }

    /// The yaw rate (rad/s) of the steady turn (equilibrium of the sway-yaw system) under a
    /// constant moment `tau_r` at constant surge speed `u`, or `None` if `F` is singular.
    ///
    /// If the system is open-loop unstable ([`Self::sway_yaw_is_stable`] false) the
    /// equilibrium exists but is unstable: only a feedback controller can hold it, and its
    /// yaw rate may have the opposite sign of `tau_r` (counter-rudder to hold a turn).
    pub fn steady_turn_rate(&self, u: f64, tau_r: f64) -> Option<f64> {
        let (f, g) = self.sway_yaw_system(u);
        let det_f = f[0][0] * f[1][1] - f[0][1] * f[1][0];
        if det_f == 0.0 || !det_f.is_finite() {
            return None;
        }
        // 0 = F x + g tau  =>  x = -F^-1 g tau ; r component:
        Some(-(-f[1][0] * g[0] + f[0][0] * g[1]) / det_f * tau_r)
    }
}

/// Time derivative of the state under `t` (not saturated here): equations (1)-(2).
pub fn derivatives(p: &VehicleParams, s: &State, t: Thrust) -> State {
    let (sin_psi, cos_psi) = s.psi.sin_cos();
    let a = -p.d22 * s.v + (p.d23 - s.u * p.c23) * s.r;
    let b = (p.d32 - s.u * p.c32) * s.v - p.d33 * s.r + t.tau_r;
    let det = p.m22 * p.m33 - p.m23 * p.m23;
    State {
        x: s.u * cos_psi - s.v * sin_psi,
        y: s.u * sin_psi + s.v * cos_psi,
        psi: s.r,
        u: (-p.d11 * s.u + t.tau_u) / p.m11,
        v: (a * p.m33 - b * p.m23) / det,
        r: (b * p.m22 - a * p.m23) / det,
    }
}

/// One classical fourth-order Runge-Kutta step of length `dt`, thrust saturated first and
/// held constant over the step.
pub fn rk4_step(p: &VehicleParams, s: &State, t: Thrust, dt: f64) -> State {
    let t = p.saturate(t);
    let k1 = derivatives(p, s, t);
    let k2 = derivatives(p, &s.axpy(0.5 * dt, &k1), t);
    let k3 = derivatives(p, &s.axpy(0.5 * dt, &k2), t);
    let k4 = derivatives(p, &s.axpy(dt, &k3), t);
    State {
        x: s.x + dt / 6.0 * (k1.x + 2.0 * k2.x + 2.0 * k3.x + k4.x),
        y: s.y + dt / 6.0 * (k1.y + 2.0 * k2.y + 2.0 * k3.y + k4.y),
        psi: s.psi + dt / 6.0 * (k1.psi + 2.0 * k2.psi + 2.0 * k3.psi + k4.psi),
        u: s.u + dt / 6.0 * (k1.u + 2.0 * k2.u + 2.0 * k3.u + k4.u),
        v: s.v + dt / 6.0 * (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v),
        r: s.r + dt / 6.0 * (k1.r + 2.0 * k2.r + 2.0 * k3.r + k4.r),
    }
}

/// Number of equal RK4 substeps [`integrate`] uses for `duration`: the smallest `n` with
/// `duration / n <= params.integration_step_s` (a tolerance of 1e-9 relative keeps 0.1 s at
/// a 0.01 s step at exactly 10 substeps).
pub fn substep_count(p: &VehicleParams, duration: f64) -> u64 {
    if duration.is_nan() || duration <= 0.0 {
        return 0;
    }
    let n = (duration / p.integration_step_s * (1.0 - 1e-9)).ceil();
    n.max(1.0) as u64
}

/// Integrates `duration` seconds under the constant (saturated) thrust `t` with equal RK4
/// substeps of at most `params.integration_step_s`. A zero, negative or NaN duration returns
/// the state unchanged. Allocates nothing.
pub fn integrate(p: &VehicleParams, s: &State, t: Thrust, duration: f64) -> State {
    let n = substep_count(p, duration);
    if n == 0 {
        return *s;
    }
    let h = duration / n as f64;
    let mut state = *s;
    for _ in 0..n {
        state = rk4_step(p, &state, t, h);
    }
    state
}

/// One-line form of a TOML decoding error: `line N (`<that line>`): <message>`, so the key is
/// named even when the decoder's message (e.g. a type mismatch) does not name it. Shared by
/// the configuration loaders of the vehicle and the controller.
pub fn toml_message(text: &str, e: &toml::de::Error) -> String {
    match e.span() {
        Some(span) if span.start > 0 || span.end < text.len() => {
            let start = span.start.min(text.len());
            let line = text[..start].matches('\n').count() + 1;
            let source = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("line {line} (`{source}`): {}", e.message())
        }
        _ => e.message().to_string(),
    }
}
